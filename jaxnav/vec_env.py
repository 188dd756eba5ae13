"""Batched NavEnv for training: vmap over envs and auto-reset with a fresh world.

Unlike brax's AutoResetWrapper, which replays one cached first state, every finished episode
here draws a new forest, start, goal and heading from its own key. The step's last
observation is kept in `info["final_obs"]` so the trainer can bootstrap truncated episodes.

Drawing a world costs about as much as a step, and only a few envs finish per step, so resets
are computed for `reset_slots` finished envs at a time (gathered, reset, scattered back, the
state's narrow leaves packed into one scatter per dtype); a step where more finish takes more
passes. Each env's fresh episode depends only on its own key, so the states are the same as
resetting the whole batch. Of mjx.Data a reset writes only MuJoCo's integration state
(`_RESET_FIELDS`): the next step reads none of the rest.

Two batch-wide branches make a step's cost depend on the data: the cull's candidate lists are
remade for the whole batch when any drone nears its list's margin, and the reset takes more
than one pass when more than `reset_slots` envs finish. `info["lists_remade"]` and
`info["reset_overflow"]` (1.0 or 0.0, the same in every env of the batch) say which happened in
the step just taken, so the trainer can log how often each does.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper

from jaxnav.env import NavEnv

# Keys of the fresh episode's info that replace the finished one's; the rest (truncation,
# cost, final_obs and the branch flags) describe the step just taken.
_STEP_KEYS = ("truncation", "cost", "final_obs", "lists_remade", "reset_overflow")

# The mjx.Data fields a reset writes: MuJoCo's integration state (mjSTATE_INTEGRATION, the fields
# MJX has), a superset of what mjx.step reads. The rest the step recomputes before reading, or
# never touches (those stay make_data's zeros); tested. So a just-reset env keeps its last
# episode's derived values (kinematics, inertia, forces) until its next step, as it kept
# make_data's zeros before: neither matched the fresh qpos. Packing 8 non-empty leaves instead of
# 51 cut the reset's scatter and the kernels that unpack it: training 1.025x, env 1.06-1.30x on
# one H100 (RESULTS.md, session 78).
_RESET_FIELDS = (
    "time", "qpos", "qvel", "act", "history", "qacc_warmstart", "ctrl", "qfrc_applied", "xfrc_applied",
    "eq_active", "mocap_pos", "mocap_quat", "userdata", "plugin_state",
)  # fmt: skip


def batch_step(env: NavEnv, state: State, action: jax.Array) -> State:
    """`env.step` over a leading batch axis (no reset). The cull's candidate lists are remade
    for the whole batch at once, and only when due, instead of being ranked per env every step."""
    return _batch_step(env, state, action)[0]


def _batch_step(env: NavEnv, state: State, action: jax.Array) -> tuple[State, jax.Array]:
    """`batch_step`, and whether it remade the candidate lists (a bool scalar)."""
    due = jnp.zeros((), bool)
    if env.config.candidate_slots:
        state, due = _remake_candidates_if_due(env, state)
    return jax.vmap(lambda s, a: env._step(s, a, remake_candidates=False))(state, action), due


def _remake_candidates_if_due(env: NavEnv, state: State) -> tuple[State, jax.Array]:
    """Remake every env's cull candidates, in one batch, when any drone may end this step
    its list's margin from where the list was made. A step flies |v| dt plus under 2 mm
    (tilt-limited acceleration), so 2 |v| dt + 5 cm bounds it."""
    d = state.pipeline_state
    reach = jnp.linalg.norm(d.qpos[:, :2] - state.info["anchor"], axis=-1)
    reach += 2.0 * jnp.linalg.norm(d.qvel[:, :2], axis=-1) * env.dt + 0.05
    due = jnp.any(reach >= state.info["margin"])

    # Only the lists pass through the cond: returning all of `info` could copy the forests.
    lists = jax.lax.cond(
        due,
        lambda: jax.vmap(env._candidate_list)(state.info["forest"], d.qpos[:, :3]),
        lambda: env._list_of(state.info),
    )
    return state.replace(info={**state.info, **lists}), due


class VecNavEnv(Wrapper):
    """`num_envs` copies of a NavEnv. reset(key) -> State with a leading [num_envs] axis."""

    def __init__(self, env: NavEnv, num_envs: int, reset_slots: int | None = None):
        super().__init__(env)
        self.num_envs = num_envs
        # Episodes last hundreds of steps, so 1/16 of the batch per step is ample headroom.
        self.reset_slots = min(num_envs, reset_slots or max(8, num_envs // 16))

    def reset(self, rng: jax.Array, num_obstacles: jax.Array | int | None = None) -> State:
        """Reset every env; `num_obstacles` (scalar or [num_envs]) sets the density as data."""
        n = self.env.config.num_obstacles if num_obstacles is None else num_obstacles
        n = jnp.broadcast_to(jnp.asarray(n, jnp.int32), (self.num_envs,))
        state = jax.vmap(self.env.reset)(jax.random.split(rng, self.num_envs), n)
        state.info["final_obs"] = state.obs
        state.info["lists_remade"] = state.info["reset_overflow"] = jnp.zeros(self.num_envs)
        return state

    def step(self, state: State, action: jax.Array) -> State:
        """Step all envs; those that finished restart in a fresh world (same density)."""
        state, remade = _batch_step(self.env, state, action)
        done = state.done.astype(bool)
        overflow = jnp.sum(done) > self.reset_slots
        flag = lambda b: jnp.broadcast_to(b.astype(jnp.float32), (self.num_envs,))  # noqa: E731
        state.info.update(final_obs=state.obs, lists_remade=flag(remade), reset_overflow=flag(overflow))
        if self.reset_slots >= self.num_envs:
            return self._reset_all(state, done)

        # Up to `reset_slots` finished envs a pass, one pass unless more finished: the program
        # holds one copy of the reset, where a `cond` with a fallback to resetting the whole batch
        # held two, and the CPU compile of the training program fell 12%. In training it ran no
        # faster than the `cond` (RESULTS.md, session 77: its 1.047x was timed from fresh
        # episodes, where no env finishes and the loop skips the reset).
        def reset_pass(carry: tuple[State, jax.Array]) -> tuple[State, jax.Array]:
            state, left = carry
            idx = jnp.nonzero(left, size=self.reset_slots, fill_value=self.num_envs)[0]
            return self._reset_some(state, idx), left.at[idx].set(False, mode="drop")

        return jax.lax.while_loop(lambda c: jnp.any(c[1]), reset_pass, (state, done))[0]

    def _fresh(self, state: State, idx: jax.Array) -> tuple[tuple, jax.Array]:
        """Fresh episodes for envs `idx`: their `_reset_parts`, next rng."""
        keys = jax.vmap(jax.random.split)(state.info["rng"][idx])  # [k, 2]
        fresh = jax.vmap(self.env.reset)(keys[:, 0], state.info["num_obstacles"][idx])
        return _reset_parts(fresh), keys[:, 1]

    def _assemble(self, state: State, parts: tuple, rng: jax.Array) -> State:
        physics, obs, info = parts
        info = {**info, "rng": rng, **{k: state.info[k] for k in _STEP_KEYS}}
        return state.replace(pipeline_state=state.pipeline_state.replace(**physics), obs=obs, info=info)

    def _reset_all(self, state: State, done: jax.Array) -> State:
        fresh, rng = self._fresh(state, jnp.arange(self.num_envs))

        def pick(new, old):
            return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)

        parts = jax.tree.map(pick, fresh, _reset_parts(state))
        return self._assemble(state, parts, pick(rng, state.info["rng"]))

    def _reset_some(self, state: State, idx: jax.Array) -> State:
        fresh, rng = self._fresh(state, jnp.minimum(idx, self.num_envs - 1))
        parts = _put_rows(_reset_parts(state), fresh, idx)
        # Padding indices (num_envs) fall outside the batch and are dropped by the scatter.
        return self._assemble(state, parts, state.info["rng"].at[idx].set(rng, mode="drop"))


def _reset_parts(state: State) -> tuple:
    """The parts of a state that a reset replaces: (integration state, obs, episode info)."""
    physics = {k: getattr(state.pipeline_state, k) for k in _RESET_FIELDS}
    info = {k: v for k, v in state.info.items() if k not in _STEP_KEYS and k != "rng"}
    return physics, state.obs, info


def _put_rows(old: Any, new: Any, idx: jax.Array, pack_below: int = 64) -> Any:
    """`old.at[idx].set(new, mode="drop")` on every leaf of a pytree of [num_envs, ...] arrays.

    A scatter is a kernel, and most of a reset's leaves hold a few floats per env: those
    narrower than `pack_below` values are packed side by side per dtype and scattered once, so a
    step's resets launch a few kernels instead of one per leaf (with the sparse mass matrix and
    unrolled substeps, 1.32x the env's steps/s on one H200, when a reset wrote all of mjx.Data;
    RESULTS.md, session 73). Wider leaves (the forest) are scattered in place, where packing would
    copy them."""
    old_leaves, treedef = jax.tree.flatten(old)
    new_leaves = treedef.flatten_up_to(new)
    width = [math.prod(x.shape[1:]) for x in old_leaves]  # values per env
    out: list[Any] = [None] * len(old_leaves)
    groups: dict[Any, list[int]] = {}
    for i, (o, n) in enumerate(zip(old_leaves, new_leaves, strict=True)):
        if 0 < width[i] < pack_below:
            groups.setdefault(o.dtype, []).append(i)
        else:
            out[i] = o.at[idx].set(n, mode="drop")

    def pack(leaves: list[jax.Array]) -> jax.Array:
        return jnp.concatenate([x.reshape(x.shape[0], -1) for x in leaves], axis=1)

    for ids in groups.values():
        flat = pack([old_leaves[i] for i in ids]).at[idx].set(pack([new_leaves[i] for i in ids]), mode="drop")
        end = 0
        for i in ids:
            end += width[i]
            out[i] = flat[:, end - width[i] : end].reshape(old_leaves[i].shape)
    return treedef.unflatten(out)
