"""Bounded BLAS / OpenMP thread pools for the store's own numpy and scikit-learn work.

numpy's OpenBLAS starts one thread per core, and so does torch. On a small machine the two pools
spin beside each other: with 348-dimensional observations (Humanoid) the categorisation's matrix
products go multi-threaded and a learner slows down several-fold. The library therefore runs its
own heavy numpy calls under a thread limit (one thread by default), scoped to those calls, and
leaves the process-wide settings, and the user's own numpy code, alone.

``threadpoolctl.threadpool_limits`` as a context manager rescans the loaded libraries on every
call (about a millisecond). :class:`ThreadLimit` searches again only after an import (which may
load a library) and otherwise only reads and sets their thread counts, a few microseconds, and
only for calls big enough for BLAS to thread at all (``min_work`` multiply-adds); a per-step
call on one observation pays nothing.

Example:
    >>> import numpy as np
    >>> limit = ThreadLimit(1)
    >>> x = np.ones((512, 348), np.float32)
    >>> with limit.scope(x.size * 16):
    ...     y = x @ np.ones((348, 16), np.float32)
    >>> y.shape
    (512, 16)
"""

from __future__ import annotations

import sys
import threading
from typing import Any

# Below these many multiply-adds OpenBLAS runs a product on the calling thread anyway: its own
# thresholds are 65536 * GEMM_MULTITHREAD_THRESHOLD (4) for a matrix product and 2304 * 4 for a
# matrix-vector product (one observation). Entering a limit costs a few microseconds, so calls
# below them skip it.
MIN_WORK = 262_144
MIN_WORK_ONE_ROW = 9_216
DEFAULT_THREADS = 1

_lock = threading.Lock()
_controllers: dict[str, tuple[int, list[Any]]] = {}  # api -> (modules at search, libraries)


def _libraries(user_api: str) -> list[Any]:
    """The loaded libraries of ``user_api`` ("blas" or "openmp").

    Found again whenever a module was imported since the last search: scikit-learn and scipy
    bring a BLAS and an OpenMP runtime of their own, and one loaded after the first search would
    otherwise run unlimited for the rest of the process. Counting modules costs nothing.
    """
    cached = _controllers.get(user_api)
    if cached is None or cached[0] != len(sys.modules):
        from threadpoolctl import ThreadpoolController

        libs = list(ThreadpoolController().select(user_api=user_api).lib_controllers)
        # Counted after the search: threadpoolctl's own first import adds modules.
        cached = _controllers[user_api] = (len(sys.modules), libs)
    return cached[1]


class _Scope:
    """Limit the libraries of some APIs while inside; nested and concurrent uses are counted."""

    __slots__ = ("_apis", "_limit")

    _depth = 0
    _saved: list[tuple[Any, int]] = []

    def __init__(self, limit: ThreadLimit, apis: tuple[str, ...]) -> None:
        self._limit = limit
        self._apis = apis

    def __enter__(self) -> None:
        n = self._limit.n_threads
        with _lock:
            saved = []
            for api in self._apis:
                for lib in _libraries(api):
                    old = lib.get_num_threads()
                    if old is not None and old > n:
                        lib.set_num_threads(n)
                        saved.append((lib, old))
            # Only the outermost scope restores; inner ones found the limit already in place.
            _Scope._saved = _Scope._saved + saved
            _Scope._depth += 1

    def __exit__(self, *exc: object) -> None:
        with _lock:
            _Scope._depth -= 1
            if _Scope._depth == 0:
                for lib, old in reversed(_Scope._saved):
                    lib.set_num_threads(old)
                _Scope._saved = []


class _NoScope:
    """The context of a call too small to thread: nothing to do."""

    __slots__ = ()

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


_NO_SCOPE = _NoScope()


class ThreadLimit:
    """How many BLAS / OpenMP threads the store's own calls may use (``None``: no limit).

    ``scope(work)`` is the context for a numpy call of about ``work`` multiply-adds: the BLAS
    limit when the call is big enough to thread, else nothing. ``fit_scope()`` limits BLAS and
    OpenMP, for scikit-learn's k-means (which runs OpenMP loops of its own).
    """

    def __init__(self, n_threads: int | None = DEFAULT_THREADS, min_work: int = MIN_WORK) -> None:
        if n_threads is not None and int(n_threads) < 1:
            raise ValueError(f"threads must be >= 1 or None (no limit), got {n_threads}")
        self.n_threads = None if n_threads is None else int(n_threads)
        self.min_work = int(min_work)
        self._blas = _Scope(self, ("blas",))
        self._all = _Scope(self, ("blas", "openmp"))

    def scope(self, work: int) -> _Scope | _NoScope:
        if self.n_threads is None or work < self.min_work:
            return _NO_SCOPE
        return self._blas

    def limit(self) -> _Scope | _NoScope:
        """The BLAS limit whatever the size of the call (the caller decided it may thread)."""
        return _NO_SCOPE if self.n_threads is None else self._blas

    def fit_scope(self) -> _Scope | _NoScope:
        return _NO_SCOPE if self.n_threads is None else self._all

    def __repr__(self) -> str:
        return f"ThreadLimit({self.n_threads})"
