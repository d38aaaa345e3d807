"""QP tracker tick time (model update + build + solve): one closed-loop episode, then a replay
of its tracker inputs through the current tracker, OSQP only, and the baseline tracker.

    python experiments/bench_tracker.py --out experiments/results --seed 0

1. Episode: `run_episode` with the current QPTracker, every tick timed by
   the tracker (TickTimings): model (pinocchio + witness spheres), build
   (build_qp), solve (exact projection or OSQP); the share of ticks each
   solver path took (Command.method) and the real-time factor.
2. Replay: the episode's (q, dq, reference, obstacle) fed open loop, in
   chunks of --chunk ticks taking turns (so that load on a shared machine
   hits all alike), to: "current"; "osqp_only" (QPTracker(projection=False):
   OSQP every tick, the new model and build); "baseline": jaxpoke/control as
   of --baseline-rev (read with `git show`, imported as its own package),
   the OSQP-only tracker before the exact projection. Ratios are baseline /
   current of the replay's percentiles.

Targets: tick p50 <= 150 us, p99 <= 500 us. The tick is ~60 small numpy calls,
so load on a shared CPU inflates it several times: the JSON records the load
average before and after each part; run it when `uptime` is low.
"""

import argparse
import importlib
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from provenance import describe, provenance

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The last commit whose tracker solved every tick with OSQP (and built the
# witness rows joint by joint): the baseline of issue #6.
BASELINE_REV = "7339eda"
STAGES = ("model", "build", "solve")


def percentiles(values_s) -> dict:
  """p50/p90/p99/max [us] of times [s]."""
  us = np.asarray(values_s, float) * 1e6
  return {f"p{p}": float(np.percentile(us, p)) for p in (50, 90, 99)} | {"max": float(us.max())}


def stage_table(timings) -> dict:
  """timings: (T, 3) [s] (model, build, solve) -> percentiles of each stage and their sum (tick)."""
  t = np.asarray(timings, float)
  out = {name: percentiles(t[:, k]) for k, name in enumerate(STAGES)}
  out["tick"] = percentiles(t.sum(1))
  return out


def load_baseline(rev: str):
  """jaxpoke/control at git revision `rev` as a separate package (or None, with the reason)."""
  git = ["git", "-C", ROOT]
  try:
    names = subprocess.run(
      git + ["ls-tree", "--name-only", f"{rev}:jaxpoke/control"],
      check=True,
      capture_output=True,
      text=True,
    ).stdout.split()
    root = tempfile.mkdtemp(prefix="bench_tracker_baseline_")
    package = os.path.join(root, "baseline_control")
    os.makedirs(package)
    for name in names:
      if name.endswith(".py"):
        source = subprocess.run(
          git + ["show", f"{rev}:jaxpoke/control/{name}"],
          check=True,
          capture_output=True,
          text=True,
        ).stdout
        with open(os.path.join(package, name), "w") as f:  # its own modules, not ours
          f.write(source.replace("jaxpoke.control", "baseline_control"))
  except (OSError, subprocess.CalledProcessError) as error:
    return None, f"baseline {rev} not loaded: {error}"
  sys.path.insert(0, root)
  return importlib.import_module("baseline_control"), ""


def record_episode(obj, seed: int):
  """Runs one episode, recording every QPTracker.command call: (result, inputs, methods)."""
  from jaxpoke.control import tracker as tracker_module
  from jaxpoke.demo import DEFAULT_GOAL, DEFAULT_START
  from jaxpoke.sim import EpisodeConfig, run_episode

  inputs, methods = [], []
  command = tracker_module.QPTracker.command

  def recording(self, q, dq, reference, obstacle=None):
    inputs.append(
      (
        np.array(q, float),
        np.array(dq, float),
        reference,
        None if obstacle is None else (np.array(obstacle.pose, float), obstacle.exempt),
      )
    )
    cmd = command(self, q, dq, reference, obstacle)
    methods.append(cmd.method)
    return cmd

  tracker_module.QPTracker.command = recording
  try:
    result = run_episode(obj, DEFAULT_START, DEFAULT_GOAL, EpisodeConfig(), seed=seed)
  finally:
    tracker_module.QPTracker.command = command
  return result, inputs, methods


def replay(trackers: dict, inputs, geometry, chunk: int) -> dict:
  """Feeds the recorded inputs to each (tracker, Obstacle class) in turns of `chunk` ticks.

  Returns per tracker the (T, 3) tick timings [s], the command() wall times [s] and methods.
  """
  for tracker, _ in trackers.values():
    tracker.reset(inputs[0][0])
  out = {name: dict(timings=[], wall=[], methods=[]) for name in trackers}
  for start in range(0, len(inputs), chunk):
    for name, (tracker, obstacle_type) in trackers.items():
      record = out[name]
      for q, dq, reference, obstacle in inputs[start : start + chunk]:
        if obstacle is not None:
          obstacle = obstacle_type(geometry, obstacle[0], obstacle[1])
        t0 = time.perf_counter()
        cmd = tracker.command(q, dq, reference, obstacle)
        record["wall"].append(time.perf_counter() - t0)
        record["timings"].append(tuple(cmd.timings))
        record["methods"].append(getattr(cmd, "method", "osqp"))
  return out


def method_shares(methods) -> dict:
  names, counts = np.unique(np.asarray(methods), return_counts=True)
  return {str(n): float(c) / len(methods) for n, c in zip(names, counts)}


def by_method(timings, methods) -> dict:
  """Tick percentiles [us] of the ticks each solver path took."""
  ticks, methods = np.asarray(timings, float).sum(1), np.asarray(methods)
  return {str(m): percentiles(ticks[methods == m]) for m in np.unique(methods)}


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default="experiments/results")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--object", default="box1")
  parser.add_argument("--baseline-rev", default=BASELINE_REV)
  parser.add_argument("--chunk", type=int, default=500, help="replay ticks per turn")
  args = parser.parse_args()
  from jaxpoke.control import Obstacle as CurrentObstacle
  from jaxpoke.control import QPTracker, object_geometry
  from jaxpoke.demo import DEFAULT_GOAL, DEFAULT_START
  from jaxpoke.objects import load_object
  from jaxpoke.robot.model import load_panda
  from jaxpoke.sim import EpisodeConfig, run_episode

  obj = load_object(args.object)
  warm = run_episode(
    obj, DEFAULT_START, DEFAULT_GOAL, EpisodeConfig(poke_budget=1), seed=args.seed
  )  # compiles the planner
  load_before = os.getloadavg()
  result, inputs, methods = record_episode(obj, args.seed)
  load_episode = os.getloadavg()
  episode = dict(
    ticks=len(result.qp_timings),
    stages_us=stage_table(result.qp_timings),
    solver_share=method_shares(methods),
    osqp_share=float(np.mean([m in ("osqp", "fallback") for m in methods])),
    load_average_before=load_before,
    load_average_after=load_episode,
    sim_time_s=result.sim_time,
    wall_time_s=result.wall_time,
    loop_wall_time_s=result.loop_wall_time,
    real_time_factor=result.sim_time / result.wall_time,
    loop_real_time_factor=result.sim_time / result.loop_wall_time,
    pokes=len(result.pokes),
    final_error=[float(x) for x in result.final_error],
    violations=result.violations.__dict__,
    warmup_wall_s=warm.wall_time,
  )

  baseline, note = load_baseline(args.baseline_rev)
  trackers = {
    "current": (QPTracker(load_panda()), CurrentObstacle),
    "osqp_only": (QPTracker(load_panda(), projection=False), CurrentObstacle),
  }
  if baseline is not None:
    trackers["baseline"] = (baseline.QPTracker(load_panda()), baseline.Obstacle)
  replayed = replay(trackers, inputs, object_geometry(obj), args.chunk)
  load_replay = os.getloadavg()
  replay_out = {
    name: dict(
      stages_us=stage_table(r["timings"]),
      command_us=percentiles(r["wall"]),
      solver_share=method_shares(r["methods"]),
      tick_us_by_method=by_method(r["timings"], r["methods"]),
    )
    for name, r in replayed.items()
  }
  ratios = {}
  for name in ("baseline", "osqp_only"):
    if name in replay_out:
      ratios[f"{name}_over_current"] = {
        stage: {
          p: replay_out[name]["stages_us"][stage][p] / replay_out["current"]["stages_us"][stage][p]
          for p in ("p50", "p90", "p99")
        }
        for stage in STAGES + ("tick",)
      }
  out = dict(
    provenance=provenance(),
    machine=describe(),
    targets_us=dict(p50=150, p99=500),
    episode=episode,
    replay=dict(
      ticks=len(inputs),
      chunk=args.chunk,
      baseline_rev=args.baseline_rev if baseline is not None else None,
      note=note,
      load_average_after=load_replay,
      trackers=replay_out,
      ratios=ratios,
    ),
  )
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "bench_tracker.json"), "w") as f:
    json.dump(out, f, indent=2)

  def row(label, stages):
    cells = "  ".join(
      f"{stages[s]['p50']:6.0f} {stages[s]['p99']:6.0f}" for s in STAGES + ("tick",)
    )
    return f"{label:<22s}{cells}"

  print(f"load average {load_before} -> {load_episode} -> {load_replay}")
  print(f"{'[us] p50 p99':<22s}" + "  ".join(f"{s:>13s}" for s in STAGES + ("tick",)))
  print(row(f"episode ({episode['ticks']} ticks)", episode["stages_us"]))
  for name, r in replay_out.items():
    print(row(f"replay {name}", r["stages_us"]))
  print(
    f"OSQP needed on {100 * episode['osqp_share']:.2f}% of ticks {episode['solver_share']}; "
    f"real-time factor {episode['real_time_factor']:.2f} (loop only "
    f"{episode['loop_real_time_factor']:.2f})"
  )
  for name, r in ratios.items():
    print(f"{name}: tick p50 x{r['tick']['p50']:.2f}, p99 x{r['tick']['p99']:.2f}")
  if note:
    print(note)


if __name__ == "__main__":
  main()
