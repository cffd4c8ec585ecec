"""Munchausen DQN (``cbd_dqn.py --no-cbd --munchausen``): the target against hand-computed
values, its soft-DQN (α = 0) and DQN (τ → 0) limits, a tiny real run that is deterministic,
and bad flags refused before anything is written."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from cleanrl_cbd import cbd_dqn
from cleanrl_cbd.cbd_dqn import munchausen_target


def test_target_by_hand() -> None:
    # τ = 0.5, α = 0.6, l₀ = −0.5, γ = 0.9; two actions, two rows.
    # Row 0: Q⁻(s) = [0, 0] → π(·|s) = [1/2, 1/2]; a = 0: τ ln π = −0.5 ln 2 ≈ −0.3466 > l₀,
    #   so the bonus is 0.6 · (−0.5 ln 2) = −0.3 ln 2. Q⁻(s') = [1, 1] → π(·|s') = [1/2, 1/2]
    #   and Σ π (Q − τ ln π) = 1 + 0.5 ln 2. r = 1, not terminated:
    #   y = 1 − 0.3 ln 2 + 0.9 (1 + 0.5 ln 2) = 1.9 + 0.15 ln 2 ≈ 2.003972.
    # Row 1: Q⁻(s) = [0.5 ln 3, 0] → Q/τ = [ln 3, 0] → π(·|s) = [3/4, 1/4]; a = 1:
    #   τ ln π = 0.5 ln(1/4) = −ln 2 ≈ −0.693 < l₀: the clip binds, bonus = 0.6 · (−0.5) = −0.3.
    #   Terminated, so Q⁻(s') = [2, 0] is not used. r = 0.5: y = 0.5 − 0.3 = 0.2.
    # (Clipping ln π before multiplying by τ would give row 0 a bonus of 0.6 · 0.5 · (−0.5).)
    q_now = torch.tensor([[0.0, 0.0], [0.5 * math.log(3.0), 0.0]])
    q_next = torch.tensor([[1.0, 1.0], [2.0, 0.0]])
    actions = torch.tensor([[0], [1]])
    rewards = torch.tensor([1.0, 0.5])
    not_done = torch.tensor([1.0, 0.0])
    y = munchausen_target(q_now, actions, rewards, not_done, q_next, 0.9, 0.6, 0.5, -0.5)
    expected = torch.tensor([1.9 + 0.15 * math.log(2.0), 0.2])
    torch.testing.assert_close(y, expected, rtol=0, atol=1e-6)


def random_batch(seed: int) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return dict(
        q_now=torch.randn(16, 4, generator=gen),
        actions=torch.randint(0, 4, (16, 1), generator=gen),
        rewards=torch.randn(16, generator=gen),
        not_done=(torch.rand(16, generator=gen) > 0.3).float(),
        q_next=torch.randn(16, 4, generator=gen),
    )


def test_alpha_zero_is_soft_dqn() -> None:
    b = random_batch(0)
    tau = 0.3
    y = munchausen_target(**b, gamma=0.99, alpha=0.0, tau=tau, clip=-1.0)
    pi = torch.exp(b["q_next"] / tau)
    pi = pi / pi.sum(dim=1, keepdim=True)
    soft_value = (pi * (b["q_next"] - tau * torch.log(pi))).sum(dim=1)
    torch.testing.assert_close(y, b["rewards"] + 0.99 * b["not_done"] * soft_value)


def test_small_tau_and_alpha_zero_approach_the_dqn_target() -> None:
    b = random_batch(1)
    y = munchausen_target(**b, gamma=0.99, alpha=0.0, tau=1e-4, clip=-1.0)
    dqn = b["rewards"] + 0.99 * b["not_done"] * b["q_next"].max(dim=1).values
    # The soft value exceeds the max by at most τ ln A ≈ 1.4e-4; float32 adds ~1e-6.
    assert torch.isfinite(y).all()
    torch.testing.assert_close(y, dqn, rtol=0, atol=2e-4)


def tiny_args(tmp_path: Path, **overrides: Any) -> cbd_dqn.Args:
    """Crosses learning_starts (500) and makes 210 gradient updates (ten target copies)."""
    kwargs: dict[str, Any] = dict(
        env_id="CartPole-v1",
        cbd=False,
        munchausen=True,
        total_timesteps=1_500,
        learning_starts=500,
        train_frequency=50,
        gradient_steps=10,
        log_every=50,
        target_network_frequency=20,
        batch_size=32,
        buffer_size=2_000,
        hidden_sizes=(32, 32),
        eval_every=0,
        eval_episodes=2,
        seed=5,
        output_dir=str(tmp_path),
        run_name="run",
        progress=False,
    )
    kwargs.update(overrides)
    return cbd_dqn.Args(**kwargs)


def values(run_dir: str, key: str) -> list[float]:
    with open(Path(run_dir) / "metrics.jsonl", encoding="utf-8") as fh:
        return [r[key] for r in map(json.loads, fh) if key in r]


KEYS = ("losses/td_loss", "losses/q_values", "charts/episodic_return", "eval/episodic_return")


def test_tiny_run_is_deterministic_and_differs_from_dqn(tmp_path: Path) -> None:
    a = cbd_dqn.main(tiny_args(tmp_path, run_name="a"))
    assert a["gradient_steps"] == 210  # phases at steps 500, 550, ..., 1500
    assert math.isfinite(a["eval/episodic_return"])
    assert all(math.isfinite(v) for v in values(a["run_dir"], "losses/td_loss"))
    b = cbd_dqn.main(tiny_args(tmp_path, run_name="b"))
    for key in KEYS:
        assert values(a["run_dir"], key) == values(b["run_dir"], key), key
    dqn = cbd_dqn.main(tiny_args(tmp_path, run_name="dqn", munchausen=False))
    assert values(a["run_dir"], "losses/td_loss") != values(dqn["run_dir"], "losses/td_loss")


def test_its_flags_without_munchausen_are_accepted_and_unused() -> None:
    args = cbd_dqn.Args(munchausen_alpha=5.0, munchausen_tau=0.0, munchausen_clip=1.0)
    cbd_dqn.check_args(args)  # CBDQ with the Munchausen flags unused: nothing to refuse


def refuse(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], flags: list[str], out: Path
) -> str:
    """As tests/test_cli_bad_inputs.py: exit 2, one stderr line, ``main`` never called, no
    ``out`` folder; returns the line."""
    called: list[object] = []
    monkeypatch.setattr(cbd_dqn, "main", called.append)
    monkeypatch.setattr(sys, "argv", ["cbd_dqn.py", *flags, "--output-dir", str(out)])
    with pytest.raises(SystemExit) as exc:
        cbd_dqn.run_cli()
    captured = capsys.readouterr()
    assert exc.value.code == 2 and not called
    assert captured.err.endswith("\n") and captured.err.count("\n") == 1, captured.err
    assert not out.exists()
    return captured.err.rstrip("\n")


M = ["--no-cbd", "--munchausen"]
BAD = [
    (["--munchausen"], "--munchausen needs --no-cbd"),
    (["--cbd", "--munchausen"], "--munchausen needs --no-cbd"),
    ([*M, "--double"], "--munchausen is incompatible with --double"),
    ([*M, "--smoothing", "softmax"], "--smoothing must stay max"),
    ([*M, "--munchausen-alpha", "1.5"], "--munchausen-alpha must be in [0, 1], got 1.5"),
    ([*M, "--munchausen-tau", "0"], "--munchausen-tau must be > 0, got 0.0"),
    ([*M, "--munchausen-tau", "nan"], "--munchausen-tau must be > 0, got nan"),
    ([*M, "--munchausen-clip", "0.5"], "--munchausen-clip (l₀) must be finite and < 0, got 0.5"),
    ([*M, "--munchausen-clip", "0"], "--munchausen-clip (l₀) must be finite and < 0, got 0.0"),
]


@pytest.mark.parametrize(("flags", "message"), BAD, ids=[" ".join(f) for f, _ in BAD])
def test_bad_flags_are_one_line(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    flags: list[str],
    message: str,
) -> None:
    line = refuse(monkeypatch, capsys, flags, tmp_path / "runs")
    assert line.startswith("error: ") and message in line, line
