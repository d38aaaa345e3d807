"""How often the episode's planner reaches the accuracy table's goals, against its restarts.

The problems are the 120 closed-loop episodes of an accuracy-table JSON
(start and goal of each), planned from the start with the episode's own
options (`planner_options(obj, EpisodeConfig(planner=PlannerConfig(restarts=R)))`: the robot's
impulse space, the last poke's margin, EPISODE_BUDGET) for every R in
--restarts, interleaved problem by problem in one process (R = 1 is the
baseline). "Reached": within half the episode's tolerance (2.5 mm / 0.01
rad) and no constraint violated, the test `run_episode` makes before it
restarts a plan. The "missed only" policy is the episode's default: one
search, then R restarts only where it missed. Compile time (first call of
each R) is reported apart from the run times.

  .venv/bin/python experiments/bench_restarts.py --out experiments/results
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np
from provenance import describe, provenance

from jaxpoke import TABLE_I
from jaxpoke.planning import plan, trace_count
from jaxpoke.sim.config import EpisodeConfig, PlannerConfig
from jaxpoke.sim.replanner import planner_options


def _options(obj, restarts):
  options = planner_options(obj, EpisodeConfig(planner=PlannerConfig(restarts=restarts)))
  options.pop("workspace")
  return options


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--table", default="experiments/results/accuracy_table_closed.json")
  parser.add_argument("--restarts", default="1,2,4,8,16")
  parser.add_argument("--policy-restarts", type=int, default=8,
                      help="R of the 'missed only' policy (one search, then R)")
  parser.add_argument("--limit", type=int, default=None, help="first N problems only")
  parser.add_argument("--out", default="experiments/results")
  args = parser.parse_args()
  counts = [int(v) for v in args.restarts.split(",")]
  if 1 not in counts or args.policy_restarts not in counts:
    parser.error("--restarts must hold 1 (the baseline) and --policy-restarts")
  with open(args.table) as f:
    episodes = json.load(f)["episodes"]
  problems = [(key.split("/")[0], e) for key, rows in episodes.items() for e in rows]
  problems = problems[: args.limit] if args.limit else problems
  tol_t, tol_r = EpisodeConfig().tolerance

  compile_s, setup_s, rows = {}, {}, []
  for i, (name, row) in enumerate(problems):
    obj = TABLE_I[name]
    start, goal = np.asarray(row["start"]), np.asarray(row["goal"])
    out = dict(object=name, episode=row["episode"])
    for r in counts:
      options = _options(obj, r)
      key = jax.random.key(row["episode"])
      traces = trace_count()
      t0 = time.perf_counter()
      p = jax.tree.map(np.asarray, plan(obj, start, goal, key=key, workspace="default",
                                        pokes_left=4, **options))
      dt = time.perf_counter() - t0
      if trace_count() != traces:
        # A call that compiled (an object shape's first for this R): compile time only.
        compile_s[f"{name}/{r}"], dt = dt, None
      elif name not in setup_s:
        # An object's first plan builds its friction lookup (the fast model):
        # setup. The first call that did not trace is taken for it, so where the
        # first calls compiled, one ordinary run is dropped too.
        setup_s[name], dt = dt, None
      miss = max(float(p.translation_error) / tol_t, float(p.rotation_error) / tol_r)
      out[r] = dict(miss=miss, violation=float(p.violation), cost=float(p.cost), k=int(p.k),
                    seconds=dt)
    rows.append(out)
    print(f"{i + 1}/{len(problems)} {name} {row['episode']}: "
          + " ".join(f"R{r} {out[r]['miss']:.2f}" for r in counts), flush=True)

  def reached(entry):
    return entry["miss"] <= 0.5 and entry["violation"] <= 0

  summary = {}
  for r in counts:
    times = [x[r]["seconds"] for x in rows if x[r]["seconds"] is not None]
    summary[str(r)] = dict(reached=float(np.mean([reached(x[r]) for x in rows])),
                           seconds_p50=float(np.median(times)),
                           seconds_mean=float(np.mean(times)))
  big = args.policy_restarts
  policy_times = [x[1]["seconds"] + (0.0 if reached(x[1]) else x[big]["seconds"])
                  for x in rows if x[1]["seconds"] is not None and x[big]["seconds"] is not None]
  summary[f"missed_only_{big}"] = dict(
      reached=float(np.mean([reached(x[1]) or reached(x[big]) for x in rows])),
      seconds_p50=float(np.median(policy_times)), seconds_mean=float(np.mean(policy_times)))
  result = dict(
      provenance=provenance(), machine=describe(), arguments=vars(args), table=args.table,
      problems=len(rows),
      criterion="within half of 5 mm / 0.02 rad, no violation", summary=summary,
      compile_seconds=compile_s, setup_seconds=setup_s, rows=rows,
      note="compile_seconds: the calls that traced the planner (compile + one run), by "
           "object and R; setup_seconds: an object's first call that did not trace (where "
           "its friction lookup is built; after compiling calls, an ordinary run); both "
           "are left out of the run times")
  os.makedirs(args.out, exist_ok=True)
  path = os.path.join(args.out, "bench_restarts.json")
  with open(path, "w") as f:
    json.dump(result, f, indent=1)
  for name, s in summary.items():
    print(f"{name:>16s}: reached {s['reached']:.1%}, p50 {s['seconds_p50'] * 1e3:.0f} ms, "
          f"mean {s['seconds_mean'] * 1e3:.0f} ms")
  _figure(summary, counts, big, os.path.join(args.out, "bench_restarts.png"))
  print("wrote", path)


def _figure(summary, counts, big, path):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(figsize=(5, 3.5))
  xs = [summary[str(r)]["seconds_mean"] * 1e3 for r in counts]
  ys = [100 * summary[str(r)]["reached"] for r in counts]
  ax.plot(xs, ys, "o-", label="every plan R searches")
  for x, y, r in zip(xs, ys, counts):
    ax.annotate(f"R={r}", (x, y), textcoords="offset points", xytext=(4, -10), fontsize=8)
  s = summary[f"missed_only_{big}"]
  ax.plot([s["seconds_mean"] * 1e3], [100 * s["reached"]], "s", color="C3",
          label=f"one search, {big} where it missed")
  ax.set_xlabel("mean time per plan [ms]")
  ax.set_ylabel("goals reached from the start [%]")
  ax.set_title("Episode planner restarts (accuracy-table problems)")
  ax.grid(alpha=0.3)
  ax.legend(fontsize=8, loc="lower right")
  fig.tight_layout()
  fig.savefig(path, dpi=120)


if __name__ == "__main__":
  main()
