#!/usr/bin/env bash
# One GPU command (about 6 minutes): the paper config's compile time under XLA flag variants,
# each in a fresh process with no persistent cache.
# 1. `benchmarks.compile_time` (init, then a 10-iteration chunk, compiled one after the other
#    on the main thread; then steps/s): XLA's defaults, autotuning off, Triton GEMMs off.
# 2. The recipe's own startup: `python -m jaxnav.train` for one 50-iteration chunk (its first
#    compile overlapped with drawing the first state), with the defaults and autotuning off.
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
unset JAX_COMPILATION_CACHE_DIR
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null
git log --oneline -1
variant() {  # name, XLA_FLAGS
  echo "== compile_time $1: XLA_FLAGS='$2'"
  XLA_FLAGS="$2" timeout 150 python -m benchmarks.compile_time --config configs/paper.yaml \
    --iterations 10 --reps 3 --json "$OUT/compile_$1.json"
}
cli() {  # name, XLA_FLAGS
  echo "== train CLI $1: XLA_FLAGS='$2'"
  rm -rf "/tmp/cli_$1"
  XLA_FLAGS="$2" timeout 150 python -m jaxnav.train --config configs/paper.yaml --run-dir "/tmp/cli_$1" \
    --quiet --stop-after-minutes 0.01
  head -n 1 "/tmp/cli_$1/metrics.jsonl" > "$OUT/cli_$1_first_row.json"
  python3 -c "import json; r = json.load(open('$OUT/cli_$1_first_row.json')); \
print(f\"first chunk done at {r['wall_s']:.1f} s, {r['steps_per_s']:,.0f} env steps/s\")"
}
variant default ""
variant autotune0 "--xla_gpu_autotune_level=0"
variant notriton "--xla_gpu_enable_triton_gemm=false"
cli default ""
cli autotune0 "--xla_gpu_autotune_level=0"
