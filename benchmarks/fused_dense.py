"""The separable layers' pointwise conv + bias + ELU: XLA's lowering against the fused Pallas
kernel (`jaxnav.agents.fused_dense`) at several block sizes, forward and forward + backward.

    python -m benchmarks.fused_dense --batch 32768 --json $OUT/fused_dense.json   # GPU
    python -m benchmarks.fused_dense --batch 256 --calls 3 --variants xla pallas:128:4 --interpret

Shapes are the paper network's at one update minibatch of --batch samples: dsc3's pointwise conv
([64, batch * 18] -> [128, ...]) and dsc4's ([128, batch * 3] -> [128, ...]), bfloat16. A
variant is `xla` or `pallas:BLOCK:WARPS`. Each timing is --calls calls issued back to back (one
call is tens of microseconds, near the dispatch cost), over their count, the median of --reps.
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp

from benchmarks.common import device_name, median, print_table, write_json
from jaxnav.agents import fused_dense
from jaxnav.agents.networks import _dense_cm, elu

COLUMNS = ["layer", "variant", "compile_s", "fwd_us", "fwd_bwd_us", "fwd_gb_per_s", "max_err_vs_xla"]
LAYERS = {"dsc3_pointwise": (64, 128, 18), "dsc4_pointwise": (128, 128, 3)}  # K, N, grid cells


def _layer(variant: str, interpret: bool):
    if variant == "xla":
        # XLA's lowering, as `networks.Dense` computes it without the kernel (not `Dense` itself,
        # which on one GPU is the kernel: session 81's first run timed the kernel as "xla").
        return lambda x, kernel, bias: elu(_dense_cm(x, kernel, bias))
    _, block, warps = variant.split(":")
    return functools.partial(fused_dense.dense_elu, block=int(block), num_warps=int(warps), interpret=interpret)


def _per_call(fn, args, calls: int, reps: int) -> float:
    out = jax.block_until_ready(fn(*args))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(calls):
            out = fn(*args)
        jax.block_until_ready(out)
        times.append((time.perf_counter() - t0) / calls)
    return median(times)


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=32768)
    variants = ["xla", "pallas:64:4", "pallas:128:4", "pallas:128:8", "pallas:256:8"]
    ap.add_argument("--variants", nargs="+", default=variants)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--interpret", action="store_true", help="run the kernel in Pallas's interpreter (CPU)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    print(device_name(), jax.__version__)
    rows = []
    for name, (k, n, cells) in LAYERS.items():
        m = args.batch * cells
        kx, kw, kg = jax.random.split(jax.random.key(0), 3)
        x = jax.random.normal(kx, (k, m), jnp.float32).astype(jnp.bfloat16)
        kernel = jax.random.normal(kw, (k, n)) / k**0.5
        bias = jnp.zeros((n,))
        g = jax.random.normal(kg, (n, m)).astype(jnp.bfloat16)
        ref = None
        for variant in args.variants:
            layer = _layer(variant, args.interpret)
            if variant != "xla" and not fused_dense.fits(k, n, m, int(variant.split(":")[1])):
                continue
            t0 = time.perf_counter()
            fwd = jax.jit(layer).lower(x, kernel, bias).compile()
            bwd = jax.jit(lambda x, w, b, g, f=layer: jax.vjp(f, x, w, b)[1](g)).lower(x, kernel, bias, g).compile()
            compile_s = time.perf_counter() - t0
            y = fwd(x, kernel, bias).astype(jnp.float32)
            ref = y if variant == "xla" else ref
            t_fwd = _per_call(fwd, (x, kernel, bias), args.calls, args.reps)
            t_all = _per_call(bwd, (x, kernel, bias, g), args.calls, args.reps)
            rows.append(
                dict(
                    layer=name,
                    variant=variant,
                    compile_s=compile_s,
                    fwd_us=t_fwd * 1e6,
                    fwd_bwd_us=t_all * 1e6,  # jax.vjp runs the forward for its residuals
                    fwd_gb_per_s=(x.nbytes + n * m * 2) / t_fwd / 1e9,  # x read, y written
                    max_err_vs_xla=None if ref is None else float(jnp.max(jnp.abs(y - ref))),
                )
            )
            print_table(rows[-1:], COLUMNS)
    print()
    print_table(rows, COLUMNS)
    write_json(args.json, batch=args.batch, calls=args.calls, reps=args.reps, rows=rows)
    return rows


if __name__ == "__main__":
    main()
