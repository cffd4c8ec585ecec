"""The per-step action check is the batch check, verdict for verdict and message for message.

``BeliefStore.check_action`` (one unbatched action, or with ``batch_of_one`` the batch of a vector
env of one) vouches for the actions it can prove valid without numpy and hands everything else to
``check_actions``. For a bounded Box both compare each value with the same float64 limits,
``low - tol`` and ``high + tol`` (see ``tests/test_box_bounds.py`` for the rule itself), so the
quick check must agree to the ulp at the edge of the tolerance, on odd boxes (narrow ones far
from zero, zero-width ones, ones whose width overflows) and for every dtype. These tests hold it
to the batch check on such boxes and on the awkward inputs of both kinds of action space, check
that neither warns, and check that the common actions do take the quick way.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from cbd_wrappers import BeliefStore, CBDBeliefVectorWrapper
from tests.helpers import state_equal

OBS = spaces.Box(-np.inf, np.inf, (3,), np.float32)
_SETTINGS = settings(max_examples=300, deadline=None)


def _store(action_space: spaces.Space[Any]) -> BeliefStore:
    return BeliefStore(OBS, action_space, n_categories=2, warmup=2)


def _verdict(check: Any, *args: Any, **kw: Any) -> tuple[str, str] | None:
    """``None`` where ``check`` accepts, else the type and message of what it raised."""
    try:
        check(*args, **kw)
    except (ValueError, TypeError, OverflowError) as exc:
        return type(exc).__name__, str(exc)
    return None


def _assert_agree(store: BeliefStore, action: Any) -> None:
    """The quick check, unbatched and as a batch of one, gives the batch check's verdict and
    changes nothing."""
    before = store.state_dict()
    expected = _verdict(store.check_actions, np.asarray(action)[None], 1)
    assert _verdict(store.check_action, action) == expected
    batch = np.asarray(action)[None]
    assert _verdict(store.check_action, batch, batch_of_one=True) == expected
    assert state_equal(before, store.state_dict())


def _assert_batch_agrees(store: BeliefStore, batch: Any) -> None:
    """A batch of one that may be malformed: the batch check's verdict on ``batch`` itself."""
    expected = _verdict(store.check_actions, batch, 1)
    assert _verdict(store.check_action, batch, batch_of_one=True) == expected


# ------------------------------------------------------------------ Box actions
_CENTRES = st.sampled_from([0.0, 0.3, -2.5, 34.56, 1e3, 1e6, -1e6, 1e30]) | st.floats(-1e4, 1e4)
# 1e-309: far below the smallest normal float64, so that 1 / scale overflows (about zero).
_HALF_WIDTHS = st.sampled_from([0.0, 1e-309, 1e-7, 0.03125, 0.5, 1.0, 3.0, 1e38]) | st.floats(
    0, 1e3
)
_SHAPES = st.sampled_from([(), (1,), (3,), (2, 2), (9,)])  # (9,) is past the quick check's size
_ACTION_DTYPES = st.sampled_from(
    [np.float16, np.float32, np.float64, np.longdouble, np.int64, np.bool_]
)
# Where an action's value lies, in units of the batch check's tolerance beyond the bound.
_BEYOND = st.sampled_from([0.0, 0.25, 0.5, 0.999, 1.0, 1.001, 2.0, 10.0])
_BIG = float(np.finfo(np.float64).max)


@st.composite
def box_spaces(draw: st.DrawFn) -> spaces.Box:
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    shape = draw(_SHAPES)
    if draw(st.integers(0, 9)) == 0:
        return spaces.Box(-np.inf, np.inf, shape, dtype)
    size = math.prod(shape)
    finfo = np.finfo(dtype)
    if draw(st.integers(0, 9)) == 0:  # the widest box: its width overflows
        return spaces.Box(-finfo.max, finfo.max, shape, dtype)
    centre = np.array(draw(st.lists(_CENTRES, min_size=size, max_size=size)))
    half = np.array(draw(st.lists(_HALF_WIDTHS, min_size=size, max_size=size)))
    low = np.clip(centre - half, -finfo.max, finfo.max).astype(dtype).reshape(shape)
    high = np.clip(centre + half, -finfo.max, finfo.max).astype(dtype).reshape(shape)
    return spaces.Box(low, high, shape, dtype)


@st.composite
def box_values(draw: st.DrawFn, box: spaces.Box) -> list[float]:
    """Values near and beyond the bounds, inside them, and not finite, one per dimension."""
    values = []
    for low, high in zip(box.low.reshape(-1).tolist(), box.high.reshape(-1).tolist(), strict=True):
        # The batch check's tolerance (0 for an unbounded box); high / 2 - low / 2 cannot overflow.
        slack = 1e-5 * max(high / 2 - low / 2, 1.0) if math.isfinite(high - low) else 0.0
        which = draw(st.sampled_from(["low", "high", "inside", "ulps", "edge", "special", "any"]))
        if which == "low":
            values.append(low - draw(_BEYOND) * slack)
        elif which == "high":
            values.append(high + draw(_BEYOND) * slack)
        elif which == "inside":
            t = draw(st.floats(0.0, 1.0))
            values.append(low + t * (high - low) if math.isfinite(high - low) else t)
        elif which == "ulps":
            end, step = draw(st.sampled_from([(low, -math.inf), (high, math.inf)]))
            for _ in range(draw(st.integers(0, 3))):
                end = math.nextafter(end, step)
            values.append(end)
        elif which == "edge":  # the tolerance's edge as the batch check rounds it, and its ulps
            end = draw(st.sampled_from([max(low - slack, -_BIG), min(high + slack, _BIG)]))
            steps = draw(st.integers(-2, 2))
            for _ in range(abs(steps)):
                end = math.nextafter(end, math.copysign(math.inf, steps))
            values.append(end)
        elif which == "special":
            values.append(draw(st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0])))
        else:
            values.append(draw(st.floats(allow_nan=True, allow_infinity=True)))
    return values


def _cast(values: list[float], shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # out of float16's range, NaN to int
        return np.array(values, np.float64).astype(dtype).reshape(shape)


@pytest.mark.filterwarnings("error::RuntimeWarning")
@_SETTINGS
@given(data=st.data(), box=box_spaces(), dtype=_ACTION_DTYPES)
def test_box_quick_check_is_the_batch_check(data: st.DataObject, box: spaces.Box, dtype: Any):
    store = _store(box)
    values = data.draw(box_values(box))
    action = _cast(values, box.shape, dtype)
    _assert_agree(store, action)
    if action.ndim == 1:  # what a caller may pass instead of an array
        _assert_agree(store, action.tolist())
    if action.ndim == 0:
        _assert_agree(store, action.item())
        _assert_agree(store, action[()])


@pytest.mark.filterwarnings("error::RuntimeWarning")
@_SETTINGS
@given(data=st.data(), box=box_spaces(), dtype=_ACTION_DTYPES)
def test_box_quick_check_refuses_wrong_shapes_as_the_batch_check(
    data: st.DataObject, box: spaces.Box, dtype: Any
):
    store = _store(box)
    values = data.draw(box_values(box))
    action = _cast(values, box.shape, dtype)
    wrong = data.draw(
        st.sampled_from(
            [
                action[None],
                action.reshape(-1),
                action.reshape(-1)[:-1],
                np.concatenate([action.reshape(-1), action.reshape(-1)]),
                action[..., None],
                np.stack([action, action]),
            ]
        )
    )
    _assert_agree(store, wrong)
    _assert_batch_agrees(store, wrong)
    _assert_batch_agrees(store, action)  # unbatched where a batch of one is due


# ------------------------------------------------------------------ discrete actions
_STARTS = st.sampled_from([0, 1, -1, -3, 5, 2**40])
_INTEGER_DTYPES = [np.dtype(c).type for c in np.typecodes["AllInteger"]]


@st.composite
def discrete_actions(draw: st.DrawFn, space: spaces.Discrete) -> Any:
    start, n = int(space.start), int(space.n)
    value = draw(
        st.integers(start - 3, start + n + 2) | st.sampled_from([2**63, 2**64, -(2**70), 2**80])
    )
    form = draw(
        st.sampled_from(
            ["int", "numpy int", "bool", "float", "numpy float", "timedelta", "0-d", "str"]
        )
    )
    if form == "int":
        return value
    if form == "numpy int":
        fitting = [t for t in _INTEGER_DTYPES if np.iinfo(t).min <= value <= np.iinfo(t).max]
        return draw(st.sampled_from(fitting))(value) if fitting else value
    if form == "bool":
        return draw(st.sampled_from([True, False, np.True_, np.False_]))
    if form == "float":
        return draw(st.sampled_from([float(value), value + 0.5, math.nan, math.inf]))
    if form == "numpy float":
        return draw(st.sampled_from([np.float32, np.float64, np.float16]))(value % 1000)
    if form == "timedelta":
        return np.timedelta64(value if abs(value) < 2**62 else 1)
    if form == "0-d":
        return np.asarray(value if abs(value) < 2**63 else 1)
    return str(value)


# The batch check's cast of a huge float to int64 warns; the verdict is what is compared here.
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@_SETTINGS
@given(data=st.data(), n=st.integers(1, 5), start=_STARTS)
def test_discrete_quick_check_is_the_batch_check(data: st.DataObject, n: int, start: int):
    store = _store(spaces.Discrete(n, start=start))
    action = data.draw(discrete_actions(store.action_space))
    _assert_agree(store, action)
    one = np.asarray(action)
    _assert_batch_agrees(store, one)  # a scalar or 0-d array where a batch of one is due
    _assert_batch_agrees(store, np.array([action, action]))
    _assert_batch_agrees(store, one.reshape(1, 1))
    _assert_batch_agrees(store, np.array([action], dtype=object))


# ------------------------------------------------------------------ odd inputs
_BOX01 = spaces.Box(0.0, 1.0, (1,), np.float32)
_NARROW_FAR = spaces.Box(np.float32(1e6), np.float32(1e6 + 0.0625), (1,), np.float32)
_OVERFLOWING = spaces.Box(np.float32(-3e38), np.float32(3e38), (1,), np.float32)
_ZERO_WIDTH = spaces.Box(np.array([0.0, -1.0], np.float32), np.array([0.0, 1.0], np.float32))
_SUBNORMAL = spaces.Box(0.0, 2e-309, (1,), np.float64)  # 1 / scale overflows


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize(
    ("space", "action"),
    [
        # The edge of the tolerance, 1 + 1e-5, and one ulp past it.
        (_BOX01, np.array([1.00001])),
        (_BOX01, np.array([math.nextafter(1.00001, 2.0)])),
        (spaces.Box(36.455776, 36.458702, (1,), np.float32), np.array([36.45871208740235])),
        # A narrow box whose float32 centre rounds onto its low end.
        (_NARROW_FAR, np.array([1e6 + 0.0625], np.float32)),
        (_NARROW_FAR, np.array([1e6 + 0.0625 + 2e-5])),
        # Its width overflows float32.
        (_OVERFLOWING, np.array([np.inf])),
        (_OVERFLOWING, np.array([1e300])),
        (_OVERFLOWING, np.array([3e38], np.float32)),
        # Zero width, and a width whose reciprocal overflows.
        (_ZERO_WIDTH, np.array([0.0, 0.0])),
        (_ZERO_WIDTH, np.array([5.0, 0.0])),
        (_SUBNORMAL, np.array([1e-309])),
        (_SUBNORMAL, np.array([0.0])),
        (_SUBNORMAL, np.array([5.0])),
        # longdouble goes to the batch check, which compares it exactly.
        (spaces.Box(-0.4, 0.4, (1,), np.float32), np.array([0.40001000596046454], np.longdouble)),
        # np.timedelta64 is an np.integer, but no integer dtype to the batch check.
        (spaces.Discrete(3), np.timedelta64(1)),
        (spaces.Discrete(3), True),
    ],
)
def test_quick_check_follows_the_batch_check_on_odd_inputs(space: Any, action: Any) -> None:
    _assert_agree(_store(space), action)


# ------------------------------------------------------------------ the quick way is taken
def _no_batch_check(store: BeliefStore, monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(actions: Any, n: int) -> None:
        raise AssertionError(f"batch check called for {actions!r}")

    monkeypatch.setattr(store.actions, "check_batch", refuse)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_valid_box_actions_take_the_quick_way(dtype: Any, monkeypatch) -> None:
    box = spaces.Box(np.array([-1, 0, -0.4], np.float32), np.array([1, 5, 0.4], np.float32))
    store = _store(box)
    _no_batch_check(store, monkeypatch)
    over = np.nextafter(box.high, np.float32(np.inf))  # one float32 ulp beyond the bounds
    edge = box.high.astype(np.float64) + 1e-5  # the tolerance's edge (tol = 1e-5 here)
    for values in (box.low, box.high, (box.low + box.high) / 2, over, box.high + 4e-6, edge):
        action = np.asarray(values, dtype)
        if dtype is np.float32 and values is edge:
            continue  # float32 rounds the edge past it
        store.check_action(action)
        store.check_action(action[None], batch_of_one=True)


@pytest.mark.parametrize(
    ("space", "values"),
    [
        (_NARROW_FAR, [1e6, 1e6 + 0.0625, 1e6 + 0.0625 + 1e-5]),
        (_OVERFLOWING, [-3e38, 3e38, 0.0]),
        (_ZERO_WIDTH, [[0.0, 0.0], [1e-5, -1.0], [-1e-5, 1.0]]),
        (_SUBNORMAL, [0.0, 1e-309, 2e-309, 1e-5]),
    ],
)
def test_valid_actions_of_odd_boxes_take_the_quick_way(
    space: spaces.Box, values: list[Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    store = _store(space)
    _no_batch_check(store, monkeypatch)
    for value in values:
        action = np.asarray(value, np.float64).reshape(space.shape)
        store.check_action(action)
        store.check_action(action[None], batch_of_one=True)


def test_valid_discrete_actions_take_the_quick_way(monkeypatch) -> None:
    store = _store(spaces.Discrete(3, start=-1))
    _no_batch_check(store, monkeypatch)
    for action in (-1, 0, 1, np.int64(1), np.uint8(0), np.int32(-1)):
        store.check_action(action)
        store.check_action(np.array(action))
        store.check_action(np.array([action]), batch_of_one=True)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_vector_env_of_one_checks_its_actions_without_the_batch_check(
    env_id: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = CBDBeliefVectorWrapper(
        gym.vector.SyncVectorEnv([lambda: gym.make(env_id)]), n_categories=2, warmup=8
    )
    store = env.store
    calls: list[int] = []
    batch = store.actions.check_batch
    monkeypatch.setattr(
        store.actions, "check_batch", lambda a, n: (calls.append(n), batch(a, n))[1]
    )
    env.reset(seed=0)
    env.single_action_space.seed(0)
    for _ in range(50):
        env.step(np.array([env.single_action_space.sample()]))
    assert calls == []
    with pytest.raises(ValueError):
        env.step(np.full((1, *env.single_action_space.shape), 7.5, np.float32))
    assert calls == [1]
