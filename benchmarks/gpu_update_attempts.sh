#!/usr/bin/env bash
# One GPU command (~7 min): the update attempts of #5 side by side on one card, JSON into $OUT.
# 1. encoder lowerings (folded baseline, hybrid, both in bfloat16): update samples/s;
# 2. jaxnav vs brax with the same-size MLP network (network.encoder=mlp): the trainers alone;
# 3. training throughput, baseline and the best lowering, same card.
set -o pipefail
OUT=${OUT:-/tmp/jaxnav_out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
t=$(date +%s)
timeout 150 python -m benchmarks.network_variants --variants folded hybrid folded-bf16 hybrid-bf16 --json "$OUT/netvar.json"
echo "[attempts] lowerings done after $(( $(date +%s) - t )) s"
timeout 150 python -m benchmarks.vs_brax --config configs/ppo_dsc.yaml --iterations 3 --reps 3 --json "$OUT/vs_brax_mlp.json" network.encoder=mlp
echo "[attempts] brax (mlp) done after $(( $(date +%s) - t )) s"
timeout 80 python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3 --json "$OUT/train_folded.json" network.conv_impl=folded network.compute_dtype=float32  # paper.yaml is hybrid bf16 now
timeout 80 python -m benchmarks.train_throughput --config configs/paper.yaml --iterations 3 --reps 3 --json "$OUT/train_${BEST:-hybrid_bf16}.json" ${BEST_OVERRIDES:-network.conv_impl=hybrid network.compute_dtype=bfloat16}
echo "[attempts] train done after $(( $(date +%s) - t )) s"
