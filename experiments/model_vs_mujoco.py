"""Friction models (energy, coupled, fast coupled) against C MuJoCo rest poses.

For every Table I preset, --n-twists random post-impact twists (|v| uniform in
0.2-1.4 m/s in a uniform direction, omega uniform in +-6 rad/s) slide to rest
in MuJoCo (`jaxpoke.sim.free_object`, elliptic cone) and in each model. Also
compares alternative supports that mirror MuJoCo's contacts: the cylinder on
3 rim points (MuJoCo's cylinder-plane contacts, fixed in the body at 0, 120
and 240 degrees) instead of the preset's 16, and the prism on a uniform patch
instead of its 3 vertices.

    python experiments/model_vs_mujoco.py --out experiments/results

Prints a table of translation [mm] and rotation [rad] errors (median / p95)
and writes model_vs_mujoco.json and model_vs_mujoco.png to --out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import time

import numpy as np
from provenance import provenance

MODELS = ("energy", "coupled", "fast")


def error_stats(predicted, truth):
  diff = np.asarray(predicted) - np.asarray(truth)
  translation = np.hypot(diff[:, 0], diff[:, 1])
  rotation = np.abs(diff[:, 2])
  return dict(translation_median_mm=float(np.median(translation) * 1e3),
              translation_p95_mm=float(np.percentile(translation, 95) * 1e3),
              rotation_median_rad=float(np.median(rotation)),
              rotation_p95_rad=float(np.percentile(rotation, 95)))


def variants():
  """(label, MuJoCo object, model object): the model may use another support."""
  from jaxpoke import TABLE_I, cylinder, prism
  out = [(name, obj, obj) for name, obj in TABLE_I.items()]
  cyl = TABLE_I["cylinder"]
  angles = 2 * np.pi * np.arange(3) / 3
  rim3 = float(cyl.radius) * np.stack([np.cos(angles), np.sin(angles)], -1)
  out.append(("cylinder/rim3", cyl, cylinder(float(cyl.mass), radius=float(cyl.radius),
                                             height=float(cyl.size[2]), support=rim3)))
  out.append(("cylinder/uniform", cyl, cylinder(float(cyl.mass), radius=float(cyl.radius),
                                                height=float(cyl.size[2]),
                                                support="uniform")))
  pri = TABLE_I["prism"]
  out.append(("prism/uniform", pri, prism(float(pri.mass), np.asarray(pri.contour),
                                          height=float(pri.size[2]), support="uniform")))
  return out


def plot(path, records):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, axes = plt.subplots(2, len(MODELS), figsize=(4.2 * len(MODELS), 8.0))
  for j, model in enumerate(MODELS):
    for rec in records:
      if "/" in rec["label"]:
        continue
      truth, pred = rec["truth"], rec["predicted"][model]
      axes[0, j].scatter(np.hypot(truth[:, 0], truth[:, 1]), np.hypot(pred[:, 0], pred[:, 1]),
                         s=5, label=rec["label"])
      axes[1, j].scatter(truth[:, 2], pred[:, 2], s=5, label=rec["label"])
    for i, (what, unit) in enumerate([("travel", "m"), ("dtheta", "rad")]):
      ax = axes[i, j]
      lo, hi = ax.get_xlim()
      ax.plot([lo, hi], [lo, hi], "k-", lw=0.6)
      ax.set_xlabel(f"MuJoCo {what} [{unit}]")
      ax.set_ylabel(f"{model} {what} [{unit}]")
      ax.set_title(f"{model}: {what}")
  axes[0, 0].legend(fontsize=7, markerscale=2)
  fig.tight_layout()
  fig.savefig(path, dpi=110)


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--out", default="experiments/results", help="output folder")
  parser.add_argument("--n-twists", type=int, default=150, help="twists per object")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--timestep", type=float, default=1e-4, help="MuJoCo timestep [s]")
  parser.add_argument("--processes", type=int, default=2, help="MuJoCo worker processes")
  args = parser.parse_args(argv)

  from jaxpoke import slide
  from jaxpoke.sim import free_object

  os.makedirs(args.out, exist_ok=True)
  start = time.time()
  rng = np.random.default_rng(args.seed)
  records = []
  truth_cache = {}
  with free_object.worker_pool(args.processes) as pool:
    for label, sim_obj, model_obj in variants():
      base = label.split("/")[0]
      if base not in truth_cache:
        twists = free_object.random_twists(rng, args.n_twists)
        t0 = time.time()
        truth = free_object.simulate_twists(sim_obj, twists, timestep=args.timestep, pool=pool)
        truth_cache[base] = (twists, truth, time.time() - t0)
      twists, truth, sim_seconds = truth_cache[base]
      predicted, stats, model_seconds = {}, {}, {}
      for model in MODELS:
        if model == "fast" and "/" in label:
          # Support variants: the fast table of a many-point support (the
          # uniform prism has ~440 points) takes minutes; coupled says enough.
          continue
        t0 = time.time()
        predicted[model] = np.asarray(slide(model_obj, twists, model))
        model_seconds[model] = time.time() - t0
        stats[model] = error_stats(predicted[model], truth)
      records.append(dict(label=label, twists=twists, truth=truth, predicted=predicted,
                          stats=stats, mujoco_seconds=sim_seconds, model_seconds=model_seconds))
      print(f"{label}: done ({sim_seconds:.1f} s MuJoCo)", flush=True)
  runtime = time.time() - start

  header = (f"{'object':<18}{'model':<8}{'trans med [mm]':>15}{'trans p95 [mm]':>15}"
            f"{'rot med [rad]':>15}{'rot p95 [rad]':>15}")
  print(header)
  print("-" * len(header))
  for rec in records:
    for model in rec["stats"]:
      s = rec["stats"][model]
      print(f"{rec['label']:<18}{model:<8}{s['translation_median_mm']:>15.2f}"
            f"{s['translation_p95_mm']:>15.2f}{s['rotation_median_rad']:>15.4f}"
            f"{s['rotation_p95_rad']:>15.4f}")
  print(f"runtime {runtime:.1f} s on {socket.gethostname()} ({platform.processor() or 'cpu'}, "
        f"{os.cpu_count()} cores)")

  result = dict(
      provenance=provenance(),
      machine=socket.gethostname(), platform=platform.platform(), cpu_count=os.cpu_count(),
      timestep=args.timestep, n_twists=args.n_twists, seed=args.seed, runtime_s=runtime,
      contact=dict(solref=list(free_object.SOLREF), solimp=list(free_object.SOLIMP),
                   cone="elliptic"),
      objects={rec["label"]: dict(stats=rec["stats"], mujoco_seconds=rec["mujoco_seconds"],
                                  model_seconds=rec["model_seconds"],
                                  twists=rec["twists"].tolist(), mujoco=rec["truth"].tolist(),
                                  predicted={m: v.tolist() for m, v in rec["predicted"].items()})
               for rec in records})
  with open(os.path.join(args.out, "model_vs_mujoco.json"), "w") as f:
    json.dump(result, f, indent=1)
  plot(os.path.join(args.out, "model_vs_mujoco.png"), records)
  print(f"wrote {args.out}/model_vs_mujoco.json and .png")


if __name__ == "__main__":
  main()
