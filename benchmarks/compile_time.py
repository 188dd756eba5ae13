"""Startup of the training program: its compile split into parts, and the steps/s it then runs.

    python -m benchmarks.compile_time --config configs/smoke.yaml                # CPU
    XLA_FLAGS=--xla_gpu_autotune_level=0 python -m benchmarks.compile_time --iterations 10 --json F

Traces the train state's shapes (`jaxnav.train.state_like`), then compiles the state's init
and a chunk of `--iterations` scanned iterations as `jaxnav.train` compiles them: with
`--startup overlap` (as `jaxnav.train` does) the chunk in a thread while init compiles on the
main thread; with `--startup serial` one after the other. `ready_s` is the wall-clock from the
trace's start until both are compiled. Then it times `--reps` calls of the chunk after a
warm-up. Run each variant in a fresh process with JAX_COMPILATION_CACHE_DIR unset (no
persistent cache). XLA_FLAGS is recorded in the JSON: compiler flags are how variants differ.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor

import jax

from benchmarks.common import device_name, median, print_table, stagger_train_clocks, versions, write_json
from jaxnav import config as config_lib
from jaxnav.train import build_program, compile_chunk, compile_init, state_like

COLUMNS = ["startup", "build_s", "trace_s", "init_compile_s", "chunk_compile_s", "ready_s", "iterations", "steps_per_s"]


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def measure(cfg: config_lib.TrainConfig, iterations: int, reps: int, startup: str = "overlap") -> dict:
    """Seconds to build, trace and compile the program's parts; steps/s of the compiled chunk."""
    prog, build_s = _timed(build_program, cfg)
    key = jax.random.key(cfg.seed)
    t0 = time.perf_counter()
    like, trace_s = _timed(state_like, prog, key)
    if startup == "overlap":
        with ThreadPoolExecutor(1) as pool:
            pending = pool.submit(_timed, compile_chunk, prog, like, iterations)
            init, init_compile_s = _timed(compile_init, prog, key, like)
            chunk, chunk_compile_s = pending.result()
    else:
        init, init_compile_s = _timed(compile_init, prog, key, like)
        chunk, chunk_compile_s = _timed(compile_chunk, prog, like, iterations)
    ready_s = time.perf_counter() - t0
    # Warm-up (the chunk donates its state), from staggered clocks: resets as in training.
    state, _ = jax.block_until_ready(chunk(stagger_train_clocks(init(key), cfg)))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        state, _ = jax.block_until_ready(chunk(state))
        times.append(time.perf_counter() - t0)
    return dict(
        startup=startup,
        build_s=build_s,
        trace_s=trace_s,
        init_compile_s=init_compile_s,
        chunk_compile_s=chunk_compile_s,
        ready_s=ready_s,
        iterations=iterations,
        steps_per_s=cfg.ppo.batch_size * iterations / median(times),
        times_s=times,
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--iterations", type=int, default=None, help="chunk length (default: the config's)")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--startup", choices=("overlap", "serial"), default="overlap")
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    flags = os.environ.get("XLA_FLAGS", "")
    print(f"device {device_name()}  versions {versions()}  XLA_FLAGS={flags!r}")
    cfg = config_lib.load(args.config, args.overrides)
    row = measure(cfg, args.iterations or cfg.chunk_iterations, args.reps, args.startup)
    print_table([row], COLUMNS)
    write_json(args.json, config=args.config, overrides=args.overrides, rows=[row])


if __name__ == "__main__":
    main()
