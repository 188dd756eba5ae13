"""Env steps per second of the batched NavEnv with random actions, beside a physics-only loop.

    python benchmarks/env_throughput.py --num-envs 1024                      # CPU
    python benchmarks/env_throughput.py --num-envs 4096 16384 65536 --slots 300 1000   # GPU

Each variant runs `--steps` env steps in one jitted `lax.scan`; compile time is printed
separately and steps/s is the median of `--reps` timed repetitions after a warm-up.
Variants: `env` (VecNavEnv.step: physics + LiDAR + reward + auto-reset), `env-no-reset`
(`vec_env.batch_step`: the same step without auto-reset), `brute-lidar` (env with every
obstacle slot tested), `physics` (controller + mjx.step substeps only, the floor for this
physics). A `-eulerdamp` suffix
(`env-eulerdamp`, `physics-eulerdamp`) turns MuJoCo's default Euler damping re-solve back on,
the model before session 56, so that one run can A/B the flag (same trajectories, tested); a
`-dense` suffix factors the mass matrix densely (cuSOLVER on a GPU), a `-sparse` one with MJX's own
LDL code (`mjx.step` follows the model's `opt.jacobian`; same trajectories up to rounding, tested).
`env` culls from per-env candidate lists where the slots outnumber them (`lidar.candidates`,
64 by default); `env-all-slots` ranks every slot each step instead (`lidar.candidates=0`).
`lidar` times the scans alone (cull + cast + ground, at positions jittered around the drones),
so that "steps/s" there are scans of every drone per second.

Every env's episode clock starts at a random step of its episode (`--fresh-episodes` starts them
all at 0, as before session 75), so that timeouts end episodes at a steady rate and most steps
reset some envs, as in training (about 22 of 8,192 envs a step). From fresh episodes few envs
finish within `--steps` (86 of 100 steps had none at 1,024 envs on a CPU), and since session 75
a step where none finished skips the reset, which would make the env look faster than it trains.
`finished_per_step` in the table is the mean number of envs that finished a step.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from benchmarks.common import (
    compile_time_and_output,
    device_name,
    median,
    print_table,
    stagger_clocks,
    versions,
    write_json,
)
from jaxnav.env import EnvConfig, NavEnv
from jaxnav.vec_env import VecNavEnv, batch_step


def rollout_fn(step, steps: int):
    def run(state, key):
        def body(carry, k):
            s, acc = carry
            a = jax.random.uniform(k, (s.obs.shape[0], 3), minval=-1.0, maxval=1.0)
            s = step(s, a)
            return (s, (acc[0] + jnp.sum(s.reward), acc[1] + jnp.sum(s.done))), None

        zero = jnp.zeros(())
        (state, acc), _ = jax.lax.scan(body, (state, (zero, zero)), jax.random.split(key, steps))
        return acc  # (summed reward, envs finished)

    return run


def physics_fn(env: NavEnv, steps: int):
    def run(state, key):
        def body(d, k):
            a = jax.random.uniform(k, (d.qpos.shape[0], 3), minval=-1.0, maxval=1.0)
            cmd = jax.vmap(env._velocity_command)(d, a)
            return jax.vmap(env._simulate)(d, cmd, jnp.zeros(d.qpos.shape[0])), None

        d, _ = jax.lax.scan(body, state.pipeline_state, jax.random.split(key, steps))
        return jnp.sum(d.qpos)

    return run


def lidar_fn(env: NavEnv, steps: int):
    """`env._scan` alone at positions jittered around the drones' (the step's LiDAR share)."""

    def run(state, key):
        world, d = state.info["forest"], state.pipeline_state
        scan = jax.vmap(env._scan)

        def body(acc, k):
            noise = jax.random.uniform(k, (d.qpos.shape[0], 3), minval=-0.5, maxval=0.5)
            obstacles, ground = scan(world, d.replace(qpos=d.qpos.at[:, :3].add(noise)))
            return acc + jnp.sum(obstacles) + jnp.sum(ground), None

        acc, _ = jax.lax.scan(body, jnp.zeros(()), jax.random.split(key, steps))
        return acc

    return run


COLUMNS = ["variant", "slots", "num_envs", "substeps", "compile_s", "steps_per_s", "finished_per_step"]


def make_env(variant: str, base: EnvConfig) -> tuple[NavEnv, str]:
    """(env, program) for a variant: `env`, `env-all-slots`, `env-no-reset`, `brute-lidar`,
    `physics` or `lidar`, each optionally with the suffix `-eulerdamp`, then `-dense` or `-sparse`."""
    jacobian = next((j for j in ("dense", "sparse") if variant.endswith(f"-{j}")), None)
    variant = variant.removesuffix(f"-{jacobian}")
    kind, lidar_changes = variant.removesuffix("-eulerdamp"), {}
    if kind == "brute-lidar":
        kind, lidar_changes = "env", {"cull_k": 0}
    elif kind == "env-all-slots":
        kind, lidar_changes = "env", {"candidates": 0}
    if kind not in ("env", "env-no-reset", "physics", "lidar"):
        raise SystemExit(f"unknown variant {variant!r}")
    env = NavEnv(dataclasses.replace(base, lidar=dataclasses.replace(base.lidar, **lidar_changes)))
    eulerdamp = variant.endswith("-eulerdamp")
    if eulerdamp:  # MuJoCo's default, the model before session 56
        env._mj_model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    if jacobian:
        env._mj_model.opt.jacobian = getattr(mujoco.mjtJacobian, f"mjJAC_{jacobian.upper()}")
    if eulerdamp or jacobian:  # the env's own MJX model and data no longer match its MjModel
        env._model = mjx.put_model(env._mj_model, impl="jax")
        env._data0 = mjx.make_data(env._model, impl="jax")  # M's shape follows opt.jacobian
    return env, kind


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[1024])
    p.add_argument("--obstacles", type=int, default=300, help="active obstacles")
    p.add_argument("--slots", type=int, nargs="+", default=[300], help="obstacle slots (N_max)")
    p.add_argument("--steps", type=int, default=100, help="env steps per timed call")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--variants", nargs="+", default=["env", "env-no-reset", "brute-lidar", "physics"])
    p.add_argument("--fresh-episodes", action="store_true", help="start every episode clock at 0")
    p.add_argument("--json", default=None)
    args = p.parse_args()

    print(f"device {device_name()}  versions {versions()}")
    rows = []
    for slots in args.slots:
        for n in args.num_envs:
            base = EnvConfig(num_obstacles=args.obstacles, max_obstacles=slots)
            for variant in args.variants:
                env, kind = make_env(variant, base)
                vec = VecNavEnv(env, n)
                state = jax.jit(vec.reset)(jax.random.key(0))
                if not args.fresh_episodes:
                    state = stagger_clocks(state, env.config.max_episode_steps, jax.random.key(2))
                if kind == "physics":
                    fn = physics_fn(env, args.steps)
                elif kind == "lidar":
                    fn = lidar_fn(env, args.steps)
                elif kind == "env-no-reset":
                    fn = rollout_fn(functools.partial(batch_step, env), args.steps)
                else:
                    fn = rollout_fn(vec.step, args.steps)
                compile_s, times, out = compile_time_and_output(fn, (state, jax.random.key(1)), args.reps)
                sps = n * args.steps / median(times)
                row = dict(
                    variant=variant,
                    slots=slots,
                    num_envs=n,
                    substeps=env.config.policy_substeps,
                    compile_s=compile_s,
                    steps_per_s=sps,
                    times_s=times,
                )
                # rollout_fn's (summed reward, envs done). Only where finished envs reset: without
                # a reset (`env-no-reset`) an ended episode stays done, and would count every step.
                if kind == "env":
                    row["finished_per_step"] = float(out[1]) / args.steps
                rows.append(row)
                print_table([row], COLUMNS)
    print()
    print_table(rows, COLUMNS)
    write_json(
        args.json,
        args=vars(args),
        rows=rows,
    )


if __name__ == "__main__":
    main()
