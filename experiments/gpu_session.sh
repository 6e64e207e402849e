#!/usr/bin/env bash
# One device call: simulator speed (jax backend), the full paper dataset, full-size
# agreement of every backend, and an MJX precision check. Results under $OUT.
set -u
mkdir -p "$OUT/speed" "$OUT/agree" "$OUT/gen"
timeout 170 python3 experiments/bench_sim.py --out "$OUT/speed" --parts jax 2>&1 | grep '^{"backend' | cut -c1-300
( time timeout 200 python3 -m dlo_jax.main +experiment=generate sim.backend=jax sim.mjx_batch=10000 \
    dataset.cache_dir=/tmp/cache hydra.run.dir=/tmp/gen ) 2>&1 | grep -v -i warp | tail -6
cp /tmp/gen/generate.json "$OUT/gen/" 2>/dev/null
cp /tmp/cache/datasets/*/manifest.json "$OUT/gen/" 2>/dev/null
timeout 170 python3 experiments/bench_sim.py --out "$OUT/agree" --parts agree --agree-backends jax,mjx 2>&1 | grep '^agreement' | cut -c1-600
timeout 100 python3 experiments/diag_mjx.py --variant f64 --n 4 --duration 1.0 2>&1 | grep '^{' | tee "$OUT/diag.jsonl" | cut -c1-600
