"""How a policy's evaluation episodes end, and what it saw before a collision.

    python -m benchmarks.failure_modes --checkpoint checkpoints/paper_full --obstacles 300 --episodes 128

Flies episodes 0..N-1 of the evaluation seed (the same forests as `jaxnav.evaluate`) one at a
time with `jaxnav.render.record_episode` and prints, per ending, how many and their median
flight time, altitude and speed at the end. For the collisions with a cylinder it also says
how long the cylinder that was hit had been in view: the unbroken time up to the impact in which
a beam hit it within range (scanning a forest of that one cylinder over the last `--look-back`
policy steps), and the range at which that view began and the angle between the flight
direction and the direction to the hit cylinder's axis (0 degrees: flown straight into it; 90:
brushed it sideways). One JSON row per
episode goes to `--json`.
"""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import checkpoint, evaluate, render
from jaxnav.sim import forest, lidar


@functools.partial(jax.jit, static_argnums=2)
def _obstacle_range(world: forest.Forest, q: jax.Array, cfg: lidar.LidarConfig) -> jax.Array:
    """Shortest beam range to the cylinders (the ground part of the scan left out)."""
    return jnp.min(lidar.scan_split(world, q[:3], q[3:7], cfg)[0])


def describe(ep: dict, look_back: int) -> dict:
    """Summary of one recorded episode (`render.record_episode`)."""
    cfg = ep["config"]
    qpos, world = ep["qpos"], jax.tree.map(jnp.asarray, ep["forest"])
    pos = qpos[:, :3]
    vel = (pos[-1] - pos[-2]) / cfg.dt if len(pos) > 1 else np.zeros(3)
    row = dict(
        outcome=ep["outcome"],
        seconds=(len(pos) - 1) * cfg.dt,
        final_altitude=float(pos[-1, 2]),
        max_altitude=float(pos[:, 2].max()),
        final_speed=float(np.linalg.norm(vel)),
        goal_distance=float(np.linalg.norm(pos[-1] - np.asarray(world.goal))),
    )
    if ep["outcome"] == "collision":
        dist = np.asarray(forest.obstacle_distances(world, jnp.asarray(pos[-1])))
        hit = int(np.argmin(dist))  # the cylinder the collision test found nearest
        clear = float(dist[hit])
        row["clearance_at_end"] = clear
        active = np.asarray(world.active)
        to_axis = np.asarray(world.xy[hit]) - pos[-1, :2]
        heading = vel[:2]
        if np.linalg.norm(heading) > 1e-6 and clear < 0.3:  # an obstacle hit, not the boundary
            cos = heading @ to_axis / (np.linalg.norm(heading) * np.linalg.norm(to_axis))
            row["approach_deg"] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
            only_hit = world.replace(active=jnp.arange(active.shape[0]) == hit)  # did a beam see *this* one?
            ranges = [float(_obstacle_range(only_hit, jnp.asarray(q), cfg.lidar)) for q in qpos[-1 - look_back : -1]]
            ranges = ranges[::-1]  # newest first
            seen = [r < cfg.lidar.range for r in ranges]
            steps_seen = seen.index(False) if False in seen else len(seen)
            row["seen_for_s"] = steps_seen * cfg.dt  # unbroken time in view up to the impact
            row["first_seen_range"] = ranges[steps_seen - 1] if steps_seen else None
    return row


def summarise(rows: list[dict]) -> str:
    lines = [f"{len(rows)} episodes"]
    for outcome in ("success", "collision", "abnormal", "timeout", "running"):
        sub = [r for r in rows if r["outcome"] == outcome]
        if not sub:
            continue
        med = {k: float(np.median([r[k] for r in sub])) for k in ("seconds", "final_altitude", "final_speed")}
        lines.append(
            f"  {outcome:9s} {len(sub):4d}  median {med['seconds']:.1f} s, altitude {med['final_altitude']:.2f} m, "
            f"speed {med['final_speed']:.2f} m/s at the end"
        )
    obstacle = [r for r in rows if "approach_deg" in r]
    if obstacle:
        seen_for = np.array([r["seen_for_s"] for r in obstacle])
        ang = np.array([r["approach_deg"] for r in obstacle])
        lines.append(
            f"  obstacle hits {len(obstacle)}: the hit cylinder in view for a median {np.median(seen_for):.2f} s "
            f"before the impact (range {seen_for.min():.2f}-{seen_for.max():.2f} s), "
            f"approach angle median {np.median(ang):.0f} deg (<30: {int((ang < 30).sum())}, "
            f"30-60: {int(((ang >= 30) & (ang < 60)).sum())}, >=60: {int((ang >= 60).sum())})"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--obstacles", type=int, default=300)
    p.add_argument("--episodes", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--look-back", type=int, default=150, help="policy steps (0.02 s) before a collision to scan")
    p.add_argument("--indices", type=int, nargs="*", default=None, help="only these episodes (default 0..N-1)")
    p.add_argument(
        "--failures-only",
        action="store_true",
        help="find the failed episodes of 0..N-1 with the batched evaluation first, record only those",
    )
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    policy = checkpoint.load_policy(args.checkpoint)
    rows = []
    indices = list(range(args.episodes)) if args.indices is None else args.indices
    if args.failures_only:
        ok = evaluate.rollout_episodes(policy, policy.env_config, args.obstacles, args.episodes, args.seed)["success"]
        print(f"{int(ok.sum())} of {args.episodes} episodes reached the goal; recording the others")
        indices = [i for i in indices if not ok[i]]
    for i in indices:
        ep = render.record_episode(policy, policy.env_config, args.obstacles, args.seed, i)
        rows.append(dict(index=i, **describe(ep, args.look_back)))
    print(summarise(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
