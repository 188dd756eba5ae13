import dataclasses
import inspect
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import checkpoint
from jaxnav import config as C
from jaxnav.agents import distributions
from jaxnav.configlib import ConfigError
from jaxnav.evaluate import rollout_episodes
from jaxnav.train import main, train

CLOCKS = ("steps_per_s", "wall_s", "call_started")  # differ between equal runs

TINY = [
    "ppo.num_envs=8",
    "ppo.unroll_length=8",
    "ppo.num_minibatches=2",
    "ppo.update_epochs=1",
    "chunk_iterations=2",
    "total_env_steps=384",
]  # 6 iterations in 3 chunks


@pytest.fixture(scope="module")
def tiny_cfg():
    return C.load("configs/smoke.yaml", TINY)


@pytest.fixture(scope="module")
def one_chunk_run(tmp_path_factory, tiny_cfg):
    """A run stopped after its first chunk (iteration 2); tests copy it before changing it."""
    path = tmp_path_factory.mktemp("runs") / "one_chunk"
    train(tiny_cfg, path, quiet=True, max_chunks=1)
    return path


@pytest.fixture(scope="module")
def full_run(tmp_path_factory, tiny_cfg):
    """All 6 iterations of `tiny_cfg` in one call; tests read it and do not change it."""
    path = tmp_path_factory.mktemp("runs") / "full"
    train(tiny_cfg, path, quiet=True)
    return path


def copy_run(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def read_metrics(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def leaves_equal(a, b):
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def assert_same_run(a, b) -> tuple[list[dict], list[dict]]:
    """Runs `a` and `b` end with the same params and logged the same rows (clocks aside)."""
    assert leaves_equal(checkpoint.load_policy(a).params, checkpoint.load_policy(b).params)
    ma, mb = read_metrics(a), read_metrics(b)
    assert len(ma) == len(mb)
    for ra, rb in zip(ma, mb, strict=True):
        assert {k: v for k, v in ra.items() if k not in CLOCKS} == {k: v for k, v in rb.items() if k not in CLOCKS}
    return ma, mb


def test_train_and_policy_io_close_their_checkpoint_managers(tmp_path, tiny_cfg, one_chunk_run, monkeypatch):
    """Every orbax manager that a run, a load or an export opens is closed before it returns
    (orbax's documented use: its metadata-store thread ends then, not whenever the garbage
    collector gets to it), including when the call fails."""
    opened = []

    def spy(*args, **kwargs):
        mgr = make(*args, **kwargs)
        opened.append(mgr)
        close = mgr.close
        mgr.close = lambda: (opened.remove(mgr), close())[1]
        return mgr

    make = checkpoint.manager
    monkeypatch.setattr(checkpoint, "manager", spy)
    run = copy_run(one_chunk_run, tmp_path / "r")
    train(tiny_cfg, run, resume=True, quiet=True, max_chunks=1)
    checkpoint.load_policy(run)
    checkpoint.export_policy(run, tmp_path / "export", learner=True)
    checkpoint.load_policy(tmp_path / "export")
    with pytest.raises(FileExistsError):
        train(tiny_cfg, run, quiet=True)  # a run directory that holds checkpoints needs --resume
    assert opened == []


def test_resume_continues_bit_for_bit(tmp_path, tiny_cfg, one_chunk_run, full_run, open_manager):
    copy_run(one_chunk_run, tmp_path / "b")
    assert open_manager(tmp_path / "b").latest_step() == 2
    train(tiny_cfg, tmp_path / "b", resume=True, quiet=True)
    ma, mb = assert_same_run(full_run, tmp_path / "b")
    assert [r["iteration"] for r in mb] == [1, 2, 3, 4, 5, 6]
    assert checkpoint.call_starts(ma) == [0] and checkpoint.call_starts(mb) == [0, 2]  # the resume is a call
    # The rows say where each chunk and call began (how benchmarks.time_to_target splits a run).
    from benchmarks.time_to_target import chunk_timings

    chunks = chunk_timings(mb, tiny_cfg.ppo.batch_size)
    assert [(c["end_iteration"], c["iterations"], c["call_start"]) for c in chunks] == [
        (2, 2, True),
        (4, 2, True),
        (6, 2, False),
    ]
    assert all(0 < c["compute_s"] and 0 < c["compute_s"] + c["gap_s"] <= c["wall_s"] for c in chunks)
    # The whole train state round-trips, not just the params.
    mgr = open_manager(full_run)
    from jaxnav.train import build_program

    like = jax.jit(build_program(tiny_cfg).init)(jax.random.key(1))
    state, saved_cfg = checkpoint.restore(mgr, like)
    assert int(state.iteration) == 6 and saved_cfg == C.to_dict(tiny_cfg)
    assert state.env_state.obs.shape == (8, 157)


def check_state_like(cfg) -> int:
    """The state's shapes and shardings traced without compiling init (the first chunk compiles
    from them while init compiles) are what init compiled with only its own constraints
    returns; init pinned to them returns them too. Returns how many leaves are split. (Also
    run on two CPU devices below.)"""
    import jax

    from jaxnav.train import build_program, compile_init, state_like

    prog = build_program(cfg)
    key = jax.random.key(0)
    like = state_like(prog, key)
    free = jax.jit(prog.init).lower(key).compile()
    pinned = compile_init(prog, key, like)
    flat = jax.tree.leaves(like)
    for a, b, s in zip(flat, jax.tree.leaves(free.out_info), jax.tree.leaves(free.output_shardings), strict=True):
        assert (a.shape, a.dtype) == (b.shape, b.dtype)
        # (XLA calls an empty leaf replicated whatever it was constrained to: no data to place.)
        assert 0 in a.shape or a.sharding.is_equivalent_to(s, len(a.shape)), (a.shape, a.sharding, s)
    for a, s in zip(flat, jax.tree.leaves(pinned.output_shardings), strict=True):
        assert a.sharding.is_equivalent_to(s, len(a.shape))
    return sum(not a.sharding.is_fully_replicated for a in flat)


def test_state_like_traces_the_shapes_and_shardings_init_returns(tiny_cfg):
    check_state_like(tiny_cfg)


def test_checkpoint_every_skips_saves_but_never_the_last_chunk_of_a_call(tmp_path, tiny_cfg, open_manager):
    cfg = C.load("configs/smoke.yaml", [*TINY, "checkpoint_every=2"])
    run = tmp_path / "r"
    train(cfg, run, quiet=True, max_chunks=1)  # not due after one chunk, but the call stops there
    assert open_manager(run).all_steps() == [2]
    train(cfg, run, resume=True, quiet=True)  # iteration 4 is skipped, 6 is due (and the end)
    assert sorted(open_manager(run).all_steps()) == [2, 6]
    assert [r["iteration"] for r in read_metrics(run)] == [1, 2, 3, 4, 5, 6]
    # Each row logs the fractions of rollout steps that took the env's batch-wide branches.
    fracs = [r[f"{k}_frac"] for r in read_metrics(run) for k in ("lists_remade", "reset_overflow", "full_bootstrap")]
    assert all(0.0 <= f <= 1.0 for f in fracs), fracs


def test_exported_learner_warm_resumes_with_the_same_learner(tmp_path, tiny_cfg, one_chunk_run, open_manager):
    """export_policy(learner=True) drops the env state; --resume on it restores params, Adam
    moments, lambda, rng, iteration and stage exactly, draws fresh envs, and trains on."""
    from jaxnav.train import build_program

    dst = checkpoint.export_policy(one_chunk_run, tmp_path / "carry", learner=True)
    size = lambda d: sum(f.stat().st_size for f in d.rglob("*") if f.is_file())  # noqa: E731
    src = one_chunk_run / "checkpoints" / "2"
    assert size(dst) < size(src) - size(src / "state") / 2
    mgr = open_manager(dst)
    assert not checkpoint.has_item(mgr, 2, "state") and checkpoint.has_item(mgr, 2, "learner")
    prog = build_program(tiny_cfg)
    like = jax.jit(prog.init)(jax.random.key(7))
    full, _ = checkpoint.restore(open_manager(one_chunk_run), like)
    warm = checkpoint.restore_learner(mgr, like)
    for f in checkpoint.LEARNER_FIELDS:
        a, b = (checkpoint._to_saveable(getattr(s, f)) for s in (warm, full))  # keys as data
        assert leaves_equal(a, b), f
    assert not leaves_equal(warm.env_state.obs, full.env_state.obs)
    assert int(warm.iteration) == 2

    (dst / "metrics.jsonl").write_text((one_chunk_run / "metrics.jsonl").read_text())
    train(tiny_cfg, dst, resume=True, quiet=True)
    assert [r["iteration"] for r in read_metrics(dst)] == [1, 2, 3, 4, 5, 6]
    assert open_manager(dst).latest_step() == 6
    assert not leaves_equal(checkpoint.load_policy(dst).params, full.params)
    with pytest.raises(FileNotFoundError, match="no learner state"):
        checkpoint.export_policy(checkpoint.export_policy(one_chunk_run, tmp_path / "p"), tmp_path / "q", learner=True)


def test_a_background_save_survives_the_state_being_freed(tmp_path, tiny_cfg, one_chunk_run, open_manager):
    """The training loop donates the state to the next chunk while its checkpoint is written
    (save(wait=False)): freeing every device buffer right after save returns must not change
    the files."""
    from jaxnav.train import build_program

    like = jax.jit(build_program(tiny_cfg).init)(jax.random.key(1))
    state, _ = checkpoint.restore(open_manager(one_chunk_run), like)
    expected = jax.device_get(checkpoint._to_saveable(state))
    mgr = open_manager(tmp_path / "run")
    checkpoint.write_config(tmp_path / "run", tiny_cfg)
    checkpoint.save(mgr, 2, state, tiny_cfg, wait=False)
    for x in jax.tree.leaves(state):
        x.delete()  # what donation does to the buffers
    assert all(x.is_deleted() for x in jax.tree.leaves(state))
    mgr.wait_until_finished()
    restored, saved_cfg = checkpoint.restore(open_manager(tmp_path / "run"), like)
    assert leaves_equal(checkpoint._to_saveable(restored), expected)
    assert saved_cfg == C.to_dict(tiny_cfg)
    assert leaves_equal(checkpoint.load_policy(tmp_path / "run").params, restored.params)


def test_checkpoints_are_packed_and_leaf_by_leaf_ones_still_restore(tmp_path, tiny_cfg, one_chunk_run, open_manager):
    """`state` and `learner` are saved as one array per dtype (orbax's cost is per array); a
    checkpoint written leaf by leaf, as before, restores to the same state and learner."""
    import orbax.checkpoint as ocp

    from jaxnav.train import build_program

    like = jax.jit(build_program(tiny_cfg).init)(jax.random.key(1))
    mgr = open_manager(one_chunk_run)
    state, saved_cfg = checkpoint.restore(mgr, like)
    for item, tree in (("state", state), ("learner", checkpoint._learner(state))):
        keys = checkpoint._saved(mgr, 2, item).tree
        dtypes = {str(x.dtype) for x in checkpoint._to_saveable(tree).values()}
        assert sorted(keys) == sorted(checkpoint.PACKED + d for d in dtypes), item
        assert len(jax.tree.leaves(tree)) > 3 * len(keys)
    # Same sizes per dtype, other shapes: the saved layout, not orbax, must refuse it.
    flat_params = like.replace(params=jax.tree.map(lambda x: x.reshape(-1), like.params))
    with pytest.raises(ConfigError, match=r"checkpoint 2 \(state\) does not match .* leaves differ"):
        checkpoint.restore(mgr, flat_params)

    old = open_manager(tmp_path / "old")
    old.save(
        2,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave(checkpoint._to_saveable(state)),
            learner=ocp.args.StandardSave(checkpoint._to_saveable(checkpoint._learner(state))),
            config=ocp.args.JsonSave(saved_cfg),
        ),
    )
    old.wait_until_finished()
    assert not any(k.startswith(checkpoint.PACKED) for k in checkpoint._saved(old, 2, "state").tree)
    restored, cfg_dict = checkpoint.restore(old, like)
    assert cfg_dict == saved_cfg
    assert leaves_equal(checkpoint._to_saveable(restored), checkpoint._to_saveable(state))
    warm = checkpoint.restore_learner(old, like)
    assert leaves_equal(
        checkpoint._to_saveable(checkpoint._learner(warm)), checkpoint._to_saveable(checkpoint._learner(state))
    )


def test_a_flat_optimizer_state_round_trips_and_the_other_layout_is_refused(tmp_path, tiny_cfg, open_manager):
    """configs/paper.yaml runs Adam on one raveled vector: its state must save, restore and warm
    resume, and a run of the other layout must get a clear error, not a scrambled state."""
    from jaxnav.train import build_program

    flat_cfg = C.load("configs/smoke.yaml", [*TINY, "ppo.flat_optimizer=true"])
    like = jax.jit(build_program(flat_cfg).init)(jax.random.key(1))
    n_params = sum(x.size for x in jax.tree.leaves(like.params))
    assert any(x.shape == (n_params,) for x in jax.tree.leaves(like.opt_state))  # moments: one vector
    moments = jax.tree.map(lambda x: x + jnp.arange(x.size, dtype=x.dtype).reshape(x.shape), like.opt_state)
    state = like.replace(opt_state=moments)
    mgr = open_manager(tmp_path / "flat")
    checkpoint.save(mgr, 3, state, flat_cfg)
    restored, saved_cfg = checkpoint.restore(mgr, like)
    assert saved_cfg["ppo"]["flat_optimizer"] is True
    assert leaves_equal(checkpoint._to_saveable(restored), checkpoint._to_saveable(state))
    warm = checkpoint.restore_learner(mgr, like)
    assert leaves_equal(warm.opt_state, state.opt_state)
    per_leaf = jax.jit(build_program(tiny_cfg).init)(jax.random.key(1))
    with pytest.raises(ConfigError, match=r"checkpoint 3 \(learner\) does not match"):
        checkpoint.restore_learner(mgr, per_leaf)


def test_load_policy_is_jittable_and_vmappable(tiny_cfg, one_chunk_run):
    assert (one_chunk_run / "learning_curves.png").stat().st_size > 10_000
    policy = checkpoint.load_policy(one_chunk_run)
    assert policy.env_config == tiny_cfg.env and policy.config == tiny_cfg
    obs = jax.random.uniform(jax.random.key(0), (5, 157))
    a = jax.jit(policy)(obs[0])
    assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)
    batched = jax.jit(jax.vmap(policy))(obs)
    np.testing.assert_allclose(batched, policy(obs), atol=1e-5)
    np.testing.assert_allclose(batched[0], a, atol=1e-5)
    sampled = jax.jit(policy)(obs, jax.random.key(3))
    assert sampled.shape == (5, 3) and not np.allclose(sampled, batched)
    # A sampled action is drawn as the run's rollout drew its actions.
    dist, key = policy.distribution(obs), jax.random.key(3)
    draws = {s: distributions.to_action(dist.sample(key, s)) for s in ("jax", "loopless")}
    assert not np.allclose(draws["jax"], draws["loopless"])
    for sampler, expect in draws.items():
        cfg = dataclasses.replace(tiny_cfg, ppo=dataclasses.replace(tiny_cfg.ppo, beta_sampler=sampler))
        np.testing.assert_allclose(checkpoint.Policy(policy.params, policy.net, cfg)(obs, key), expect, atol=1e-6)
    # One checkpoint folder loads too.
    checkpoint.load_policy(one_chunk_run / "checkpoints" / "2")


def test_exported_policy_is_small_and_acts_like_the_run(tmp_path, one_chunk_run):
    dst = checkpoint.export_policy(one_chunk_run, tmp_path / "shipped", note="trained by a test")
    size = sum(f.stat().st_size for f in dst.rglob("*") if f.is_file())
    full = sum(f.stat().st_size for f in one_chunk_run.rglob("*") if f.is_file())
    assert size < full / 3 and (dst / "README.md").read_text() == "trained by a test"
    a, b = checkpoint.load_policy(one_chunk_run), checkpoint.load_policy(dst)
    assert leaves_equal(a.params, b.params) and a.config == b.config
    obs = jax.random.uniform(jax.random.key(0), (4, 157))
    np.testing.assert_array_equal(a(obs), b(obs))
    with pytest.raises(FileExistsError, match="not empty"):
        checkpoint.export_policy(one_chunk_run, dst)


def test_load_policy_rejects_other_configs_and_missing_paths(tmp_path, tiny_cfg, one_chunk_run):
    copy_run(one_chunk_run, tmp_path / "r")
    other = C.load("configs/smoke.yaml", [*TINY, "network.trunk=[32]"])
    with pytest.raises(ConfigError, match="network.trunk"):
        checkpoint.load_policy(tmp_path / "r", expect=other)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        checkpoint.load_policy(tmp_path / "nope")
    # A checkpoint whose config.yaml was swapped for another network fails with a clear error.
    checkpoint.write_config(tmp_path / "r", other)
    with pytest.raises(ConfigError, match="does not match"):
        checkpoint.load_policy(tmp_path / "r")


def test_init_from_starts_a_new_run_from_trained_params(tmp_path, one_chunk_run):
    src = checkpoint.load_policy(one_chunk_run)
    # A near-zero learning rate: after one chunk the params are still the source's, while a
    # run without init_from starts from another seed's random init, far from them.
    tune = [*TINY, "seed=1", "ppo.learning_rate=1e-12", "env.num_obstacles=4", "ppo.lambda_init=0.3"]
    # Another lowering of the same network (smoke.yaml's is `folded`) may fine-tune it.
    ft_cfg = C.load("configs/smoke.yaml", [*tune, "network.conv_impl=bmm_cm", f"init_from={one_chunk_run}"])
    train(ft_cfg, tmp_path / "ft", quiet=True, max_chunks=1)
    train(C.load("configs/smoke.yaml", tune), tmp_path / "scratch", quiet=True, max_chunks=1)
    ft, scratch = (checkpoint.load_policy(tmp_path / d) for d in ("ft", "scratch"))
    gap = lambda a, b: max(
        float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
        for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True)
    )
    assert gap(ft, src) < 1e-6 < 1e-2 < gap(scratch, src)
    assert read_metrics(tmp_path / "ft")[0]["lagrange"] >= 0.3 - 0.05  # lambda_init, one dual step
    assert checkpoint.read_config(tmp_path / "ft").init_from == str(one_chunk_run)
    # Another network, or a missing path, is refused before training with the reason.
    with pytest.raises(ConfigError, match="network.trunk"):
        train(
            C.load("configs/smoke.yaml", [*TINY, "network.trunk=[32]", f"init_from={one_chunk_run}"]),
            tmp_path / "bad",
            quiet=True,
            max_chunks=1,
        )
    assert (
        main(
            [
                "--config",
                "configs/smoke.yaml",
                "--run-dir",
                str(tmp_path / "m"),
                *TINY,
                f"init_from={tmp_path / 'nope'}",
            ]
        )
        == 2
    )


def test_nan_stops_training_and_keeps_the_last_good_checkpoint(
    tmp_path, one_chunk_run, monkeypatch, capsys, open_manager
):
    copy_run(one_chunk_run, tmp_path / "r")
    from jaxnav.agents import safe_ppo

    real = safe_ppo.ppo_loss

    def poisoned(*args, **kwargs):  # a diverged update: every loss non-finite
        loss, aux = real(*args, **kwargs)
        return loss * jnp.nan, {**aux, "loss": aux["loss"] * jnp.nan}

    monkeypatch.setattr(safe_ppo, "ppo_loss", poisoned)
    code = main(["--run-dir", str(tmp_path / "r"), "--resume", "--quiet"])
    assert code == 3
    err = capsys.readouterr().err
    assert "non-finite" in err and "checkpoints/2" in err
    assert open_manager(tmp_path / "r").latest_step() == 2
    assert all(r["iteration"] <= 2 for r in read_metrics(tmp_path / "r"))


def _host_metrics_failing_on_call(monkeypatch, k: int, fail) -> None:
    """jaxnav.train's metrics read, with its k-th call in the run replaced by `fail(rows)`."""
    from jaxnav import train as train_mod

    real, calls = train_mod._host_metrics, []

    def wrapped(metrics):
        rows = real(metrics)
        calls.append(1)
        return fail(rows) if len(calls) == k else rows

    monkeypatch.setattr(train_mod, "_host_metrics", wrapped)


def test_nan_after_a_good_chunk_in_the_same_call_keeps_that_chunk(
    tmp_path, tiny_cfg, one_chunk_run, monkeypatch, open_manager
):
    """The good chunk's rows and checkpoint are still pending (written while the next chunk runs)
    when the next one comes back non-finite: both are kept, and the message names that checkpoint."""
    copy_run(one_chunk_run, tmp_path / "r")
    nan_rows = lambda rows: [{**r, "loss": float("nan")} for r in rows]  # noqa: E731
    _host_metrics_failing_on_call(monkeypatch, 2, nan_rows)
    with pytest.raises(FloatingPointError, match=r"iteration 5: .*checkpoints/4"):
        train(tiny_cfg, tmp_path / "r", resume=True, quiet=True)
    assert open_manager(tmp_path / "r").latest_step() == 4
    assert [r["iteration"] for r in read_metrics(tmp_path / "r")] == [1, 2, 3, 4]


def test_an_interrupt_while_a_chunk_runs_keeps_the_chunk_before_it(
    tmp_path, tiny_cfg, one_chunk_run, monkeypatch, open_manager
):
    copy_run(one_chunk_run, tmp_path / "r")

    def interrupt(rows):
        raise KeyboardInterrupt

    _host_metrics_failing_on_call(monkeypatch, 2, interrupt)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_cfg, tmp_path / "r", resume=True, quiet=True)
    assert open_manager(tmp_path / "r").latest_step() == 4
    assert [r["iteration"] for r in read_metrics(tmp_path / "r")] == [1, 2, 3, 4]
    train(tiny_cfg, tmp_path / "r", resume=True, quiet=True)  # and the run goes on from there
    assert [r["iteration"] for r in read_metrics(tmp_path / "r")] == [1, 2, 3, 4, 5, 6]


def test_overrides_in_exponent_notation_are_numbers():
    # YAML 1.1 reads 1e-4 and 6e7 as strings; the config takes them as the numbers they spell.
    cfg = C.load("configs/paper.yaml", ["ppo.learning_rate=1e-4", "curriculum.0.env_steps=6e7"])
    assert cfg.ppo.learning_rate == 1e-4 and cfg.curriculum[0].env_steps == 60_000_000
    with pytest.raises(ConfigError, match="env_steps"):
        C.load("configs/paper.yaml", ["curriculum.0.env_steps=6.5e-1"])
    with pytest.raises(ConfigError, match="learning_rate.*expected float"):
        C.load("configs/paper.yaml", ["ppo.learning_rate=fast"])


def test_cli_summary_prints_total(capsys):
    assert main(["--summary"]) == 0
    out = capsys.readouterr().out
    assert "encoder/conv2" in out and out.strip().splitlines()[-1] == "total parameters: 143176"


@pytest.mark.parametrize(
    "args, message",
    [
        (["ppo.num_envz=3"], "ppo.num_envz"),
        (["env.max_speed=-2"], "max_speed"),
        (["--config", "configs/none.yaml"], "does not exist"),
        (["--resume"], "--run-dir"),
    ],
)
def test_cli_rejects_bad_input_naming_it(args, message, capsys):
    assert main([*args, "--summary"]) == 2
    assert message in capsys.readouterr().err


def test_cli_without_gpu_points_to_smoke(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "No GPU" in out and "configs/smoke.yaml" in out and "hours" in out


@pytest.mark.parametrize("dtype", ["float32", pytest.param("bfloat16", marks=pytest.mark.slow)])
def test_smoke_training_improves_return_on_fixed_seeds(tmp_path, dtype, optimized_xla):
    # The whole smoke run (160 iterations, as 4 chunks of 40: one compile). Its first half was
    # enough on earlier CI machines but not on every CPU (float32 on the 2026-12-20 AMD EPYC CI
    # machine, seeds 0-3: success 0.19 / 0.62 / 0.88 / 0.12); the whole run was (0.88 / 0.62 /
    # 1.00 / 0.81), for about 20 s more (85-100 s in all).
    cfg = C.load("configs/smoke.yaml", [f"network.compute_dtype={dtype}", "chunk_iterations=40"])
    train(cfg, tmp_path / "smoke", quiet=True)
    trained = checkpoint.load_policy(tmp_path / "smoke")
    from jaxnav.agents.networks import make_network

    _, init = make_network(cfg.network)
    untrained = checkpoint.Policy(init(jax.random.key(cfg.seed)), trained.net, cfg)
    kw = dict(env_config=cfg.env, num_obstacles=cfg.env.num_obstacles, episodes=16, seed=123)
    # Policies passed whole (their params are an argument of the jitted rollout): one compile.
    before = rollout_episodes(untrained, **kw)
    after = rollout_episodes(trained, **kw)
    gain = after["return"].mean() - before["return"].mean()
    print("return before", before["return"].mean(), "after", after["return"].mean())
    assert gain > 100.0 and after["success"].mean() >= 0.4


TWO_DEVICE_RUN = """
import jax, numpy as np, sys
from jaxnav import config as C, checkpoint
from jaxnav.train import train
assert jax.device_count() == 2, jax.devices()
cfg = C.load("configs/smoke.yaml", ["ppo.num_envs=8", "ppo.unroll_length=8", "ppo.num_minibatches=2",
    "ppo.update_epochs=1", "chunk_iterations=2", "total_env_steps=384", "network.encoder=mlp", "network.mlp_hidden=32"])
root = sys.argv[1]
assert check_state_like(cfg) > 0  # the envs split over the two devices
train(cfg, root + "/full", quiet=True)  # 3 chunks: the second takes the first's output layout
train(cfg, root + "/split", quiet=True, max_chunks=1)
train(cfg, root + "/split", resume=True, quiet=True)
a, b = (checkpoint.load_policy(root + r).params for r in ("/full", "/split"))
assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))), "resume differs"
"""


@pytest.mark.slow  # three runs compiled for two CPU "devices": about 1.5 minutes
def test_training_on_two_devices_runs_every_chunk_and_resumes_bit_for_bit(tmp_path, open_manager):
    from helpers import run_on_two_cpu_devices

    r = run_on_two_cpu_devices(inspect.getsource(check_state_like) + TWO_DEVICE_RUN, str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    # Saved over two devices, restored on this process's one (a run moved between machines).
    from jaxnav.train import build_program

    assert jax.device_count() == 1
    run = tmp_path / "full"
    cfg = checkpoint.read_config(run)
    like = jax.jit(build_program(cfg).init)(jax.random.key(3))
    state, _ = checkpoint.restore(open_manager(run), like)
    warm = checkpoint.restore_learner(open_manager(run), like)
    assert leaves_equal(state.params, checkpoint.load_policy(run).params)
    assert leaves_equal(warm.opt_state, state.opt_state) and int(warm.iteration) == int(state.iteration) > 0
    train(cfg, checkpoint.export_policy(run, tmp_path / "carry", learner=True), resume=True, quiet=True)


def test_chunk_length_changes_only_how_often_the_host_sees_the_run(tmp_path, full_run):
    """The recipe configs chunk by 10 rather than 50 so that their stages round closer to plan;
    that is only sound if a run's iterations do not depend on where its chunks end."""
    train(C.load("configs/smoke.yaml", [*TINY, "chunk_iterations=3"]), tmp_path / "b", quiet=True)
    ma, _ = assert_same_run(full_run, tmp_path / "b")
    assert len(ma) == 6
