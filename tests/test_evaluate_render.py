import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import config as C
from jaxnav import render
from jaxnav.agents.networks import make_network
from jaxnav.checkpoint import Policy, save_policy
from jaxnav.env import NavEnv
from jaxnav.evaluate import CAUSE_FIELDS, COLUMNS, evaluation_config, main, rollout_episodes, summarize, wilson

TINY = [
    "ppo.num_envs=8",
    "ppo.unroll_length=8",
    "ppo.num_minibatches=2",
    "ppo.update_epochs=1",
    "chunk_iterations=1",
    "total_env_steps=64",
    "env.max_episode_seconds=1.0",
]


@pytest.fixture(scope="module")
def policy():
    cfg = C.load("configs/smoke.yaml", TINY)
    net, init = make_network(cfg.network)
    params = init(jax.random.key(4))
    # A policy that flies: push the actor head so the mode is not hover.
    params["actor_head"]["bias"] = params["actor_head"]["bias"] + jnp.array([1.0, 0.0, 0.0, -1.0, 0.0, 0.0])
    return Policy(params, net, cfg)


def test_evaluation_matches_a_plain_python_loop(policy):
    cfg = evaluation_config(policy.env_config, 20)
    res = rollout_episodes(jax.vmap(policy), policy.env_config, 20, episodes=3, seed=7)
    env = NavEnv(cfg)
    step, act = jax.jit(env.step), jax.jit(policy)
    for i in range(3):
        s = env.reset(jax.random.fold_in(jax.random.key(7), i))
        ret, cost, n = 0.0, 0.0, 0
        while True:
            s = step(s, act(s.obs))
            ret, cost, n = ret + float(s.reward), cost + float(s.info["cost"]), n + 1
            if float(s.done):
                break
        assert res["length"][i] == n
        assert res["return"][i] == pytest.approx(ret, rel=1e-4, abs=1e-3)
        assert res["cost"][i] == pytest.approx(cost, rel=1e-4, abs=1e-4)
        outcome = [k for k in ("success", "collision", "abnormal", "timeout") if float(s.metrics[k])]
        assert [k for k in ("success", "collision", "abnormal", "timeout") if res[k][i]] == outcome
        causes = [k for k in CAUSE_FIELDS if res[k][i]]
        assert len(causes) == int(res["collision"][i] + res["abnormal"][i])
        for k in causes:
            assert res[k.split("_")[0]][i] == 1.0
        pos = s.pipeline_state.qpos[:3]
        if res["collision"][i]:
            hit = (
                "ground" if pos[2] < cfg.ground_altitude else "boundary" if np.abs(pos[:2]).max() > 19.8 else "obstacle"
            )
            assert causes == [f"collision_{hit}"]
        if res["abnormal"][i]:
            assert causes == ["abnormal_altitude" if pos[2] > cfg.max_altitude else "abnormal_tilt"]


def test_policy_parameters_are_an_argument_of_the_rollout(policy):
    """A Policy's parameters enter the jitted rollout as data: the same results as the closure
    path, and another parameter set changes them (they are not baked into the program)."""
    kw = dict(env_config=policy.env_config, num_obstacles=20, episodes=3, seed=7)
    as_data = rollout_episodes(policy, **kw)
    closed = rollout_episodes(jax.vmap(policy), **kw)
    for k in as_data:
        np.testing.assert_allclose(as_data[k], closed[k], rtol=1e-5, atol=1e-4)
    other = Policy(jax.tree.map(lambda x: -x, policy.params), policy.net, policy.config)
    assert not np.allclose(rollout_episodes(other, **kw)["return"], as_data["return"])


def test_summary_fields_and_wilson_interval():
    lo, hi = wilson(90, 100)
    assert lo == pytest.approx(0.8256, abs=1e-3) and hi == pytest.approx(0.9448, abs=1e-3)
    r = {
        "return": np.array([1.0, 3.0]),
        "cost": np.array([0.0, 2.0]),
        "length": np.array([10.0, 30.0]),
        "success": np.array([1.0, 0.0]),
        "collision": np.array([0.0, 1.0]),
        "abnormal": np.zeros(2),
        "timeout": np.zeros(2),
    }
    s = summarize(r)
    assert s["success_rate"] == 0.5 and s["average_return"] == 2.0 and s["cost_rate"] == pytest.approx(2 / 40)
    assert set(COLUMNS) <= set(s) and set(COLUMNS) <= set(s["ci95"]) and s["episodes"] == 2


def test_evaluate_cli_writes_every_field(tmp_path, capsys, policy):
    # A saved policy, not a trained one: training is tested elsewhere and costs a compile here.
    save_policy(tmp_path / "run", policy.params, policy.config)
    out = tmp_path / "eval.json"
    assert (
        main(["--checkpoint", str(tmp_path / "run"), "--obstacles", "5", "20", "--episodes", "4", "--json", str(out)])
        == 0
    )
    table = json.loads(out.read_text())
    assert set(table) == {"5", "20"}
    for row in table.values():
        for key in (
            "success_rate",
            "collision_rate",
            "timeout_rate",
            "average_return",
            "average_episode_length",
            "episode_cost",
            "cost_rate",
            "episodes",
            "ci95",
        ):
            assert key in row
        assert row["episodes"] == 4 and set(COLUMNS) <= set(row["ci95"])
    assert "success_rate" in capsys.readouterr().out
    assert main(["--checkpoint", str(tmp_path / "missing")]) == 2


def test_rendered_frame_is_not_blank(policy):
    frame = render.render_frame(policy, policy.env_config, 20)
    assert frame.shape == (180, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 10 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 50


@pytest.mark.slow
def test_video_and_plots_are_written(policy, tmp_path):
    ep = render.episode_video(policy, policy.env_config, 20, str(tmp_path / "ep.mp4"), every=5)
    assert (tmp_path / "ep.mp4").stat().st_size > 1000 and ep["outcome"] in (
        "success",
        "collision",
        "abnormal",
        "timeout",
    )
    render.top_down([ep], str(tmp_path / "top.png"))
    assert (tmp_path / "top.png").stat().st_size > 1000


def test_curve_marks_find_stage_switches_and_resumed_calls():
    rows = [dict(env_steps=10 * i, stage=int(i >= 3), wall_s=float(i if i < 5 else i - 5)) for i in range(8)]
    assert render.curve_marks(rows) == ([20], [40])
    assert render.curve_marks([dict(env_steps=0)]) == ([], [])


def test_learning_curves_overlay_several_runs(tmp_path):
    for name, lam in (("a", 0.0), ("b", 0.3)):
        (tmp_path / name).mkdir()
        rows = [
            dict(
                env_steps=100 * i,
                episode_return=i,
                success_rate=i / 10,
                mean_step_cost=0.01,
                lagrange=lam,
                stage=i // 5,
            )
            for i in range(10)
        ]
        (tmp_path / name / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    one = render.learning_curves(tmp_path / "a")
    both = render.learning_curves([tmp_path / "a", tmp_path / "b"], tmp_path / "both.png", labels=["A", "B"])
    assert one == tmp_path / "a" / "learning_curves.png" and one.stat().st_size > 10_000
    assert both.stat().st_size > one.stat().st_size  # a second curve and a legend drawn
    with pytest.raises(ValueError, match="needs a path"):
        render.learning_curves([tmp_path / "a", tmp_path / "b"])


def test_learning_curves_draw_a_fine_tune_after_its_base(tmp_path):
    from jaxnav import checkpoint

    def run(name, n, overrides):
        d = tmp_path / name
        checkpoint.write_config(d, C.load("configs/smoke.yaml", overrides))
        rows = [
            dict(iteration=i, env_steps=100 * i, episode_return=i, success_rate=0.1, mean_step_cost=0.01, lagrange=0.1)
            for i in range(1, n + 1)
        ]
        (d / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
        return d

    base = run("base", 10, [])
    tuned = run("tuned", 5, [f"init_from={base}"])
    alone = render.learning_curves(tuned, tmp_path / "alone.png")
    chained = render.learning_curves(tuned, tmp_path / "chained.png", with_base=True)
    assert alone.stat().st_size > 10_000 and chained.read_bytes() != alone.read_bytes()
    # The fine-tune starts after the base's last row, as a stage of its own.
    assert render.curve_marks(checkpoint.chained_metrics(tuned))[0] == [1000]
