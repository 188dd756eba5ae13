"""The benchmarks' JSON: every file records the XLA flags its run was given (how compiler
variants differ), and a script that records them itself must not clash with that."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from benchmarks.common import write_json


def test_write_json_records_the_flags_the_run_was_given(tmp_path, monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    write_json(str(tmp_path / "r.json"), config="c.yaml", rows=[{"steps_per_s": 1.0}])
    out = json.loads((tmp_path / "r.json").read_text())
    assert out["xla_flags"] == "--xla_cpu_enable_fast_math=false"
    assert out["config"] == "c.yaml" and out["rows"] == [{"steps_per_s": 1.0}]
    assert {"date", "device", "versions"} <= set(out)


@pytest.mark.slow  # about 70 s of CPU compile
def test_compile_time_writes_its_json_with_the_flags(tmp_path):
    # Session 65's compile-spread run on the GPU lost all six JSONs to a duplicate `xla_flags`.
    path = tmp_path / "compile.json"
    args = ["--config", "configs/smoke.yaml", "--iterations", "1", "--reps", "1", "--json", str(path)]
    args += ["ppo.num_envs=16", "ppo.unroll_length=4", "ppo.num_minibatches=1", "ppo.update_epochs=1"]
    env = dict(os.environ, XLA_FLAGS="--xla_cpu_enable_fast_math=false")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    cmd = [sys.executable, "-m", "benchmarks.compile_time", *args]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(path.read_text())
    assert result["xla_flags"] == "--xla_cpu_enable_fast_math=false"
    (row,) = result["rows"]
    assert row["chunk_compile_s"] > 0 and row["steps_per_s"] > 0 and row["iterations"] == 1
