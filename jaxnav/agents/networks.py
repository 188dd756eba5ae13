"""Actor-critic networks (Flax linen): LiDAR encoder, state embedding, shared trunk, 3 heads.

The LiDAR grid [B, 36, 4] (azimuth x elevation) passes four convolutions with asymmetric
kernels and progressive downsampling; the last two are depthwise-separable (`dsc=True`) or
standard (`dsc=False`, the Vanilla PPO ablation). Azimuth is circular, so it is padded by
wrap-around; elevation is zero-padded. Convolutions are written as matmuls over gathered
patches and shifted multiply-adds (`NetworkConfig.conv_impl` picks how), and under `bmm_cm`
dsc4's depthwise conv, whose windows tile its grid, as window sums: on such tiny tensors they
beat `nn.Conv` with `feature_group_count` on a GPU.

Default layer sizes and their parameter counts (`python -m jaxnav.train --summary` prints them):

    conv1  5x3,  1 -> 16, stride (2, 1)         256     -> [18, 4, 16]
    conv2  5x3, 16 -> 64, stride (2, 1)      15,424     -> [ 9, 4, 64]
    dsc3   5x3 depthwise + 1x1 64 -> 128, s (1, 2)   9,344 -> [ 9, 2, 128]
    dsc4   3x3 depthwise + 1x1 128 -> 128, s (3, 2) 17,792 -> [ 3, 1, 128]
    embed  384 -> 128 + LayerNorm            49,536
    state  13 -> 64                             896
    trunk  192 -> 192 -> 64                  49,408
    heads  actor 64 -> 6, critic 64 -> 1, cost critic 64 -> 1   520
    total                                   143,176   (paper: 143,208)
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, ClassVar

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxnav.agents import fused_dense
from jaxnav.agents.distributions import Beta
from jaxnav.configlib import param, validate

Pair = tuple[int, int]  # (azimuth, elevation)


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Encoder and head sizes; `dsc=False` swaps the last two convs for standard ones."""

    dsc: bool = param(True)
    conv_channels: tuple[int, int, int, int] = param((16, 64, 128, 128), lo=1, hi=4096)
    embed_dim: int = param(128, lo=1, hi=8192)
    state_dim: int = param(64, lo=1, hi=8192)
    trunk: tuple[int, ...] = param((192, 64), lo=1, hi=8192)
    beta_offset: float = param(1.0, lo=0.0, doc="alpha, beta = softplus(z) + c; c >= 1 keeps them unimodal")
    # Initial alpha = beta: 1.69 (zero bias) is near-uniform noise at 50 Hz, which shakes the
    # drone; 3 halves the command noise (std of a: 0.38) and still explores.
    beta_init: float = param(3.0, lo=1.0, lo_open=True)
    compute_dtype: str = param("float32", choices=("float32", "bfloat16"), doc="matmul/conv dtype; params stay f32")
    activation: str = param("elu", choices=("elu", "relu", "tanh", "silu"))
    # Same parameters, same function, three lowerings: "shifted" (im2col over both axes,
    # depthwise as shifted multiply-adds), "folded" (elevation folded into channels: every layer
    # is one matmul over azimuth patches with a structured weight built from the kernel) and
    # "hybrid" (folded standard convs, shifted depthwise ones: no [B, 9, 1280] patch tensor).
    # Variants measured slower on a GPU and removed are recorded in benchmarks/RESULTS.md.
    # "bmm_cm" (configs/paper.yaml's): folded standard convs; the separable layers' activations
    # held channel-major ([C, B, H, W]), each depthwise conv one matmul per channel over the
    # flattened grid ([B, H*W] x [H*W, Ho*Wo], the matrix built from the taps), batched over
    # channels, so the tap and bias gradients are a batched GEMM and minor-axis sums, not
    # reductions over the batch. Transposed once in and once out (batch-first, the same
    # matmuls ran 1.01x: XLA wrapped them in transposes; RESULTS.md, session 63). dsc4's
    # windows tile its [9, 2] grid, so it is window sums instead, with a written-out backward
    # (`_tiled_depthwise`: training 1.024x on an H100, session 80). On one GPU each pointwise
    # conv, its bias and its ELU are one Pallas kernel (`fused_dense`: 1.037x, session 81).
    conv_impl: str = param("folded", choices=("shifted", "folded", "hybrid", "bmm_cm"))
    # "mlp" replaces the conv stack by two dense layers of about the same parameter count (the
    # LiDAR grid flattened): not the paper's network, but the like-for-like network for
    # comparing trainers with brax's MLP PPO (benchmarks/vs_brax.py).
    encoder: str = param("conv", choices=("conv", "mlp"))
    mlp_hidden: int = param(336, lo=1, hi=8192, doc="hidden width of the mlp encoder")

    # Options since removed (rejected on a GPU), each with the one value that meant what the
    # network does now: `configlib.from_dict` drops a key at that value, so that runs saved with
    # it (checkpoints/paper_full_s3 on) still load, and refuses any other.
    RETIRED: ClassVar[dict[str, Any]] = {
        "bias_grad": "autodiff",
        "layout": "nhwc",
        "grad_barrier": False,
        "trunk_dtype": "float32",
    }

    def __post_init__(self) -> None:
        validate(self)


# (kernel (az, el), stride (az, el)) per conv layer.
CONV_LAYOUT = (((5, 3), (2, 1)), ((5, 3), (2, 1)), ((5, 3), (1, 2)), ((3, 3), (3, 2)))


@jax.custom_vjp
def elu(x: jax.Array) -> jax.Array:
    """`jax.nn.elu` whose backward reads its output: the derivative is 1 where y > 0, else y + 1
    (jax's own expm1 rule, so the gradients are the same). Autodiff of `jax.nn.elu` keeps the
    sign mask and the expm1 result for the backward, two tensors beside y; this keeps only y, which
    the next layer keeps anyway as its matmul's input. Training ran 1.075x faster with it on one
    H200, with 0.68x the peak memory (RESULTS.md session 67)."""
    return jax.nn.elu(x)


def _elu_fwd(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    y = jax.nn.elu(x)
    return y, y


def _elu_bwd(y: jax.Array, g: jax.Array) -> tuple[jax.Array]:
    # Named, so that benchmarks/profile_kernels.py's table shows the ELU's backward as such.
    with jax.named_scope("elu_backward"):
        return (jnp.where(y > 0, g, g * (y + 1)),)


elu.defvjp(_elu_fwd, _elu_bwd)
ACTIVATIONS: dict[str, Callable] = {"elu": elu, "relu": nn.relu, "tanh": nn.tanh, "silu": nn.silu}


def _plus(y: jax.Array, bias: jax.Array, channels_first: bool = False) -> jax.Array:
    """y + bias (over y's last axis, or its first with `channels_first`, in y's dtype)."""
    if channels_first:
        bias = bias.reshape(-1, *(1,) * (y.ndim - 1))
    return y + bias.astype(y.dtype)


def _dense_cm(x: jax.Array, kernel: jax.Array, bias: jax.Array) -> jax.Array:
    """kernel^T x + bias of channel-major x [K, ...] -> [N, ...] in x's dtype: `Dense`'s XLA
    lowering with `channels_first` (kernel first: dot_general puts the output features first),
    whose VJP is also `fused_dense`'s backward."""
    return _plus(lax.dot_general(kernel.astype(x.dtype), x, (((0,), (0,)), ((), ()))), bias, channels_first=True)


def _circular_pad(x: jax.Array, p: int, axis: int) -> jax.Array:
    """x with p entries wrapped around at both ends of `axis` (the circular azimuth)."""
    if not p:
        return x
    n = x.shape[axis]
    return jnp.concatenate([lax.slice_in_dim(x, n - p, n, axis=axis), x, lax.slice_in_dim(x, 0, p, axis=axis)], axis)


def _strided(x: jax.Array, start: int, size: int, stride: int, axis: int) -> jax.Array:
    """`size` entries of x along `axis`, from `start`, `stride` apart."""
    return lax.slice_in_dim(x, start, start + stride * (size - 1) + 1, stride, axis)


def _shifted(x: jax.Array, kernel: tuple[int, int], stride: tuple[int, int]) -> list[jax.Array]:
    """The kh * kw shifted, strided views of x [B, H, W, C] that a conv's taps read."""
    kh, kw = kernel
    sh, sw = stride
    ho, wo = -(-x.shape[1] // sh), -(-x.shape[2] // sw)
    pw = kw // 2
    x = _circular_pad(x, kh // 2, 1)
    x = jnp.pad(x, ((0, 0), (0, 0), (pw, pw), (0, 0)))  # zero-padded elevation
    return [_strided(_strided(x, i, ho, sh, 1), j, wo, sw, 2) for i in range(kh) for j in range(kw)]


def _selector(w_in: int, kw: int, sw: int, circular: bool = False) -> np.ndarray:
    """S[w, j, v] = 1 where input w feeds tap j of output v: padding kw // 2, zeros (elevation)
    or, `circular`, wrapped around (azimuth)."""
    w_out = -(-w_in // sw)
    s = np.zeros((w_in, kw, w_out), np.float32)
    for v in range(w_out):
        for j in range(kw):
            w = v * sw + j - kw // 2
            if circular or 0 <= w < w_in:
                s[w % w_in, j, v] = 1.0
    return s


def _tap_matrix(h: int, w: int, kernel: tuple[int, int], stride: tuple[int, int]) -> np.ndarray:
    """S[t, h_in * W + w_in, h_out * Wo + w_out] = 1 where tap t of a (kh, kw) kernel reads input
    (h_in, w_in) for output (h_out, w_out): circular azimuth, zero-padded elevation, as `_shifted`."""
    (kh, kw), (sh, sw) = kernel, stride
    az, el = _selector(h, kh, sh, circular=True), _selector(w, kw, sw)
    s = np.einsum("hia,wjb->ijhwab", az, el)
    return s.reshape(kh * kw, h * w, az.shape[-1] * el.shape[-1])


def _tap_matmul(x: jax.Array, taps: jax.Array, kernel: Pair, stride: Pair) -> jax.Array:
    """A depthwise conv of channel-major x [C, B, H, W] with taps [kh * kw, C] as one matmul per
    channel over the flattened grid ([B, H*W] x [H*W, Ho*Wo], the matrix built from the taps by
    `_tap_matrix`), batched over channels: [C, B, Ho, Wo]."""
    c, n, h, w = x.shape
    m = jnp.einsum("tio,tc->cio", jnp.asarray(_tap_matrix(h, w, kernel, stride), taps.dtype), taps)
    y = jnp.einsum("cbi,cio->cbo", x.reshape(c, n, h * w), m)
    return y.reshape(c, n, -(-h // stride[0]), -(-w // stride[1]))


def _tiles(h: int, w: int, kernel: Pair, stride: Pair) -> bool:
    """Whether a (kh, kw) kernel with this stride reads every input of an [h, w] grid once, in
    windows that tile it: azimuth kernel = stride (circular, h a multiple of it) and one output
    elevation whose window, -kw//2 .. kw - 1 - kw//2, covers all w inputs (dsc4: 3x3, stride
    (3, 2) on [9, 2])."""
    (kh, kw), (sh, sw) = kernel, stride
    return kh == sh and h % sh == 0 and -(-w // sw) == 1 and kw // 2 + w <= kw


def _block_taps(taps: jax.Array, kernel: Pair, w: int) -> jax.Array:
    """The [kh * kw, C] taps of a tiling depthwise conv as the float32 weights [C, 1, 1, kh, W] of
    x's blocks of kh azimuth rows from row 0. Output h's window is rows kh*h - kh//2 ..
    kh*h + kh - 1 - kh//2, so row k of block h takes tap (k + kh//2) mod kh; the elevation taps
    used are kw//2 .. kw//2 + W - 1 (the others fall in the zero padding)."""
    kh, kw = kernel
    t = taps.reshape(kh, kw, -1)[:, kw // 2 : kw // 2 + w].transpose(2, 0, 1)  # [C, kh, W]
    return jnp.roll(t, -(kh // 2), axis=1)[:, None, None].astype(jnp.float32)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _tiled_depthwise(x: jax.Array, taps: jax.Array, kernel: Pair, stride: Pair) -> jax.Array:
    """A depthwise conv of channel-major x [C, B, H, W] whose windows tile the grid (`_tiles`),
    as [C, B, H / kh, 1]: weighted sums over blocks of x, no matmul. The first kh - kh//2 rows of
    block h end window h, the others begin window h + 1, so the two partial sums are added with
    the second rolled by one output (a roll of the small output, not of x).

    The backward is written out: x's gradient is the output's, spread over each window and
    weighted (elementwise, so XLA fuses it into the layer below: no [C, B, H, W] gradient comes
    from a matmul), and the taps' gradient is the matmul lowering's (`_tap_matmul`'s: one
    batched GEMM over the batch). Against that lowering on an H100, training ran
    1.024x; with autodiff's backward the update ran 0.865x, and with a rolled x 0.963x
    (RESULTS.md, session 80)."""
    return _tiled_fwd(x, taps, kernel, stride)[0]


def _tiled_fwd(x: jax.Array, taps: jax.Array, kernel: Pair, stride: Pair) -> tuple[jax.Array, tuple]:
    (kh, _), (c, n, h, w) = kernel, x.shape
    r = kh - kh // 2
    # Products and sums in float32, as the matmul lowering accumulates.
    p = x.reshape(c, n, h // kh, kh, w).astype(jnp.float32) * _block_taps(taps, kernel, w)
    y = p[..., :r, :].sum(axis=(-2, -1)) + jnp.roll(p[..., r:, :].sum(axis=(-2, -1)), 1, axis=-1)
    return y.astype(x.dtype)[..., None], (x, taps)


def _tiled_bwd(kernel: Pair, stride: Pair, res: tuple, g: jax.Array) -> tuple[jax.Array, jax.Array]:
    x, taps = res
    kh, (c, n, h, w) = kernel[0], x.shape
    g = g[..., 0]  # [C, B, H / kh]
    # Row k of block h fed window h (k < kh - kh//2) or h + 1: a select between the small output
    # gradient and its roll. Rolling x's gradient itself (a concatenate in the fusion of the
    # layer below) ran that fusion at 0.93 TB/s on an H100.
    rows = lax.broadcasted_iota(jnp.int32, (kh, 1), 0)
    gf = g.astype(jnp.float32)
    gk = jnp.where(rows < kh - kh // 2, gf[..., None, None], jnp.roll(gf, -1, axis=-1)[..., None, None])
    dx = (gk * _block_taps(taps, kernel, w)).astype(x.dtype).reshape(c, n, h, w)
    # The taps' gradient as `_tap_matmul`'s: dm[c, i, o] = sum over the batch of x[c, b, i]
    # g[c, b, o], and each tap sums the entries it fed. Written here with dm as [C, H*W, Ho], the
    # orientation timed on the GPU (autodiff of `_tap_matmul` makes [C, Ho, H*W]).
    dm = jnp.einsum("cbi,cbo->cio", x.reshape(c, n, h * w), g)
    s = jnp.asarray(_tap_matrix(h, w, kernel, stride), dm.dtype)
    return dx, jnp.einsum("tio,cio->tc", s, dm).astype(taps.dtype)


_tiled_depthwise.defvjp(_tiled_fwd, _tiled_bwd)


def _az_patches(x: jax.Array, kh: int, sh: int) -> jax.Array:
    """[B, H, F] -> [B, ceil(H / sh), kh * F]: circular azimuth patches of a folded tensor
    (the kh strided azimuth views, tap-major)."""
    ho = -(-x.shape[1] // sh)
    x = _circular_pad(x, kh // 2, 1)
    return jnp.concatenate([_strided(x, i, ho, sh, 1) for i in range(kh)], axis=-1)


def _fold_kernel(kernel: jax.Array, kh: int, kw: int, sw: int, w_in: int, depthwise: bool) -> jax.Array:
    """A conv kernel as the [kh * W * Cin, Wo * Cout] matrix acting on folded azimuth patches.

    `kernel` is [kh * kw * Cin, Cout] (tap-major, as `Conv` holds it) or, depthwise, [kh * kw, C].
    """
    s = jnp.asarray(_selector(w_in, kw, sw), kernel.dtype)
    if depthwise:
        k = kernel.reshape(kh, kw, -1)
        c = k.shape[-1]
        f = jnp.einsum("wjv,ijc,cd->iwcvd", s, k, jnp.eye(c, dtype=kernel.dtype))
    else:
        k = kernel.reshape(kh, kw, -1, kernel.shape[-1])
        f = jnp.einsum("wjv,ijco->iwcvo", s, k)
    return f.reshape(kh * w_in * f.shape[2], -1)


def _folded(x: jax.Array, wf: jax.Array, kh: int, sh: int, cout: int) -> jax.Array:
    """A folded conv of x [B, H, W, Cin]: its [B, Ho, kh * W * Cin] azimuth patches times the
    [kh * W * Cin, Wo * Cout] weight `wf` (`_fold_kernel`), as [B, Ho, Wo, Cout]."""
    b, h, w, c = x.shape
    return (_az_patches(x.reshape(b, h, w * c), kh, sh) @ wf).reshape(b, -(-h // sh), -1, cout)


class Conv(nn.Module):
    """Standard 2-D conv as one matmul over gathered patches (shifted or folded)."""

    features: int
    kernel: tuple[int, int]
    stride: tuple[int, int]
    dtype: jnp.dtype = jnp.float32
    lowering: str = "shifted"  # or "folded"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        (kh, kw), (sh, sw) = self.kernel, self.stride
        _, _, w, c = x.shape
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (kh * kw * c, self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        x = x.astype(self.dtype)
        if self.lowering == "shifted":
            y = jnp.concatenate(_shifted(x, self.kernel, self.stride), axis=-1) @ kernel.astype(self.dtype)
        else:
            wf = _fold_kernel(kernel, kh, kw, sw, w, depthwise=False).astype(self.dtype)
            y = _folded(x, wf, kh, sh, self.features)
        return _plus(y, bias)


class DepthwiseConv(nn.Module):
    """Per-channel 2-D conv as a sum of shifted multiply-adds (or, folded, one matmul) of
    x [B, H, W, C]; with lowering "bmm", one matmul per channel of x [C, B, H, W] (channel-major
    in and out), or window sums where the windows tile the grid (`_tiles`)."""

    kernel: tuple[int, int]
    stride: tuple[int, int]
    dtype: jnp.dtype = jnp.float32
    lowering: str = "shifted"  # or "folded", "bmm"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        (kh, kw), (sh, sw) = self.kernel, self.stride
        taps = kh * kw
        bmm = self.lowering == "bmm"
        c, wd = (x.shape[0], x.shape[3]) if bmm else (x.shape[3], x.shape[2])
        w = self.param("kernel", nn.initializers.normal(np.sqrt(1.0 / taps)), (taps, c)).astype(self.dtype)
        b = self.param("bias", nn.initializers.zeros, (c,))
        x = x.astype(self.dtype)
        if bmm:
            conv = _tiled_depthwise if _tiles(x.shape[2], wd, self.kernel, self.stride) else _tap_matmul
            return _plus(conv(x, w, self.kernel, self.stride), b, channels_first=True)
        if self.lowering == "folded":
            y = _folded(x, _fold_kernel(w, kh, kw, sw, wd, depthwise=True), kh, sh, c)
        else:
            y = sum(v * w[t] for t, v in enumerate(_shifted(x, self.kernel, self.stride)))
        return _plus(y, b)


class Dense(nn.Module):
    """`nn.Dense` (same parameters, names, initialisation and outputs), its bias added as the
    convs add theirs: the encoder's program stays the one measured on a GPU. With
    `channels_first` the features are x's first axis, in and out (a 1x1 conv of [C, B, H, W])."""

    features: int
    dtype: jnp.dtype = jnp.float32
    channels_first: bool = False
    # Applied to the output under the named scope `act_scope`. `elu` with `channels_first` is,
    # on a GPU, one Pallas kernel with the matmul and the bias (`fused_dense`: the
    # pre-activation never reaches memory).
    act: Callable | None = None
    act_scope: str = "act"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        axis = 0 if self.channels_first else x.ndim - 1
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (x.shape[axis], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        x = x.astype(self.dtype)
        if (
            self.act is elu
            and self.channels_first
            and fused_dense.runs(x.shape[0], self.features, math.prod(x.shape[1:]))
        ):
            with jax.named_scope(self.act_scope):
                y = fused_dense.dense_elu(x.reshape(x.shape[0], -1), kernel, bias)
            return y.reshape(self.features, *x.shape[1:])
        if self.channels_first:
            y = _dense_cm(x, kernel, bias)
        else:
            y = _plus(lax.dot_general(x, kernel.astype(self.dtype), (((axis,), (0,)), ((), ()))), bias)
        if self.act is None:
            return y
        with jax.named_scope(self.act_scope):
            return self.act(y)


class LidarEncoder(nn.Module):
    """[B, 36, 4] proximities -> [B, embed_dim] LayerNorm'd features (conv stack, or with
    `encoder="mlp"` one dense hidden layer over the flattened grid)."""

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, scan: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.cfg.activation]
        dt = jnp.dtype(self.cfg.compute_dtype)
        dense = functools.partial(Dense, dtype=dt)
        if self.cfg.encoder == "mlp":
            x = act(dense(self.cfg.mlp_hidden, name="hidden")(scan.reshape(*scan.shape[:-2], -1)))
        else:
            x = self._convs(scan[..., None].astype(dt), act, dt)
        x = dense(self.cfg.embed_dim, name="embed")(x)
        return nn.LayerNorm(name="embed_norm")(x.astype(jnp.float32))

    def _convs(self, x: jax.Array, act: Callable, dt: jnp.dtype) -> jax.Array:
        # The standard convs' lowering: all but "shifted" fold them. The depthwise ones are
        # folded by "folded", shifted by "hybrid", batched matmuls (channel-major) by "bmm_cm".
        impl = self.cfg.conv_impl
        lowering = "shifted" if impl == "shifted" else "folded"
        dw_lowering = {"hybrid": "shifted", "bmm_cm": "bmm"}.get(impl, impl)
        cm = impl == "bmm_cm" and self.cfg.dsc  # channel-major separable layers
        lead, x = x.shape[:-3], x.reshape(-1, *x.shape[-3:])
        for i, ((kernel, stride), ch) in enumerate(zip(CONV_LAYOUT, self.cfg.conv_channels, strict=True)):
            if i >= 2 and self.cfg.dsc:
                layer = f"dsc{i + 1}"
                if cm and i == 2:
                    x = x.transpose(3, 0, 1, 2)  # [B, H, W, C] -> [C, B, H, W]
                dw = DepthwiseConv(kernel, stride, dtype=dt, lowering=dw_lowering, name=f"{layer}_depthwise")
                # The activation under `{layer}_act` (named, so that a kernel profile can tell
                # which layer's activation a kernel is), inside the pointwise layer: with
                # `bmm_cm` the two may be one kernel.
                pw = Dense(ch, dt, channels_first=cm, act=act, act_scope=f"{layer}_act", name=f"{layer}_pointwise")
                x = pw(dw(x))
            else:
                layer = f"conv{i + 1}"
                x = Conv(ch, kernel, stride, dtype=dt, lowering=lowering, name=layer)(x)
                with jax.named_scope(f"{layer}_act"):
                    x = act(x)
        if cm:
            x = x.transpose(1, 2, 3, 0)  # back to [B, H, W, C]: the embedding's input order
        return x.reshape(*lead, -1)


def shared_torso(cfg: NetworkConfig, obs: jax.Array, num_azimuth: int = 36, num_elevation: int = 4) -> jax.Array:
    """obs [B, 157] -> the trunk's features [B, trunk[-1]]: LiDAR encoder and state embedding,
    concatenated, then the trunk. Call it inside a compact module's method: it adds its layers
    ("encoder", "state_embed", "trunk{i}") to that module (`benchmarks/vs_brax.py` reuses it)."""
    act = ACTIVATIONS[cfg.activation]
    proprio = obs[..., :13]
    scan = obs[..., 13:].reshape(*obs.shape[:-1], num_azimuth, num_elevation)
    lidar = LidarEncoder(cfg, name="encoder")(scan)
    state = nn.Dense(cfg.state_dim, name="state_embed")(proprio)
    h = jnp.concatenate([lidar, act(state)], axis=-1)
    for i, width in enumerate(cfg.trunk):
        h = act(nn.Dense(width, kernel_init=nn.initializers.orthogonal(np.sqrt(2)), name=f"trunk{i}")(h))
    return h


class ActorCritic(nn.Module):
    """obs [B, 157] -> (Beta policy, reward value [B], cost value [B])."""

    cfg: NetworkConfig
    num_azimuth: int = 36
    num_elevation: int = 4
    action_size: int = 3

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[Beta, jax.Array, jax.Array]:
        h = shared_torso(self.cfg, obs, self.num_azimuth, self.num_elevation)
        bias = float(np.log(np.expm1(self.cfg.beta_init - self.cfg.beta_offset)))  # softplus^-1
        z = nn.Dense(
            2 * self.action_size,
            kernel_init=nn.initializers.orthogonal(0.01),
            bias_init=nn.initializers.constant(bias),
            name="actor_head",
        )(h)
        alpha, beta = jnp.split(nn.softplus(z) + self.cfg.beta_offset, 2, axis=-1)
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="critic_head")(h)[..., 0]
        cost_value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="cost_critic_head")(h)[..., 0]
        return Beta(alpha, beta), value, cost_value


ACTOR_OUTPUT_LAYER = "actor_head"


def make_network(cfg: NetworkConfig, obs_size: int = 157) -> tuple[ActorCritic, Callable[[jax.Array], dict]]:
    """The module and an `init(key) -> params` for observations of `obs_size`."""
    net = ActorCritic(cfg)
    return net, lambda key: net.init(key, jnp.zeros((1, obs_size)))["params"]


def count_params(params) -> int:
    return int(sum(np.prod(x.shape) for x in jax.tree.leaves(params)))


def param_table(params) -> list[tuple[str, int]]:
    """(module path, parameter count) per leaf module, in definition order."""
    rows: list[tuple[str, int]] = []

    def walk(tree, prefix):
        if all(not isinstance(v, dict) for v in tree.values()):
            rows.append((prefix, count_params(tree)))
            return
        for k, v in tree.items():
            walk(v, f"{prefix}/{k}" if prefix else k)

    walk(jax.tree.map(lambda x: x, dict(params)), "")
    return rows
