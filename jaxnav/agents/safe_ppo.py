"""Safe PPO (PPO-Lagrangian) compiled with the environment as one `lax.scan` over iterations.

The skeleton is PureJaxRL's nesting of scans: rollout scan over time, reverse GAE scan, epoch
scan, minibatch scan. Cost is a second reward stream with its own critic and GAE; the policy
ascends A_R - lambda * A_C and lambda takes one dual step per iteration. `safe=False` leaves
lambda at 0 and the cost critic untrained: the same code is plain PPO.

Shapes: T = unroll_length, B = num_envs, D = obs size (157).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.envs.base import State
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxnav.agents.distributions import SAMPLERS, Beta, to_action
from jaxnav.agents.networks import ActorCritic
from jaxnav.configlib import ConfigError, param, validate
from jaxnav.vec_env import VecNavEnv


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO-Lagrangian hyper-parameters."""

    num_envs: int = param(4096, lo=1)
    unroll_length: int = param(32, lo=1, doc="env steps per env per iteration (T)")
    num_minibatches: int = param(8, lo=1)
    update_epochs: int = param(4, lo=1)
    learning_rate: float = param(3e-4, lo=0.0, lo_open=True)
    anneal_lr: bool = param(True, doc="linear decay to 0 over the run")
    gamma: float = param(0.99, lo=0.0, hi=1.0)
    gae_lambda: float = param(0.95, lo=0.0, hi=1.0)
    clip_eps: float = param(0.2, lo=0.0, lo_open=True)
    value_coef: float = param(0.5, lo=0.0)
    cost_value_coef: float = param(0.5, lo=0.0)
    entropy_coef: float = param(0.01, lo=0.0, doc="0.001 let the Beta collapse to a constant action")
    max_grad_norm: float = param(0.5, lo=0.0, lo_open=True)
    # Adam over one raveled parameter vector (optax.flatten): a few large kernels instead of a
    # few per parameter leaf. Same arithmetic; the optimizer state is then one vector.
    flat_optimizer: bool = param(False)
    # How the rollout draws its Beta actions: "jax" (jax.random.beta) or "loopless", with no
    # data-dependent loop (distributions.loopless_log_gamma says why and how).
    beta_sampler: str = param("jax", choices=SAMPLERS)
    reward_scale: float = param(0.1, lo=0.0, lo_open=True, doc="rewards are scaled before GAE")
    normalize_advantage: bool = param(True)
    # Each minibatch's gradient taken as the mean over this many equal chunks of it, one after
    # another (a scan): the same gradient (every loss term is a mean over samples, and the
    # advantages are standardised over the whole minibatch first) in less memory. Slower: on
    # one H100, 4 chunks ran training 0.74x with 0.66x the peak memory (RESULTS.md, session 74).
    grad_chunks: int = param(1, lo=1, doc="chunks per minibatch gradient (must divide the minibatch)")
    safe: bool = param(True, doc="PPO-Lagrangian; False is plain PPO")
    lambda_init: float = param(0.0, lo=0.0)
    # 0.05: lambda rises ~4e-4 per iteration at 300 obstacles. 0.2 (tried with lambda_h = 5)
    # held the cost at the limit but the policy got more timid (more timeouts at 300).
    lambda_lr: float = param(0.05, lo=0.0, doc="eta of the dual step")
    # The paper gives no d_limit. At 0.05 the measured cost per step of the paper config
    # (0.012-0.04) never exceeded it and lambda stayed 0 for a whole curriculum run; at 0.02 it
    # binds from 200 obstacles on and halved the collisions at 300 (results/paper/README.md).
    cost_limit: float = param(0.02, lo=0.0, doc="d_limit on the mean per-step cost")

    def __post_init__(self) -> None:
        validate(self)
        batch = self.num_envs * self.unroll_length
        if batch % self.num_minibatches:
            raise ConfigError(
                f"PPOConfig.num_minibatches={self.num_minibatches} must divide num_envs * unroll_length = {batch}"
            )
        if (batch // self.num_minibatches) % self.grad_chunks:
            raise ConfigError(
                f"PPOConfig.grad_chunks={self.grad_chunks} must divide the minibatch size "
                f"num_envs * unroll_length / num_minibatches = {batch // self.num_minibatches}"
            )

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.unroll_length


class Transition(NamedTuple):
    """One rollout step for every env: fields are [B, ...] (stacked to [T, B, ...])."""

    obs: jax.Array  # [B, D]
    u: jax.Array  # [B, 3] Beta sample in (0, 1)
    log_prob: jax.Array
    value: jax.Array
    cost_value: jax.Array
    reward: jax.Array  # scaled
    cost: jax.Array
    next_value: jax.Array  # V(s_{t+1}) of the step's own next state (pre-reset)
    next_cost_value: jax.Array
    terminated: jax.Array  # episode ended by success / collision / abnormal: no bootstrap
    done: jax.Array  # terminated or truncated: advantage does not cross it


@struct.dataclass
class EpisodeAcc:
    """Running per-env sums of the episodes in progress, [B] each."""

    ret: jax.Array
    cost: jax.Array
    length: jax.Array


@struct.dataclass
class TrainState:
    params: Any
    opt_state: Any
    lagrange: jax.Array
    env_state: State
    episode: EpisodeAcc
    rng: jax.Array
    iteration: jax.Array
    stage: jax.Array


def compute_gae(
    reward: jax.Array,
    value: jax.Array,
    next_value: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """Advantages and value targets, [T, B] each.

    delta_t = r_t + gamma (1 - terminated_t) V(s'_t) - V(s_t), where s'_t is the state the
    step reached (so truncation bootstraps from the real last state, not the reset one), and
    A_t = delta_t + gamma lam (1 - done_t) A_{t+1}.
    """
    delta = reward + gamma * (1.0 - terminated) * next_value - value

    def back(carry, x):
        d, nd = x
        adv = d + gamma * lam * nd * carry
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros_like(value[0]), (delta, 1.0 - done), reverse=True)
    return adv, adv + value


def dual_update(lagrange: jax.Array, mean_cost: jax.Array, cfg: PPOConfig) -> jax.Array:
    """lambda <- relu(lambda + eta (mean cost - d_limit))."""
    return jax.nn.relu(lagrange + cfg.lambda_lr * (mean_cost - cfg.cost_limit))


def _standardize(x: jax.Array) -> jax.Array:
    return (x - x.mean()) / (x.std() + 1e-8)


def ppo_loss(
    params: Any, net: ActorCritic, batch: dict[str, jax.Array], lagrange: jax.Array, cfg: PPOConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Clipped surrogate on A_R - lambda A_C (over 1 + lambda), value losses, entropy bonus.

    batch: obs [N, D], u [N, 3], log_prob, adv, cost_adv, target, cost_target [N]. The advantages
    are taken as given: `minibatch_grads` standardises them over the minibatch first.
    """
    dist, value, cost_value = net.apply({"params": params}, batch["obs"])
    log_ratio = dist.log_prob(batch["u"]) - batch["log_prob"]
    ratio = jnp.exp(log_ratio)
    adv, cost_adv = batch["adv"], batch["cost_adv"]
    if cfg.safe:
        adv = (adv - lagrange * cost_adv) / (1.0 + lagrange)
    clipped = jnp.clip(ratio, 1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps)
    policy_loss = -jnp.mean(jnp.minimum(ratio * adv, clipped * adv))
    value_loss = 0.5 * jnp.mean((value - batch["target"]) ** 2)
    cost_value_loss = 0.5 * jnp.mean((cost_value - batch["cost_target"]) ** 2)
    entropy = jnp.mean(dist.entropy())
    total = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
    if cfg.safe:
        total = total + cfg.cost_value_coef * cost_value_loss
    aux = {
        "loss": total,
        "policy_loss": policy_loss,
        "value_loss": value_loss,
        "cost_value_loss": cost_value_loss,
        "entropy": entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_fraction": jnp.mean(jnp.abs(ratio - 1.0) > cfg.clip_eps),
    }
    return total, aux


def minibatch_grads(
    params: Any, net: ActorCritic, batch: dict[str, jax.Array], lagrange: jax.Array, cfg: PPOConfig
) -> tuple[Any, dict[str, jax.Array]]:
    """Gradient of `ppo_loss` over one minibatch, and its aux, the advantages standardised over
    the whole minibatch (`normalize_advantage`). With `cfg.grad_chunks` > 1, the mean of the
    chunks' gradients and aux (equal in exact arithmetic: each is a mean over samples, and the
    chunks are of equal size)."""
    if cfg.normalize_advantage:  # data, not params: outside the gradient, before any chunking
        batch = {**batch, "adv": _standardize(batch["adv"]), "cost_adv": _standardize(batch["cost_adv"])}
    grad = jax.grad(ppo_loss, has_aux=True)
    k = cfg.grad_chunks
    if k == 1:
        return grad(params, net, batch, lagrange, cfg)
    chunks = jax.tree.map(lambda x: x.reshape(k, x.shape[0] // k, *x.shape[1:]), batch)
    _, per_chunk = jax.lax.scan(lambda _, c: (None, grad(params, net, c, lagrange, cfg)), None, chunks)
    return jax.tree.map(lambda x: x.mean(0), per_chunk)


def make_optimizer(cfg: PPOConfig, total_updates: int) -> optax.GradientTransformation:
    lr = optax.linear_schedule(cfg.learning_rate, 0.0, max(total_updates, 1)) if cfg.anneal_lr else cfg.learning_rate
    opt = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr, eps=1e-5))
    return optax.flatten(opt) if cfg.flat_optimizer else opt


EPISODE_METRICS = ("success", "collision", "abnormal", "timeout")
# `VecNavEnv`'s flags of its batch-wide branches (vec_env.py), logged as fractions of steps.
BRANCH_FLAGS = ("lists_remade", "reset_overflow")


class Program(NamedTuple):
    """The compiled pieces of one training run. All are pure functions of their inputs."""

    init: Callable[[jax.Array], TrainState]
    iterate: Callable[[TrainState], tuple[TrainState, dict]]
    run: Callable[[TrainState, int], tuple[TrainState, dict]]  # `n` iterations in one scan
    train: Callable[[jax.Array], tuple[TrainState, dict]]
    policy: Callable[[Any, jax.Array], Beta]
    num_iterations: int
    mesh: Mesh
    # The two halves of an iteration, exposed for profiling (benchmarks/profile_split.py).
    rollout: Callable[[Any, Any, EpisodeAcc, jax.Array], tuple]  # params, env_state, episode, key
    update: Callable[[Any, Any, jax.Array, dict, jax.Array], tuple]  # params, opt, lambda, batch, key


SPLIT_FIELDS = ("env_state", "episode")  # the TrainState fields `init` splits over the "data" axis


def state_shardings(mesh: Mesh, state: TrainState) -> TrainState:
    """The shardings `Program.init` gives its state (of which `state` may be shapes alone): the
    `SPLIT_FIELDS` split over the mesh's "data" axis, the rest replicated."""
    split, whole = NamedSharding(mesh, PartitionSpec("data")), NamedSharding(mesh, PartitionSpec())

    def of(name: str):
        sharding = split if name in SPLIT_FIELDS else whole
        return jax.tree.map(lambda _: sharding, getattr(state, name))

    return state.replace(**{f.name: of(f.name) for f in dataclasses.fields(state)})


def data_mesh(devices=None) -> Mesh:
    """A 1-D mesh named "data" over `devices` (default: all of them)."""
    import numpy as np

    return Mesh(np.asarray(devices if devices is not None else jax.devices()), ("data",))


def make_program(
    cfg: PPOConfig,
    env: VecNavEnv,
    net: ActorCritic,
    init_params: Callable[[jax.Array], Any],
    num_iterations: int,
    mesh: Mesh | None = None,
) -> Program:
    """Build init / iterate / run / train for `num_iterations` iterations.

    Envs and the rollout batch are split over `mesh` (default: every local device); params,
    optimiser state and lambda are replicated, so gradient and cost means are global.
    """
    mesh = mesh or data_mesh()
    n_dev = mesh.devices.size
    if cfg.num_envs % n_dev:
        raise ConfigError(f"PPOConfig.num_envs={cfg.num_envs} must be a multiple of the {n_dev} devices")
    if env.num_envs != cfg.num_envs:
        raise ConfigError(f"env has {env.num_envs} envs, PPOConfig.num_envs={cfg.num_envs}")
    updates_per_iter = cfg.update_epochs * cfg.num_minibatches
    optimizer = make_optimizer(cfg, num_iterations * updates_per_iter)
    batch_sharding = NamedSharding(mesh, PartitionSpec("data"))

    def shard(tree):
        return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, batch_sharding), tree)

    def policy(params, obs):
        return net.apply({"params": params}, obs)

    def init(key: jax.Array) -> TrainState:
        k_param, k_env, k_run = jax.random.split(key, 3)
        params = init_params(k_param)
        zeros = jnp.zeros(cfg.num_envs)
        state = TrainState(
            params=params,
            opt_state=optimizer.init(params),
            lagrange=jnp.asarray(cfg.lambda_init if cfg.safe else 0.0, jnp.float32),
            env_state=env.reset(k_env),
            episode=EpisodeAcc(zeros, zeros, zeros),
            rng=k_run,
            iteration=jnp.zeros((), jnp.int32),
            stage=jnp.zeros((), jnp.int32),
        )
        # Typed and sharded as the chunks return it: no weak types (the chunk, compiled from these
        # shapes, then returns none either, so a function jitted on this state, such as the
        # checkpoint copies, is not traced again on a chunk's), and split by the one rule that
        # `train.state_like` reads.
        state = jax.tree.map(lambda x: x.astype(x.dtype) if jax.typeof(x).weak_type else x, state)
        return jax.lax.with_sharding_constraint(state, state_shardings(mesh, state))

    def rollout(params, env_state, episode, key):
        flags = [k for k in BRANCH_FLAGS if k in env_state.info]  # an env without them logs none

        def step(carry, k):
            env_state, ep, sums = carry
            k_act, _ = jax.random.split(k)
            obs = env_state.obs
            dist, value, cost_value = policy(params, obs)
            u = dist.sample(k_act, cfg.beta_sampler)
            nxt = env.step(env_state, to_action(u))
            m = nxt.metrics
            done = nxt.done
            truncated = done * nxt.info["truncation"]
            terminated = done - truncated
            # V of the pre-reset state is needed only where an episode was truncated (a
            # terminated one does not bootstrap; a running one's next value is the next
            # step's V(obs)): evaluate it for those few envs, not the whole batch.
            trunc_value, trunc_cost_value = truncated_values(params, nxt.info["final_obs"], truncated)
            ep_ret = ep.ret + nxt.reward
            ep_cost = ep.cost + nxt.info["cost"]
            ep_len = ep.length + 1.0
            sums = {
                **{k: sums[k] + jnp.mean(nxt.info[k]) for k in flags},
                "full_bootstrap": sums["full_bootstrap"] + bootstraps_all(truncated),
                "episodes": sums["episodes"] + done.sum(),
                "return": sums["return"] + (ep_ret * done).sum(),
                "episode_cost": sums["episode_cost"] + (ep_cost * done).sum(),
                "length": sums["length"] + (ep_len * done).sum(),
                **{k: sums[k] + (m[k] * done).sum() for k in EPISODE_METRICS},
            }
            keep = 1.0 - done
            ep = EpisodeAcc(ep_ret * keep, ep_cost * keep, ep_len * keep)
            tr = Transition(
                obs=obs,
                u=u,
                log_prob=dist.log_prob(u),
                value=value,
                cost_value=cost_value,
                reward=nxt.reward * cfg.reward_scale,
                cost=nxt.info["cost"],
                next_value=trunc_value,  # completed after the scan for envs still running
                next_cost_value=trunc_cost_value,
                terminated=terminated,
                done=done,
            )
            return (shard(nxt), ep, sums), tr

        zero = jnp.zeros(())
        sums0 = {k: zero for k in ("episodes", "return", "episode_cost", "length", *EPISODE_METRICS)}
        sums0.update({k: zero for k in ("full_bootstrap", *flags)})
        (env_state, episode, sums), traj = jax.lax.scan(
            step, (env_state, episode, sums0), jax.random.split(key, cfg.unroll_length)
        )
        _, last_value, last_cost_value = policy(params, env_state.obs)

        def following(v, v_last, v_trunc):
            """Next-state values: V(obs_{t+1}) while running, V(final_obs) where truncated."""
            nxt = jnp.concatenate([v[1:], v_last[None]], axis=0)
            return jnp.where(traj.done > 0, v_trunc, nxt)

        traj = traj._replace(
            next_value=following(traj.value, last_value, traj.next_value),
            next_cost_value=following(traj.cost_value, last_cost_value, traj.next_cost_value),
        )
        return env_state, episode, sums, traj

    trunc_slots = min(cfg.num_envs, max(8, cfg.num_envs // 64))

    def bootstraps_all(truncated):
        """Whether `truncated_values` forwards the whole batch (more than `trunc_slots` truncated)."""
        return jnp.sum(truncated > 0) > trunc_slots

    def truncated_values(params, final_obs, truncated):
        """(V, V_C) of final_obs where `truncated` (0 elsewhere): a gathered forward of at most
        `trunc_slots` envs, or of the whole batch when more are truncated at once (e.g. a
        batch that started together and timed out together)."""

        def some(_):
            (idx,) = jnp.nonzero(truncated > 0, size=trunc_slots, fill_value=0)
            valid = jnp.arange(trunc_slots) < jnp.sum(truncated > 0)
            _, v, c = policy(params, final_obs[idx])
            zeros = jnp.zeros(cfg.num_envs)
            return (
                zeros.at[idx].add(jnp.where(valid, v, 0.0)),
                zeros.at[idx].add(jnp.where(valid, c, 0.0)),
            )

        def every(_):
            _, v, c = policy(params, final_obs)
            return v * truncated, c * truncated

        return jax.lax.cond(bootstraps_all(truncated), every, some, None)

    def update(params, opt_state, lagrange, batch, key):
        n = cfg.batch_size
        mb = n // cfg.num_minibatches

        def epoch(carry, k):
            params, opt_state = carry
            perm = jax.random.permutation(k, n)
            shuffled = jax.tree.map(lambda x: x[perm].reshape(cfg.num_minibatches, mb, *x.shape[1:]), batch)

            def minibatch(carry, b):
                params, opt_state = carry
                grads, aux = minibatch_grads(params, net, b, lagrange, cfg)
                updates, opt_state = optimizer.update(grads, opt_state, params)
                aux["grad_norm"] = optax.global_norm(grads)
                return (optax.apply_updates(params, updates), opt_state), aux

            return jax.lax.scan(minibatch, (params, opt_state), shuffled)

        (params, opt_state), aux = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, cfg.update_epochs))
        return params, opt_state, jax.tree.map(jnp.mean, aux)

    def iterate(state: TrainState) -> tuple[TrainState, dict]:
        rng, k_roll, k_upd = jax.random.split(state.rng, 3)
        env_state, episode, sums, traj = rollout(state.params, state.env_state, state.episode, k_roll)
        adv, target = compute_gae(
            traj.reward, traj.value, traj.next_value, traj.terminated, traj.done, cfg.gamma, cfg.gae_lambda
        )
        cost_adv, cost_target = compute_gae(
            traj.cost, traj.cost_value, traj.next_cost_value, traj.terminated, traj.done, cfg.gamma, cfg.gae_lambda
        )
        flat = lambda x: x.reshape(cfg.batch_size, *x.shape[2:])  # noqa: E731
        batch = {
            "obs": flat(traj.obs),
            "u": flat(traj.u),
            "log_prob": flat(traj.log_prob),
            "adv": flat(adv),
            "cost_adv": flat(cost_adv),
            "target": flat(target),
            "cost_target": flat(cost_target),
        }
        params, opt_state, aux = update(state.params, state.opt_state, state.lagrange, batch, k_upd)
        mean_cost = traj.cost.mean()
        lagrange = dual_update(state.lagrange, mean_cost, cfg) if cfg.safe else state.lagrange
        episodes = jnp.maximum(sums["episodes"], 1.0)
        metrics = {
            **aux,
            "lagrange": state.lagrange,
            "mean_step_cost": mean_cost,
            "mean_step_reward": traj.reward.mean() / cfg.reward_scale,
            "episodes": sums["episodes"],
            "episode_return": sums["return"] / episodes,
            "episode_cost": sums["episode_cost"] / episodes,
            "episode_length": sums["length"] / episodes,
            **{f"{k}_rate": sums[k] / episodes for k in EPISODE_METRICS},
            "num_obstacles": jnp.mean(env_state.info["num_obstacles"].astype(jnp.float32)),
            # Fractions of the rollout's steps that took a batch-wide branch, which costs more
            # than the usual step: a chunk that runs slow for its data shows which.
            **{f"{k}_frac": sums[k] / cfg.unroll_length for k in ("full_bootstrap", *BRANCH_FLAGS) if k in sums},
        }
        new = state.replace(
            params=params,
            opt_state=opt_state,
            lagrange=lagrange,
            env_state=env_state,
            episode=episode,
            rng=rng,
            iteration=state.iteration + 1,
        )
        return new, metrics

    def run(state: TrainState, n: int) -> tuple[TrainState, dict]:
        return jax.lax.scan(lambda s, _: iterate(s), state, None, length=n)

    def train(key: jax.Array) -> tuple[TrainState, dict]:
        return run(init(key), num_iterations)

    return Program(init, iterate, run, train, policy, num_iterations, mesh, rollout, update)
