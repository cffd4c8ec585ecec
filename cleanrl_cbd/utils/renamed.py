"""Flags renamed so that one knob has one name in every script.

The old names still parse for one release: they are hidden from ``--help`` and each use prints
a note (``cleanrl_cbd.utils.cli``), and a checkpoint written under an old name resumes with the
new one (``cleanrl_cbd.checkpoint``). Each entry maps a script's old field name to the new one.

Example:
    >>> old_flags("cbd_ppo_atari")["--warmup"]
    '--cbd-warmup'
"""

from __future__ import annotations

RENAMED: dict[str, dict[str, str]] = {
    "cbd_sac_continuous": {
        "belief_warmup": "cbd_warmup",
        "belief_refit_every": "cbd_refit_every",
        "belief_forgetting": "cbd_decay",
        "belief_var_floor": "cbd_var_floor",
        "belief_flush_every": "cbd_flush_every",
    },
    "cbd_ppo_atari": {
        "warmup": "cbd_warmup",
        "refit_every": "cbd_refit_every",
        "decay": "cbd_decay",
        "alpha0": "cbd_alpha0",
    },
}


# Flags of one script that another script has, with what applies instead (a clear error, not
# tyro's "unrecognized option").
_FREQUENCIES = (
    "its beliefs are action frequencies over discrete actions, with no variance: --cbd-alpha0 "
    "(their Dirichlet pseudo-count) sets their prior"
)
_NO_GAUSSIANS = (
    "its beliefs are action frequencies, fused by eq. 7's mixture: only cbd_sac_continuous "
    "fuses two Gaussians"
)
NOT_HERE: dict[str, dict[str, str]] = {
    "cbd_sac_continuous": {
        "--cbd-alpha0": "its beliefs are Gaussians over continuous actions, with no Dirichlet "
        "pseudo-count: --cbd-prior-var and --cbd-var-floor set their prior",
    },
    "cbd_dqn": {
        "--cbd-prior-var": _FREQUENCIES,
        "--cbd-var-floor": _FREQUENCIES,
        "--gaussian-blend": _NO_GAUSSIANS,
    },
    "cbd_ppo_atari": {
        "--cbd-prior-var": _FREQUENCIES,
        "--cbd-var-floor": _FREQUENCIES,
        "--gaussian-blend": _NO_GAUSSIANS,
    },
}


def as_flag(field: str) -> str:
    """``cbd_warmup`` -> ``--cbd-warmup``."""
    return "--" + field.replace("_", "-")


def old_flags(script: str) -> dict[str, str]:
    """``{old flag: new flag}`` of ``script`` (empty for a script that renamed nothing)."""
    return {as_flag(old): as_flag(new) for old, new in RENAMED.get(script, {}).items()}


def rename_config(config: dict[str, object], script: str) -> dict[str, object]:
    """A stored config (``config.json``, a checkpoint's manifest) with the new field names.

    Example:
        >>> rename_config({"warmup": 64, "seed": 1}, "cbd_ppo_atari")
        {'cbd_warmup': 64, 'seed': 1}
    """
    renamed = RENAMED.get(script, {})
    return {renamed.get(key, key): value for key, value in config.items()}
