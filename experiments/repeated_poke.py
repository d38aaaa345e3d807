"""One poke repeated with fresh camera noise: is its miss the poke's or the noise's?

    python experiments/repeated_poke.py --seeds 8

Runs a one-poke closed-loop episode of Box 1 from the same start to the same
goal once per sensor-noise seed, without rehearsals (the baseline) and with
the default ones, in one process. Per poke: the tactile impulse over the
planned one and the true travel over the planned travel. If the repeats
scatter much less than different pokes do (std 13.8% of travel along the
path in experiments/ablations/box1_reference/accuracy_table.json), the miss
belongs to the poke and a rehearsal can measure it. Writes <out>/repeated_poke.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np


def main():
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--seeds", type=int, default=8)
  parser.add_argument("--start", default="0.5,-0.05,0.0")
  parser.add_argument("--goal", default="0.60,0.05,0.3")
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  args = parser.parse_args()
  if args.seeds < 2:
    raise SystemExit("--seeds must be 2 or more (a spread needs repeats)")
  try:
    start, goal = (tuple(float(v) for v in text.split(",")) for text in (args.start, args.goal))
  except ValueError as error:
    raise SystemExit(f"--start and --goal take x,y,theta: {error}")
  sys.path.insert(0, str(pathlib.Path(__file__).parent))
  from provenance import describe, provenance

  from jaxpoke import TABLE_I
  from jaxpoke.sim import EpisodeConfig, RehearsalConfig, run_episode

  obj = TABLE_I["box1"]
  runs = {}
  for name, rehearsals in (("no_rehearsals", 0), ("rehearsals", 2)):
    rows = []
    for seed in range(args.seeds):
      t0 = time.perf_counter()
      config = EpisodeConfig(poke_budget=1, rehearsal=RehearsalConfig(count=rehearsals))
      result = run_episode(obj, start, goal, config, seed=seed)
      if not result.pokes:
        raise SystemExit(f"seed {seed}: no poke executed ({result.notes})")
      p = result.pokes[0]
      planned = float(np.linalg.norm(p.predicted_pose[:2] - p.pose_before[:2]))
      rows.append(dict(
        seed=seed,
        tactile_over_planned=float(np.linalg.norm(p.reconstructed_impulse)
                                   / np.linalg.norm(p.planned_impulse)),
        travel_over_planned=float(np.linalg.norm(p.true_pose[:2] - p.pose_before[:2]) / planned),
        planned_travel_m=planned,
        rehearsal_gain=float(p.rehearsal_gain),
        wall_s=time.perf_counter() - t0,
      ))
      print(f"{name:14s} seed {seed}: travel {rows[-1]['travel_over_planned']:.3f} of plan, "
            f"tactile {rows[-1]['tactile_over_planned']:.3f}", flush=True)
    travel = np.array([r["travel_over_planned"] for r in rows])
    tactile = np.array([r["tactile_over_planned"] for r in rows])
    runs[name] = dict(
      travel_over_planned=dict(mean=float(travel.mean()), std=float(travel.std())),
      tactile_over_planned=dict(mean=float(tactile.mean()), std=float(tactile.std())),
      # The first episode of the process compiles the planner.
      wall_s_after_first=float(np.median([r["wall_s"] for r in rows[1:]])),
      rows=rows,
    )
  args.out.mkdir(parents=True, exist_ok=True)
  path = args.out / "repeated_poke.json"
  path.write_text(json.dumps(dict(provenance=provenance(), machine=describe(), start=start,
                                  goal=goal, seeds=args.seeds, runs=runs), indent=2))
  for name, r in runs.items():
    print(f"{name:14s} travel/planned {r['travel_over_planned']['mean']:.3f} "
          f"+- {r['travel_over_planned']['std']:.3f}, tactile/planned "
          f"{r['tactile_over_planned']['mean']:.3f} +- {r['tactile_over_planned']['std']:.3f}")
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
