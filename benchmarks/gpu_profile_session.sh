#!/usr/bin/env bash
# One GPU command (about 6 min, #5's next step), JSON into $OUT:
# 1. where a training iteration's device time goes, kernel by kernel and by jaxnav source line
#    (benchmarks.profile_kernels), for the paper config;
# 2. training throughput of the paper config with XLA's defaults, then with two flag settings in
#    fresh processes on the same card: command buffers (CUDA graphs) around loops and
#    conditionals too (a program of many small kernels may be bound by launches), and no
#    autotuning (compile time);
# 3. the same profile with the dense encoder (network.encoder=mlp): the trainer without the convs;
# 4. the env alone at 16,384 envs (#5's 10M target), re-measured on this card;
# 5. how long a (packed) checkpoint save blocks the loop;
# 6. the `dense` encoder lowering (standard convs as one Toeplitz matmul) beside `hybrid`, in the
#    update alone (benchmarks.network_variants) and in training; and Adam over one flat vector
#    (ppo.flat_optimizer=true) in training.
# QUICK=1 skips autotuning off, the dense-encoder profile and the env (about 5 min).
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
git log --oneline -1
t=$(date +%s)
TT="python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3"
timeout 200 python -m benchmarks.profile_kernels --config configs/paper.yaml --iterations 2 --top 45 --json "$OUT/prof_paper.json"
echo "[profile] kernels done after $(( $(date +%s) - t )) s"
timeout 120 python -m benchmarks.network_variants --variants hybrid-bf16 dense-bf16 --json "$OUT/variants_dense.json"
timeout 140 $TT --json "$OUT/tt_default.json"
XLA_FLAGS=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL \
  timeout 140 $TT --json "$OUT/tt_cmdbuf_loops.json"
timeout 140 $TT --json "$OUT/tt_dense.json" network.conv_impl=dense
timeout 140 $TT --json "$OUT/tt_flatopt.json" ppo.flat_optimizer=true
[ -n "$QUICK" ] || XLA_FLAGS=--xla_gpu_autotune_level=0 timeout 140 $TT --json "$OUT/tt_autotune0.json"
echo "[profile] flags done after $(( $(date +%s) - t )) s"
[ -n "$QUICK" ] || timeout 100 python -m benchmarks.profile_kernels --config configs/paper.yaml --iterations 2 --top 20 --json "$OUT/prof_mlp.json" network.encoder=mlp
[ -n "$QUICK" ] || timeout 80 python -m benchmarks.env_throughput --num-envs 16384 --variants env --steps 100 --json "$OUT/env16k.json"
timeout 90 python -m benchmarks.checkpoint_save --config configs/paper.yaml --saves 3 --gap 3 --json "$OUT/ckpt_packed.json"
echo "[profile] done after $(( $(date +%s) - t )) s"
