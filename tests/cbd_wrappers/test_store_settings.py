"""BeliefStore.check_settings: one rule per store setting, in one place."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces

from cbd_wrappers import BeliefStore

GOOD: dict[str, Any] = dict(
    n_categories=16, warmup=1_000, refit_every=10_000, alpha0=1.0, decay=1.0
)
FLAGS = {
    "warmup": "--cbd-warmup",
    "n_categories": "--n-categories",
    "decay": "--cbd-decay",
    "alpha0": "--cbd-alpha0",
    "refit_every": "--cbd-refit-every",
}

BAD = [
    ({"n_categories": 0}, r"n_categories must be >= 1, got 0"),
    ({"n_categories": 2.5}, r"n_categories must be an integer, got 2\.5"),
    ({"n_categories": True}, r"n_categories must be an integer, got True"),
    ({"warmup": 10}, r"warmup must be >= n_categories \(16\) so k-means can fit, got 10"),
    (
        {"n_categories": 2000, "warmup": 1000},
        r"warmup must be >= n_categories \(2000\) so k-means can fit, got 1000",
    ),
    ({"warmup": "1000"}, r"warmup must be an integer, got '1000'"),
    ({"refit_every": 0}, r"refit_every must be >= 1, got 0"),
    ({"alpha0": 0.0}, r"alpha0 must be finite and > 0 \(Dirichlet smoothing\), got 0\.0"),
    ({"alpha0": -1.0}, r"alpha0 must be finite and > 0"),
    ({"alpha0": math.inf}, r"alpha0 must be finite and > 0 .*got inf"),
    ({"alpha0": math.nan}, r"alpha0 must be finite and > 0 .*got nan"),
    ({"alpha0": "1"}, r"alpha0 must be a number, got '1'"),
    ({"decay": 0.0}, r"decay must be in \(0, 1\], got 0\.0"),
    ({"decay": 1.5}, r"decay must be in \(0, 1\], got 1\.5"),
    ({"decay": math.nan}, r"decay must be in \(0, 1\], got nan"),
    ({"prior_var": 0.0}, r"prior_var must be finite and > 0, got 0\.0"),
    ({"prior_var": math.inf}, r"prior_var must be finite and > 0, got inf"),
    ({"var_floor": -1e-3}, r"var_floor must be finite and > 0, got -0\.001"),
    ({"prior_count": 0}, r"prior_count must be finite and > 0, got 0"),
    ({"threads": 0}, r"threads must be >= 1 or None \(no limit\), got 0"),
    ({"threads": 1.5}, r"threads must be an integer, got 1\.5"),
    ({"ablation": "shuffle"}, r"ablation must be one of none, uniform_prior, .*got 'shuffle'"),
    ({"ablation": None}, r"ablation must be one of .*got None"),
]


@pytest.mark.parametrize(("change", "message"), BAD)
def test_each_rule_raises_its_message(change: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        BeliefStore.check_settings(**{**GOOD, **change})


@pytest.mark.parametrize(
    ("change", "message"), [bad for bad in BAD if bad[0] != {"ablation": None}]
)
def test_the_constructor_applies_the_same_rule(change: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        BeliefStore(spaces.Box(-1, 1, (2,)), spaces.Discrete(2), **{**GOOD, **change})


def test_the_constructors_ablation_none_is_the_classes_own() -> None:
    # The constructor's default (None) is its class's ablation: "none" for BeliefStore itself.
    store = BeliefStore(spaces.Box(-1, 1, (2,)), spaces.Discrete(2), **{**GOOD, "ablation": None})
    assert type(store) is BeliefStore and store.ablation == "none"


@pytest.mark.parametrize(
    "change",
    [
        {},
        {"n_categories": 1, "warmup": 1, "refit_every": 1},
        {"n_categories": np.int64(4), "warmup": np.int32(4)},
        {"decay": 1, "alpha0": 1, "prior_count": np.float32(0.5)},
        {"threads": None},
        {"threads": 2},
        {"ablation": "uniform-prior"},
        {"ablation": "shuffled_categories"},
    ],
)
def test_valid_settings_pass(change: dict[str, Any]) -> None:
    assert BeliefStore.check_settings(**{**GOOD, **change}) is None


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"warmup": 10},
            r"^--cbd-warmup must be >= --n-categories \(16\) so k-means can fit, got 10$",
        ),
        ({"n_categories": 0, "warmup": 0}, r"^--n-categories must be >= 1, got 0$"),
        ({"decay": 2.0}, r"^--cbd-decay must be in \(0, 1\], got 2\.0$"),
        ({"alpha0": 0.0}, r"^--cbd-alpha0 must be finite and > 0"),
        ({"refit_every": 0}, r"^--cbd-refit-every must be >= 1, got 0$"),
        ({"prior_var": 0.0}, r"^prior_var must be finite"),  # not in names: its own name
    ],
)
def test_names_change_the_printed_name(change: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        BeliefStore.check_settings(**{**GOOD, **change}, names=FLAGS)


def test_settings_are_keyword_only() -> None:
    with pytest.raises(TypeError):
        BeliefStore.check_settings(16, 1_000, 10_000, 1.0, 1.0)  # type: ignore[misc]


def test_a_rejected_store_is_never_half_built() -> None:
    # The check comes first: a bad setting fails before the (slow) k-means is even imported or
    # an action map is built, so an unsupported action space is not what the message is about.
    with pytest.raises(ValueError, match="warmup"):
        BeliefStore(spaces.Box(-1, 1, (2,)), spaces.Text(4), n_categories=16, warmup=8)
