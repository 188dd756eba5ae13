#!/usr/bin/env bash
# One GPU command (~4 min): the cull's candidate lists (`lidar.candidates`, session 58) against
# ranking every slot. The env at 16,384 envs, 300 and 1,000 slots, interleaved in one process
# after a throwaway first program; then paper-config training in fresh processes, the default
# first and last. JSON into $OUT.
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxnav_jit_cache}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
t=$(date +%s)
timeout 200 python -m benchmarks.env_throughput --num-envs 16384 --slots 300 1000 --steps 100 --reps 3 \
  --variants physics env env-candidates env-candidates env --json "$OUT/env_candidates.json"
echo "[candidates] env A/B done after $(( $(date +%s) - t )) s"
for c in 0 64 0; do
  timeout 100 python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3 \
    --env-multipliers 1 --json "$OUT/train_c$c.$(date +%s).json" env.lidar.candidates=$c
  echo "[candidates] train candidates=$c done after $(( $(date +%s) - t )) s"
done
ls -la "$OUT"
