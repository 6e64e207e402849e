#!/usr/bin/env bash
# One device call, most important first: simulator speed (jax backend), the full paper
# dataset, one epoch of the paper model on it (throughput + rollout metrics), and the
# jax backend's full-size agreement. Results under $OUT.
set -u
mkdir -p "$OUT/speed" "$OUT/agree" "$OUT/gen" "$OUT/train"
timeout 100 python3 experiments/bench_sim.py --out "$OUT/speed" --parts jax 2>&1 | grep '^{"backend' | cut -c1-250
( time timeout 150 python3 -m dlo_jax.main +experiment=generate sim.backend=jax sim.mjx_batch=10000 \
    dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 | grep -v -i warp | tail -6
cp /tmp/gen/generate.json "$OUT/gen/" 2>/dev/null
cp /tmp/cache/datasets/*/manifest.json "$OUT/gen/" 2>/dev/null
( time timeout 150 python3 -m dlo_jax.main +experiment=train sim.backend=jax train.epochs=1 \
    dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/train ) 2>&1 | grep -v -i warp | tail -8
cp /tmp/train/train.json /tmp/train/eval_model.json /tmp/train/eval_model.png "$OUT/train/" 2>/dev/null
timeout 60 python3 experiments/bench_sim.py --out "$OUT/agree" --parts agree --agree-backends jax 2>&1 | grep '^agreement' | cut -c1-400
