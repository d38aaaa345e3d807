"""What rehearsing a poke changes: per-poke misses and episode success, as a PNG and JSON.

    python experiments/rehearsal_figure.py \
        --runs none=experiments/ablations/box1_reference/accuracy_table.json \
               travel=experiments/ablations/rehearsal_correction/travel.json \
               pose=experiments/ablations/rehearsal_correction/pose.json \
               default=experiments/results/accuracy_table_closed.json

Each run is an accuracy_table.py JSON over the same problems (same seed and
draw config); only its closed-loop Box 1 rows are read (--key). For every
executed poke longer than --min-travel: the true rest pose's miss from the
planner's prediction along the predicted path and across it, as a fraction
of the predicted travel, and the turn's miss [rad]. Per run: their median and
spread, the episodes within 5 mm / 0.02 rad, and a figure with the
distributions. Writes <out>/rehearsal_figure.json and .png.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
from provenance import provenance


def poke_misses(episodes: list[dict], min_travel: float) -> dict:
  along, across, turn = [], [], []
  for episode in episodes:
    for p in episode["per_poke"]:
      before, predicted, true = (np.asarray(p[k], float)
                                 for k in ("pose_before", "predicted_pose", "true_pose"))
      path = predicted[:2] - before[:2]
      length = float(np.linalg.norm(path))
      if length < min_travel:
        continue
      u = path / length
      miss = true[:2] - predicted[:2]
      along.append(float(miss @ u) / length)
      across.append(float(u[0] * miss[1] - u[1] * miss[0]) / length)
      turn.append(float(np.angle(np.exp(1j * (true[2] - predicted[2])))))
  return dict(along=np.array(along), across=np.array(across), turn=np.array(turn))


def spread(x: np.ndarray) -> dict:
  p10, p25, p50, p75, p90 = np.percentile(x, [10, 25, 50, 75, 90])
  return dict(p10=p10, p25=p25, median=p50, p75=p75, p90=p90, std=float(np.std(x)))


def main():
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--runs", nargs="+", required=True, help="name=path of accuracy_table JSONs")
  parser.add_argument("--key", default="box1/closed")
  parser.add_argument("--min-travel", type=float, default=0.01, help="[m]")
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  args = parser.parse_args()
  runs, summary = {}, {}
  for item in args.runs:
    name, sep, path = item.partition("=")
    if not sep:
      raise SystemExit(f"--runs takes name=path, got {item!r}")
    try:
      table = json.loads(pathlib.Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
      raise SystemExit(f"{path}: not a readable accuracy_table.py JSON ({error})")
    if not isinstance(table, dict) or args.key not in table.get("episodes", {}):
      raise SystemExit(f"{path} has no {args.key} episodes")
    episodes = table["episodes"][args.key]
    try:
      misses = poke_misses(episodes, args.min_travel)
    except KeyError as error:
      raise SystemExit(f"{path}: its episodes lack per-poke poses ({error}); "
                       "rerun accuracy_table.py")
    if misses["along"].size == 0:
      raise SystemExit(f"{path}: no poke travelled --min-travel {args.min_travel} m or more")
    runs[name] = misses
    summary[name] = dict(
      source=path,
      episodes=len(episodes),
      success_5mm_002rad=float(np.mean([e["error_m"] <= 0.005 and e["error_rad"] <= 0.02
                                        for e in episodes])),
      pokes_mean=float(np.mean([e["pokes"] for e in episodes])),
      pokes_measured=int(misses["along"].size),
      along_over_travel=spread(misses["along"]),
      across_over_travel=spread(misses["across"]),
      turn_miss_rad=spread(misses["turn"]),
    )
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, axes = plt.subplots(1, 4, figsize=(15, 3.8))
  names = list(runs)
  for ax, (field, label) in zip(axes[:3], (("along", "miss along path / travel"),
                                          ("across", "miss across path / travel"),
                                          ("turn", "turn miss [rad]"))):
    ax.boxplot([runs[n][field] for n in names], showfliers=True, whis=(10, 90))
    ax.set_xticks(range(1, len(names) + 1), names)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_title(label, fontsize=10)
  axes[3].bar(names, [100 * summary[n]["success_5mm_002rad"] for n in names], color="tab:green")
  axes[3].set_ylim(0, 100)
  axes[3].set_title("episodes within 5 mm / 0.02 rad [%]", fontsize=10)
  fig.suptitle(f"{args.key}: rehearsals in the scene's copy (boxes p25-p75, whiskers p10-p90)")
  fig.tight_layout()
  args.out.mkdir(parents=True, exist_ok=True)
  png = args.out / "rehearsal_figure.png"
  fig.savefig(png, dpi=110)
  path = args.out / "rehearsal_figure.json"
  path.write_text(json.dumps(dict(provenance=provenance(), key=args.key,
                                  min_travel_m=args.min_travel, runs=summary),
                             indent=2, default=float))
  for name, s in summary.items():
    iqr = lambda d: d["p75"] - d["p25"]  # noqa: E731  (std is an outlier's: see the PNG)
    print(f"{name:10s} success {s['success_5mm_002rad']:.0%}  pokes {s['pokes_mean']:.2f}  "
          f"IQR along {iqr(s['along_over_travel']):.3f}, across "
          f"{iqr(s['across_over_travel']):.3f} of travel, turn {iqr(s['turn_miss_rad']):.3f} rad")
  print(f"wrote {path} and {png}")


if __name__ == "__main__":
  main()
