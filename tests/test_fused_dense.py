"""The fused channel-major dense + ELU kernel (`jaxnav.agents.fused_dense`), in Pallas's
interpreter: its values and gradients against float32 autodiff, and the paper network with it
against the network without it."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.agents import fused_dense
from jaxnav.agents.networks import NetworkConfig, make_network


def _reference(x, kernel, bias):
    """elu(kernel^T x + bias) in float32, by jax's own ops."""
    return jax.nn.elu(kernel.T @ x.astype(jnp.float32) + bias[:, None])


def _operands(k, n, m, dtype):
    kx, kw, kb, kg = jax.random.split(jax.random.key(0), 4)
    x = jax.random.normal(kx, (k, m)).astype(dtype)
    kernel = jax.random.normal(kw, (k, n)) / np.sqrt(k)
    bias = jax.random.normal(kb, (n,))
    g = jax.random.normal(kg, (n, m)).astype(dtype)  # a cotangent that is not all ones
    return x, kernel, bias, g


@pytest.mark.parametrize(("k", "n", "m"), [(64, 128, 256), (128, 128, 128), (16, 32, 384)])
def test_kernel_is_elu_of_the_affine_map_with_its_gradient(k, n, m):
    """In float32 the kernel is elu(W^T x + b), and its VJP (x, W, b) is autodiff's, to 1e-5;
    some outputs are negative, so both ELU branches are checked."""
    x, kernel, bias, g = _operands(k, n, m, jnp.float32)
    fused = functools.partial(fused_dense.dense_elu, interpret=True)
    y, vjp = jax.vjp(fused, x, kernel, bias)
    y_ref, vjp_ref = jax.vjp(_reference, x, kernel, bias)
    assert y.shape == (n, m) and y.dtype == jnp.float32
    assert 0.2 < float(jnp.mean(y_ref < 0)) < 0.8
    np.testing.assert_allclose(y, y_ref, rtol=1e-5, atol=1e-5)
    for a, b in zip(vjp(g), vjp_ref(g), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


def test_bfloat16_kernel_is_as_close_to_float32_as_the_xla_lowering():
    """With bfloat16 activations the output is bfloat16, and its error against float32 is no
    larger than the unfused bfloat16 lowering's (which rounds the pre-activation first)."""
    from jaxnav.agents.networks import Dense

    x, kernel, bias, _ = _operands(64, 128, 512, jnp.bfloat16)
    y = fused_dense.dense_elu(x, kernel, bias, interpret=True)
    assert y.dtype == jnp.bfloat16
    y_ref = _reference(x, kernel, bias)
    dense = Dense(128, jnp.bfloat16, channels_first=True, act=jax.nn.elu)
    y_xla = dense.apply({"params": {"kernel": kernel, "bias": bias}}, x)
    err, err_xla = (float(jnp.max(jnp.abs(v.astype(jnp.float32) - y_ref))) for v in (y, y_xla))
    assert err <= err_xla and err < 0.05, (err, err_xla)


def test_kernel_refuses_shapes_it_cannot_tile():
    assert fused_dense.fits(64, 128, 256)
    assert not fused_dense.fits(48, 128, 256)  # K not a power of two
    assert not fused_dense.fits(64, 8, 256)  # N below a tensor-core tile
    assert not fused_dense.fits(64, 128, 200)  # M not a whole number of blocks (64)
    x, kernel, bias, _ = _operands(64, 128, 200, jnp.float32)
    with pytest.raises(ValueError, match="multiple of 64, got 64, 128, 200"):
        fused_dense.dense_elu(x, kernel, bias, interpret=True)
    assert not fused_dense.runs(64, 128, 256)  # on this CPU: the XLA lowering


def _network_value_and_grad(dtype, monkeypatch=None):
    """The `bmm_cm` network's probe and its gradient; with `monkeypatch`, with the kernel in its
    two pointwise layers (forced on this CPU, interpreted), and the shapes it ran on."""
    net, init = make_network(NetworkConfig(conv_impl="bmm_cm", compute_dtype=dtype))
    params, obs = init(jax.random.key(0)), jax.random.uniform(jax.random.key(1), (128, 157))
    # Nonzero biases (they start at zero), so that the kernel's bias is checked here too.
    leaves, tree = jax.tree_util.tree_flatten_with_path(params)
    keys = jax.random.split(jax.random.key(2), len(leaves))
    noisy = [
        v + 0.1 * jax.random.normal(k, v.shape) if "bias" in str(p) else v
        for (p, v), k in zip(leaves, keys, strict=True)
    ]
    params = jax.tree.unflatten(tree, noisy)

    def probe(p):
        dist, v, c = net.apply({"params": p}, obs)
        return dist.alpha.sum() + (v * obs[:, 20]).sum() + (c * obs[:, 40]).sum()

    calls = []
    if monkeypatch is not None:

        def interpreted(x, kernel, bias):
            calls.append(x.shape)
            return fused_dense._dense_elu_kernel(x, kernel, bias, fused_dense.BLOCK, fused_dense.NUM_WARPS, True)

        monkeypatch.setattr(fused_dense, "runs", fused_dense.fits)
        monkeypatch.setattr(fused_dense, "dense_elu", interpreted)
    return jax.value_and_grad(probe)(params), calls


def test_the_paper_network_with_the_kernel_computes_what_it_does_without(monkeypatch):
    """In float32 the network with the kernel gives the same outputs and gradient as without,
    and the kernel is what ran, in dsc3's and dsc4's pointwise convs."""
    (v_xla, g_xla), _ = _network_value_and_grad("float32")
    (v, g), calls = _network_value_and_grad("float32", monkeypatch)
    assert calls == [(64, 128 * 18), (128, 128 * 3)]
    np.testing.assert_allclose(v, v_xla, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(g_xla), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_the_bfloat16_network_with_the_kernel_is_as_close_to_float32(monkeypatch):
    """With the bfloat16 encoder, the gradient with the kernel is about as far from the float32
    network's as the gradient without it (rounding differs, not the function)."""
    (_, g32), _ = _network_value_and_grad("float32")
    (_, g_xla), _ = _network_value_and_grad("bfloat16")
    (_, g), calls = _network_value_and_grad("bfloat16", monkeypatch)
    assert len(calls) == 2

    def error(grad):
        return sum(
            float(jnp.sum((a - b) ** 2)) for a, b in zip(jax.tree.leaves(grad), jax.tree.leaves(g32), strict=True)
        )

    norm = sum(float(jnp.sum(b**2)) for b in jax.tree.leaves(g32))
    assert error(g) < 1.5 * error(g_xla) and error(g) < 1e-3 * norm, (error(g), error(g_xla), norm)


def test_the_kernel_benchmark_times_both_lowerings_and_writes_json(tmp_path):
    """`benchmarks.fused_dense` on this CPU (the kernel interpreted): one row per layer and variant,
    the kernel's output as XLA's to bfloat16 precision (and not equal: the XLA row is XLA's lowering)."""
    import json

    from benchmarks.fused_dense import main

    out = tmp_path / "fused.json"
    main(
        ["--batch", "128", "--calls", "2", "--reps", "1", "--variants", "xla", "pallas:64:4", "--interpret"]
        + ["--json", str(out)]
    )
    rows = json.loads(out.read_text())["rows"]
    assert [(r["layer"], r["variant"]) for r in rows] == [
        ("dsc3_pointwise", "xla"),
        ("dsc3_pointwise", "pallas:64:4"),
        ("dsc4_pointwise", "xla"),
        ("dsc4_pointwise", "pallas:64:4"),
    ]
    assert all(r["fwd_us"] > 0 and r["fwd_bwd_us"] > 0 for r in rows)  # CPU timings: no order asserted
    assert all(r["max_err_vs_xla"] < 0.05 for r in rows)
    assert all(r["max_err_vs_xla"] > 0 for r in rows if r["variant"] != "xla")  # XLA's lowering, not the kernel


def _lowers_for_cuda(f, *args) -> int:
    """How many Triton kernels `f(*args)` lowers to for a CUDA GPU, lowered on this CPU (jax's
    export runs Pallas's Triton lowering without a GPU: a missing lowering rule or a tensor that
    is not a power of two fails here, not in a GPU session)."""
    from jax import export

    triton = "__gpu$xla.gpu.triton"
    checks = [export.DisabledSafetyCheck.custom_call(triton)]
    return export.export(jax.jit(f), platforms=["cuda"], disabled_checks=checks)(*args).mlir_module().count(triton)


def test_the_kernel_lowers_to_triton_for_a_gpu_with_its_gradient():
    """The forward (dsc3's update shape) lowers to one Triton kernel; its VJP adds none (XLA's)."""
    x, kernel, bias, g = _operands(64, 128, 589_824, jnp.bfloat16)
    fused = functools.partial(fused_dense.dense_elu, block=fused_dense.BLOCK)
    assert _lowers_for_cuda(fused, x, kernel, bias) == 1
    assert _lowers_for_cuda(lambda *a: jax.vjp(fused, *a[:3])[1](a[3]), x, kernel, bias, g) == 1
