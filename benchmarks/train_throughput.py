"""Training throughput: env steps/s with PPO updates included, compile time, peak GPU memory.

    python -m benchmarks.train_throughput --config configs/smoke.yaml            # CPU
    python -m benchmarks.train_throughput --config configs/paper.yaml --env-multipliers 1 2 4   # GPU

Each timed call runs `--iterations` full iterations (rollout + GAE + update + dual step) in one
jitted scan; steps/s is the median over `--reps` calls after a warm-up. `--jax-elu` times the
network with `jax.nn.elu`'s own autodiff instead of `networks.elu` (same gradients, more bytes
kept for the backward): the A/B of RESULTS.md session 65.

Every env's episode clock starts at a random step of its episode (`benchmarks.common.
stagger_clocks`; `--fresh-episodes` starts them all at 0, as before session 77), so that every
step resets some envs, as in training. From fresh episodes no env finished in the paper
config's first two iterations, and a step where none finished skips the reset, which made
this benchmark about 5% faster than training (RESULTS.md session 77). `finished_per_step` is
the mean number of episodes that ended a step in the warm-up call.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax

from benchmarks.common import (
    compile_time_and_output,
    device_name,
    median,
    print_table,
    start_state,
    versions,
    write_json,
)
from jaxnav import config as config_lib
from jaxnav.agents import networks
from jaxnav.agents.networks import count_params
from jaxnav.train import build_program


def measure(cfg: config_lib.TrainConfig, iterations: int, reps: int, fresh_episodes: bool = False) -> dict:
    """Compile time, steps/s (median of `reps` calls of `iterations` iterations), peak memory,
    from a state whose episode clocks are staggered (module docstring) unless `fresh_episodes`."""
    prog = build_program(cfg)
    state = start_state(prog, cfg, fresh_episodes)
    compile_s, times, (_, metrics) = compile_time_and_output(lambda s: prog.run(s, iterations), (state,), reps)
    mem = jax.devices()[0].memory_stats() or {}
    return dict(
        num_envs=cfg.ppo.num_envs,
        unroll=cfg.ppo.unroll_length,
        params=count_params(state.params),
        compile_s=compile_s,
        steps_per_s=cfg.ppo.batch_size * iterations / median(times),
        peak_mem_gb=mem.get("peak_bytes_in_use", 0) / 2**30,
        finished_per_step=float(metrics["episodes"].mean()) / cfg.ppo.unroll_length,
        times_s=times,
    )


COLUMNS = ["num_envs", "unroll", "params", "compile_s", "steps_per_s", "peak_mem_gb", "finished_per_step"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--env-multipliers", type=int, nargs="+", default=[1])
    p.add_argument("--json", default=None)
    p.add_argument("--jax-elu", action="store_true", help="jax.nn.elu's autodiff backward (A/B baseline)")
    p.add_argument("--fresh-episodes", action="store_true", help="start every episode clock at 0")
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    if args.jax_elu:  # looked up when the network is traced
        networks.ACTIVATIONS["elu"] = jax.nn.elu
    print(f"device {device_name()}  versions {versions()}")
    base = config_lib.load(args.config, args.overrides)
    rows = []
    for mult in args.env_multipliers:
        cfg = dataclasses.replace(base, ppo=dataclasses.replace(base.ppo, num_envs=base.ppo.num_envs * mult))
        rows.append(measure(cfg, args.iterations, args.reps, args.fresh_episodes))
        print_table([rows[-1]], COLUMNS)
    print()
    print_table(rows, COLUMNS)
    write_json(
        args.json,
        config=args.config,
        overrides=args.overrides,
        jax_elu=args.jax_elu,
        fresh_episodes=args.fresh_episodes,
        rows=rows,
    )


if __name__ == "__main__":
    main()
