"""Why closed-loop pokes miss: per-poke statistics of an accuracy_table.py JSON.

    python experiments/poke_misses.py experiments/ablations/box1_reference/accuracy_table.json

For every executed poke of the table's episodes (rows with the per-poke poses,
written since this script exists): the measured tool speed over the planned
one, the tactile impulse over the planned impulse plus its contact loss, the
true travel over the predicted one, and how the travel ratio follows the
impulse ratio (log-log slope and correlation; a slide's length goes as the
impulse squared). Writes <out>/poke_misses.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
from provenance import provenance


def poke_rows(table: dict, key: str) -> list[dict]:
  rows = [p for e in table["episodes"][key] for p in e["per_poke"]]
  if not rows or "pose_before" not in rows[0]:
    raise SystemExit(f"{key}: no per-poke poses in this JSON (rerun accuracy_table.py)")
  return rows


def statistics(rows: list[dict]) -> dict:
  pick = lambda name: np.array([r[name] for r in rows], float)  # noqa: E731
  before, predicted, true = (np.array([r[k] for r in rows], float)
                             for k in ("pose_before", "predicted_pose", "true_pose"))
  travel = np.hypot(*(true[:, :2] - before[:, :2]).T) / np.hypot(
    *(predicted[:, :2] - before[:, :2]).T)
  speed = pick("measured_tool_speed") / pick("tool_speed")
  impulse = pick("reconstructed_impulse") / (pick("planned_impulse") + pick("contact_loss"))
  slope, _ = np.polyfit(np.log(impulse), np.log(travel), 1)

  def spread(x):
    return dict(zip(("p10", "p50", "p90"), np.percentile(x, [10, 50, 90]).tolist()))

  return dict(
    pokes=len(rows),
    tool_speed_measured_over_planned=spread(speed),
    impulse_tactile_over_planned=spread(impulse),
    travel_true_over_predicted=spread(travel),
    log_travel_on_log_impulse_slope=float(slope),
    travel_impulse_correlation=float(np.corrcoef(np.log(impulse), np.log(travel))[0, 1]),
    directional_mass_kg=spread(pick("directional_mass")),
    contact_duration_ms=spread(1e3 * pick("contact_duration_s")),
    impulse_by_contact_segment={
      s: float(np.median(impulse[[r["contact_segment"] == s for r in rows]]))
      for s in sorted({r["contact_segment"] for r in rows})
    },
  )


def main():
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("table", type=pathlib.Path, help="an accuracy_table.py JSON")
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  args = parser.parse_args()
  table = json.loads(args.table.read_text())
  # machine: the table's, whose episodes these are; provenance: this summary's.
  result = dict(provenance=provenance(), source=str(args.table), machine=table.get("machine"),
                tables={key: statistics(poke_rows(table, key)) for key in table["episodes"]})
  args.out.mkdir(parents=True, exist_ok=True)
  path = args.out / "poke_misses.json"
  path.write_text(json.dumps(result, indent=2))
  print(json.dumps(result["tables"], indent=2))
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
