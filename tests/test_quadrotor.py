import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxnav.sim import quadrotor


def _rollout(m: mujoco.MjModel, steps: int = 60) -> mjx.Data:
    model = mjx.put_model(m, impl="jax")
    key = jax.random.key(3)
    d = mjx.make_data(model, impl="jax")
    d = jax.vmap(lambda k: d.replace(qvel=0.5 * jax.random.normal(k, (6,))))(jax.random.split(key, 8))
    ctrl = jax.random.uniform(key, (8, 4), minval=0.5, maxval=3.0)

    def body(d, _):
        return jax.vmap(mjx.step, in_axes=(None, 0))(model, d.replace(ctrl=ctrl)), None

    return jax.jit(lambda d: jax.lax.scan(body, d, None, length=steps)[0])(d)


def test_eulerdamp_off_changes_no_bit_of_the_physics():
    """The shipped model skips Euler's implicit-damping re-solve: with no joint damping it
    must give exactly the trajectory of MuJoCo's default, which re-solves."""
    m = quadrotor.make_model(quadrotor.QuadrotorConfig())
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    assert not np.any(m.dof_damping)
    default = quadrotor.make_model(quadrotor.QuadrotorConfig())
    default.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    a, b = _rollout(m), _rollout(default)
    assert float(jnp.abs(a.qvel).max()) > 0.1  # the bodies really moved
    for field in ("qpos", "qvel", "act"):
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)), err_msg=field)


def test_sparse_mass_matrix_gives_the_dense_trajectory():
    """The shipped model factors M sparsely (no cuSOLVER calls): the trajectory must be the dense
    factor's up to float32 rounding, and the factor must really be the sparse one."""
    m = quadrotor.make_model(quadrotor.QuadrotorConfig())
    assert m.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    dense = quadrotor.make_model(quadrotor.QuadrotorConfig())
    dense.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    a, b = _rollout(m), _rollout(dense)
    assert a._impl.qLD.shape == (8, m.nC) and b._impl.qLD.shape == (8, 6, 6)  # [nC] against [nv, nv]
    assert float(jnp.abs(a.qvel).max()) > 0.1
    for field in ("qpos", "qvel", "act"):
        np.testing.assert_allclose(
            np.asarray(getattr(a, field)), np.asarray(getattr(b, field)), rtol=1e-5, atol=1e-5, err_msg=field
        )
