"""The paper network's gradient with `networks.elu` (backward from the output) against
`jax.nn.elu`'s autodiff: what the backward keeps, what the compiled gradient moves, its time.

    python -m benchmarks.elu_backward --batch 4096            # CPU (session 65)
    python -m benchmarks.elu_backward --batch 32768           # GPU: one update minibatch

For each ELU: the residual bytes autodiff keeps for the backward (`jax.vjp`'s closure, traced
only), XLA's cost analysis of the compiled gradient (bytes accessed, FLOPs), its temp memory, and
ms per call (median of --reps after a warm-up). The loss is a PPO-like scalar of every output
(Beta log-density of fixed actions, both values). The gradients are compared too: they must be
the same (RESULTS.md session 65).
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import device_name, median, print_table, time_calls, versions, write_json
from jaxnav import config as config_lib
from jaxnav.agents import networks

COLUMNS = ["elu", "residual_mb", "bytes_accessed_mb", "gflops", "temp_mb", "compile_s", "ms_per_call"]


def measure(cfg: config_lib.TrainConfig, batch: int, reps: int, name: str, elu) -> tuple[dict, list]:
    networks.ACTIVATIONS["elu"] = elu  # looked up when the network is traced
    net, init = networks.make_network(cfg.network)
    params = init(jax.random.key(0))
    obs = jax.random.uniform(jax.random.key(1), (batch, 157))
    u = jax.random.uniform(jax.random.key(2), (batch, 3), minval=0.05, maxval=0.95)

    def loss(p, obs):
        dist, v, c = net.apply({"params": p}, obs)
        return -dist.log_prob(u).mean() + (v**2).mean() + (c**2).mean()

    residuals = jax.eval_shape(lambda p: jax.vjp(functools.partial(loss, obs=obs), p)[1], params)
    t0 = time.perf_counter()
    compiled = jax.jit(jax.grad(loss)).lower(params, obs).compile()
    compile_s = time.perf_counter() - t0
    grads = jax.block_until_ready(compiled(params, obs))  # the warm-up, kept for the comparison
    times = time_calls(compiled, (params, obs), reps)
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    row = dict(
        elu=name,
        residual_mb=sum(r.size * r.dtype.itemsize for r in jax.tree.leaves(residuals)) / 1e6,
        bytes_accessed_mb=cost.get("bytes accessed", 0.0) / 1e6,
        gflops=cost.get("flops", 0.0) / 1e9,
        temp_mb=compiled.memory_analysis().temp_size_in_bytes / 1e6,
        compile_s=compile_s,
        ms_per_call=1e3 * median(times),
        times_s=times,
    )
    return row, jax.tree.leaves(grads)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    print(f"device {device_name()}  versions {versions()}")
    cfg = config_lib.load(args.config, args.overrides)
    ours, g_ours = measure(cfg, args.batch, args.reps, "networks.elu", networks.elu)
    theirs, g_theirs = measure(cfg, args.batch, args.reps, "jax.nn.elu", jax.nn.elu)
    networks.ACTIVATIONS["elu"] = networks.elu
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(g_ours, g_theirs, strict=True))
    scale = max(float(jnp.max(jnp.abs(b))) for b in g_theirs)
    print_table([ours, theirs], COLUMNS)
    print(f"batch {args.batch}; gradients: max |difference| {diff:.3g} (max |gradient| {scale:.3g})")
    write_json(
        args.json,
        config=args.config,
        overrides=args.overrides,
        batch=args.batch,
        rows=[ours, theirs],
        max_grad_difference=diff,
        max_grad=scale,
        same_gradients=bool(np.isclose(diff, 0.0)),
    )


if __name__ == "__main__":
    main()
