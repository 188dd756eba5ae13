"""One JSON and one table for an alternating A/B (`gpu_patch_ab.sh`): the runs' JSON files,
named `PART_N_SETTING.json` (N counts all runs in order, SETTING is `base` or `cand`), merged
into one file with each part's rates, means and candidate / base ratios.

The device returns only a few files from a command, so the script keeps the per-run files
out of `$OUT` and rewrites this one file after every run (a run cut off by a timeout keeps
the ones before it).

    python -m benchmarks.ab_summary RUN_DIR --json $OUT/ab.json
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
from pathlib import Path
from typing import Any

# The rate each part's A/B is judged on, and any others worth a ratio.
METRICS = {
    "env": ("steps_per_s",),
    "upd": ("upd_samples_per_s", "fwd_samples_per_s", "grad_mb"),
    "tt": ("steps_per_s",),
}
_NAME = re.compile(r"^(?P<part>[a-z]+)_(?P<n>\d+)_(?P<setting>base|cand)\.json$")


def load_runs(run_dir: str | Path) -> list[dict[str, Any]]:
    """Every `PART_N_SETTING.json` in `run_dir`, in run order, with its first row."""
    runs = []
    for path in Path(run_dir).iterdir():
        m = _NAME.match(path.name)
        if m:
            data = json.loads(path.read_text())
            runs.append(
                dict(
                    part=m["part"], n=int(m["n"]), setting=m["setting"], device=data.get("device"), row=data["rows"][0]
                )
            )
    return sorted(runs, key=lambda r: r["n"])


def summarise(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per part and metric: each setting's mean and the candidate / base ratio of the means and
    of each consecutive pair of runs (the A/B alternates, so a pair ran side by side)."""
    out = []
    for part in dict.fromkeys(r["part"] for r in runs):
        pruns = [r for r in runs if r["part"] == part]
        for metric in METRICS.get(part, ()):
            vals = {
                s: [r["row"][metric] for r in pruns if r["setting"] == s and metric in r["row"]]
                for s in ("base", "cand")
            }
            if not (vals["base"] and vals["cand"]):
                continue
            pairs = []
            # strict=False: a part cut off by a timeout can end with an unpaired run.
            for a, b in zip(pruns[0::2], pruns[1::2], strict=False):
                if {a["setting"], b["setting"]} == {"base", "cand"} and metric in a["row"] and metric in b["row"]:
                    base, cand = (a, b) if a["setting"] == "base" else (b, a)
                    pairs.append(cand["row"][metric] / base["row"][metric])
            base_mean, cand_mean = statistics.mean(vals["base"]), statistics.mean(vals["cand"])
            out.append(
                dict(
                    part=part,
                    metric=metric,
                    base=vals["base"],
                    cand=vals["cand"],
                    base_mean=base_mean,
                    cand_mean=cand_mean,
                    ratio=cand_mean / base_mean,
                    pair_ratios=pairs,
                )
            )
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--json", default=None)
    p.add_argument("--quiet", action="store_true", help="write the JSON only")
    args = p.parse_args()
    runs = load_runs(args.run_dir)
    summary = summarise(runs)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(runs=runs, summary=summary), indent=2))
    if not args.quiet and summary:
        from benchmarks.common import print_table  # imports jax: not for the per-run --quiet calls

        table = [
            dict(
                part=s["part"],
                metric=s["metric"],
                base_mean=s["base_mean"],
                cand_mean=s["cand_mean"],
                ratio=round(s["ratio"], 3),
                pairs=" ".join(f"{x:.3f}" for x in s["pair_ratios"]),
            )
            for s in summary
        ]
        print_table(table, list(table[0]))


if __name__ == "__main__":
    main()
