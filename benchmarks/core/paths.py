"""The repository's root, defined once for every benchmark module.

Example:
    >>> import os
    >>> os.path.isfile(os.path.join(REPO_ROOT, "pyproject.toml"))
    True
"""

from __future__ import annotations

import os

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
