"""The carracing and metadrive suites as declared, and the pixel-overhead helper."""

from __future__ import annotations

import shlex

import pytest
import tyro

from benchmarks import pixel_overhead, suites
from cbd_wrappers.envs import METADRIVE_MAPS, metadrive_env_id
from cleanrl_cbd import cbd_dqn


@pytest.mark.parametrize("name", ["carracing", "metadrive"])
def test_pixel_and_driving_suites(name: str) -> None:
    suite = suites.SUITES[name]
    assert [v.name for v in suite.variants] == ["CBDQ", "DQN"] and suite.cbd == "CBDQ"
    assert suite.seeds == (0, 1, 2)
    runs = suite.runs()
    assert len(runs) == 2 * 3 * len(suite.envs)
    for run in runs:
        command = run.command("python", "/runs")
        assert command[1] == suites.DQN_SCRIPT
        # The runner hands the list to subprocess as is; the script's parser gets every flag,
        # and the dry run's shell quoting round-trips.
        args = tyro.cli(cbd_dqn.Args, args=command[2:])
        assert args.env_id == run.env.env_id and args.cbd == (run.variant.name == "CBDQ")
        cbd_dqn.check_args(args)
        assert shlex.split(shlex.join(command)) == command
    if name == "carracing":
        assert [e.env_id for e in suite.envs] == ["CarRacing-v3"]
        assert cbd_dqn.parse_env_kwargs(args.env_kwargs) == {"continuous": False}
        # The suite's own learning rate and batch come after COMPACT_DQN_ARGS and win.
        assert (args.learning_rate, args.batch_size, args.num_envs) == (2.5e-4, 32, 4)
    else:
        assert [e.env_id for e in suite.envs] == [metadrive_env_id(m) for m in METADRIVE_MAPS]
        assert (args.hidden_sizes, args.gradient_steps, args.anneal_lr) == ((64, 64), 64, True)


def test_classic_suite_uses_the_defaults_except_on_lunarlander() -> None:
    defaults = cbd_dqn.Args()
    for run in suites.SUITES["classic"].runs():
        args = tyro.cli(cbd_dqn.Args, args=run.command("python", "/runs")[2:])
        assert args.double == (run.variant.name == "Double DQN")
        if run.env.env_id == "LunarLander-v3":
            assert (args.num_envs, args.hidden_sizes, args.learning_rate) == (4, (64, 64), 1e-3)
            assert (args.gradient_steps, args.target_network_frequency, args.anneal_lr) == (
                64,
                64,
                True,
            )
        else:
            assert (args.num_envs, args.hidden_sizes, args.learning_rate) == (
                defaults.num_envs,
                defaults.hidden_sizes,
                defaults.learning_rate,
            )
            assert args.gradient_steps == defaults.gradient_steps


def test_pixel_overhead_runs(capsys: pytest.CaptureFixture[str]) -> None:
    lookup, update = pixel_overhead.measure(batch=4, repeats=2, n_categories=4)
    assert 0 < lookup and 0 < update
    assert pixel_overhead.main(["--batch", "4", "--repeats", "2"]) in (0, 1)
    out = capsys.readouterr().out
    assert "categorize + prior_torch" in out and "lookup / update" in out
    with pytest.raises(SystemExit):
        pixel_overhead.main(["--repeats", "0"])
