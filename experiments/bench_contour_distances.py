"""approach_clearance's contour distances: padded and jitted against eager jnp, one process.

    python experiments/bench_contour_distances.py --out experiments/results

Every poke trajectory has its own number of low samples, and eager jnp
operations compile once per input shape. This times `_contour_distances`
(padded to powers of two, jitted once per size) against the eager
`distance_to_contour` it replaced, on the same sequence of lengths (as many
as a few episodes' trajectories), interleaved call by call. The first
call of each is reported apart (compilation). Writes bench_contour_distances.json.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # provenance


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default="experiments/results")
  parser.add_argument("--calls", type=int, default=120, help="trajectories (distinct lengths)")
  parser.add_argument("--seed", type=int, default=0)
  args = parser.parse_args()
  from jaxpoke import TABLE_I
  from jaxpoke.contour import distance_to_contour
  from jaxpoke.sim.poke_motion import contour_distances
  from provenance import describe, provenance

  obj = TABLE_I["box1"]
  rng = np.random.default_rng(args.seed)
  lengths = rng.permutation(np.arange(20, 20 + 7 * args.calls, 7))[: args.calls]
  times = {"padded_jit": [], "eager_baseline": []}
  worst = 0.0
  for n in lengths:
    body = rng.uniform(-0.15, 0.15, (int(n), 2))
    t = time.perf_counter()
    padded = contour_distances(obj, body)
    times["padded_jit"].append(time.perf_counter() - t)
    t = time.perf_counter()
    eager = np.asarray(distance_to_contour(obj, body))
    times["eager_baseline"].append(time.perf_counter() - t)
    worst = max(worst, float(np.max(np.abs(padded - eager))))
  result = dict(
    provenance=provenance(),
    machine=describe(),
    calls=int(args.calls),
    lengths=[int(min(lengths)), int(max(lengths))],
    max_abs_difference_m=worst,
    **{
      name: dict(first_call_s=t[0], total_s=float(np.sum(t)),
                 median_after_first_ms=float(1e3 * np.median(t[1:])))
      for name, t in times.items()
    },
  )
  result["ratio_total_eager_over_padded"] = (
    result["eager_baseline"]["total_s"] / result["padded_jit"]["total_s"]
  )
  os.makedirs(args.out, exist_ok=True)
  path = os.path.join(args.out, "bench_contour_distances.json")
  with open(path, "w") as f:
    json.dump(result, f, indent=2)
  print(json.dumps({k: v for k, v in result.items() if k != "machine"}, indent=2))
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
