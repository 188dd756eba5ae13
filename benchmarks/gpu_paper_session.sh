#!/usr/bin/env bash
# One GPU command (<= 10 min): the paper curriculum (configs/paper.yaml), an export and
# (EVAL=1) its evaluation on 1,024 fixed-seed episodes per density, all into $OUT.
#   STAGES       env steps of the three curriculum stages, e.g. "60000000 60000000 300000000"
#                (default: configs/paper.yaml's)
#   TRAIN_MIN    wall-clock cap of the training call in minutes (it checkpoints and stops)
#   SEED         training seed
#   SKIP_NET=0   also run the encoder-layer benchmark first
#   EVAL=1       evaluate on the GPU too (else evaluate the exported policy elsewhere)
#   EXTRA        further key=value overrides
#   CONFIG       run config (default configs/paper.yaml; e.g. configs/finetune_300.yaml)
#   NAME         name of the run and its tarball (default paper_s$SEED)
#   FROM         a learner export (a run dir without env state, e.g. from an earlier call's
#                tarball, committed or untracked in the working tree): continue it with
#                --resume (its own config.yaml; STAGES, SEED and EXTRA are then ignored)
# The tarball holds the policy and the learner state (about 2 MB): FROM for the next call.
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
STAGE_ARGS=()
if [ -n "$STAGES" ]; then
  read -r S0 S1 S2 <<< "$STAGES"
  STAGE_ARGS=(curriculum.0.env_steps="$S0" curriculum.1.env_steps="$S1" curriculum.2.env_steps="$S2")
fi
TRAIN_MIN=${TRAIN_MIN:-6}
SEED=${SEED:-0}
NAME=${NAME:-paper_s$SEED}
CONFIG=${CONFIG:-configs/paper.yaml}
RUN=/tmp/$NAME
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxnav_jit_cache}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
git log --oneline -1
if [ "${SKIP_NET:-1}" != 1 ]; then
  timeout 120 python -m benchmarks.network_variants --variants mlp shifted folded folded-bf16 --json "$OUT/net.json"
fi
LIMIT="$(python3 -c "print(int($TRAIN_MIN * 60 + 90))")"
rm -rf $RUN /tmp/export_$NAME  # a warm machine may hold an earlier call's run
if [ -n "$FROM" ]; then
  cp -r "$FROM" $RUN
  timeout "$LIMIT" python -m jaxnav.train --run-dir $RUN --resume --stop-after-minutes "$TRAIN_MIN"
else
  timeout "$LIMIT" python -m jaxnav.train --config "$CONFIG" --run-dir $RUN \
    --stop-after-minutes "$TRAIN_MIN" seed="$SEED" "${STAGE_ARGS[@]}" $EXTRA
fi
python - <<PY
from jaxnav import checkpoint
checkpoint.export_policy("$RUN", "/tmp/export_$NAME", learner=True, note="exported by benchmarks/gpu_paper_session.sh")
PY
cp $RUN/metrics.jsonl $RUN/learning_curves.png /tmp/export_$NAME/ 2>/dev/null
tar czf "$OUT/$NAME.tgz" -C /tmp export_$NAME
if [ "${EVAL:-0}" = 1 ]; then
  timeout 150 python -m jaxnav.evaluate --checkpoint /tmp/export_$NAME --episodes 1024 --json "$OUT/eval_$NAME.json"
fi
ls -la "$OUT"
