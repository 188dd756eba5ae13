"""Small rotation helpers shared by the controller, the LiDAR and the environment."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrix [3, 3] (world-from-body) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """Quaternion (w, x, y, z) of a rotation by `yaw` rad about world z."""
    return jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])


def yaw_of(q: jax.Array) -> jax.Array:
    """Heading (rad) of the body x axis projected on the ground plane."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def vee(m: jax.Array) -> jax.Array:
    """The vector of a skew-symmetric matrix [3, 3] -> [3]."""
    return jnp.array([m[2, 1], m[0, 2], m[1, 0]])


def normalize(v: jax.Array, eps: float = 1e-9) -> jax.Array:
    return v / jnp.maximum(jnp.linalg.norm(v), eps)
