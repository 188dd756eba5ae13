"""Which compiled kernels a training iteration spends its device time in, by source line.

    python -m benchmarks.profile_kernels --config configs/paper.yaml             # GPU
    python -m benchmarks.profile_kernels --config configs/smoke.yaml --top 15    # CPU

Traces one call of `--iterations` full iterations (after a warm-up) with `jax.profiler`, reads
the trace back with `jax.profiler.ProfileData` and charges every kernel to the jaxnav source
line its HLO instruction came from (the `metadata` of the compiled module's instructions),
split into forward and backward (`transpose(...)` in the op name), and to the parts of an
iteration #5 asks for (`part`: the update's network, the rollout's, MJX physics, LiDAR, ...).
Also reports how many kernels an iteration launches and how much of the wall-clock the device
is busy: a program of many tiny kernels is bound by launches and gaps, not by FLOPs or bytes.
"""

from __future__ import annotations

import argparse
import collections
import glob
import os
import re
import tempfile
import time

import jax

from benchmarks.common import device_name, print_table, versions, write_json
from jaxnav import config as config_lib
from jaxnav.train import build_program

_INSTR = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{([^}]*)\}", re.M)
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_FRAME_ID = re.compile(r"stack_frame_id=(\d+)")
_TABLE_ROW = re.compile(r"^(\d+) (.*)$")


def _table(hlo_text: str, title: str) -> dict[int, str]:
    """A `title` section (FileNames, FileLocations, StackFrames, ...) of the module text."""
    start = hlo_text.find(f"\n{title}\n")
    if start < 0:
        return {}
    rows = {}
    for line in hlo_text[start + len(title) + 2 :].splitlines():
        m = _TABLE_ROW.match(line)
        if not m:
            break
        rows[int(m.group(1))] = m.group(2)
    return rows


def hlo_sources(hlo_text: str) -> dict[str, tuple[str, str, str]]:
    """Instruction name -> (op_name, 'file.py:line' of the innermost frame, that file's full
    path) of a compiled module."""
    paths = {k: v.strip('"') for k, v in _table(hlo_text, "FileNames").items()}
    locs = {}
    for k, v in _table(hlo_text, "FileLocations").items():
        f = dict(re.findall(r"(\w+)=(\d+)", v))
        path = paths.get(int(f.get("file_name_id", -1)), "?")
        locs[k] = (f"{os.path.basename(path)}:{f.get('line', '?')}", path)
    frames = {
        k: int(dict(re.findall(r"(\w+)=(\d+)", v)).get("file_location_id", -1))
        for k, v in _table(hlo_text, "StackFrames").items()
    }
    out = {}
    for name, meta in _INSTR.findall(hlo_text):
        op = _OP_NAME.search(meta)
        fid = _FRAME_ID.search(meta)
        where, path = locs.get(frames.get(int(fid.group(1)), -1), ("?:?", "?")) if fid else ("?:?", "?")
        out[name] = (op.group(1) if op else "?", where, path)
    return out


def part(path: str, op_name: str) -> str:
    """The part of a training iteration a kernel belongs to, from its source file and op name
    (the network's ops are scoped by the `ActorCritic` module; its gradient pass by `jvp(`)."""
    path = path.replace(os.sep, "/")
    if "ActorCritic" in op_name:
        return "update: network forward + backward" if "jvp(" in op_name else "rollout: network forward"
    if "/mjx/" in path:
        return "env: MJX physics"
    if path.endswith("jaxnav/sim/lidar.py"):
        return "env: LiDAR"
    if "/jaxnav/sim/" in path or path.endswith(("jaxnav/env.py", "jaxnav/vec_env.py")):
        return "env: step, reset, controller, forest"
    if path.endswith("jaxnav/agents/distributions.py"):
        return "Beta sampling and log-densities"
    if "/optax/" in path:
        return "optimizer (optax)"
    if "/jaxnav/" in path:
        return "PPO bookkeeping (GAE, shuffles, losses)"
    return "other library code" if path != "?" else "no source line"


_PLUMBING = re.compile(r"^(jit\(<lambda>\)|while|body|closed_call|cond|branch_\d+_fun|vmap\(\))$")


def scope(op_name: str) -> str:
    """The op name without loop plumbing and without its primitive: the module path that made it."""
    parts = [p for p in op_name.split("/")[:-1] if not _PLUMBING.match(p)]
    return "/".join(parts)


def _line_events(line, named: bool) -> list[tuple[str, float, float]]:
    out = []
    for ev in line.events:
        op = dict(ev.stats).get("hlo_op") or (ev.name if named else None)
        if op:
            out.append((str(op), float(ev.start_ns), float(ev.duration_ns)))
    return out


def kernel_events(trace_dir: str) -> tuple[list[tuple[str, float, float]], list[str]]:
    """(hlo op, start ns, duration ns) of the device's kernels, and the trace lines read.

    GPU: the kernels of the stream lines ("XLA Ops" repeats them, and is read only if no
    stream line has any); CPU: the thunks, which carry an hlo_op stat, on the host's threads."""
    from jax.profiler import ProfileData

    path = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True))[-1]
    data = ProfileData.from_file(path)
    device = [p for p in data.planes if p.name.startswith("/device:")]
    lines = {}
    for plane in device or [p for p in data.planes if p.name.startswith("/host:CPU")]:
        for line in plane.lines:
            evs = _line_events(line, named=bool(device))
            if evs:
                lines[f"{plane.name} / {line.name}"] = evs
    if device:
        streams = {k: v for k, v in lines.items() if k.split(" / ")[-1].startswith("Stream")}
        ops = {k: v for k, v in lines.items() if k.endswith("/ XLA Ops")}
        lines = streams or ops or lines
    return [e for evs in lines.values() for e in evs], sorted(lines)


def _instruction(op: str, sources: dict) -> str:
    """A kernel's HLO instruction name: GPU kernels are named like 'loop_add_fusion_3' for
    the instruction 'loop_add_fusion.3'."""
    if op in sources:
        return op
    dotted = re.sub(r"_(\d+)$", r".\1", op)
    return dotted if dotted in sources else op


def busy_ns(events: list[tuple[str, float, float]]) -> float:
    """Length of the union of the kernels' intervals (overlapping streams counted once)."""
    total, end = 0.0, float("-inf")
    for _, s, d in sorted(events, key=lambda e: e[1]):
        if s + d > end:
            total += s + d - max(s, end)
            end = s + d
    return total


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="configs/paper.yaml")
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--top", type=int, default=30)
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    print(f"device {device_name()}  versions {versions()}")
    cfg = config_lib.load(args.config, args.overrides)
    prog = build_program(cfg)
    state = jax.jit(prog.init)(jax.random.key(0))
    t0 = time.perf_counter()
    compiled = jax.jit(lambda s: prog.run(s, args.iterations)).lower(state).compile()
    print(f"compile {time.perf_counter() - t0:.1f} s")
    sources = hlo_sources(compiled.as_text())
    jax.block_until_ready(compiled(state))  # warm-up
    trace_dir = tempfile.mkdtemp(prefix="jaxnav_trace_")
    jax.profiler.start_trace(trace_dir)
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(state))
    wall = time.perf_counter() - t0
    jax.profiler.stop_trace()
    events, lines_read = kernel_events(trace_dir)
    print("trace lines:", "; ".join(lines_read))
    n_it = args.iterations
    kernel_ns = sum(d for _, _, d in events)
    by_line: dict[tuple[str, str, str], list[float]] = collections.defaultdict(lambda: [0.0, 0, ""])
    by_file: dict[tuple[str, str], float] = collections.defaultdict(float)
    by_part: dict[str, float] = collections.defaultdict(float)
    unmatched: collections.Counter = collections.Counter()
    graph_ns = 0.0  # kernels inside a CUDA graph: named for the graph, so never matched
    if not events:
        raise SystemExit(f"no kernels found in the trace (lines: {lines_read})")
    for op, _, d in events:
        op = _instruction(op, sources)
        op_name, where, path = sources.get(op, ("?", "?", "?"))
        if op not in sources:
            unmatched[op] += 1
            graph_ns += d if op.startswith("command_buffer") else 0
        phase = "backward" if "transpose(" in op_name else "forward"
        row = by_line[(where, phase, scope(op_name))]
        row[0] += d
        row[1] += 1
        row[2] = row[2] or op_name
        by_file[(where.split(":")[0], phase)] += d
        by_part[part(path, op_name)] += d
    ms = 1e-6 / n_it  # ns over the traced call -> ms per iteration
    summary = dict(
        wall_ms_per_iteration=1e3 * wall / n_it,
        kernel_ms_per_iteration=kernel_ns * ms,
        busy_ms_per_iteration=busy_ns(events) * ms,
        kernels_per_iteration=len(events) / n_it,
        unmatched_kernels=sum(unmatched.values()) / n_it,
        env_steps_per_s=cfg.ppo.batch_size * n_it / wall,
    )
    print_table([summary], list(summary))
    if unmatched:
        print("kernels without a source (most frequent):", unmatched.most_common(8))
    if graph_ns:
        # A CUDA graph's kernels carry the graph's name, not their HLO instruction's (session 35
        # on an H200: 94% of the kernel time). XLA_FLAGS=--xla_gpu_enable_command_buffer= turns
        # the graphs off, at the price of per-kernel launches in the timed wall-clock.
        print(
            f"{graph_ns / kernel_ns:.0%} of the kernel time ran inside command buffers, without a source:"
            " for the split, rerun with XLA_FLAGS=--xla_gpu_enable_command_buffer="
        )
    file_rows = sorted(
        (dict(file=f, phase=ph, ms=v * ms, share=v / kernel_ns) for (f, ph), v in by_file.items()),
        key=lambda r: -r["ms"],
    )
    part_rows = sorted(
        (dict(part=k, ms=v * ms, share=v / kernel_ns) for k, v in by_part.items()), key=lambda r: -r["ms"]
    )
    print("\nkernel time per iteration by part")
    print_table(part_rows, ["part", "ms", "share"])
    print("\nkernel time per iteration by source file")
    print_table(file_rows, ["file", "phase", "ms", "share"])
    line_rows = sorted(
        (
            dict(line=w, phase=ph, ms=v[0] * ms, share=v[0] / kernel_ns, kernels=v[1] / n_it, scope=sc[-70:], op=v[2])
            for (w, ph, sc), v in by_line.items()
        ),
        key=lambda r: -r["ms"],
    )
    print(f"\ntop {args.top} source lines by kernel time per iteration")
    print_table(line_rows[: args.top], ["line", "phase", "ms", "share", "kernels", "scope"])
    write_json(
        args.json,
        config=args.config,
        overrides=args.overrides,
        iterations=n_it,
        summary=summary,
        by_part=part_rows,
        by_file=file_rows,
        by_line=line_rows,
    )


if __name__ == "__main__":
    main()
