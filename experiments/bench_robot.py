"""Benchmarks the robot side: feasibility of one poke and the workspace map.

Feasibility = poking IK from stored seeds (+ lambda, V^-, q_dot limits) + a Ruckig
segment from the current state to the poke state + the braking segment
(jaxpoke.robot.feasibility.check_poke). Warm-up (loading pinocchio, building the
IK seed table at the poke height) is timed separately from the per-poke runs.
Pokes are random points/directions in front of the robot (fixed seed); the
infeasible ones are timed too, and reported apart.

Writes <out>/bench_robot.json.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time

from provenance import provenance


def _cpu_name() -> str:
  try:
    for line in open("/proc/cpuinfo"):
      if line.startswith("model name"):
        return line.split(":", 1)[1].strip()
  except OSError:
    pass
  return platform.processor() or platform.machine()


def main(argv=None):
  parser = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  parser.add_argument("--pokes", type=int, default=300)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--skip-map", action="store_true")
  args = parser.parse_args(argv)

  import numpy as np

  start = time.perf_counter()
  from jaxpoke.robot.feasibility import check_poke, library_seeds
  from jaxpoke.robot.model import Q_HOME, default_panda
  from jaxpoke.robot.trajectory import JointState

  default_panda()
  import_time = time.perf_counter() - start
  start = time.perf_counter()
  library_seeds(np.array([0.5, 0.0, 0.1]), np.array([1.0, 0.0, 0.0]))  # builds the seed table
  check_poke(np.array([0.5, 0.0, 0.1]), np.array([1.0, 0.0]), 0.3, 0.9, 0.5, JointState(Q_HOME))
  warmup_time = time.perf_counter() - start

  rng = np.random.default_rng(args.seed)
  radius = rng.uniform(0.35, 0.75, args.pokes)
  azimuth = rng.uniform(-1.2, 1.2, args.pokes)
  heading = azimuth + rng.uniform(-0.8, 0.8, args.pokes)  # mostly pushing away from the base
  impulse = rng.uniform(0.1, 0.6, args.pokes)
  current = JointState(Q_HOME)
  times, feasible, reasons = [], [], {}
  for k in range(args.pokes):
    point = np.array([radius[k] * np.cos(azimuth[k]), radius[k] * np.sin(azimuth[k]), 0.1])
    direction = np.array([np.cos(heading[k]), np.sin(heading[k])])
    t0 = time.perf_counter()
    result = check_poke(point, direction, float(impulse[k]), 0.9, 0.5, current)
    times.append(time.perf_counter() - t0)
    feasible.append(result.feasible)
    if not result.feasible:
      key = result.reason.split(":")[0]
      reasons[key] = reasons.get(key, 0) + 1
  times_ms = np.array(times) * 1e3
  feasible = np.array(feasible)

  def stats(x):
    return (
      {
        "p50_ms": float(np.percentile(x, 50)),
        "p95_ms": float(np.percentile(x, 95)),
        "mean_ms": float(x.mean()),
        "n": int(x.size),
      }
      if x.size
      else {}
    )

  result = {
    "provenance": provenance(),
    "machine": {
      "cpu": _cpu_name(),
      "cores": os.cpu_count(),
      "platform": platform.platform(),
      "python": platform.python_version(),
    },
    "import_and_load_s": import_time,
    "warmup_s (seed table at z = 0.1 m + first poke)": warmup_time,
    "feasibility_all": stats(times_ms),
    "feasibility_feasible": stats(times_ms[feasible]),
    "feasibility_infeasible": stats(times_ms[~feasible]),
    "feasible_fraction": float(feasible.mean()),
    "infeasible_reasons": reasons,
    "paper_feasibility_ms": 11.0,
  }
  if not args.skip_map:
    from jaxpoke.robot.workspace_map import radial_solutions, workspace_maps

    t0 = time.perf_counter()
    solutions = radial_solutions(0.1)
    t1 = time.perf_counter()
    maps = workspace_maps(0.9, 0.28, 0.5, solutions=solutions, resolution=0.01)
    t2 = time.perf_counter()
    result["workspace_map_1cm"] = {
      "ik_batch_s": t1 - t0,
      "grid_and_slides_s": t2 - t1,
      "total_s": t2 - t0,
      "cells": int(maps.reachable_mask.size),
    }
  args.out.mkdir(parents=True, exist_ok=True)
  (args.out / "bench_robot.json").write_text(json.dumps(result, indent=2))
  print(json.dumps(result, indent=2))


if __name__ == "__main__":
  main()
