#!/usr/bin/env bash
# One GPU command (about 7 min, #5's next step), JSON into $OUT, cheapest-to-most-informative
# first so that a cut-short call still returns the A/Bs:
# 1. training throughput of the paper config in fresh processes on one card: XLA's defaults;
#    Adam over one flat vector (ppo.flat_optimizer=true); command buffers (CUDA graphs) around
#    loops and conditionals too (a program of many small kernels may be bound by launches); the
#    `dense` encoder lowering (standard convs as one Toeplitz matmul);
# 2. where a training iteration's device time goes, kernel by kernel and by jaxnav source line
#    (benchmarks.profile_kernels), for the paper config;
# 3. `dense` beside `hybrid` in the update alone (benchmarks.network_variants);
# 4. how long a (packed) checkpoint save blocks the loop;
# 5. (not with QUICK=1) no autotuning (compile time), the profile with network.encoder=mlp (the
#    trainer without the convs) and the env alone at 16,384 envs (#5's 10M target).
# QUICK=1: parts 1-4, about 5 min (the timeouts add up to 590 s). All parts: about 7 min, but
# the timeouts add up to 870 s, more than one device command may take (600 s).
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
git log --oneline -1
t=$(date +%s)
TT="python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3"
timeout 85 $TT --json "$OUT/tt_default.json"
timeout 85 $TT --json "$OUT/tt_flatopt.json" ppo.flat_optimizer=true
XLA_FLAGS=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL \
  timeout 85 $TT --json "$OUT/tt_cmdbuf_loops.json"
timeout 85 $TT --json "$OUT/tt_dense.json" network.conv_impl=dense
echo "[profile] A/Bs done after $(( $(date +%s) - t )) s"
timeout 120 python -m benchmarks.profile_kernels --config configs/paper.yaml --iterations 2 --top 45 --json "$OUT/prof_paper.json"
echo "[profile] kernels done after $(( $(date +%s) - t )) s"
timeout 70 python -m benchmarks.network_variants --variants hybrid-bf16 dense-bf16 --json "$OUT/variants_dense.json"
timeout 60 python -m benchmarks.checkpoint_save --config configs/paper.yaml --saves 3 --gap 3 --json "$OUT/ckpt_packed.json"
[ -n "$QUICK" ] && { echo "[profile] done after $(( $(date +%s) - t )) s"; exit 0; }
XLA_FLAGS=--xla_gpu_autotune_level=0 timeout 100 $TT --json "$OUT/tt_autotune0.json"
timeout 100 python -m benchmarks.profile_kernels --config configs/paper.yaml --iterations 2 --top 20 --json "$OUT/prof_mlp.json" network.encoder=mlp
timeout 80 python -m benchmarks.env_throughput --num-envs 16384 --variants env --steps 100 --json "$OUT/env16k.json"
echo "[profile] done after $(( $(date +%s) - t )) s"
