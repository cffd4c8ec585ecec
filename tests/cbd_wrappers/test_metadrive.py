"""The MetaDrive maps: lazy registration, the offline asset check and helper, and every map id.

The tests that run MetaDrive are skipped without the ``metadrive`` extra. They use a
state-only asset folder in a temporary directory, never MetaDrive's own folder or the network.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import cbd_wrappers.envs
from cbd_wrappers.envs import METADRIVE_MAPS, metadrive_env_id

REPO = Path(__file__).resolve().parents[2]


def test_ids_are_registered_without_importing_metadrive() -> None:
    code = (
        "import sys, gymnasium as gym, cbd_wrappers.envs\n"
        "ids = sorted(i for i in gym.registry if i.startswith('cbd/MetaDrive-'))\n"
        "print(len(ids), 'metadrive' in sys.modules, 'cbd_wrappers.envs.metadrive' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO
    )
    assert out.stdout.split() == ["8", "False", "False"]
    assert [metadrive_env_id(m) for m in METADRIVE_MAPS][0] == "cbd/MetaDrive-SROYCTRYS-v0"
    spec = gym.spec("cbd/MetaDrive-XTOC-v0")
    assert spec.kwargs == {"map": "XTOC"} and spec.max_episode_steps == 1_000
    assert cbd_wrappers.envs.one_instance_per_process("cbd/MetaDrive-XTOC-v0")
    assert not cbd_wrappers.envs.one_instance_per_process("CartPole-v1")


# ---------------------------------------------------------------- with the extra installed
@pytest.fixture(scope="module")
def md() -> Any:
    pytest.importorskip("metadrive", reason="needs the metadrive extra (metadrive-simulator)")
    from cbd_wrappers.envs import metadrive

    return metadrive


@pytest.fixture(scope="module")
def assets(md: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("metadrive_assets")
    with pytest.warns(UserWarning, match="rendering"):
        prepared = md.prepare_offline_state_only_assets(folder)
    assert prepared == folder.resolve()
    return prepared


def test_prepared_folder_passes_metadrive_check(md: Any, assets: Path) -> None:
    import metadrive.version

    assert (assets / "version.txt").read_text().strip() == metadrive.version.VERSION
    assert assets.joinpath(*md.CHECKED_TEXTURE).exists()
    assert md.is_state_only(assets)
    assert json.loads((assets / md.STATE_ONLY_MARKER).read_text())["render"]
    assert md.check_assets(assets) == assets


def test_helper_refuses_rendering(md: Any, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="real assets"):
        md.prepare_offline_state_only_assets(tmp_path, render=True)
    assert not any(tmp_path.iterdir())  # refused before writing anything


def test_helper_leaves_real_assets_alone(md: Any, tmp_path: Path) -> None:
    (tmp_path / "version.txt").write_text("0.0.1\n")
    assert md.prepare_offline_state_only_assets(tmp_path) == tmp_path.resolve()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["version.txt"]


def test_missing_assets_fail_before_metadrive_downloads(
    md: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import metadrive.engine.base_engine as base_engine

    def no_network(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("MetaDrive tried to download its assets")

    monkeypatch.setattr(base_engine, "pull_asset", no_network)
    with pytest.raises(md.MetaDriveAssetsError, match="--prepare-offline"):
        gym.make("cbd/MetaDrive-XTOC-v0", asset_dir=tmp_path / "empty")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "version.txt").write_text("0.2.0\n")
    with pytest.raises(md.MetaDriveAssetsError, match="version '0.2.0'"):
        gym.make("cbd/MetaDrive-XTOC-v0", asset_dir=tmp_path / "old")
    monkeypatch.setenv(md.ASSETS_ENV_VAR, str(tmp_path / "from-env"))
    with pytest.raises(md.MetaDriveAssetsError, match="from-env"):
        gym.make("cbd/MetaDrive-XTOC-v0")


def test_cli(md: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert md.main(["--check", "--asset-dir", str(tmp_path)]) == 1
    assert "--prepare-offline" in capsys.readouterr().err
    assert md.main(["--prepare-offline", "--asset-dir", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "rendering needs the real assets" in out.err and md.ASSETS_ENV_VAR in out.out
    assert md.main(["--check", "--asset-dir", str(tmp_path)]) == 0
    assert capsys.readouterr().out.startswith("ok:")
    assert md.main(["--list"]) == 0
    assert capsys.readouterr().out.split() == [metadrive_env_id(m) for m in METADRIVE_MAPS]


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"render_mode": "rgb_array"}, ValueError, "state-only"),
        ({"config": {"use_render": True}}, ValueError, "state-only"),
        ({"config": {"image_observation": True}}, ValueError, "state-only"),
        ({"config": {"map": "X"}}, ValueError, "keyword arguments"),
        ({"map": "XQ"}, ValueError, "block string"),
        ({"traffic_density": -0.1}, ValueError, "traffic_density"),
        ({"accident_prob": 1.5}, ValueError, "accident_prob"),
        ({"steering_dim": 1}, ValueError, "steering_dim"),
    ],
)
def test_bad_arguments(
    md: Any, assets: Path, kwargs: dict[str, Any], error: type, message: str
) -> None:
    with pytest.raises(error, match=message):
        md.MetaDriveMapEnv(**{"asset_dir": assets, **kwargs})


@pytest.mark.parametrize("blocks", METADRIVE_MAPS)
def test_every_map_constructs_and_steps(md: Any, assets: Path, blocks: str) -> None:
    env = gym.make(metadrive_env_id(blocks), asset_dir=assets)
    try:
        assert env.action_space == gym.spaces.Discrete(25)
        assert env.observation_space.dtype == np.float32
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        inner = env.unwrapped._env
        assert inner.config["map"] == blocks and not inner.config["use_render"]
        assert inner.config["traffic_density"] == 0.1 and inner.config["accident_prob"] == 0.0
        for t in range(30):
            obs, reward, terminated, truncated, info = env.step(12 if t % 2 else 22)
            assert obs.shape == env.observation_space.shape and np.isfinite(obs).all()
            assert isinstance(reward, float) and isinstance(terminated, bool)
            if terminated or truncated:
                obs, info = env.reset()
    finally:
        env.close()


def test_seeding_spaces_knobs_and_one_per_process(md: Any, assets: Path) -> None:
    env = gym.make(
        "cbd/MetaDrive-XTSC-v0",
        asset_dir=assets,
        traffic_density=0.3,
        accident_prob=0.5,
        steering_dim=3,
        throttle_dim=5,
    )
    try:
        assert env.action_space == gym.spaces.Discrete(15)
        config = env.unwrapped._env.config
        assert config["traffic_density"] == 0.3 and config["accident_prob"] == 0.5
        first, _ = env.reset(seed=7)
        env.step(4)
        again, _ = env.reset(seed=7)
        np.testing.assert_array_equal(first, again)
        with pytest.raises(ValueError, match="not in Discrete"):
            env.step(15)
        with pytest.raises(RuntimeError, match="one simulator per process"):
            gym.make("cbd/MetaDrive-XTOC-v0", asset_dir=assets)
        from gymnasium.utils.env_checker import check_env

        # The close check would make a second env in this process, which MetaDrive forbids.
        check_env(env.unwrapped, skip_render_check=True, skip_close_check=True)
    finally:
        env.close()
        env.close()  # closing twice is allowed
    env = gym.make("cbd/MetaDrive-XTOC-v0", asset_dir=assets)  # the process is free again
    env.close()


def test_cbd_dqn_runs_on_a_map(md: Any, assets: Path, tmp_path: Path) -> None:
    """``--vector-env auto`` puts each MetaDrive env in its own process (AsyncVectorEnv)."""
    from cleanrl_cbd import cbd_dqn

    args = cbd_dqn.Args(
        env_id="cbd/MetaDrive-XTOC-v0",
        env_kwargs=json.dumps({"asset_dir": str(assets)}),
        total_timesteps=400,
        num_envs=2,
        learning_starts=200,
        train_frequency=100,
        gradient_steps=8,
        batch_size=16,
        buffer_size=400,
        n_categories=4,
        cbd_warmup=100,
        eval_every=0,
        eval_episodes=2,
        output_dir=str(tmp_path),
        run_name="md",
        progress=False,
    )
    out = cbd_dqn.main(args)
    assert out["gradient_steps"] == 24 and np.isfinite(out["eval/episodic_return"])
