"""Speed without a change to any number: acting on one torch thread, and wall-clock sections.

Example:
    >>> timer = SectionTimer()
    >>> with OneThread():
    ...     timer.lap("act")
    >>> list(timer.record())
    ['perf/act_s']
"""

from __future__ import annotations

import time

import torch

from cleanrl_cbd.utils.runlog import PERF_PREFIX


class OneThread:
    """Run a block on one intra-op torch thread, then give torch back its thread count.

    Acting and evaluation forward a few observations at a time. An MLP's products are then too
    small to share, and on busy cores the second thread is often descheduled, so each forward
    waits for it (``benchmarks/results/speed-checks/acting-one-thread.md``). Training batches
    keep every thread, and so do convolutions on frames (``enabled=False``), which are big
    enough to share. One instance may be entered again and again (a script builds one before
    its loop), but not while it is inside.

    Example:
        >>> n = torch.get_num_threads()
        >>> with OneThread():
        ...     inside = torch.get_num_threads()
        >>> inside, torch.get_num_threads() == n
        (1, True)
    """

    __slots__ = ("_enabled", "_saved")

    def __init__(self, enabled: bool = True) -> None:
        self._enabled = enabled
        self._saved = 1

    def __enter__(self) -> None:
        self._saved = torch.get_num_threads() if self._enabled else 1
        if self._saved != 1:
            torch.set_num_threads(1)

    def __exit__(self, *exc: object) -> None:
        if self._saved != 1:
            torch.set_num_threads(self._saved)


class SectionTimer:
    """Wall-clock seconds per named section of a loop, for the ``perf/<section>_s`` record.

    ``lap(name)`` adds the time since the previous ``lap`` (or ``start``) to ``name``, so a loop
    body is timed with one line per section and no nesting.

    Example:
        >>> timer = SectionTimer()
        >>> timer.lap("env")
        >>> list(timer.record())
        ['perf/env_s']
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.last = time.perf_counter()

    def start(self) -> None:
        self.last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self.last
        self.last = now

    def record(self) -> dict[str, float]:
        return {f"{PERF_PREFIX}{name}_s": seconds for name, seconds in self.seconds.items()}
