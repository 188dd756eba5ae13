"""How many evaluation forests have a collision-free path from start to goal at all?

    python -m benchmarks.forest_feasibility --obstacles 100 200 300 --episodes 1024

An upper bound on any policy's success rate. For each evaluation episode (the forest, start and
goal that `jaxnav.evaluate` draws for it) and each flight altitude z, the cylinders taller than
z - r (r the collision radius) are obstacles; a 2-D grid (`--cell` m) marks the points whose
clearance to all of them exceeds r + margin, and the start and goal must lie in one connected
free region (8-connected). At z = max_altitude - r the fewest cylinders block, and a 3-D path
that changes height still has to pass those, so that altitude gives the bound; the nominal
altitude band shows how much harder a policy that keeps to it has it.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np
from scipy import ndimage

from jaxnav.env import EnvConfig, NavEnv
from jaxnav.evaluate import evaluation_config, evaluation_keys


def forests(num_obstacles: int, episodes: int, seed: int = 0, env_config: EnvConfig | None = None):
    env = NavEnv(evaluation_config(env_config or EnvConfig(), num_obstacles))
    f = jax.jit(jax.vmap(lambda k: env.reset(k).info["forest"]))(evaluation_keys(seed, episodes))
    return env.config, jax.tree.map(np.asarray, f)


def connected(f, i: int, z: float, need: float, half: float, cell: float) -> bool:
    keep = f.active[i] & (f.height[i] > z)
    xy, rad = f.xy[i][keep], f.radius[i][keep]
    g = np.arange(-half, half + 1e-9, cell)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    free = np.ones(gx.shape, bool)
    for (cx, cy), r in zip(xy, rad, strict=True):
        lo = np.searchsorted(g, [cx - r - need, cy - r - need])
        hi = np.searchsorted(g, [cx + r + need, cy + r + need])
        sl = (slice(lo[0], hi[0] + 1), slice(lo[1], hi[1] + 1))
        free[sl] &= (gx[sl] - cx) ** 2 + (gy[sl] - cy) ** 2 > (r + need) ** 2
    labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
    a, b = (np.clip(np.round((p[:2] + half) / cell).astype(int), 0, len(g) - 1) for p in (f.start[i], f.goal[i]))
    return bool(labels[a[0], a[1]] and labels[a[0], a[1]] == labels[b[0], b[1]])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--obstacles", type=int, nargs="+", default=[100, 200, 300])
    p.add_argument("--episodes", type=int, default=1024)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cell", type=float, default=0.05, help="grid cell (m)")
    p.add_argument("--margins", type=float, nargs="+", default=[0.0, 0.2], help="extra clearance beyond r (m)")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    rows = []
    for n in args.obstacles:
        cfg, f = forests(n, args.episodes, args.seed)
        r = cfg.quadrotor.collision_radius
        half = cfg.forest.arena_half_size - r
        for z_fly in (cfg.forest.altitude, cfg.height_band[1], cfg.max_altitude - r):
            for m in args.margins:
                ok = [connected(f, i, z_fly - r, r + m, half, args.cell) for i in range(args.episodes)]
                rows.append(dict(obstacles=n, altitude=z_fly, margin=m, feasible=float(np.mean(ok))))
                print(
                    f"{n:4d} obstacles  altitude {z_fly:.1f} m  margin {m:.2f} m: "
                    f"{np.mean(ok):.4f} of {args.episodes} forests have a free path",
                    flush=True,
                )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)


if __name__ == "__main__":
    main()
