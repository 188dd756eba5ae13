"""jaxnav's trainer beside brax's PPO on the same NavEnv, card, env count and batch shape.

    python -m benchmarks.vs_brax                                                # GPU
    python -m benchmarks.vs_brax --config configs/smoke.yaml --iterations 2     # CPU smoke

The default config is the paper's (`configs/paper.yaml`: its bfloat16 `bmm_cm` encoder and flat
Adam, the settings jaxnav trains with); `configs/ppo_dsc.yaml`, the Table I ablation row, keeps
the float32 `folded` encoder and per-leaf Adam and so measures a slower jaxnav (session 36).
Both run PPO without the cost term: `num_envs` envs, `unroll_length` steps per env per
iteration, `num_minibatches` minibatches and `update_epochs` epochs, from the same config.
brax (`brax.training.agents.ppo.train`, its own vmap/auto-reset/episode wrappers, evals
off) uses MLPs of about jaxnav's parameter count, or with `--brax-networks conv` jaxnav's own
encoder + trunk in each of its (separate) policy and value networks; its steps/s is the median of brax's own
`training/sps` over `--reps` epochs after two warm-up epochs: brax compiles its training epoch on the
first call and again on the second, which ran 3.4-58x slower than the epochs after it in the H100
runs kept in benchmarks/results/ (87x on a 2-core CPU). Until session 79 that second epoch was among the
timed ones: a median of four then averaged the two slower steady epochs, which put brax's figure up
to 0.8% low. jaxnav's is
`benchmarks.train_throughput`'s measure: the median of `--reps` compiled calls of
`--iterations` iterations after a warm-up, from staggered episode clocks so that the timed steps
reset envs as training does (since session 77; before, jaxnav's side timed almost no resets).
Reports both and the ratio jaxnav / brax.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import time

from benchmarks.common import device_name, median, print_table, versions, write_json
from benchmarks.train_throughput import measure
from jaxnav import config as config_lib
from jaxnav.agents.networks import NetworkConfig, shared_torso
from jaxnav.env import NavEnv

# brax compiles its training epoch on the first call and again on the second (module docstring).
BRAX_WARMUP_EPOCHS = 2


def _shim_device_put_replicated() -> None:
    """brax 0.14 still calls `jax.device_put_replicated`, which newer jax removed."""
    import jax
    import jax.numpy as jnp

    try:
        jax.device_put_replicated  # noqa: B018
    except AttributeError:

        def replicated(x, devices):
            return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)

        jax.device_put_replicated = replicated


def conv_ppo_networks(
    net_cfg: NetworkConfig,
    mlp_value: tuple[int, ...] | None,
    observation_size,
    action_size: int,
    preprocess_observations_fn=lambda x, _: x,
):
    """brax `PPONetworks` built from jaxnav's own layers: the policy (and, unless `mlp_value`
    names brax MLP sizes for it, the value network) is the paper's LiDAR encoder + state
    embedding + trunk (`networks.shared_torso`, same lowering and dtype) with one dense head.
    brax's networks share nothing, so each holds its own encoder."""
    import flax.linen as nn
    import jax.numpy as jnp
    from brax.training import distribution, networks
    from brax.training.agents.ppo import networks as ppo_networks

    class TorsoHead(nn.Module):
        out: int

        @nn.compact
        def __call__(self, obs):
            return nn.Dense(self.out, name="head")(shared_torso(net_cfg, obs))

    dist = distribution.NormalTanhDistribution(event_size=action_size)
    dummy = jnp.zeros((1, *observation_size))

    def network(module, squeeze: bool):
        def apply(processor_params, params, obs):
            # brax's loss passes [batch, unroll, obs]: the encoder carries leading axes through.
            y = module.apply(params, preprocess_observations_fn(obs, processor_params))
            return y[..., 0] if squeeze else y

        return networks.FeedForwardNetwork(init=lambda key: module.init(key, dummy), apply=apply)

    if mlp_value is None:
        value = network(TorsoHead(1), squeeze=True)
    else:
        value = networks.make_value_network(
            observation_size, preprocess_observations_fn, hidden_layer_sizes=mlp_value, activation=nn.swish
        )
    return ppo_networks.PPONetworks(
        policy_network=network(TorsoHead(dist.param_size), squeeze=False),
        value_network=value,
        parametric_action_distribution=dist,
    )


def brax_sps(
    cfg: config_lib.TrainConfig, iterations: int, reps: int, hidden: tuple[int, ...], network: str = "mlp"
) -> dict:
    """brax's PPO steps/s over `reps` epochs of `iterations` iterations, after `BRAX_WARMUP_EPOCHS`;
    `network`: "mlp" (brax's MLPs of sizes `hidden`), "conv" (jaxnav's encoder + trunk in both
    policy and value network) or "conv-policy" (that policy, a brax MLP value network of sizes
    `hidden`)."""
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    _shim_device_put_replicated()
    p = cfg.ppo
    env = NavEnv(cfg.env)
    steps_per_iteration = p.num_envs * p.unroll_length
    sps: list[float] = []
    t_first: list[float] = []

    def progress(step, metrics):
        sps.append(float(metrics["training/sps"]))
        t_first.append(time.perf_counter())

    if network == "mlp":
        factory = functools.partial(
            ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=hidden, value_hidden_layer_sizes=hidden
        )
    else:
        factory = functools.partial(conv_ppo_networks, cfg.network, hidden if network == "conv-policy" else None)
    epochs = BRAX_WARMUP_EPOCHS + reps
    t0 = time.perf_counter()
    _, params, _ = ppo.train(
        environment=env,
        num_timesteps=epochs * iterations * steps_per_iteration,
        num_evals=epochs + 1,  # brax trains num_evals - 1 epochs (the initial eval is off)
        run_evals=False,
        episode_length=cfg.env.max_episode_steps,
        num_envs=p.num_envs,
        unroll_length=p.unroll_length,
        batch_size=p.num_envs // p.num_minibatches,
        num_minibatches=p.num_minibatches,
        num_updates_per_batch=p.update_epochs,
        learning_rate=p.learning_rate,
        entropy_cost=p.entropy_coef,
        discounting=p.gamma,
        gae_lambda=p.gae_lambda,
        clipping_epsilon=p.clip_eps,
        max_grad_norm=p.max_grad_norm,
        reward_scaling=p.reward_scale,
        network_factory=factory,
        seed=cfg.seed,
        progress_fn=progress,
    )
    import jax

    n_params = sum(x.size for x in jax.tree.leaves((params[1], params[2])))
    if len(sps) != epochs:
        raise RuntimeError(f"brax ran {len(sps)} epochs, asked for {epochs}")
    timed = sps[BRAX_WARMUP_EPOCHS:]
    return dict(
        trainer="brax ppo",
        network=network,
        params=int(n_params),
        first_epoch_incl_compile_s=t_first[0] - t0,  # len(sps) == epochs >= 3, checked above
        warmup_s=t_first[BRAX_WARMUP_EPOCHS - 1] - t0,  # brax's setup and both compiling epochs
        steps_per_s=median(timed),
        sps_epochs=sps,
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--iterations", type=int, default=5, help="iterations per timed call / brax epoch")
    p.add_argument("--reps", type=int, default=3, help="timed repetitions (brax: epochs after its two warm-up epochs)")
    p.add_argument("--brax-hidden", type=int, nargs="+", default=[256, 128, 64])
    p.add_argument(
        "--brax-networks",
        nargs="+",
        default=["mlp"],
        choices=["mlp", "conv", "conv-policy"],
        help="brax's networks, one run each: its MLPs, jaxnav's encoder + trunk in policy and value "
        "network, or in the policy only (value: brax MLP)",
    )
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    if args.reps < 1 or args.iterations < 1:
        p.error(f"--reps and --iterations must be >= 1, got {args.reps} and {args.iterations}")
    print(f"device {device_name()}  versions {versions()}")
    # Both trainers step the same env: brax vmaps NavEnv.step, which would remake the LiDAR's
    # candidate lists per env every step (VecNavEnv remakes them batch-wide, when due), so the
    # lists are off for both unless an override turns them back on.
    cfg = config_lib.load(args.config, ["env.lidar.candidates=0", *args.overrides])
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, safe=False))
    ours = dict(trainer="jaxnav", **measure(cfg, args.iterations, args.reps))
    print_table([ours], ["trainer", "params", "compile_s", "steps_per_s"])
    ours["network"] = cfg.network.encoder
    rows = [ours]
    for network in args.brax_networks:
        theirs = brax_sps(cfg, args.iterations, args.reps, tuple(args.brax_hidden), network)
        theirs["ratio"] = ours["steps_per_s"] / theirs["steps_per_s"]
        print_table([theirs], ["trainer", "network", "params", "first_epoch_incl_compile_s", "steps_per_s"])
        rows.append(theirs)
    print()
    print_table(rows, ["trainer", "network", "params", "steps_per_s", "ratio"])
    print(
        f"ratio = jaxnav / brax steps/s  (num_envs {cfg.ppo.num_envs}, unroll {cfg.ppo.unroll_length}, "
        f"{cfg.ppo.num_minibatches} minibatches x {cfg.ppo.update_epochs} epochs)"
    )
    write_json(
        args.json,
        config=args.config,
        overrides=args.overrides,
        rows=rows,
        ratio=rows[1]["ratio"] if len(rows) > 1 else None,
    )


if __name__ == "__main__":
    main()
