#!/usr/bin/env bash
# One GPU command: the fused Pallas encoder (network.rollout_encoder=pallas) against XLA's
# rollout forward, then paper-config training in alternating fresh processes while time lasts.
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null
timeout "${FWD_S:-270}" python -m benchmarks.rollout_forward \
  --variants ${VARIANTS:-xla pallas pallas:b32 pallas:b64 xla} --json "$OUT/rollout_forward.json"
for r in ${TRAIN:-xla pallas pallas xla}; do
  [ "$SECONDS" -lt "${STOP_S:-470}" ] || { echo "skipping training run $r at ${SECONDS}s"; continue; }
  timeout 110 python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3 \
    --json "$OUT/train_$r.$SECONDS.json" network.rollout_encoder="$r" ${EXTRA}
done
