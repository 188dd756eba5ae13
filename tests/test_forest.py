import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxnav.configlib import ConfigError
from jaxnav.sim import forest


@pytest.fixture(scope="module")
def forests():
    cfg = forest.ForestConfig(num_obstacles=200, max_obstacles=300)
    keys = jax.random.split(jax.random.key(0), 64)
    return cfg, jax.jit(jax.vmap(lambda k: forest.sample(k, cfg)))(keys)


def test_exactly_n_active_with_fixed_shape(forests):
    cfg, f = forests
    assert f.xy.shape == (64, 300, 2) and f.active.shape == (64, 300)
    np.testing.assert_array_equal(np.asarray(f.active.sum(-1)), 200)


def test_density_is_data_not_shape():
    cfg = forest.ForestConfig(num_obstacles=300, max_obstacles=300)
    fn = jax.jit(lambda k, n: forest.sample(k, cfg, n))
    for n in (0, 100, 300):
        assert int(fn(jax.random.key(1), n).active.sum()) == n
    assert fn._cache_size() == 1


def test_distributions(forests):
    cfg, f = forests
    d = 2 * np.asarray(f.radius)
    h = np.asarray(f.height)
    xy = np.asarray(f.xy)
    assert d.min() >= 0.4 and d.max() <= 1.0
    assert abs(d.mean() - 0.7) < 0.01  # uniform on [0.4, 1.0]
    assert np.all(np.abs(xy) <= 20.0)
    assert abs(xy.mean()) < 0.2 and abs(xy.std() - 40 / np.sqrt(12)) < 0.2
    frac = [np.mean((h >= 1) & (h < 2)), np.mean((h >= 2) & (h < 4)), np.mean((h >= 4) & (h <= 5))]
    np.testing.assert_allclose(frac, 1 / 3, atol=0.02)
    assert h.min() >= 1.0 and h.max() <= 5.0


def test_start_goal_and_clearance(forests):
    cfg, f = forests
    start, goal = np.asarray(f.start), np.asarray(f.goal)
    assert np.all(np.linalg.norm(goal[:, :2] - start[:, :2], axis=-1) >= 20.0)
    assert np.all(np.abs(start[:, :2]) <= 18.0) and np.all(np.abs(goal[:, :2]) <= 18.0)
    np.testing.assert_allclose(start[:, 2], 1.5)
    for p in (start, goal):
        gap = np.linalg.norm(np.asarray(f.xy) - p[:, None, :2], axis=-1) - np.asarray(f.radius)
        assert gap.min() >= cfg.clearance - 1e-4


def test_two_keys_give_different_forests():
    cfg = forest.ForestConfig()
    a, b = forest.sample(jax.random.key(1), cfg), forest.sample(jax.random.key(2), cfg)
    assert not np.allclose(a.xy, b.xy) and not np.allclose(a.start, b.start)


def test_to_mjcf_compiles_with_one_cylinder_per_active_obstacle():
    f = forest.sample(jax.random.key(3), forest.ForestConfig(num_obstacles=100, max_obstacles=300))
    m = mujoco.MjModel.from_xml_string(forest.to_mjcf(f))
    types = m.geom_type
    assert np.sum(types == mujoco.mjtGeom.mjGEOM_CYLINDER) == 100
    assert np.sum(types == mujoco.mjtGeom.mjGEOM_PLANE) == 1
    i = int(np.argmax(types == mujoco.mjtGeom.mjGEOM_CYLINDER))
    np.testing.assert_allclose(m.geom_size[i, 0], f.radius[0], rtol=1e-5)
    np.testing.assert_allclose(m.geom_size[i, 1] * 2, f.height[0], rtol=1e-5)


def test_clearance_to_obstacles():
    f = forest.Forest(
        xy=jnp.array([[0.0, 0.0], [10.0, 0.0]]),
        radius=jnp.array([0.5, 0.5]),
        height=jnp.array([2.0, 2.0]),
        active=jnp.array([True, False]),
        start=jnp.zeros(3),
        goal=jnp.zeros(3),
    )
    assert float(forest.clearance_to_obstacles(f, jnp.array([1.5, 0.0, 1.0]))) == pytest.approx(1.0)
    assert float(forest.clearance_to_obstacles(f, jnp.array([0.0, 0.0, 3.0]))) == pytest.approx(1.0)
    assert float(forest.clearance_to_obstacles(f, jnp.array([0.2, 0.0, 1.0]))) == 0.0


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(num_obstacles=301, max_obstacles=300), "num_obstacles"),
        (dict(diameter_range=(1.0, 0.4)), "diameter_range"),
        (dict(clearance=-1.0), "clearance"),
        (dict(min_start_goal_distance=100.0), "min_start_goal_distance"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        forest.ForestConfig(**kwargs)


def test_feasibility_check_sees_a_wall_and_a_gap_in_it():
    """benchmarks.forest_feasibility (the bound on any policy's success) must find a wall of
    touching cylinders impassable, a gap wider than the drone passable, and a low wall passable
    above its top."""
    from types import SimpleNamespace

    from benchmarks.forest_feasibility import connected

    ys = np.arange(-20.0, 20.01, 0.5)
    xy = np.stack([np.zeros_like(ys), ys], -1)

    def world(active, height):
        return SimpleNamespace(
            xy=xy[None],
            radius=np.full((1, len(ys)), 0.3),
            height=np.full((1, len(ys)), height),
            active=active[None],
            start=np.array([[-10.0, 0.0, 1.5]]),
            goal=np.array([[10.0, 0.0, 1.5]]),
        )

    wall = np.ones(len(ys), bool)
    gap = wall & (np.abs(ys) > 0.6)  # removes the cylinders at y = -0.5, 0, 0.5: a 1.3 m opening
    kw = dict(need=0.2, half=19.8, cell=0.05)
    assert not connected(world(wall, 4.0), 0, z=1.3, **kw)
    assert connected(world(gap, 4.0), 0, z=1.3, **kw)
    assert connected(world(wall, 1.0), 0, z=1.3, **kw)  # the wall is lower than the flight
