"""How well a rehearsal predicts the real poke: the twin from the observed pose, from the true one.

    python experiments/twin_vs_real.py --object box1 --episodes 0 5

Runs closed-loop episodes of accuracy_table.py's problems (seed 0) and, for
every poke the arm executes, plays its final motion twice more in the
episode's twin: once from the observed pose the rehearsals used, once from
the object's true pose. Both are compared with the real rest pose. The
episode itself is unchanged (the twin is a separate scene; its extra runs
come after the rehearsals). Writes <out>/twin_vs_real.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np


def _miss(a, b) -> tuple[float, float]:
  d = np.asarray(a, float) - np.asarray(b, float)
  return float(np.hypot(d[0], d[1])), float(abs((d[2] + np.pi) % (2 * np.pi) - np.pi))


def main():
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--object", default="box1")
  parser.add_argument("--episodes", type=int, nargs="+", default=[0, 5])
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("experiments/results"))
  args = parser.parse_args()

  import sys

  sys.path.insert(0, str(pathlib.Path(__file__).parent))
  from accuracy_table import draw_reachable_problem
  from provenance import provenance

  from jaxpoke import TABLE_I
  from jaxpoke.sim import EpisodeConfig, episode, rehearsal

  obj = TABLE_I[args.object]
  config = EpisodeConfig(closed_loop=True)
  scene = {}
  # The episode's stages, wrapped to read the true pose beside each rehearsal.
  make_twin = episode.twin_of

  def twin_of(sim):  # the episode's real scene, to read the true pose
    scene["sim"] = sim
    return make_twin(sim)

  rehearse_poke = episode.rehearse_and_correct
  extra = []

  def rehearse_and_check(twin, obj, p, j, pose_ref, *rest):
    executed = rehearse_poke(twin, obj, p, j, pose_ref, *rest)
    true = scene["sim"].object_pose().copy()
    from_observed, _ = rehearsal.rehearse(twin, executed.motion, pose_ref)
    from_true, _ = rehearsal.rehearse(twin, executed.motion, true)
    extra.append((np.asarray(pose_ref, float), true, from_observed, from_true))
    return executed

  episode.twin_of, episode.rehearse_and_correct = twin_of, rehearse_and_check
  rows = []
  try:
    for e in args.episodes:
      rng = np.random.default_rng([args.seed, e])
      start, goal, _ = draw_reachable_problem(rng, obj, config)
      extra.clear()
      result = episode.run_episode(obj, start, goal, config, seed=args.seed + e)
      for record, (observed, true, from_observed, from_true) in zip(result.pokes, extra):
        real = np.asarray(record.true_pose, float)
        rows.append(dict(
          episode=e,
          travel_m=float(np.hypot(*(real[:2] - true[:2]))),
          observed_minus_true=_miss(observed, true),
          twin_from_observed_minus_real=_miss(from_observed, real),
          twin_from_true_minus_real=_miss(from_true, real),
        ))
        r = rows[-1]
        print(f"episode {e}: travel {r['travel_m'] * 1e3:5.1f} mm, camera "
              f"{r['observed_minus_true'][0] * 1e3:.2f} mm {r['observed_minus_true'][1]:.4f} rad; "
              f"twin from observed {r['twin_from_observed_minus_real'][0] * 1e3:.2f} mm "
              f"{r['twin_from_observed_minus_real'][1]:.4f} rad, from true "
              f"{r['twin_from_true_minus_real'][0] * 1e3:.2f} mm "
              f"{r['twin_from_true_minus_real'][1]:.4f} rad", flush=True)
  finally:
    episode.twin_of, episode.rehearse_and_correct = make_twin, rehearse_poke
  if not rows:
    raise SystemExit("no poke was executed: nothing to compare")
  summary = {
    name: dict(max_m=float(max(r[name][0] for r in rows)), max_rad=float(max(r[name][1] for r in rows)),
               median_m=float(np.median([r[name][0] for r in rows])),
               median_rad=float(np.median([r[name][1] for r in rows])))
    for name in ("observed_minus_true", "twin_from_observed_minus_real", "twin_from_true_minus_real")
  }
  out = dict(provenance=provenance(), object=args.object, episodes=args.episodes, seed=args.seed,
             rest_frames=EpisodeConfig().camera.rest_frames, pokes=rows, summary=summary)
  args.out.mkdir(parents=True, exist_ok=True)
  path = args.out / "twin_vs_real.json"
  path.write_text(json.dumps(out, indent=1))
  print(json.dumps(summary, indent=1))
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
