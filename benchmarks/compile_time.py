"""Compile time of the training program, split into its parts, and the steps/s it then runs.

    python -m benchmarks.compile_time --config configs/smoke.yaml                # CPU
    XLA_FLAGS=--xla_gpu_autotune_level=0 python -m benchmarks.compile_time --iterations 10 --json F

Compiles, one after the other on the main thread (no overlap, no persistent cache: run each
variant in a fresh process with JAX_COMPILATION_CACHE_DIR unset), the train state's init and a
chunk of `--iterations` scanned iterations as `jaxnav.train` compiles them, then times `--reps`
calls of the chunk after a warm-up. XLA_FLAGS is recorded in the JSON: compiler flags are how
the variants differ.
"""

from __future__ import annotations

import argparse
import os
import time

import jax

from benchmarks.common import device_name, median, print_table, versions, write_json
from jaxnav import config as config_lib
from jaxnav.train import build_program, compile_chunk, compile_init

COLUMNS = ["build_s", "init_compile_s", "chunk_compile_s", "iterations", "steps_per_s"]


def measure(cfg: config_lib.TrainConfig, iterations: int, reps: int) -> dict:
    """Seconds to build and compile the program's parts; steps/s of the compiled chunk."""
    t0 = time.perf_counter()
    prog = build_program(cfg)
    build_s = time.perf_counter() - t0
    key = jax.random.key(cfg.seed)
    t0 = time.perf_counter()
    init, like = compile_init(prog, key)
    init_compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    chunk = compile_chunk(prog, like, iterations)
    chunk_compile_s = time.perf_counter() - t0
    state, _ = jax.block_until_ready(chunk(init(key)))  # warm-up (the chunk donates its state)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        state, _ = jax.block_until_ready(chunk(state))
        times.append(time.perf_counter() - t0)
    return dict(
        build_s=build_s,
        init_compile_s=init_compile_s,
        chunk_compile_s=chunk_compile_s,
        iterations=iterations,
        steps_per_s=cfg.ppo.batch_size * iterations / median(times),
        times_s=times,
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--iterations", type=int, default=None, help="chunk length (default: the config's)")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    flags = os.environ.get("XLA_FLAGS", "")
    print(f"device {device_name()}  versions {versions()}  XLA_FLAGS={flags!r}")
    cfg = config_lib.load(args.config, args.overrides)
    row = measure(cfg, args.iterations or cfg.chunk_iterations, args.reps)
    print_table([row], COLUMNS)
    write_json(args.json, config=args.config, overrides=args.overrides, xla_flags=flags, rows=[row])


if __name__ == "__main__":
    main()
