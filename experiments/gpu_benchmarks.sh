#!/usr/bin/env bash
# The GPU benchmarks in one device call (see README "Known gaps"): installs the
# wheels carried in .whl/ (the device machine has JAX with CUDA, Python 3.12,
# no network) and writes every JSON under $OUT (default experiments/results).
# Each benchmark has its own time limit so one slow run leaves the others' JSON.
set -u
OUT=${OUT:-experiments/results}
mkdir -p "$OUT" /tmp/site
python3 -m pip install --no-deps -q --target /tmp/site .whl/*.whl 2>&1 | tail -2
tar -xJf .whl/site312.tar.xz -C /tmp
export PYTHONPATH=$PWD:/tmp/site:/tmp/site312:/tmp/site312/cmeel.prefix/lib/python3.12/site-packages
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
timeout 170 python3 experiments/bench_model.py --energy-batch 100000000 --fast-batch 10000000 \
  --coupled-batch 1000000 --out "$OUT" 2>&1 | tail -15
timeout 230 python3 experiments/bench_planning.py --compare --problems 100 --batches 256,4096 \
  --out "$OUT" 2>&1 | tail -15
timeout 150 python3 experiments/bench_mjx_refine.py --timesteps 2e-3 --methods cem gn --problems 2 \
  --out "$OUT" 2>&1 | tail -15
ls -la "$OUT"
