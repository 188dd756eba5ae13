"""Random cylinder forests with a fixed number of slots, so every density has one shape.

A `Forest` holds `max_obstacles` cylinder slots and an `active` mask; the first
`num_obstacles` slots are active. The obstacle count may be a traced integer, so a curriculum
changes density as data inside one compiled program.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.configlib import ConfigError, param, validate


@dataclasses.dataclass(frozen=True)
class ForestConfig:
    """Arena, obstacle distributions and start/goal placement (paper section IV-A)."""

    num_obstacles: int = param(300, lo=0, hi=4096, doc="active cylinders")
    max_obstacles: int = param(300, lo=1, hi=4096, doc="cylinder slots (static shape N_max)")
    arena_half_size: float = param(20.0, lo=1.0, lo_open=True, unit="m", doc="x, y in [-h, h]")
    diameter_range: tuple[float, float] = param((0.4, 1.0), lo=0.0, lo_open=True, unit="m")
    # Heights: a band is drawn with equal probability, then a height uniformly inside it.
    height_bands: tuple[tuple[float, float], ...] = param(
        ((1.0, 2.0), (2.0, 4.0), (4.0, 5.0)), lo=0.0, lo_open=True, unit="m"
    )
    clearance: float = param(1.0, lo=0.0, unit="m", doc="free gap around start and goal")
    spawn_margin: float = param(2.0, lo=0.0, unit="m", doc="start/goal distance from the edge")
    min_start_goal_distance: float = param(20.0, lo=0.0, unit="m")
    altitude: float = param(1.5, lo=0.0, lo_open=True, unit="m", doc="start and goal height")

    def __post_init__(self) -> None:
        validate(self)
        if self.num_obstacles > self.max_obstacles:
            raise ConfigError(
                f"ForestConfig.num_obstacles={self.num_obstacles} exceeds "
                f"max_obstacles={self.max_obstacles}: must be in [0, max_obstacles]"
            )
        lo, hi = self.diameter_range
        if lo > hi:
            raise ConfigError(f"ForestConfig.diameter_range={self.diameter_range}: low above high")
        if any(a >= b for a, b in self.height_bands) or not self.height_bands:
            raise ConfigError(f"ForestConfig.height_bands={self.height_bands}: each band needs low < high")
        inner = self.arena_half_size - self.spawn_margin
        if inner <= 0:
            raise ConfigError("ForestConfig.spawn_margin must be below arena_half_size")
        if self.min_start_goal_distance > 2.0 * inner:
            raise ConfigError(
                f"ForestConfig.min_start_goal_distance={self.min_start_goal_distance} is unreachable: "
                f"must be in [0, {2.0 * inner}] (the spawn square's width)"
            )


@struct.dataclass
class Forest:
    """Cylinders standing on z = 0, plus the episode's start and goal.

    xy: [N, 2] axis positions (m); radius: [N]; height: [N]; active: [N] bool;
    start, goal: [3] world positions (m).
    """

    xy: jax.Array
    radius: jax.Array
    height: jax.Array
    active: jax.Array
    start: jax.Array
    goal: jax.Array

    @property
    def num_active(self) -> jax.Array:
        return jnp.sum(self.active)


# Draws before the deterministic fallback. Obstacles get 2 (auto-reset samples a forest on
# every step for every env, so this is hot): with ~1% of the arena inside a clearance disc,
# about 1 obstacle in 10^4 falls back to the radial push-out. Goals are cheap: 16 draws.
_OBSTACLE_DRAWS = 2
_GOAL_DRAWS = 16


def _sample_start_goal(key: jax.Array, cfg: ForestConfig) -> tuple[jax.Array, jax.Array]:
    inner = cfg.arena_half_size - cfg.spawn_margin
    k_start, k_goal = jax.random.split(key)
    start = jax.random.uniform(k_start, (2,), minval=-inner, maxval=inner)
    cands = jax.random.uniform(k_goal, (_GOAL_DRAWS, 2), minval=-inner, maxval=inner)
    ok = jnp.linalg.norm(cands - start, axis=-1) >= cfg.min_start_goal_distance
    # The farthest spawn corner is at least sqrt(2) * inner away, so it always satisfies a
    # reachable min distance: a safe fallback when no candidate did (probability ~ 1e-6).
    corner = -jnp.sign(start + 1e-9) * inner
    goal = jnp.where(jnp.any(ok), cands[jnp.argmax(ok)], corner)
    z = jnp.full((1,), cfg.altitude)
    return jnp.concatenate([start, z]), jnp.concatenate([goal, z])


def sample(key: jax.Array, cfg: ForestConfig, num_obstacles: jax.Array | int | None = None) -> Forest:
    """Draw a forest with exactly `num_obstacles` (default cfg.num_obstacles) active cylinders.

    Centres are uniform over the arena, diameters uniform in `diameter_range`, heights from a
    uniformly chosen band. A centre closer than radius + clearance to the start or the goal is
    redrawn once, then pushed radially out if the second draw failed too.
    """
    n_max = cfg.max_obstacles
    n = cfg.num_obstacles if num_obstacles is None else num_obstacles
    k_sg, k_xy, k_d, k_band, k_h = jax.random.split(key, 5)
    start, goal = _sample_start_goal(k_sg, cfg)

    lo_d, hi_d = cfg.diameter_range
    radius = 0.5 * jax.random.uniform(k_d, (n_max,), minval=lo_d, maxval=hi_d)
    bands = jnp.asarray(cfg.height_bands, jnp.float32)
    band = bands[jax.random.randint(k_band, (n_max,), 0, bands.shape[0])]
    height = band[:, 0] + jax.random.uniform(k_h, (n_max,)) * (band[:, 1] - band[:, 0])

    half = cfg.arena_half_size
    cands = jax.random.uniform(k_xy, (_OBSTACLE_DRAWS, n_max, 2), minval=-half, maxval=half)
    need = radius + cfg.clearance

    def gap(p: jax.Array, c: jax.Array) -> jax.Array:
        return jnp.linalg.norm(c - p[:2], axis=-1)

    ok = (gap(start, cands) >= need) & (gap(goal, cands) >= need)  # [C, N]
    first = jnp.argmax(ok, axis=0)
    xy = jnp.take_along_axis(cands, first[None, :, None], axis=0)[0]
    xy = _push_out(_push_out(xy, start[:2], need), goal[:2], need)

    active = jnp.arange(n_max) < n
    return Forest(xy=xy, radius=radius, height=height, active=active, start=start, goal=goal)


def _push_out(xy: jax.Array, centre: jax.Array, need: jax.Array) -> jax.Array:
    """Move centres closer than `need` to `centre` radially out to exactly `need` (+1 mm)."""
    d = xy - centre
    dist = jnp.linalg.norm(d, axis=-1)
    unit = jnp.where(dist[:, None] > 1e-6, d / jnp.maximum(dist, 1e-6)[:, None], jnp.array([1.0, 0.0]))
    return jnp.where((dist < need)[:, None], centre + unit * (need + 1e-3)[:, None], xy)


def obstacle_distances(forest: Forest, pos: jax.Array) -> jax.Array:
    """Distance (m) from point `pos` [3] to each cylinder's surface (0 inside, inf if inactive), [N]."""
    radial = jnp.linalg.norm(forest.xy - pos[:2], axis=-1) - forest.radius
    above = pos[2] - forest.height
    dist = jnp.sqrt(jnp.maximum(radial, 0.0) ** 2 + jnp.maximum(above, 0.0) ** 2)
    return jnp.where(forest.active, dist, jnp.inf)


def clearance_to_obstacles(forest: Forest, pos: jax.Array) -> jax.Array:
    """Distance (m) from point `pos` [3] to the nearest active cylinder's surface (0 inside)."""
    return jnp.min(obstacle_distances(forest, pos))


def to_mjcf(forest: Forest, drone_xml: str = "", name: str = "forest") -> str:
    """An MJCF <mujoco> with a floor and one cylinder geom per active obstacle.

    `drone_xml` (a <body> element) is inserted into the worldbody when given, for rendering.
    The start and goal are drawn as small non-colliding spheres.
    """
    import numpy as np

    xy, r, h, act = (np.asarray(a) for a in (forest.xy, forest.radius, forest.height, forest.active))
    start, goal = np.asarray(forest.start), np.asarray(forest.goal)
    geoms = [
        f'    <geom name="obstacle{i}" type="cylinder" size="{r[i]:.6f} {h[i] / 2:.6f}" '
        f'pos="{xy[i, 0]:.6f} {xy[i, 1]:.6f} {h[i] / 2:.6f}" material="bark"/>'
        for i in range(len(r))
        if act[i]
    ]
    marks = [
        f'    <site name="{n}" type="sphere" size="0.25" pos="{p[0]:.4f} {p[1]:.4f} {p[2]:.4f}" rgba="{c}"/>'
        for n, p, c in (("start", start, "0.2 0.4 1 0.6"), ("goal", goal, "0.1 0.9 0.2 0.6"))
    ]
    return "\n".join(
        [
            f'<mujoco model="{name}">',
            '  <visual><global offwidth="1280" offheight="720"/></visual>',
            "  <asset>",
            '    <texture name="grid" type="2d" builtin="checker" width="512" height="512" '
            'rgb1="0.35 0.45 0.3" rgb2="0.3 0.4 0.25"/>',
            '    <material name="ground" texture="grid" texrepeat="20 20"/>',
            '    <material name="bark" rgba="0.45 0.3 0.2 1"/>',
            "  </asset>",
            "  <worldbody>",
            '    <light pos="0 0 30" dir="0 0 -1" directional="true"/>',
            '    <geom name="floor" type="plane" size="40 40 0.1" material="ground"/>',
            *geoms,
            *marks,
            drone_xml,
            "  </worldbody>",
            "</mujoco>",
        ]
    )
