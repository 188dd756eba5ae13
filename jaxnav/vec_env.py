"""Batched NavEnv for training: vmap over envs and auto-reset with a fresh world.

Unlike brax's AutoResetWrapper, which replays one cached first state, every finished episode
here draws a new forest, start, goal and heading from its own key. The step's last
observation is kept in `info["final_obs"]` so the trainer can bootstrap truncated episodes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper

from jaxnav.env import NavEnv


class VecNavEnv(Wrapper):
    """`num_envs` copies of a NavEnv. reset(key) -> State with a leading [num_envs] axis."""

    def __init__(self, env: NavEnv, num_envs: int):
        super().__init__(env)
        self.num_envs = num_envs

    def reset(self, rng: jax.Array, num_obstacles: jax.Array | int | None = None) -> State:
        """Reset every env; `num_obstacles` (scalar or [num_envs]) sets the density as data."""
        n = self.env.config.num_obstacles if num_obstacles is None else num_obstacles
        n = jnp.broadcast_to(jnp.asarray(n, jnp.int32), (self.num_envs,))
        state = jax.vmap(self.env.reset)(jax.random.split(rng, self.num_envs), n)
        state.info["final_obs"] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        """Step all envs; those that finished restart in a fresh world (same density)."""
        state = jax.vmap(self.env.step)(state, action)
        keys = jax.vmap(jax.random.split)(state.info["rng"])  # [B, 2, key]
        fresh = jax.vmap(self.env.reset)(keys[:, 0], state.info["num_obstacles"])
        done = state.done.astype(bool)

        def pick(new: jax.Array, old: jax.Array) -> jax.Array:
            return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)

        info = {k: v for k, v in state.info.items() if k not in ("truncation", "cost", "final_obs")}
        fresh_info = {k: fresh.info[k] for k in info}
        pipeline_state, obs, info = jax.tree.map(
            pick, (fresh.pipeline_state, fresh.obs, fresh_info), (state.pipeline_state, state.obs, info)
        )
        # truncation and cost describe the step just taken, not the fresh episode.
        info.update(rng=keys[:, 1], truncation=state.info["truncation"], cost=state.info["cost"], final_obs=state.obs)
        return state.replace(pipeline_state=pipeline_state, obs=obs, info=info)
