#!/usr/bin/env bash
# One GPU command (about 6-8 min), output into $OUT:
# 1. (VS_BRAX=1) `benchmarks.vs_brax` with brax's MLPs and with jaxnav's own encoder in brax's
#    networks (`--brax-networks mlp conv conv-policy`), one process;
# 2. the paper encoder's update alone (`benchmarks.network_variants --variants bmm_cm-bf16`,
#    grad + Adam over 8 minibatches of 32,768) in one fresh process per XLA flag in FLAGS (one
#    per line; a flag this jaxlib does not know, found by a tiny program, is skipped), with the
#    defaults run first and last to show the card's drift. No persistent compilation cache.
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
t=$(date +%s)
say() { echo "[flags] $1 after $(( $(date +%s) - t )) s"; }
if [ -n "$VS_BRAX" ]; then
  timeout 300 python -m benchmarks.vs_brax --iterations 3 --reps 3 --brax-networks mlp conv conv-policy \
    --json "$OUT/vs_brax.json"
  say "vs_brax done"
fi
FLAGS=${FLAGS:-"--xla_gpu_experimental_enable_fusion_block_level_rewriter=true
--xla_gpu_triton_gemm_any=true
--xla_gpu_enable_cublaslt=true
--xla_gpu_experimental_enable_triton_heroless_priority_fusion=true"}
NV="python -m benchmarks.network_variants --variants bmm_cm-bf16 $NV_ARGS"  # NV_ARGS: e.g. a small --batch on a CPU
timeout 60 $NV --json "$OUT/update_default_1.json"
i=0
while read -r flag; do
  [ -z "$flag" ] && continue
  i=$((i + 1))
  if ! XLA_FLAGS=$flag python -c "import jax; jax.numpy.zeros(1).block_until_ready()" < /dev/null 2> /dev/null; then
    echo "[flags] $flag: unknown to this jaxlib, skipped"
    continue
  fi
  echo "[flags] $flag"
  XLA_FLAGS=$flag timeout 60 $NV --json "$OUT/update_flag$i.json" < /dev/null  # the JSON names the flag
done <<< "$FLAGS"
timeout 60 $NV --json "$OUT/update_default_2.json"
say "flag sweep done"
