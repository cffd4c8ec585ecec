"""The Box bounds check: one rule for every bounded box.

An action is valid when each value is finite and lies within ``[low - tol, high + tol]``, with
``tol = max(1e-5, 1e-5 * (high - low) / 2)`` computed in float64 from the bounds. Earlier the
check worked on the rescaled action, whose centre and half-width are rounded in the space's
dtype, and so a zero-width box accepted anything but its bound, a narrow float32 box far from
zero refused its own ``high``, a box whose width overflows accepted any finite value, and the
edge of the tolerance moved from box to box. The cases below are computed by hand; the property
test holds the check to the rule, and its returned numbers to the rescaling the beliefs have
always learnt from.
"""

from __future__ import annotations

import math
import sys
import warnings
from fractions import Fraction
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from cbd_wrappers import BeliefStore
from tests.cbd_wrappers.test_action_checks import _ACTION_DTYPES, box_spaces, box_values
from tests.helpers import state_equal

# Every construction and check here must be free of numpy's overflow / divide / invalid warnings.
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

OBS = spaces.Box(-np.inf, np.inf, (3,), np.float32)
F32, F64 = np.float32, np.float64
OUTSIDE, NOT_FINITE = "outside the bounds", "NaN or inf"


def _box(low: float, high: float, dtype: Any = F32) -> spaces.Box:
    return spaces.Box(dtype(low), dtype(high), (1,), dtype)


def _store(space: spaces.Box) -> BeliefStore:
    return BeliefStore(OBS, space, n_categories=2, warmup=4)


def _verdict(store: BeliefStore, values: Any, dtype: Any = F64) -> str | None:
    """``None`` where the batch check accepts the action, else its message; the quick check
    must say the same (its messages are the batch check's)."""
    batch = np.array([values], dtype)
    try:
        store.check_actions(batch, 1)
        verdict = None
    except ValueError as exc:
        verdict = str(exc)
    try:
        store.check_action(batch[0])
        quick = None
    except ValueError as exc:
        quick = str(exc)
    assert quick == verdict
    return verdict


def _assert_verdicts(space: spaces.Box, cases: list[tuple[Any, str | None]], dtype: Any = F64):
    store = _store(space)
    for values, expected in cases:
        values = values if isinstance(values, list) else [values]
        verdict = _verdict(store, values, dtype)
        if expected is None:
            assert verdict is None, (space, values)
        else:
            assert verdict is not None and expected in verdict, (space, values, verdict)


# ------------------------------------------------------------------ defect 1: zero width
def test_zero_width_box_accepts_its_bound_within_the_absolute_tolerance() -> None:
    _assert_verdicts(
        _box(0.0, 0.0),
        [
            (0.0, None),
            (-0.0, None),
            (1e-5, None),  # tol = max(1e-5, 1e-5 * 0) = 1e-5
            (-1e-5, None),
            (2e-5, OUTSIDE),
            (5.0, OUTSIDE),  # accepted before
            (-5.0, OUTSIDE),
            (math.nan, NOT_FINITE),
            (math.inf, NOT_FINITE),
        ],
    )
    _assert_verdicts(_box(3.0, 3.0, F64), [(3.0, None), (3.000009, None), (3.00002, OUTSIDE)])
    two = spaces.Box(np.array([0.0, -1.0], F32), np.array([0.0, 1.0], F32))
    _assert_verdicts(two, [([0.0, 0.0], None), ([0.0, 1.0], None), ([5.0, 0.0], OUTSIDE)])


def test_box_whose_reciprocal_half_width_overflows_is_a_zero_width_box() -> None:
    # Half-width 1e-309: 1 / scale overflows float64, as 1 / 0 does.
    _assert_verdicts(
        _box(0.0, 2e-309, F64),
        [
            (0.0, None),
            (1e-309, None),  # its centre, refused before
            (2e-309, None),
            (1e-5, None),  # 2e-309 + 1e-5 rounds to 1e-5
            (-1e-5, None),
            (2e-5, OUTSIDE),
            (5.0, OUTSIDE),  # accepted before
        ],
    )


def test_zero_width_dimension_maps_to_zero_and_learns_finite_numbers() -> None:
    box = spaces.Box(np.array([0.0, -1.0, 7.0], F32), np.array([0.0, 1.0, 7.0], F32))
    store = _store(box)
    actions = np.array([[0.0, 0.5, 7.0], [1e-5, -0.5, 7.0 - 1e-5]], F64)
    unit = store.check_actions(actions, 2)
    np.testing.assert_array_equal(unit, [[0.0, 0.5, 0.0], [0.0, -0.5, 0.0]])
    np.testing.assert_array_equal(store.to_presquash(actions)[:, [0, 2]], 0.0)
    store.observe(np.zeros((2, 3), F32), actions)
    store.credit(*store.encode(np.zeros((1, 3), F32)), actions[:1])
    mean, var = store.prior(np.array([0, 1]))
    assert np.isfinite(mean).all() and np.isfinite(var).all()
    # Back in env space a zero-width dimension is its bound.
    np.testing.assert_array_equal(
        store.from_presquash(np.array([[3.0, 0.0, -3.0]]))[0, [0, 2]], [0, 7]
    )


def test_zero_width_box_refuses_without_changing_state() -> None:
    store = _store(_box(0.0, 0.0))
    store.observe(np.zeros((4, 3), F32), np.zeros((4, 1), F32))
    before = store.state_dict()
    for bad in ([[5.0]] * 4, [[math.nan]] * 4):
        with pytest.raises(ValueError):
            store.observe(np.zeros((4, 3), F32), np.array(bad, F32))
    assert state_equal(before, store.state_dict())


# ------------------------------------------------------------------ defect 2: narrow, far out
def test_narrow_float32_box_far_from_zero_accepts_both_bounds() -> None:
    # Its float32 centre, (1e6 + 1e6 + 0.0625) / 2, rounds to 1e6, so its high bound used to
    # rescale to 2 and fail. tol = max(1e-5, 1e-5 * 0.03125) = 1e-5.
    box = _box(1e6, 1e6 + 0.0625)
    assert box.high[0] == 1e6 + 0.0625
    cases: list[tuple[Any, str | None]] = [(1e6, None), (1e6 + 0.0625, None)]
    _assert_verdicts(box, cases, F32)
    _assert_verdicts(
        box,
        [
            *cases,
            (1e6 + 0.03125, None),
            (1e6 + 0.0625 + 5e-6, None),
            (1e6 + 0.0625 + 2e-5, OUTSIDE),
            (1e6 - 5e-6, None),
            (1e6 - 2e-5, OUTSIDE),
        ],
    )
    # Not only extreme boxes: this one's centre rounds by 3 tolerances, and its high was refused.
    near = _box(1000.2734, 1000.27673)
    _assert_verdicts(near, [(float(near.low[0]), None), (float(near.high[0]), None)], F32)


# ------------------------------------------------------------------ defect 3: width overflows
def test_box_whose_width_overflows_still_has_bounds() -> None:
    box = _box(-3e38, 3e38)  # high - low overflows float32
    high = float(box.high[0])  # 3.0000000054977558e38; tol = 1e-5 * high, about 3e33
    cases: list[tuple[Any, str | None]] = [
        (high, None),
        (-high, None),
        (0.0, None),
        (math.inf, NOT_FINITE),
        (-math.inf, NOT_FINITE),
        (math.nan, NOT_FINITE),
    ]
    _assert_verdicts(box, cases, F32)
    _assert_verdicts(
        box,
        [
            *cases,
            (3.00002e38, None),
            (3.0001e38, OUTSIDE),
            (-3.0001e38, OUTSIDE),
            (1e300, OUTSIDE),  # accepted before
            (-1e300, OUTSIDE),
        ],
    )


def test_widest_float64_box_accepts_every_finite_value_and_refuses_inf() -> None:
    big = sys.float_info.max
    _assert_verdicts(
        _box(-big, big, F64),
        [(big, None), (-big, None), (1e300, None), (math.inf, NOT_FINITE), (math.nan, NOT_FINITE)],
    )


# ------------------------------------------------------------------ defect 4: the tolerance edge
@pytest.mark.parametrize(
    ("low", "high", "tol"),
    [(-1.0, 1.0, 1e-5), (0.0, 1.0, 1e-5), (0.0, 0.5, 1e-5), (-1000.0, 1000.0, 1e-2)],
)
def test_tolerance_edge_is_the_same_rule_for_every_box(low: float, high: float, tol: float):
    # Python floats: high + tol and low - tol rounded once, as the check's limits are.
    over, under = high + tol, low - tol
    _assert_verdicts(
        _box(low, high),
        [
            (over, None),
            (math.nextafter(over, math.inf), OUTSIDE),
            (under, None),
            (math.nextafter(under, -math.inf), OUTSIDE),
            (high + 0.9 * tol, None),
            (high + 1.1 * tol, OUTSIDE),
        ],
    )


def test_tolerance_edge_by_hand() -> None:
    # 1.00001 passed for Box(-1, 1) but not for Box(0, 1); both have tol 1e-5.
    for low in (-1.0, 0.0):
        _assert_verdicts(_box(low, 1.0), [(1.00001, None), (1.000011, OUTSIDE)])


# ------------------------------------------------------------------ the rule, in general
def _exact(value: Any) -> Fraction | None:
    """The exact value of a number, ``None`` if it is not finite."""
    if isinstance(value, (bool, np.bool_)):
        return Fraction(int(value))
    if isinstance(value, (int, np.integer)):
        return Fraction(int(value))
    if not np.isfinite(value):
        return None
    return Fraction(*value.as_integer_ratio())


def _rule_limits(low: float, high: float) -> tuple[float, float]:
    """The documented limits, in Python's float64 arithmetic."""
    tol = max(1e-5, 1e-5 * (high / 2 - low / 2))
    big = sys.float_info.max
    return max(low - tol, -big), min(high + tol, big)


@settings(max_examples=300, deadline=None)
@given(data=st.data(), box=box_spaces(), dtype=_ACTION_DTYPES)
def test_bounds_check_follows_the_rule_and_keeps_the_rescaling(
    data: st.DataObject, box: spaces.Box, dtype: Any
) -> None:
    store = _store(box)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the cast of NaN or 1e300 itself
        action = np.array(data.draw(box_values(box)), F64).astype(dtype).reshape(box.shape)
    flat = action.reshape(-1)
    if dtype is np.bool_:
        with pytest.raises(ValueError, match="numeric"):
            store.check_actions(action[None], 1)
        return
    exact = [_exact(v) for v in flat]
    bounded = np.isfinite(box.low).all()
    lows, highs = box.low.reshape(-1).tolist(), box.high.reshape(-1).tolist()
    limits = [_rule_limits(lo, hi) for lo, hi in zip(lows, highs, strict=True)]
    valid = all(v is not None for v in exact) and (
        not bounded
        or all(Fraction(lo) <= v <= Fraction(hi) for v, (lo, hi) in zip(exact, limits, strict=True))
    )
    # Integers past 2**53 are compared as float64 by numpy; the values drawn here are floats
    # cast to int64, so every one of them is a float64.
    try:
        unit = store.check_actions(action[None], 1)
    except ValueError as exc:
        assert not valid, (box, action, exc)
        message = NOT_FINITE if any(v is None for v in exact) else OUTSIDE
        assert message in str(exc)
        return
    assert valid, (box, action)
    if not bounded:
        np.testing.assert_array_equal(unit, action.reshape(1, -1))
        return
    # The rescaling of earlier versions: centre and half-width in the space's dtype, widened.
    with np.errstate(all="ignore"):
        scale = ((box.high - box.low) / 2.0).astype(F64).reshape(-1)
        bias = ((box.high + box.low) / 2.0).astype(F64).reshape(-1)
        inv_scale = 1.0 / scale
        expected = (action.reshape(1, -1) - bias) * inv_scale
    # Where 1 / scale is not finite the dimension carries nothing: 0.
    expected[:, ~np.isfinite(inv_scale)] = 0.0
    np.testing.assert_array_equal(unit, expected)
