import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import place, world

from jaxnav.configlib import ConfigError, from_dict
from jaxnav.env import METRIC_KEYS, EnvConfig, NavEnv, split_obs
from jaxnav.sim import forest, lidar
from jaxnav.sim.forest import ForestConfig
from jaxnav.vec_env import VecNavEnv

HOLD_2MS = jnp.array([0.5, 0.0, 0.0])  # 0.5 * v_max = 2 m/s along the heading (+x)


@pytest.fixture(scope="module")
def env():
    return NavEnv(EnvConfig(num_obstacles=8, max_obstacles=8))


@pytest.fixture(scope="module")
def reset(env):
    return jax.jit(env.reset)


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(env.step)


@pytest.fixture(scope="module")
def base(reset):
    return reset(jax.random.key(0))


def test_reset_and_step_jit_and_vmap(env):
    keys = jax.random.split(jax.random.key(1), 4)
    s = jax.jit(jax.vmap(env.reset))(keys)
    s = jax.jit(jax.vmap(env.step))(s, jnp.zeros((4, 3)))
    assert s.obs.shape == (4, 157) and s.reward.shape == (4,) and s.done.shape == (4,)
    assert set(METRIC_KEYS) <= set(s.metrics)
    assert env.observation_size == 157 and env.action_size == 3
    assert env.dt == pytest.approx(0.02)


def test_observation_layout_and_ranges(env, reset, step):
    s = reset(jax.random.key(2))
    for _ in range(5):
        s = step(s, jnp.array([1.0, -0.5, 0.2]))
    obs = np.asarray(s.obs)
    assert obs.shape == (157,) and obs.dtype == np.float32
    proprio, scan = split_obs(s.obs)
    assert proprio.shape == (13,) and scan.shape == (1, 36, 4)
    np.testing.assert_allclose(np.linalg.norm(obs[0:3]), 1.0, atol=1e-5)  # goal direction
    np.testing.assert_allclose(np.linalg.norm(obs[3:7]), 1.0, atol=1e-5)  # quaternion
    assert np.all(obs[13:] >= 0.0) and np.all(obs[13:] <= 1.0)
    d = s.pipeline_state
    dist = lidar.scan(s.info["forest"], d.qpos[:3], d.qpos[3:7], env.config.lidar)
    np.testing.assert_allclose(scan[0], lidar.proximity(dist, env.config.lidar), atol=1e-6)


def test_goal_direction_is_in_body_frame(reset, step):
    yaw = np.pi / 2  # body x points along world +y; the goal lies along world +x
    w = world(goal=(10.0, 0.0, 1.5))
    s = place(reset(jax.random.key(0)), w, quat=(np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)))
    s = s.replace(info={**s.info, "yaw_cmd": jnp.asarray(yaw, jnp.float32)})
    s = step(s, jnp.zeros(3))
    np.testing.assert_allclose(s.obs[0:3], [0.0, -1.0, 0.0], atol=1e-3)


def test_velocity_reward_and_smoothness(base, step):
    s = step(place(base, world(goal=(30.0, 0.0, 1.5)), vel=(2.0, 0.0, 0.0)), HOLD_2MS)
    assert float(s.metrics["r_vel"]) == pytest.approx(2.0, abs=0.02)
    assert float(s.metrics["r_smooth"]) == pytest.approx(0.0, abs=1e-3)
    # Flying away from the goal is penalised, clipped at v_max.
    s = step(place(base, world(goal=(-30.0, 0.0, 1.5)), vel=(2.0, 0.0, 0.0)), HOLD_2MS)
    assert float(s.metrics["r_vel"]) == pytest.approx(-2.0, abs=0.02)


def test_smoothness_penalises_velocity_change(base, step):
    s = place(base, world(goal=(30.0, 0.0, 1.5)), vel=(2.0, 0.0, 0.0))
    s = s.replace(info={**s.info, "prev_vel": jnp.array([1.0, 0.0, 0.0])})
    s = step(s, HOLD_2MS)
    assert float(s.metrics["r_smooth"]) == pytest.approx(-1.0, abs=0.05)


def test_obstacle_at_known_distance_sets_safety_reward_and_cost(env, base, step):
    # Cylinder surface 0.6 m ahead of the sensor along +x; nothing else within range.
    w = world(xy=[(1.1, 0.0)], radius=[0.5], height=[3.0])
    s = step(place(base, w), jnp.zeros(3))
    d = s.pipeline_state
    dist = np.asarray(lidar.scan_split(w, d.qpos[:3], d.qpos[3:7], env.config.lidar)[0])
    assert dist[0, 2] == pytest.approx(0.6, abs=2e-3)  # azimuth 0, elevation 0
    expected_safety = np.mean(np.log(np.clip(dist, 0.1, 4.0) / 4.0))
    assert float(s.metrics["r_safety"]) == pytest.approx(expected_safety, abs=1e-5)
    assert float(s.metrics["r_safety"]) < -0.01
    assert float(s.info["cost"]) == pytest.approx(0.5 * (1.0 - dist.min()), abs=1e-5)
    assert float(s.metrics["collision"]) == 0.0 and float(s.done) == 0.0


@pytest.mark.parametrize("speed", [4.0, 2.0])
def test_closing_speed_cost_fires_a_horizon_ahead_of_contact(base, speed):
    # Cylinder surface 2.1 m ahead along +x. At 4 m/s the 1.9 m gap (2.1 - 0.2 collision
    # radius) closes in 0.475 s: margin 1 - 0.475 / 1.0; at 2 m/s in 0.95 s: margin 0.05.
    # The straight-ahead beam is the worst one (a tilted beam sees a longer gap, closes slower).
    env = NavEnv(EnvConfig(num_obstacles=8, max_obstacles=8, cost_ttc_weight=0.5, ttc_horizon=1.0))
    w = world(xy=[(2.6, 0.0)], radius=[0.5], height=[3.0])
    d = place(base, w, vel=(speed, 0.0, 0.0)).pipeline_state
    dist = lidar.scan_split(w, d.qpos[:3], d.qpos[3:7], env.config.lidar)[0]
    margin = float(env.ttc_margin(dist, d.qpos[3:7], jnp.asarray([speed, 0.0, 0.0])))
    assert margin == pytest.approx(1.0 - (2.1 - 0.2) / speed, abs=2e-3)
    # Flying away from it, or hovering beside it, costs nothing; the proximity margin is 0 too.
    assert float(env.ttc_margin(dist, d.qpos[3:7], jnp.asarray([-speed, 0.0, 0.0]))) == 0.0
    assert float(env.ttc_margin(dist, d.qpos[3:7], jnp.zeros(3))) == 0.0
    # In a step the term is added to the paper's cost with its weight (0 by default).
    s = jax.jit(env.step)(place(base, w, vel=(speed, 0.0, 0.0)), jnp.array([speed / 4.0, 0.0, 0.0]))
    d = s.pipeline_state
    dist = lidar.scan_split(w, d.qpos[:3], d.qpos[3:7], env.config.lidar)[0]
    paper = 0.5 * max(0.0, 1.0 - float(dist.min()))
    expected = paper + 0.5 * float(env.ttc_margin(dist, d.qpos[3:7], d.qvel[:3]))
    assert float(s.info["cost"]) == pytest.approx(expected, abs=1e-5) and expected > paper


def test_open_space_has_no_cost_and_only_the_ground_in_view(base, step):
    s = step(place(base, world()), jnp.zeros(3))
    assert float(s.info["cost"]) == 0.0
    # The ground is seen (the -30 deg beams meet it at 2z = 3 m) but is no obstacle.
    assert float(s.metrics["r_safety"]) == pytest.approx(0.0, abs=1e-6)
    assert float(s.metrics["r_height"]) == 0.0
    np.testing.assert_allclose(split_obs(s.obs)[1][0, :, 0], 1.0 - 3.0 / 4.0, atol=3e-3)


@pytest.mark.parametrize("z, expected", [(2.5, -0.25), (0.7, -0.09), (1.5, 0.0)])
def test_height_band_penalty(base, step, z, expected):
    s = step(place(base, world(), pos=(0.0, 0.0, z)), jnp.zeros(3))
    assert float(s.metrics["r_height"]) == pytest.approx(expected, abs=0.01)


def test_crash_into_obstacle(base, step):
    w = world(xy=[(0.3, 0.0)], radius=[0.3], height=[3.0])
    s = step(place(base, w, pos=(0.0, 0.0, 1.5)), jnp.zeros(3))
    assert float(s.metrics["collision"]) == 1.0 and float(s.done) == 1.0
    assert float(s.metrics["r_event"]) == -50.0
    assert float(s.info["cost"]) >= 1.0
    assert float(s.metrics["success"]) == 0.0 and float(s.info["truncation"]) == 0.0


@pytest.mark.parametrize("pos", [(0.0, 0.0, 0.1), (19.9, 0.0, 1.5), (0.0, -19.95, 1.5)])
def test_ground_and_boundary_are_collisions(base, step, pos):
    s = step(place(base, world(), pos=pos), jnp.zeros(3))
    assert float(s.metrics["collision"]) == 1.0 and float(s.done) == 1.0


@pytest.mark.parametrize(
    "pos, quat",
    [((0.0, 0.0, 3.2), (1.0, 0, 0, 0)), ((0.0, 0.0, 1.5), (np.cos(0.7), np.sin(0.7), 0, 0))],  # 80 deg roll
)
def test_abnormal_states(base, step, pos, quat):
    s = step(place(base, world(), pos=pos, quat=quat), jnp.zeros(3))
    assert float(s.metrics["abnormal"]) == 1.0 and float(s.done) == 1.0
    assert float(s.metrics["r_event"]) == -20.0 and float(s.metrics["collision"]) == 0.0


def test_non_finite_state_is_abnormal_and_observation_stays_finite(base, step):
    s = step(place(base, world()), jnp.array([jnp.nan, 0.0, 0.0]))  # e.g. a diverged policy
    assert float(s.metrics["abnormal"]) == 1.0 and float(s.done) == 1.0
    assert np.all(np.isfinite(s.obs)) and np.isfinite(float(s.reward))


def test_success_at_goal(base, step):
    w = world(goal=(0.3, 0.0, 1.5))
    s = step(place(base, w), jnp.zeros(3))
    assert float(s.metrics["success"]) == 1.0 and float(s.done) == 1.0
    assert float(s.metrics["r_event"]) == 100.0


def test_timeout_truncates(reset):
    env = NavEnv(EnvConfig(num_obstacles=0, max_obstacles=8, max_episode_seconds=0.1))
    s = place(env.reset(jax.random.key(0)), world())
    step = jax.jit(env.step)
    for _i in range(env.config.max_episode_steps):
        assert float(s.done) == 0.0
        s = step(s, jnp.zeros(3))
    assert env.config.max_episode_steps == 5
    assert float(s.metrics["timeout"]) == 1.0 and float(s.info["truncation"]) == 1.0 and float(s.done) == 1.0
    assert float(s.metrics["r_event"]) == 0.0


def test_two_reset_keys_give_different_worlds(reset):
    a, b = reset(jax.random.key(10)), reset(jax.random.key(11))
    assert not np.allclose(a.info["forest"].xy, b.info["forest"].xy)
    assert not np.allclose(a.info["forest"].goal, b.info["forest"].goal)


def test_vec_env_auto_resets_into_a_fresh_world():
    env = VecNavEnv(NavEnv(EnvConfig(num_obstacles=300, max_episode_seconds=0.1)), 3)
    s = jax.jit(env.reset)(jax.random.key(0), 200)
    first = s.info["forest"].xy
    step = jax.jit(env.step)
    for _ in range(5):
        pre_obs = s.obs
        s = step(s, jnp.zeros((3, 3)))
    np.testing.assert_array_equal(s.done, 1.0)
    np.testing.assert_array_equal(s.info["truncation"], 1.0)
    np.testing.assert_array_equal(s.info["steps"], 0)
    np.testing.assert_array_equal(s.info["forest"].active.sum(-1), 200)  # density kept
    assert not np.allclose(s.info["forest"].xy, first)
    assert not np.allclose(s.info["final_obs"], s.obs)
    assert np.abs(np.asarray(s.info["final_obs"]) - np.asarray(pre_obs)).max() < 0.5
    # Two envs never share a world: each reset uses its own key.
    assert not np.allclose(s.info["forest"].xy[0], s.info["forest"].xy[1])


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="max_speed"):
        EnvConfig(max_speed=-1.0)
    with pytest.raises(ConfigError, match="max_speeed"):
        from_dict(EnvConfig, {"max_speeed": 3.0})
    with pytest.raises(ConfigError, match="lidar.rnage"):
        from_dict(EnvConfig, {"lidar": {"rnage": 3.0}})
    with pytest.raises(ConfigError, match="num_obstacles"):
        EnvConfig(num_obstacles=400, max_obstacles=300)
    with pytest.raises(ConfigError, match=r"policy_substeps.*\[1, 100\]"):
        EnvConfig(policy_substeps=0)
    cfg = from_dict(EnvConfig, {"max_speed": 6, "lidar": {"range": 5.0}})
    assert cfg.max_speed == 6.0 and isinstance(cfg.max_speed, float) and cfg.lidar.range == 5.0


def assert_same_leaves(want, got, err_msg: str = "") -> None:
    """Every leaf of two pytrees equal, bit for bit (PRNG keys compared by their data)."""
    unkey = lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(unkey(a)), np.asarray(unkey(b)), err_msg=err_msg)


@pytest.mark.slow  # about 65-90 s of CPU compile; every training test runs the compact reset too
@pytest.mark.parametrize("slots", [1, 2])
def test_compact_reset_equals_full_reset(slots):
    """Resetting only the finished envs (`slots` a pass, more passes when more finished) gives
    the same states as resetting the whole batch."""
    base = NavEnv(EnvConfig(num_obstacles=20, max_obstacles=32, max_episode_seconds=0.2))
    full, some = VecNavEnv(base, 4, reset_slots=4), VecNavEnv(base, 4, reset_slots=slots)
    assert some.reset_slots == slots
    s_full = s_some = jax.jit(full.reset)(jax.random.key(0))
    # Episodes end at different steps per env: envs 0 and 1 crash into the ground early.
    actions = jnp.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    step_full, step_some = jax.jit(full.step), jax.jit(some.step)
    dones, overflows = 0.0, 0
    for _ in range(25):
        s_full, s_some = step_full(s_full, actions), step_some(s_some, actions)
        dones += float(s_full.done.sum())
        # The overflow flag: more finished than one pass of `slots` resets (never for `full`).
        overflow = float(s_some.done.sum()) > slots
        overflows += overflow
        np.testing.assert_array_equal(np.asarray(s_some.info.pop("reset_overflow")), float(overflow))
        np.testing.assert_array_equal(np.asarray(s_full.info.pop("reset_overflow")), 0.0)
        s_full.info["reset_overflow"] = s_some.info["reset_overflow"] = jnp.zeros(4)
        assert_same_leaves(s_full, s_some)
    assert dones >= 8 and overflows >= 1  # one pass and several passes both ran


def test_replacing_counts_refills_the_forest_config():
    import dataclasses

    from jaxnav.sim.forest import ForestConfig

    cfg = dataclasses.replace(EnvConfig(num_obstacles=20, max_obstacles=32), num_obstacles=30)
    assert (cfg.forest.num_obstacles, cfg.forest.max_obstacles) == (30, 32)
    with pytest.raises(ConfigError, match="forest.num_obstacles"):
        EnvConfig(num_obstacles=20, max_obstacles=32, forest=ForestConfig(num_obstacles=10, max_obstacles=32))


def _same_state(a, b):
    for x, y in ((a.obs, b.obs), (a.reward, b.reward), (a.done, b.done), (a.info["cost"], b.info["cost"])):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-6)


def test_candidate_lists_give_the_same_steps():
    """The cull ranking a per-env candidate list (remade batch-wide when due, or per env by
    NavEnv.step) gives the same observations, rewards and costs as ranking every slot."""
    # A short list and cull, so that the margins (about 1 m here) are crossed many times.
    kw = dict(num_obstacles=300, max_obstacles=400, max_episode_seconds=2.0)
    base = EnvConfig(**kw, lidar=lidar.LidarConfig(candidates=0, cull_k=8))
    cand = EnvConfig(**kw, lidar=lidar.LidarConfig(candidates=24, cull_k=8))
    assert cand.candidate_slots == 24 and base.candidate_slots == 0
    n = 32
    vec_base, vec_cand = VecNavEnv(NavEnv(base), n), VecNavEnv(NavEnv(cand), n)
    single = NavEnv(cand)
    s_base, s_cand = jax.jit(vec_base.reset)(jax.random.key(1)), jax.jit(vec_cand.reset)(jax.random.key(1))
    s_single = s_cand
    step_base, step_cand = jax.jit(vec_base.step), jax.jit(vec_cand.step)
    step_single = jax.jit(jax.vmap(single.step))
    rng = np.random.default_rng(0)
    remade, dones, live = 0, 0.0, np.ones(n, bool)
    for t in range(120):
        # Full speed ahead with random sideways commands: the drones cross several margins.
        a = jnp.asarray(np.c_[np.ones(n), rng.uniform(-1, 1, (n, 2))], jnp.float32)
        anchor = np.asarray(s_cand.info["anchor"])
        s_base, s_cand = step_base(s_base, a), step_cand(s_cand, a)
        _same_state(s_base, s_cand)
        kept = np.asarray(s_cand.done) == 0
        moved = bool(np.any(np.asarray(s_cand.info["anchor"])[kept] != anchor[kept]))
        remade += moved
        # The step's flag says whether the batch-wide remake ran: the trainer logs it.
        np.testing.assert_array_equal(np.asarray(s_cand.info["lists_remade"]), float(moved))
        np.testing.assert_array_equal(np.asarray(s_base.info["lists_remade"]), 0.0)  # no lists
        dones += float(s_cand.done.sum())
        if t < 95:  # NavEnv.step alone (no auto-reset): remade per env
            s_single = step_single(s_single, a)
            live &= np.asarray(s_base.done) == 0  # still in its first episode in both
            np.testing.assert_allclose(np.asarray(s_single.obs)[live], np.asarray(s_base.obs)[live], atol=1e-6)
    assert 5 <= remade <= 80, remade  # remade when due, not every step
    assert dones > 0 and live.sum() >= 4  # auto-resets ran too, and some drones flew on alone


def test_candidate_list_config_is_checked():
    with pytest.raises(ConfigError, match=r"LidarConfig.cull_k=32 must be in \[0, candidates=16\]"):
        lidar.LidarConfig(candidates=16, cull_k=32)
    with pytest.raises(ConfigError, match=r"LidarConfig.cull_k=100 must be in \[0, candidates=64\]"):
        lidar.LidarConfig(cull_k=100)  # the default list is 64 long
    assert lidar.LidarConfig(candidates=0, cull_k=100).cull_k == 100
    # Session 58's `skin` is read at its default and refused at any other value, by name.
    assert from_dict(lidar.LidarConfig, {"skin": 1.0, "candidates": 48}).candidates == 48
    with pytest.raises(ConfigError, match=r"skin=0.5: the option was removed"):
        from_dict(lidar.LidarConfig, {"skin": 0.5})
    with pytest.raises(ConfigError, match="candidates"):
        lidar.LidarConfig(candidates=-1)
    # Lists only where they are shorter than the slots, and only with a cull.
    assert EnvConfig(max_obstacles=40, num_obstacles=40).candidate_slots == 0
    assert EnvConfig(max_obstacles=300, num_obstacles=300).candidate_slots == 64
    assert EnvConfig(max_obstacles=300, num_obstacles=300, lidar=lidar.LidarConfig(cull_k=0)).candidate_slots == 0


@pytest.mark.parametrize("n, lidar_range", [(300, 4.0), (300, 12.0), (40, 4.0)])
def test_candidate_list_margin_bounds_where_the_list_scans_like_every_slot(n, lidar_range):
    """Moved less than its margin from where the list was made, the sensor scans the same
    through the list as through every slot; the margin is inf when the list holds every active
    slot. Range 12 m puts every listed obstacle in range, so the second bound, (g_C - g_k) / 2,
    sets the margin."""
    cfg = lidar.LidarConfig(candidates=48, range=lidar_range)
    fc = ForestConfig(num_obstacles=n, max_obstacles=300)
    rng = np.random.default_rng(n + int(lidar_range))
    trees = jax.jit(lambda k: forest.sample(k, fc, n))(jax.random.key(n))

    @jax.jit
    def scans(pos, move, quat):
        idx, margin = lidar.candidate_list(trees, pos, 48, cfg)
        moved = pos.at[:2].add(move)
        via_list = lidar.scan_split(lidar.take_slots(trees, idx), moved, quat, cfg)[0]
        return via_list, lidar.scan_split(trees, moved, quat, cfg)[0], margin

    margins = []
    for _ in range(40):
        pos = jnp.asarray([*rng.uniform(-15, 15, 2), rng.uniform(0.5, 3.0)], jnp.float32)
        q = np.r_[1.0, rng.normal(0, 0.1, 3)]
        quat = jnp.asarray(q / np.linalg.norm(q), jnp.float32)
        margin = float(scans(pos, jnp.zeros(2), quat)[2])
        margins.append(margin)
        step = min(margin, 30.0) * 0.999 * rng.uniform(0.5, 1.0)
        heading = rng.uniform(0, 2 * np.pi)
        via_list, via_all, _ = scans(pos, jnp.asarray([np.cos(heading), np.sin(heading)]) * step, quat)
        np.testing.assert_array_equal(np.asarray(via_list), np.asarray(via_all))
    if n < 48:
        assert np.all(np.isinf(margins))
    else:
        assert np.all(np.isfinite(margins)) and min(margins) > 0.0, margins


def test_put_rows_equals_a_scatter_per_leaf():
    """The auto-reset's packed scatter (narrow leaves packed per dtype, wide ones in place) must
    set exactly the rows a per-leaf `.at[idx].set(mode="drop")` sets, padding indices dropped."""
    from jaxnav.vec_env import _put_rows

    n = 6
    # Narrow float, int and bool leaves (packed), a wide one (in place) and an empty one.
    draw = {
        "a": lambda k, m: jax.random.normal(k, (m,)),
        "b": lambda k, m: jax.random.normal(k, (m, 3, 2)),
        "wide": lambda k, m: jax.random.normal(k, (m, 80)),
        "i": lambda k, m: jax.random.randint(k, (m, 2), 0, 100),
        "flag": lambda k, m: jax.random.bernoulli(k, 0.5, (m, 4)),
        "empty": lambda k, m: jnp.zeros((m, 0)),
    }
    keys = jax.random.split(jax.random.key(0), 2 * len(draw))
    old = {name: f(keys[2 * j], n) for j, (name, f) in enumerate(draw.items())}
    new = {name: f(keys[2 * j + 1], 3) for j, (name, f) in enumerate(draw.items())}
    idx = jnp.array([4, 1, n])  # the last one pads: dropped
    got = jax.jit(_put_rows)(old, new, idx)
    want = jax.tree.map(lambda o, x: o.at[idx].set(x, mode="drop"), old, new)
    for key in old:
        assert got[key].dtype == old[key].dtype and got[key].shape == old[key].shape, key
        np.testing.assert_array_equal(np.asarray(got[key]), np.asarray(want[key]), err_msg=key)
    assert not np.array_equal(np.asarray(got["b"]), np.asarray(old["b"]))  # rows really changed


def test_a_step_reads_only_the_integration_state_a_reset_writes():
    """VecNavEnv's reset writes only MuJoCo's integration state (`_RESET_FIELDS`) and leaves the
    rest of mjx.Data from the finished episode: a step must read none of those fields. With all
    of them NaN, a fresh state steps exactly as it does with make_data's zeros, but for the
    fields the step never writes, which pass through (in real states make_data's zeros)."""
    from jaxnav.vec_env import _RESET_FIELDS

    env = NavEnv(EnvConfig(num_obstacles=20, max_obstacles=32))
    step = jax.jit(env.step)
    fresh = env.reset(jax.random.key(0))
    nan = jax.tree.map(
        lambda x: jnp.full_like(x, jnp.nan) if jnp.issubdtype(x.dtype, jnp.floating) else x, fresh.pipeline_state
    )

    def stale(keep: tuple[str, ...]):
        return fresh.replace(pipeline_state=nan.replace(**{k: getattr(fresh.pipeline_state, k) for k in keep}))

    action = jnp.array([0.3, -0.2, 0.1])
    want, got = step(fresh, action), step(stale(_RESET_FIELDS), action)
    for part in ("obs", "reward", "done", "metrics", "info"):
        assert_same_leaves(getattr(want, part), getattr(got, part), err_msg=part)
    passed_through = []
    for (p, a), b in zip(
        jax.tree_util.tree_flatten_with_path(want.pipeline_state)[0], jax.tree.leaves(got.pipeline_state), strict=True
    ):
        a, b, name = np.asarray(a), np.asarray(b), jax.tree_util.keystr(p)
        if a.size and np.all(np.isnan(b)) and not np.any(a):
            passed_through.append(name)  # never written by the step: NaN in, NaN out
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)
    assert not {".xpos", ".cvel", ".qacc", "._impl.M"} & set(passed_through), passed_through  # recomputed
    assert len(passed_through) <= 12, passed_through
    # A field the step reads, left out, changes the step: the comparison can fail.
    for field in ("qvel", "act", "qfrc_applied"):
        left_out = stale(tuple(k for k in _RESET_FIELDS if k != field))
        assert not np.array_equal(np.asarray(step(left_out, action).obs), np.asarray(want.obs)), field
