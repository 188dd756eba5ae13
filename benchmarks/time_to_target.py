"""Wall-clock from nothing to a policy that meets the paper's success rates (issue #5's time to target).

    python -m benchmarks.time_to_target --run-dir /tmp/ttt configs/paper.yaml configs/finetune_300.yaml
    python -m benchmarks.time_to_target --run-dir /tmp/ttt --stop-after-minutes 8 ... seed=2   # again to go on

The configs are phases trained one after the other into RUN_DIR/<i>-<config stem>; every phase
after the first starts from the one before (its `init_from` is set to it). `key=value`
overrides apply to every phase. Each call trains what is left: a finished phase is skipped, an
unfinished one resumes from its checkpoint (env state included, so bit-for-bit), so a recipe
longer than one command's time limit runs as several calls of the same command
(`--stop-after-minutes`). Once every phase is done, the last one's policy is evaluated on
fixed-seed episodes at each density and checked against the targets (default: the paper's
0.969 / 0.953 / 0.945).

A GPU machine may be gone before the next call, and with it RUN_DIR (a full checkpoint holds
every env's state: tens of MB, too big to fetch). `--export FILE.tgz` writes, after each call's
training, every trained phase as a learner export (about 2 MB each, with its metrics.jsonl) under
its phase name; on a fresh machine `mkdir -p RUN_DIR && tar xzf FILE.tgz -C RUN_DIR` and the
same command go on from there. Such a resume draws fresh envs (a warm resume, not bit-for-bit).

While a phase trains, the next phase's training chunk compiles in a thread into the persistent
compilation cache (`JAX_COMPILATION_CACHE_DIR`, else RUN_DIR/jax_cache), so the next phase's
startup loads it instead of compiling (`--no-ahead` turns this off).

Training wall-clock is the sum over every call of every phase (metrics.jsonl's `wall_s`, compiles
included). A call's startup (building the program, compiling the chunk, drawing the first
state) is its first chunk's `wall_s` less that chunk's compute time; the time between chunks is
the rest that is not compute (`chunk_timings`; every chunk's figures are in the JSON). The
evaluation's time is shown apart and not counted.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks import paper_table
from benchmarks.common import print_table, write_json
from jaxnav import checkpoint
from jaxnav import config as config_lib
from jaxnav.configlib import ConfigError


def cache_dir() -> str | None:
    """The persistent compilation cache's folder, if one is configured."""
    return jax.config.jax_compilation_cache_dir or None


DENSITIES = tuple(int(d) for d in paper_table.DENSITIES)
TARGETS = tuple(paper_table.PAPER["Ours (Full)"][3][str(d)] for d in DENSITIES)


def phase_configs(configs: list[str], run_dir: Path, overrides: list[str]) -> list[tuple[Path, config_lib.TrainConfig]]:
    """(run dir, config) of each phase; phase i > 0 starts from phase i - 1's run dir."""
    out: list[tuple[Path, config_lib.TrainConfig]] = []
    for i, path in enumerate(configs):
        extra = [f"init_from={out[-1][0]}"] if out else []
        cfg = config_lib.load(path, [*overrides, *extra])
        if not out and cfg.init_from:
            raise ConfigError(f"{path}: the first phase must start from scratch (init_from={cfg.init_from!r})")
        out.append((run_dir / f"{i}-{Path(path).stem}", cfg))
    return out


def done_iterations(run: Path) -> int:
    """Iterations `run` has checkpointed (0 if none)."""
    if not (run / checkpoint.CHECKPOINT_DIR).is_dir():
        return 0
    with checkpoint.manager(run) as mgr:
        return mgr.latest_step() or 0


def chunk_timings(metrics: list[dict], batch: int) -> list[dict]:
    """Each chunk of metrics rows (`checkpoint.chunk_end`; a call's start also ends one): its
    iterations, env steps/s, compute seconds (iterations x batch / steps/s) and `gap_s`, the
    wall-clock before that compute not spent in it. For a call's first chunk (`call_start`) the gap
    is the call's startup (program build, compile, first state); for any other it is the time
    between chunks (the host's wait for the metrics, the NaN check, a checkpoint's copies)."""
    starts = checkpoint.call_starts(metrics)
    out = []
    for first, stop in zip(starts, [*starts[1:], len(metrics)], strict=True):
        i, prev_end = first, 0.0  # every call starts its clock at 0
        while i < stop:
            end = min(checkpoint.chunk_end(metrics, i), stop - 1)
            n, row = end - i + 1, metrics[i]
            compute = n * batch / row["steps_per_s"]
            # Each row stamps its own wall_s, microseconds apart: compare first rows with first rows.
            out.append(
                dict(
                    end_iteration=metrics[end].get("iteration"),
                    iterations=n,
                    steps_per_s=row["steps_per_s"],
                    compute_s=compute,
                    gap_s=row["wall_s"] - prev_end - compute,
                    call_start=i == first,
                    wall_s=row["wall_s"],
                )
            )
            prev_end, i = row["wall_s"], end + 1
    return out


def phase_summary(run: Path, cfg: config_lib.TrainConfig) -> dict:
    metrics = checkpoint.read_metrics(run)
    chunks = chunk_timings(metrics, cfg.ppo.batch_size)
    startups = [c["gap_s"] for c in chunks if c["call_start"]]
    between = [c["gap_s"] for c in chunks if not c["call_start"]]
    return dict(
        run=str(run),
        env_steps=metrics[-1]["env_steps"] if metrics else 0,
        iterations=metrics[-1]["iteration"] if metrics else 0,
        train_wall_s=paper_table.total_wall_s(metrics),
        calls=len(startups),
        startup_s=startups,
        compute_s=sum(c["compute_s"] for c in chunks),
        between_chunks_s=sum(between),
        max_between_chunks_s=max(between, default=0.0),
        median_chunk_steps_per_s=float(np.median([c["steps_per_s"] for c in chunks])) if chunks else 0.0,
        chunks=chunks,
    )


def precompile(cfg: config_lib.TrainConfig) -> None:
    """Compile `cfg`'s first training chunk (and its init) into the persistent
    compilation cache, so that the phase's own `train` call loads it instead of compiling."""
    from jaxnav.train import build_program, chunk_length, compile_chunk, compile_init, stage_ends, state_like

    prog = build_program(cfg)
    key = jax.random.key(cfg.seed)
    like = state_like(prog, key)
    # Printed with wall-clock times: a compile autotunes on the card that trains meanwhile, so
    # chunks that ran slow (metrics.jsonl: call_started + wall_s) can be set beside it.
    t0 = time.time()
    compile_init(prog, key, like)
    t1 = time.time()
    compile_chunk(prog, like, chunk_length(0, stage_ends(cfg), cfg.chunk_iterations))
    t2 = time.time()
    print(
        f"compiled the next phase ahead: init {t1 - t0:.1f} s, chunk {t2 - t1:.1f} s (epoch {t0:.1f} to {t2:.1f})",
        flush=True,
    )


def _start_precompile(cfg: config_lib.TrainConfig) -> threading.Thread:
    def work() -> None:
        try:
            precompile(cfg)
        except Exception as e:  # the phase then compiles for itself
            print(f"warning: compiling the next phase ahead failed ({type(e).__name__}: {e})", file=sys.stderr)

    thread = threading.Thread(target=work, name="precompile", daemon=True)
    thread.start()
    return thread


def train_phases(
    phases: list[tuple[Path, config_lib.TrainConfig]],
    stop_after_s: float | None,
    quiet: bool,
    ahead: bool = True,
    max_phases: int | None = None,
) -> bool:
    """Train what is left of every phase; False if the time limit, or `max_phases` phases
    worked on in this call, stopped it first.

    With `ahead`, the next phase's chunk compiles in a thread once this one's chunk is compiled
    and training (the host's cores are idle while the device runs a chunk; two compiles at once
    would slow each other), through the persistent compilation cache.
    """
    from jaxnav.train import train

    t0 = time.perf_counter()
    ahead_of: list[threading.Thread] = []  # compiles of a next phase, started by `train`'s hook
    worked = 0
    try:
        for i, (run, cfg) in enumerate(phases):
            done = done_iterations(run)
            if done >= cfg.num_iterations:
                continue
            if max_phases is not None and worked >= max_phases:
                return False
            worked += 1
            if done:
                diff = checkpoint.config_diff(config_lib.to_dict(checkpoint.read_config(run)), config_lib.to_dict(cfg))
                if diff:
                    raise ConfigError(f"{run} was started with another config: {diff} (use another --run-dir)")
            left = None if stop_after_s is None else stop_after_s - (time.perf_counter() - t0)
            if left is not None and left <= 0:
                return False
            for thread in ahead_of:
                thread.join()
            nxt = phases[i + 1][1] if ahead and i + 1 < len(phases) and cache_dir() else None
            hook = (lambda nxt=nxt: ahead_of.append(_start_precompile(nxt))) if nxt else None
            print(f"phase {run.name}: iteration {done} of {cfg.num_iterations}")
            train(cfg, run, resume=bool(done), quiet=quiet, stop_after_s=left, on_compiled=hook)
            if done_iterations(run) < cfg.num_iterations:
                return False
        return True
    finally:
        for thread in ahead_of:  # a compile cannot be cancelled; let it end before the process does
            thread.join()


def evaluate(run: Path, episodes: int) -> tuple[dict, float]:
    """Summaries at each density of `run`'s policy, and the seconds the evaluation took."""
    from jaxnav.evaluate import evaluate_table

    t0 = time.perf_counter()
    policy = checkpoint.load_policy(run)
    table = evaluate_table(policy, policy.env_config, DENSITIES, episodes, seed=0)
    return table, time.perf_counter() - t0


def export_phases(phases: list[tuple[Path, config_lib.TrainConfig]], dst: str) -> list[str]:
    """Write every trained phase as a learner export named for its phase into the tarball `dst`."""
    names, note = [], "benchmarks.time_to_target --export"
    with tempfile.TemporaryDirectory() as tmp, tarfile.open(dst, "w:gz") as tar:
        for run, _ in phases:
            if not done_iterations(run):
                continue
            out = checkpoint.export_policy(run, Path(tmp) / run.name, learner=True, note=note)
            shutil.copy(run / checkpoint.METRICS_FILE, out)
            tar.add(out, arcname=run.name)
            names.append(run.name)
    return names


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("configs", nargs="+", help="phase configs (YAML) and then key=value overrides for all of them")
    p.add_argument("--run-dir", required=True, help="one folder per phase goes here; run again to go on")
    p.add_argument("--stop-after-minutes", type=float, help="checkpoint and stop this call after this much training")
    p.add_argument("--episodes", type=int, default=1024, help="evaluation episodes per density")
    p.add_argument("--targets", type=float, nargs=3, default=TARGETS, metavar=("SR100", "SR200", "SR300"))
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "--no-ahead",
        action="store_true",
        help="do not compile the next phase while this one trains (default: compile it ahead, through the "
        "persistent compilation cache: $JAX_COMPILATION_CACHE_DIR, else RUN_DIR/jax_cache)",
    )
    p.add_argument(
        "--max-phases",
        type=int,
        metavar="N",
        help="work on at most N phases in this call, then stop (run again to go on): ending a call at a "
        "phase boundary spares the next phase the second startup a split inside it costs",
    )
    p.add_argument("--json", help="write the result here")
    p.add_argument("--export", metavar="FILE.tgz", help="after training, write every phase's learner state here")
    args = p.parse_args(argv)
    configs = [c for c in args.configs if "=" not in c]
    overrides = [c for c in args.configs if "=" in c]
    try:
        if not configs:
            raise ConfigError("give at least one phase config (YAML)")
        if args.episodes < 1:
            raise ConfigError(f"--episodes={args.episodes}: must be at least 1")
        if args.max_phases is not None and args.max_phases < 1:
            raise ConfigError(f"--max-phases={args.max_phases}: must be at least 1")
        for t in args.targets:
            if not 0.0 <= t <= 1.0:
                raise ConfigError(f"--targets {t}: a success rate must be in [0, 1]")
        phases = phase_configs(configs, Path(args.run_dir), overrides)
        stop = args.stop_after_minutes * 60 if args.stop_after_minutes else None
        if not cache_dir() and not args.no_ahead:
            jax.config.update("jax_compilation_cache_dir", str(Path(args.run_dir) / "jax_cache"))
        finished = train_phases(phases, stop, args.quiet, ahead=not args.no_ahead, max_phases=args.max_phases)
    except (ConfigError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.export:
        print(f"exported {', '.join(export_phases(phases, args.export)) or 'nothing'} to {args.export}")
    rows = [dict(phase=run.name, **phase_summary(run, cfg)) for run, cfg in phases if done_iterations(run)]
    shown = [dict(r, startup_per_call_s=" + ".join(f"{s:.1f}" for s in r["startup_s"])) for r in rows]
    cols = ["phase", "iterations", "env_steps", "calls", "startup_per_call_s", "compute_s", "between_chunks_s"]
    print_table(shown, cols + ["train_wall_s"])
    total_wall = sum(r["train_wall_s"] for r in rows)
    total_steps = sum(r["env_steps"] for r in rows)
    startup = sum(sum(r["startup_s"]) for r in rows)
    between = sum(r["between_chunks_s"] for r in rows)
    print(
        f"training: {total_steps:,} env steps, {total_wall / 60:.2f} min wall-clock "
        f"({startup:.0f} s of it startup, {between:.1f} s between chunks)"
    )
    result: dict = dict(
        configs=configs,
        overrides=overrides,
        phases=rows,
        total_env_steps=total_steps,
        total_train_wall_s=total_wall,
        total_startup_s=startup,
        total_between_chunks_s=between,
        finished=finished,
    )
    if not finished:
        print("stopped before the last phase finished: run the same command again to go on")
        write_json(args.json, **result)
        return 3
    table, eval_s = evaluate(phases[-1][0], args.episodes)
    met = {str(d): table[str(d)]["success_rate"] >= t for d, t in zip(DENSITIES, args.targets, strict=True)}
    print_table(
        [
            dict(
                obstacles=d,
                success=table[str(d)]["success_rate"],
                ci95=" - ".join(f"{x:.3f}" for x in table[str(d)]["ci95"]["success_rate"]),
                target=t,
                met=met[str(d)],
            )
            for d, t in zip(DENSITIES, args.targets, strict=True)
        ],
        ["obstacles", "success", "ci95", "target", "met"],
    )
    verdict = "all targets met" if all(met.values()) else "targets missed"
    print(f"{verdict} after {total_wall / 60:.2f} min of training (evaluation: {eval_s:.0f} s, not counted)")
    write_json(
        args.json,
        **result,
        episodes=args.episodes,
        targets=dict(zip(map(str, DENSITIES), args.targets, strict=True)),
        eval=table,
        eval_s=eval_s,
        met=met,
        all_met=all(met.values()),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
