"""benchmarks/time_to_target.py: phases chained by init_from, per-call startup, resumable calls."""

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

from benchmarks.time_to_target import chunk_timings, main, phase_configs
from jaxnav.configlib import ConfigError


def test_each_phase_starts_from_the_one_before_and_overrides_reach_all(tmp_path):
    phases = phase_configs(["configs/paper.yaml", "configs/finetune_300.yaml"], tmp_path, ["seed=2"])
    (run0, cfg0), (run1, cfg1) = phases
    assert run0 == tmp_path / "0-paper" and run1 == tmp_path / "1-finetune_300"
    assert cfg0.init_from == "" and cfg1.init_from == str(run0)  # not finetune_300.yaml's own base
    assert cfg0.seed == cfg1.seed == 2
    with pytest.raises(ConfigError, match="first phase must start from scratch"):
        phase_configs(["configs/finetune_300.yaml"], tmp_path, [])


def test_startup_and_time_between_chunks_are_the_wall_clock_less_the_compute():
    batch = 1000
    # Call 1: two chunks of 2 iterations (about 1 s of compute each, after 30 s of compile; each row
    # stamps its own wall_s); call 2 (a resume, wall_s restarts): one 1-iteration chunk of
    # 0.5 s after 20 s.
    rows = [dict(wall_s=31.0, steps_per_s=2000.0), dict(wall_s=31.001, steps_per_s=2000.0)]
    rows += [dict(wall_s=32.0, steps_per_s=2100.0), dict(wall_s=32.001, steps_per_s=2100.0)]
    rows += [dict(wall_s=20.5, steps_per_s=2000.0)]
    chunks = chunk_timings(rows, batch)
    assert [(c["iterations"], c["call_start"]) for c in chunks] == [(2, True), (2, False), (1, True)]
    # The second chunk: 1 s of wall-clock after the first, 2 x 1000 / 2100 s of it compute.
    assert [c["gap_s"] for c in chunks] == pytest.approx([30.0, 1.0 - 2000 / 2100, 20.0])
    assert [c["compute_s"] for c in chunks] == pytest.approx([1.0, 2000 / 2100, 0.5])


@pytest.mark.slow
def test_a_stopped_recipe_goes_on_where_it_stopped_and_is_evaluated(tmp_path, capsys):
    args = ["--run-dir", str(tmp_path / "r"), "--quiet", "--episodes", "4", "--targets", "0", "0", "0"]
    args += ["configs/smoke.yaml", "configs/smoke.yaml", "total_env_steps=4096", "chunk_iterations=1"]
    # A limit below one chunk: the first call checkpoints phase 0 after one chunk and stops.
    assert main([*args, "--stop-after-minutes", "0.001", "--json", str(tmp_path / "a.json")]) == 3
    first = json.loads((tmp_path / "a.json").read_text())
    assert not first["finished"] and [p["iterations"] for p in first["phases"]] == [1]
    assert main([*args, "--json", str(tmp_path / "b.json")]) == 0
    out = json.loads((tmp_path / "b.json").read_text())
    assert out["finished"] and out["all_met"] and set(out["eval"]) == {"100", "200", "300"}
    p0, p1 = out["phases"]
    assert (p0["iterations"], p0["calls"], p1["iterations"], p1["calls"]) == (2, 2, 2, 1)
    assert out["total_env_steps"] == 2 * 4096
    assert out["total_train_wall_s"] == pytest.approx(p0["train_wall_s"] + p1["train_wall_s"])
    assert all(0 < s < p0["train_wall_s"] for s in p0["startup_s"])
    # One-iteration chunks: a phase's wall-clock is its startups, compute and time between chunks.
    for p in (p0, p1):
        assert len(p["chunks"]) == 2 and p["median_chunk_steps_per_s"] > 0
        parts = sum(p["startup_s"]) + p["compute_s"] + p["between_chunks_s"]
        assert parts == pytest.approx(p["train_wall_s"])
    assert p1["between_chunks_s"] == p1["max_between_chunks_s"] == p1["chunks"][1]["gap_s"]
    # A third call trains nothing; a phase left unfinished under another config is refused.
    assert main([*args, "--json", str(tmp_path / "c.json")]) == 0
    assert json.loads((tmp_path / "c.json").read_text())["phases"] == out["phases"]
    bad = [a if a != "total_env_steps=4096" else "total_env_steps=8192" for a in args]
    assert main(bad) == 2
    assert "was started with another config" in capsys.readouterr().err


@pytest.mark.slow
def test_a_recipe_goes_on_from_its_export_on_a_fresh_run_dir(tmp_path):
    args = ["--quiet", "--episodes", "4", "--targets", "0", "0", "0"]
    args += ["configs/smoke.yaml", "configs/smoke.yaml", "total_env_steps=4096", "chunk_iterations=1"]
    tgz = tmp_path / "ttt.tgz"
    first = ["--run-dir", str(tmp_path / "old"), "--stop-after-minutes", "0.001", "--export", str(tgz)]
    assert main([*first, *args]) == 3
    with tarfile.open(tgz) as tar:  # learner exports only: no env state
        assert {Path(n).parts[0] for n in tar.getnames()} == {"0-smoke"}
        tar.extractall(tmp_path / "new", filter="data")
    assert main(["--run-dir", str(tmp_path / "new"), "--json", str(tmp_path / "b.json"), *args]) == 0
    out = json.loads((tmp_path / "b.json").read_text())
    p0, p1 = out["phases"]
    # Phase 0's first call came along in its metrics: both calls count towards the wall-clock.
    assert (p0["iterations"], p0["calls"], p1["iterations"], p1["calls"]) == (2, 2, 2, 1)
    assert out["finished"] and out["all_met"]


@pytest.mark.slow
def test_the_next_phase_compiled_ahead_is_loaded_from_the_cache(tmp_path):
    """A fresh process (the CLI), so that the persistent cache starts configured: while phase 0
    trains, phase 1's chunk compiles in a thread; phase 1's own compile then hits the cache."""
    run = tmp_path / "r"
    # Phase 1 is another program (a reward constant differs), as a fine-tune is.
    finetune = tmp_path / "finetune.yaml"
    finetune.write_text(
        Path("configs/smoke.yaml").read_text().replace("env:\n", "env:\n  collision_penalty: 150.0\n", 1)
    )
    args = ["--run-dir", str(run), "--quiet", "--episodes", "1", "--targets", "0", "0", "0"]
    args += ["configs/smoke.yaml", str(finetune), "ppo.num_envs=16", "total_env_steps=1024"]
    env = dict(os.environ, JAX_DEBUG_LOG_MODULES="jax._src.compiler")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.time_to_target", *args], env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    log = out.stdout + out.stderr
    phase1 = log[log.index("phase 1-finetune") :]
    # Phase 0 compiled its chunk; phase 1 loaded its own from the cache (with --no-ahead it
    # compiles it: the second assert fails).
    assert "cache hit for 'jit_run'" not in log[: log.index("phase 1-finetune")]
    assert "cache hit for 'jit_run'" in phase1
    assert any((run / "jax_cache").iterdir())
    # The ahead compile logs its times before phase 1 starts (to set beside slow chunks).
    assert "compiled the next phase ahead: init" in log[: log.index("phase 1-finetune")]


def test_max_phases_must_be_positive(tmp_path, capsys):
    assert main(["--run-dir", str(tmp_path / "r"), "--max-phases", "0", "configs/smoke.yaml"]) == 2
    assert "--max-phases=0: must be at least 1" in capsys.readouterr().err


@pytest.mark.slow
def test_max_phases_ends_a_call_at_a_phase_boundary(tmp_path):
    """With --max-phases 1 a call finishes the phase it works on and does not start the next;
    the next call trains that one whole, in one call (one startup)."""
    args = ["--run-dir", str(tmp_path / "r"), "--quiet", "--episodes", "4", "--targets", "0", "0", "0"]
    args += ["--max-phases", "1", "configs/smoke.yaml", "configs/smoke.yaml", "total_env_steps=4096"]
    assert main([*args, "--json", str(tmp_path / "a.json")]) == 3
    first = json.loads((tmp_path / "a.json").read_text())
    assert not first["finished"] and [(p["iterations"], p["calls"]) for p in first["phases"]] == [(2, 1)]
    assert main([*args, "--json", str(tmp_path / "b.json")]) == 0
    out = json.loads((tmp_path / "b.json").read_text())
    assert out["finished"] and [(p["iterations"], p["calls"]) for p in out["phases"]] == [(2, 1), (2, 1)]
