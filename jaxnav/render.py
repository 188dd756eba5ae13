"""Pictures of episodes: an MP4 from a chase camera with the LiDAR beams drawn (MuJoCo's
offscreen renderer: EGL on a GPU, OSMesa on a CPU via MUJOCO_GL), a top-down plot of
trajectories over the forest, and learning curves of a run.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from jaxnav import checkpoint
from jaxnav.env import EnvConfig, NavEnv
from jaxnav.sim import forest, lidar, quadrotor


@functools.lru_cache(maxsize=8)
def _episode_fns(cfg: EnvConfig):
    """Jitted reset and step of one env config, built once: a fresh `jax.jit(env.step)` per
    episode recompiled the step (about 8 s on a 2-core CPU at 300 obstacles) every time."""
    env = NavEnv(cfg)
    return jax.jit(env.reset), jax.jit(env.step)


def record_episode(
    policy, env_config: EnvConfig, num_obstacles: int, seed: int = 0, index: int = 0, max_steps: int | None = None
) -> dict:
    """Fly evaluation episode `index` of `seed` (as `evaluate.rollout_episodes` draws it).

    `max_steps` cuts the flight short (outcome "running" if it has not ended by then).
    """
    from jaxnav.evaluate import evaluation_config  # the same worlds as the evaluation

    cfg = evaluation_config(env_config, num_obstacles)
    reset, step = _episode_fns(cfg)
    act = jax.jit(policy)
    state = reset(jax.random.fold_in(jax.random.key(seed), index))
    qpos = [np.asarray(state.pipeline_state.qpos)]
    steps = cfg.max_episode_steps if max_steps is None else min(cfg.max_episode_steps, max_steps)
    for _ in range(steps):
        state = step(state, act(state.obs))
        qpos.append(np.asarray(state.pipeline_state.qpos))
        if float(state.done):
            break
    world = jax.tree.map(np.asarray, state.info["forest"])
    outcome = next((k for k in ("success", "collision", "abnormal", "timeout") if float(state.metrics[k])), "running")
    return {"forest": world, "qpos": np.stack(qpos), "outcome": outcome, "config": cfg}


def _beam_segments(world, qpos: np.ndarray, cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    pos, quat = qpos[:3], qpos[3:7]
    d = np.asarray(lidar.scan(jax.tree.map(jax.numpy.asarray, world), pos, quat, cfg.lidar)).reshape(-1)
    dirs = np.asarray(lidar.world_directions(jax.numpy.asarray(quat), cfg.lidar)).reshape(-1, 3)
    return np.broadcast_to(pos, dirs.shape), pos + dirs * d[:, None], d < cfg.lidar.range


def _scene_model(ep: dict):
    """(MjModel, MjData) of a recorded episode's forest with the drone in it."""
    import mujoco

    xml = forest.to_mjcf(ep["forest"], drone_xml=quadrotor.body_xml(ep["config"].quadrotor))
    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


def episode_video(
    policy,
    env_config: EnvConfig,
    num_obstacles: int,
    path: str,
    seed: int = 0,
    index: int = 0,
    width: int = 640,
    height: int = 360,
    every: int = 2,
    max_steps: int | None = None,
) -> dict:
    """Render one episode to `path` (MP4) from the chase camera, hits in red, misses in grey."""
    import imageio
    import mujoco

    ep = record_episode(policy, env_config, num_obstacles, seed, index, max_steps)
    cfg = ep["config"]
    model, data = _scene_model(ep)
    fps = int(round(1.0 / (cfg.dt * every)))
    with (
        mujoco.Renderer(model, height, width) as renderer,
        imageio.get_writer(path, fps=fps, macro_block_size=8) as out,
    ):
        for q in ep["qpos"][::every]:
            data.qpos[:7] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="chase")
            starts, ends, hit = _beam_segments(ep["forest"], q, cfg)
            scene = renderer.scene
            for a, b, h in zip(starts, ends, hit, strict=True):
                if scene.ngeom >= scene.maxgeom:
                    break
                g = scene.geoms[scene.ngeom]
                rgba = np.array([1, 0.1, 0.1, 0.9] if h else [0.7, 0.7, 0.7, 0.25], np.float32)
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.zeros(9), rgba)
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, 2.0, a, b)
                scene.ngeom += 1
            out.append_data(renderer.render())
    return ep


def render_frame(
    policy, env_config: EnvConfig, num_obstacles: int, seed: int = 0, width: int = 320, height: int = 180
) -> np.ndarray:
    """The first frame of an episode, [height, width, 3] uint8 (for tests and thumbnails)."""
    import mujoco

    ep = record_episode(policy, env_config, num_obstacles, seed, max_steps=0)
    model, data = _scene_model(ep)
    data.qpos[:7] = ep["qpos"][0]
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera="chase")
        return renderer.render()


OUTCOME_COLOURS = {"success": "tab:green", "collision": "tab:red", "abnormal": "tab:orange", "timeout": "tab:blue"}


def top_down(episodes: list[dict], path: str, title: str = "") -> None:
    """One panel per episode: its forest, start (dot), goal (star), path coloured by outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(len(episodes), 3)
    rows = -(-len(episodes) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    half = episodes[0]["config"].forest.arena_half_size
    for ax, ep in zip(axes.flat, episodes, strict=False):
        w = ep["forest"]
        for xy, r, a in zip(w.xy, w.radius, w.active, strict=True):
            if a:
                ax.add_patch(plt.Circle(xy, r, color="saddlebrown", alpha=0.6, lw=0))
        q = ep["qpos"]
        ax.plot(q[:, 0], q[:, 1], color=OUTCOME_COLOURS.get(ep["outcome"], "k"), lw=1.5)
        ax.plot(*w.start[:2], "o", color="tab:blue", ms=5)
        ax.plot(*w.goal[:2], "*", color="tab:green", ms=11)
        ax.set(xlim=(-half, half), ylim=(-half, half), aspect="equal", title=ep["outcome"])
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(episodes) :]:
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curve_marks(rows: Sequence[dict]) -> tuple[list[int], list[int]]:
    """Env steps of the stage switches and of the resumed training calls in `metrics.jsonl` rows
    (the last row before each: a new stage, or a new call, see `checkpoint.call_starts`)."""
    pairs = list(zip(rows, rows[1:], strict=False))
    switches = [a["env_steps"] for a, b in pairs if b.get("stage", 0) != a.get("stage", 0)]
    resumes = [rows[i]["env_steps"] for i in checkpoint.call_ends(list(rows))[:-1]]
    return switches, resumes


def learning_curves(
    run_dir: str | Path | Sequence[str | Path],
    path: str | Path | None = None,
    labels: Sequence[str] | None = None,
    with_base: bool = False,
) -> Path:
    """Return, success, cost and lambda against env steps, stage switches marked (dashed).

    A resumed training call is marked dotted: after a warm resume the
    envs are drawn afresh, so the first iterations' episode metrics dip.

    Several run directories are overlaid (legend: `labels`, default the folder names); `path`
    defaults to `<run_dir>/learning_curves.png` for one run and is required for several.
    `with_base` draws a fine-tuned run after the runs it started from (its `init_from` chain,
    `checkpoint.chained_metrics`), the fine-tune marked as one more stage.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [Path(run_dir)] if isinstance(run_dir, str | Path) else [Path(r) for r in run_dir]
    if path is None and len(runs) > 1:
        raise ValueError("learning_curves of several runs needs a path")
    labels = list(labels) if labels is not None else [r.name for r in runs]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for run, label in zip(runs, labels, strict=True):
        rows = checkpoint.chained_metrics(run) if with_base else checkpoint.read_metrics(run)
        steps = np.array([r["env_steps"] for r in rows])
        switches, resumes = curve_marks(rows)
        for ax, key in zip(axes.flat, ("episode_return", "success_rate", "mean_step_cost", "lagrange"), strict=True):
            ax.plot(steps, [r[key] for r in rows], lw=1, label=label)
            for x in switches:
                ax.axvline(x, color="grey", ls="--", lw=0.8)
            for x in resumes:
                ax.axvline(x, color="tab:red", ls=":", lw=0.8)
    for ax, name in zip(axes.flat, ("episode return", "success rate", "cost per step", "lambda"), strict=True):
        ax.set_ylabel(name)
    for ax in axes[1]:
        ax.set_xlabel("env steps")
    if len(runs) > 1:
        axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    path = Path(path or runs[0] / "learning_curves.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
