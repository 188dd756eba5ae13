"""The fused Pallas encoder (agents/fused_encoder.py) computes the XLA encoder's function.

On a CPU the kernel runs in Pallas's interpreter: the same kernel body, so its indexing (folded
patches, circular azimuth, per-elevation blocks, the dsc4 stream) is what these tests check.
The Triton lowering itself runs only on a GPU (benchmarks/rollout_forward.py checks it there).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.agents import networks as nw
from jaxnav.agents.fused_encoder import encoder_embedding
from jaxnav.configlib import ConfigError


def _params(cfg, seed=0):
    """Initial parameters with every bias and the kernels perturbed: zero biases would hide a
    bias added at the wrong index."""
    params = nw.make_network(cfg)[1](jax.random.key(seed))
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(seed + 1), len(leaves))
    noisy = [x + 0.2 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    return jax.tree.unflatten(tree, noisy)


def _xla_embedding(cfg, params, scan):
    _, st = nw.LidarEncoder(cfg).apply({"params": params}, scan, capture_intermediates=True, mutable=["intermediates"])
    return st["intermediates"]["embed"]["__call__"][0].astype(jnp.float32)


@pytest.mark.parametrize("impl", ["hybrid", "folded"])
def test_fused_embedding_equals_the_xla_encoder_in_float32(impl):
    cfg = nw.NetworkConfig(conv_impl=impl)
    params = _params(cfg)["encoder"]
    # 37 samples: not a whole number of 16-sample tiles, so the padding path runs too. The
    # scans are random, so no azimuth row (wrapped or not) can stand in for another.
    scan = jax.random.uniform(jax.random.key(2), (37, 36, 4))
    ref = np.asarray(_xla_embedding(cfg, params, scan))
    got = np.asarray(encoder_embedding(params, scan, cfg))
    assert got.shape == (37, cfg.embed_dim)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=2e-5 * np.abs(ref).max())


def test_fused_embedding_sees_each_azimuth_row_where_the_xla_encoder_does():
    """A change in one azimuth row (the first: its neighbours wrap around) moves the fused
    embedding exactly as it moves XLA's."""
    cfg = nw.NetworkConfig(conv_impl="hybrid")
    params = _params(cfg, seed=3)["encoder"]
    scan = jax.random.uniform(jax.random.key(4), (16, 36, 4))
    bumped = scan.at[:, 0, 1].add(0.5)
    d_ref = _xla_embedding(cfg, params, bumped) - _xla_embedding(cfg, params, scan)
    d_got = encoder_embedding(params, bumped, cfg) - encoder_embedding(params, scan, cfg)
    assert float(jnp.abs(d_ref).max()) > 1e-2
    np.testing.assert_allclose(np.asarray(d_got), np.asarray(d_ref), atol=1e-4)


def test_fused_bfloat16_is_as_close_to_float32_as_xla_bfloat16():
    """In bfloat16 the kernel rounds once per layer (float32 accumulation and activations), XLA
    once per op: the kernel must be no further from the float32 function than XLA's lowering."""
    c16 = nw.NetworkConfig(conv_impl="hybrid", compute_dtype="bfloat16")
    c32 = nw.NetworkConfig(conv_impl="hybrid")
    params = _params(c32, seed=5)["encoder"]
    scan = jax.random.uniform(jax.random.key(6), (64, 36, 4))
    exact = _xla_embedding(c32, params, scan)
    rms = lambda a: float(jnp.sqrt(jnp.mean(jnp.square(a))))  # noqa: E731
    err_fused = rms(encoder_embedding(params, scan, c16) - exact)
    err_xla = rms(_xla_embedding(c16, params, scan) - exact)
    assert err_fused <= 1.2 * err_xla, (err_fused, err_xla)
    assert err_fused < 0.02 * rms(exact)


def test_the_fused_actor_critic_gives_the_same_policy_and_values():
    cfg = nw.NetworkConfig(conv_channels=(8, 16, 32, 32), embed_dim=32, trunk=(64,))
    net, _ = nw.make_network(cfg)
    params = _params(cfg, seed=7)
    obs = jax.random.uniform(jax.random.key(8), (24, 157))
    u = jax.random.uniform(jax.random.key(9), (24, 3), minval=0.05, maxval=0.95)
    d_ref, v_ref, c_ref = net.apply({"params": params}, obs)
    d_got, v_got, c_got = net.clone(fused_encoder=True).apply({"params": params}, obs)
    np.testing.assert_allclose(np.asarray(d_got.log_prob(u)), np.asarray(d_ref.log_prob(u)), atol=1e-4)
    np.testing.assert_allclose(np.asarray(v_got), np.asarray(v_ref), atol=1e-4)
    np.testing.assert_allclose(np.asarray(c_got), np.asarray(c_ref), atol=1e-4)


def test_rollout_with_the_fused_encoder_acts_as_the_xla_one():
    """`network.rollout_encoder=pallas` changes the rollout's kernels, not its steps: the same
    actions, log-densities and values as the XLA rollout from the same state and key."""
    from jaxnav import config as C
    from jaxnav.train import build_program

    tiny = ["ppo.num_envs=8", "ppo.unroll_length=6"]
    cfgs = [C.load("configs/smoke.yaml", [*tiny, f"network.rollout_encoder={r}"]) for r in ("xla", "pallas")]
    progs = [build_program(cfg) for cfg in cfgs]
    state = jax.jit(progs[0].init)(jax.random.key(10))
    trajs = [jax.jit(p.rollout)(state.params, state.env_state, state.episode, jax.random.key(11))[3] for p in progs]
    for field in ("u", "log_prob", "value", "cost_value", "next_value", "reward"):
        a, b = (np.asarray(getattr(t, field)) for t in trajs)
        np.testing.assert_allclose(b, a, atol=2e-4, err_msg=field)


@pytest.mark.parametrize(
    "overrides",
    [{"dsc": False}, {"encoder": "mlp"}, {"conv_channels": (16, 48, 128, 128)}, {"embed_dim": 100}],
)
def test_rollout_encoder_pallas_refuses_networks_the_kernel_does_not_compute(overrides):
    with pytest.raises(ConfigError, match="rollout_encoder='pallas'"):
        nw.NetworkConfig(rollout_encoder="pallas", **overrides)
    nw.NetworkConfig(**overrides)  # the same network with XLA's rollout is fine
