import functools
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import run_on_two_cpu_devices

from jaxnav.agents.networks import NetworkConfig, count_params, make_network
from jaxnav.agents.safe_ppo import PPOConfig, compute_gae, dual_update, minibatch_grads, ppo_loss
from jaxnav.configlib import ConfigError

# For tests of the training program's plumbing, not of the network: the small mlp encoder
# compiles faster on CPU than the convs.
SMALL_NET = ["network.encoder=mlp", "network.mlp_hidden=32"]


def gae_loop(r, v, nv, term, done, gamma, lam):
    T, B = r.shape
    adv = np.zeros((T, B))
    for b in range(B):
        running = 0.0
        for t in reversed(range(T)):
            delta = r[t, b] + gamma * (1 - term[t, b]) * nv[t, b] - v[t, b]
            running = delta + gamma * lam * (1 - done[t, b]) * running
            adv[t, b] = running
    return adv


def test_gae_matches_python_loop_with_truncation_and_termination():
    rng = np.random.default_rng(0)
    T, B = 12, 5
    r, v, nv = rng.normal(size=(3, T, B))
    term = (rng.random((T, B)) < 0.15).astype(np.float32)
    trunc = ((rng.random((T, B)) < 0.15) & (term == 0)).astype(np.float32)
    done = np.maximum(term, trunc)
    adv, target = compute_gae(*(jnp.asarray(x, jnp.float32) for x in (r, v, nv, term, done)), 0.97, 0.9)
    expected = gae_loop(r, v, nv, term, done, 0.97, 0.9)
    np.testing.assert_allclose(adv, expected, atol=1e-5)
    np.testing.assert_allclose(target, expected + v, atol=1e-5)


def test_gae_truncation_bootstraps_and_termination_does_not():
    one = lambda x: jnp.asarray([[x]], jnp.float32)  # noqa: E731
    # Single step, reward 1, V(s') = 10: truncated -> 1 + 0.9 * 10 - 0; terminated -> 1.
    adv, _ = compute_gae(one(1.0), one(0.0), one(10.0), one(0.0), one(1.0), 0.9, 0.95)
    assert float(adv[0, 0]) == pytest.approx(10.0)
    adv, _ = compute_gae(one(1.0), one(0.0), one(10.0), one(1.0), one(1.0), 0.9, 0.95)
    assert float(adv[0, 0]) == pytest.approx(1.0)


def test_lambda_rises_above_limit_and_falls_to_zero_below():
    cfg = PPOConfig(lambda_lr=0.5, cost_limit=0.1)
    lam = jnp.zeros(())
    for _ in range(3):
        lam = dual_update(lam, jnp.asarray(0.3), cfg)
    assert float(lam) == pytest.approx(0.3)
    for _ in range(10):
        lam = dual_update(lam, jnp.asarray(0.0), cfg)
    assert float(lam) == 0.0


class FixedPolicy:
    """A stand-in network whose outputs are given: exercises the loss arithmetic alone."""

    def __init__(self, alpha, beta, value, cost_value):
        from jaxnav.agents.distributions import Beta

        self.out = (Beta(alpha, beta), value, cost_value)

    def apply(self, params, obs):
        return self.out


def test_clipped_loss_on_a_hand_computed_batch():
    from scipy import stats

    alpha, beta = jnp.full((2, 1), 2.0), jnp.full((2, 1), 2.0)
    u = jnp.array([[0.5], [0.2]])
    logp_new = np.log(stats.beta(2, 2).pdf([0.5, 0.2]))
    # Old log-probs chosen so the ratios are 1.5 (clipped to 1.2 for a positive advantage)
    # and 0.5 (clipped to 0.8; min picks the unclipped 0.5 * -1 ... see below).
    logp_old = logp_new - np.log([1.5, 0.5])
    batch = dict(
        obs=jnp.zeros((2, 157)),
        u=u,
        log_prob=jnp.asarray(logp_old, jnp.float32),
        adv=jnp.array([1.0, -1.0]),
        cost_adv=jnp.array([0.0, 2.0]),
        target=jnp.array([1.0, 0.0]),
        cost_target=jnp.array([0.0, 1.0]),
    )
    net = FixedPolicy(alpha, beta, jnp.array([0.0, 0.0]), jnp.array([0.0, 0.0]))
    cfg = PPOConfig(normalize_advantage=False, clip_eps=0.2, value_coef=0.5, cost_value_coef=0.25, entropy_coef=0.0)
    lam = 0.5
    loss, aux = ppo_loss(None, net, batch, jnp.asarray(lam), cfg)
    # A = (A_R - lam A_C) / (1 + lam) = [1/1.5, (-1 - 1)/1.5]
    a = np.array([1.0, -2.0]) / 1.5
    ratio = np.array([1.5, 0.5])
    surrogate = np.minimum(ratio * a, np.clip(ratio, 0.8, 1.2) * a)
    expected_pg = -surrogate.mean()
    assert float(aux["policy_loss"]) == pytest.approx(expected_pg, rel=1e-5)
    assert float(aux["value_loss"]) == pytest.approx(0.5 * np.mean([1.0, 0.0]))
    assert float(aux["cost_value_loss"]) == pytest.approx(0.5 * np.mean([0.0, 1.0]))
    assert float(loss) == pytest.approx(expected_pg + 0.5 * 0.25 + 0.25 * 0.25, rel=1e-5)
    # Plain PPO: the cost advantage and critic drop out.
    plain, aux = ppo_loss(
        None, net, batch, jnp.asarray(lam), PPOConfig(normalize_advantage=False, safe=False, entropy_coef=0.0)
    )
    ratio_a = np.minimum(ratio * np.array([1.0, -1.0]), np.clip(ratio, 0.8, 1.2) * np.array([1.0, -1.0]))
    assert float(aux["policy_loss"]) == pytest.approx(-ratio_a.mean(), rel=1e-5)
    assert float(plain) == pytest.approx(-ratio_a.mean() + 0.5 * 0.25, rel=1e-5)


def test_chunked_minibatch_gradient_is_the_whole_minibatch_gradient():
    """`grad_chunks` takes the mean of equal chunks' gradients, with the advantages standardised
    over the whole minibatch: the same gradient and aux as one pass (the paper network, f32)."""
    net, init = make_network(NetworkConfig())
    params = init(jax.random.key(0))
    n = 64
    ks = jax.random.split(jax.random.key(1), 7)
    batch = dict(
        obs=jax.random.uniform(ks[0], (n, 157)),
        u=jax.random.uniform(ks[1], (n, 3), minval=0.05, maxval=0.95),
        log_prob=jax.random.normal(ks[2], (n,)),
        # Chunks with unlike advantage statistics, so that per-chunk standardisation would show.
        adv=jax.random.normal(ks[3], (n,)) * jnp.repeat(jnp.array([0.2, 1.0, 3.0, 0.5]), n // 4) + 1.0,
        cost_adv=jax.random.normal(ks[4], (n,)) + jnp.repeat(jnp.arange(4.0), n // 4),
        target=jax.random.normal(ks[5], (n,)),
        cost_target=jax.random.uniform(ks[6], (n,)),
    )
    lam = jnp.asarray(0.3)
    cfg1 = PPOConfig(num_envs=8, unroll_length=8, num_minibatches=1)
    cfg4 = PPOConfig(num_envs=8, unroll_length=8, num_minibatches=1, grad_chunks=4)
    g1, aux1 = jax.jit(lambda p, b: minibatch_grads(p, net, b, lam, cfg1))(params, batch)
    g4, aux4 = jax.jit(lambda p, b: minibatch_grads(p, net, b, lam, cfg4))(params, batch)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g4), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6 * float(jnp.abs(a).max()) + 1e-9)
    for key in aux1:
        assert float(aux4[key]) == pytest.approx(float(aux1[key]), rel=1e-5, abs=1e-7), key
    # Standardising per chunk instead would change the gradient: the check above can fail.
    chunks = jax.tree.map(lambda x: x.reshape(4, n // 4, *x.shape[1:]), batch)
    naive = jax.jit(jax.vmap(lambda c: minibatch_grads(params, net, c, lam, cfg1)[0]))(chunks)
    leaves = zip(jax.tree.leaves(g1), jax.tree.leaves(naive), strict=True)
    diff = max(float(jnp.abs(a - b.mean(0)).max() / jnp.abs(a).max()) for a, b in leaves)
    assert diff > 1e-2
    with pytest.raises(ConfigError, match=r"grad_chunks=3 must divide the minibatch size .* = 64"):
        PPOConfig(num_envs=8, unroll_length=8, num_minibatches=1, grad_chunks=3)


def test_network_matches_paper_size_and_ablation_is_larger():
    _, init = make_network(NetworkConfig())
    n = count_params(init(jax.random.key(0)))
    assert abs(n - 143_208) / 143_208 < 0.05
    _, init_std = make_network(NetworkConfig(dsc=False))
    assert count_params(init_std(jax.random.key(0))) > 2 * n


def test_mlp_encoder_is_the_same_size_and_reads_the_whole_scan():
    """The brax-comparison network: within 1% of the conv network, every beam reaches the output."""
    net, init = make_network(NetworkConfig(encoder="mlp"))
    params = init(jax.random.key(0))
    assert abs(count_params(params) - 143_176) / 143_176 < 0.01
    assert "hidden" in params["encoder"] and "conv1" not in params["encoder"]
    obs = jax.random.uniform(jax.random.key(1), (157,))
    grad = jax.grad(lambda o: net.apply({"params": params}, o[None])[1].sum())(obs)
    assert np.all(np.abs(np.asarray(grad[13:])) > 0)


def test_brax_conv_networks_compute_jaxnav_torso_with_the_same_layers():
    """benchmarks.vs_brax's brax networks with the paper encoder: the value network, with its
    layers copied into an ActorCritic (its head as the critic head), gives the critic's value,
    on the [batch, unroll, obs] input brax's loss passes; the policy holds the same layers."""
    from benchmarks.vs_brax import conv_ppo_networks

    cfg = NetworkConfig(conv_impl="bmm_cm")
    nets = conv_ppo_networks(cfg, None, (157,), 3)
    vparams = nets.value_network.init(jax.random.key(0))["params"]
    pparams = nets.policy_network.init(jax.random.key(1))["params"]
    net, init = make_network(cfg)
    params = dict(init(jax.random.key(2)))
    heads = {"actor_head", "critic_head", "cost_critic_head"}
    assert set(vparams) == set(pparams) == (set(params) - heads) | {"head"}
    assert pparams["head"]["kernel"].shape == (cfg.trunk[-1], 6)
    params.update({k: v for k, v in vparams.items() if k != "head"}, critic_head=vparams["head"])
    obs = jax.random.uniform(jax.random.key(3), (2, 5, 157))
    value = nets.value_network.apply(None, {"params": vparams}, obs)
    assert value.shape == (2, 5)
    _, expected, _ = net.apply({"params": params}, obs.reshape(10, 157))
    np.testing.assert_allclose(value.reshape(10), expected, rtol=1e-5, atol=1e-6)
    assert nets.policy_network.apply(None, {"params": pparams}, obs).shape == (2, 5, 6)


def test_azimuth_padding_is_circular():
    """Rotating the scan by one stride-aligned azimuth step rolls conv1's output: no seam."""
    from jaxnav.agents.networks import Conv

    conv = Conv(4, (5, 3), (2, 1))
    x = jax.random.normal(jax.random.key(0), (1, 36, 4, 1))
    p = conv.init(jax.random.key(1), x)
    y = conv.apply(p, x)
    y_rolled = conv.apply(p, jnp.roll(x, 2, axis=1))
    np.testing.assert_allclose(jnp.roll(y, 1, axis=1), y_rolled, atol=1e-5)


def _probe(net, params, obs):
    """One scalar of every network output (alpha, both values), for function and gradient checks."""
    dist, v, c = net.apply({"params": params}, obs)
    return dist.alpha.sum() + (v * obs[:, 20]).sum() + (c * obs[:, 40]).sum()


@pytest.mark.parametrize(
    ("dsc", "impl"),
    [
        (True, "folded"),
        (True, "hybrid"),
        (True, "bmm_cm"),
        # The standard-conv ablation's lowering is the folded one of conv1/conv2 above (kept
        # off the default run for CI time).
        pytest.param(False, "folded", marks=pytest.mark.slow),
        # Without depthwise layers "hybrid" runs the same code as "folded".
        pytest.param(False, "hybrid", marks=pytest.mark.slow),
    ],
)
def test_conv_lowerings_compute_the_same_function_with_the_same_params(dsc, impl):
    """Every lowering shares one parameter tree and computes the same function and gradient."""
    from jaxnav.agents.networks import ActorCritic

    shifted, other = (ActorCritic(NetworkConfig(dsc=dsc, conv_impl=i)) for i in ("shifted", impl))
    obs = jax.random.uniform(jax.random.key(1), (16, 157))
    params = shifted.init(jax.random.key(0), obs)["params"]
    assert jax.tree.structure(params) == jax.tree.structure(other.init(jax.random.key(0), obs)["params"])

    f_shifted, f_other = (jax.jit(lambda p, n=n: _probe(n, p, obs)) for n in (shifted, other))
    np.testing.assert_allclose(f_other(params), f_shifted(params), rtol=1e-5)
    ga, gb = (jax.jit(jax.grad(lambda p, n=n: _probe(n, p, obs)))(params) for n in (shifted, other))
    for a, b in zip(jax.tree.leaves(ga), jax.tree.leaves(gb), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5)
    # Leading batch axes (brax's [batch, unroll, obs]) are carried through.
    _, v, _ = other.apply({"params": params}, obs)
    _, v2, _ = other.apply({"params": params}, obs.reshape(2, 8, 157))
    np.testing.assert_allclose(v2.reshape(-1), v, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    ("grid", "kernel", "stride"),
    [
        ((9, 2), (3, 3), (3, 2)),  # dsc4; three outputs, so a reversed roll shows
        ((10, 1), (5, 3), (5, 2)),
        ((6, 3), (3, 5), (3, 3)),
        ((4, 2), (1, 3), (1, 2)),
        ((8, 1), (2, 3), (2, 2)),  # even kh: windows rows 2h - 1 .. 2h
        ((9, 2), (3, 4), (3, 2)),  # even kw
    ],
)
def test_tiling_depthwise_conv_is_the_tap_matrix_product_with_its_gradient(grid, kernel, stride):
    """A depthwise conv whose windows tile the grid (dsc4's 3x3, stride (3, 2) on [9, 2], and
    other tilings) computes the tap-matrix product of the matmul lowering, with the same
    gradients for x and the taps (its backward is hand-written), in float32 and, with the
    primal dtypes kept, in bfloat16."""
    from jaxnav.agents.networks import _tap_matmul, _tiled_depthwise, _tiles

    (h, w), c, n = grid, 5, 7
    assert _tiles(h, w, kernel, stride)
    kx, kt, kg = jax.random.split(jax.random.key(0), 3)
    x = jax.random.normal(kx, (c, n, h, w))
    taps = jax.random.normal(kt, (kernel[0] * kernel[1], c))
    matmul = functools.partial(_tap_matmul, kernel=kernel, stride=stride)  # the bmm lowering

    y = _tiled_depthwise(x, taps, kernel, stride)
    np.testing.assert_allclose(y, matmul(x, taps), rtol=1e-5, atol=1e-5)
    g = jax.random.normal(kg, y.shape)  # a cotangent that is not all ones
    ours = jax.vjp(lambda a, b: _tiled_depthwise(a, b, kernel, stride), x, taps)[1](g)
    theirs = jax.vjp(matmul, x, taps)[1](g)
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    xb, tb, gb = (v.astype(jnp.bfloat16) for v in (x, taps, g))
    yb, vjp = jax.vjp(lambda a, b: _tiled_depthwise(a, b, kernel, stride), xb, tb)
    dxb, dtb = vjp(gb)
    assert yb.dtype == dxb.dtype == dtb.dtype == jnp.bfloat16
    np.testing.assert_allclose(np.asarray(yb, np.float32), matmul(xb, tb).astype(np.float32), rtol=2e-2, atol=2e-2)


def test_only_dsc4_of_the_paper_layers_tiles_its_grid():
    """The window-sum lowering applies to dsc4 alone; overlapping windows (conv1-dsc3) keep the
    matmul."""
    from jaxnav.agents.networks import CONV_LAYOUT, _tiles

    grids = [(36, 4), (18, 4), (9, 4), (9, 2)]  # each layer's input grid
    assert [_tiles(*g, k, s) for g, (k, s) in zip(grids, CONV_LAYOUT, strict=True)] == [False, False, False, True]
    # Each case fails one condition alone.
    assert not _tiles(9, 2, (5, 3), (3, 2))  # azimuth kernel != stride
    assert not _tiles(10, 2, (3, 3), (3, 2))  # azimuth not a multiple of the stride
    assert not _tiles(9, 3, (3, 5), (3, 2))  # two output elevations
    assert not _tiles(9, 3, (3, 3), (3, 3))  # the window, -1..1, misses elevation 2
    assert not _tiles(9, 2, (3, 2), (3, 2))  # even kw: the window, -1..0, misses elevation 1


def test_elu_has_jax_elu_values_and_gradients_and_keeps_only_its_output():
    """`networks.elu` is `jax.nn.elu` with a backward that reads the output: the same values and
    gradients, bit for bit, and one residual (y) where jax's autodiff keeps more."""
    from jaxnav.agents.networks import elu

    x = jnp.concatenate([jnp.linspace(-30.0, 30.0, 2001), jnp.array([0.0, -0.0, 1e-30, -1e-30, -1e-6])])
    for dt in (jnp.float32, jnp.bfloat16):
        xd, g = x.astype(dt), jnp.cos(x * 7.0).astype(dt)  # a cotangent that is not all ones
        ours, ours_vjp = jax.vjp(elu, xd)
        theirs, theirs_vjp = jax.vjp(jax.nn.elu, xd)
        np.testing.assert_array_equal(np.asarray(ours, np.float32), np.asarray(theirs, np.float32))
        (ga,), (gb,) = ours_vjp(g), theirs_vjp(g)
        assert ga.dtype == gb.dtype == dt
        np.testing.assert_array_equal(np.asarray(ga, np.float32), np.asarray(gb, np.float32))
        assert sum(r.nbytes for r in jax.tree.leaves(ours_vjp)) == xd.nbytes
        assert sum(r.nbytes for r in jax.tree.leaves(theirs_vjp)) > xd.nbytes


def test_the_paper_network_with_jax_elu_has_the_same_gradient_and_keeps_more(monkeypatch):
    """The whole paper network (bfloat16 `bmm_cm` encoder): the gradient is what `jax.nn.elu`
    gives, and the backward keeps fewer bytes (what the custom backward is for)."""
    import flax.linen as nn

    from jaxnav.agents import networks

    cfg = NetworkConfig(conv_impl="bmm_cm", compute_dtype="bfloat16")
    net, init = make_network(cfg)
    params, obs = init(jax.random.key(0)), jax.random.uniform(jax.random.key(1), (32, 157))

    def grad_and_residual_bytes():
        f = functools.partial(_probe, net, obs=obs)
        residuals = jax.eval_shape(lambda p: jax.vjp(f, p)[1], params)  # shapes only: no compute
        return jax.jit(jax.grad(f))(params), sum(r.size * r.dtype.itemsize for r in jax.tree.leaves(residuals))

    ours, ours_bytes = grad_and_residual_bytes()
    monkeypatch.setitem(networks.ACTIVATIONS, "elu", nn.elu)
    theirs, theirs_bytes = grad_and_residual_bytes()
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(theirs), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    assert ours_bytes < 0.85 * theirs_bytes, (ours_bytes, theirs_bytes)


def test_encoder_dense_is_flax_dense_with_the_same_params():
    """The encoder's own `Dense` initialises and computes as `nn.Dense`."""
    import flax.linen as nn

    from jaxnav.agents.networks import Dense

    x = jax.random.normal(jax.random.key(0), (5, 3, 24))
    for dt in (jnp.float32, jnp.bfloat16):
        ours, theirs = Dense(7, dtype=dt), nn.Dense(7, dtype=dt)
        p, q = ours.init(jax.random.key(1), x), theirs.init(jax.random.key(1), x)
        for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(q), strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(ours.apply(p, x), theirs.apply(q, x))


def test_removed_network_options_load_only_at_the_value_that_still_runs():
    """Runs saved before the GPU-rejected lowerings were removed (their config.yaml names
    `bias_grad: autodiff`, `layout: nhwc`) still load; any other value of those keys, and the
    removed `conv_impl="dense"`, is refused by name."""
    from jaxnav.checkpoint import read_config
    from jaxnav.config import from_dict
    from jaxnav.configlib import ConfigError

    old = {
        "conv_impl": "hybrid",
        "bias_grad": "autodiff",
        "layout": "nhwc",
        "grad_barrier": False,
        "trunk_dtype": "float32",
    }
    assert from_dict({"network": old}).network == NetworkConfig(conv_impl="hybrid")
    retired = (("bias_grad", "gemm"), ("layout", "wchn"), ("grad_barrier", True), ("trunk_dtype", "bfloat16"))
    for key, value in retired:
        with pytest.raises(ConfigError, match=rf"network\.{key}={value!r}: the option was removed"):
            from_dict({"network": {key: value}})
    with pytest.raises(ConfigError, match=r"conv_impl='dense' is not allowed"):
        NetworkConfig(conv_impl="dense")
    shipped = Path(__file__).parents[1] / "checkpoints" / "paper_full_s5"  # its config.yaml has both keys
    if shipped.is_dir():
        assert read_config(shipped).network.conv_impl == "hybrid"


TWO_DEVICES = textwrap.dedent(
    """
    import sys
    import jax, numpy as np
    from jaxnav import config as C
    from jaxnav.train import build_program
    from jaxnav.agents.safe_ppo import data_mesh
    assert jax.device_count() == 2, jax.devices()
    # The small mlp encoder: sharding is what is tested, and it compiles faster than the convs.
    cfg = C.load("configs/smoke.yaml", ["ppo.num_envs=8", "ppo.unroll_length=8", "ppo.num_minibatches=2",
                                         "ppo.update_epochs=2", "ppo.lambda_init=0.3",
                                         "network.encoder=mlp", "network.mlp_hidden=32", *sys.argv[1:]])
    out = []
    for devs in (jax.devices()[:1], jax.devices()):
        prog = build_program(cfg, mesh=data_mesh(devs))
        state = jax.jit(prog.init)(jax.random.key(0))
        iterate = jax.jit(prog.iterate)
        state, m = iterate(state)
        state, m = iterate(state)
        out.append((state, m))
    (s1, m1), (s2, m2) = out
    assert len(s2.env_state.obs.sharding.device_set) == 2
    pairs = zip(jax.tree.leaves(s1.params), jax.tree.leaves(s2.params))
    diff = max(float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in pairs)
    print("max param diff", diff, "lambda", float(s1.lagrange), float(s2.lagrange))
    assert diff < 1e-4, diff
    assert abs(float(s1.lagrange) - float(s2.lagrange)) < 1e-6
    assert abs(float(m1["mean_step_cost"]) - float(m2["mean_step_cost"])) < 1e-6
    """
)


@pytest.mark.slow  # two CPU "devices" compile the program twice: about 2 minutes
@pytest.mark.parametrize("overrides", [[], ["ppo.grad_chunks=2"]], ids=["one-pass", "grad-chunks"])
def test_two_devices_give_the_same_update_as_one(overrides):
    r = run_on_two_cpu_devices(TWO_DEVICES, *overrides)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]


def test_rollout_next_values_are_values_of_the_true_next_states():
    """The rollout evaluates V only on obs (and on final_obs of truncated envs); its next values
    must equal V(final_obs) of a plain re-simulation wherever they are bootstrapped from."""
    from jaxnav import config as C
    from jaxnav.agents.distributions import to_action
    from jaxnav.train import build_program

    cfg = C.load(
        "configs/smoke.yaml",
        ["ppo.num_envs=16", "ppo.unroll_length=40", "env.max_episode_seconds=0.6", *SMALL_NET],  # 15-step episodes
    )
    prog = build_program(cfg)
    state = jax.jit(prog.init)(jax.random.key(3))
    # Stagger the episode clocks: 12 envs time out together, 4 alone, at different steps.
    steps = jnp.asarray([0] * 12 + [3, 6, 9, 12], state.env_state.info["steps"].dtype)
    state = state.replace(env_state=state.env_state.replace(info={**state.env_state.info, "steps": steps}))
    _, _, sums, traj = jax.jit(prog.rollout)(state.params, state.env_state, state.episode, jax.random.key(4))
    from jaxnav.env import NavEnv
    from jaxnav.vec_env import VecNavEnv

    env = VecNavEnv(NavEnv(cfg.env), cfg.ppo.num_envs)
    step = jax.jit(env.step)
    value = jax.jit(lambda o: prog.policy(state.params, o)[1])
    s = state.env_state
    truncations, overflows, remakes = [], 0, 0
    for t in range(cfg.ppo.unroll_length):
        s = step(s, to_action(traj.u[t]))
        overflows += int(np.sum(np.asarray(traj.done[t])) > env.reset_slots)
        remakes += int(np.asarray(s.info["lists_remade"])[0])
        ref = np.asarray(value(s.info["final_obs"]))
        boot = np.asarray(traj.terminated[t]) == 0  # where the next value enters the TD target
        truncations.append(int(np.sum(np.asarray(traj.done[t]) * (1 - np.asarray(traj.terminated[t])))))
        np.testing.assert_allclose(np.asarray(traj.next_value[t])[boot], ref[boot], rtol=1e-4, atol=1e-4)
    # Both paths ran: a step where more envs truncated than the gathered forward holds (8),
    # and steps with a few.
    assert max(truncations) > 8 and any(0 < n <= 8 for n in truncations), truncations
    # The rollout counts the steps that took each batch-wide branch (logged as `*_frac`).
    assert env.reset_slots == 8 and overflows >= 1
    assert float(sums["full_bootstrap"]) == sum(n > 8 for n in truncations)
    assert float(sums["reset_overflow"]) == overflows and float(sums["lists_remade"]) == remakes


def test_flat_optimizer_takes_the_same_steps_as_the_per_leaf_one():
    """ppo.flat_optimizer changes the kernels, not the arithmetic (up to summation order).

    Only the two updates are compiled, on one synthetic batch: the optimizer is what is tested,
    and compiling two whole training programs (env included) took twice as long on CPU."""
    from jaxnav import config as C
    from jaxnav.agents.safe_ppo import make_optimizer
    from jaxnav.train import build_program

    tiny = ["ppo.num_envs=8", "ppo.unroll_length=8", "ppo.num_minibatches=2", "ppo.update_epochs=2"]
    tiny += SMALL_NET
    cfgs = [C.load("configs/smoke.yaml", [*tiny, f"ppo.flat_optimizer={flat}"]) for flat in (False, True)]
    progs = [build_program(cfg) for cfg in cfgs]
    start = jax.jit(progs[0].init)(jax.random.key(0))  # params and obs shape; the same for both
    n = cfgs[0].ppo.batch_size

    @jax.jit  # one compile instead of dozens of eager ops
    def synthetic_batch(key):
        keys = jax.random.split(key, 6)
        obs = jax.random.normal(keys[0], (n, *start.env_state.obs.shape[1:]))
        dist = progs[0].policy(start.params, obs)[0]
        u = dist.sample(keys[1])
        names = ["adv", "cost_adv", "target", "cost_target"]
        return {"obs": obs, "u": u, "log_prob": dist.log_prob(u)} | {
            k: jax.random.normal(kk, (n,)) for k, kk in zip(names, keys[2:], strict=True)
        }

    batch = synthetic_batch(jax.random.key(1))
    out = []
    for cfg, prog in zip(cfgs, progs, strict=True):
        total = prog.num_iterations * cfg.ppo.update_epochs * cfg.ppo.num_minibatches
        params, opt_state = start.params, make_optimizer(cfg.ppo, total).init(start.params)
        update = jax.jit(prog.update)
        for i in range(2):  # two calls: the optimizer state carries from one update to the next
            params, opt_state, _ = update(params, opt_state, jnp.float32(0.5), batch, jax.random.key(i))
        out.append((params, opt_state))
    (tree, tree_opt), (flat, flat_opt) = out
    assert jax.tree.structure(flat_opt) != jax.tree.structure(tree_opt)  # one moment vector
    pairs = zip(jax.tree.leaves(start.params), jax.tree.leaves(tree), strict=True)
    assert max(float(jnp.abs(a - b).max()) for a, b in pairs) > 1e-4  # it trained
    for a, b in zip(jax.tree.leaves(tree), jax.tree.leaves(flat), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6)
