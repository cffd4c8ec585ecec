"""Episodes of vector envs, read from Gymnasium's vector ``RecordEpisodeStatistics`` layout
(``info["episode"]`` with its ``info["_episode"]`` mask): one metric record per finished episode,
and the evaluation loop.

Example:
    >>> import gymnasium as gym
    >>> envs = gym.make_vec("CartPole-v1", num_envs=2)
    >>> returns = first_episode_returns(envs, lambda obs: np.zeros(len(obs), np.int64), seed=0)
    >>> len(returns), all(r > 0 for r in returns)
    (2, True)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from cleanrl_cbd.utils.runlog import TRAIN_KEY, MetricLogger


class EpisodeLog:
    """Logs one point per finished episode, for every env (none dropped on a shared step), and
    keeps the last ``window`` returns for the progress bar."""

    def __init__(self, logger: MetricLogger, window: int = 20) -> None:
        self.logger = logger
        self.window = window
        self.recent: list[float] = []

    def record(self, step: int, info: Mapping[str, Any]) -> None:
        if "_episode" not in info:
            return
        for i in np.flatnonzero(info["_episode"]):
            ret = float(info["episode"]["r"][i])
            length = int(info["episode"]["l"][i])
            self.recent = (self.recent + [ret])[-self.window :]
            self.logger.log(step, {TRAIN_KEY: ret, "charts/episodic_length": length})

    @property
    def recent_mean(self) -> float:
        # Plain Python: numpy's call overhead on 20 numbers is most of a fast env's step.
        return sum(self.recent) / len(self.recent) if self.recent else float("nan")

    def postfix(self, last_eval: float) -> dict[str, str]:
        """The progress bar's text: the recent training return and the last evaluation."""
        return {"ret": f"{self.recent_mean:.1f}", "eval": f"{last_eval:.1f}"}


def first_episode_returns(
    envs: gym.vector.VectorEnv, policy: Callable[[Any], Any], seed: int | None = None
) -> list[float]:
    """Step ``envs`` with ``policy(obs) -> actions`` until every env has finished an episode.

    Returns each env's first episode return, read from the vector ``RecordEpisodeStatistics``
    layout (so the raw score, whatever reward wrappers sit inside); later episodes of envs that
    finish early are ignored. The caller bounds the episode length (``TimeLimit``). Envs
    without the statistics wrapper get one for this call.
    """
    layer: Any = envs
    while not isinstance(layer, gym.wrappers.vector.RecordEpisodeStatistics):
        if not isinstance(layer, gym.vector.VectorWrapper):
            envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
            break
        layer = layer.env
    returns = np.full(envs.num_envs, np.nan)
    obs, _ = envs.reset(seed=seed)
    while np.isnan(returns).any():
        obs, _, _, _, info = envs.step(policy(obs))
        for i in np.flatnonzero(info.get("_episode", [])):
            if np.isnan(returns[i]):
                returns[i] = info["episode"]["r"][i]
    return returns.tolist()
