"""Timing helpers shared by the benchmarks: compile time, median of repetitions, a table."""

from __future__ import annotations

import datetime
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax


def stagger_clocks(state: Any, max_steps: int, key: jax.Array) -> Any:
    """An env `state` with every env's episode clock at a uniform random step of its episode
    (sharded as before). From fresh episodes almost no env finishes in a benchmark's few hundred
    steps, and a step where none finished skips the auto-reset (session 75's loop), so a timed
    call would look faster than training, where about 20 of 8,192 envs finish every step. With
    staggered clocks, timeouts end about num_envs / max_steps episodes a step (5.5 at 8,192
    envs, 11 at 16,384), and one reset pass of `reset_slots` costs the same for 1 env as for 512."""
    steps = state.info["steps"]
    start = jax.random.randint(key, steps.shape, 0, max_steps, steps.dtype)
    start = jax.device_put(start, steps.sharding)
    return state.replace(info={**state.info, "steps": start})


def stagger_train_clocks(state: Any, cfg: Any) -> Any:
    """A `TrainState` of run config `cfg` with its envs' clocks staggered (`stagger_clocks`)."""
    return state.replace(env_state=stagger_clocks(state.env_state, cfg.env.max_episode_steps, jax.random.key(2)))


def start_state(prog: Any, cfg: Any, fresh_episodes: bool = False) -> Any:
    """The training benchmarks' first state: `prog.init` of key 0, its episode clocks staggered
    (resets as in training) unless `fresh_episodes`."""
    state = jax.jit(prog.init)(jax.random.key(0))
    return state if fresh_episodes else stagger_train_clocks(state, cfg)


def device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')} x{jax.device_count()}"


def versions() -> dict[str, str]:
    import mujoco

    return {"jax": jax.__version__, "mujoco": mujoco.__version__, "python": platform.python_version()}


def compile_and_time(fn: Callable, args: tuple, reps: int = 3) -> tuple[float, list[float]]:
    """(compile seconds, per-repetition wall seconds) of jitted `fn(*args)` after one warm-up."""
    compile_s, times, _ = compile_time_and_output(fn, args, reps)
    return compile_s, times


def compile_time_and_output(fn: Callable, args: tuple, reps: int = 3) -> tuple[float, list[float], Any]:
    """`compile_and_time`, and the warm-up call's output (what each timed call computes)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(*args))  # warm-up
    return compile_s, time_calls(compiled, args, reps), out


def bytes_accessed(fn: Callable, args: tuple) -> float | None:
    """Bytes XLA's cost analysis of the compiled `fn(*args)` says it reads and writes (None where
    the backend gives none), after that backend's fusion: on a GPU, the GPU compiler's count."""
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    return (cost or {}).get("bytes accessed")


def time_calls(compiled: Callable, args: tuple, reps: int) -> list[float]:
    """Wall seconds of each of `reps` calls of an already compiled and warmed-up `compiled(*args)`."""
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return times


def median(xs: list[float]) -> float:
    return statistics.median(xs)


def print_table(rows: list[dict[str, Any]], columns: list[str]) -> None:
    widths = {c: max(len(c), *(len(_fmt(r.get(c))) for r in rows)) for c in columns}
    print("  ".join(c.rjust(widths[c]) for c in columns))
    for r in rows:
        print("  ".join(_fmt(r.get(c)).rjust(widths[c]) for c in columns))


def _fmt(v: Any) -> str:
    if v is None:  # a column this row does not have
        return "-"
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)


def write_json(path: str | None, **fields: Any) -> None:
    """`fields` as JSON at `path` (if given), after the date, the device, the versions and the
    XLA flags the run was given."""
    if path:
        payload = dict(
            date=datetime.date.today().isoformat(),
            device=device_name(),
            versions=versions(),
            xla_flags=os.environ.get("XLA_FLAGS", ""),
            **fields,
        )
        with open(path, "w") as f:
            json.dump(payload, f, indent=2)
