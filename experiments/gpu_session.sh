#!/usr/bin/env bash
# Device call: "diag" (MJX vs C at full size, float32 vs float64) + model benchmark,
# or "train" (full paper dataset, paper-config biLSTM, export of the shipped model).
# Results under $OUT.
set -u
part=${1:-diag}
export PYTHONUNBUFFERED=1
if [ "$part" = diag ]; then
  for v in f32 f64; do
    timeout 110 python3 experiments/diag_mjx.py --variant $v --n 4 --duration 1.0 2>&1 | grep -v -i warp | tail -3
  done
  timeout 200 python3 experiments/bench_model.py --out "$OUT" 2>&1 | grep '^{'
fi
if [ "$part" = train ]; then
  k=${2:-1}; tlimit=${3:-420}
  mkdir -p /tmp/cache/models "$OUT/models"
  ( time timeout 100 python3 -m dlo_jax.main +experiment=generate sim.backend=jax sim.mjx_batch=10000 \
      dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 | grep -v -i warp | tail -4
  ( time timeout $tlimit python3 -m dlo_jax.main +experiment=train train.rollout_steps=$k \
      dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/train_k$k ) 2>&1 | grep -v -i warp | tail -14
  cp /tmp/train_k$k/train.json "$OUT/train_k$k.json"; cp /tmp/train_k$k/eval_model.png "$OUT/eval_model_k$k.png"
  cp /tmp/train_k$k/metrics.jsonl "$OUT/metrics_k$k.jsonl"
  timeout 60 python3 experiments/export_pretrained.py --train-json /tmp/train_k$k/train.json \
      --out "$OUT/models" --name bilstm_paper_k$k
fi
