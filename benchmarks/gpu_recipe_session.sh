#!/usr/bin/env bash
# One GPU command (<= 10 min) of the shipped recipe for one seed (the curriculum, then the
# fine-tune at 300) through benchmarks.time_to_target. Run the same command again until it
# prints the evaluation; each call writes $OUT/ttt_s$SEED.tgz (every trained phase's learner
# export, about 2 MB each) and $OUT/ttt_s$SEED.json.
#   SEED     training seed (default 2)
#   CARRY    the tarball an earlier call wrote, carried back in a folder git ignores (e.g.
#            gpu_carry/ with `/gpu_carry/` in .git/info/exclude): unpacked into the run dir
#            when this machine is a fresh one, so the recipe goes on (a warm resume)
#   BUDGET   seconds this whole command may take (default 575; the device allows 600)
#   CONFIGS  phase configs (default: configs/paper.yaml configs/finetune_300.yaml)
#   EXTRA    further key=value overrides for every phase
#   CKPT_EVERY  chunks between checkpoints (default 25: every 250 iterations of the configs'
#            10-iteration chunks; a stopped call and the end of a stage or phase always save)
#   EPISODES evaluation episodes per density (default 1024)
#   PHASES   work on at most this many phases in this call (time_to_target --max-phases): with
#            PHASES=1 the first call ends after the curriculum, and the fine-tune runs whole in
#            the next call instead of paying a second startup for a split inside it (set it on
#            the first call only: a call that still has curriculum left would stop after it)
# Training stops early enough to leave MARGIN s (75) for the last chunk, its checkpoint and the export;
# the GPU evaluation that follows the last phase may be cut by BUDGET: then evaluate the
# exported policy elsewhere (python -m jaxnav.evaluate --checkpoint DIR --json FILE).
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
SEED=${SEED:-2}
BUDGET=${BUDGET:-575}
CONFIGS=${CONFIGS:-configs/paper.yaml configs/finetune_300.yaml}
RUN=${RUN:-/tmp/ttt_s$SEED}
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxnav_jit_cache}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null
git log --oneline -1
if [ ! -d "$RUN" ] && [ -n "$CARRY" ]; then
  echo "fresh machine: going on from $CARRY"
  mkdir -p "$RUN" && tar xzf "$CARRY" -C "$RUN" || exit
fi
MARGIN=75
LEFT=$((BUDGET - SECONDS))
[ "$LEFT" -gt "$MARGIN" ] || { echo "BUDGET=$BUDGET: only $LEFT s left, need more than $MARGIN" >&2; exit 2; }
MIN=$(python3 -c "print(round(($LEFT - $MARGIN) / 60, 2))")
echo "$LEFT s left: training stops after $MIN min"
# shellcheck disable=SC2086  # CONFIGS and EXTRA are word lists
timeout "$LEFT" python -m benchmarks.time_to_target --quiet --run-dir "$RUN" \
  --stop-after-minutes "$MIN" --episodes "${EPISODES:-1024}" --export "$OUT/ttt_s$SEED.tgz" --json "$OUT/ttt_s$SEED.json" \
  ${PHASES:+--max-phases "$PHASES"} $CONFIGS seed="$SEED" checkpoint_every="${CKPT_EVERY:-25}" $EXTRA
