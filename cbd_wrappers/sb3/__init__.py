"""CBD-RL algorithms for Stable-Baselines3: drop-in subclasses of DQN, SAC and PPO.

Example:
    >>> from cbd_wrappers.sb3 import CBDDQN
    >>> model = CBDDQN("MlpPolicy", "CartPole-v1", learning_starts=50, seed=0).learn(100)

Each class takes its parent's arguments plus the CBD knobs (``n_categories``, ``beta_start``,
``beta_final``, ``beta_fraction``, ``beta_schedule``, ``belief_forgetting``, ``store_kwargs``,
``threads``; CBDDQN also ``smoothing``, ``temperature`` and ``prior_state``).
``model.belief_store`` is the :class:`cbd_wrappers.BeliefStore`; ``save``/``load`` carry it
inside the SB3 archive. ``"MlpPolicy"``, ``"CnnPolicy"`` and ``"MultiInputPolicy"`` (``Dict``
observations) are accepted. ``threads`` (default 1) is torch's intra-op thread count while
``learn`` runs, restored afterwards (``None`` leaves torch alone).
"""

from cbd_wrappers.sb3.dqn import CBDDQN
from cbd_wrappers.sb3.ppo import (
    CBDPPO,
    CBDActorCriticCnnPolicy,
    CBDActorCriticPolicy,
    CBDDictRolloutBuffer,
    CBDMultiInputActorCriticPolicy,
    CBDRolloutBuffer,
)
from cbd_wrappers.sb3.sac import (
    CBDSAC,
    CBDActor,
    CBDSACCnnPolicy,
    CBDSACMultiInputPolicy,
    CBDSACPolicy,
)

__all__ = [
    "CBDDQN",
    "CBDPPO",
    "CBDSAC",
    "CBDActor",
    "CBDActorCriticCnnPolicy",
    "CBDActorCriticPolicy",
    "CBDDictRolloutBuffer",
    "CBDMultiInputActorCriticPolicy",
    "CBDRolloutBuffer",
    "CBDSACCnnPolicy",
    "CBDSACMultiInputPolicy",
    "CBDSACPolicy",
]
