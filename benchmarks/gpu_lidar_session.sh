#!/usr/bin/env bash
# One GPU command (~5 min): the LiDAR cast A/B of session 56 (commit 74e55c2), JSON into $OUT.
# The env and the scans alone at 16,384 envs with the current `pairs` cast, session 55's cast and
# `per_obstacle`, in one process and interleaved (a throwaway program first: a process's first
# program has run 5% fast); the 1,000-slot flatness row; then training of the paper config with
# each cast, in fresh processes, the default twice.
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxnav_jit_cache}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
t=$(date +%s)
timeout 200 python -m benchmarks.env_throughput --num-envs 16384 --steps 100 --reps 3 \
  --variants physics env env-cast55 env-per-obstacle lidar lidar-cast55 lidar-per-obstacle \
  env-per-obstacle env-cast55 env --json "$OUT/env_cast.json"
echo "[lidar] env A/B done after $(( $(date +%s) - t )) s"
timeout 60 python -m benchmarks.env_throughput --num-envs 16384 --slots 300 1000 --steps 100 --reps 3 \
  --variants env --json "$OUT/env_slots.json"
echo "[lidar] slots done after $(( $(date +%s) - t )) s"
for cast in pairs per_obstacle pairs; do
  timeout 100 python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3 \
    --env-multipliers 1 --json "$OUT/train_$cast.$(date +%s).json" env.lidar.cast=$cast
  echo "[lidar] train $cast done after $(( $(date +%s) - t )) s"
done
ls -la "$OUT"
