#!/usr/bin/env bash
# A/B of a candidate that is a patch, not a config option (a change to the shipped program that
# computes the same function: no option to keep if it loses). One GPU command, after the device
# preamble, JSON into $OUT, alternating fresh processes on one card:
# 1. the update alone (`benchmarks.network_variants`, the paper network): base, candidate, base,
#    candidate (about 25 s each);
# 2. training throughput of the paper config: candidate, base, candidate, base (the first one
#    compiles cold, the others mostly load from the persistent cache).
# The tree is the committed one (`git checkout -- jaxnav` between runs), with the patch applied
# for the candidate's runs, and left as committed at the end.
#   PATCH=benchmarks/candidates/act_after_layout.patch bash benchmarks/gpu_patch_ab.sh
# UPD_ARGS and TT_ARGS replace the two benchmarks' arguments (small sizes to try it on a CPU).
# TT=0 skips part 2 (a screen: the update alone). About 250 s on a GPU, 100 s with TT=0 (timeouts:
# 4 x 60 + 4 x 80 s).
set -o pipefail
: "${PATCH:?set PATCH to a patch file of the candidate}"
OUT=${OUT:-/tmp/jaxnav_out}
UPD_ARGS=${UPD_ARGS:---variants bmm_cm-bf16}
TT_ARGS=${TT_ARGS:---config configs/paper.yaml --iterations 3 --reps 3}
mkdir -p "$OUT"
cp "$PATCH" /tmp/candidate.patch  # the patch file may itself be under jaxnav/ one day
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null
git log --oneline -1
git diff --quiet -- jaxnav || { echo "jaxnav/ has uncommitted changes: commit them first"; exit 1; }
git apply --check /tmp/candidate.patch || exit 1
t0=$(date +%s)
stamp() { echo "[s] $1 $(($(date +%s) - t0))"; }
use() {
  git checkout -q -- jaxnav
  if [ "$1" = cand ]; then git apply /tmp/candidate.patch || exit 1; git diff --shortstat -- jaxnav; fi
}
n=0
for v in base cand base cand; do
  n=$((n + 1)); use $v; echo "== update alone, $v ($n)"
  # shellcheck disable=SC2086
  timeout 60 python -m benchmarks.network_variants $UPD_ARGS --json "$OUT/upd_${n}_$v.json"
  stamp "upd_${n}_$v"
done
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxnav_jit_cache}
[ "${TT:-1}" = 0 ] && { use base; exit 0; }
for v in cand base cand base; do
  n=$((n + 1)); use $v; echo "== training, $v ($n)"
  # shellcheck disable=SC2086
  timeout 80 python -m benchmarks.train_throughput $TT_ARGS --json "$OUT/tt_${n}_$v.json"
  stamp "tt_${n}_$v"
done
use base
