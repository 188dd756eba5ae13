#!/usr/bin/env bash
# One GPU command (about 7 min), JSON into $OUT, cheapest-to-most-informative first so that a
# cut-short call still returns the A/Bs: a candidate override against the paper config. Session 36
# (one H200) split an iteration kernel by kernel: the update's network was 57% of the kernel time,
# the encoder's sums over the batch in the backward 26% (conv1 + conv2's bias sums 28 of 193 ms).
# The network candidates this script A/B'd since were all slower or no faster and have been
# removed (benchmarks/RESULTS.md, sessions 37-61). NAME names the candidate and CAND its
# overrides, space-separated (both required, e.g. NAME=folded CAND=network.conv_impl=folded);
# VARIANTS, if set, are benchmarks.network_variants variants to time for part 1 (e.g.
# "hybrid-bf16 folded-bf16"):
# 1. (with VARIANTS) the update alone of those variants (~25 s each; a timeout of 40 + 25 per variant);
# 2. training throughput of the paper config in fresh processes on one card, alternating:
#    default, candidate, default, candidate (two fresh runs of one setting spread up to 3.6%);
# 3. the kernel profile with the candidate and XLA's command buffers off (inside a CUDA graph
#    kernels lose their sources), to set beside session 36's prof_paper_nocmdbuf.json;
# 4. (not with QUICK=1) the env alone at 16,384 envs (#5's 10M target).
# Timeouts below are without part 1, which adds 90 s.
# NOPROF=1: parts 1-2 only (385 s of timeouts), to leave device time for a recipe run after it.
# SHORT=1: part 1 and one fresh training run of each setting (215 s of timeouts), for when little
# device time is left; a single pair cannot tell a difference under about 4% from run-to-run spread.
# PROF_DEFAULT=1: part 3 profiles the paper config as shipped, not the candidate.
# QUICK=1: parts 1-3 (505 s of timeouts; in session 38 the layout A/B's parts 1-3 took 425 s).
# All parts: 585 s of timeouts; with part 1, 675 s, more than one device command may take (600 s).
# The working tree plus .whl/ must stay under the device's 64 MiB.
set -o pipefail
: "${NAME:?set NAME (the candidate) and CAND (its override)}" "${CAND:?set CAND (the override to A/B)}"
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
git log --oneline -1
t=$(date +%s)
say() { echo "[profile] $1 after $(( $(date +%s) - t )) s"; }
if [ -n "$VARIANTS" ]; then
  # About 25 s per variant (compiles included) after 10 s of start-up.
  nv=$(wc -w <<< "$VARIANTS")
  timeout $(( 40 + 25 * nv )) python -m benchmarks.network_variants --variants $VARIANTS --json "$OUT/update_$NAME.json"
  say "update alone done"
fi
# The second run of each setting loads its executable from the persistent cache (compile time is
# then the cache load; the timed steps are the same program), which saves about 80 s.
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxnav_jit_cache}
TT="python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3"
# The first process on a fresh machine ran past 85 s in session 65 (every later one took under 60).
timeout 130 $TT --json "$OUT/tt_default_1.json"
timeout 85 $TT --json "$OUT/tt_${NAME}_1.json" $CAND
[ -n "$SHORT" ] && { say "short A/B done"; exit 0; }
timeout 85 $TT --json "$OUT/tt_default_2.json"
timeout 85 $TT --json "$OUT/tt_${NAME}_2.json" $CAND
say "A/Bs done"
[ -n "$NOPROF" ] && exit 0
PROF="python -m benchmarks.profile_kernels --config configs/paper.yaml --iterations 2"
pname=$NAME pcand=$CAND
[ -n "$PROF_DEFAULT" ] && pname=default pcand=
XLA_FLAGS=--xla_gpu_enable_command_buffer= timeout 120 $PROF --top 45 --json "$OUT/prof_${pname}_nocmdbuf.json" \
  $pcand
say "kernels done"
[ -n "$QUICK" ] && exit 0
timeout 80 python -m benchmarks.env_throughput --num-envs 16384 --variants env --steps 100 --json "$OUT/env16k.json"
say "done"
