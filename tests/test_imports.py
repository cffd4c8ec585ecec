"""Start-up: scikit-learn (about a second to import) loads with the first store, not the package:
a run without CBD never pays it, and a run with CBD pays it before its training loop."""

from __future__ import annotations

import subprocess
import sys

_SNIPPET = """
import sys
import numpy as np
import cleanrl_cbd.cbd_dqn, cleanrl_cbd.cbd_sac_continuous, cleanrl_cbd.cbd_ppo_atari
from cbd_wrappers import BeliefStore
from gymnasium import spaces
before = "sklearn" in sys.modules
store = BeliefStore(spaces.Box(-1, 1, (3,)), spaces.Discrete(2), n_categories=2, warmup=8, seed=0)
built = "sklearn" in sys.modules
store.observe(np.random.default_rng(0).uniform(-1, 1, (8, 3)), np.zeros(8, dtype=np.int64))
print(before, built, store.categories_used > 0)
"""


def test_scripts_and_library_import_without_scikit_learn() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _SNIPPET], capture_output=True, text=True, check=True, timeout=120
    ).stdout.split()
    assert out == ["False", "True", "True"], out
