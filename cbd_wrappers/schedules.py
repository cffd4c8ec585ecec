"""Monotone schedules with a limit (Thm. 4.5): for β, and for ε and the softmax temperature.

A schedule is a callable ``step -> float``. Each one moves monotonically from ``start`` to
``end`` and stays at ``end``: ``lim β_t = β* = end``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


@dataclass(frozen=True)
class Schedule:
    """Base class: a monotone map from a step count to a value that settles at ``end``."""

    start: float
    end: float

    def __post_init__(self) -> None:
        _finite("start", self.start)
        _finite("end", self.end)

    @property
    def limit(self) -> float:
        return float(self.end)

    def progress(self, step: float) -> float:
        """Fraction in [0, 1] of the way from start to end."""
        raise NotImplementedError

    def __call__(self, step: float) -> float:
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        return float(self.start + (self.end - self.start) * self.progress(step))


@dataclass(frozen=True)
class ConstantSchedule(Schedule):
    """Always ``value``.

    Example:
        >>> ConstantSchedule(0.3)(10**6)
        0.3
    """

    def __init__(self, value: float) -> None:
        object.__setattr__(self, "start", value)
        object.__setattr__(self, "end", value)
        self.__post_init__()

    def progress(self, step: float) -> float:
        return 1.0

    def __call__(self, step: float) -> float:
        return float(self.end)


@dataclass(frozen=True)
class LinearSchedule(Schedule):
    """Linear from ``start`` to ``end`` over ``duration`` steps, then constant.

    Example:
        >>> s = LinearSchedule(0.0, 0.5, duration=100)
        >>> s(0), s(50), s(1_000)
        (0.0, 0.25, 0.5)
    """

    duration: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not _finite("duration", self.duration) > 0:
            raise ValueError(f"duration must be > 0, got {self.duration}")

    def progress(self, step: float) -> float:
        return min(step / self.duration, 1.0)

    def __call__(self, step: float) -> float:
        # Evaluated every env step by the wrappers, so without the base class's indirection.
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        if step >= self.duration:
            return float(self.end)
        return float(self.start + (self.end - self.start) * (step / self.duration))


@dataclass(frozen=True)
class CosineSchedule(LinearSchedule):
    """Half-cosine from ``start`` to ``end`` over ``duration`` steps, then constant.

    Example:
        >>> round(CosineSchedule(0.0, 1.0, duration=100)(50), 6)
        0.5
    """

    def progress(self, step: float) -> float:
        return 0.5 * (1.0 - math.cos(math.pi * min(step / self.duration, 1.0)))

    __call__ = Schedule.__call__


@dataclass(frozen=True)
class ExponentialSchedule(Schedule):
    """``end + (start - end)·exp(-step / time_constant)``: monotone, tends to ``end``.

    Example:
        >>> s = ExponentialSchedule(1.0, 0.0, time_constant=10)
        >>> round(s(10), 4)
        0.3679
    """

    time_constant: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not _finite("time_constant", self.time_constant) > 0:
            raise ValueError(f"time_constant must be > 0, got {self.time_constant}")

    def progress(self, step: float) -> float:
        return 1.0 - math.exp(-step / self.time_constant)


SCHEDULES = ("constant", "linear", "cosine", "exponential")


def make_schedule(kind: str, start: float, end: float, duration: float) -> Schedule:
    """Build a schedule by name. For ``exponential``, ``duration`` is 5 time constants (≈ 99%).

    Example:
        >>> make_schedule("linear", 0.0, 1.0, 10)(5)
        0.5
    """
    if kind == "constant":
        return ConstantSchedule(end)
    if kind == "linear":
        return LinearSchedule(start, end, duration=duration)
    if kind == "cosine":
        return CosineSchedule(start, end, duration=duration)
    if kind == "exponential":
        return ExponentialSchedule(start, end, time_constant=duration / 5.0)
    raise ValueError(f"unknown schedule {kind!r}; choose one of {SCHEDULES}")


def as_schedule(value: float | Schedule) -> Schedule:
    """A number becomes a constant schedule; a schedule passes through."""
    return value if isinstance(value, Schedule) else ConstantSchedule(value)
