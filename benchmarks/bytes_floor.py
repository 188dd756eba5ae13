"""The fewest bytes one PPO gradient step can move through the LiDAR encoder, layer by layer.

    python -m benchmarks.bytes_floor                          # configs/paper.yaml's network
    python -m benchmarks.bytes_floor --measured-gb 259 --gb-per-s 2666

A floor, not a prediction: each activation is written once in the forward and read once by the
next layer; in the backward each layer reads its output's gradient, its output (for the
activation's derivative, where one follows), and its input (for the weight gradient) once each,
and writes its input's gradient once (none for the first layer: the observation needs none).
Patches, pre-activations, transposes and gradients of pre-activations never reach memory; weights
(tens of kB) are not counted. Today's XLA program materialises all of those: `profile_kernels`
measures its bytes, and the ratio to this floor says how much fusion could still save.
"""

from __future__ import annotations

import argparse
import math

import jax.numpy as jnp

from benchmarks.common import print_table, write_json
from jaxnav import config as config_lib
from jaxnav.agents.networks import CONV_LAYOUT, NetworkConfig


def layers(cfg: NetworkConfig, grid: tuple[int, int] = (36, 4)) -> list[dict]:
    """The encoder's layers as (name, input and output values per sample, activation after)."""
    (az, el), c = grid, 1
    rows = []
    for i, ((_, (sa, se)), ch) in enumerate(zip(CONV_LAYOUT, cfg.conv_channels, strict=True)):
        x = az * el * c
        az, el = math.ceil(az / sa), math.ceil(el / se)
        if i >= 2 and cfg.dsc:
            rows.append(dict(layer=f"dsc{i + 1}_depthwise", x=x, y=az * el * c, act=False))
            rows.append(dict(layer=f"dsc{i + 1}_pointwise", x=az * el * c, y=az * el * ch, act=True))
        else:
            rows.append(dict(layer=f"conv{i + 1}", x=x, y=az * el * ch, act=True))
        c = ch
    rows.append(dict(layer="embed", x=az * el * c, y=cfg.embed_dim, act=False))  # LayerNorm follows
    return rows


def floor_bytes(cfg: NetworkConfig) -> list[dict]:
    """Per layer: the forward's and the backward's fewest bytes per sample (compute dtype)."""
    size = jnp.dtype(cfg.compute_dtype).itemsize
    out = []
    for i, r in enumerate(layers(cfg)):
        fwd = r["x"] + r["y"]
        bwd = r["y"] + (r["y"] if r["act"] else 0) + r["x"] + (r["x"] if i else 0)
        out.append(dict(r, fwd_bytes=fwd * size, bwd_bytes=bwd * size, residual_bytes=r["y"] * size))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--measured-gb", type=float, default=None, help="the update's GB per iteration (profile_kernels)")
    p.add_argument("--gb-per-s", type=float, default=None, help="a bandwidth to turn bytes into ms")
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = p.parse_args()
    cfg = config_lib.load(args.config, args.overrides)
    samples = cfg.ppo.batch_size * cfg.ppo.update_epochs  # sample-gradients per iteration
    rows = floor_bytes(cfg.network)
    print_table(rows, ["layer", "x", "y", "act", "fwd_bytes", "bwd_bytes", "residual_bytes"])
    total = sum(r["fwd_bytes"] + r["bwd_bytes"] for r in rows)
    summary = dict(
        floor_kb_per_sample=total / 1e3,
        forward_floor_kb=sum(r["fwd_bytes"] for r in rows) / 1e3,
        residual_kb=sum(r["residual_bytes"] for r in rows) / 1e3,
        floor_gb_per_iteration=total * samples / 1e9,
    )
    if args.measured_gb:
        summary["measured_kb_per_sample"] = args.measured_gb * 1e9 / samples / 1e3
        summary["measured_over_floor"] = args.measured_gb / summary["floor_gb_per_iteration"]
    if args.gb_per_s:
        summary["floor_ms_per_iteration"] = summary["floor_gb_per_iteration"] / args.gb_per_s * 1e3
    print()
    print_table([summary], list(summary))
    if args.json:
        write_json(args.json, config=args.config, overrides=args.overrides, rows=rows, summary=summary, samples=samples)


if __name__ == "__main__":
    main()
