import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import place, world

from jaxnav.env import EnvConfig, NavEnv
from jaxnav.sim import controller, quadrotor


@pytest.fixture(scope="module")
def env():
    return NavEnv(EnvConfig(num_obstacles=0, max_obstacles=8, max_episode_seconds=60.0))


@pytest.fixture(scope="module")
def fly(env):
    """Fly `seconds` with a constant normalised command from the origin, heading +x."""

    @functools.partial(jax.jit, static_argnums=1)
    def run(action, steps):
        s = place(env.reset(jax.random.key(0)), world(slots=8, goal=(15.0, 15.0, 1.5)))

        def body(s, _):
            s = env.step(s, action)
            d = s.pipeline_state
            return s, (d.qpos[:3], d.qvel[:3], d.act, d.ctrl)

        return jax.lax.scan(body, s, None, length=steps)[1]

    def go(action, seconds):
        steps = int(round(seconds / env.dt))
        return jax.tree.map(np.asarray, run(jnp.asarray(action, jnp.float32), steps))

    return go


def test_mixer_matches_mujoco_actuation():
    cfg = quadrotor.QuadrotorConfig()
    m = quadrotor.make_model(cfg)
    d = mujoco.MjData(m)
    thrusts = np.array([1.0, 2.5, 3.0, 0.5])
    d.act[:] = thrusts
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator, [0, 0, *(quadrotor.allocation_matrix(cfg) @ thrusts)], atol=1e-6)
    assert cfg.max_thrust == pytest.approx(6.003, abs=1e-3)
    assert 4 * cfg.max_thrust / (cfg.mass * 9.81) == pytest.approx(3.42, abs=0.01)


def test_zero_command_hovers(fly):
    pos, vel, act, _ = fly([0.0, 0.0, 0.0], 3.0)
    drift = np.linalg.norm(pos - pos[0], axis=-1).max()
    assert drift < 0.3
    hover = quadrotor.QuadrotorConfig().mass * 9.81 / 4
    np.testing.assert_allclose(act[-1], hover, rtol=1e-3)


def test_full_forward_command_reaches_speed(fly, env):
    pos, vel, act, _ = fly([1.0, 0.0, 0.0], 2.0)
    speed = np.linalg.norm(vel[-1, :2])
    assert speed >= 0.7 * env.config.max_speed
    assert vel[-1, 0] > 0.95 * speed  # along the heading drawn at reset (+x here)
    assert np.abs(pos[:, 2] - 1.5).max() < 0.3  # altitude held while accelerating


def test_vertical_speed_step_settles(fly, env):
    pos, vel, *_ = fly([0.0, 0.0, 0.5], 3.0)
    target = 0.5 * env.config.max_vertical_speed
    tail = vel[int(len(vel) * 2 / 3) :, 2]
    assert np.abs(tail - target).max() < 0.02 * env.config.max_vertical_speed + 1e-3
    assert vel[:, 2].max() < 1.3 * target  # overshoot bounded


@pytest.mark.parametrize("action", [[1.0, 1.0, 1.0], [-1.0, 0.3, -1.0], [0.0, -1.0, 0.0]])
def test_thrusts_stay_within_rotor_limits(fly, action):
    *_, act, ctrl = fly(action, 1.5)
    fmax = quadrotor.QuadrotorConfig().max_thrust
    assert ctrl.min() >= 0.0 and ctrl.max() <= fmax + 1e-5
    assert act.min() >= 0.0 and act.max() <= fmax + 1e-5


def test_attitude_error_produces_restoring_moment():
    p = controller.make_params(quadrotor.QuadrotorConfig(), controller.ControllerConfig())
    roll = 0.05  # rad about +x, small enough that no rotor saturates
    q = jnp.array([np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0])
    f = controller.rotor_thrusts(q, jnp.zeros(3), jnp.zeros(3), jnp.zeros(3), jnp.zeros(()), p)
    wrench = quadrotor.allocation_matrix(quadrotor.QuadrotorConfig()) @ np.asarray(f)
    assert wrench[1] < 0  # Mx opposes the roll
    assert abs(wrench[2]) < 1e-6 and abs(wrench[3]) < 1e-6


def test_gyroscopic_term_uses_inertia():
    """omega x J omega: with J = diag(a, a, c), omega = (1, 0, 1) gives (0, a - c, 0) * 1."""
    quad = quadrotor.QuadrotorConfig()
    p = controller.make_params(quad, controller.ControllerConfig())
    omega = jnp.array([1.0, 0.0, 1.0])
    expected = np.cross(np.asarray(omega), np.asarray(quad.inertia) * np.asarray(omega))
    assert expected[1] == pytest.approx(quad.inertia[0] - quad.inertia[2])
    zero_gain = p.replace(kr=jnp.zeros(3), kw=jnp.zeros(3))
    f = controller.rotor_thrusts(jnp.array([1.0, 0, 0, 0]), jnp.zeros(3), omega, jnp.zeros(3), jnp.zeros(()), zero_gain)
    wrench = quadrotor.allocation_matrix(quad) @ np.asarray(f)
    np.testing.assert_allclose(wrench[1:], expected, atol=1e-5)
