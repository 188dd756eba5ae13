"""The DSC LiDAR encoder's forward as one Pallas (Triton) kernel, for the rollout's policy.

XLA runs the encoder as dozens of small kernels; at the rollout's batch (one sample per env) they
are bound by launches and memory round trips, not arithmetic. This kernel runs the whole conv
stack and the embedding for a tile of `block` samples per program, with every intermediate held
on chip, and returns the embedding before its LayerNorm. It computes the function of
`networks.LidarEncoder` (the default `CONV_LAYOUT`, `dsc=True`) from the same parameters:

- conv1 and conv2 as matmuls over folded azimuth patches (as `conv_impl="folded"`), conv2 one
  [block, 64] x [64, 64] product per (azimuth tap, output elevation) so that its output stays
  split by elevation;
- the depthwise convs as shifted multiply-adds (as `conv_impl="hybrid"`), the pointwise ones and
  the embedding as matmuls.

Products accumulate in float32, and activations are applied in float32 before the cast to
`compute_dtype`. XLA's lowering instead rounds each op's result to `compute_dtype`, so outputs
differ at that dtype's precision (tested in tests/test_fused_encoder.py). Forward only: it has no
VJP, and the update differentiates the XLA lowering.

Triton needs power-of-two array shapes, so the weights are zero-padded to them, and the batch is
padded to a whole number of tiles. On a CPU the kernel runs in Pallas's interpreter (slow; for
tests).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from jaxnav.agents import networks as nw

F32 = jnp.float32
AZ, EL = 36, 4  # the LiDAR grid the kernel's indexing is written for
# Samples per program and Triton warps per program: read when a kernel is traced
# (benchmarks/rollout_forward.py sweeps them on the GPU).
BLOCK = 16
NUM_WARPS = 4


def _kernel_act(name: str) -> Callable[[jax.Array], jax.Array]:
    """The activation in ops the Triton lowering has (no expm1)."""
    if name == "elu":
        return lambda x: jnp.where(x > 0, x, jnp.exp(jnp.minimum(x, 0.0)) - 1.0)
    if name == "relu":
        return lambda x: jnp.maximum(x, 0.0)
    if name == "tanh":
        return jnp.tanh
    if name == "silu":
        return lambda x: x / (1.0 + jnp.exp(-x))
    raise ValueError(f"activation {name!r} has no kernel form")


def _pow2(n: int) -> int:
    return 1 << max(n - 1, 0).bit_length()


def _pad_to_pow2(a: jax.Array) -> jax.Array:
    return jnp.pad(a, [(0, _pow2(n) - n) for n in a.shape])


def supports(cfg: nw.NetworkConfig) -> str | None:
    """None if the kernel computes `cfg`'s encoder, else why not (for a config error)."""
    if cfg.encoder != "conv" or not cfg.dsc:
        return "needs the conv encoder with dsc=true"
    c1, c2, c3, c4 = cfg.conv_channels
    sizes = (EL * c1, c2, c3, c4, cfg.embed_dim)
    if any(n != _pow2(n) or n < 16 for n in sizes):
        return (
            f"needs 4 * conv_channels[0], the other conv_channels and embed_dim to be powers of two >= 16"
            f" (tensor-core tiles), got conv_channels={cfg.conv_channels}, embed_dim={cfg.embed_dim}"
        )
    return None


def _weights(p: dict[str, Any], dt: jnp.dtype) -> list[jax.Array]:
    """The kernel's operands from the encoder's parameters: folded, cast and padded."""
    (k1, _), (k2, _) = nw.CONV_LAYOUT[:2]
    c1 = p["conv1"]["bias"].shape[0]
    w1 = nw._fold_kernel(p["conv1"]["kernel"], *k1, 1, EL, depthwise=False)  # [5 * 4, 4 * c1]
    w2 = nw._fold_kernel(p["conv2"]["kernel"], *k2, 1, EL, depthwise=False)  # [5 * 4 c1, 4 * c2]
    c2 = p["conv2"]["bias"].shape[0]
    # [tap, elevation in, c1, elevation out, c2] -> one [4 c1, c2] block per (tap, elevation out)
    w2 = w2.reshape(k2[0], EL * c1, EL, c2).transpose(0, 2, 1, 3).reshape(k2[0] * EL * EL * c1, c2)
    bias = lambda name: p[name]["bias"].astype(F32)  # noqa: E731
    ops = [
        w1.astype(dt),
        jnp.tile(bias("conv1"), EL),
        w2.astype(dt),
        bias("conv2"),
        p["dsc3_depthwise"]["kernel"].astype(dt).astype(F32),
        bias("dsc3_depthwise"),
        p["dsc3_pointwise"]["kernel"].astype(dt),
        bias("dsc3_pointwise"),
        p["dsc4_depthwise"]["kernel"].astype(dt).astype(F32),
        bias("dsc4_depthwise"),
        p["dsc4_pointwise"]["kernel"].astype(dt),
        bias("dsc4_pointwise"),
        p["embed"]["kernel"].astype(dt),
        bias("embed"),
    ]
    return [_pad_to_pow2(a) for a in ops]


def _patches1(scan: jax.Array, dt: jnp.dtype, width: int) -> jax.Array:
    """conv1's folded azimuth patches [B, 18, 5 * 4], each row padded to `width`, flattened and
    padded to a power of two: [B, P]."""
    (kh, _), (sh, _) = nw.CONV_LAYOUT[0][0], nw.CONV_LAYOUT[0][1]
    x = nw._az_patches(scan.astype(dt), kh, sh)  # [B, 18, 20]
    x = jnp.pad(x, ((0, 0), (0, 0), (0, width - x.shape[-1]))).reshape(scan.shape[0], -1)
    return jnp.pad(x, ((0, 0), (0, _pow2(x.shape[1]) - x.shape[1])))


def _encoder_kernel(
    x_ref,
    w1_ref,
    b1_ref,
    w2_ref,
    b2_ref,
    dw3_ref,
    db3_ref,
    pw3_ref,
    pb3_ref,
    dw4_ref,
    db4_ref,
    pw4_ref,
    pb4_ref,
    we_ref,
    be_ref,
    o_ref,
    *,
    act: Callable,
    dt: jnp.dtype,
    width: int,
    c1: int,
    c2: int,
    c3: int,
    c4: int,
):
    """One tile of samples through the encoder; see the module docstring for the layout."""
    (_, (sh1, _)), ((kh2, _), (sh2, _)), ((kh3, kw3), _), ((kh4, kw4), (sh4, _)) = nw.CONV_LAYOUT
    h1_rows, h2_rows, out_rows = AZ // sh1, AZ // sh1 // sh2, AZ // sh1 // sh2 // sh4  # 18, 9, 3
    f1 = EL * c1  # conv1's output row, elevation folded into channels

    def dot(a, b):
        return jnp.dot(a, b, preferred_element_type=F32)

    w1, b1 = w1_ref[...], b1_ref[pl.ds(0, f1)][None, :]

    @functools.cache
    def h1(r: int) -> jax.Array:  # conv1's output row r: [block, 4 * c1]
        return act(dot(x_ref[:, pl.ds(r * width, width)], w1) + b1).astype(dt)

    # conv2, split by output elevation e: h2[r][e] [block, c2].
    b2 = b2_ref[pl.ds(0, c2)][None, :]
    h2 = []
    for r in range(h2_rows):
        row = []
        for e in range(EL):
            acc = None
            for i in range(kh2):
                w = w2_ref[pl.ds(((i * EL + e) * f1), f1), pl.ds(0, c2)]
                y = dot(h1((sh2 * r + i - kh2 // 2) % h1_rows), w)
                acc = y if acc is None else acc + y
            row.append(act(acc + b2).astype(dt))
        h2.append(row)

    # dsc3 (depthwise 5x3, stride (1, 2), then pointwise), streamed into dsc4's depthwise sums:
    # each dsc3 output row feeds exactly one dsc4 output row.
    db3, pb3 = db3_ref[pl.ds(0, c2)][None, :], pb3_ref[pl.ds(0, c3)][None, :]
    pw3 = pw3_ref[pl.ds(0, c2), pl.ds(0, c3)]
    db4 = db4_ref[pl.ds(0, c3)][None, :]
    d4 = [None] * out_rows
    for r in range(h2_rows):
        for v in range(EL // 2):
            acc = db3
            for i in range(kh3):
                for j in range(kw3):
                    e = 2 * v + j - kw3 // 2
                    if 0 <= e < EL:
                        x = h2[(r + i - kh3 // 2) % h2_rows][e].astype(F32)
                        acc = acc + x * dw3_ref[i * kw3 + j, pl.ds(0, c2)][None, :]
            p3 = act(dot(acc.astype(dt), pw3) + pb3).astype(dt).astype(F32)
            # dsc4 (3x3, stride (3, 2)): output row q reads rows 3q - 1 .. 3q + 1, taps j = v + 1.
            q, i4 = ((r + kh4 // 2) % h2_rows) // sh4, (r + kh4 // 2) % sh4
            term = p3 * dw4_ref[i4 * kw4 + v + kw4 // 2, pl.ds(0, c3)][None, :]
            d4[q] = term if d4[q] is None else d4[q] + term

    pw4, pb4 = pw4_ref[pl.ds(0, c3), pl.ds(0, c4)], pb4_ref[pl.ds(0, c4)][None, :]
    out = None
    for q in range(out_rows):
        p4 = act(dot((d4[q] + db4).astype(dt), pw4) + pb4).astype(dt)
        y = dot(p4, we_ref[pl.ds(q * c4, c4), :])
        out = y if out is None else out + y
    o_ref[...] = (out + be_ref[...][None, :]).astype(o_ref.dtype)


def encoder_embedding(
    params: dict[str, Any],
    scan: jax.Array,
    cfg: nw.NetworkConfig,
    block: int | None = None,
    interpret: bool | None = None,
) -> jax.Array:
    """The encoder's embedding before its LayerNorm, [B, embed_dim] float32, from `params` (the
    `encoder` subtree of ActorCritic's parameters) and `scan` [B, 36, 4]."""
    why = supports(cfg)
    if why:
        raise ValueError(f"the fused encoder {why}")
    if scan.shape[-2:] != (AZ, EL):
        raise ValueError(f"the fused encoder is written for a [B, {AZ}, {EL}] grid, got {scan.shape}")
    if interpret is None:
        interpret = jax.default_backend() == "cpu"
    block = block or BLOCK
    dt = jnp.dtype(cfg.compute_dtype)
    c1, c2, c3, c4 = cfg.conv_channels
    lead, scan = scan.shape[:-2], scan.reshape(-1, AZ, EL)
    n = scan.shape[0]
    n_pad = -(-n // block) * block
    width = max(16, _pow2(nw.CONV_LAYOUT[0][0][0] * EL))  # one conv1 patch row
    x = _patches1(jnp.pad(scan, ((0, n_pad - n), (0, 0), (0, 0))), dt, width)
    ops = _weights(params, dt)
    e = cfg.embed_dim
    full = lambda a: pl.BlockSpec(a.shape, lambda b, nd=a.ndim: (0,) * nd)  # noqa: E731
    kernel = functools.partial(
        _encoder_kernel, act=_kernel_act(cfg.activation), dt=dt, width=width, c1=c1, c2=c2, c3=c3, c4=c4
    )
    call = pl.pallas_call(
        kernel,
        out_shape=jax.ShapeDtypeStruct((n_pad, e), F32),
        grid=(n_pad // block,),
        in_specs=[pl.BlockSpec((block, x.shape[1]), lambda b: (b, 0))] + [full(a) for a in ops],
        out_specs=pl.BlockSpec((block, e), lambda b: (b, 0)),
        interpret=interpret,
        compiler_params=None if interpret else _triton_params(),
        name="jaxnav_fused_encoder",
    )
    return call(x, *ops)[:n].reshape(*lead, e)


def _triton_params():
    from jax.experimental.pallas import triton as plt

    return plt.CompilerParams(num_warps=NUM_WARPS, num_stages=1)
