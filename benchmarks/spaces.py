"""The tuning search spaces of the fair trial (benchmarks/PROTOCOL.md), as data: one function per
space, each asking an Optuna trial (or anything with its ``suggest_*`` methods) for values and
returning script flags. The space a domain's variants share is one function for all of them; CBD
variants (and Expected SARSA's softmax) add their own knobs.

Example:
    >>> SPACES["SAC"][0] is SPACES["CBDSAC"][0]  # one shared space for the domain
    True
    >>> own_knobs("CBDSAC")
    ['beta_final', 'beta_fraction', 'n_categories']
    >>> own_knobs("M-DQN"), own_knobs("CBDQ+")[len(own_knobs("CBDQ")):]
    (['munchausen_alpha', 'munchausen_tau'], ['belief_credit', 'credit_horizon', \
'credit_temperature', 'fusion', 'fusion_n0'])
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Config = dict[str, Any]
Space = Callable[[Any], Config]


def dqn_shared(trial: Any) -> Config:
    """The search space every DQN-family variant shares (PROTOCOL.md), as script flags."""
    train_frequency = trial.suggest_categorical("train_frequency", [4, 16, 64, 256])
    replay_ratio = trial.suggest_categorical("replay_ratio", [0.125, 0.25, 0.5])
    hidden = trial.suggest_categorical("hidden", [64, 128, 256])
    return {
        "learning-rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch-size": trial.suggest_categorical("batch_size", [32, 64, 128, 256]),
        "hidden-sizes": [hidden, hidden],
        "train-frequency": train_frequency,
        "gradient-steps": max(1, round(train_frequency * replay_ratio)),
        "target-network-frequency": trial.suggest_categorical("target_network", [32, 128, 512]),
        "exploration-fraction": trial.suggest_float("exploration_fraction", 0.05, 0.5),
        "end-e": trial.suggest_float("end_e", 0.01, 0.1),
        "anneal-lr": trial.suggest_categorical("anneal_lr", [False, True]),
    }


def softmax_temperature(trial: Any) -> Config:
    """A softmax target's temperature: start log-uniform in [0.01, 1], final = start / 10."""
    start = trial.suggest_float("temperature_start", 0.01, 1.0, log=True)
    return {"temperature-start": start, "temperature-final": start / 10.0}


def cbdq_knobs(trial: Any) -> Config:
    """CBDQ's own knobs: β limit and schedule length, categories, smoothing (and temperature)."""
    config: Config = {
        "beta-final": trial.suggest_float("beta_final", 0.01, 0.9),
        "beta-fraction": trial.suggest_float("beta_fraction", 0.1, 1.0),
        "n-categories": trial.suggest_categorical("n_categories", [4, 8, 16, 32]),
        "smoothing": trial.suggest_categorical("smoothing", ["max", "softmax"]),
    }
    if config["smoothing"] == "softmax":
        config.update(softmax_temperature(trial))
    return config


def credit_and_fusion(trial: Any) -> Config:
    """The CBD+ options (PROTOCOL.md, "Beyond the paper"): crediting by frequency or by outcome
    (then its horizon and temperature), fusion fixed or by evidence (then its n₀). The library's
    defaults stand for what a choice does not use, so the choice (frequency, fixed) is CBD's."""
    config: Config = {"belief-credit": trial.suggest_categorical("belief_credit", CREDITS)}
    if config["belief-credit"] == "outcome":
        config["credit-horizon"] = trial.suggest_categorical("credit_horizon", [25, 100, 400])
        config["credit-temperature"] = trial.suggest_float("credit_temperature", 0.3, 3.0, log=True)
    config["fusion"] = trial.suggest_categorical("fusion", FUSIONS)
    if config["fusion"] == "evidence":
        config["fusion-n0"] = trial.suggest_float("fusion_n0", 1.0, 1000.0, log=True)
    return config


# The option without knobs first: a name recorder (:func:`own_knobs`) takes the last choice.
CREDITS = ["frequency", "outcome"]
FUSIONS = ["fixed", "evidence"]


def cbdq_plus_knobs(trial: Any) -> Config:
    """CBDQ+'s own knobs: CBDQ's exactly, then crediting and fusion."""
    return {**cbdq_knobs(trial), **credit_and_fusion(trial)}


def munchausen_knobs(trial: Any) -> Config:
    """M-DQN's own knobs: α uniform in [0.5, 0.99], τ log-uniform in [0.003, 0.3] (l₀ = −1,
    the script's default, is not tuned)."""
    return {
        "munchausen-alpha": trial.suggest_float("munchausen_alpha", 0.5, 0.99),
        "munchausen-tau": trial.suggest_float("munchausen_tau", 0.003, 0.3, log=True),
    }


def sac_shared(trial: Any) -> Config:
    """The search space SAC and CBDSAC share (PROTOCOL.md)."""
    return {
        "policy-lr": trial.suggest_float("policy_lr", 1e-4, 1e-3, log=True),
        "q-lr": trial.suggest_float("q_lr", 3e-4, 3e-3, log=True),
        "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02]),
        "batch-size": trial.suggest_categorical("batch_size", [128, 256]),
    }


def cbdsac_knobs(trial: Any) -> Config:
    """CBDSAC's own knobs: β limit and schedule length, categories."""
    return {
        "beta-final": trial.suggest_float("beta_final", 0.01, 0.5),
        "beta-fraction": trial.suggest_float("beta_fraction", 0.1, 1.0),
        "n-categories": trial.suggest_categorical("n_categories", [4, 8, 16, 32]),
    }


def cbdsac_plus_knobs(trial: Any) -> Config:
    """CBDSAC+'s own knobs: CBDSAC's, crediting and fusion, and the Gaussian blend."""
    return {
        **cbdsac_knobs(trial),
        **credit_and_fusion(trial),
        "gaussian-blend": trial.suggest_categorical("gaussian_blend", ["moment", "precision"]),
    }


def _none(trial: Any) -> Config:
    return {}


# variant -> (shared space, own knobs); the shared space is the same function for a domain.
SPACES: dict[str, tuple[Space, Space]] = {
    "DQN": (dqn_shared, _none),
    "Double DQN": (dqn_shared, _none),
    "Expected SARSA": (dqn_shared, softmax_temperature),
    "CBDQ": (dqn_shared, cbdq_knobs),
    "CBDQ+": (dqn_shared, cbdq_plus_knobs),
    "M-DQN": (dqn_shared, munchausen_knobs),
    "SAC": (sac_shared, _none),
    "CBDSAC": (sac_shared, cbdsac_knobs),
    "CBDSAC+": (sac_shared, cbdsac_plus_knobs),
}


def suggest(trial: Any, variant: str) -> Config:
    """The trial's configuration of ``variant``: the shared space, then the variant's knobs."""
    shared, own = SPACES[variant]
    return {**shared(trial), **own(trial)}


class _NameRecorder:
    """A stand-in for an Optuna trial that records the names a search space asks for.

    Categorical choices take their last option, so a space's conditional knobs (CBDQ's softmax
    temperature) are asked for too."""

    def __init__(self) -> None:
        self.names: list[str] = []

    def suggest_float(self, name: str, low: float, high: float, **_: Any) -> float:
        self.names.append(name)
        return low

    def suggest_int(self, name: str, low: int, high: int, **_: Any) -> int:
        self.names.append(name)
        return low

    def suggest_categorical(self, name: str, choices: Any) -> Any:
        self.names.append(name)
        return list(choices)[-1]


def own_knobs(variant: str) -> list[str]:
    """The names of the tuned ``variant``'s own knobs: searched on top of the shared space."""
    recorder = _NameRecorder()
    SPACES[variant][1](recorder)
    return recorder.names
