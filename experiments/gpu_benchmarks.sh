#!/usr/bin/env bash
# The GPU results (experiments/results/*_gpu.json and .png) in one device call:
# installs the wheels carried in .whl/ (the device machine has JAX with CUDA,
# Python 3.12, no network) and writes every file under $OUT (default
# experiments/results). On a GPU each script names its file <script>_gpu.json.
#
#   bash experiments/gpu_benchmarks.sh                       # all of them
#   bash experiments/gpu_benchmarks.sh bench_model bench_mjx # only these
#
# Each benchmark has its own time limit so one slow run leaves the others' JSON;
# all of them together take longer than one 10-minute device call, so name a few.
set -u
OUT=${OUT:-experiments/results}
ONLY=("$@")
mkdir -p "$OUT" /tmp/site
python3 -m pip install --no-deps -q --target /tmp/site .whl/*.whl 2>&1 | tail -2
tar -xJf .whl/site312.tar.xz -C /tmp
export PYTHONPATH=$PWD:/tmp/site:/tmp/site312:/tmp/site312/cmeel.prefix/lib/python3.12/site-packages
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader

want() { [[ ${#ONLY[@]} == 0 || " ${ONLY[*]} " == *" $1 "* ]]; }
bench() {  # bench NAME SECONDS SCRIPT ARGS...
  local name=$1 limit=$2
  shift 2
  want "$name" || return 0
  echo "== $name: python3 $*"
  timeout "$limit" python3 "$@" 2>&1 | tail -15
}

# bench_model_gpu.json
bench bench_model 170 experiments/bench_model.py --energy-batch 100000000 --fast-batch 10000000 \
  --coupled-batch 1000000 --out "$OUT"
# bench_planning_gpu.json / .png
bench bench_planning 300 experiments/bench_planning.py --seed 0 --out "$OUT"
# bench_identify_gpu.json / .png
bench bench_identify 200 experiments/bench_identify.py --out "$OUT"
# bench_sweep_gpu.json
bench bench_sweep 200 experiments/bench_sweep.py --devices 1 --scale 16 --out "$OUT"
# bench_mjx_gpu.json (strike throughput; the agreement with C MuJoCo is a CPU matter)
bench bench_mjx 240 experiments/bench_mjx.py --batch 1024 8192 --skip-agreement --out "$OUT"
# Not yet in experiments/results: bench_planning_compare_gpu.json, bench_mjx_refine_gpu.json.
bench bench_planning_compare 230 experiments/bench_planning.py --compare --problems 100 \
  --batches 256,4096 --out "$OUT"
bench bench_mjx_refine 150 experiments/bench_mjx_refine.py --timesteps 2e-3 --methods cem gn \
  --problems 2 --out "$OUT"
ls -la "$OUT"
