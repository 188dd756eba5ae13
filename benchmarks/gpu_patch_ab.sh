#!/usr/bin/env bash
# A/B of a candidate that is a patch, not a config option (a change to the shipped program that
# computes the same function: no option to keep if it loses); `gpu_profile_session.sh` parts 1-2
# do the same for a config override. One GPU command, after the device preamble, JSON into $OUT,
# alternating fresh processes on one card:
# 1. the update alone (`benchmarks.network_variants`, the paper network): base, candidate, base,
#    candidate (about 25 s each);
# 2. training throughput of the paper config: candidate, base, candidate, base (the first one
#    compiles cold, the others mostly load from the persistent cache);
# 0. with ENV=1, first the environment alone (`benchmarks.env_throughput`, 16,384 envs): base,
#    candidate, base, candidate (about 30 s each), for a candidate in the env.
# The base is `jaxnav/` as the command found it (copied aside and put back before every run and at
# the end), with the patch applied for the candidate's runs. Not `git checkout`: the device's copy
# of `.git` may name an older commit than the tree it was sent (session 74 lost an A/B to that).
#   PATCH=benchmarks/candidates/NAME.patch bash benchmarks/gpu_patch_ab.sh
# Each run's JSON goes to $RUNS, and after every run `benchmarks.ab_summary` rewrites $OUT/ab.json
# (all runs so far, each part's means and candidate / base ratios) and prints the table at the
# end: the device returns only about 8 files from $OUT (a run that wrote nine lost one, session 71).
# UPD_ARGS and TT_ARGS replace the two benchmarks' arguments (small sizes to try it on a CPU).
# TT=0 skips part 2 (a screen: the update alone), UPD=0 part 1 (a candidate outside the network).
# About 250 s on a GPU, 100 s with TT=0 (timeouts: 90 + 3 x 60 + 130 + 3 x 80 s); ENV=1 adds about 120
# s (ENV_ARGS). AB_JSON names the summary file (two A/Bs in one command keep both).
# Do not wrap it in a shorter outer `timeout`: that kills this shell but not the benchmark it is
# running, which then runs beside the next command (session 80 lost a pair of runs to that).
set -o pipefail
: "${PATCH:?set PATCH to a patch file of the candidate}"
OUT=${OUT:-/tmp/jaxnav_out}
UPD_ARGS=${UPD_ARGS:---variants bmm_cm-bf16}
TT_ARGS=${TT_ARGS:---config configs/paper.yaml --iterations 3 --reps 3}
ENV_ARGS=${ENV_ARGS:---num-envs 16384 --variants env --reps 5}
AB_JSON=${AB_JSON:-$OUT/ab.json}
RUNS=${RUNS:-/tmp/jaxnav_ab_runs}
mkdir -p "$OUT"
rm -rf "$RUNS" && mkdir -p "$RUNS"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null
git log --oneline -1
# Only the patch's jaxnav/ part is applied (a candidate may carry its tests too): restore() puts
# back jaxnav/ alone (session 81 lost an A/B to a patch that also added tests/ files).
APPLY=(git apply --include='jaxnav/*' "$PATCH")
"${APPLY[@]}" --check || exit 1
BASE=$RUNS/jaxnav_base
cp -a jaxnav "$BASE"
restore() { rm -rf jaxnav && cp -a "$BASE" jaxnav; }
trap restore EXIT  # also at the end: jaxnav/ is left as found
t0=$(date +%s)
n=0
# ab NAME "SETTINGS" FIRST_TIMEOUT TIMEOUT BENCHMARK ARGS: one fresh process per setting, in order,
# the tree switched before each (base: as committed; cand: with the patch).
ab() {
  local name=$1 settings=$2 limit=$3 next=$4 bench=$5 args=$6 v
  for v in $settings; do
    n=$((n + 1))
    restore
    if [ "$v" = cand ]; then "${APPLY[@]}" || exit 1; "${APPLY[@]}" --stat | tail -1; fi
    echo "== $name, $v ($n)"
    # shellcheck disable=SC2086
    timeout "$limit" python -m "$bench" $args --json "$RUNS/${name}_${n}_$v.json"
    echo "[s] ${name}_${n}_$v $(($(date +%s) - t0))"
    python -m benchmarks.ab_summary "$RUNS" --json "$AB_JSON" --quiet
    limit=$next
  done
}
[ "${ENV:-0}" = 1 ] && ab env "base cand base cand" 60 60 benchmarks.env_throughput "$ENV_ARGS"
[ "${UPD:-1}" != 0 ] && ab upd "base cand base cand" 90 60 benchmarks.network_variants "$UPD_ARGS"
if [ "${TT:-1}" != 0 ]; then
  export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxnav_jit_cache}
  # The first training process compiles cold: it ran past 85 s on a fresh machine in session 65.
  ab tt "cand base cand base" 130 80 benchmarks.train_throughput "$TT_ARGS"
fi
echo "== candidate / base (means; pairs: each side-by-side pair of runs)"
python -m benchmarks.ab_summary "$RUNS" --json "$AB_JSON"
