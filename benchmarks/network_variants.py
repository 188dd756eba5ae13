"""PPO-update throughput of encoder implementations of the same size (GPU layer choice).

    python -m benchmarks.network_variants [--batch 32768] [--reps 3]

For each variant: forward samples/s on the rollout batch and update samples/s (grad + Adam
over minibatches of --batch), median of --reps timed calls after a warm-up, compile time apart,
and the megabytes XLA's cost analysis counts for one minibatch's gradient (`grad_mb`). The update
runs near the card's memory bandwidth (RESULTS.md, session 72), but the count is a screen, not a
timing: this CPU's count ranks `folded` and `hybrid` apart where a GPU times them alike.
Variants: `shifted` (jaxnav's convs as shifted slices + matmul, f32), `shifted-bf16` (the same
in bfloat16), `folded` / `folded-bf16` (elevation folded into channels, each layer one matmul
over azimuth patches with a kernel-built structured weight), `hybrid` / `hybrid-bf16` (folded
standard convs, shifted depthwise convs), `bmm_cm` / `bmm_cm-bf16` (folded standard convs, the
separable layers channel-major, each depthwise conv a batched matmul per channel), `flax-conv`
(flax nn.Conv with feature_group_count for the depthwise layers), `mlp` (an MLP of about the same
parameter count: the ceiling). A variant named twice is timed twice (run-to-run spread).
A suffix `@K` takes each minibatch's gradient in K chunks (`ppo.grad_chunks=K`), e.g.
`bmm_cm-bf16@4`.
"""

from __future__ import annotations

import argparse

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from benchmarks.common import bytes_accessed, compile_and_time, device_name, median, print_table, versions, write_json
from jaxnav.agents import networks
from jaxnav.agents.networks import CONV_LAYOUT, ActorCritic, NetworkConfig, count_params
from jaxnav.agents.safe_ppo import PPOConfig, minibatch_grads


class FlaxConvEncoder(nn.Module):
    """The same layers with flax nn.Conv (circular azimuth padding by concatenation)."""

    cfg: NetworkConfig

    @nn.compact
    def __call__(self, scan):
        x = scan[..., None]
        for i, ((k, s), ch) in enumerate(zip(CONV_LAYOUT, self.cfg.conv_channels, strict=True)):
            ph = k[0] // 2
            x = jnp.concatenate([x[:, x.shape[1] - ph :], x, x[:, :ph]], axis=1)
            pad = ((0, 0), (k[1] // 2, k[1] // 2))
            if i >= 2 and self.cfg.dsc:
                x = nn.Conv(x.shape[-1], k, s, padding=pad, feature_group_count=x.shape[-1])(x)
                x = nn.Dense(ch)(x)
            else:
                x = nn.Conv(ch, k, s, padding=pad)(x)
            x = nn.elu(x)
        x = nn.Dense(self.cfg.embed_dim)(x.reshape(x.shape[0], -1))
        return nn.LayerNorm()(x)


class MLPActorCritic(nn.Module):
    @nn.compact
    def __call__(self, obs):
        h = obs
        for w in (448, 128, 64):
            h = nn.elu(nn.Dense(w)(h))
        z = nn.Dense(6)(h)
        a, b = jnp.split(nn.softplus(z) + 1.0, 2, axis=-1)
        from jaxnav.agents.distributions import Beta

        return Beta(a, b), nn.Dense(1)(h)[..., 0], nn.Dense(1)(h)[..., 0]


def make(variant: str):
    if variant == "mlp":
        return MLPActorCritic()
    if variant == "flax-conv":
        original = networks.LidarEncoder
        networks.LidarEncoder = FlaxConvEncoder  # ActorCritic looks the encoder up at call time
        net = ActorCritic(NetworkConfig())
        return _Patched(net, original)
    bf16 = variant.endswith("-bf16")
    cfg = NetworkConfig(compute_dtype="bfloat16" if bf16 else "float32", conv_impl=variant.removesuffix("-bf16"))
    return ActorCritic(cfg)


class _Patched:
    """Keeps the flax-conv encoder in place only while this variant runs."""

    def __init__(self, net, original):
        self.net, self.original = net, original

    def init(self, *a, **k):
        return self.net.init(*a, **k)

    def apply(self, *a, **k):
        return self.net.apply(*a, **k)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=32768, help="minibatch size")
    p.add_argument("--minibatches", type=int, default=8)
    p.add_argument("--reps", type=int, default=3)
    variants = [
        "shifted",
        "shifted-bf16",
        "folded",
        "folded-bf16",
        "hybrid",
        "hybrid-bf16",
        "bmm_cm-bf16",
        "flax-conv",
        "mlp",
    ]
    p.add_argument("--variants", nargs="+", default=variants)
    p.add_argument("--json", default=None)
    args = p.parse_args()
    print(f"device {device_name()}  versions {versions()}")
    rows = []
    opt = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(3e-4))
    for variant in args.variants:
        name, _, chunks = variant.partition("@")
        net = make(name)
        cfg = PPOConfig(
            num_envs=args.batch,
            unroll_length=args.minibatches,
            num_minibatches=args.minibatches,
            grad_chunks=int(chunks or 1),
        )
        params = net.init(jax.random.key(0), jnp.zeros((1, 157)))["params"]
        n = args.batch
        obs = jax.random.uniform(jax.random.key(1), (args.minibatches, n, 157))
        batch = dict(
            obs=obs,
            u=jnp.full((args.minibatches, n, 3), 0.4),
            log_prob=jnp.zeros((args.minibatches, n)),
            adv=jax.random.normal(jax.random.key(2), (args.minibatches, n)),
            cost_adv=jnp.zeros((args.minibatches, n)),
            target=jnp.ones((args.minibatches, n)),
            cost_target=jnp.zeros((args.minibatches, n)),
        )

        def forward(params, obs):
            return net.apply({"params": params}, obs)[1].sum()  # noqa: B023  (used within the iteration)

        def grad(params, b):
            return minibatch_grads(params, net, b, jnp.asarray(0.1), cfg)[0]  # noqa: B023

        def update(params, batch):
            def mb(carry, b):
                p, s = carry
                u, s = opt.update(grad(p, b), s, p)
                return (optax.apply_updates(p, u), s), None

            (params, _), _ = jax.lax.scan(mb, (params, opt.init(params)), batch)
            return params

        fc, ft = compile_and_time(forward, (params, obs[0]), args.reps)
        uc, ut = compile_and_time(update, (params, batch), args.reps)
        grad_bytes = bytes_accessed(grad, (params, jax.tree.map(lambda x: x[0], batch)))
        row = dict(
            variant=variant,
            params=count_params(params),
            fwd_compile_s=fc,
            fwd_samples_per_s=n / median(ft),
            upd_compile_s=uc,
            upd_samples_per_s=n * args.minibatches / median(ut),
        )
        if grad_bytes is not None:  # one minibatch's gradient, as XLA counts its bytes
            # XLA's cost analysis counts a loop's body once: with @K, one chunk's, so times K.
            row["grad_mb"] = grad_bytes * cfg.grad_chunks / 1e6
        if isinstance(net, _Patched):
            networks.LidarEncoder = net.original
        rows.append(row)
        print_table([row], list(row))
        write_json(args.json, args=vars(args), rows=rows)  # after every row: a timeout keeps the rest
    print()
    print_table(rows, list(rows[0]))


if __name__ == "__main__":
    main()
