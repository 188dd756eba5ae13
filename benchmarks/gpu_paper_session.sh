#!/usr/bin/env bash
# One GPU command (<= 10 min): encoder-layer benchmark, then the paper curriculum (folded convs),
# its evaluation on 1,024 fixed-seed episodes per density, and a policy-only export, all into $OUT.
#   STAGE_STEPS  env steps per curriculum stage (default 60M; the paper config says 100M)
#   TRAIN_MIN    wall-clock cap of the training call in minutes (it checkpoints and stops)
#   SEED         training seed
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
STAGE_STEPS=${STAGE_STEPS:-60000000}
TRAIN_MIN=${TRAIN_MIN:-6}
SEED=${SEED:-0}
RUN=/tmp/paper_s$SEED
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
git log --oneline -1
if [ "${SKIP_NET:-0}" != 1 ]; then
  timeout 120 python -m benchmarks.network_variants --variants mlp shifted folded folded-bf16 --json "$OUT/net.json"
fi
timeout $((TRAIN_MIN * 60 + 90)) python -m jaxnav.train --config configs/paper.yaml --run-dir $RUN \
  --stop-after-minutes "$TRAIN_MIN" seed="$SEED" network.conv_impl=folded \
  curriculum.0.env_steps="$STAGE_STEPS" curriculum.1.env_steps="$STAGE_STEPS" curriculum.2.env_steps="$STAGE_STEPS" $EXTRA
timeout 150 python -m jaxnav.evaluate --checkpoint $RUN --episodes 1024 --json "$OUT/eval_s$SEED.json"
python - <<PY
from jaxnav import checkpoint
checkpoint.export_policy("$RUN", "/tmp/export_s$SEED", note="exported by benchmarks/gpu_paper_session.sh")
PY
cp $RUN/metrics.jsonl $RUN/learning_curves.png /tmp/export_s$SEED/ 2>/dev/null
tar czf "$OUT/paper_s$SEED.tgz" -C /tmp export_s$SEED
ls -la "$OUT"
