#!/usr/bin/env bash
# Regenerates every CPU result in experiments/results/ (one JSON, and its PNG, per
# script; each JSON records its provenance), then docs/results.md from them.
#
#   bash experiments/run_all.sh              # the full runs: about a day on a 2-core CPU
#   bash experiments/run_all.sh --quick      # small runs into experiments/results/quick/
#   bash experiments/run_all.sh --quick fig6_restitution poke_misses   # only these steps
#
# --quick is a smoke test of the plumbing (a few episodes, small batches, the MJX
# benchmarks left out: they compile for minutes whatever their size); its folder
# is git-ignored and docs/results.md is not rewritten. The GPU results (*_gpu.json)
# come from experiments/gpu_benchmarks.sh on a GPU machine. Timings want a quiet
# machine: run nothing else beside it (the JSONs record the load average).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
QUICK=0
if [[ ${1:-} == --quick ]]; then
  QUICK=1
  shift
fi
ONLY=("$@")
OUT=experiments/results
[[ $QUICK == 1 ]] && OUT=experiments/results/quick
mkdir -p "$OUT"

quick() { [[ $QUICK == 1 ]]; }
want() { [[ ${#ONLY[@]} == 0 || " ${ONLY[*]} " == *" $1 "* ]]; }
run() {  # run STEP SCRIPT ARGS...: one script, if STEP was asked for
  local step=$1
  shift
  want "$step" || return 0
  echo "== $step: python $*" >&2
  "$PY" "$@"
}

# Figures of the paper and the model's checks.
if quick; then
  run fig2_workspace experiments/fig2_workspace.py --resolution 0.05 --out "$OUT"
  run fig6_restitution experiments/fig6_restitution.py --objects box1 --speeds 0.4 --out "$OUT"
  run model_vs_mujoco experiments/model_vs_mujoco.py --n-twists 2 --processes 1 --out "$OUT"
  run identify_mujoco experiments/identify_mujoco.py --layouts corners --objects-per-layout 1 \
    --pokes 3 --robot-boxes box1 --robot-pokes 1 --out "$OUT"
else
  run fig2_workspace experiments/fig2_workspace.py --out "$OUT"
  run fig6_restitution experiments/fig6_restitution.py --out "$OUT"
  run model_vs_mujoco experiments/model_vs_mujoco.py --out "$OUT"
  run identify_mujoco experiments/identify_mujoco.py --out "$OUT"
fi
run identify_straight_hits experiments/identify_straight_hits.py $(quick && echo --hits 10 --seeds 0) --out "$OUT"
# The sweeps write their Parquet chunks to $OUT/sweep_<name>/ (git-ignored; a
# rerun resumes them) and keep sweep_<name>.json / .png beside them.
run sweep_figures experiments/sweep_figures.py --out "$OUT"

# Benchmarks of the models, planners, robot and tracker.
if quick; then
  run bench_model experiments/bench_model.py --energy-batch 1000 --fast-batch 1000 \
    --coupled-batch 100 --out "$OUT"
  run bench_identify experiments/bench_identify.py --n-objects 20 --n-pokes 5 \
    --sweep-objects 4 --default-objects 10 --out "$OUT"
  run bench_planning experiments/bench_planning.py --quick --problems 3 --mujoco 1 \
    --batches 8 --seed 0 --out "$OUT"
  run bench_planning_compare experiments/bench_planning.py --compare --problems 3 --batches 8 \
    --out "$OUT"
  run bench_robot experiments/bench_robot.py --pokes 10 --skip-map --out "$OUT"
  run bench_contour_distances experiments/bench_contour_distances.py --calls 5 --out "$OUT"
  JAX_NUM_CPU_DEVICES=2 run bench_sweep experiments/bench_sweep.py --devices 1,2 \
    --plan-method none --scale 0.01 --repeats 1 --out "$OUT"
else
  run bench_model experiments/bench_model.py --out "$OUT"
  run bench_identify experiments/bench_identify.py --out "$OUT"
  run bench_planning experiments/bench_planning.py --seed 0 --out "$OUT"
  run bench_planning_compare experiments/bench_planning.py --compare --out "$OUT"
  run bench_robot experiments/bench_robot.py --out "$OUT"
  run bench_contour_distances experiments/bench_contour_distances.py --out "$OUT"
  JAX_NUM_CPU_DEVICES=4 run bench_sweep experiments/bench_sweep.py --devices 1,2,4 \
    --plan-method none --out "$OUT"
  run bench_mjx_gradient experiments/bench_mjx_gradient.py --pokes 4 --out "$OUT"
  run bench_mjx_refine experiments/bench_mjx_refine.py --small --problems 3 --samples 16 \
    --elites 4 --iterations 3 --out "$OUT"
fi
run bench_tracker experiments/bench_tracker.py --seed 0 --out "$OUT"
run bench_compile experiments/bench_compile.py $(quick && echo --quick) --out "$OUT"

# MuJoCo episodes: the accuracy tables (closed loop, open loop, Box 1 timed one
# episode at a time), then what is read from them.
if quick; then
  TABLE=(--objects box1 --episodes 1 --seed 0 --workers 1)
  run accuracy_table_closed experiments/accuracy_table.py --modes closed "${TABLE[@]}" --out "$OUT"
  run accuracy_table_open experiments/accuracy_table.py --modes open "${TABLE[@]}" --out "$OUT"
  run accuracy_table_closed_box1_timing experiments/accuracy_table.py --modes closed \
    "${TABLE[@]}" --tag _box1_timing --out "$OUT"
  run repeated_poke experiments/repeated_poke.py --seeds 1 --out "$OUT"
  run twin_vs_real experiments/twin_vs_real.py --object box1 --episodes 0 --out "$OUT"
  run bench_restarts experiments/bench_restarts.py --table "$OUT/accuracy_table_closed.json" \
    --restarts 1,2 --limit 2 --out "$OUT"
else
  TABLE=(--episodes 20 --seed 0)
  run accuracy_table_closed experiments/accuracy_table.py --modes closed "${TABLE[@]}" \
    --workers 2 --out "$OUT"
  run accuracy_table_open experiments/accuracy_table.py --modes open "${TABLE[@]}" \
    --workers 2 --out "$OUT"
  # One episode at a time, so that the real-time factor is the loop's own.
  run accuracy_table_closed_box1_timing experiments/accuracy_table.py --modes closed \
    --objects box1 "${TABLE[@]}" --workers 1 --tag _box1_timing --out "$OUT"
  run repeated_poke experiments/repeated_poke.py --seeds 8 --out "$OUT"
  run twin_vs_real experiments/twin_vs_real.py --object box1 --episodes 0 5 --out "$OUT"
  run bench_restarts experiments/bench_restarts.py --table "$OUT/accuracy_table_closed.json" \
    --restarts 1,4,8 --out "$OUT"
fi
run poke_misses experiments/poke_misses.py "$OUT/accuracy_table_closed.json" --out "$OUT"
# The rehearsal variants are ablations (experiments/ablations/); the default is
# the closed-loop table just written.
run rehearsal_figure experiments/rehearsal_figure.py \
  --runs none=experiments/ablations/box1_reference/accuracy_table.json \
  travel=experiments/ablations/rehearsal_correction/travel.json \
  pose=experiments/ablations/rehearsal_correction/pose.json \
  default="$OUT/accuracy_table_closed.json" --out "$OUT"

if ! quick; then
  run results_doc experiments/make_results_doc.py
fi
