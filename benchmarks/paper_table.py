"""Write results/paper/table1.md and table1.json: our Table I rows beside the paper's.

    python -m benchmarks.paper_table --row "Ours (Full)" RUN_DIR EVAL_JSON [CARD] [--row ...] --card "one H200"

Each `--row NAME RUN EVAL [CARD]` names a trained run (its config.yaml and metrics.jsonl give
the env steps, wall-clock and parameter count), the JSON that `python -m jaxnav.evaluate
--json` wrote for it and, where it differs from `--card`, the GPU it trained on. `--append`
keeps the rows already in table1.json (a row of the same name is replaced); `--first` puts
the new rows before them. Rows of Table I
without a run are listed with the paper's numbers only. Several `--row`s of one NAME make one
row of per-density models (the ablations: one model per density, each evaluated at its own):
their evaluations are merged and env steps and wall-clock are shown per model.

Wall-clock is the sum over a run's training calls: a warm resume (`--resume` from an export)
restarts `metrics.jsonl`'s `wall_s`, so every drop in it starts a new call. A fine-tuned run
(`init_from`) also counts the env steps and wall-clock of the run it started from, which must
hold its metrics.jsonl (e.g. a learner export).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

from jaxnav import checkpoint
from jaxnav.agents.networks import NetworkConfig, count_params, make_network
from jaxnav.checkpoint import chained_metrics, lineage
from jaxnav.evaluate import wilson

# Table I of the paper (success rate; 128 evaluation episodes, judging by the 1/128 steps).
PAPER = {
    "Vanilla PPO": (False, False, False, {"100": 0.83594, "200": 0.69531, "300": 0.60938}),
    "PPO + DSC": (True, False, False, {"100": 0.86719, "200": 0.70313, "300": 0.66406}),
    "PPO + DSC + Safe RL": (True, True, False, {"100": 0.96875, "200": 0.90625, "300": 0.86719}),
    "Ours (Full)": (True, True, True, {"100": 0.96875, "200": 0.95313, "300": 0.94531}),
}
DENSITIES = ("100", "200", "300")


def row_of(name: str, run: Path, eval_json: Path, card: str) -> dict:
    """A table row of `run`; a fine-tuned run counts the env steps and wall-clock of its base."""
    policy = checkpoint.load_policy(run)
    cfg = policy.config
    chain = lineage(run)
    curricula = [checkpoint.read_config(r).curriculum for r in chain]
    metrics = chained_metrics(run, chain)
    ev = json.loads(eval_json.read_text())
    paper_key = name.split(" [")[0]
    return dict(
        method=name,
        paper_row=paper_key if paper_key in PAPER else None,
        dsc=cfg.network.dsc,
        safe=cfg.ppo.safe,
        curriculum=[dict(num_obstacles=s.num_obstacles, env_steps=s.env_steps) for c in curricula for s in c],
        fine_tuned_from=[str(r) for r in chain[:-1]],
        cost_limit=cfg.ppo.cost_limit,
        seed=cfg.seed,
        params=count_params(policy.params),
        env_steps=metrics[-1]["env_steps"],
        train_wall_s=total_wall_s(metrics),
        card=card,
        run=str(run),
        eval=ev,
    )


def total_wall_s(rows: list[dict]) -> float:
    """Sum over the training calls in metrics rows of each call's last `wall_s` (every call,
    a warm resume included, starts its clock at 0)."""
    return sum(rows[i]["wall_s"] for i in checkpoint.call_ends(rows))


def merge_density_rows(rows: list[dict]) -> dict:
    """One table row from per-density models: each contributes the densities it was evaluated at."""
    out = dict(rows[0], eval={}, env_steps={}, train_wall_s={}, runs={})
    out.pop("run")  # one run per density: `runs`
    for r in rows:
        for d, ev in r["eval"].items():
            out["eval"][d] = ev
            out["env_steps"][d] = r["env_steps"]
            out["train_wall_s"][d] = r["train_wall_s"]
            out["runs"][d] = r.get("run")
    return out


def per_model(value, fmt) -> str:
    if isinstance(value, dict):
        return " / ".join(fmt(value[d]) for d in DENSITIES if d in value)
    return fmt(value)


def fmt_rate(ev: dict, key: str) -> str:
    lo, hi = ev["ci95"][key]
    return f"{ev[key]:.3f} [{lo:.3f}, {hi:.3f}]"


def markdown(rows: list[dict]) -> str:
    out = [
        "| method | DSC | Safe RL | curriculum | params | env steps | train wall-clock | card | "
        + " | ".join(f"SR ({d}) ours [95% CI] / paper" for d in DENSITIES)
        + " | collision (300) | timeout (300) | abnormal (300) | cost rate (300) |",
        "| --- | :-: | :-: | :-: | ---: | ---: | ---: | --- | "
        + " | ".join("---" for _ in DENSITIES)
        + " | --- | --- | --- | --- |",
    ]
    mark = {True: "yes", False: "no"}
    done = {r["paper_row"] for r in rows}
    for r in rows:
        paper = PAPER.get(r["paper_row"] or "", (None, None, None, {}))[3]
        srs = [
            (fmt_rate(r["eval"][d], "success_rate") if d in r["eval"] else "-") + f" / {paper.get(d, '-')}"
            for d in DENSITIES
        ]
        ev300 = r["eval"].get("300")
        out.append(
            f"| {r['method']} | {mark[r['dsc']]} | {mark[r['safe']]} | {mark[bool(r['curriculum'])]} | "
            f"{r['params']:,} | {per_model(r['env_steps'], lambda x: f'{x / 1e6:.0f}M')} | "
            f"{per_model(r['train_wall_s'], lambda x: f'{x / 60:.1f}')} min | {r['card']} | "
            + " | ".join(srs)
            + "".join(
                f" | {fmt_rate(ev300, k) if ev300 else '-'}"
                for k in ("collision_rate", "timeout_rate", "abnormal_rate")
            )
            + " | "
            + (f"{ev300['cost_rate']:.4f}" if ev300 else "-")
            + " |"
        )
    for name, (dsc, safe, cur, sr) in PAPER.items():
        if name not in done:
            params = count_params(jax.eval_shape(make_network(NetworkConfig(dsc=dsc))[1], jax.random.key(0)))
            out.append(
                f"| {name} (not trained here) | {mark[dsc]} | {mark[safe]} | {mark[cur]} | {params:,} | - | - | - | "
                + " | ".join(f"- / {sr[d]}" for d in DENSITIES)
                + " | - | - | - | - |"
            )
    return "\n".join(out) + "\n"


POOLED = ("success_rate", "collision_rate", "timeout_rate", "abnormal_rate")


def pool_seeds(label: str, rows: list[dict]) -> dict:
    """One recipe over several seeds: per density, each outcome's rate over all their episodes
    (a Wilson interval of the pooled count: the spread of episodes, not of seeds) and the
    per-seed range (the spread of seeds), with the seeds' env steps and wall-clock ranges."""
    if len(rows) < 2:
        raise ValueError(f"pooling {label!r} needs at least 2 rows, got {len(rows)}")
    out: dict = dict(label=label, methods=[r["method"] for r in rows], seeds=[r["seed"] for r in rows], eval={})
    for d in DENSITIES:
        evs = [r["eval"][d] for r in rows if d in r["eval"]]
        if len(evs) != len(rows):
            continue
        n = sum(e["episodes"] for e in evs)
        dens: dict = {"episodes": n}
        for key in POOLED:
            k = round(sum(e[key] * e["episodes"] for e in evs))
            dens[key] = k / n
            dens[f"{key}_ci95"] = wilson(k, n)
            dens[f"{key}_per_seed"] = [e[key] for e in evs]
        out["eval"][d] = dens
    out["env_steps"] = [r["env_steps"] for r in rows]
    out["train_wall_s"] = [r["train_wall_s"] for r in rows]
    return out


def pooled_markdown(pools: list[dict]) -> str:
    """The pooled rows: rate over all seeds' episodes [95% CI] (per-seed min-max)."""
    out = [
        "| recipe | seeds | "
        + " | ".join(f"SR ({d}) [95% CI] (seed range) / paper" for d in DENSITIES)
        + " | collision (300) [95% CI] (seed range) | train wall-clock per seed |",
        "| --- | --- | " + " | ".join("---" for _ in DENSITIES) + " | --- | --- |",
    ]
    paper = PAPER["Ours (Full)"][3]

    def cell(ev: dict | None, key: str) -> str:
        if ev is None:
            return "-"
        lo, hi = ev[f"{key}_ci95"]
        per = ev[f"{key}_per_seed"]
        return f"{ev[key]:.3f} [{lo:.3f}, {hi:.3f}] ({min(per):.3f}-{max(per):.3f})"

    for p in pools:
        walls = [w / 60 for w in p["train_wall_s"]]
        out.append(
            f"| {p['label']} | {', '.join(map(str, p['seeds']))} | "
            + " | ".join(f"{cell(p['eval'].get(d), 'success_rate')} / {paper[d]}" for d in DENSITIES)
            + f" | {cell(p['eval'].get('300'), 'collision_rate')} | {min(walls):.1f}-{max(walls):.1f} min |"
        )
    return "\n".join(out) + "\n"


def combine(old: list[dict], new: list[dict], first: bool = False) -> list[dict]:
    """The table's rows: `old` without those `new` replaces (same method name), then `new`
    (or `new` first)."""
    names = {r["method"] for r in new}
    kept = [r for r in old if r["method"] not in names]
    return new + kept if first else kept + new


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--row", nargs="+", action="append", metavar="NAME RUN EVAL_JSON [CARD]", required=True)
    p.add_argument("--card", required=True, help="the GPU the runs trained on (unless a row names its own)")
    p.add_argument("--append", action="store_true", help="keep the rows already in OUT/table1.json")
    p.add_argument("--first", action="store_true", help="put the new rows before the kept ones (the shipped model)")
    p.add_argument("--out", default="results/paper")
    p.add_argument(
        "--pool",
        nargs="+",
        action="append",
        default=[],
        metavar="LABEL METHOD",
        help="also pool the table rows METHOD... (one recipe, several seeds) as LABEL",
    )
    args = p.parse_args()
    for r in args.row:
        if len(r) not in (3, 4):
            p.error(f"--row takes NAME RUN EVAL_JSON [CARD], got {r}")
    by_name: dict[str, list[dict]] = {}
    for r in args.row:
        by_name.setdefault(r[0], []).append(row_of(r[0], Path(r[1]), Path(r[2]), r[3] if len(r) == 4 else args.card))
    new = [rs[0] if len(rs) == 1 else merge_density_rows(rs) for rs in by_name.values()]
    out = Path(args.out)
    kept = json.loads((out / "table1.json").read_text()) if args.append and (out / "table1.json").exists() else {}
    rows = combine(kept.get("rows", []), new, first=args.first)
    by_method = {r["method"]: r for r in rows}
    # Kept pools are recomputed, so that they follow rows replaced in this call.
    asked = {label for label, *_ in args.pool}
    specs = [[q["label"], *q["methods"]] for q in kept.get("pooled", []) if q["label"] not in asked] + args.pool
    for label, *methods in specs:
        missing = [m for m in methods if m not in by_method]
        if missing:
            p.error(f"--pool {label!r}: no table row named {missing}")
    pools = [pool_seeds(label, [by_method[m] for m in methods]) for label, *methods in specs]
    out.mkdir(parents=True, exist_ok=True)
    table = {"rows": rows, "pooled": pools, "paper": {k: v[3] for k, v in PAPER.items()}}
    (out / "table1.json").write_text(json.dumps(table, indent=2))
    md = markdown(rows) + ("\nSeeds pooled:\n\n" + pooled_markdown(pools) if pools else "")
    (out / "table1.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
