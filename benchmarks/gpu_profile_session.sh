#!/usr/bin/env bash
# One GPU command (about 7 min, #5's next step), JSON into $OUT, cheapest-to-most-informative
# first so that a cut-short call still returns the A/Bs. Session 36 (one H200) split an iteration
# kernel by kernel with command buffers off: the encoder's bias and depthwise-tap gradient sums
# were 26% of the kernel time. This script A/Bs `network.bias_grad`:
# 1. training throughput of the paper config in fresh processes on one card, alternating: its
#    defaults (bias_grad=autodiff), bias_grad=matmul, again both (two fresh runs of one setting
#    spread up to 3.6% in session 36, so one run each would not tell a 5% change);
# 2. the update alone for autodiff, matmul and f32 (benchmarks.network_variants, hybrid bf16);
# 3. the kernel profile with bias_grad=matmul and XLA's command buffers off (inside a CUDA graph
#    kernels lose their sources), to set beside session 36's prof_paper_nocmdbuf.json;
# 4. (not with QUICK=1) per-leaf Adam (ppo.flat_optimizer=false, no H100 figure yet) and the env
#    alone at 16,384 envs (#5's 10M target).
# Ran with QUICK=1 in session 37 (one H200, 325 s): matmul trained at 0.96x, so the default stays.
# QUICK=1: parts 1-3 (the timeouts add up to 580 s; the runs took about 60 s each in session 36,
# so about 7 min). All parts: 745 s of timeouts, more than one
# device command may take (600 s): run it only with time to spare.
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
git log --oneline -1
t=$(date +%s)
TT="python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3"
for rep in 1 2; do
  timeout 85 $TT --json "$OUT/tt_default_$rep.json"
  timeout 85 $TT --json "$OUT/tt_bias_matmul_$rep.json" network.bias_grad=matmul
done
echo "[profile] A/Bs done after $(( $(date +%s) - t )) s"
timeout 120 python -m benchmarks.network_variants --variants hybrid-bf16 hybrid-bf16:matmul hybrid-bf16:f32 \
  --json "$OUT/update_bias.json"
echo "[profile] update alone done after $(( $(date +%s) - t )) s"
PROF="python -m benchmarks.profile_kernels --config configs/paper.yaml --iterations 2"
XLA_FLAGS=--xla_gpu_enable_command_buffer= timeout 120 $PROF --top 45 --json "$OUT/prof_bias_matmul_nocmdbuf.json" \
  network.bias_grad=matmul
echo "[profile] kernels done after $(( $(date +%s) - t )) s"
[ -n "$QUICK" ] && { echo "[profile] done after $(( $(date +%s) - t )) s"; exit 0; }
timeout 85 $TT --json "$OUT/tt_per_leaf_adam.json" ppo.flat_optimizer=false
timeout 80 python -m benchmarks.env_throughput --num-envs 16384 --variants env --steps 100 --json "$OUT/env16k.json"
echo "[profile] done after $(( $(date +%s) - t )) s"
