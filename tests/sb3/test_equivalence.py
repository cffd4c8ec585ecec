"""With CBD off, each class trains bit-identical parameters to its SB3 parent (same seed).

The store is still built and fed (it draws from no global RNG), and CBDDQN's target still goes
through the belief expectation: with β = 0 and the ``max`` smoothing it is exactly the max.
"""

from __future__ import annotations

from typing import Any

import pytest
import torch as th
from stable_baselines3 import DQN, PPO, SAC
from stable_baselines3.common.env_util import make_vec_env

from cbd_wrappers.sb3 import CBDDQN, CBDPPO, CBDSAC

OFF = {"beta_start": 0.0, "beta_final": 0.0, "store_kwargs": {"warmup": 64, "refit_every": 200}}


def train(cls: type, env_id: str, n_envs: int, steps: int, **kwargs: Any) -> Any:
    env = make_vec_env(env_id, n_envs=n_envs, seed=7)
    model = cls("MlpPolicy", env, seed=7, **kwargs)
    return model.learn(steps)


def assert_same_parameters(a: Any, b: Any) -> None:
    sa, sb = a.policy.state_dict(), b.policy.state_dict()
    assert sa.keys() == sb.keys()
    different = [k for k in sa if not th.equal(sa[k], sb[k])]
    assert not different, f"parameters differ: {different}"


DQN_KW = {
    "learning_starts": 100,
    "batch_size": 32,
    "buffer_size": 2_000,
    "target_update_interval": 50,
    "train_freq": 4,
    "policy_kwargs": {"net_arch": [32, 32]},
}


@pytest.mark.parametrize("n_envs", [1, 4])
def test_cbddqn_off_equals_dqn(n_envs: int) -> None:
    base = train(DQN, "CartPole-v1", n_envs, 600, **DQN_KW)
    cbd = train(CBDDQN, "CartPole-v1", n_envs, 600, smoothing="max", **OFF, **DQN_KW)
    assert cbd.belief_store.fitted, "the store should have been fed"
    assert_same_parameters(base, cbd)


def test_cbddqn_on_differs_from_dqn() -> None:
    # The check above is not vacuous: with β > 0 the same run ends elsewhere.
    base = train(DQN, "CartPole-v1", 1, 600, **DQN_KW)
    on = {**OFF, "beta_start": 0.5, "beta_final": 0.5}
    cbd = train(CBDDQN, "CartPole-v1", 1, 600, smoothing="max", **on, **DQN_KW)
    with pytest.raises(AssertionError):
        assert_same_parameters(base, cbd)


SAC_KW = {
    "learning_starts": 100,
    "batch_size": 32,
    "buffer_size": 2_000,
    "policy_kwargs": {"net_arch": [32, 32]},
}


def test_cbdsac_off_equals_sac() -> None:
    base = train(SAC, "Pendulum-v1", 1, 400, **SAC_KW)
    cbd = train(CBDSAC, "Pendulum-v1", 1, 400, **OFF, **SAC_KW)
    assert cbd.belief_store.fitted
    assert_same_parameters(base, cbd)
    assert th.equal(base.log_ent_coef, cbd.log_ent_coef)


PPO_KW = {"n_steps": 128, "batch_size": 64, "n_epochs": 2, "policy_kwargs": {"net_arch": [32]}}


@pytest.mark.parametrize("n_envs", [1, 4])
def test_cbdppo_off_equals_ppo(n_envs: int) -> None:
    kw = {**PPO_KW, "n_steps": 128 // n_envs}
    base = train(PPO, "CartPole-v1", n_envs, 512, **kw)
    cbd = train(CBDPPO, "CartPole-v1", n_envs, 512, **OFF, **kw)
    assert cbd.belief_store.n_observed == cbd.num_timesteps
    assert_same_parameters(base, cbd)
