"""The quadrotor: Hummingbird-like constants (RotorS), its MJCF model and its mixer.

Rotors sit in a '+' layout at the arm tips. Each rotor is a site actuator whose gear applies
thrust along body z and the rotor's reaction torque about it; a `filterexact` activation
gives the first-order rotor lag. Contacts are disabled: collisions with the forest are
decided analytically by the environment, so MuJoCo integrates a single free body.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from jaxnav.configlib import param, validate

GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class QuadrotorConfig:
    """Physical constants (published RotorS Hummingbird values) and the physics rate."""

    mass: float = param(0.716, lo=0.0, lo_open=True, unit="kg")
    inertia: tuple[float, float, float] = param((0.007, 0.007, 0.012), lo=0.0, lo_open=True, unit="kg m^2")
    arm_length: float = param(0.17, lo=0.0, lo_open=True, unit="m")
    thrust_coefficient: float = param(8.54858e-6, lo=0.0, lo_open=True, unit="N s^2")
    moment_coefficient: float = param(1.36777e-7, lo=0.0, unit="N m s^2")
    max_rotor_speed: float = param(838.0, lo=0.0, lo_open=True, unit="rad/s")
    rotor_time_constant: float = param(0.02, lo=0.0, lo_open=True, unit="s")
    collision_radius: float = param(0.2, lo=0.0, unit="m")
    timestep: float = param(0.005, lo=1e-4, hi=0.05, unit="s", doc="physics step (200 Hz)")

    def __post_init__(self) -> None:
        validate(self)

    @property
    def max_thrust(self) -> float:
        """Per-rotor thrust limit (N): k_f * w_max^2, about 6.0 N."""
        return self.thrust_coefficient * self.max_rotor_speed**2

    @property
    def torque_ratio(self) -> float:
        """Reaction torque per newton of thrust (m): k_m / k_f."""
        return self.moment_coefficient / self.thrust_coefficient


# Rotor i sits at angle i * 90 deg from body +x; spin directions alternate, so the reaction
# torques of rotors 0 and 2 (spinning counter-clockwise) push the body clockwise.
ROTOR_ANGLES = np.deg2rad([0.0, 90.0, 180.0, 270.0])
ROTOR_SPIN = np.array([-1.0, 1.0, -1.0, 1.0])


def rotor_positions(cfg: QuadrotorConfig) -> np.ndarray:
    """Rotor positions in the body frame [4, 3] (m)."""
    c, s = np.cos(ROTOR_ANGLES), np.sin(ROTOR_ANGLES)
    return np.stack([cfg.arm_length * c, cfg.arm_length * s, np.zeros(4)], axis=-1)


def allocation_matrix(cfg: QuadrotorConfig) -> np.ndarray:
    """A [4, 4] with [thrust, Mx, My, Mz] = A @ rotor thrusts (body frame)."""
    r = rotor_positions(cfg)
    return np.stack([np.ones(4), r[:, 1], -r[:, 0], ROTOR_SPIN * cfg.torque_ratio])


def body_xml(cfg: QuadrotorConfig, pos: tuple[float, float, float] = (0.0, 0.0, 1.5)) -> str:
    """The drone's <body> element: free joint, inertia, rotor sites and visual geoms."""
    ix, iy, iz = cfg.inertia
    sites, props = [], []
    for i, (x, y, _) in enumerate(rotor_positions(cfg)):
        sites.append(f'<site name="rotor{i}" pos="{x:.6f} {y:.6f} 0.02" size="0.01"/>')
        colour = "0.9 0.2 0.2 0.8" if i == 0 else "0.2 0.2 0.2 0.8"  # red rotor marks the nose
        props.append(
            f'<geom type="cylinder" size="0.06 0.005" pos="{x:.6f} {y:.6f} 0.025" rgba="{colour}" '
            'contype="0" conaffinity="0" mass="0"/>'
        )
    arm = cfg.arm_length
    shell = 'rgba="0.3 0.3 0.35 1" contype="0" conaffinity="0" mass="0"'
    return f"""
    <body name="drone" pos="{pos[0]} {pos[1]} {pos[2]}">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="{cfg.mass}" diaginertia="{ix} {iy} {iz}"/>
      <geom type="box" size="0.05 0.05 0.02" {shell}/>
      <geom type="capsule" fromto="{-arm} 0 0 {arm} 0 0" size="0.01" {shell}/>
      <geom type="capsule" fromto="0 {-arm} 0 0 {arm} 0" size="0.01" {shell}/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      {"".join(sites)}
      {"".join(props)}
      <camera name="chase" mode="trackcom" pos="-3 0 1.2" xyaxes="0 -1 0 0.3 0 1"/>
    </body>"""


def actuator_xml(cfg: QuadrotorConfig) -> str:
    """One thrust actuator per rotor: ctrl is the commanded thrust (N), act the lagged one."""
    rows = [
        f'<general name="rotor{i}" site="rotor{i}" gear="0 0 1 0 0 {ROTOR_SPIN[i] * cfg.torque_ratio:.8f}" '
        f'dyntype="filterexact" dynprm="{cfg.rotor_time_constant}" gaintype="fixed" gainprm="1" '
        f'ctrllimited="true" ctrlrange="0 {cfg.max_thrust:.6f}"/>'
        for i in range(4)
    ]
    return "<actuator>" + "".join(rows) + "</actuator>"


def model_xml(cfg: QuadrotorConfig) -> str:
    """A standalone MJCF of the drone alone, contacts off (collisions are analytic).

    `eulerdamp` is off because the free joint has no damping: MJX's Euler step would factor
    the same mass matrix again and solve for the same qacc (bit for bit, tested). That is 1.2x
    the physics on a CPU, and no measurable change on an H100 (XLA may share the factor).

    `jacobian="sparse"` makes MJX factor the mass matrix with its own LDL code instead of
    cuSOLVER: a lone free body whose centre of mass is its frame origin has a diagonal M, so the
    sparse factor is six divisions that XLA fuses with the rest of the step, where the dense one
    is a batched Cholesky and two triangular solves per physics step, each a custom call that
    splits the step's fusions. The same qacc up to float rounding (tested). A full train-state
    checkpoint written before this change (session 73) holds the dense M and does not resume;
    learner exports and policies do.
    """
    return f"""<mujoco model="quadrotor">
  <option timestep="{cfg.timestep}" integrator="Euler" jacobian="sparse" gravity="0 0 {-GRAVITY}">
    <flag contact="disable" eulerdamp="disable"/>
  </option>
  <worldbody>{body_xml(cfg)}
  </worldbody>
  {actuator_xml(cfg)}
</mujoco>"""


def make_model(cfg: QuadrotorConfig) -> mujoco.MjModel:
    """The compiled MuJoCo model of the drone."""
    return mujoco.MjModel.from_xml_string(model_xml(cfg))
