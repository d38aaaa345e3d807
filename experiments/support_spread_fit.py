"""How well one support spread stands in for another support layout.

For each Table I box, slides (the coupled model, `jaxpoke.slide`) of random
post-impact twists on the box's 6-foot and 25-point supports
(`jaxpoke.sim.world.SUPPORT_LAYOUTS`) are compared with the same slides on
its corners drawn in about the geometric centre by a spread s
(`world.with_support_spread`), over a grid of s: the best s, and the rest
pose's miss sqrt(dxy^2 + (gyration * dtheta)^2) at it and on the corners.
This is why the twin calibration identifies the support as one spread.

  python experiments/support_spread_fit.py   # -> experiments/results/support_spread_fit.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--twists", type=int, default=60)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  args = parser.parse_args()
  if args.twists < 1:
    raise SystemExit("--twists must be 1 or more")
  sys.path.insert(0, str(pathlib.Path(__file__).parent))
  from provenance import describe, provenance

  import jax.numpy as jnp

  from jaxpoke import TABLE_I, slide
  from jaxpoke.sim.world import on_support, with_support_spread

  rng = np.random.default_rng(args.seed)
  spreads = np.round(np.linspace(0.4, 1.0, 25), 3)
  results = {}
  for name in ("box1", "box2", "box3", "box4"):
    box = TABLE_I[name]
    speed = rng.uniform(0.3, 0.9, args.twists)
    heading = rng.uniform(-np.pi, np.pi, args.twists)
    spin = rng.uniform(-6.0, 6.0, args.twists)
    twists = jnp.asarray(np.stack([speed * np.cos(heading), speed * np.sin(heading), spin], -1))
    gyration = float(np.sqrt(box.inertia / box.mass))

    def miss(rest, reference):
      return np.hypot(np.linalg.norm(rest[:, :2] - reference[:, :2], axis=1),
                      gyration * (rest[:, 2] - reference[:, 2]))

    for layout in ("six_feet", "grid25"):
      world = np.asarray(slide(on_support(box, layout), twists))
      medians = [float(np.median(miss(np.asarray(slide(with_support_spread(box, s), twists)),
                                      world))) for s in spreads]
      best = int(np.argmin(medians))
      at_best = miss(np.asarray(slide(with_support_spread(box, spreads[best]), twists)), world)
      corners = miss(np.asarray(slide(box, twists)), world)
      results[f"{name}/{layout}"] = dict(
        best_spread=float(spreads[best]),
        miss_median_m=float(np.median(at_best)), miss_p90_m=float(np.percentile(at_best, 90)),
        corners_miss_median_m=float(np.median(corners)),
        corners_miss_p90_m=float(np.percentile(corners, 90)),
        slide_size_median_m=float(np.median(np.hypot(np.linalg.norm(world[:, :2], axis=1),
                                                     gyration * world[:, 2]))),
      )
      r = results[f"{name}/{layout}"]
      print(f"{name} {layout}: spread {r['best_spread']:.3f}, miss {1e3 * r['miss_median_m']:.1f} "
            f"mm (corners {1e3 * r['corners_miss_median_m']:.1f} mm), slides "
            f"{1e3 * r['slide_size_median_m']:.0f} mm", flush=True)
  args.out.mkdir(parents=True, exist_ok=True)
  path = args.out / "support_spread_fit.json"
  path.write_text(json.dumps(dict(provenance=provenance(), machine=describe(),
                                  twists=args.twists, seed=args.seed,
                                  spreads=spreads.tolist(), results=results), indent=1))
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
