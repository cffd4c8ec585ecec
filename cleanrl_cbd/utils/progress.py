"""How far a run is: a tqdm bar on a terminal, plain lines in a log, one summary line at the end.

A run whose stdout is not a TTY (redirected to a file, a benchmark's subprocess) prints a line
every ``--log-progress-every`` steps (0: every 10% of the run) instead of the bar, so a long run
is not silent in its log::

    step 20000/100000  SPS 950  return 123.4

Example:
    >>> summary_line("runs/x", {"eval/episodic_return": 21.5, "charts/SPS": 1234.7})
    'x: eval/episodic_return=21.50 SPS=1234'
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Mapping
from typing import Any


class Progress:
    """Steps, SPS and the recent training return; nothing with ``enabled=False``.

    ``at(step)`` is called with the run's step (after a resume too); ``episodes`` is the run's
    ``EpisodeLog``, whose ``recent_mean`` the plain lines report.

    Example:
        >>> progress = Progress(100, every=50)  # stdout is not a TTY here
        >>> for step in range(10, 101, 10):
        ...     progress.at(step)  # doctest: +ELLIPSIS
        step 50/100  SPS ...  return -
        step 100/100  SPS ...  return -
    """

    def __init__(
        self, total: int, enabled: bool = True, every: int = 0, episodes: Any = None
    ) -> None:
        self.total = int(total)
        self.episodes = episodes
        self.bar: Any = None
        self.every = 0
        self.next_line = 0
        self.last: tuple[int, float] | None = None  # (step, time) of the previous line
        if not enabled:
            return
        if sys.stdout.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, unit="step", dynamic_ncols=True)
        else:
            self.every = int(every) if every > 0 else max(1, self.total // 10)

    @classmethod
    def of(cls, args: Any, total: int, episodes: Any = None) -> Progress:
        """The progress of a script's run (``--progress``, ``--log-progress-every``)."""
        return cls(total, args.progress, args.log_progress_every, episodes)

    def at(self, step: int, **postfix: Any) -> None:
        """The run has reached ``step``; ``postfix`` is the bar's new text, to which the recent
        return is added (the plain lines have their own)."""
        if self.bar is not None:
            self.bar.update(step - self.bar.n)
            if postfix:
                if self.episodes is not None:
                    postfix.setdefault("ret", f"{self.episodes.recent_mean:.1f}")
                self.bar.set_postfix(**postfix, refresh=False)
        elif self.every and step >= self.next_line:
            self._line(step)

    def _line(self, step: int) -> None:
        """A line (SPS since the previous one, so right after a resume too); the first call
        only starts the clock."""
        now = time.perf_counter()
        if self.last is not None:
            ret = self.episodes.recent_mean if self.episodes is not None else math.nan
            sps = (step - self.last[0]) / max(now - self.last[1], 1e-9)
            text = "-" if math.isnan(ret) else f"{ret:.1f}"
            print(f"step {step}/{self.total}  SPS {sps:.0f}  return {text}", flush=True)
        self.last = (step, now)
        self.next_line = (step // self.every + 1) * self.every

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def summary_line(run_dir: str, summary: Mapping[str, Any]) -> str:
    """``<run>: eval/episodic_return=<mean> SPS=<steps per second>``, the last line of a run."""
    ret = summary.get("eval/episodic_return")
    ret = math.nan if ret is None else float(ret)
    sps = summary.get("charts/SPS")
    sps = math.nan if sps is None else float(sps)
    sps_text = str(int(sps)) if math.isfinite(sps) else "nan"
    name = os.path.basename(os.path.normpath(run_dir))
    return f"{name}: eval/episodic_return={ret:.2f} SPS={sps_text}"
