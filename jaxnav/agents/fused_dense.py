"""A channel-major dense layer and its ELU as one Pallas (Triton) kernel: elu(W^T x + b).

The separable layers' pointwise convs are dense layers over channel-major activations
([C, B, H, W], `conv_impl="bmm_cm"`). XLA runs each as a matmul that writes its pre-activation,
then a fusion that reads it back to add the bias and apply the ELU. This kernel adds the bias and
applies the ELU to the matmul's float32 accumulator before it stores: the pre-activation never
reaches memory. The backward is XLA's (the ELU's derivative from the output, then the affine map's
VJP), so only the forward changes. In dsc3 and dsc4 on one H100, training ran 1.037x (the update
alone 1.04x; RESULTS.md, session 81).

Triton needs power-of-two blocks, so the kernel runs where both feature counts are powers of two
(>= 16) and the batch is a whole number of blocks (`fits`); `networks.Dense` uses it there on one
GPU and the XLA lowering elsewhere (`runs`). The kernel's ELU is computed in float32 before the
one rounding to x's dtype, where XLA rounds the pre-activation first: in bfloat16 it is a little
closer to float32 (tests/test_fused_dense.py). `interpret=True` runs the kernel in Pallas's
interpreter, for tests.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

F32 = jnp.float32
# Batch columns per program and Triton warps: of 64/4, 128/4, 128/8 and 256/8, 64/4 ran dsc3's
# forward fastest on an H100 (107 us a minibatch against 112-167; benchmarks/fused_dense.py).
BLOCK = 64
NUM_WARPS = 4


def _pow2(n: int) -> bool:
    return n >= 16 and n & (n - 1) == 0


def fits(k: int, n: int, m: int, block: int = BLOCK) -> bool:
    """Whether the kernel takes x [k, m] to [n, m]: K and N powers of two from 16 to 256 (a
    program holds the whole [N, K] weight and an [N, block] accumulator; the paper network's are
    64 and 128), M a whole number of blocks."""
    return _pow2(k) and _pow2(n) and max(k, n) <= 256 and m % block == 0


def _kernel(x_ref, wt_ref, b_ref, o_ref):
    acc = jnp.dot(wt_ref[...], x_ref[...], preferred_element_type=F32)  # [N, block]
    pre = acc + b_ref[...][:, None]
    # No expm1 in the Triton lowering; in float32, exp - 1 is within 1.4e-7 of it (absolute), far
    # below a bfloat16 ulp of the output.
    o_ref[...] = jnp.where(pre > 0, pre, jnp.exp(jnp.minimum(pre, 0.0)) - 1.0).astype(o_ref.dtype)


def _pallas(x: jax.Array, kernel: jax.Array, bias: jax.Array, block: int, num_warps: int, interpret: bool):
    k, m = x.shape
    n = kernel.shape[1]
    compiler_params = None
    if not interpret:
        from jax.experimental.pallas import triton as plt

        compiler_params = plt.CompilerParams(num_warps=num_warps, num_stages=1)
    return pl.pallas_call(
        _kernel,
        out_shape=jax.ShapeDtypeStruct((n, m), x.dtype),
        grid=(m // block,),
        in_specs=[
            pl.BlockSpec((k, block), lambda i: (0, i)),
            pl.BlockSpec((n, k), lambda i: (0, 0)),
            pl.BlockSpec((n,), lambda i: (0,)),
        ],
        out_specs=pl.BlockSpec((n, block), lambda i: (0, i)),
        interpret=interpret,
        compiler_params=compiler_params,
    )(x, kernel.T.astype(x.dtype), bias.astype(F32))


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5))
def _dense_elu_kernel(x, kernel, bias, block, num_warps, interpret):
    return _fwd(x, kernel, bias, block, num_warps, interpret)[0]


def _fwd(x, kernel, bias, block, num_warps, interpret):
    y = _pallas(x, kernel, bias, block, num_warps, interpret)
    return y, (x, kernel, bias, y)


def _bwd(block, num_warps, interpret, res, g):
    from jaxnav.agents.networks import _dense_cm, _elu_bwd  # networks imports this module

    x, kernel, bias, y = res
    # XLA's backward: `networks.elu`'s (the derivative from y), then the VJP of the affine map
    # as `networks.Dense` lowers it (its recomputed forward is dead code, removed by XLA).
    _, vjp = jax.vjp(_dense_cm, x, kernel, bias)
    return vjp(*_elu_bwd(y, g))


_dense_elu_kernel.defvjp(_fwd, _bwd)


def dense_elu(
    x: jax.Array,
    kernel: jax.Array,
    bias: jax.Array,
    *,
    block: int = BLOCK,
    num_warps: int = NUM_WARPS,
    interpret: bool = False,
) -> jax.Array:
    """elu(kernel^T x + bias) of channel-major x [K, M] (kernel [K, N], bias [N]) -> [N, M] in
    x's dtype, by the kernel (where `fits`; `interpret` runs it off the GPU)."""
    (k, m), n = x.shape, kernel.shape[1]
    if not fits(k, n, m, block):
        raise ValueError(
            f"dense_elu needs K, N powers of two in [16, 256] and M a multiple of {block}, got {k}, {n}, {m}"
        )
    return _dense_elu_kernel(x, kernel, bias, block, num_warps, interpret)


def runs(k: int, n: int, m: int) -> bool:
    """Whether `networks.Dense` fuses its ELU with this kernel for x [k, m] -> [n, m]: where it
    `fits`, on one GPU. Elsewhere it is the XLA lowering, the same function. With several
    devices the trainer splits the batch by sharding annotations, which XLA's partitioner cannot
    apply to a Pallas call (it would gather the whole batch onto every device)."""
    return fits(k, n, m) and jax.default_backend() == "gpu" and jax.device_count() == 1
