"""Evaluating a policy through CBD belief wrappers: frozen store, no blending, then as before."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from cbd_wrappers.store import BeliefStore
from cbd_wrappers.wrappers import CBDBeliefVectorWrapper, CBDBeliefWrapper

CBDWrapper = CBDBeliefWrapper | CBDBeliefVectorWrapper
# Where wrappers keep what they wrap: Gymnasium's (vector) wrappers ``env``, SB3's VecEnv
# wrappers ``venv``, Gymnasium's SyncVectorEnv and SB3's DummyVecEnv their sub-envs ``envs``.
_INNER = ("env", "venv", "envs")


def find_cbd_wrappers(env: Any) -> list[CBDWrapper]:
    """Every :class:`CBDBeliefWrapper` / :class:`CBDBeliefVectorWrapper` in a wrapper chain.

    ``env`` may be a CBD wrapper, any Gymnasium wrapper or vector wrapper around one, a
    ``SyncVectorEnv`` of wrapped envs, or an SB3 ``VecEnv`` (``DummyVecEnv``, ``VecNormalize``...)
    around them; the chain is followed through the attributes wrappers keep their inner env in
    (``env``, ``venv``, ``envs``), outermost first. Sub-envs in other processes
    (``AsyncVectorEnv``, ``SubprocVecEnv``) cannot be reached.

    Example:
        >>> import gymnasium as gym
        >>> inner = CBDBeliefWrapper(gym.make("CartPole-v1"), n_categories=2, warmup=8)
        >>> find_cbd_wrappers(gym.wrappers.RecordEpisodeStatistics(inner)) == [inner]
        True
    """
    found: list[CBDWrapper] = []
    seen: set[int] = set()
    stack = [env]
    while stack:
        node = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, CBDBeliefWrapper | CBDBeliefVectorWrapper):
            found.append(node)
        # vars(): the attributes themselves, not what a wrapper's __getattr__ forwards.
        attributes = vars(node) if hasattr(node, "__dict__") else {}
        inner: list[Any] = []
        for name in _INNER:
            value = attributes.get(name)
            if isinstance(value, list | tuple):
                inner.extend(value)
            elif value is not None:
                inner.append(value)
        stack.extend(reversed(inner))  # outermost first, sub-envs in order
    return found


@contextmanager
def evaluation_mode(env: Any) -> Iterator[list[CBDWrapper]]:
    """Evaluate through CBD wrappers: their stores frozen and their blending off for the block.

    An evaluation through a wrapper with ``blend_actions=True`` would score the blend of the
    policy and the prior, and would teach the store the evaluation episodes. Inside the block
    every CBD wrapper found in ``env``'s chain (see :func:`find_cbd_wrappers`) executes the
    policy's own actions and its store is frozen (:meth:`BeliefStore.freeze` credits the pairs
    still waiting first). On leaving, also by an exception, each store's ``frozen`` flag and
    each wrapper's ``blend_actions`` are exactly what they were before. The block receives the
    wrappers found. ``ValueError`` if there is none.

    Typical use: ``with evaluation_mode(env): evaluate_policy(model, env)``.

    Example:
        >>> import gymnasium as gym
        >>> cbd = CBDBeliefWrapper(gym.make("CartPole-v1"), beta=0.5, blend_actions=True,
        ...                        reads_executed_action=True, n_categories=2, warmup=8)
        >>> env = gym.wrappers.TimeLimit(cbd, max_episode_steps=20)
        >>> with evaluation_mode(env) as wrappers:
        ...     obs, info = env.reset(seed=0)
        ...     obs, reward, terminated, truncated, info = env.step(1)
        ...     info["cbd"]["action"], info["cbd"]["blended"], cbd.store.frozen
        (1, False, True)
        >>> wrappers == [cbd], cbd.blend_actions, cbd.store.frozen
        (True, True, False)
    """
    wrappers = find_cbd_wrappers(env)
    if not wrappers:
        raise ValueError(
            f"evaluation_mode found no CBDBeliefWrapper or CBDBeliefVectorWrapper in {env!r}"
        )
    stores: dict[int, tuple[BeliefStore, bool]] = {}
    for wrapper in wrappers:
        stores.setdefault(id(wrapper.store), (wrapper.store, wrapper.store.frozen))
    blending = [(wrapper, wrapper.blend_actions) for wrapper in wrappers]
    try:
        for store, _ in stores.values():
            store.freeze()
        for wrapper in wrappers:
            wrapper.blend_actions = False
        yield wrappers
    finally:
        for wrapper, blend in blending:
            wrapper.blend_actions = blend
        for store, frozen in stores.values():
            store.frozen = frozen
