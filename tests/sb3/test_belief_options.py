"""CBDDQN, CBDSAC and CBDPPO with outcome crediting and evidence fusion (CBDSAC also with the
precision blend): a ``learn`` that crosses ``learning_starts`` and trains, the store's
settings in the saved archive, and bad options refused."""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import pytest

from cbd_wrappers.sb3 import CBDDQN, CBDPPO, CBDSAC

OPTIONS: dict[str, Any] = dict(
    belief_credit="outcome",
    credit_horizon=20,
    fusion="evidence",
    fusion_n0=5.0,
    store_kwargs={"warmup": 64},
    beta_start=0.3,
    seed=0,
)


def check_learnt(model: Any, steps: int) -> None:
    store = model.belief_store
    assert store.belief_credit == "outcome" and store.fitted
    assert store.state_dict()["config"]["credit_gamma"] == model.gamma
    waiting = int(model._cbd_returns.pending.sum())
    assert store.n_observed + waiting == steps
    assert model._n_updates > 0
    buffer = io.BytesIO()
    model.save(buffer)
    loaded = type(model).load(buffer)
    assert loaded.belief_store.belief_credit == "outcome" and loaded.fusion == "evidence"
    assert loaded.belief_store.state_dict()["config"] == store.state_dict()["config"]


def test_cbddqn_learns_with_both_options() -> None:
    model = CBDDQN("MlpPolicy", "CartPole-v1", learning_starts=100, train_freq=16, **OPTIONS)
    model.learn(400)
    check_learnt(model, model.num_timesteps)


def test_cbdsac_learns_with_both_options_and_the_precision_blend() -> None:
    model = CBDSAC(
        "MlpPolicy", "Pendulum-v1", learning_starts=100, gaussian_blend="precision", **OPTIONS
    )
    model.learn(250)
    assert model.policy.actor.cbd_blend == "precision"
    check_learnt(model, model.num_timesteps)


def test_cbdppo_learns_with_both_options_and_stores_beta_k() -> None:
    model = CBDPPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=32, n_epochs=2, **OPTIONS)
    model.learn(192)
    check_learnt(model, model.num_timesteps)
    betas = model.rollout_buffer.betas
    # β_k ≤ β_t, and not all equal to β_t: the evidence of each category shows.
    assert (betas >= 0).all() and (betas <= 0.5 + 1e-6).all() and len(np.unique(betas)) > 1


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"credit_horizon": 10}, "credit_horizon applies to outcome crediting only"),
        ({"belief_credit": "best"}, "belief_credit must be one of"),
        ({"fusion": "average"}, "fusion must be one of"),
        ({"fusion_n0": 3.0}, 'fusion_n0 applies to fusion="evidence" only'),
    ],
)
def test_bad_options_are_refused(kwargs: dict[str, Any], pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        CBDDQN("MlpPolicy", "CartPole-v1", **kwargs)


def test_cbdsac_refuses_an_unknown_blend() -> None:
    with pytest.raises(ValueError, match="gaussian_blend must be one of"):
        CBDSAC("MlpPolicy", "Pendulum-v1", gaussian_blend="average")
