"""The benchmarks' JSON: every file records the XLA flags its run was given (how compiler
variants differ), and a script that records them itself must not clash with that."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from benchmarks.common import bytes_accessed, write_json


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


def test_ab_summary_pairs_runs_side_by_side_and_ratios_the_means(tmp_path):
    from benchmarks.ab_summary import load_runs, summarise

    # Training alternates cand, base, cand, base; run 10 must sort after run 9, not after run 1.
    rates = {"tt_7_cand": 3.0, "tt_8_base": 2.0, "tt_9_cand": 4.0, "tt_10_base": 5.0}
    for name, rate in rates.items():
        write_json(str(tmp_path / f"{name}.json"), rows=[{"steps_per_s": rate, "num_envs": 8}])
    write_json(str(tmp_path / "upd_1_base.json"), rows=[{"upd_samples_per_s": 10.0, "fwd_samples_per_s": 1.0}])
    (tmp_path / "log.txt").write_text("not a run")
    runs = load_runs(tmp_path)
    assert [(r["part"], r["n"]) for r in runs] == [("upd", 1), ("tt", 7), ("tt", 8), ("tt", 9), ("tt", 10)]
    (tt,) = summarise(runs)  # the update part has no candidate run, so no ratio
    assert tt["metric"] == "steps_per_s" and tt["base"] == [2.0, 5.0] and tt["cand"] == [3.0, 4.0]
    assert tt["ratio"] == pytest.approx(3.5 / 3.5)
    assert tt["pair_ratios"] == pytest.approx([3.0 / 2.0, 4.0 / 5.0])


def test_bytes_accessed_counts_what_a_compiled_program_reads_and_writes():
    import jax.numpy as jnp

    a, b = jnp.ones((256, 512)), jnp.ones((512, 128))
    assert bytes_accessed(lambda x: x * 2, (a,)) == 2 * a.nbytes
    assert bytes_accessed(lambda x, y: x @ y, (a, b)) == a.nbytes + b.nbytes + 256 * 128 * 4


def test_env_throughput_variants_set_the_mass_matrix_factor():
    """`-dense` / `-sparse` switch `opt.jacobian` in the model the step runs and in its initial
    data, whose M is [nv, nv] dense and [nC] sparse."""
    from benchmarks.env_throughput import make_env
    from jaxnav.env import EnvConfig

    base = EnvConfig(num_obstacles=4, max_obstacles=4)
    for suffix, jac, shape in (
        ("-dense", mujoco.mjtJacobian.mjJAC_DENSE, (6, 6)),
        ("-sparse", mujoco.mjtJacobian.mjJAC_SPARSE, (6,)),
    ):
        env, kind = make_env(f"physics-eulerdamp{suffix}", base)
        assert kind == "physics"
        assert env._mj_model.opt.jacobian == jac
        assert not env._mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
        assert env._data0._impl.M.shape == shape


def test_env_throughput_staggers_episode_clocks_so_that_steps_reset_envs():
    """From fresh episodes no env finishes in a short timed call (so the reset loop would skip
    every step); with staggered clocks timeouts end episodes at a steady rate, as in training."""
    import jax

    from benchmarks.common import stagger_clocks
    from benchmarks.env_throughput import rollout_fn
    from jaxnav.env import EnvConfig, NavEnv
    from jaxnav.vec_env import VecNavEnv

    env = NavEnv(EnvConfig(num_obstacles=4, max_obstacles=4, max_episode_seconds=0.4))  # 20 steps
    vec = VecNavEnv(env, 16)
    fresh = jax.jit(vec.reset)(jax.random.key(0))
    staggered = stagger_clocks(fresh, env.config.max_episode_steps, jax.random.key(1))
    clocks = np.asarray(staggered.info["steps"])
    assert clocks.min() >= 0 and clocks.max() < env.config.max_episode_steps and len(set(clocks)) > 4
    run = jax.jit(rollout_fn(vec.step, 5))
    assert float(run(fresh, jax.random.key(2))[1]) == 0.0
    assert float(run(staggered, jax.random.key(2))[1]) >= 1.0  # 16 envs x 5 of 20 steps: about 4


@pytest.mark.slow  # about 2 min of CPU compile (two training programs)
def test_train_throughput_times_steps_that_reset_envs():
    """`train_throughput` times from staggered clocks, so episodes end in the timed steps as in
    training's steady state; from fresh episodes none ends in 4 steps (session 77: the reset loop
    then skipped almost every timed step, and the benchmark ran 5% faster than training)."""
    from benchmarks.train_throughput import measure
    from jaxnav import config as config_lib

    over = ["ppo.num_envs=32", "ppo.unroll_length=4", "ppo.num_minibatches=1", "ppo.update_epochs=1"]
    cfg = config_lib.load("configs/smoke.yaml", [*over, "env.max_episode_seconds=0.8"])  # 20 steps
    row = measure(cfg, iterations=1, reps=1)
    # 32 envs x 4 of 20 steps: about 6.4 episodes by timeout, 1.6 a step.
    assert 0.5 <= row["finished_per_step"] <= 4.0 and row["steps_per_s"] > 0
    assert measure(cfg, iterations=1, reps=1, fresh_episodes=True)["finished_per_step"] == 0.0


def test_bytes_floor_counts_each_tensor_once_per_pass():
    """The paper encoder's shapes (networks.py's table), and the floor's arithmetic by hand for
    two layers: conv1 (first: no input gradient) and dsc4's depthwise half (no activation)."""
    from benchmarks.bytes_floor import floor_bytes, layers
    from jaxnav.agents.networks import NetworkConfig

    cfg = NetworkConfig(compute_dtype="bfloat16")
    outs = {r["layer"]: r["y"] for r in layers(cfg)}
    assert outs == {
        "conv1": 18 * 4 * 16,
        "conv2": 9 * 4 * 64,
        "dsc3_depthwise": 9 * 2 * 64,
        "dsc3_pointwise": 9 * 2 * 128,
        "dsc4_depthwise": 3 * 1 * 128,
        "dsc4_pointwise": 3 * 1 * 128,
        "embed": 128,
    }
    rows = {r["layer"]: r for r in floor_bytes(cfg)}
    # conv1: forward reads 144 and writes 1,152; backward reads dy, y and x: 2 bytes each.
    assert rows["conv1"]["fwd_bytes"] == 2 * (144 + 1152) and rows["conv1"]["bwd_bytes"] == 2 * (1152 + 1152 + 144)
    # dsc4 depthwise: no ELU, so the backward reads dy and x and writes dx.
    assert rows["dsc4_depthwise"]["bwd_bytes"] == 2 * (384 + 2304 + 2304)
    assert floor_bytes(NetworkConfig())[0]["fwd_bytes"] == 4 * (144 + 1152)  # float32: 4 bytes
    standard = {r["layer"] for r in layers(NetworkConfig(dsc=False))}
    assert standard == {"conv1", "conv2", "conv3", "conv4", "embed"}


@pytest.mark.slow  # about 35 s of CPU compile (brax compiles its epoch twice)
def test_vs_brax_times_brax_epochs_after_both_compiling_ones():
    """brax's PPO compiles its training epoch on the first call and again on the second: both are
    warm-up, and only the `reps` epochs after them are timed (until session 79 the second one was
    timed too). Fails if brax runs another number of epochs than asked, or stops recompiling (then
    one warm-up epoch would do)."""
    from benchmarks.vs_brax import BRAX_WARMUP_EPOCHS, brax_sps
    from jaxnav import config as config_lib

    overrides = ["ppo.num_envs=16", "ppo.unroll_length=4", "ppo.num_minibatches=1", "ppo.update_epochs=1"]
    cfg = config_lib.load("configs/smoke.yaml", overrides)
    row = brax_sps(cfg, iterations=1, reps=2, hidden=(8,))
    sps = row["sps_epochs"]
    assert len(sps) == BRAX_WARMUP_EPOCHS + 2
    assert row["steps_per_s"] == float(np.median(sps[BRAX_WARMUP_EPOCHS:]))
    # Each warm-up epoch compiles (seconds), a timed one runs 64 env steps (milliseconds).
    assert max(sps[:BRAX_WARMUP_EPOCHS]) < 0.2 * min(sps[BRAX_WARMUP_EPOCHS:]), sps
