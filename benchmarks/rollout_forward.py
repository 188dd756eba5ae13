"""The rollout's policy forward, XLA's lowering against the fused Pallas encoder (GPU choice).

    python -m benchmarks.rollout_forward [--config configs/paper.yaml] [--batch 8192] [--steps 32]
        [--variants xla pallas pallas:b32 pallas:b32:w8] [key=value ...]

Each variant runs what one rollout step asks of the network, `--steps` times in a `lax.scan`
(the observations change every step): the ActorCritic forward, a Beta sample and its
log-density. `pallas[:bN][:wM]` sets the fused kernel's samples per program and Triton warps.
Before timing, every Pallas variant's outputs are compared on this device with XLA's float32
lowering and with XLA's lowering at the config's compute dtype (max abs differences of the
pre-LayerNorm embedding, the log-density and the value). Prints compile time and samples/s
(median of --reps timed calls after a warm-up).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import traceback

import jax
import jax.numpy as jnp

from benchmarks.common import compile_and_time, device_name, median, print_table, versions, write_json
from jaxnav.agents import fused_encoder
from jaxnav.agents.networks import ActorCritic, LidarEncoder, NetworkConfig
from jaxnav.config import load


def _parse(variant: str) -> tuple[bool, int, int]:
    parts = variant.split(":")
    if parts[0] not in ("xla", "pallas"):
        raise SystemExit(f"unknown variant {variant!r}: xla or pallas[:bN][:wM]")
    opts = {p[0]: int(p[1:]) for p in parts[1:]}
    return parts[0] == "pallas", opts.get("b", 16), opts.get("w", 4)


def _embedding(cfg: NetworkConfig, params, scan, fused: bool):
    if fused:
        return fused_encoder.encoder_embedding(params, scan, cfg)
    _, st = LidarEncoder(cfg).apply({"params": params}, scan, capture_intermediates=True, mutable=["intermediates"])
    return st["intermediates"]["embed"]["__call__"][0].astype(jnp.float32)


def _errors(net: ActorCritic, act_net: ActorCritic, params, obs) -> dict[str, float]:
    """Max abs differences of the fused kernel's outputs from XLA's, on this device."""
    cfg = net.cfg
    f32 = dataclasses.replace(cfg, compute_dtype="float32", rollout_encoder="xla")
    scan = obs[:, 13:].reshape(-1, 36, 4)
    ref32 = jax.jit(lambda p, s: _embedding(f32, p, s, False))(params["encoder"], scan)
    ref = jax.jit(lambda p, s: _embedding(cfg, p, s, False))(params["encoder"], scan)
    t0 = time.perf_counter()
    got = jax.block_until_ready(jax.jit(lambda p, s: _embedding(cfg, p, s, True))(params["encoder"], scan))
    compile_s = time.perf_counter() - t0
    u = jnp.full((obs.shape[0], 3), 0.4)
    d_ref, v_ref, _ = jax.jit(net.apply)({"params": params}, obs)
    d_got, v_got, _ = jax.jit(act_net.apply)({"params": params}, obs)
    return dict(
        kernel_compile_s=compile_s,
        emb_err_vs_f32=float(jnp.abs(got - ref32).max()),
        emb_err_vs_xla=float(jnp.abs(got - ref).max()),
        xla_err_vs_f32=float(jnp.abs(ref - ref32).max()),
        logp_err=float(jnp.abs(d_got.log_prob(u) - d_ref.log_prob(u)).max()),
        value_err=float(jnp.abs(v_got - v_ref).max()),
    )


def _rollout_forward(act_net: ActorCritic, steps: int):
    def run(params, obs, key):
        def step(acc, t):
            dist, value, cost = act_net.apply({"params": params}, obs + 1e-3 * t)
            a = dist.sample(jax.random.fold_in(key, t.astype(jnp.int32)))
            return acc + dist.log_prob(a).sum() + value.sum() + cost.sum(), None

        return jax.lax.scan(step, jnp.zeros(()), jnp.arange(steps, dtype=jnp.float32))[0]

    return run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--batch", type=int, default=8192)
    p.add_argument("--steps", type=int, default=32)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--variants", nargs="+", default=["xla", "pallas", "pallas:b32", "xla"])
    p.add_argument("--no-check", action="store_true", help="skip the comparison with XLA (one compile less)")
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    cfg = load(args.config, args.overrides).network
    print(f"device {device_name()}  versions {versions()}  network {cfg}")
    net = ActorCritic(cfg)
    params = net.init(jax.random.key(0), jnp.zeros((1, 157)))["params"]
    obs = jax.random.uniform(jax.random.key(1), (args.batch, 157))
    rows = []
    for variant in args.variants:
        fused, block, warps = _parse(variant)
        fused_encoder.BLOCK, fused_encoder.NUM_WARPS = block, warps
        act_net = net.clone(fused_encoder=fused)
        row = dict(variant=variant)
        try:  # a variant the GPU compiler refuses is reported, and the others still run
            row.update(_errors(net, act_net, params, obs) if fused and not args.no_check else {})
            c, t = compile_and_time(_rollout_forward(act_net, args.steps), (params, obs, jax.random.key(2)), args.reps)
        except Exception:  # noqa: BLE001
            traceback.print_exc()
            row["error"] = traceback.format_exc(limit=1).strip().splitlines()[-1][:200]
            rows.append(row)
            continue
        row.update(compile_s=c, ms_per_rollout=1e3 * median(t), samples_per_s=args.batch * args.steps / median(t))
        rows.append(row)
        print_table([row], list(row))
        write_json(args.json, args=vars(args), rows=rows)
    print()
    cols = ["variant", "compile_s", "ms_per_rollout", "samples_per_s"]
    print_table([r for r in rows if "error" not in r], cols)


if __name__ == "__main__":
    main()
