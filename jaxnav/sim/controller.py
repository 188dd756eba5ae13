"""Lee geometric controller (Lee, Leok, McClamroch 2010) in velocity mode, pure JAX.

The velocity error sets a desired acceleration, hence a thrust vector; the attitude that
aligns body z with it at the desired heading is tracked on SO(3). Thrust and moments reach the
rotors through the inverse allocation matrix, clipped to the rotor limits.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.configlib import param, validate
from jaxnav.sim import quadrotor
from jaxnav.sim.math import normalize, quat_to_mat, vee


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains. Attitude gains are natural frequencies: moments scale with the inertia."""

    velocity_gain: tuple[float, float, float] = param((3.0, 3.0, 4.0), lo=0.0, unit="1/s")
    attitude_frequency: tuple[float, float, float] = param((22.0, 22.0, 6.0), lo=0.0, lo_open=True, unit="rad/s")
    attitude_damping: float = param(0.9, lo=0.0, lo_open=True, doc="damping ratio")
    max_tilt_deg: float = param(35.0, lo=1.0, hi=80.0, unit="deg", doc="limit on commanded tilt")
    max_climb_accel: float = param(6.0, lo=0.0, unit="m/s^2")
    max_sink_accel: float = param(4.0, lo=0.0, hi=quadrotor.GRAVITY, unit="m/s^2")

    def __post_init__(self) -> None:
        validate(self)


@struct.dataclass
class ControllerParams:
    """Arrays the controller needs, built once from the configs."""

    mass: jax.Array
    inertia: jax.Array  # [3] diagonal
    kv: jax.Array  # [3]
    kr: jax.Array  # [3] N m / rad
    kw: jax.Array  # [3] N m s / rad
    mixer: jax.Array  # [4, 4] inverse allocation
    max_thrust: jax.Array
    max_tilt: jax.Array
    max_climb: jax.Array
    max_sink: jax.Array


def make_params(quad: quadrotor.QuadrotorConfig, ctrl: ControllerConfig) -> ControllerParams:
    inertia = np.asarray(quad.inertia)
    w = np.asarray(ctrl.attitude_frequency)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return ControllerParams(
        mass=f32(quad.mass),
        inertia=f32(inertia),
        kv=f32(ctrl.velocity_gain),
        kr=f32(inertia * w**2),
        kw=f32(inertia * 2.0 * ctrl.attitude_damping * w),
        mixer=f32(np.linalg.inv(quadrotor.allocation_matrix(quad))),
        max_thrust=f32(quad.max_thrust),
        max_tilt=f32(np.deg2rad(ctrl.max_tilt_deg)),
        max_climb=f32(ctrl.max_climb_accel),
        max_sink=f32(ctrl.max_sink_accel),
    )


def desired_acceleration(vel: jax.Array, vel_cmd: jax.Array, p: ControllerParams) -> jax.Array:
    """World acceleration [3] from the velocity error, limited in tilt and climb rate."""
    acc = -p.kv * (vel - vel_cmd)
    horiz = acc[:2]
    cap = quadrotor.GRAVITY * jnp.tan(p.max_tilt)
    horiz = horiz * jnp.minimum(1.0, cap / jnp.maximum(jnp.linalg.norm(horiz), 1e-9))
    return jnp.concatenate([horiz, jnp.clip(acc[2:], -p.max_sink, p.max_climb)])


def rotor_thrusts(
    quat: jax.Array, vel: jax.Array, omega: jax.Array, vel_cmd: jax.Array, yaw_cmd: jax.Array, p: ControllerParams
) -> jax.Array:
    """Rotor thrust commands (N) [4] that track world velocity `vel_cmd` [3] at heading `yaw_cmd`.

    quat: world-from-body (w, x, y, z); vel: world linear velocity [3]; omega: body rates [3].
    """
    rot = quat_to_mat(quat)
    force = p.mass * (desired_acceleration(vel, vel_cmd, p) + jnp.array([0.0, 0.0, quadrotor.GRAVITY]))
    # Lee's collective thrust is F . b3; we take F_z / b3_z instead, so the vertical force is met
    # whatever the attitude error. Under a jittery 50 Hz policy the projection loses lift and
    # the drone sinks (about 0.1-0.3 m/s with random commands).
    thrust = force[2] / jnp.maximum(rot[2, 2], 0.5)
    b3 = normalize(force)
    b1c = jnp.array([jnp.cos(yaw_cmd), jnp.sin(yaw_cmd), 0.0])
    b2 = normalize(jnp.cross(b3, b1c))
    rot_des = jnp.stack([jnp.cross(b2, b3), b2, b3], axis=1)
    e_rot = 0.5 * vee(rot_des.T @ rot - rot.T @ rot_des)
    # Desired body rates are zero: the velocity loop is far slower than the attitude loop.
    moment = -p.kr * e_rot - p.kw * omega + jnp.cross(omega, p.inertia * omega)
    return mix(thrust, moment, p)


def mix(thrust: jax.Array, moment: jax.Array, p: ControllerParams) -> jax.Array:
    """Rotor thrusts [4] for a collective thrust and body moments [3], within [0, max_thrust].

    When the moments cannot be met, they are scaled down (direction kept) rather than clipped
    rotor by rotor: clipping one rotor at zero would add net thrust and make the drone climb.
    """
    thrust = jnp.clip(thrust, 0.0, 4.0 * p.max_thrust)
    base = p.mixer[:, 0] * thrust  # equal share of the collective thrust
    diff = p.mixer[:, 1:] @ moment
    room = jnp.where(diff > 0, p.max_thrust - base, base)  # distance to the bound diff moves toward
    scale = jnp.min(jnp.where(jnp.abs(diff) > 1e-9, room / jnp.maximum(jnp.abs(diff), 1e-9), jnp.inf))
    return jnp.clip(base + jnp.clip(scale, 0.0, 1.0) * diff, 0.0, p.max_thrust)
