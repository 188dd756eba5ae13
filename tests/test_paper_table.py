"""The Table I tools: wall-clock over warm-resumed calls, per-density rows, the ablation archives."""

from benchmarks.paper_table import combine, markdown, merge_density_rows, pool_seeds, pooled_markdown, total_wall_s


def test_wall_clock_sums_the_calls_of_a_warm_resumed_run():
    rows = lambda walls: [dict(wall_s=w) for w in walls]  # noqa: E731 (rows from before call_started)
    assert total_wall_s(rows([10.0, 20.0, 30.0])) == 30.0  # one call
    assert total_wall_s(rows([10.0, 40.0, 5.0, 25.0, 8.0, 9.0])) == 40.0 + 25.0 + 9.0  # three calls
    # A short call, then one whose first chunk ends later than the first call's last: `wall_s`
    # does not drop, but the stamp tells the calls apart.
    stamped = [dict(wall_s=5.0, call_started=100.0), dict(wall_s=6.0, call_started=900.0)]
    stamped.append(dict(wall_s=7.0, call_started=900.0))
    assert total_wall_s(stamped) == 5.0 + 7.0
    # Unstamped: a chunk of 10 s compute ends 0.5 s after the row before it, so it began a call.
    row = lambda wall, steps, sps: dict(wall_s=wall, env_steps=steps, steps_per_s=sps)  # noqa: E731
    merged = [row(23.6, 1000, 50.0), row(24.1, 2000, 100.0), row(34.2, 3000, 99.0)]
    assert total_wall_s(merged) == 23.6 + 34.2


def fake_row(density: str, steps: int, wall: float, sr: float) -> dict:
    ev = dict(
        success_rate=sr,
        collision_rate=1 - sr,
        timeout_rate=0.0,
        abnormal_rate=0.0,
        cost_rate=0.01,
        ci95={k: (0.0, 1.0) for k in ("success_rate", "collision_rate", "timeout_rate", "abnormal_rate")},
    )
    return dict(
        method="PPO + DSC",
        paper_row="PPO + DSC",
        dsc=True,
        safe=False,
        curriculum=[],
        params=143176,
        env_steps=steps,
        train_wall_s=wall,
        card="one H200",
        run=f"runs/{density}",
        eval={density: ev},
    )


def test_per_density_models_make_one_row_with_per_model_steps_and_wall_clock():
    row = merge_density_rows([fake_row("100", 39_000_000, 96.0, 0.9), fake_row("300", 52_000_000, 120.0, 0.7)])
    assert set(row["eval"]) == {"100", "300"} and row["env_steps"] == {"100": 39_000_000, "300": 52_000_000}
    line = next(x for x in markdown([row]).splitlines() if x.startswith("| PPO + DSC |"))
    assert "| 39M / 52M | 1.6 / 2.0 min |" in line
    assert "0.900 [0.000, 1.000] / 0.86719" in line and "- / 0.70313" in line  # 200 not evaluated
    assert "0.700 [0.000, 1.000] / 0.66406" in line


def test_ablation_archive_packs_each_variant_apart(tmp_path):
    import tarfile

    from benchmarks.ablation_runs import archive

    for name in ("ppo_dsc_100", "ppo_dsc_300", "ppo_dsc_safe_100"):  # ppo_dsc_* must not take ppo_dsc_safe_*
        (tmp_path / "out" / name / "checkpoints" / "5").mkdir(parents=True)
        (tmp_path / "out" / name / "checkpoints" / "5" / "params").write_text(name)
    paths = archive(tmp_path / "out", ["ppo_dsc", "ppo_dsc_safe", "vanilla_ppo"], tmp_path / "tgz")
    assert [p.name for p in paths] == ["ablation_ppo_dsc.tgz", "ablation_ppo_dsc_safe.tgz"]
    with tarfile.open(paths[0]) as tar:
        names = set(tar.getnames())
    assert "ppo_dsc_100/checkpoints/5/params" in names and "ppo_dsc_300" in names
    assert not any(n.startswith("ppo_dsc_safe") for n in names)


def test_seeds_pool_their_episodes_and_keep_each_seeds_rate():
    from jaxnav.evaluate import wilson

    rows = []
    for seed, (sr, n) in enumerate([(0.96, 1000), (0.95, 1000), (0.91, 500)]):
        row = fake_row("300", 100_000_000, 60.0 * (seed + 1), sr)
        row["eval"]["300"]["episodes"] = n
        rows.append(dict(row, method=f"Ours (Full) [seed {seed}]", seed=seed))
    pool = pool_seeds("recipe", rows)
    ev = pool["eval"]["300"]
    assert ev["episodes"] == 2500 and pool["seeds"] == [0, 1, 2]
    assert ev["success_rate"] == (960 + 950 + 455) / 2500  # episode-weighted, not the mean of seeds
    assert ev["success_rate_ci95"] == wilson(2365, 2500)
    assert ev["collision_rate_per_seed"] == [rows[i]["eval"]["300"]["collision_rate"] for i in range(3)]
    assert "100" not in pool["eval"]  # no seed was evaluated there
    line = pooled_markdown([pool]).splitlines()[-1]
    assert "| recipe | 0, 1, 2 |" in line and "(0.910-0.960) / 0.94531" in line and "1.0-3.0 min" in line
    import pytest

    with pytest.raises(ValueError, match="at least 2"):
        pool_seeds("one", rows[:1])


def test_new_rows_replace_rows_of_the_same_name_and_go_last_or_first():
    old = [dict(method="A", v=1), dict(method="B", v=1)]
    new = [dict(method="A", v=2), dict(method="C", v=2)]
    assert [(r["method"], r["v"]) for r in combine(old, new)] == [("B", 1), ("A", 2), ("C", 2)]
    assert [(r["method"], r["v"]) for r in combine(old, new, first=True)] == [("A", 2), ("C", 2), ("B", 1)]


def test_a_fine_tuned_run_counts_the_steps_and_wall_clock_of_its_base(tmp_path):
    import json

    from benchmarks.paper_table import chained_metrics, lineage
    from jaxnav import checkpoint
    from jaxnav import config as C

    def run(name, rows, overrides):
        d = tmp_path / name
        checkpoint.write_config(d, C.load("configs/smoke.yaml", overrides))
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        return d

    base_rows = [dict(iteration=i, env_steps=100 * i, wall_s=10.0 * i, stage=i // 2) for i in (1, 2, 3, 4)]
    base = run("base", base_rows, [])
    tuned = run("tuned", [dict(iteration=i, env_steps=50 * i, wall_s=5.0 * i) for i in (1, 2)], [f"init_from={base}"])
    assert lineage(tuned) == [base, tuned]
    rows = chained_metrics(tuned)
    assert [r["env_steps"] for r in rows] == [100, 200, 300, 400, 450, 500]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [r["stage"] for r in rows] == [0, 1, 1, 2, 3, 3]  # the fine-tune is a stage of its own
    assert total_wall_s(rows) == 40.0 + 10.0
    # A base without metrics cannot be counted: say so instead of under-reporting.
    (base / "metrics.jsonl").unlink()
    import pytest

    with pytest.raises(FileNotFoundError, match="no metrics.jsonl"):
        lineage(tuned)
