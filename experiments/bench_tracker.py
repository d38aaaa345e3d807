"""QP tracker tick time (model update + build + solve) over one episode, and real-time factor.

    python experiments/bench_tracker.py --out experiments/results --seed 0

Targets: tick p50 <= 150 us, p99 <= 500 us; episode faster than real time.
Run it on a quiet machine: the tick is ~25 small numpy calls, so load on a
shared CPU inflates it several times.
"""

import argparse
import json
import os
import platform

import numpy as np


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default="experiments/results")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--object", default="box1")
  args = parser.parse_args()
  from jaxpoke.objects import load_object
  from jaxpoke.demo import DEFAULT_GOAL, DEFAULT_START
  from jaxpoke.sim.episode import EpisodeConfig, run_episode

  obj = load_object(args.object)
  warm = run_episode(
    obj, DEFAULT_START, DEFAULT_GOAL, EpisodeConfig(poke_budget=1), seed=args.seed
  )  # compiles the planner
  result = run_episode(obj, DEFAULT_START, DEFAULT_GOAL, EpisodeConfig(), seed=args.seed)
  t = result.qp_timings
  total = t.sum(1) * 1e6
  out = dict(
    machine=dict(
      node=platform.node(),
      processor=platform.processor(),
      cpus=os.cpu_count(),
      load=os.getloadavg(),
    ),
    ticks=int(len(t)),
    tick_us=dict(
      p50=float(np.percentile(total, 50)),
      p90=float(np.percentile(total, 90)),
      p99=float(np.percentile(total, 99)),
      max=float(total.max()),
    ),
    model_us_p50=float(np.median(t[:, 0]) * 1e6),
    build_us_p50=float(np.median(t[:, 1]) * 1e6),
    solve_us_p50=float(np.median(t[:, 2]) * 1e6),
    targets_us=dict(p50=150, p99=500),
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
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "bench_tracker.json"), "w") as f:
    json.dump(out, f, indent=2)
  print(
    f"ticks {out['ticks']}: p50 {out['tick_us']['p50']:.0f} us, p99 "
    f"{out['tick_us']['p99']:.0f} us (model {out['model_us_p50']:.0f}, build "
    f"{out['build_us_p50']:.0f}, solve {out['solve_us_p50']:.0f}); real-time factor "
    f"{out['real_time_factor']:.2f} (loop only {out['loop_real_time_factor']:.2f})"
  )


if __name__ == "__main__":
  main()
