"""Shared helpers: hand-built worlds and states for env tests; code run on 2 CPU devices."""

import os
import subprocess
import sys

import jax.numpy as jnp

from jaxnav.sim import forest


def world(xy=(), radius=(), height=(), start=(0.0, 0.0, 1.5), goal=(10.0, 0.0, 1.5), slots=8):
    """A Forest with the given cylinders in the first slots and the rest inactive."""
    n = len(xy)
    pad = slots - n
    return forest.Forest(
        xy=jnp.asarray([*xy, *[(100.0, 100.0)] * pad], jnp.float32).reshape(slots, 2),
        radius=jnp.asarray([*radius, *[0.5] * pad], jnp.float32),
        height=jnp.asarray([*height, *[1.0] * pad], jnp.float32),
        active=jnp.arange(slots) < n,
        start=jnp.asarray(start, jnp.float32),
        goal=jnp.asarray(goal, jnp.float32),
    )


def place(state, w, pos=None, quat=(1.0, 0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)):
    """Put the drone at `pos` (default: the world's start) with `quat`, `vel` in world `w`."""
    pos = w.start if pos is None else jnp.asarray(pos, jnp.float32)
    d = state.pipeline_state
    d = d.replace(
        qpos=jnp.concatenate([pos, jnp.asarray(quat, jnp.float32)]),
        qvel=jnp.concatenate([jnp.asarray(vel, jnp.float32), jnp.zeros(3)]),
    )
    info = {**state.info, "forest": w, "prev_vel": jnp.asarray(vel, jnp.float32), "yaw_cmd": jnp.zeros(())}
    return state.replace(pipeline_state=d, info=info)


def run_on_two_cpu_devices(code: str, *args: str) -> subprocess.CompletedProcess:
    """`python -c code *args` in the repository root with 2 forced CPU devices (jax reads the
    device count once, at start-up, so it takes a process of its own)."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return subprocess.run(
        [sys.executable, "-c", code, *args], env=env, cwd=root, capture_output=True, text=True, timeout=900
    )
