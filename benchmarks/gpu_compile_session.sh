#!/usr/bin/env bash
# One GPU command (about 5-6 minutes): the paper config's startup, each variant in a fresh
# process with no persistent cache.
#   ROUND=flags    XLA flag variants (session 51's first command): `benchmarks.compile_time`
#                  (`--startup serial`, the order it then had) with XLA's defaults, autotuning off
#                  and Triton GEMMs off; then the train CLI's startup for one 50-iteration chunk
#                  with the defaults and autotuning off (the CLI now overlaps the two compiles).
#   ROUND=startup  (default) init compiled before the chunk (`--startup serial`, the trainer up
#                  to session 51) against beside it (`overlap`, the trainer since); autotuning
#                  at level 1 (autotuned, without the buffer checks); the train CLI's startup.
#   ROUND=spread   the cold compile's spread (38-60 s in session 64's recipes): the defaults
#                  and autotuning at level 1 alternating, three fresh processes each, with the
#                  overlap (about 7 minutes; session 51 saw level 1 compile 7.6 s faster in one
#                  process each, at 0.987x the steps/s).
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
unset JAX_COMPILATION_CACHE_DIR
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null
git log --oneline -1
variant() {  # name, XLA_FLAGS, compile_time arguments...
  local name=$1 flags=$2
  shift 2
  echo "== compile_time $name: XLA_FLAGS='$flags' $*"
  XLA_FLAGS="$flags" timeout 150 python -m benchmarks.compile_time --config configs/paper.yaml \
    --iterations 10 --reps 3 --json "$OUT/compile_$name.json" "$@"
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
if [ "${ROUND:-startup}" = flags ]; then
  variant default "" --startup serial
  variant autotune0 "--xla_gpu_autotune_level=0" --startup serial
  variant notriton "--xla_gpu_enable_triton_gemm=false" --startup serial
  cli default ""
  cli autotune0 "--xla_gpu_autotune_level=0"
elif [ "$ROUND" = spread ]; then
  for i in 1 2 3; do
    variant "default_$i" "" --startup overlap
    variant "autotune1_$i" "--xla_gpu_autotune_level=1" --startup overlap
  done
else
  variant serial "" --startup serial
  variant overlap "" --startup overlap
  variant autotune1 "--xla_gpu_autotune_level=1" --startup serial
  cli overlap ""
fi
