"""Evaluate a policy on fixed-seed forests: one jitted, vmapped rollout per density.

    python -m jaxnav.evaluate --checkpoint runs/x [--obstacles 100 200 300] [--episodes 1024]

Each episode runs in its own env (no auto-reset) until it ends; finished episodes are frozen
by a mask, so every metric counts each episode exactly once.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.env import EnvConfig, NavEnv

EPISODE_FIELDS = ("return", "cost", "length", "success", "collision", "abnormal", "timeout")


def rollout_episodes(
    policy: Callable[[jax.Array], jax.Array],
    env_config: EnvConfig,
    num_obstacles: int,
    episodes: int,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Per-episode results ([episodes] arrays, see EPISODE_FIELDS) of a deterministic policy.

    policy: obs [E, 157] -> action [E, 3] in [-1, 1], traceable by jax. Episode i's world is
    drawn from `jax.random.fold_in(jax.random.key(seed), i)`, the same for every policy.
    """
    cfg = dataclasses.replace(env_config, num_obstacles=min(num_obstacles, env_config.max_obstacles))
    if num_obstacles > env_config.max_obstacles:
        cfg = dataclasses.replace(env_config, num_obstacles=num_obstacles, max_obstacles=num_obstacles)
    env = NavEnv(cfg)
    return jax.tree.map(np.asarray, _rollout(policy, env, episodes, seed))


def _rollout(policy, env: NavEnv, episodes: int, seed: int) -> dict[str, jax.Array]:
    @jax.jit
    def run(keys):
        state = jax.vmap(env.reset)(keys)
        zero = jnp.zeros(episodes)
        acc0 = {k: zero for k in EPISODE_FIELDS}

        def step(carry, _):
            state, alive, acc = carry
            nxt = jax.vmap(env.step)(state, policy(state.obs))
            m = nxt.metrics
            acc = {
                "return": acc["return"] + alive * nxt.reward,
                "cost": acc["cost"] + alive * nxt.info["cost"],
                "length": acc["length"] + alive,
                **{k: acc[k] + alive * m[k] for k in ("success", "collision", "abnormal", "timeout")},
            }
            alive = alive * (1.0 - nxt.done)
            return (nxt, alive, acc), None

        (_, _, acc), _ = jax.lax.scan(step, (state, jnp.ones(episodes), acc0), None, length=env.config.max_episode_steps)
        return acc

    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(episodes))
    return run(keys)
