"""A sparse multi-beam LiDAR cast analytically against cylinders and the ground.

MJX's `ray` has no cylinder primitive, so beams are intersected in closed form with each
cylinder's side and top cap and with the plane z = 0. Only the `cull_k` obstacles nearest the
sensor are tested, so the cost stays flat when the number of obstacle slots grows.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.configlib import ConfigError, param, validate
from jaxnav.sim.forest import Forest
from jaxnav.sim.math import quat_to_mat


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """Beam layout and range. Azimuth bins start at the body's +x axis, counter-clockwise."""

    num_azimuth: int = param(36, lo=1, hi=1024)
    # The -30 deg beam meets the ground at 2z: inside the height band [1, 2] m it reads the
    # altitude, which the proprioceptive state (goal direction, attitude, rates) lacks.
    elevations_deg: tuple[float, ...] = param((-30.0, -10.0, 0.0, 10.0), lo=-90.0, hi=90.0, unit="deg")
    range: float = param(4.0, lo=0.0, lo_open=True, unit="m")
    # Obstacles tested per scan: the nearest `cull_k` by horizontal gap; 0 tests all slots.
    cull_k: int = param(32, lo=0, hi=4096)
    # > 0 (and fewer than the slots): the cull ranks a per-env list of this many nearest slots
    # instead of every slot, so the per-step cost no longer grows with the slots. The list is
    # made at reset and remade (batch-wide, by VecNavEnv) before its drone can have moved its
    # `candidate_list` margin from where it was made, so the scan is the same as ranking every
    # slot (tested). 0, or cull_k 0: every slot is ranked each step.
    candidates: int = param(64, lo=0, hi=4096)

    # Session 58's fixed remake distance, replaced by the exact margin: runs saved with its
    # default still load (`configlib.from_dict`); they compute the same scans.
    RETIRED: ClassVar[dict[str, Any]] = {"skin": 1.0}

    def __post_init__(self) -> None:
        validate(self)
        if self.candidates and self.cull_k > self.candidates:
            raise ConfigError(
                f"LidarConfig.cull_k={self.cull_k} must be in [0, candidates={self.candidates}]: the cull "
                "picks its obstacles from the candidate list (raise candidates, or set candidates=0)"
            )

    @property
    def num_elevation(self) -> int:
        return len(self.elevations_deg)

    @property
    def num_beams(self) -> int:
        return self.num_azimuth * self.num_elevation


def beam_directions(cfg: LidarConfig) -> jax.Array:
    """Unit beam directions in the body frame, [num_azimuth, num_elevation, 3]."""
    az = np.arange(cfg.num_azimuth) * (2.0 * np.pi / cfg.num_azimuth)
    el = np.deg2rad(np.asarray(cfg.elevations_deg))
    az, el = np.meshgrid(az, el, indexing="ij")
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    return jnp.asarray(dirs, jnp.float32)


def world_directions(quat: jax.Array, cfg: LidarConfig) -> jax.Array:
    """Unit beam directions in the world frame for body attitude `quat`, [num_azimuth, num_elevation, 3]."""
    return beam_directions(cfg) @ quat_to_mat(quat).T


def _cylinder_hits(origin: jax.Array, dirs: jax.Array, xy, radius, height, valid) -> jax.Array:
    """Nearest hit distance per beam against K cylinders' sides and top caps; dirs [M, 3] -> [M]
    (inf for no hit). The [M, K] math is written on x and y apart (no [M, K, 2] tensors)."""
    ux, uy, uz = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]  # [M, 1]
    px, py = origin[0] - xy[:, 0], origin[1] - xy[:, 1]  # [K]: sensor relative to each axis
    a = ux**2 + uy**2
    b = ux * px + uy * py
    c = px**2 + py**2 - radius**2
    disc = b**2 - a * c
    # Entry root written as c / (-b + sqrt(disc)): no cancellation for grazing beams.
    t_side = c / jnp.maximum(-b + jnp.sqrt(jnp.maximum(disc, 0.0)), 1e-12)
    z_side = origin[2] + t_side * uz
    side = (c > 0) & (b < 0) & (disc >= 0) & (z_side >= 0.0) & (z_side <= height)
    # Top cap, seen from above only (a sensor below the top and outside the side sees the side).
    t_cap = (height - origin[2]) / jnp.where(uz < 0, uz, -1.0)
    qx, qy = px + t_cap * ux, py + t_cap * uy
    cap = (uz < 0) & (origin[2] >= height) & (qx**2 + qy**2 <= radius**2)
    # A sensor inside a cylinder sees it at distance 0 (that is a collision anyway).
    inside = (c <= 0) & (origin[2] <= height) & (origin[2] >= 0.0)
    t = jnp.where(side, t_side, jnp.inf)
    t = jnp.where(cap, jnp.minimum(t, t_cap), t)
    t = jnp.where(inside, 0.0, t)  # [M, K]
    return jnp.min(jnp.where(valid, t, jnp.inf), axis=-1)


def nearest_slots(forest: Forest, pos: jax.Array, k: int) -> jax.Array:
    """Indices [k] of the active cylinders with the smallest horizontal gap to `pos`."""
    return _nearest(forest, pos, k)[1]


def _nearest(forest: Forest, pos: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """(horizontal gaps [k], ascending, inf for inactive slots; their slot indices [k])."""
    gap = jnp.linalg.norm(forest.xy - pos[:2], axis=-1) - forest.radius
    neg_gap, idx = jax.lax.top_k(-jnp.where(forest.active, gap, jnp.inf), k)
    return -neg_gap, idx


def candidate_list(forest: Forest, pos: jax.Array, size: int, cfg: LidarConfig) -> tuple[jax.Array, jax.Array]:
    """The `size` active slots nearest `pos` [size], and the margin (m): how far the sensor may
    move horizontally from `pos` while a cull that ranks only these slots still scans what one
    ranking every slot does. An unlisted obstacle's gap, at least the list's last gap g_C at
    `pos`, shrinks by at most the move s, so it can neither be in range (s < g_C - range) nor
    among the cull_k nearest (s < (g_C - g_k) / 2). inf when the list holds every active slot."""
    gap, idx = _nearest(forest, pos, size)
    g_c = gap[size - 1]
    g_k = gap[cfg.cull_k - 1] if cfg.cull_k else g_c  # no cull: only the range bound
    margin = jnp.maximum(g_c - cfg.range, 0.5 * (g_c - g_k))
    return idx, jnp.where(jnp.isinf(g_c), jnp.inf, margin)  # inf - inf would be nan


def take_slots(forest: Forest, idx: jax.Array) -> Forest:
    """The forest restricted to slots `idx` (start and goal kept)."""
    return forest.replace(
        xy=forest.xy[idx], radius=forest.radius[idx], height=forest.height[idx], active=forest.active[idx]
    )


def scan_split(forest: Forest, pos: jax.Array, quat: jax.Array, cfg: LidarConfig) -> tuple[jax.Array, jax.Array]:
    """(obstacle distances, ground distances) (m), each [num_azimuth, num_elevation], clipped
    to cfg.range. The sensor reading is their minimum (`scan`); rewards and costs use the
    obstacle part, so flying at the nominal altitude is not penalised for seeing the floor."""
    dirs = world_directions(quat, cfg).reshape(-1, 3)  # [M, 3]
    if 0 < cfg.cull_k < forest.xy.shape[0]:
        forest = take_slots(forest, nearest_slots(forest, pos, cfg.cull_k))
    xy, radius, height, active = forest.xy, forest.radius, forest.height, forest.active
    # Obstacles whose horizontal gap exceeds the range cannot be hit; masking them is free.
    reach = jnp.linalg.norm(xy - pos[:2], axis=-1) - radius <= cfg.range
    t = _cylinder_hits(pos, dirs, xy, radius, height, active & reach)
    down = dirs[:, 2] < 0
    t_ground = jnp.where(down, -pos[2] / jnp.where(down, dirs[:, 2], -1.0), jnp.inf)
    t_ground = jnp.where(pos[2] >= 0, t_ground, 0.0)
    shape = (cfg.num_azimuth, cfg.num_elevation)
    return jnp.clip(t, 0.0, cfg.range).reshape(shape), jnp.clip(t_ground, 0.0, cfg.range).reshape(shape)


def scan(forest: Forest, pos: jax.Array, quat: jax.Array, cfg: LidarConfig) -> jax.Array:
    """Beam distances (m) [num_azimuth, num_elevation], clipped to cfg.range.

    pos: sensor position in the world [3]; quat: world-from-body (w, x, y, z).
    """
    return jnp.minimum(*scan_split(forest, pos, quat, cfg))


def proximity(distances: jax.Array, cfg: LidarConfig) -> jax.Array:
    """Normalised proximity (R - d) / R in [0, 1]: 1 at contact, 0 at or beyond range."""
    return (cfg.range - distances) / cfg.range
