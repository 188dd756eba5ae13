"""Density curriculum: stages of (obstacle count, env steps) run by one compiled program.

Between stages the encoder, trunk and both critics are kept and only the actor's output layer
is re-initialised (orthogonally, as at the start), which puts the policy back near its
initial, high-entropy Beta. Choices the paper leaves open:

- Adam's moments of the re-initialised layer are zeroed (stale moments would push the fresh
  weights along the old policy's gradients); every other optimiser state is kept.
- lambda is kept: the cost limit is the same in every stage, and the multiplier learnt so far
  is the best guess for the denser forest.
- The learning-rate schedule runs on across stages (one linear decay over the whole run).
- The density is data: `info["num_obstacles"]` of every env is set, and each episode that
  starts afterwards draws a forest of the new density; episodes in flight finish in theirs.
  Shapes never change (`env.max_obstacles` slots), so the compiled chunk is reused.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from jaxnav.agents.networks import ACTOR_OUTPUT_LAYER
from jaxnav.agents.safe_ppo import TrainState
from jaxnav.configlib import param, validate


@dataclasses.dataclass(frozen=True)
class Stage:
    """One curriculum stage."""

    num_obstacles: int = param(100, lo=0, hi=4096)
    env_steps: int = param(100_000_000, lo=1)

    def __post_init__(self) -> None:
        validate(self)


def stage_iterations(stages: tuple[Stage, ...], batch_size: int, chunk: int) -> list[int]:
    """Iterations per stage, rounded to whole chunks (at least one) so no chunk crosses a switch."""
    return [max(1, round(s.env_steps / batch_size / chunk)) * chunk for s in stages]


def _is_actor_head(path) -> bool:
    return any(getattr(k, "key", None) == ACTOR_OUTPUT_LAYER for k in path)


def switch_stage(state: TrainState, fresh_params, num_obstacles: jax.Array, stage: jax.Array) -> TrainState:
    """Enter a new stage: new actor head from `fresh_params`, its Adam moments zeroed, density set.

    fresh_params: a parameter tree holding at least the actor head (only that is used).
    """
    params = dict(state.params)
    params[ACTOR_OUTPUT_LAYER] = fresh_params[ACTOR_OUTPUT_LAYER]
    if any(_is_actor_head(path) for path, _ in jax.tree_util.tree_leaves_with_path(state.opt_state)):
        opt_state = jax.tree_util.tree_map_with_path(
            lambda path, x: jnp.zeros_like(x) if _is_actor_head(path) else x, state.opt_state
        )
    else:  # ppo.flat_optimizer: the moments are vectors raveled like the params
        head = ravel_pytree(
            jax.tree_util.tree_map_with_path(lambda p, x: jnp.full(x.shape, _is_actor_head(p)), params)
        )[0]
        opt_state = jax.tree.map(lambda x: jnp.where(head, 0, x) if x.shape == head.shape else x, state.opt_state)
    return with_density(state.replace(params=params, opt_state=opt_state, stage=stage), num_obstacles)


def with_density(state: TrainState, num_obstacles: jax.Array) -> TrainState:
    """Every env draws its next forest with `num_obstacles` (episodes in flight finish theirs)."""
    info = dict(state.env_state.info)
    info["num_obstacles"] = jnp.full_like(info["num_obstacles"], num_obstacles)
    return state.replace(env_state=state.env_state.replace(info=info))
