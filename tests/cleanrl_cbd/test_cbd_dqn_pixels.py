"""CBDQ on image observations: preprocessing, the Nature CNN, uint8 replay, pixel categories."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from cbd_wrappers import BeliefStore, PixelFeaturizer
from cleanrl_cbd import cbd_dqn

IMAGE_ENV = "CbdTestImage-v0"


class ImageEnv(gym.Env):
    """A bright column on a dark (30, 40, 3) frame; move it onto the goal column 0.

    Actions: 0 left, 1 stay, 2 right. Reward 1 and termination on the goal; the time limit of
    the registration truncates the rest. Cheap enough for many steps in a test.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, n_positions: int = 8, channels: int = 3, render_mode: str | None = None):
        self.n_positions = n_positions
        self.render_mode = render_mode
        shape = (30, 40) if channels == 0 else (30, 40, channels)
        self.observation_space = gym.spaces.Box(0, 255, shape, np.uint8)
        self.action_space = gym.spaces.Discrete(3)

    def _frame(self) -> np.ndarray:
        frame = np.zeros(self.observation_space.shape, np.uint8)
        width = 40 // self.n_positions
        frame[:, self.x * width : (self.x + 1) * width] = 255
        return frame

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = int(self.np_random.integers(1, self.n_positions))
        return self._frame(), {}

    def step(self, action: int):
        self.x = int(np.clip(self.x + int(action) - 1, 0, self.n_positions - 1))
        done = self.x == 0
        return self._frame(), float(done), done, False, {}

    def render(self) -> np.ndarray:
        return self._frame()


@pytest.fixture(autouse=True)
def image_env() -> Iterator[None]:
    gym.register(IMAGE_ENV, entry_point=ImageEnv, max_episode_steps=20)
    yield
    gym.registry.pop(IMAGE_ENV)


def tiny_args(tmp_path: Path, **overrides: Any) -> cbd_dqn.Args:
    """Crosses learning_starts (100) and makes 20 CNN updates on the image env in seconds."""
    kwargs: dict[str, Any] = dict(
        env_id=IMAGE_ENV,
        total_timesteps=300,
        num_envs=2,
        learning_starts=100,
        train_frequency=50,
        log_every=50,  # a record every phase
        gradient_steps=4,
        target_network_frequency=4,
        batch_size=8,
        buffer_size=200,
        n_categories=4,
        cbd_warmup=64,
        cbd_refit_every=200,
        beta_start=0.2,
        beta_final=0.5,
        eval_every=0,
        eval_episodes=2,
        seed=5,
        output_dir=str(tmp_path),
        run_name="run",
        progress=False,
    )
    kwargs.update(overrides)
    return cbd_dqn.Args(**kwargs)


def values(run_dir: str | Path, key: str) -> list[float]:
    with open(Path(run_dir) / "metrics.jsonl", encoding="utf-8") as fh:
        return [r[key] for r in map(json.loads, fh) if key in r]


class Captured:
    """Records the replay buffer and the belief store that ``cbd_dqn.main`` builds."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.buffers: list[cbd_dqn.ReplayBuffer] = []
        self.stores: list[BeliefStore] = []
        captured = self

        class Buffer(cbd_dqn.ReplayBuffer):
            def __init__(self, *args: Any, **kwargs: Any) -> None:
                super().__init__(*args, **kwargs)
                self.allocated = (self.obs, self.next_obs, self.obs.nbytes + self.next_obs.nbytes)
                captured.buffers.append(self)

        make_store = cbd_dqn.cli.make_store

        def recorded(*args: Any, **kwargs: Any) -> Any:
            store, pairs = make_store(*args, **kwargs)
            captured.stores.append(store)
            return store, pairs

        monkeypatch.setattr(cbd_dqn, "ReplayBuffer", Buffer)
        monkeypatch.setattr(cbd_dqn.cli, "make_store", recorded)


@pytest.mark.parametrize(
    "env_kwargs", [{}, {"channels": 1}, {"channels": 0}], ids=["rgb", "hw1", "hw"]
)
def test_images_become_grayscale_84x84_frame_stacks(env_kwargs: dict[str, Any]) -> None:
    env = cbd_dqn.make_env(IMAGE_ENV, 0, 0, env_kwargs)()
    assert env.observation_space == gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8 and obs.max() == 255
    env.close()
    two = cbd_dqn.make_env(IMAGE_ENV, 0, 0, env_kwargs, frame_stack=2)()
    assert two.observation_space.shape == (2, 84, 84)


def test_unsupported_image_layout_is_a_clear_error() -> None:
    with pytest.raises(TypeError, match=r"\(H, W, 3\)"):
        cbd_dqn.make_env(IMAGE_ENV, 0, 0, {"channels": 4})()


def test_vector_observations_are_not_preprocessed() -> None:
    env = cbd_dqn.make_env("CartPole-v1", 0, 0)()
    assert env.observation_space.shape == (4,)
    assert not cbd_dqn.QNetwork(env.observation_space, 2).pixels


def test_nature_cnn_layers_and_heads() -> None:
    space = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    net = cbd_dqn.QNetwork(space, 5)
    convs = [m for m in net.body if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (32, (8, 8), (4, 4)),
        (64, (4, 4), (2, 2)),
        (64, (3, 3), (1, 1)),
    ]
    fc = [m for m in net.body if isinstance(m, torch.nn.Linear)]
    assert [(f.in_features, f.out_features) for f in fc] == [(64 * 7 * 7, 512)]
    frames = torch.randint(0, 256, (3, 4, 84, 84), dtype=torch.uint8)
    assert net(frames).shape == (3, 5)
    # The input is scaled by 1/255 inside the network: the replay buffer stays uint8.
    with torch.no_grad():
        scaled = net.head(net.body(frames.float() / 255.0))
        np.testing.assert_array_equal(net(frames).numpy(), scaled.numpy())
    dueling = cbd_dqn.QNetwork(space, 5, dueling=True)
    assert dueling(frames).shape == (3, 5) and dueling.value.in_features == 512


@pytest.mark.parametrize(
    "mode",
    [{}, {"dueling": True, "double": True}, {"cbd": False}, {"explore": "belief"}],
    ids=["cbdq", "double-dueling", "dqn", "explore-belief"],
)
def test_tiny_pixel_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: dict[str, Any]
) -> None:
    captured = Captured(monkeypatch)
    out = cbd_dqn.main(tiny_args(tmp_path, **mode))
    assert out["gradient_steps"] == 20  # phases at steps 100, 150, ..., 300
    losses = values(out["run_dir"], "losses/td_loss")
    assert len(losses) == 5 and np.isfinite(losses).all()
    assert np.isfinite(out["eval/episodic_return"])
    (rb,) = captured.buffers
    # uint8 frame stacks, allocated once: the arrays and their size never change.
    assert rb.obs.dtype == np.uint8 and rb.next_obs.dtype == np.uint8
    assert rb.obs.shape == rb.next_obs.shape == (200, 4, 84, 84)
    assert rb.allocated[0] is rb.obs and rb.allocated[1] is rb.next_obs
    assert rb.allocated[2] == rb.obs.nbytes + rb.next_obs.nbytes == 2 * 200 * 4 * 84 * 84
    assert rb.full  # 300 transitions went into 200 slots
    assert rb.obs[:, -1].max() == 255  # real frames, not zeros
    if mode.get("cbd", True):
        (store,) = captured.stores
        assert isinstance(store.ccf.featurizer, PixelFeaturizer)
        assert values(out["run_dir"], "cbd/categories_used")[-1] > 1
    else:
        assert not captured.stores


def test_pixel_run_is_deterministic(tmp_path: Path) -> None:
    a = cbd_dqn.main(tiny_args(tmp_path, run_name="a", explore="belief"))
    b = cbd_dqn.main(tiny_args(tmp_path, run_name="b", explore="belief"))
    for key in ("losses/td_loss", "charts/episodic_return", "eval/episodic_return"):
        assert values(a["run_dir"], key) == values(b["run_dir"], key)


def test_cbd_with_beta_zero_is_dqn_on_pixels(tmp_path: Path) -> None:
    cbd = cbd_dqn.main(tiny_args(tmp_path, run_name="cbd", beta_start=0.0, beta_final=0.0))
    dqn = cbd_dqn.main(tiny_args(tmp_path, run_name="dqn", cbd=False))
    assert values(cbd["run_dir"], "losses/td_loss") == values(dqn["run_dir"], "losses/td_loss")


def test_store_categorises_uint8_frame_stacks(rng: np.random.Generator) -> None:
    """The store picks the pixel featuriser for 4×84×84 uint8 stacks and separates scenes."""
    space = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    store = BeliefStore(space, gym.spaces.Discrete(5), n_categories=2, warmup=64, seed=0)
    assert isinstance(store.ccf.featurizer, PixelFeaturizer)
    dark = rng.integers(0, 40, (32, 4, 84, 84), dtype=np.uint8)
    bright = rng.integers(200, 256, (32, 4, 84, 84), dtype=np.uint8)
    frames = np.concatenate([dark, bright])
    store.observe(frames, np.r_[np.zeros(32, np.int64), np.full(32, 4)])
    k = store.categorize(frames)
    assert k.dtype == np.int64 and k.shape == (64,)
    assert len(set(k[:32])) == 1 and len(set(k[32:])) == 1 and k[0] != k[-1]
    prior = store.prior(k)
    assert prior.shape == (64, 5)
    np.testing.assert_allclose(prior.sum(axis=1), 1.0, rtol=1e-6)
    assert prior[0].argmax() == 0 and prior[-1].argmax() == 4


def test_save_load_evaluate_pixels(tmp_path: Path) -> None:
    """The model remembers its env kwargs and frame stack; eval-only rebuilds the same env."""
    args = tiny_args(
        tmp_path, save_model=True, dueling=True, env_kwargs='{"n_positions": 5}', frame_stack=3
    )
    out = cbd_dqn.main(args)
    model = Path(out["run_dir"]) / "model.pt"
    meta = torch.load(model, weights_only=True)["meta"]
    assert meta["env_kwargs"] == {"n_positions": 5} and meta["frame_stack"] == 3
    # --eval-only rebuilds the env from the model's meta (no --env-kwargs or --frame-stack given).
    summary = cbd_dqn.main(
        tiny_args(tmp_path, run_name="ev", eval_only=True, load_model=str(model))
    )
    assert summary["eval/episodic_return"] == pytest.approx(out["eval/episodic_return"])
    frames = gym.spaces.Box(0, 255, (3, 84, 84), np.uint8)
    store = BeliefStore.load(Path(out["run_dir"]) / "beliefs.npz", frames, gym.spaces.Discrete(3))
    assert isinstance(store.ccf.featurizer, PixelFeaturizer)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{continuous: false}", "JSON object"),
        ("[1, 2]", "JSON object"),
        ('{"render_mode": "human"}', "render_mode"),
    ],
)
def test_bad_env_kwargs(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        cbd_dqn.main(tiny_args(tmp_path, env_kwargs=text))


def test_bad_frame_stack(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--frame-stack"):
        cbd_dqn.main(tiny_args(tmp_path, frame_stack=0))


def test_env_kwargs_survive_the_command_line() -> None:
    import tyro

    args = tyro.cli(cbd_dqn.Args, args=["--env-kwargs", '{"continuous": false}'])
    assert cbd_dqn.parse_env_kwargs(args.env_kwargs) == {"continuous": False}


def test_carracing_discrete_tiny_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """CarRacing-v3 with its 5 discrete actions: past learning_starts, CNN updates, evaluation."""
    pytest.importorskip("Box2D")
    captured = Captured(monkeypatch)
    out = cbd_dqn.main(
        tiny_args(
            tmp_path,
            env_id="CarRacing-v3",
            # max_episode_steps is a gym.make argument: short episodes keep the test short.
            env_kwargs='{"continuous": false, "max_episode_steps": 60}',
            eval_episodes=1,
        )
    )
    assert out["gradient_steps"] == 20  # phases at steps 100, 150, ..., 300
    assert np.isfinite(values(out["run_dir"], "losses/td_loss")).all()
    assert len(values(out["run_dir"], "charts/episodic_return")) >= 4
    (rb,) = captured.buffers
    assert rb.obs.shape == (200, 4, 84, 84) and rb.obs.dtype == np.uint8
    assert set(np.unique(rb.actions)) <= set(range(5))
    assert isinstance(captured.stores[0].ccf.featurizer, PixelFeaturizer)
