"""Evaluate a policy on fixed-seed forests: one jitted, vmapped rollout per density.

    python -m jaxnav.evaluate --checkpoint runs/x [--obstacles 100 200 300] [--episodes 1024]

Each episode runs in its own env (no auto-reset) until it ends; finished episodes are frozen
by a mask, so every metric counts each episode exactly once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.env import CAUSE_FIELDS, EnvConfig, NavEnv
from jaxnav.vec_env import batch_step

EPISODE_FIELDS = ("return", "cost", "length", "success", "collision", "abnormal", "timeout")
ENDINGS = ("success", "collision", "abnormal", "timeout", *CAUSE_FIELDS)  # 0/1 at an episode's last step


def rollout_episodes(
    policy: Callable[[jax.Array], jax.Array],
    env_config: EnvConfig,
    num_obstacles: int,
    episodes: int,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Per-episode results ([episodes] arrays, EPISODE_FIELDS and CAUSE_FIELDS) of a policy.

    policy: obs [E, 157] -> action [E, 3] in [-1, 1], traceable by jax; a `checkpoint.Policy`
    (batched natively) has its parameters passed into the jitted rollout as an argument, so
    every checkpoint of one network shares a compiled program. Episode i's world is drawn from
    `jax.random.fold_in(jax.random.key(seed), i)`, the same for every policy.
    """
    env = NavEnv(evaluation_config(env_config, num_obstacles))
    if hasattr(policy, "apply") and hasattr(policy, "params"):
        params, act = policy.params, policy.apply
    else:
        params, act = None, lambda _, obs: policy(obs)
    return jax.tree.map(np.asarray, _rollout(act, params, env, episodes, seed))


def evaluation_config(env_config: EnvConfig, num_obstacles: int) -> EnvConfig:
    """The env of an evaluation at `num_obstacles`: exactly that many slots, so a seed draws the
    same forests whatever slot count the policy was trained with."""
    return dataclasses.replace(env_config, num_obstacles=num_obstacles, max_obstacles=max(num_obstacles, 1))


def _rollout(act, params, env: NavEnv, episodes: int, seed: int) -> dict[str, jax.Array]:
    @jax.jit
    def run(params, keys):
        state = jax.vmap(env.reset)(keys)
        zero = jnp.zeros(episodes)
        acc0 = {k: zero for k in EPISODE_FIELDS + CAUSE_FIELDS}

        def step(carry, _):
            state, alive, acc = carry
            nxt = batch_step(env, state, act(params, state.obs))
            m = nxt.metrics
            acc = {
                "return": acc["return"] + alive * nxt.reward,
                "cost": acc["cost"] + alive * nxt.info["cost"],
                "length": acc["length"] + alive,
                **{k: acc[k] + alive * m[k] for k in ENDINGS},
            }
            alive = alive * (1.0 - nxt.done)
            return (nxt, alive, acc), None

        (_, _, acc), _ = jax.lax.scan(
            step, (state, jnp.ones(episodes), acc0), None, length=env.config.max_episode_steps
        )
        return acc

    return run(params, evaluation_keys(seed, episodes))


def evaluation_keys(seed: int, episodes: int) -> jax.Array:
    """The reset keys of evaluation episodes 0..episodes-1: episode i's is fold_in(key(seed), i)."""
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(episodes))


def wilson(successes: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(centre - half), float(centre + half)


def _mean_ci(x: np.ndarray, z: float = 1.96) -> tuple[float, float]:
    m, se = float(np.mean(x)), float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0
    return m - z * se, m + z * se


def summarize(results: dict[str, np.ndarray]) -> dict:
    """Episode results -> the metrics table of one density, each with a 95% interval."""
    n = len(results["return"])
    out: dict = {"episodes": n, "ci95": {}}
    # The four outcomes are required; their causes are optional for results built elsewhere.
    for key in ENDINGS[:4] + tuple(k for k in CAUSE_FIELDS if k in results):
        k = float(np.sum(results[key]))
        out[f"{key}_rate"] = k / n
        out["ci95"][f"{key}_rate"] = wilson(k, n)
    for name, key in (("average_return", "return"), ("average_episode_length", "length"), ("episode_cost", "cost")):
        out[name] = float(np.mean(results[key]))
        out["ci95"][name] = _mean_ci(results[key])
    # Cost per step over all episodes (ratio of sums), interval by the delta method.
    c, steps = results["cost"], results["length"]
    rate = float(c.sum() / max(steps.sum(), 1.0))
    se = float(np.std(c - rate * steps, ddof=1) / (np.mean(steps) * np.sqrt(n))) if n > 1 else 0.0
    out["cost_rate"] = rate
    out["ci95"]["cost_rate"] = (rate - 1.96 * se, rate + 1.96 * se)
    return out


COLUMNS = (
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "abnormal_rate",
    "average_return",
    "average_episode_length",
    "episode_cost",
    "cost_rate",
)


def evaluate_table(
    policy: Callable[[jax.Array], jax.Array], env_config: EnvConfig, obstacles, episodes: int, seed: int = 0
) -> dict[str, dict]:
    """The metrics table ({str(n): summarize(...)}) of `policy` at each density in `obstacles`."""
    return {str(n): summarize(rollout_episodes(policy, env_config, n, episodes, seed)) for n in obstacles}


def format_table(table: dict[str, dict]) -> str:
    head = ["obstacles", *COLUMNS]
    lines = ["  ".join(h.rjust(22) if i else h.rjust(9) for i, h in enumerate(head))]
    for n, row in table.items():
        cells = [str(n).rjust(9)]
        for c in COLUMNS:
            lo, hi = row["ci95"][c]
            cells.append(f"{row[c]:.4g} [{lo:.3g}, {hi:.3g}]".rjust(22))
        lines.append("  ".join(cells))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    import sys

    from jaxnav.checkpoint import DETERMINISTIC, load_policy
    from jaxnav.configlib import ConfigError

    p = argparse.ArgumentParser(
        prog="python -m jaxnav.evaluate", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", required=True, help="run directory or one of its checkpoints/<iteration>")
    p.add_argument("--obstacles", type=int, nargs="+", default=[100, 200, 300], help="densities to evaluate")
    p.add_argument("--episodes", type=int, default=1024, help="episodes per density (fixed seeds)")
    p.add_argument("--seed", type=int, default=0, help="seed of the evaluation forests")
    p.add_argument("--max-speed", type=float, help="override the env's max_speed (m/s)")
    p.add_argument("--action", choices=DETERMINISTIC, default="mean", help="deterministic action: Beta mean or mode")
    p.add_argument("--json", help="write the table as JSON here")
    p.add_argument("--video", help="render one episode per density to FILE.mp4 (FILE-<obstacles>.mp4 if several)")
    args = p.parse_args(argv)
    try:
        if args.episodes < 1:
            raise ConfigError(f"--episodes={args.episodes}: must be at least 1")
        policy = load_policy(args.checkpoint, deterministic=args.action)
        env_cfg = policy.env_config
        if args.max_speed is not None:
            env_cfg = dataclasses.replace(env_cfg, max_speed=args.max_speed)
        for n in args.obstacles:
            if n < 0:
                raise ConfigError(f"--obstacles {n}: must be at least 0")
        table = evaluate_table(policy, env_cfg, args.obstacles, args.episodes, args.seed)
        print(format_table(table))
        for n, row in table.items():
            print(
                f"{n:>9} obstacles, endings by cause: " + ", ".join(f"{k} {row[k + '_rate']:.4f}" for k in CAUSE_FIELDS)
            )
        if args.json:
            with open(args.json, "w") as f:
                json.dump(table, f, indent=2)
        if args.video:
            from jaxnav import render

            for n in args.obstacles:
                path = args.video if len(args.obstacles) == 1 else args.video.replace(".mp4", f"-{n}.mp4")
                render.episode_video(policy, env_cfg, n, path, seed=args.seed)
                print(f"video: {path}")
    except (ConfigError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
