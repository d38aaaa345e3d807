"""Summary figures of two poke sweeps (and optionally a planning sweep).

- reach: Box 1's rest distance after one central poke, against mu_d and
  impulse (experiments/sweep_reach.toml), with the energy closed form
  d = J^2 / (2 g mu_d m^2) beside it as a check.
- rotation gain: dtheta per unit impulse [rad/(N s)] against the contact
  point u and the impulse angle (experiments/sweep_rotation_gain.toml).
- --plan: reachable fraction and pokes used against mu_d
  (experiments/sweep_plan.toml; the hybrid planner compiles for minutes on a CPU).

Each sweep runs (or resumes) into experiments/results/sweep_<name>/ (Parquet
chunks: the data); the figures go to sweep_<name>.png and the gridded numbers
to sweep_<name>.json beside it.

  python experiments/sweep_figures.py --out experiments/results
"""

from __future__ import annotations

import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from provenance import provenance  # noqa: E402

from jaxpoke import GRAVITY, TABLE_I, sweep  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def run(name: str, out: str) -> tuple[sweep.SweepConfig, dict]:
  cfg = sweep.load_config(os.path.join(HERE, f"sweep_{name}.toml"))
  folder = os.path.join(out, f"sweep_{name}")
  status = sweep.run_sweep(cfg, folder)
  print(f"{name}: {cfg.num_cases} cases, {len(status.written)} chunk(s) computed, "
        f"{status.skipped} on disk, {status.cases_per_second:,.0f} cases/s "
        f"(compile {status.compile_seconds:.1f} s)")
  return cfg, sweep.read_results(folder)


def grid(cfg: sweep.SweepConfig, rows: dict, column: str) -> np.ndarray:
  shape = [len(a.values) for a in cfg.axes]
  return rows[column].reshape(shape)


def reach(out: str) -> dict:
  cfg, rows = run("reach", out)
  mu = np.asarray(cfg.axes[0].values)
  impulse = np.asarray(cfg.axes[1].values)
  distance = grid(cfg, rows, "distance")  # (mu, impulse)
  mass = float(TABLE_I["box1"].mass)
  closed = impulse[None, :] ** 2 / (2 * GRAVITY * mu[:, None] * mass**2)
  fig, ax = plt.subplots(figsize=(6.4, 4.8))
  mesh = ax.pcolormesh(mu, impulse, distance.T * 100, shading="nearest", cmap="viridis")
  lines = ax.contour(mu, impulse, distance.T * 100, levels=[2, 5, 10, 20, 40, 80], colors="w",
                     linewidths=0.8)
  ax.clabel(lines, fmt="%g cm", fontsize=8)
  fig.colorbar(mesh, ax=ax, label="rest distance [cm]")
  ax.set_xlabel("mu_d")
  ax.set_ylabel("impulse [N s]")
  ax.set_title("Box 1, one poke through the CoM (coupled model)")
  fig.tight_layout()
  fig.savefig(os.path.join(out, "sweep_reach.png"), dpi=120)
  plt.close(fig)
  data = dict(mu_d=mu.tolist(), impulse=impulse.tolist(), distance_m=distance.tolist(),
              max_relative_difference_to_closed_form=float(
                  np.max(np.abs(distance - closed) / closed)))
  with open(os.path.join(out, "sweep_reach.json"), "w") as f:
    json.dump(dict(provenance=provenance(), **data), f)
  print(f"reach: max |coupled - closed form| / closed form = "
        f"{data['max_relative_difference_to_closed_form']:.2e}")
  return data


def rotation_gain(out: str) -> dict:
  cfg, rows = run("rotation_gain", out)
  u = np.asarray(cfg.axes[0].values)
  angle = np.asarray(cfg.axes[1].values)
  gain = grid(cfg, rows, "rotation_gain")  # (u, angle)
  fig, ax = plt.subplots(figsize=(7.2, 4.8))
  limit = float(np.max(np.abs(gain)))
  mesh = ax.pcolormesh(u, angle, gain.T, shading="nearest", cmap="RdBu_r", vmin=-limit,
                       vmax=limit)
  fig.colorbar(mesh, ax=ax, label="dtheta / impulse [rad / (N s)]")
  # Corners of box1's contour in u (edge lengths L, W, L, W counter-clockwise).
  length, width = (float(x) for x in np.asarray(TABLE_I["box1"].size[:2]))
  perimeter = 2 * (length + width)
  for c in np.cumsum([width, length, width]) / perimeter:
    ax.axvline(c, color="k", lw=0.5, ls=":")
  ax.set_xlabel("contact point u (contour parameter)")
  ax.set_ylabel("impulse angle from the inward normal [rad]")
  ax.set_title("Box 1 rotation gain at 0.1 N s (coupled model)")
  fig.tight_layout()
  fig.savefig(os.path.join(out, "sweep_rotation_gain.png"), dpi=120)
  plt.close(fig)
  data = dict(u=u.tolist(), angle=angle.tolist(), rotation_gain=gain.tolist(),
              max_abs_gain=limit)
  with open(os.path.join(out, "sweep_rotation_gain.json"), "w") as f:
    json.dump(dict(provenance=provenance(), **data), f)
  print(f"rotation gain: |dtheta / J| up to {limit:.2f} rad/(N s)")
  return data


def plan(out: str) -> dict:
  cfg, rows = run("plan", out)
  edges = np.linspace(0.15, 0.6, 7)
  which = np.digitize(rows["mu_d"], edges[1:-1])
  centres = (edges[1:] + edges[:-1]) / 2
  frac = [float(np.mean(rows["reachable"][which == i])) for i in range(len(centres))]
  pokes = [float(np.mean(rows["k"][which == i])) for i in range(len(centres))]
  fig, ax = plt.subplots(figsize=(6.4, 4.0))
  ax.plot(centres, frac, "o-", label="reachable fraction")
  ax.set_xlabel("mu_d")
  ax.set_ylabel("reachable within 1 mm / 0.01 rad")
  ax2 = ax.twinx()
  ax2.plot(centres, pokes, "s--", color="C1", label="mean pokes")
  ax2.set_ylabel("pokes used")
  ax.set_title("Planner over random goals (fast model)")
  fig.tight_layout()
  fig.savefig(os.path.join(out, "sweep_plan.png"), dpi=120)
  plt.close(fig)
  data = dict(mu_d_bins=centres.tolist(), reachable_fraction=frac, mean_pokes=pokes)
  with open(os.path.join(out, "sweep_plan.json"), "w") as f:
    json.dump(dict(provenance=provenance(), **data), f)
  return data


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--out", default=os.path.join(HERE, "results"))
  parser.add_argument("--plan", action="store_true", help="also the planning sweep (slow)")
  args = parser.parse_args()
  os.makedirs(args.out, exist_ok=True)
  reach(args.out)
  rotation_gain(args.out)
  if args.plan:
    plan(args.out)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
