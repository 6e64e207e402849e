#!/usr/bin/env bash
# One device call: simulator speed (jax backend), the full paper dataset, full-size
# agreement of the jax backend, and an MJX float64 check. Results under $OUT.
set -u
mkdir -p "$OUT/speed" "$OUT/agree" "$OUT/gen"
timeout 120 python3 experiments/bench_sim.py --out "$OUT/speed" --parts jax 2>&1 | grep '^{"backend' | cut -c1-300
( time timeout 180 python3 -m dlo_jax.main +experiment=generate sim.backend=jax sim.mjx_batch=10000 \
    dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 | grep -v -i warp | tail -6
cp /tmp/gen/generate.json "$OUT/gen/" 2>/dev/null
cp /tmp/cache/datasets/*/manifest.json "$OUT/gen/" 2>/dev/null
timeout 90 python3 experiments/bench_sim.py --out "$OUT/agree" --parts agree --agree-backends jax 2>&1 | grep '^agreement' | cut -c1-600
timeout 70 python3 experiments/diag_mjx.py --variant f64 --n 4 --duration 1.0 2>&1 | grep '^{' | tee "$OUT/diag.jsonl" | cut -c1-600
