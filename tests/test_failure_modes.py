"""benchmarks.failure_modes: how long a hit cylinder was in view, and from which side it was hit."""

import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.failure_modes import describe
from jaxnav.env import EnvConfig
from jaxnav.sim.forest import Forest


def flight_into_one_cylinder(side_offset: float) -> dict:
    """Fly along +x at 2 m/s, 1.5 m up, into a 0.5 m-radius cylinder at x = 10 (its axis
    `side_offset` m off the path), stopping where the 0.2 m collision radius touches it."""
    cfg = EnvConfig()
    world = Forest(
        xy=jnp.array([[10.0, side_offset], [-15.0, -15.0]]),
        radius=jnp.array([0.5, 0.5]),
        height=jnp.array([4.0, 4.0]),
        active=jnp.array([True, False]),
        start=jnp.array([0.0, 0.0, 1.5]),
        goal=jnp.array([18.0, 0.0, 1.5]),
    )
    x_end = 10.0 - np.sqrt(0.7**2 - side_offset**2)  # collision radius 0.2 touches the 0.5 m cylinder
    xs = np.arange(0.0, x_end, 2.0 * cfg.dt)
    xs = np.append(xs, x_end)
    qpos = np.zeros((len(xs), 7))
    qpos[:, 0], qpos[:, 2], qpos[:, 3] = xs, 1.5, 1.0  # level, facing +x
    return {"forest": world, "qpos": qpos, "outcome": "collision", "config": cfg}


def test_a_cylinder_flown_straight_into_was_in_view_from_the_lidar_range_on():
    cfg = EnvConfig()
    row = describe(flight_into_one_cylinder(0.0), look_back=150)
    assert row["approach_deg"] == pytest.approx(0.0, abs=1.0)
    # in view once the surface (x = 9.5) is within the 4 m range, x > 5.5, until the impact at
    # x = 9.3: 3.8 m at 2 m/s (the ground, 3 m away along the -30 degree beams, does not count)
    assert row["seen_for_s"] == pytest.approx(3.8 / 2.0, abs=2 * cfg.dt)
    assert row["first_seen_range"] == pytest.approx(cfg.lidar.range, abs=2.0 * cfg.dt + 0.01)
    assert describe(flight_into_one_cylinder(0.0), look_back=50)["seen_for_s"] == pytest.approx(50 * cfg.dt)
    assert row["clearance_at_end"] == pytest.approx(0.2, abs=1e-3)


def test_a_cylinder_brushed_sideways_is_hit_at_a_wide_angle():
    row = describe(flight_into_one_cylinder(0.6), look_back=150)
    assert row["approach_deg"] > 55.0
