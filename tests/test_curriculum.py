import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from jaxnav import checkpoint
from jaxnav import config as C
from jaxnav.agents.networks import ACTOR_OUTPUT_LAYER, make_network
from jaxnav.configlib import ConfigError
from jaxnav.curriculum import switch_stage
from jaxnav.train import build_program, train

TINY = ["ppo.num_envs=8", "ppo.unroll_length=8", "ppo.num_minibatches=2", "ppo.update_epochs=1", "chunk_iterations=2"]
STAGES = "curriculum=[{num_obstacles: 5, env_steps: 256}, {num_obstacles: 20, env_steps: 256}]"


@pytest.mark.parametrize("flat", [False, True])
def test_stage_switch_reinitialises_exactly_the_actor_output_layer(flat):
    cfg = C.load("configs/smoke.yaml", [*TINY, f"ppo.flat_optimizer={flat}"])
    prog = build_program(cfg)
    state = jax.jit(prog.init)(jax.random.key(0))
    # Non-zero Adam moments everywhere, distinct per leaf (cheaper than compiling an iteration).
    leaves, treedef = jax.tree.flatten(state.opt_state)
    # Distinct per position too: the flat layout holds every leaf's moments in one vector.
    moments = [
        x + (i + 1.0) + jnp.arange(x.size, dtype=x.dtype).reshape(x.shape)
        if jnp.issubdtype(x.dtype, jnp.floating)
        else x
        for i, x in enumerate(leaves)
    ]
    state = state.replace(opt_state=jax.tree.unflatten(treedef, moments))
    _, init = make_network(cfg.network)
    fresh = init(jax.random.key(99))
    new = jax.jit(switch_stage)(state, fresh, jnp.asarray(17), jnp.asarray(1))
    for name in state.params:
        same = all(
            np.array_equal(a, b)
            for a, b in zip(jax.tree.leaves(state.params[name]), jax.tree.leaves(new.params[name]), strict=True)
        )
        if name == ACTOR_OUTPUT_LAYER:
            assert not same
            assert all(
                np.array_equal(a, b)
                for a, b in zip(jax.tree.leaves(fresh[name]), jax.tree.leaves(new.params[name]), strict=True)
            )
        else:
            assert same, name  # encoder, trunk, critics bit-identical
    # Adam moments: zero for the new head, untouched elsewhere.
    adam_old, adam_new = state.opt_state[1][0], new.opt_state[1][0]
    # Flat: one moment vector, in jax.tree.leaves(params) order.
    unravel = ravel_pytree(state.params)[1] if flat else (lambda x: x)
    for moment in ("mu", "nu"):
        old_m, new_m = (unravel(getattr(a, moment)) for a in (adam_old, adam_new))
        for name in old_m:
            for a, b in zip(jax.tree.leaves(old_m[name]), jax.tree.leaves(new_m[name]), strict=True):
                assert float(jnp.abs(a).min()) > 0
                if name == ACTOR_OUTPUT_LAYER:
                    assert float(jnp.abs(b).max()) == 0  # kernel and bias
                else:
                    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(new.env_state.info["num_obstacles"], 17)
    assert int(new.stage) == 1 and float(new.lagrange) == float(state.lagrange)


def test_curriculum_run_switches_density_without_recompiling_and_keeps_stage_checkpoints(tmp_path, open_manager):
    cfg = C.load("configs/smoke.yaml", [*TINY, STAGES, "checkpoint_every=1"])
    assert cfg.stage_iterations == [4, 4] and cfg.total_env_steps == 8 * cfg.ppo.batch_size
    # Nothing compiles once training has started: not the stage switch, nor a checkpoint's
    # copies (each chunk saves here), nor the metrics; on a GPU each would idle it between chunks.
    compiles, started = [], []

    def on_compile(event: str, secs: float, **kw) -> None:
        if event == "/jax/core/compile/backend_compile_duration" and started:
            compiles.append(kw.get("fun_name"))

    jax.clear_caches()  # or programs traced by earlier tests would not show up as compiles
    jax.monitoring.register_event_duration_secs_listener(on_compile)
    try:
        train(cfg, tmp_path / "run", quiet=True, on_compiled=lambda: started.append(True))
    finally:
        jax.monitoring.unregister_event_duration_listener(on_compile)
    assert started and compiles == []
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["stage"] for r in rows] == [0, 0, 0, 0, 1, 1, 1, 1]
    assert {r["num_obstacles"] for r in rows[:4]} == {5.0} and {r["num_obstacles"] for r in rows[4:]} == {20.0}
    # One compiled chunk served both stages (an AOT executable cannot silently recompile).
    assert {r["chunk_compiles"] for r in rows} == {1}
    steps = open_manager(tmp_path / "run").all_steps()
    assert 4 in steps and 8 in steps  # each stage's final checkpoint
    stage0 = checkpoint.load_policy(tmp_path / "run" / "checkpoints" / "4")
    final = checkpoint.load_policy(tmp_path / "run")
    assert not np.array_equal(stage0.params[ACTOR_OUTPUT_LAYER]["kernel"], final.params[ACTOR_OUTPUT_LAYER]["kernel"])


def test_curriculum_density_above_slots_is_rejected():
    with pytest.raises(ConfigError, match="max_obstacles"):
        C.load("configs/smoke.yaml", ["curriculum=[{num_obstacles: 100, env_steps: 256}]"])
    with pytest.raises(ConfigError, match="curriculum.0.num_obstacl"):
        C.load("configs/smoke.yaml", ["curriculum=[{num_obstacl: 10, env_steps: 256}]"])


def test_stage_fields_can_be_overridden_by_index():
    cfg = C.load("configs/paper.yaml", ["curriculum.0.env_steps=26214400", "curriculum.2.num_obstacles=250"])
    assert [s.num_obstacles for s in cfg.curriculum] == [100, 200, 250]
    assert cfg.stage_iterations[0] == 100  # 26,214,400 / (16,384 x 16)
    with pytest.raises(ConfigError, match=r"'3' must be an index in \[0, 2\]"):
        C.load("configs/paper.yaml", ["curriculum.3.env_steps=1"])
    with pytest.raises(ConfigError, match="seed is not a section"):
        C.load("configs/paper.yaml", ["seed.x=1"])


@pytest.mark.parametrize(
    "name, dsc, safe, stages",
    [
        ("paper", True, True, [100, 200, 300]),
        ("vanilla_ppo", False, False, []),
        ("ppo_dsc", True, False, []),
        ("ppo_dsc_safe", True, True, []),
    ],
)
def test_ablation_configs_are_flags_of_one_implementation(name, dsc, safe, stages):
    cfg = C.load(f"configs/{name}.yaml")
    assert cfg.network.dsc is dsc and cfg.ppo.safe is safe
    assert [s.num_obstacles for s in cfg.curriculum] == stages
