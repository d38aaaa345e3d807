"""Reproduces the paper's Fig. 2: reachable workspace W and reachable-by-poking region.

Object: 0.9 kg (about Box 3 of Table I), mu_d = 0.28, tool-tip centre at
z = 0.1 m, e_r = 0.5 (a mid value of the paper's Fig. 6 estimates, which fall
with V^-). Joint velocities are capped at LIMIT_SAFETY (0.9) of Franka's limits.

Writes <out>/fig2_workspace.png (top view: W blue, extended region red) and
<out>/fig2_workspace.json (areas [m^2], settings, timings [s]).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import time

from provenance import provenance


def main(argv=None):
  parser = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  parser.add_argument("--mass", type=float, default=0.9, help="object mass [kg]")
  parser.add_argument("--mu-d", type=float, default=0.28, help="kinetic friction [-]")
  parser.add_argument("--restitution", type=float, default=0.5, help="e_r [-]")
  parser.add_argument("--z", type=float, default=0.1, help="tool-tip height [m]")
  parser.add_argument("--resolution", type=float, default=0.01, help="grid cell [m]")
  parser.add_argument("--seed", type=int, default=0)
  args = parser.parse_args(argv)

  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np

  from jaxpoke.robot.workspace_map import radial_solutions, workspace_maps

  start = time.perf_counter()
  solutions = radial_solutions(args.z, seed=args.seed)
  ik_time = time.perf_counter() - start
  maps = workspace_maps(
    args.mass,
    args.mu_d,
    args.restitution,
    z=args.z,
    resolution=args.resolution,
    solutions=solutions,
  )
  total_time = time.perf_counter() - start

  cell = args.resolution**2
  reach_area = float(maps.reachable_mask.sum() * cell)
  poke_area = float(maps.pokable_mask.sum() * cell)
  front = maps.reachable.cell_centers()[..., 0] >= 0
  result = {
    "provenance": provenance(),
    "settings": vars(args) | {"out": str(args.out)},
    "reachable_area_m2": reach_area,
    "pokable_area_m2": poke_area,
    "extension_area_m2": poke_area - reach_area,
    "reachable_area_front_half_m2": float((maps.reachable_mask & front).sum() * cell),
    "max_slide_m": float(maps.max_slide.max()),
    "median_directional_mass_kg": float(np.median(solutions.directional_mass[solutions.valid])),
    "reach_radius_m": [
      float(solutions.radii[solutions.valid.any((1, 2))].min()),
      float(solutions.radii[solutions.valid.any((1, 2))].max()),
    ],
    "time_ik_batch_s": ik_time,
    "time_total_s": total_time,
    "grid_cells": int(maps.reachable_mask.size),
    "machine": f"{platform.machine()} {platform.processor() or ''} {platform.node()}".strip(),
  }
  args.out.mkdir(parents=True, exist_ok=True)
  (args.out / "fig2_workspace.json").write_text(json.dumps(result, indent=2))

  extent = [
    maps.origin[0],
    maps.origin[0] + args.resolution * (maps.reachable_mask.shape[0] - 1),
  ] * 2
  image = np.ones(maps.reachable_mask.shape + (3,))
  image[maps.pokable_mask] = (0.95, 0.45, 0.45)
  image[maps.reachable_mask] = (0.3, 0.45, 0.9)
  fig, ax = plt.subplots(figsize=(6, 6))
  ax.imshow(image.transpose(1, 0, 2), origin="lower", extent=extent)
  ax.plot(0, 0, "k^", ms=8, label="robot base (faces +x)")
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  ax.set_title(
    f"W (blue, {reach_area:.2f} m$^2$) and reachable by poking (red, {poke_area:.2f} m$^2$)\n"
    f"m = {args.mass} kg, $\\mu_d$ = {args.mu_d}, $e_r$ = {args.restitution}, z = {args.z} m",
    fontsize=9,
  )
  ax.legend(loc="lower left", fontsize=8)
  fig.tight_layout()
  fig.savefig(args.out / "fig2_workspace.png", dpi=120)
  print(
    f"W {reach_area:.3f} m^2, pokable {poke_area:.3f} m^2, max slide "
    f"{result['max_slide_m']:.3f} m, {total_time:.1f} s"
  )


if __name__ == "__main__":
  main()
