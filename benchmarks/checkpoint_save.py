"""How long the training loop blocks per checkpoint: synchronous against background saves.

    python -m benchmarks.checkpoint_save --config configs/paper.yaml [--saves 5] [--gap 2]

Saves a freshly initialised train state of the config (env state included, as the training
loop does) `--saves` times per mode, with `--gap` seconds of idling between saves standing in
for the next chunk's compute, and reports the seconds each `checkpoint.save` call blocked.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import jax

from benchmarks.common import median, print_table, write_json
from jaxnav import checkpoint
from jaxnav import config as config_lib
from jaxnav.train import build_program


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--saves", type=int, default=5)
    p.add_argument("--gap", type=float, default=2.0, help="seconds between saves (the next chunk's compute)")
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    cfg = config_lib.load(args.config, args.overrides)
    state = jax.block_until_ready(jax.jit(build_program(cfg).init)(jax.random.key(0)))
    mb = sum(x.nbytes for x in jax.tree.leaves(checkpoint._to_saveable(state))) / 1e6
    rows = []
    root = Path(tempfile.mkdtemp(prefix="ckpt_bench_"))
    try:
        for wait in (True, False):
            with checkpoint.manager(root / f"wait_{wait}", keep=3) as mgr:
                blocked = []
                for i in range(1, args.saves + 1):
                    t = time.perf_counter()
                    checkpoint.save(mgr, i, state, cfg, wait=wait)
                    blocked.append(time.perf_counter() - t)
                    time.sleep(args.gap)
                t = time.perf_counter()
                mgr.wait_until_finished()
                rows.append(
                    dict(
                        mode="synchronous" if wait else "background",
                        state_mb=mb,
                        median_blocked_s=median(blocked),
                        min_s=min(blocked),
                        max_s=max(blocked),
                        final_wait_s=time.perf_counter() - t,
                        complete=mgr.latest_step() == args.saves,
                    )
                )
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print_table(rows, ["mode", "state_mb", "median_blocked_s", "min_s", "max_s", "final_wait_s", "complete"])
    write_json(args.json, config=args.config, overrides=args.overrides, saves=args.saves, gap_s=args.gap, rows=rows)


if __name__ == "__main__":
    main()
