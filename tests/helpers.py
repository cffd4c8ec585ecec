"""Helpers the tests share."""

from __future__ import annotations

import numpy as np


def state_equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    """Exact equality of two store state dicts (same keys, same arrays)."""
    if a.keys() != b.keys():
        return False
    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)
