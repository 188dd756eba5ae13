"""Orbax checkpoints of the whole train state, and `load_policy` for evaluation.

A run directory holds `config.yaml` and `checkpoints/<iteration>/` (orbax, written to a
temporary folder and renamed when complete, so a checkpoint is never half-written). Each
checkpoint holds three items: `state` (the whole train state, tens of MB: the env state of
every env), `learner` (params, optimiser state, lambda, rng, iteration, stage: about 2 MB) and
`params`. `state` and `learner` are stored packed, one flat array per dtype (a save costs
orbax per array); checkpoints written leaf by leaf before that still restore.
`export_policy(..., learner=True)` writes a run directory without `state` that
`--resume` continues with freshly drawn envs: small enough to carry between machines.
"""

from __future__ import annotations

import json
import math
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp
import yaml

from jaxnav import config as config_lib
from jaxnav.agents import distributions
from jaxnav.agents.networks import ActorCritic, make_network
from jaxnav.configlib import ConfigError
from jaxnav.env import EnvConfig

CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.jsonl"  # one JSON row per training iteration (written by jaxnav.train)
CHECKPOINT_DIR = "checkpoints"
# The parts of a TrainState a warm resume keeps; the env state and episode sums are re-drawn.
LEARNER_FIELDS = ("params", "opt_state", "lagrange", "rng", "iteration", "stage")


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_saveable(tree: Any) -> dict[str, Any]:
    """Leaves by flat index, typed PRNG keys as uint32 data, empty arrays dropped (orbax
    rejects zero-size arrays, and mjx.Data has several)."""
    leaves = jax.tree.leaves(tree)
    leaves = [jax.random.key_data(x) if _is_key(x) else x for x in leaves]
    return {f"{i:05d}": x for i, x in enumerate(leaves) if x.size}


def _from_saved(saved: dict[str, Any], like: Any) -> Any:
    leaves, treedef = jax.tree.flatten(like)
    out = []
    for i, ref in enumerate(leaves):
        x = saved.get(f"{i:05d}", ref)
        out.append(jax.random.wrap_key_data(x) if _is_key(ref) else x)
    return jax.tree.unflatten(treedef, out)


PACKED = "packed_"  # key prefix of a packed item: one flat array per dtype


@jax.jit
def _pack(flat: dict[str, Any]) -> dict[str, Any]:
    """`_to_saveable`'s leaves concatenated into one 1-D array per dtype, in key order.

    orbax spends about 1.4 ms per array on a save (2-core CPU: 340 arrays of 75 MB in total took
    0.52 s, one array 0.05 s); the train state has about 175 and the learner 90. The outputs are
    fresh buffers, so a background write may outlive the state (donated to the next chunk)."""
    groups: dict[str, list] = {}
    for k in sorted(flat):
        groups.setdefault(PACKED + str(flat[k].dtype), []).append(flat[k].ravel())
    return {k: jnp.concatenate(v) for k, v in groups.items()}


def _layout(flat: dict[str, Any]) -> dict[str, list]:
    """Each leaf's [shape, dtype]: saved beside a packed item, which orbax cannot check leaf by leaf."""
    return {k: [list(flat[k].shape), str(flat[k].dtype)] for k in sorted(flat)}


@partial(jax.jit, static_argnums=1)
def _unpack(packed: dict[str, Any], layout: tuple) -> dict[str, Any]:
    """Inverse of `_pack`: the flat leaves of `layout` ((key, shape, dtype), ... in key order)."""
    out, offset = {}, {}
    for k, shape, dtype in layout:
        g, n = PACKED + dtype, math.prod(shape)
        i = offset.get(g, 0)
        out[k] = packed[g][i : i + n].reshape(shape)
        offset[g] = i + n
    return out


def _saved(mgr: ocp.CheckpointManager, step: int, item: str) -> Any:
    """orbax's metadata of an item: its arrays' names, shapes and dtypes, and custom metadata."""
    return ocp.StandardCheckpointHandler().metadata(Path(mgr.directory) / str(step) / item)


def _here(tree: Any) -> Any:
    """Restore targets of `tree`'s shapes and dtypes on this machine's first device: the devices
    a run was saved from need not exist where it is restored."""
    dev = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=dev), tree)


def _restore_item(mgr: ocp.CheckpointManager, step: int, item: str, like: Any, **extra: Any) -> tuple[Any, dict]:
    """(`like` with item `item` of checkpoint `step` put in, the other restored `extra` items).

    Packed items (from 2026-12-17 on) are checked leaf by leaf against their saved layout;
    items written leaf by leaf, as before, are restored and checked by orbax directly."""
    meta, flat = _saved(mgr, step, item), _to_saveable(like)
    packed = any(k.startswith(PACKED) for k in meta.tree)
    if packed:
        have, want = (meta.custom_metadata or {}).get("layout"), _layout(flat)
        if have != want:
            have = have or {}
            bad = [k for k in sorted(set(want) | set(have)) if have.get(k) != want.get(k)]
            paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(like)[0]]
            name = paths[int(bad[0])] if int(bad[0]) < len(paths) else f"leaf {bad[0]}"
            raise ConfigError(
                f"checkpoint {step} ({item}) does not match this run's train state: {len(bad)} leaves differ, "
                f"first {name}: saved [shape, dtype] {have.get(bad[0])}, expected {want.get(bad[0])}"
            )
        target = _here(dict(meta.tree))
    else:
        target = jax.tree.map(ocp.utils.to_shape_dtype_struct, flat)
    out = mgr.restore(step, args=ocp.args.Composite(**{item: ocp.args.StandardRestore(target)}, **extra))
    saved = out[item]
    if packed:  # the leaves laid out over the devices as in `like`
        leaves = _unpack(saved, tuple((k, tuple(shape), dtype) for k, (shape, dtype) in want.items()))
        saved = {k: jax.device_put(x, flat[k].sharding) for k, x in leaves.items()}
    return _from_saved(saved, like), out


def write_config(run_dir: Path, cfg: config_lib.TrainConfig) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / (CONFIG_FILE + ".tmp")
    tmp.write_text(yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False))
    tmp.replace(run_dir / CONFIG_FILE)


def read_config(run_dir: Path) -> config_lib.TrainConfig:
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no {CONFIG_FILE} in {str(run_dir)!r}: not a jaxnav run directory")
    return config_lib.from_dict(yaml.safe_load(path.read_text()))


def read_metrics(run_dir: str | Path) -> list[dict]:
    """The rows of a run's metrics.jsonl, one per iteration."""
    return [json.loads(x) for x in (Path(run_dir) / METRICS_FILE).read_text().splitlines() if x]


def lineage(run: str | Path) -> list[Path]:
    """`run` and the runs it was fine-tuned from (its `init_from` chain), oldest first."""
    chain = [Path(run)]
    while init := read_config(chain[0]).init_from:
        base = Path(init)
        if not (base / METRICS_FILE).is_file():
            raise FileNotFoundError(f"{chain[0]} was fine-tuned from {init!r}, which has no metrics.jsonl to count")
        if base in chain:
            raise ValueError(f"init_from loop at {init!r}")
        chain.insert(0, base)
    return chain


def chained_metrics(run: str | Path, chain: list[Path] | None = None) -> list[dict]:
    """metrics.jsonl rows of `run` after those of the runs it was fine-tuned from (`chain`, its
    `lineage`): iterations and env steps continue where the base ended, and each fine-tune is
    one more stage (so learning curves mark it); `wall_s` restarts, as after a warm resume."""
    out: list[dict] = []
    for r in chain or lineage(run):
        rows = read_metrics(r)
        if out:
            last = out[-1]
            rows = [
                dict(
                    m,
                    iteration=m["iteration"] + last["iteration"],
                    env_steps=m["env_steps"] + last["env_steps"],
                    stage=m.get("stage", 0) + last.get("stage", 0) + 1,
                )
                for m in rows
            ]
        out += rows
    return out


def call_starts(rows: list[dict]) -> list[int]:
    """Index of the first row of each training call in metrics rows (of one run, or of a run
    after its base, see `chained_metrics`).

    jaxnav.train stamps every row with its call's start time (`call_started`, seconds since the
    epoch). Rows written before that field existed fall back to the clock: `wall_s` restarts
    with each call, so a drop starts one; so does a chunk that ends sooner after the row before
    it than its own compute takes (a short call followed by a slower first chunk, where
    `wall_s` need not drop)."""
    return [i for i in range(len(rows)) if i == 0 or _starts_call(rows, i)]


def call_ends(rows: list[dict]) -> list[int]:
    """Index of the last row of each training call in metrics rows (see `call_starts`)."""
    return [i - 1 for i in call_starts(rows)[1:]] + ([len(rows) - 1] if rows else [])


def _starts_call(rows: list[dict], i: int) -> bool:
    r, prev = rows[i], rows[i - 1]
    if "call_started" in r and "call_started" in prev:
        return r["call_started"] != prev["call_started"]
    return r.get("wall_s", 0.0) < prev.get("wall_s", 0.0) or _chunk_outruns_clock(rows, i)


def chunk_end(rows: list[dict], i: int) -> int:
    """Index of the last row of the chunk holding row i: a chunk is a run of rows with one
    `steps_per_s` (jaxnav.train measures it once per chunk)."""
    end = i
    while end + 1 < len(rows) and rows[end + 1].get("steps_per_s") == rows[i].get("steps_per_s"):
        end += 1
    return end


def _chunk_outruns_clock(rows: list[dict], i: int) -> bool:
    """Whether a chunk starts at row i whose compute is longer than the wall-clock since row i - 1."""
    prev, sps = rows[i - 1], rows[i].get("steps_per_s")
    if not sps or sps == prev.get("steps_per_s") or "env_steps" not in prev:
        return False
    end = chunk_end(rows, i)
    compute = (rows[end]["env_steps"] - prev["env_steps"]) / sps
    return rows[end]["wall_s"] - prev["wall_s"] < 0.9 * compute  # 10% slack for clock jitter


def manager(run_dir: Path, keep: int = 3, keep_steps: tuple[int, ...] = ()) -> ocp.CheckpointManager:
    """Checkpoints of a run: the latest `keep`, plus `keep_steps` (curriculum stage ends) forever.

    Close it when done (`with manager(run_dir) as mgr:`): closing waits for saves in flight.
    """
    from orbax.checkpoint import checkpoint_managers as cm

    policy = cm.AnyPreservationPolicy([cm.LatestN(keep), cm.CustomSteps(list(keep_steps))])
    opts = ocp.CheckpointManagerOptions(create=True, preservation_policy=policy)
    return ocp.CheckpointManager(Path(run_dir).absolute() / CHECKPOINT_DIR, options=opts)


def save(mgr: ocp.CheckpointManager, step: int, state: Any, cfg: config_lib.TrainConfig, wait: bool = True) -> None:
    """Save `state` as checkpoint `step` (`write` of its `snapshot`).

    orbax writes copies of the arrays, so the caller may donate `state` to the next training
    chunk at once. With `wait=False` the files are written in the background, overlapping the
    next chunk (orbax waits for a save before starting the next; call
    `mgr.wait_until_finished()` before reading them). A step counts only once orbax has
    committed all of its files, so an interrupted write leaves the previous checkpoint latest.
    """
    write(mgr, step, snapshot(state, cfg), wait)


def snapshot(state: Any, cfg: config_lib.TrainConfig) -> ocp.args.Composite:
    """The items of a checkpoint of `state`, as device copies that only orbax will hold:
    dispatched, not waited for, so `state` may be donated right after and `write` called later
    (jaxnav.train writes while the next chunk runs)."""

    # The learner and the params again on their own: a warm resume and load_policy read them
    # without the env state. Device copies (about 75 MB for the paper config, microseconds on a
    # GPU: `_pack` writes fresh buffers): a background write must not read donated buffers.
    def packed(tree: Any) -> ocp.args.StandardSave:
        flat = _to_saveable(tree)
        return ocp.args.StandardSave(_pack(flat), custom_metadata={"layout": _layout(flat)})

    return ocp.args.Composite(
        state=packed(state),
        learner=packed(_learner(state)),
        params=ocp.args.StandardSave(jax.tree.map(lambda x: x.copy(), state.params)),
        config=ocp.args.JsonSave(config_lib.to_dict(cfg)),
    )


def write(mgr: ocp.CheckpointManager, step: int, snap: ocp.args.Composite, wait: bool = True) -> None:
    """Save a `snapshot` as checkpoint `step` (in the background with `wait=False`, see `save`)."""
    mgr.save(step, args=snap)
    if wait:
        mgr.wait_until_finished()


def _learner(state: Any) -> dict[str, Any]:
    return {f: getattr(state, f) for f in LEARNER_FIELDS}


def has_item(mgr: ocp.CheckpointManager, step: int, item: str) -> bool:
    return (Path(mgr.directory) / str(step) / item).is_dir()


def restore_learner(mgr: ocp.CheckpointManager, like: Any, step: int | None = None) -> Any:
    """`like` (a fresh train state) with the learner fields of checkpoint `step` put in."""
    step = mgr.latest_step() if step is None else step
    if step is None or not has_item(mgr, step, "learner"):
        raise FileNotFoundError(f"no learner state in checkpoint {step} under {mgr.directory}")
    learner, _ = _restore_item(mgr, step, "learner", _learner(like))
    return like.replace(**learner)


def restore(mgr: ocp.CheckpointManager, like: Any, step: int | None = None) -> tuple[Any, dict]:
    """(state shaped like `like`, saved config dict) of checkpoint `step` (default: latest)."""
    step = mgr.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"no checkpoint under {mgr.directory}")
    state, out = _restore_item(mgr, step, "state", like, config=ocp.args.JsonRestore())
    return state, out["config"]


DETERMINISTIC = ("mean", "mode")


class Policy:
    """A trained actor: `policy(obs)` is the deterministic action (the Beta mean mapped to
    [-1, 1]^3), `policy(obs, key)` a sampled one (drawn by the run's `ppo.beta_sampler`, as its
    rollout drew them); obs is [157] or [..., 157]. Pure and jit/vmap-friendly: the parameters
    are a pytree attribute, not hidden state.

    The mean, not the mode, is the deterministic action: where one of alpha, beta nears 1 the
    mode jumps to the interval's edge, i.e. a saturated command (full climb, full speed). On
    the paper model at 300 obstacles the mode flew 43% of episodes out of bounds ("abnormal")
    and succeeded in 27%; the mean succeeded in 84% (128 episodes, CPU). `deterministic="mode"`
    keeps the other choice available.
    """

    def __init__(self, params: Any, net: ActorCritic, config: config_lib.TrainConfig, deterministic: str = "mean"):
        if deterministic not in DETERMINISTIC:
            raise ConfigError(f"deterministic={deterministic!r}: must be one of {DETERMINISTIC}")
        self.params = params
        self.net = net
        self.config = config
        self.env_config: EnvConfig = config.env
        self.deterministic = deterministic

    def distribution(self, obs: jax.Array, params: Any = None) -> distributions.Beta:
        params = self.params if params is None else params
        dist, _, _ = self.net.apply({"params": params}, jnp.atleast_2d(obs))
        return dist

    def __call__(self, obs: jax.Array, key: jax.Array | None = None) -> jax.Array:
        return self.apply(self.params, obs, key)

    def apply(self, params: Any, obs: jax.Array, key: jax.Array | None = None) -> jax.Array:
        """The action under `params` (same tree as `self.params`). Passing the parameters as an
        argument, not closing over them, lets a jitted caller reuse one compiled program (and
        the persistent compilation cache) for every checkpoint of the same network."""
        dist = self.distribution(obs, params)
        if key is not None:
            u = dist.sample(key, self.config.ppo.beta_sampler)  # as the run's rollout drew them
        else:
            u = dist.mean() if self.deterministic == "mean" else dist.mode()
        a = distributions.to_action(u)
        return a[0] if obs.ndim == 1 else a.reshape(*obs.shape[:-1], a.shape[-1])


def _find_run(path: Path) -> tuple[Path, int | None]:
    """A run dir, or a checkpoint folder `<run>/checkpoints/<step>` -> (run dir, step)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint path {str(path)!r} does not exist")
    if (path / CONFIG_FILE).is_file():
        return path, None
    if path.parent.name == CHECKPOINT_DIR and (path.parent.parent / CONFIG_FILE).is_file() and path.name.isdigit():
        return path.parent.parent, int(path.name)
    raise FileNotFoundError(f"{str(path)!r} is neither a run directory (with {CONFIG_FILE}) nor one of its checkpoints")


def load_policy(
    run_dir_or_checkpoint: str | Path, expect: config_lib.TrainConfig | None = None, deterministic: str = "mean"
) -> Policy:
    """Load the policy of a run directory (latest checkpoint) or of one checkpoint folder.

    `expect`: fail with a clear message if the run's network or env config differs from it.
    `deterministic`: "mean" (default) or "mode" of the Beta for `policy(obs)` without a key.
    """
    run_dir, step = _find_run(Path(run_dir_or_checkpoint))
    cfg = read_config(run_dir)
    if expect is not None:
        diff = config_diff(config_lib.to_dict(expect), config_lib.to_dict(cfg))
        if diff:
            raise ConfigError(f"checkpoint {str(run_dir)!r} was trained with a different config: {diff}")
    net, init = make_network(cfg.network, cfg.env.observation_size)
    like = jax.eval_shape(init, jax.random.key(0))
    with manager(run_dir) as mgr:
        step = mgr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"run {str(run_dir)!r} has no checkpoint yet")
        try:
            out = mgr.restore(step, args=ocp.args.Composite(params=ocp.args.StandardRestore(_here(like))))
        except (ValueError, KeyError) as e:
            raise ConfigError(f"checkpoint {step} in {str(run_dir)!r} does not match its config's network: {e}") from e
    return Policy(out["params"], net, cfg, deterministic)


def load_init_params(path: str | Path, cfg: config_lib.TrainConfig) -> Any:
    """The params of run / export / checkpoint `path` to start run `cfg` from (`init_from`).

    The network and observation must match; everything else (env, PPO, curriculum) may differ,
    and so may `network.conv_impl`: its lowerings share one parameter tree and compute the same
    function, so a run trained with one fine-tunes with another.
    """
    src = load_policy(path)

    def network(c: config_lib.TrainConfig) -> dict:
        return {k: v for k, v in config_lib.to_dict(c)["network"].items() if k != "conv_impl"}

    mine = {"network": network(cfg), "observation_size": cfg.env.observation_size}
    theirs = {"network": network(src.config), "observation_size": src.env_config.observation_size}
    diff = config_diff(mine, theirs)
    if diff:
        raise ConfigError(f"init_from={str(path)!r} holds another network: {diff} (this run != the checkpoint)")
    return src.params


def export_policy(run_dir_or_checkpoint: str | Path, dst: str | Path, note: str = "", learner: bool = False) -> Path:
    """Write a policy-only run directory (config + params, no train state) to `dst`.

    It loads with `load_policy` like the run itself, but is a few hundred kB instead of the
    tens of MB a full checkpoint holds (the env state of every env): small enough to ship
    in git. `learner=True` also copies the learner state (about 2 MB), so that
    `python -m jaxnav.train --run-dir DST --resume` continues training from it with freshly
    drawn envs (a warm resume: not bit-for-bit, episodes in flight restart). `note` goes to
    `dst/README.md` (e.g. the training command).
    """
    run_dir, step = _find_run(Path(run_dir_or_checkpoint))
    if step is None:
        with manager(run_dir) as src:
            step = src.latest_step()
    # Loaded with no manager of ours open on the run (load_policy opens its own).
    policy = load_policy(run_dir / CHECKPOINT_DIR / str(step))
    if not learner:
        return save_policy(dst, policy.params, policy.config, step=step, note=note)
    with manager(run_dir) as src:
        if not has_item(src, step, "learner"):
            raise FileNotFoundError(f"checkpoint {step} of {str(run_dir)!r} has no learner state to export")
        meta = _saved(src, step, "learner")
        target = ocp.args.StandardRestore(_here(dict(meta.tree)))
        raw = src.restore(step, args=ocp.args.Composite(learner=target))["learner"]
    return save_policy(
        dst, policy.params, policy.config, step=step, note=note, learner=raw, learner_metadata=meta.custom_metadata
    )


def save_policy(
    dst: str | Path,
    params: Any,
    cfg: config_lib.TrainConfig,
    step: int = 0,
    note: str = "",
    learner: Any = None,
    learner_metadata: Any = None,
) -> Path:
    """Write `params` (of `cfg`'s network) as a policy-only run directory that `load_policy` reads.

    `learner` (a saved learner item as restored, see `export_policy`) is written beside them if
    given, with its orbax `learner_metadata` (a packed item's layout).
    """
    dst = Path(dst)
    if dst.exists() and any(dst.iterdir()):
        raise FileExistsError(f"export destination {str(dst)!r} is not empty")
    items = dict(params=ocp.args.StandardSave(params), config=ocp.args.JsonSave(config_lib.to_dict(cfg)))
    if learner is not None:
        items["learner"] = ocp.args.StandardSave(learner, custom_metadata=learner_metadata)
    write_config(dst, cfg)
    with manager(dst) as out:  # closing waits for the save
        out.save(step, args=ocp.args.Composite(**items))
    if note:
        (dst / "README.md").write_text(note)
    return dst


def config_diff(a: dict, b: dict, prefix: str = "") -> str:
    """'key: a != b' for every differing leaf of two nested config dicts."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            sub = config_diff(va, vb, f"{prefix}{k}.")
            if sub:
                out.append(sub)
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} != {vb!r}")
    return "; ".join(out)
