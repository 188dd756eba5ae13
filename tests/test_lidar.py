import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxnav.sim import forest, lidar
from jaxnav.sim.math import quat_to_mat


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def free_positions(rng, f, n, z_range=(0.3, 5.5)):
    """Points in the arena outside every cylinder (by 5 cm at least)."""
    out = []
    while len(out) < n:
        p = np.array([*rng.uniform(-19, 19, 2), rng.uniform(*z_range)])
        if float(forest.clearance_to_obstacles(f, jnp.asarray(p))) > 0.05:
            out.append(p)
    return np.asarray(out, np.float32)


def mj_scan(m, d, pos, quat, cfg):
    dirs = np.asarray(lidar.beam_directions(cfg)).reshape(-1, 3) @ np.asarray(quat_to_mat(quat)).T
    geomid = np.zeros(1, np.int32)
    out = []
    for u in dirs:
        t = mujoco.mj_ray(m, d, pos.astype(np.float64), u.astype(np.float64), None, 1, -1, geomid)
        out.append(cfg.range if t < 0 else min(t, cfg.range))
    return np.asarray(out).reshape(cfg.num_azimuth, cfg.num_elevation)


def test_beam_directions():
    cfg = lidar.LidarConfig()
    dirs = np.asarray(lidar.beam_directions(cfg))
    assert dirs.shape == (36, 4, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(dirs[0, 2], [1.0, 0.0, 0.0], atol=1e-6)  # azimuth 0, elevation 0
    np.testing.assert_allclose(dirs[9, 2], [0.0, 1.0, 0.0], atol=1e-6)  # 90 deg counter-clockwise
    np.testing.assert_allclose(np.rad2deg(np.arcsin(dirs[0, :, 2])), [-30, -10, 0, 10], atol=1e-4)


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_lidar_matches_mj_ray(seed):
    rng = np.random.default_rng(seed)
    f = forest.sample(jax.random.key(seed), forest.ForestConfig(num_obstacles=300))
    m = mujoco.MjModel.from_xml_string(forest.to_mjcf(f))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cfg = lidar.LidarConfig()
    # Positions near obstacles make the test bite: most beams should hit something.
    pos = free_positions(rng, f, 24)
    quat = random_quats(rng, 24).astype(np.float32)
    quat[:12] = [1, 0, 0, 0]  # level poses too, the common case in flight
    ours = np.asarray(jax.jit(jax.vmap(lambda p, q: lidar.scan(f, p, q, cfg)))(pos, quat))
    ref = np.stack([mj_scan(m, d, p, q, cfg) for p, q in zip(pos, quat, strict=True)])
    assert np.mean(ref < cfg.range) > 0.1, "too few hits for a meaningful comparison"
    np.testing.assert_array_less(np.abs(ours - ref), 1e-3)


def test_top_caps_and_ground_hits():
    f = forest.Forest(
        xy=jnp.array([[2.0, 0.0]]),
        radius=jnp.array([0.5]),
        height=jnp.array([1.0]),
        active=jnp.array([True]),
        start=jnp.zeros(3),
        goal=jnp.zeros(3),
    )
    cfg = lidar.LidarConfig(elevations_deg=(-45.0, 0.0), num_azimuth=4, range=10.0)
    level = jnp.array([1.0, 0.0, 0.0, 0.0])
    # From (0, 0, 2.5) the -45 deg beam along +x lands on the cap at x = 1.5 (z = 1): t = 1.5 sqrt 2.
    dist = np.asarray(lidar.scan(f, jnp.array([0.0, 0.0, 2.5]), level, cfg))
    assert dist[0, 0] == pytest.approx(1.5 * np.sqrt(2), abs=1e-4)
    assert dist[1, 0] == pytest.approx(2.5 * np.sqrt(2), abs=1e-4)  # +y: ground
    assert dist[0, 1] == pytest.approx(10.0)  # level beam passes over the top
    # Level beam at z = 0.5 meets the side at x = 1.5.
    assert float(lidar.scan(f, jnp.array([0.0, 0.0, 0.5]), level, cfg)[0, 1]) == pytest.approx(1.5, abs=1e-5)


def test_inactive_obstacles_are_invisible():
    f = forest.Forest(
        xy=jnp.array([[2.0, 0.0]]),
        radius=jnp.array([0.5]),
        height=jnp.array([3.0]),
        active=jnp.array([False]),
        start=jnp.zeros(3),
        goal=jnp.zeros(3),
    )
    dist = lidar.scan(f, jnp.array([0.0, 0.0, 1.5]), jnp.array([1.0, 0, 0, 0]), lidar.LidarConfig())
    assert float(dist[0, 1]) == pytest.approx(4.0)


@pytest.mark.parametrize("slots", [300, 1000])
def test_culled_scan_equals_brute_force(slots):
    rng = np.random.default_rng(7)
    f = forest.sample(jax.random.key(5), forest.ForestConfig(num_obstacles=300, max_obstacles=slots))
    pos = free_positions(rng, f, 64)
    quat = random_quats(rng, 64).astype(np.float32)
    culled = lidar.LidarConfig(cull_k=32)
    brute = lidar.LidarConfig(cull_k=0)
    run = lambda cfg: np.asarray(jax.jit(jax.vmap(lambda p, q: lidar.scan(f, p, q, cfg)))(pos, quat))
    # 0.1 mm: float32 rounding differs with XLA's optimisation level (3e-5 m seen unoptimised);
    # a beam that missed its nearest cylinder would be off by centimetres or more.
    np.testing.assert_allclose(run(culled), run(brute), atol=1e-4)


def test_proximity_range():
    cfg = lidar.LidarConfig()
    p = lidar.proximity(jnp.array([0.0, 1.0, 4.0]), cfg)
    np.testing.assert_allclose(p, [1.0, 0.75, 0.0])
