"""Train the Table I ablation rows (one model per variant and density) in one process.

    python -m benchmarks.ablation_runs --iterations 100 --budget-minutes 7.5 --out /tmp/abl   # GPU

Each run is `python -m jaxnav.train --config configs/<variant>.yaml env.num_obstacles=<n>`
called in-process, then exported policy-only (`checkpoint.export_policy`) with its
metrics.jsonl into `<out>/<variant>_<n>/`. One process and a persistent compilation cache
(`JAX_COMPILATION_CACHE_DIR`) mean one compile per variant: the density is data, so the three
densities share the training program. `--budget-minutes` is shared out over the runs left, so a
slow run cannot starve the rest (each run checkpoints and stops at its share). Exports hold
the learner state too: `--continue-from DIR` resumes each `DIR/<variant>_<n>` found (warm:
fresh envs, same learner) instead of starting it, so a row can grow over several GPU calls:
give the first call the final `--iterations` and a `--budget-minutes`, later calls the same.
`--archive DIR` packs each variant's exports into `DIR/ablation_<variant>.tgz`: the device
tool returns files at most two folders below $OUT, and an export's checkpoint sits deeper.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tarfile
import time
from pathlib import Path

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", "/tmp/jaxnav_jit_cache")

from jaxnav import checkpoint, train  # noqa: E402
from jaxnav import config as config_lib  # noqa: E402

VARIANTS = ("vanilla_ppo", "ppo_dsc", "ppo_dsc_safe")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--densities", type=int, nargs="+", default=[100, 200, 300])
    p.add_argument("--iterations", type=int, default=100, help="training iterations per run (whole chunks)")
    p.add_argument("--budget-minutes", type=float, default=None, help="wall-clock for all runs together")
    p.add_argument("--out", default="/tmp/ablation")
    p.add_argument("--allow-cpu", action="store_true")
    p.add_argument("--continue-from", default=None, help="folder of earlier exports to resume")
    p.add_argument("--archive", default=None, help="write one ablation_<variant>.tgz of its exports here")
    p.add_argument("overrides", nargs="*", help="key=value overrides for every run")
    args = p.parse_args()
    out = Path(args.out)
    runs = [(v, n) for v in args.variants for n in args.densities]
    t_start = time.perf_counter()
    for i, (variant, n) in enumerate(runs):
        run_dir = Path("/tmp/ablation_runs") / f"{variant}_{n}"
        shutil.rmtree(run_dir, ignore_errors=True)
        cfg = config_lib.load(Path("configs") / f"{variant}.yaml", args.overrides)
        steps = args.iterations * cfg.ppo.num_envs * cfg.ppo.unroll_length
        prev = Path(args.continue_from) / f"{variant}_{n}" if args.continue_from else None
        resume = prev is not None and prev.is_dir()
        if resume:  # its own config.yaml: the first call's --iterations and overrides hold
            shutil.copytree(prev, run_dir)
            argv = ["--run-dir", str(run_dir), "--resume", "--quiet"]
        else:
            argv = ["--config", f"configs/{variant}.yaml", "--run-dir", str(run_dir), "--quiet"]
        if args.budget_minutes is not None:
            left = args.budget_minutes - (time.perf_counter() - t_start) / 60
            argv += ["--stop-after-minutes", f"{max(left / (len(runs) - i), 0.1):.3f}"]
        if args.allow_cpu:
            argv.append("--allow-cpu")
        if not resume:
            argv += [*args.overrides, f"total_env_steps={steps}", f"env.num_obstacles={n}"]
        t0 = time.perf_counter()
        rc = train.main(argv)
        dst = out / f"{variant}_{n}"
        shutil.rmtree(dst, ignore_errors=True)
        note = f"Table I ablation row {variant}, {n} obstacles (benchmarks/ablation_runs.py)"
        checkpoint.export_policy(run_dir, dst, note=note, learner=True)
        shutil.copy(run_dir / "metrics.jsonl", dst / "metrics.jsonl")
        print(f"[ablation] {variant} {n}: rc {rc}, {time.perf_counter() - t0:.1f} s", flush=True)
    print(f"[ablation] all {len(runs)} runs: {time.perf_counter() - t_start:.1f} s", flush=True)
    if args.archive:
        for path in archive(out, args.variants, Path(args.archive)):
            print(f"[ablation] wrote {path} ({path.stat().st_size / 2**20:.1f} MiB)", flush=True)


def archive(out: Path, variants: list[str], dst: Path) -> list[Path]:
    """One tarball per variant of its exports `out/<variant>_<n>/`, paths relative to `out`
    (so `tar xzf` recreates a folder that `--continue-from` takes)."""
    dst.mkdir(parents=True, exist_ok=True)
    written = []
    for variant in variants:
        runs = sorted(d for d in out.glob(f"{variant}_*") if d.name.removeprefix(f"{variant}_").isdigit())
        if runs:
            path = dst / f"ablation_{variant}.tgz"
            with tarfile.open(path, "w:gz") as tar:
                for d in runs:
                    tar.add(d, arcname=d.name)
            written.append(path)
    return written


if __name__ == "__main__":
    main()
