"""Where a training iteration's time goes: physics, LiDAR/reward/reset, policy forward, update.

    python -m benchmarks.profile_split --config configs/paper.yaml            # GPU
    python -m benchmarks.profile_split --config configs/smoke.yaml --reps 2   # CPU

Times four compiled calls of one config (median of `--reps` after a warm-up, compile apart),
each covering one iteration's worth of work (`unroll_length` steps of `num_envs` envs):

    physics    controller + MJX substeps only
    env        VecNavEnv steps with random actions: physics + LiDAR + reward + auto-reset
    rollout    the trainer's rollout: env + one policy forward per step (+ V(final_obs) of
               truncated envs) + sampling
    iteration  rollout + GAE + PPO update + dual step

and reports the split: LiDAR/reward/reset = env - physics, policy forward = rollout - env,
update = iteration - rollout. XLA's cost analysis of one forward and one forward+backward gives
the network's FLOPs per env step; the card's matmul rate, measured on an 8192^3 matmul (f32
and bf16), is what they are set against.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

from benchmarks.common import (
    compile_and_time,
    device_name,
    median,
    print_table,
    start_state,
    versions,
    write_json,
)
from benchmarks.env_throughput import physics_fn, rollout_fn
from jaxnav import config as config_lib
from jaxnav.agents.networks import make_network
from jaxnav.agents.safe_ppo import make_program
from jaxnav.env import NavEnv
from jaxnav.vec_env import VecNavEnv


def _flops(fn, args) -> float:
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float((cost or {}).get("flops", float("nan")))


def matmul_rate(dtype, n: int = 8192, reps: int = 5) -> float:
    a = jnp.ones((n, n), dtype)
    _, times = compile_and_time(lambda x: x @ x, (a,), reps)
    return 2 * n**3 / median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    print(f"device {device_name()}  versions {versions()}")
    cfg = config_lib.load(args.config, args.overrides)
    env = VecNavEnv(NavEnv(cfg.env), cfg.ppo.num_envs)
    net, init = make_network(cfg.network, cfg.env.observation_size)
    prog = make_program(cfg.ppo, env, net, init, cfg.num_iterations)
    state = start_state(prog, cfg)
    steps = cfg.ppo.unroll_length
    n_steps = cfg.ppo.batch_size
    key = jax.random.key(1)

    def rollout(s):
        return prog.rollout(s.params, s.env_state, s.episode, s.rng)[2]

    def iteration(s):
        return prog.iterate(s)[1]

    calls = {
        "physics": (physics_fn(env.env, steps), (state.env_state, key)),
        "env": (rollout_fn(env.step, steps), (state.env_state, key)),
        "rollout": (rollout, (state,)),
        "iteration": (iteration, (state,)),
    }
    rows, secs = [], {}
    for name, (fn, fargs) in calls.items():
        compile_s, times = compile_and_time(fn, fargs, args.reps)
        secs[name] = median(times)
        rows.append(
            dict(
                part=name,
                compile_s=compile_s,
                ms_per_iteration=1e3 * secs[name],
                steps_per_s=n_steps / secs[name],
                times_s=times,
            )
        )
        print_table([rows[-1]], ["part", "compile_s", "ms_per_iteration", "steps_per_s"])
    split = {
        "physics": secs["physics"],
        "lidar_reward_reset": secs["env"] - secs["physics"],
        "policy_forward": secs["rollout"] - secs["env"],
        "update": secs["iteration"] - secs["rollout"],
    }
    total = secs["iteration"]
    print()
    print_table(rows, ["part", "compile_s", "ms_per_iteration", "steps_per_s"])
    print("\nsplit of one iteration")
    split_rows = [dict(part=k, ms=1e3 * v, share=v / total) for k, v in split.items()]
    print_table(split_rows, ["part", "ms", "share"])
    # Network FLOPs per env step from XLA's cost analysis of unscanned calls (scanned bodies
    # would be counted once): 2 forwards in the rollout, update_epochs grad steps in the update.
    obs = state.env_state.obs
    fwd = _flops(lambda p, o: prog.policy(p, o)[1].sum(), (state.params, obs)) / obs.shape[0]
    grad = _flops(jax.grad(lambda p, o: prog.policy(p, o)[1].sum()), (state.params, obs)) / obs.shape[0]
    net_flops = 2 * fwd + cfg.ppo.update_epochs * grad
    rates = {str(jnp.dtype(d)): matmul_rate(d) for d in (jnp.float32, jnp.bfloat16)}
    achieved = net_flops * n_steps / (secs["iteration"] - secs["env"])
    print(
        f"\nnetwork: {fwd / 1e6:.2f} MFLOP forward, {grad / 1e6:.2f} MFLOP forward+backward per sample; "
        f"{net_flops / 1e6:.1f} MFLOP per env step"
    )
    print(
        f"matmul rate: {', '.join(f'{k} {v / 1e12:.0f} TFLOP/s' for k, v in rates.items())}; "
        f"network time runs at {achieved / 1e12:.2f} TFLOP/s"
    )
    write_json(
        args.json,
        config=args.config,
        overrides=args.overrides,
        rows=rows,
        split_s=split,
        network_flops_per_env_step=net_flops,
        forward_flops_per_sample=fwd,
        grad_flops_per_sample=grad,
        network_flops_per_s=achieved,
        matmul_flops_per_s=rates,
    )


if __name__ == "__main__":
    main()
