"""Shared fixtures. Tests run single-threaded so timings of other processes do not matter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def keep_denormals() -> None:
    """Each test starts with torch's default arithmetic: the scripts turn denormal flushing on
    for the whole process (``torch.set_flush_denormal(True)`` in their seeding), and library
    tests must not depend on the order in which they run after a script's."""
    torch.set_flush_denormal(False)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
