#!/usr/bin/env bash
# One GPU command (about 7 min, #5's next step), JSON into $OUT, cheapest-to-most-informative
# first so that a cut-short call still returns the A/Bs. Session 35 (one H200) ran the session-19
# A/Bs: the flat optimizer won (1.13x, now configs/paper.yaml's), command buffers around loops
# (0.96x) and the `dense` lowering (0.98x) lost; they are no longer run here.
# 1. training throughput of the paper config in fresh processes on one card: its defaults (Adam
#    over one flat vector); per-leaf Adam (ppo.flat_optimizer=false), the baseline beside it;
# 2. where a training iteration's device time goes, kernel by kernel and by jaxnav source line
#    (benchmarks.profile_kernels), with XLA's command buffers off: inside a CUDA graph the
#    kernels lose their sources (session 35: 94% of the kernel time had none);
# 3. the same profile with the defaults (command buffers on), for the busy share of the wall;
# 4. (not with QUICK=1) no autotuning (compile time), the profile with network.encoder=mlp (the
#    trainer without the convs) and the env alone at 16,384 envs (#5's 10M target).
# QUICK=1: parts 1-3, about 5 min (the timeouts add up to 410 s). All parts: about 7 min, the
# timeouts add up to 690 s, more than one device command may take (600 s).
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
git log --oneline -1
t=$(date +%s)
TT="python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3"
timeout 85 $TT --json "$OUT/tt_default.json"
timeout 85 $TT --json "$OUT/tt_per_leaf_adam.json" ppo.flat_optimizer=false
echo "[profile] A/Bs done after $(( $(date +%s) - t )) s"
PROF="python -m benchmarks.profile_kernels --config configs/paper.yaml --iterations 2"
XLA_FLAGS=--xla_gpu_enable_command_buffer= timeout 120 $PROF --top 45 --json "$OUT/prof_paper_nocmdbuf.json"
echo "[profile] kernels done after $(( $(date +%s) - t )) s"
timeout 120 $PROF --top 10 --json "$OUT/prof_paper.json"
[ -n "$QUICK" ] && { echo "[profile] done after $(( $(date +%s) - t )) s"; exit 0; }
XLA_FLAGS=--xla_gpu_autotune_level=0 timeout 100 $TT --json "$OUT/tt_autotune0.json"
timeout 100 $PROF --top 20 --json "$OUT/prof_mlp.json" network.encoder=mlp
timeout 80 python -m benchmarks.env_throughput --num-envs 16384 --variants env --steps 100 --json "$OUT/env16k.json"
echo "[profile] done after $(( $(date +%s) - t )) s"
