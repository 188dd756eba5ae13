"""`python -m jaxnav.train`: train a navigation policy with Safe PPO.

    python -m jaxnav.train                                  # configs/paper.yaml (needs a GPU)
    python -m jaxnav.train --config configs/smoke.yaml      # about 3 minutes on a 2-core CPU
    python -m jaxnav.train --run-dir runs/a ppo.num_envs=2048 env.max_speed=6
    python -m jaxnav.train --run-dir runs/a --resume        # continue exactly where it stopped
                                                            # (or, from an exported learner, warm)
    python -m jaxnav.train --config configs/finetune_300.yaml   # fine-tune a trained policy
    python -m jaxnav.train --summary                        # parameter table, then exit

The scanned iteration runs in chunks of `chunk_iterations`; while the next chunk computes, the
CLI shows progress, appends every iteration's metrics to DIR/metrics.jsonl and TensorBoard (and
plots them into DIR/learning_curves.png when it stops), and saves an
orbax checkpoint of the whole train state (every `checkpoint_every` chunks, and always at the
end of a stage and of the call). A non-finite loss stops the run and keeps the last
good checkpoint.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from jaxnav import checkpoint
from jaxnav import config as config_lib
from jaxnav.agents.networks import ACTOR_OUTPUT_LAYER, count_params, make_network, param_table
from jaxnav.agents.safe_ppo import Program, TrainState, data_mesh, make_program, state_shardings
from jaxnav.configlib import ConfigError
from jaxnav.curriculum import switch_stage, with_density
from jaxnav.env import NavEnv
from jaxnav.vec_env import VecNavEnv

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "paper.yaml"
# Measured on the 2-core CI CPU with configs/smoke.yaml (benchmarks/RESULTS.md): the basis of
# the duration estimate printed when no GPU is present.
CPU_STEPS_PER_S = 1_900


def build_program(cfg: config_lib.TrainConfig, mesh=None) -> Program:
    """The Safe PPO program of a run config: env, network and scanned iteration."""
    env = VecNavEnv(NavEnv(cfg.env), cfg.ppo.num_envs)
    net, init = make_network(cfg.network, cfg.env.observation_size)
    return make_program(cfg.ppo, env, net, init, cfg.num_iterations, mesh=mesh or data_mesh())


def compile_chunk(prog: Program, state, n: int):
    """The executable of `n` scanned iterations; it donates the state it is given. `state` may
    be shapes alone (`state_like`'s). (Also how benchmarks.time_to_target compiles a phase
    ahead: the same lowering finds the same cache entry.)"""
    # The state comes out sharded as it went in, so one executable serves every chunk whatever
    # XLA's propagation would pick (compiled from shapes alone, nothing else pins it).
    keep = (jax.tree.map(lambda x: x.sharding, state), None)
    return jax.jit(prog.run, static_argnums=1, donate_argnums=0, out_shardings=keep).lower(state, n).compile()


def state_like(prog: Program, key: jax.Array) -> TrainState:
    """The train state's shapes, dtypes and shardings (`safe_ppo.state_shardings`), traced but
    not compiled: enough to compile the training chunk while `prog.init` compiles, and
    `compile_init` pins init's outputs to the same shardings."""
    shapes = jax.eval_shape(prog.init, key)
    return jax.tree.map(
        lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh), shapes, state_shardings(prog.mesh, shapes)
    )


def compile_init(prog: Program, key: jax.Array, like: TrainState):
    """The executable of `prog.init`, its outputs sharded as `like` (`state_like`) says."""
    # Pinned, not only constrained inside init: XLA calls an empty leaf replicated whatever its
    # constraint, and the chunk compiled from `like` expects the rule's sharding for every leaf.
    return jax.jit(prog.init, out_shardings=jax.tree.map(lambda x: x.sharding, like)).lower(key).compile()


def stage_ends(cfg: config_lib.TrainConfig) -> list[int]:
    """The iteration at which each curriculum stage ends (one stage without a curriculum)."""
    return [int(x) for x in np.cumsum(cfg.stage_iterations)]


def chunk_length(it: int, ends: list[int], chunk_iterations: int) -> int:
    """Iterations of the chunk that starts at iteration `it`: chunks end at stage ends."""
    return min(chunk_iterations, next(end for end in ends if it < end) - it)


def resolve_config_path(path: str | None) -> Path:
    if path is None:
        return DEFAULT_CONFIG
    p = Path(path)
    if not p.exists() and (CONFIG_DIR / p.name).exists():
        return CONFIG_DIR / p.name
    if not p.exists():
        shipped = sorted(q.name for q in CONFIG_DIR.glob("*.yaml"))
        raise ConfigError(f"config file {path!r} does not exist (shipped configs: {shipped})")
    return p


def print_summary(cfg: config_lib.TrainConfig) -> int:
    _, init = make_network(cfg.network, cfg.env.observation_size)
    params = jax.eval_shape(init, jax.random.key(0))
    rows = param_table(params)
    width = max(len(name) for name, _ in rows)
    print(f"{'module'.ljust(width)}  parameters")
    for name, n in rows:
        print(f"{name.ljust(width)}  {n:>10,}")
    total = count_params(params)
    print(f"total parameters: {total}")
    return total


def _host_metrics(metrics: dict) -> list[dict]:
    arr = jax.device_get(metrics)  # one wait for the chunk, then the copies
    n = len(next(iter(arr.values())))
    return [{k: float(v[i]) for k, v in arr.items()} for i in range(n)]


def _no_gpu_notice(cfg: config_lib.TrainConfig, cfg_path: Path) -> None:
    hours = cfg.total_env_steps / CPU_STEPS_PER_S / 3600
    print(
        f"No GPU found (jax backend: {jax.default_backend()}). "
        f"{cfg_path.name} trains {cfg.total_env_steps:,} env steps: "
        f"about {hours:,.0f} hours on a CPU at ~{CPU_STEPS_PER_S:,} steps/s, minutes on one H100.\n"
        f"For a CPU run try:  python -m jaxnav.train --config configs/smoke.yaml\n"
        f"(or pass --allow-cpu to train {cfg_path.name} here anyway)."
    )


class Logger:
    """metrics.jsonl + TensorBoard, one row per iteration."""

    def __init__(self, run_dir: Path):
        self.path = run_dir / checkpoint.METRICS_FILE
        self.tb = None
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(run_dir / "tensorboard"))
        except ImportError:  # TensorBoard is optional: the JSONL has everything
            pass

    def write(self, rows: list[dict]) -> None:
        with self.path.open("a") as f:
            for r in rows:
                f.write(json.dumps(r) + "\n")
        if self.tb:
            for r in rows:
                for k, v in r.items():
                    if k != "env_steps":
                        self.tb.add_scalar(k, v, r["env_steps"])
            self.tb.flush()

    def truncate_after(self, iteration: int) -> None:
        """Drop rows past `iteration` (left by a run that died after its last checkpoint)."""
        if not self.path.exists():
            return
        keep = [ln for ln in self.path.read_text().splitlines() if ln and json.loads(ln)["iteration"] <= iteration]
        self.path.write_text("".join(ln + "\n" for ln in keep))


def train(
    cfg: config_lib.TrainConfig,
    run_dir: str | Path,
    resume: bool = False,
    quiet: bool = False,
    max_chunks: int | None = None,
    stop_after_s: float | None = None,
    on_compiled: Callable[[], None] | None = None,
) -> dict:
    """Run (or resume) training into `run_dir`; returns the last iteration's metrics.

    `max_chunks` / `stop_after_s` end the call early after a checkpoint (resume later): for
    machines with a per-command time limit. `on_compiled` is called once the first chunk is
    compiled, as training starts (benchmarks.time_to_target compiles its next phase then).
    """
    run_dir = Path(run_dir)
    # Fine-tuning: read (and check) the starting params before anything is compiled.
    start_params = checkpoint.load_init_params(cfg.init_from, cfg) if cfg.init_from and not resume else None
    run_dir.mkdir(parents=True, exist_ok=True)
    keep = tuple(stage_ends(cfg)) if cfg.curriculum else ()
    # Closed however the run ends, and closing waits for the saves in flight: no checkpoint is
    # left half-written at return or on an error (and orbax's metadata-store thread ends).
    with checkpoint.manager(run_dir, cfg.keep_checkpoints, keep_steps=keep) as mgr:
        return _train(cfg, run_dir, mgr, start_params, resume, quiet, max_chunks, stop_after_s, on_compiled)


def _train(
    cfg: config_lib.TrainConfig,
    run_dir: Path,
    mgr: ocp.CheckpointManager,
    start_params: Any,
    resume: bool,
    quiet: bool,
    max_chunks: int | None,
    stop_after_s: float | None,
    on_compiled: Callable[[], None] | None,
) -> dict:
    """`train`'s program, with the run's checkpoint manager open."""
    from tqdm import tqdm

    prog = build_program(cfg)
    ends = stage_ends(cfg)
    _, init_params = make_network(cfg.network, cfg.env.observation_size)

    def enter(state, stage: jax.Array):
        """Set the stage's density; from the second stage on, also a fresh actor head. The stage
        is data: one program serves every switch, compiled before the first chunk. (An eager
        init here made the chunk after the first switch take 34.6 s, not 14.5 s, on an H200.)"""
        fresh = init_params(jax.random.fold_in(jax.random.key(cfg.seed), 1000 + stage))[ACTOR_OUTPUT_LAYER]
        head = jax.tree.map(lambda f, k: jnp.where(stage > 0, f, k), fresh, state.params[ACTOR_OUTPUT_LAYER])
        densities = jnp.asarray([s.num_obstacles for s in cfg.curriculum], jnp.int32)
        return switch_stage(state, {ACTOR_OUTPUT_LAYER: head}, densities[stage], stage)

    t0 = time.perf_counter()
    started = time.time()  # names this call in metrics.jsonl (checkpoint.call_starts)
    step = mgr.latest_step()
    if resume and step is None:
        raise FileNotFoundError(f"--resume: no checkpoint in {str(run_dir)!r}")
    if not resume and step is not None:
        raise FileExistsError(f"{str(run_dir)!r} already holds checkpoints: pass --resume or another --run-dir")
    # An exported learner (export_policy(learner=True)) has no env state: its envs are drawn
    # from a key of its own iteration, so a warm resume does not replay the run's first forests.
    warm = resume and not checkpoint.has_item(mgr, step, "state")
    if warm and not checkpoint.has_item(mgr, step, "learner"):
        raise FileNotFoundError(f"--resume: checkpoint {step} in {str(run_dir)!r} has no train or learner state")
    key = jax.random.fold_in(jax.random.key(cfg.seed), step) if warm else jax.random.key(cfg.seed)
    like = state_like(prog, key)
    shardings = jax.tree.map(lambda x: x.sharding, like)
    # The first chunk compiles (tens of seconds on a GPU, the compiler releasing the GIL) while
    # init compiles and the first state is drawn, restored or entered into its stage.
    # A compile cannot be cancelled, and a process that exits while jaxlib compiles in a thread
    # may abort: every way out of this call shuts the compiler down, waiting for it.
    compiler = ThreadPoolExecutor(1, thread_name_prefix="compile")
    pending: dict[int, Future] = {}  # chunk length -> its compile in flight
    submitted = time.perf_counter()
    it = step if resume else 0
    if it < cfg.num_iterations:
        first_n = chunk_length(it, ends, cfg.chunk_iterations)
        pending[first_n] = compiler.submit(compile_chunk, prog, like, first_n)
    try:
        state = compile_init(prog, key, like)(key)
        logger = Logger(run_dir)
        if cfg.curriculum:
            # Out shardings as the chunk was compiled for, by construction rather than by XLA's choice.
            entered = jax.jit(enter, donate_argnums=0, out_shardings=shardings).lower(state, jnp.int32(0)).compile()
            enter_stage = lambda state, stage: entered(state, jnp.asarray(stage, jnp.int32))
        if resume:
            if warm:
                state = checkpoint.restore_learner(mgr, state, step)
                if cfg.curriculum:
                    n = cfg.curriculum[int(state.stage)].num_obstacles
                    state = jax.jit(with_density, out_shardings=shardings)(state, jnp.asarray(n, jnp.int32))
                print(f"warm resume at iteration {int(state.iteration)}: learner restored, envs drawn afresh")
            else:
                state, _ = checkpoint.restore(mgr, state)
            logger.truncate_after(int(state.iteration))
        else:
            if start_params is not None:
                # Same dtype and sharding as the fresh params, so the compiled chunk takes them as is.
                put = lambda ref, p: jax.device_put(jnp.asarray(p, ref.dtype), ref.sharding)  # noqa: E731
                params = jax.tree.map(put, state.params, start_params)
                state = state.replace(params=params)
                print(f"params from {cfg.init_from} (fresh optimiser, lambda {cfg.ppo.lambda_init})")
            checkpoint.write_config(run_dir, cfg)
            logger.path.unlink(missing_ok=True)
            if cfg.curriculum:
                state = enter_stage(state, 0)
        # The checkpoint copies compile now, while the chunk compiles, rather than after the
        # first chunk that saves, where the GPU waited for them (0.9-1.5 s per call on an H100).
        checkpoint.snapshot(state, cfg)
    except BaseException:
        compiler.shutdown()
        raise
    total = cfg.num_iterations
    it = int(state.iteration)
    batch = cfg.ppo.batch_size
    bar = tqdm(total=total * batch, initial=it * batch, unit="step", unit_scale=True, disable=quiet, file=sys.stdout)
    last: dict = {}
    compiled: dict[int, object] = {}  # chunk length -> executable (the last chunk may be shorter)
    chunks = unsaved = 0
    # The host's work for a finished chunk (metrics.jsonl, TensorBoard, progress, handing its
    # checkpoint to orbax) runs while the next chunk computes: the GPU waits between chunks only
    # for the metrics' copy, the NaN check and the next dispatch.
    unreported: tuple[list[dict], int, object] | None = None  # (rows, iterations, snapshot or None)

    def flush() -> None:
        """Do the host's work for the last finished chunk, if not done yet."""
        nonlocal unreported, last
        if unreported is None:
            return
        (rows, n, snap), unreported = unreported, None
        logger.write(rows)
        if snap is not None:
            checkpoint.write(mgr, rows[-1]["iteration"], snap, wait=False)
        last = rows[-1]
        bar.update(n * batch)
        bar.set_postfix(
            sps=f"{last['steps_per_s']:,.0f}",
            success=f"{last['success_rate']:.2f}",
            ret=f"{last['episode_return']:.1f}",
            cost=f"{last['mean_step_cost']:.3f}",
            lam=f"{last['lagrange']:.3f}",
        )

    try:
        while it < total:
            # The time limit lets at least one chunk run, so a stopped run always has a checkpoint.
            if (max_chunks is not None and chunks >= max_chunks) or (
                stop_after_s is not None and chunks and time.perf_counter() - t0 > stop_after_s
            ):
                flush()
                if unsaved:
                    checkpoint.save(mgr, it, state, cfg, wait=False)
                bar.write(f"stopping early after iteration {it}: resume with --resume --run-dir {run_dir}")
                break
            chunks += 1
            stage = next(i for i, end in enumerate(ends) if it < end)
            if cfg.curriculum and stage != int(state.stage):
                state = enter_stage(state, stage)
                bar.write(f"stage {stage}: {cfg.curriculum[stage].num_obstacles} obstacles, actor head re-initialised")
            n = chunk_length(it, ends, cfg.chunk_iterations)
            if n not in compiled:
                flush()  # a compile may take long: the last chunk's rows and checkpoint go first
                if n in pending:
                    tc, compiled[n] = submitted, pending.pop(n).result()
                else:
                    tc = time.perf_counter()
                    compiled[n] = compile_chunk(prog, like, n)
                bar.write(f"compiled the training chunk ({n} iterations) in {time.perf_counter() - tc:.1f} s")
                if on_compiled is not None and len(compiled) == 1:
                    on_compiled()
            tc = time.perf_counter()
            state, metrics = compiled[n](state)  # donates the state: a due checkpoint was copied
            flush()  # the last chunk's, while this one runs
            rows = _host_metrics(metrics)
            dt = time.perf_counter() - tc
            for i, r in enumerate(rows):
                r["iteration"] = it + i + 1
                r["env_steps"] = (it + i + 1) * batch
                r["steps_per_s"] = n * batch / dt
                r["wall_s"] = time.perf_counter() - t0
                r["call_started"] = started
                r["stage"] = stage
                r["chunk_compiles"] = len(compiled)
            bad = [r["iteration"] for r in rows if not all(math.isfinite(v) for v in r.values())]
            if bad:
                mgr.wait_until_finished()  # the save in flight is of the last good chunk
                good = mgr.latest_step()
                where = run_dir / checkpoint.CHECKPOINT_DIR / str(good) if good is not None else "none"
                msg = (
                    f"non-finite loss or metrics at iteration {bad[0]}: training stopped. Last good checkpoint: {where}"
                )
                bar.close()
                _plot(run_dir)
                raise FloatingPointError(msg)
            it += n
            unsaved += 1
            snap = None
            # Copied on the device now, before the next chunk (or stage entry) takes the state,
            # and written by orbax in the background from the flush on.
            if unsaved >= cfg.checkpoint_every or it in ends:
                snap, unsaved = checkpoint.snapshot(state, cfg), 0
            unreported = rows, n, snap
    finally:
        try:
            flush()  # a finished chunk's rows and checkpoint are kept, whatever ends the loop
        finally:
            compiler.shutdown()
    bar.close()
    _plot(run_dir)
    return last


def _plot(run_dir: Path) -> None:
    """learning_curves.png (return, success, cost, lambda; stage switches marked) in the run dir."""
    from jaxnav import render

    metrics = run_dir / checkpoint.METRICS_FILE
    if metrics.exists() and metrics.stat().st_size:
        render.learning_curves(run_dir)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m jaxnav.train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--config", help=f"YAML run config (default: {DEFAULT_CONFIG.relative_to(CONFIG_DIR.parent)})")
    p.add_argument("--run-dir", help="output folder (default: runs/<config>-<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its latest checkpoint")
    p.add_argument("--summary", action="store_true", help="print the per-module parameter table and exit")
    p.add_argument("--allow-cpu", action="store_true", help="train even without a GPU")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--stop-after-minutes", type=float, help="checkpoint and stop after this much wall time")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. ppo.num_envs=1024")
    args = p.parse_args(argv)
    try:
        if args.resume:
            if not args.run_dir:
                raise ConfigError("--resume needs --run-dir")
            cfg = checkpoint.read_config(Path(args.run_dir))
            if args.overrides or args.config:
                raise ConfigError("--resume continues with the run's own config.yaml: drop --config and overrides")
            cfg_path = Path(args.run_dir) / checkpoint.CONFIG_FILE
        else:
            cfg_path = resolve_config_path(args.config)
            cfg = config_lib.load(cfg_path, args.overrides)
        if args.summary:
            print_summary(cfg)
            return 0
        if jax.default_backend() == "cpu" and cfg_path.name == DEFAULT_CONFIG.name and not args.allow_cpu:
            _no_gpu_notice(cfg, cfg_path)
            return 0
        run_dir = Path(args.run_dir or f"runs/{cfg_path.stem}-{time.strftime('%Y%m%d-%H%M%S')}")
        print(
            f"run dir: {run_dir}  ({cfg.num_iterations} iterations x {cfg.ppo.batch_size:,} env steps, "
            f"{jax.device_count()} {jax.default_backend()} device(s))"
        )
        stop = args.stop_after_minutes * 60 if args.stop_after_minutes else None
        last = train(cfg, run_dir, resume=args.resume, quiet=args.quiet, stop_after_s=stop)
        if last:
            print(
                "final: "
                + ", ".join(
                    f"{k}={last[k]:.4g}"
                    for k in (
                        "env_steps",
                        "episode_return",
                        "success_rate",
                        "collision_rate",
                        "mean_step_cost",
                        "lagrange",
                    )
                )
            )
    except (ConfigError, FileNotFoundError, FileExistsError, FloatingPointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2 if not isinstance(e, FloatingPointError) else 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
