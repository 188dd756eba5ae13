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

And, kernel by kernel, the bytes its HLO instruction names (its operands and its result) against
the time it took: the card's copy bandwidth (measured in the same process, `--bandwidth-mb`) turns
the bytes into the least time they need, and what a kernel takes beyond that is time its bytes do
not explain (`excess_ms`). The bytes are an upper bound (a fusion that reads a slice of an operand
is charged the whole operand), so the excess is a lower bound: the kernels at the top of that
table are where the time goes that moving data cannot account for.

By part, it also prints the GB per iteration and their mean rate, which need no probe: on an H100
the probe read 2.1 TB/s while the update's kernels averaged 2.7 (RESULTS.md, session 72), and the
time faster than the probe's rate is printed so that a low probe shows.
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
import jax.numpy as jnp
import numpy as np

from benchmarks.common import (
    compile_and_time,
    device_name,
    median,
    print_table,
    start_state,
    versions,
    write_json,
)
from jaxnav import config as config_lib
from jaxnav.train import build_program

_INSTR = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{([^}]*)\}", re.M)
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_FRAME_ID = re.compile(r"stack_frame_id=(\d+)")
_TABLE_ROW = re.compile(r"^(\d+) (.*)$")
# An instruction: name, result shape (an array or a tuple of them), opcode, operand list.
_DEF = re.compile(r"^[ \t]*(?:ROOT )?%?([\w.\-]+) = (\([^()\n]*\)|\S+) ([\w\-]+)\(([^()\n]*)\)", re.M)
_ARRAY = re.compile(r"\b([a-z]+\d*(?:e\d+m\d+\w*)?)\[([\d,]*)\]")
_BITS = {"pred": 8, "s4": 4, "u4": 4, "s8": 8, "u8": 8, "s16": 16, "u16": 16, "f16": 16, "bf16": 16}
_BITS |= {"s32": 32, "u32": 32, "f32": 32, "s64": 64, "u64": 64, "f64": 64, "c64": 64, "c128": 128}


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


def shape_bytes(shape: str) -> int:
    """Bytes of an HLO shape string such as 'bf16[32768,64]{1,0}' or a tuple of them
    (8-bit floats and other unlisted element types count 1 byte an element)."""
    total = 0
    for dtype, dims in _ARRAY.findall(shape):
        n = int(np.prod([int(d) for d in dims.split(",") if d])) if dims else 1
        total += n * _BITS.get(dtype, 8) // 8
    return total


def hlo_bytes(hlo_text: str) -> dict[str, int]:
    """Instruction name -> bytes of its operands and result, for every instruction of a
    compiled module (names are unique across its computations). A custom call's tuple result
    counts only its first element: cuBLAS returns its scratch workspace beside the product."""
    instructions = _DEF.findall(hlo_text)
    shapes = {name: shape for name, shape, _, _ in instructions}
    out = {}
    for name, shape, opcode, operands in instructions:
        if opcode == "custom-call" and shape.startswith("("):
            shape = _ARRAY.search(shape).group(0)
        reads = sum(shape_bytes(shapes.get(o, "")) for o in re.findall(r"%([\w.\-]+)", operands))
        out[name] = shape_bytes(shape) + reads
    return out


def copy_bandwidth(megabytes: int, reps: int = 5) -> float:
    """Bytes/s of a jitted elementwise pass over a bfloat16 array of `megabytes` (read once,
    written once): the bandwidth a memory-bound kernel can reach on this device."""
    x = jnp.ones((megabytes * 2**19,), jnp.bfloat16)
    _, times = compile_and_time(lambda a: a * 2, (x,), reps)
    return 2 * x.nbytes / median(times)


def bytes_by_part(rows: list[dict]) -> list[dict]:
    """Kernel rows with bytes (`mb_per_call`, `excess_ms`, `runs`) summed by part: kernel ms, the
    GB their instructions name per iteration (once a run), that over the ms (the part's mean
    rate) and the ms its bytes do not explain at the probe's rate; most unexplained first."""
    acc: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0, 0.0])
    for r in rows:
        a = acc[r["part"]]
        a[0] += r["ms"]
        a[1] += r["mb_per_call"] * r["runs"] / 1e3
        a[2] += max(r["excess_ms"], 0.0)
    out = [
        dict(part=k, ms=ms, gb=gb, gb_per_s=gb / ms * 1e3 if ms else None, unexplained_ms=u)
        for k, (ms, gb, u) in acc.items()
    ]
    return sorted(out, key=lambda r: -r["unexplained_ms"])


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


def executions(events: list[tuple[str, float, float]]) -> collections.Counter:
    """How many times each op ran: its kernels in one unbroken run (in start order) are one
    execution, so a cuBLAS call that launches two kernels counts once. All streams are merged: a
    copy on another stream that starts between an op's kernels splits the run (more runs, so more
    bytes: the safe side), and an op run twice with nothing between would count once (in a
    training program, loop bodies put other ops between)."""
    runs: collections.Counter = collections.Counter()
    prev = None
    for op, _, _ in sorted(events, key=lambda e: e[1]):
        runs[op] += op != prev
        prev = op
    return runs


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
    p.add_argument("--bandwidth-mb", type=int, default=1024, help="array size of the bandwidth probe")
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args()
    print(f"device {device_name()}  versions {versions()}")
    cfg = config_lib.load(args.config, args.overrides)
    prog = build_program(cfg)
    state = start_state(prog, cfg)
    t0 = time.perf_counter()
    compiled = jax.jit(lambda s: prog.run(s, args.iterations)).lower(state).compile()
    print(f"compile {time.perf_counter() - t0:.1f} s")
    hlo_text = compiled.as_text()  # megabytes for the training program: printed once
    sources, nbytes = hlo_sources(hlo_text), hlo_bytes(hlo_text)
    jax.block_until_ready(compiled(state))  # warm-up
    trace_dir = tempfile.mkdtemp(prefix="jaxnav_trace_")
    jax.profiler.start_trace(trace_dir)
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(state))
    wall = time.perf_counter() - t0
    jax.profiler.stop_trace()
    events, lines_read = kernel_events(trace_dir)
    events = [(_instruction(op, sources), s, d) for op, s, d in events]  # kernel -> instruction names
    print("trace lines:", "; ".join(lines_read))
    n_it = args.iterations
    kernel_ns = sum(d for _, _, d in events)
    by_line: dict[tuple[str, str, str], list[float]] = collections.defaultdict(lambda: [0.0, 0, ""])
    by_file: dict[tuple[str, str], float] = collections.defaultdict(float)
    by_part: dict[str, float] = collections.defaultdict(float)
    by_instr: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0])
    unmatched: collections.Counter = collections.Counter()
    graph_ns = 0.0  # kernels inside a CUDA graph: named for the graph, so never matched
    if not events:
        raise SystemExit(f"no kernels found in the trace (lines: {lines_read})")
    for op, _, d in events:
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
        by_instr[op][0] += d
        by_instr[op][1] += 1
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

    bandwidth = copy_bandwidth(args.bandwidth_mb)
    # `calls` counts kernels, `runs` executions: an instruction that launches two kernels a run
    # (a gemm with its split-K pass) is charged its bytes once a run (session 72 charged them per
    # kernel, and so overstated the update's bytes by 12%).
    kernel_rows = []
    runs = executions(events)
    for op, (d, count) in by_instr.items():
        op_name, where, path = sources.get(op, ("?", "?", "?"))
        b = nbytes.get(op)
        row = dict(kernel=op, line=where, part=part(path, op_name), ms=d * ms, calls=count / n_it)
        row["runs"] = runs[op] / n_it
        if b is not None:
            row |= dict(mb_per_call=b / 1e6, gb_per_s=b * runs[op] / d if d else None)
            row["excess_ms"] = row["ms"] - 1e3 * b * row["runs"] / bandwidth
        kernel_rows.append(row)
    kernel_rows.sort(key=lambda r: -r.get("excess_ms", r["ms"]))
    named = [r for r in kernel_rows if "mb_per_call" in r]
    # Each kernel's time, capped at what its bytes need: overcounted bytes explain no more than
    # the kernel's own time, so the rest is a lower bound on the time bytes do not explain.
    explained = sum(r["ms"] - max(r["excess_ms"], 0.0) for r in named)
    unexplained = summary["kernel_ms_per_iteration"] - explained
    print(
        f"\ncopy bandwidth {bandwidth / 1e9:,.0f} GB/s: at that rate the kernels' bytes explain at most"
        f" {explained:.1f} ms of the {summary['kernel_ms_per_iteration']:.1f} ms of kernel time per"
        f" iteration, leaving at least {unexplained:.1f} ms ({len(named)} of {len(kernel_rows)} kernels"
        " matched to an instruction)"
    )
    # The probe is a wall-clock time of one jitted call: kernels that beat its rate (session 72,
    # an H100: 2.1 TB/s probed, the update's kernels 2.7 TB/s on average) say it is low, and
    # then the parts' own rates (gb_per_s) are the better reading.
    above = sum(r["ms"] for r in named if (r["gb_per_s"] or 0.0) > bandwidth / 1e9)
    print(f"kernels faster than the probe's rate: {above:.1f} ms per iteration")
    summary |= dict(copy_bandwidth_gb_per_s=bandwidth / 1e9, ms_explained_by_bytes=explained, ms_above_probe_rate=above)
    part_bytes_rows = bytes_by_part(named)
    print_table(part_bytes_rows, ["part", "ms", "gb", "gb_per_s", "unexplained_ms"])
    print(f"\ntop {args.top} kernels by time their bytes do not explain")
    cols = ["kernel", "line", "part", "ms", "calls", "runs", "mb_per_call", "gb_per_s", "excess_ms"]
    print_table([{**r, "part": r["part"][:24]} for r in kernel_rows[: args.top]], cols)
    write_json(
        args.json,
        config=args.config,
        overrides=args.overrides,
        iterations=n_it,
        summary=summary,
        by_part=part_rows,
        by_file=file_rows,
        by_line=line_rows,
        by_part_bytes=part_bytes_rows,
        by_kernel=kernel_rows,
    )


if __name__ == "__main__":
    main()
