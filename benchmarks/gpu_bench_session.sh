#!/usr/bin/env bash
# One GPU command (~6 min): the #5 benchmarks not yet measured on a GPU, JSON into $OUT, the
# peer comparison first. PROFILE=1 also runs the iteration split; MULT sets train_throughput's
# env multipliers (default "2 4": 1x is the training CLI's own figure).
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxnav_jit_cache}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
t=$(date +%s)
timeout 150 python -m benchmarks.vs_brax --config configs/paper.yaml --iterations 3 --reps 3 --json "$OUT/vs_brax.json"
echo "[bench] brax done after $(( $(date +%s) - t )) s"
timeout 70 python -m benchmarks.env_throughput --num-envs ${ENVS:-4096 16384 65536} --variants env --steps 100 --json "$OUT/env.json"
timeout 40 python -m benchmarks.env_throughput --num-envs 16384 --slots 1000 --variants env --steps 100 --json "$OUT/env_1000.json"
echo "[bench] env done after $(( $(date +%s) - t )) s"
timeout 130 python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3 --env-multipliers ${MULT:-2 4} --json "$OUT/train.json"
echo "[bench] train done after $(( $(date +%s) - t )) s"
if [ "${PROFILE:-0}" = 1 ]; then
  timeout 100 python -m benchmarks.profile_split --config configs/paper.yaml --json "$OUT/profile.json"
  echo "[bench] profile done after $(( $(date +%s) - t )) s"
fi
ls -la "$OUT"
