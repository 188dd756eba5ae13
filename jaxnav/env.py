"""NavEnv: fly from start to goal through a cylinder forest on a sparse LiDAR (brax Env API).

One policy step: map the action to a velocity command, run `policy_substeps` physics steps of
Lee control + `mjx.step`, cast the LiDAR, then score the step. The stages read in that order
in `NavEnv.step`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
from brax.envs.base import Env, State
from mujoco import mjx

from jaxnav.configlib import ConfigError, param, validate
from jaxnav.sim import controller, forest, lidar, quadrotor
from jaxnav.sim.math import quat_to_mat, yaw_of, yaw_quat

PROPRIO_SIZE = 13


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Task, reward and cost settings (spec: 'Observation, action, reward, cost')."""

    num_obstacles: int = param(300, lo=0, hi=4096, doc="active cylinders (a curriculum may change it as data)")
    max_obstacles: int = param(300, lo=1, hi=4096, doc="cylinder slots: the static shape")
    max_speed: float = param(4.0, lo=0.0, hi=20.0, lo_open=True, unit="m/s", doc="horizontal command bound v_max")
    max_vertical_speed: float = param(1.0, lo=0.0, hi=10.0, lo_open=True, unit="m/s")
    policy_substeps: int = param(4, lo=1, hi=100, doc="physics steps per policy step")
    max_episode_seconds: float = param(30.0, lo=0.0, lo_open=True, unit="s")
    goal_radius: float = param(0.5, lo=0.0, lo_open=True, unit="m")
    height_band: tuple[float, float] = param((1.0, 2.0), lo=0.0, unit="m", doc="[z_min, z_max] of r_height")
    ground_altitude: float = param(0.2, lo=0.0, unit="m", doc="below: ground collision")
    max_altitude: float = param(3.0, lo=0.0, lo_open=True, unit="m", doc="above: abnormal")
    max_tilt_deg: float = param(70.0, lo=1.0, hi=180.0, unit="deg", doc="above: abnormal")
    # Reward r = w_vel r_vel + w_safety r_safety + l_h r_height + l_s r_smooth + r_event.
    # Summed over a trip, r_vel is the distance flown toward the goal over dt (1,000 for 20 m at
    # 50 Hz). Weighted 0.25 it is 250: it still leads the policy to the goal, while the +100 /
    # -50 events and the cost constraint stay on its scale. Scale it with dt if you change it.
    vel_weight: float = param(0.25, lo=0.0)
    safety_weight: float = param(1.0, lo=0.0)
    # lambda_h: 1. Above 2 m the -30 deg beams no longer reach the ground, so the policy cannot
    # see its altitude: the seed-1 model cruised at ~2.5 m (fewer cylinders reach that high) and
    # drifted past 3 m ("abnormal") in ~9% of episodes at 300 obstacles (the shipped model:
    # 3.4%). lambda_h = 5 removed those endings but they became timeouts and success at 300
    # fell (0.81 -> 0.76, with other changes; results/paper/README.md), so 1 stays the default.
    height_weight: float = param(1.0, lo=0.0, doc="lambda_h")
    smooth_weight: float = param(1.0, lo=0.0, doc="lambda_s")
    safety_eps: float = param(0.1, lo=0.0, lo_open=True, unit="m", doc="clip floor inside log")
    success_reward: float = param(100.0, lo=0.0)
    collision_penalty: float = param(50.0, lo=0.0)
    abnormal_penalty: float = param(20.0, lo=0.0)
    # Cost C = I_collision + w * clamp(d_safe - d_min, 0) / d_safe.
    safe_distance: float = param(1.0, lo=0.0, lo_open=True, unit="m", doc="d_safe")
    cost_margin_weight: float = param(0.5, lo=0.0, doc="w")
    # An extension (0: the paper's cost): + w_ttc * max over beams of clamp(1 - ttc / t_h, 0, 1),
    # ttc the time to close the gap (return distance - collision radius) to a beam's return at
    # the current closing speed along that beam. The proximity margin fires at d_safe whatever
    # the speed (0.2 s before contact at 4 m/s, less than it takes to brake); this one fires
    # t_h ahead at any speed and not at all when hovering beside a trunk.
    cost_ttc_weight: float = param(0.0, lo=0.0, doc="w_ttc")
    ttc_horizon: float = param(1.0, lo=0.0, lo_open=True, unit="s", doc="t_h")
    forest: forest.ForestConfig = dataclasses.field(default_factory=forest.ForestConfig)
    lidar: lidar.LidarConfig = dataclasses.field(default_factory=lidar.LidarConfig)
    quadrotor: quadrotor.QuadrotorConfig = dataclasses.field(default_factory=quadrotor.QuadrotorConfig)
    controller: controller.ControllerConfig = dataclasses.field(default_factory=controller.ControllerConfig)

    def __post_init__(self) -> None:
        validate(self)
        if self.num_obstacles > self.max_obstacles:
            raise ConfigError(
                f"EnvConfig.num_obstacles={self.num_obstacles} exceeds max_obstacles={self.max_obstacles}: "
                "must be in [0, max_obstacles]"
            )
        lo, hi = self.height_band
        if not lo < hi:
            raise ConfigError(f"EnvConfig.height_band={self.height_band}: needs z_min < z_max")
        default = forest.ForestConfig()
        f = self.forest
        # A forest config that an EnvConfig already filled in (e.g. via dataclasses.replace) is
        # refilled; one set by hand must not contradict the top-level counts.
        if not getattr(f, "_filled_by_env", False) and (f.num_obstacles, f.max_obstacles) not in (
            (default.num_obstacles, default.max_obstacles),
            (self.num_obstacles, self.max_obstacles),
        ):
            raise ConfigError(
                "EnvConfig.forest.num_obstacles / max_obstacles are set by EnvConfig.num_obstacles / "
                "max_obstacles: set those instead"
            )
        fc = dataclasses.replace(f, num_obstacles=self.num_obstacles, max_obstacles=self.max_obstacles)
        object.__setattr__(fc, "_filled_by_env", True)
        object.__setattr__(self, "forest", fc)

    @property
    def dt(self) -> float:
        """Policy period (s)."""
        return self.policy_substeps * self.quadrotor.timestep

    @property
    def candidate_slots(self) -> int:
        """Length of the per-env candidate list of the LiDAR cull; 0 when it ranks every slot
        (`lidar.candidates` 0 or not fewer than the slots, or no cull: `lidar.cull_k` 0)."""
        c = self.lidar.candidates
        return c if 0 < c < self.max_obstacles and self.lidar.cull_k else 0

    @property
    def max_episode_steps(self) -> int:
        return int(round(self.max_episode_seconds / self.dt))

    @property
    def observation_size(self) -> int:
        return PROPRIO_SIZE + self.lidar.num_beams


def split_obs(obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """[..., 157] -> (proprio [..., 13], lidar proximities [..., 1, 36, 4]).

    Only the default 36 x 4 LiDAR layout is split here; other layouts use `split_obs_for`.
    """
    return split_obs_for(obs, 36, 4)


def split_obs_for(obs: jax.Array, num_azimuth: int, num_elevation: int) -> tuple[jax.Array, jax.Array]:
    """Split an observation for a LiDAR of `num_azimuth` x `num_elevation` beams."""
    proprio = obs[..., :PROPRIO_SIZE]
    scan = obs[..., PROPRIO_SIZE:].reshape(*obs.shape[:-1], 1, num_azimuth, num_elevation)
    return proprio, scan


class NavEnv(Env):
    """Quadrotor forest navigation. `state.pipeline_state` is the `mjx.Data` of the drone.

    Actions are normalised body velocity commands in [-1, 1]^3 (x, y scaled by `max_speed`,
    z by `max_vertical_speed`), taken in the heading frame (body yaw, gravity-aligned) so a
    tilted body does not turn a forward command into a climb or a dive.
    """

    def __init__(self, config: EnvConfig | None = None):
        self.config = config or EnvConfig()
        cfg = self.config
        self._mj_model = quadrotor.make_model(cfg.quadrotor)
        self._model = mjx.put_model(self._mj_model, impl="jax")
        self._data0 = mjx.make_data(self._model, impl="jax")
        self._ctrl = controller.make_params(cfg.quadrotor, cfg.controller)
        self._hover = cfg.quadrotor.mass * quadrotor.GRAVITY / 4.0
        self._cmd_scale = jnp.array([cfg.max_speed, cfg.max_speed, cfg.max_vertical_speed])

    # -- brax Env interface -------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return self.config.observation_size

    @property
    def action_size(self) -> int:
        return 3

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.config.dt

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self._mj_model

    def reset(self, rng: jax.Array, num_obstacles: jax.Array | int | None = None) -> State:
        """A fresh forest, start, goal and heading; the drone hovers at the start."""
        cfg = self.config
        n = cfg.num_obstacles if num_obstacles is None else num_obstacles
        k_forest, k_yaw, k_next = jax.random.split(rng, 3)
        world = forest.sample(k_forest, cfg.forest, n)
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        hover = jnp.full((4,), self._hover)
        data = self._data0.replace(
            qpos=jnp.concatenate([world.start, yaw_quat(yaw)]),
            qvel=jnp.zeros(6),
            act=hover,
            ctrl=hover,
        )
        info = {"forest": world}
        if cfg.candidate_slots:
            info |= self._candidate_list(world, data.qpos[:3])
        distances, obstacles = self._scan(self._near(info), data)
        info |= {
            "yaw_cmd": yaw,
            "prev_vel": jnp.zeros(3),
            "steps": jnp.zeros((), jnp.int32),
            "truncation": jnp.zeros(()),
            "cost": self._cost(obstacles, jnp.zeros(())),
            "num_obstacles": jnp.asarray(n, jnp.int32),
            "rng": k_next,
        }
        zero = jnp.zeros(())
        metrics = {k: zero for k in METRIC_KEYS}
        return State(data, self._observe(world, data, distances), zero, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        """Command, simulate `policy_substeps` physics steps, sense, score."""
        return self._step(state, action, remake_candidates=True)

    def _step(self, state: State, action: jax.Array, remake_candidates: bool) -> State:
        """`step`; with `remake_candidates` False the caller keeps the cull's candidate list
        fresh (VecNavEnv does it batch-wide, so that the per-slot ranking is not paid every step)."""
        cfg = self.config
        info = state.info
        world = info["forest"]
        old = state.pipeline_state
        vel_cmd = self._velocity_command(old, action)
        data = self._simulate(old, vel_cmd, info["yaw_cmd"])
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        # A diverged state is replaced by the last finite one and ends the episode (abnormal).
        data = data.replace(
            qpos=jnp.where(finite, data.qpos, old.qpos),
            qvel=jnp.where(finite, data.qvel, old.qvel),
            act=jnp.where(finite, data.act, old.act),
        )
        if cfg.candidate_slots and remake_candidates:
            # Ranked only when stale (under a vmap the cond becomes a select of both branches).
            stale = jnp.linalg.norm(data.qpos[:2] - info["anchor"]) >= info["margin"]
            lists = jax.lax.cond(stale, lambda: self._candidate_list(world, data.qpos[:3]), lambda: self._list_of(info))
            info = {**info, **lists}
        near = self._near(info)  # the slots the LiDAR cull and the collision check rank
        distances, obstacles = self._scan(near, data)
        pos, quat, vel = data.qpos[:3], data.qpos[3:7], data.qvel[:3]

        # Events, most severe first: a collision wins over an abnormal state over success.
        half = cfg.forest.arena_half_size - cfg.quadrotor.collision_radius
        low = pos[2] < cfg.ground_altitude
        out = jnp.max(jnp.abs(pos[:2])) > half
        # Within its margin the list holds every obstacle in range or among the cull_k nearest,
        # so the nearest one too.
        collision = (forest.clearance_to_obstacles(near, pos) < cfg.quadrotor.collision_radius) | low | out
        upright = quat_to_mat(quat)[2, 2]
        high = pos[2] > cfg.max_altitude
        abnormal = ~collision & (high | (upright < jnp.cos(jnp.deg2rad(cfg.max_tilt_deg))) | ~finite)
        success = ~collision & ~abnormal & (jnp.linalg.norm(world.goal - pos) < cfg.goal_radius)
        terminated = collision | abnormal | success
        steps = info["steps"] + 1
        timeout = ~terminated & (steps >= cfg.max_episode_steps)

        terms = self._reward_terms(world, pos, vel, info["prev_vel"], obstacles)
        terms["r_event"] = (
            cfg.success_reward * success - cfg.collision_penalty * collision - cfg.abnormal_penalty * abnormal
        ).astype(jnp.float32)
        reward = (
            cfg.vel_weight * terms["r_vel"]
            + cfg.safety_weight * terms["r_safety"]
            + cfg.height_weight * terms["r_height"]
            + cfg.smooth_weight * terms["r_smooth"]
            + terms["r_event"]
        )
        cost = self._cost(obstacles, collision.astype(jnp.float32))
        if cfg.cost_ttc_weight:
            cost = cost + cfg.cost_ttc_weight * self.ttc_margin(obstacles, quat, vel)
        flags = {"success": success, "collision": collision, "abnormal": abnormal, "timeout": timeout}
        # The same endings by cause: a partition of collision (ground first, then the boundary,
        # else a cylinder) and of abnormal (too high, else tilted or non-finite).
        flags |= {
            "collision_ground": low,
            "collision_boundary": out & ~low,
            "collision_obstacle": collision & ~low & ~out,
            "abnormal_altitude": abnormal & high,
            "abnormal_tilt": abnormal & ~high,
        }
        metrics = {**{k: v.astype(jnp.float32) for k, v in flags.items()}, **terms, "cost": cost}
        info = {
            **info,
            "prev_vel": vel,
            "steps": steps,
            "truncation": timeout.astype(jnp.float32),
            "cost": cost,
        }
        done = (terminated | timeout).astype(jnp.float32)
        obs = self._observe(world, data, distances)
        return state.replace(pipeline_state=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    # -- stages ---------------------------------------------------------------------------
    def _velocity_command(self, data: mjx.Data, action: jax.Array) -> jax.Array:
        """Normalised heading-frame action [3] -> world velocity command (m/s) [3]."""
        v = jnp.clip(action, -1.0, 1.0) * self._cmd_scale
        yaw = yaw_of(data.qpos[3:7])
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        return jnp.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])

    def _simulate(self, data: mjx.Data, vel_cmd: jax.Array, yaw_cmd: jax.Array) -> mjx.Data:
        def substep(d: mjx.Data, _) -> tuple[mjx.Data, None]:
            thrusts = controller.rotor_thrusts(d.qpos[3:7], d.qvel[:3], d.qvel[3:], vel_cmd, yaw_cmd, self._ctrl)
            return mjx.step(self._model, d.replace(ctrl=thrusts)), None

        # Unrolled, so that the policy step runs no inner loop on the GPU and XLA may fuse across
        # substeps. Shipped with the sparse mass matrix and the packed reset scatter: together
        # 1.32x the env and 1.085x training on one H200, for about 14 s more compile (RESULTS.md,
        # session 73; on the CPU the unroll is most of that compile). Rolled again, the env ran
        # 0.854x and training 0.977x on one H100, for 6.7 s less env compile (session 75).
        return jax.lax.scan(substep, data, None, length=self.config.policy_substeps, unroll=True)[0]

    def _scan(self, world: forest.Forest, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """(sensor reading incl. the ground, obstacle-only distances) [36, 4] each."""
        obstacles, ground = lidar.scan_split(world, data.qpos[:3], data.qpos[3:7], self.config.lidar)
        return jnp.minimum(obstacles, ground), obstacles

    def _near(self, info: dict) -> forest.Forest:
        """The episode's forest, restricted to the cull's candidates when they are on."""
        if self.config.candidate_slots:
            return lidar.take_slots(info["forest"], info["candidates"])
        return info["forest"]

    def _candidate_list(self, world: forest.Forest, pos: jax.Array) -> dict[str, jax.Array]:
        """The cull's candidates: the `candidate_slots` nearest slots to `pos`, where they were
        ranked, and how far the drone may fly from there before they must be remade."""
        idx, margin = lidar.candidate_list(world, pos, self.config.candidate_slots, self.config.lidar)
        return {"candidates": idx, "anchor": pos[:2], "margin": margin}

    @staticmethod
    def _list_of(info: dict) -> dict[str, jax.Array]:
        """The candidate-list entries of `info` (the keys `_candidate_list` makes)."""
        return {k: info[k] for k in ("candidates", "anchor", "margin")}

    def _observe(self, world: forest.Forest, data: mjx.Data, distances: jax.Array) -> jax.Array:
        pos, quat = data.qpos[:3], data.qpos[3:7]
        rot = quat_to_mat(quat)
        to_goal = world.goal - pos
        goal_dir = rot.T @ (to_goal / jnp.maximum(jnp.linalg.norm(to_goal), 1e-6))
        proprio = jnp.concatenate([goal_dir, quat, rot.T @ data.qvel[:3], data.qvel[3:]])
        return jnp.concatenate([proprio, lidar.proximity(distances, self.config.lidar).reshape(-1)])

    def _reward_terms(self, world, pos, vel, prev_vel, obstacles) -> dict[str, jax.Array]:
        cfg = self.config
        to_goal = world.goal - pos
        goal_dir = to_goal / jnp.maximum(jnp.linalg.norm(to_goal), 1e-6)
        z_min, z_max = cfg.height_band
        z = pos[2]
        height = jnp.where(z > z_max, -((z - z_max) ** 2), jnp.where(z < z_min, -((z - z_min) ** 2), 0.0))
        return {
            "r_vel": jnp.clip(jnp.dot(vel, goal_dir), -cfg.max_speed, cfg.max_speed),
            # The paper's mean log(clip(d, eps, R)) shifted by -log R: 0 in open space. Unshifted,
            # it pays log R (1.39) per step for merely staying alive, which outweighs the goal
            # bonus and makes circling until the time limit better than arriving.
            "r_safety": jnp.mean(jnp.log(jnp.clip(obstacles, cfg.safety_eps, cfg.lidar.range) / cfg.lidar.range)),
            "r_height": height,
            "r_smooth": -jnp.sum((vel - prev_vel) ** 2),
        }

    def ttc_margin(self, obstacles: jax.Array, quat: jax.Array, vel: jax.Array) -> jax.Array:
        """max over beams of clamp(1 - ttc / t_h, 0, 1); obstacles [36, 4] (m), vel world (m/s)."""
        cfg = self.config
        dirs = lidar.world_directions(quat, cfg.lidar)  # [36, 4, 3]
        closing = dirs @ vel  # speed toward each beam's return
        gap = jnp.maximum(obstacles - cfg.quadrotor.collision_radius, 0.0)
        reach = cfg.ttc_horizon * closing  # the gap closed within t_h
        v = jnp.where((obstacles < cfg.lidar.range) & (closing > 0), 1.0 - gap / jnp.maximum(reach, 1e-6), 0.0)
        return jnp.max(jnp.clip(v, 0.0, 1.0))

    def _cost(self, obstacles: jax.Array, collision: jax.Array) -> jax.Array:
        cfg = self.config
        margin = jnp.maximum(cfg.safe_distance - jnp.min(obstacles), 0.0) / cfg.safe_distance
        return collision + cfg.cost_margin_weight * margin


CAUSE_FIELDS = ("collision_ground", "collision_boundary", "collision_obstacle", "abnormal_altitude", "abnormal_tilt")
METRIC_KEYS = (
    "success",
    "collision",
    "abnormal",
    "timeout",
    *CAUSE_FIELDS,
    "r_vel",
    "r_safety",
    "r_height",
    "r_smooth",
    "r_event",
    "cost",
)
