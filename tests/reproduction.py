"""A fixed set of closed-loop episodes and a digest of everything they decide.

The digest holds what the controller did and what MuJoCo made of it: final
poses and errors, every poke's record (planned, rehearsed, measured, observed
and true values), the poke log's arrays, the limit counters and the notes.
Wall-clock times are left out. Floats are kept as Python writes them (repr
round-trips exactly); long arrays as SHA-256 of their float64 bytes.

    python tests/reproduction.py --write tests/data/episode_reference.json

writes the reference that tests/test_episode_reproduction.py compares
against; regenerate it only for a change that is meant to change behaviour.
"""

import argparse
import hashlib
import json
import sys

import numpy as np

# (object, start, goal, closed_loop, seed): two closed-loop problems per Table I
# object from experiments/accuracy_table.py's draws (seed 0, episodes whose
# pokes were fewest and quickest there), one open-loop episode, and the demo's.
PROBLEMS = (
  ("box1", (0.4695, 0.0494, -0.2168), (0.6317, -0.0181, 0.2296), True, 10),
  ("box1", (0.4581, -0.0695, 0.0608), (0.6101, -0.1324, -0.2161), True, 2),
  ("box2", (0.5155, -0.0139, 0.2892), (0.6742, 0.0270, 0.1692), True, 3),
  ("box2", (0.5383, -0.1043, -0.0536), (0.6756, 0.0338, -0.5023), True, 4),
  ("box3", (0.5054, -0.0791, -0.2850), (0.5809, 0.1012, -0.3088), True, 11),
  ("box3", (0.5174, 0.0259, -0.2413), (0.6670, 0.0524, -0.3504), True, 19),
  ("box4", (0.5296, -0.1039, -0.2688), (0.6074, 0.0473, -0.4846), True, 0),
  ("box4", (0.4970, -0.1173, 0.2941), (0.6579, -0.1356, 0.2114), True, 16),
  ("cylinder", (0.5077, -0.1275, -0.0446), (0.6786, -0.0442, -0.2033), True, 13),
  ("cylinder", (0.4999, -0.1089, 0.0703), (0.6595, -0.0210, -0.6941), True, 10),
  ("prism", (0.5383, -0.1310, 0.1391), (0.6844, -0.0777, 0.0463), True, 5),
  ("prism", (0.5370, -0.1378, 0.2644), (0.6813, -0.0648, 0.0862), True, 2),
  ("box1", (0.4581, -0.0695, 0.0608), (0.6101, -0.1324, -0.2161), False, 2),
  ("box1", (0.45, -0.1, 0.0), (0.6, 0.1, 0.8), True, 0),  # the demo's
)

# Notes that depend on what the process compiled before, not on the episode.
_PROCESS_NOTES = ("replanning recompiled the planner",)


def problem_id(problem) -> str:
  name, _, _, closed, seed = problem
  return f"{name}-{'closed' if closed else 'open'}-seed{seed}"


def _floats(value):
  array = np.asarray(value, dtype=np.float64).ravel()
  return [repr(float(v)) for v in array]


def _hash(value) -> str:
  if value is None:
    return "none"
  array = np.ascontiguousarray(np.asarray(value, dtype=np.float64))
  return f"{array.shape}:{hashlib.sha256(array.tobytes()).hexdigest()[:32]}"


_RECORD_FLOATS = (
  "planned_point", "planned_impulse", "reconstructed_impulse", "momentum_change",
  "table_impulse", "predicted_pose", "observed_pose", "true_pose", "pose_before", "error",
  "tool_speed", "measured_tool_speed", "directional_mass", "restitution_used",
  "restitution_estimate", "impact_error", "impulse_scale", "t_start", "t_impact", "t_rest",
  "contact_duration", "contact_loss", "slide_gain", "contact_delay", "rehearsal_gain",
  "rehearsed_travel", "rehearsal_miss",
)


def digest(result) -> dict:
  """What an episode decided and measured, exactly (no wall-clock times)."""
  pokes = []
  for record in result.pokes:
    row = {name: _floats(getattr(record, name)) for name in _RECORD_FLOATS}
    row["index"] = int(record.index)
    row["contact"] = bool(record.contact)
    row["contact_segment"] = record.contact_segment
    row["force_trace"] = _hash(record.force_trace)
    row["pose_track"] = _hash(record.pose_track)
    pokes.append(row)
  log = result.log
  log_digest = None
  if log is not None:
    log_digest = {
      name: _hash(getattr(log, name))
      for name in ("pose_before", "contact_point", "impulse", "tool_velocity",
                   "directional_mass", "pose_after", "timestamp")
    }
    for name in ("force_trace", "pose_track"):
      trace = getattr(log, name)
      log_digest[name] = None if trace is None else [_hash(trace.samples), _hash(trace.lengths)]
    log_digest["object_id"] = [str(v) for v in log.object_id]
  violations = result.violations
  return dict(
    initial_observed=_floats(result.initial_observed),
    final_pose=_floats(result.final_pose),
    final_error=_floats(result.final_error),
    success=bool(result.success),
    sim_time=repr(float(result.sim_time)),
    qp_ticks=int(len(result.qp_timings)),
    violations={k: int(getattr(violations, k)) for k in
                ("position", "velocity", "torque", "relaxed", "robot_table", "arm_object")},
    plans=len(result.plans),
    plan_poses=[_hash(p.poses) for p in result.plans],
    plan_impulses=[_hash(p.impulses) for p in result.plans],
    pokes=pokes,
    log=log_digest,
    identification=json.loads(json.dumps(result.identification, default=repr)),
    notes=[n for n in result.notes if not n.startswith(_PROCESS_NOTES)],
  )


def run(problem) -> dict:
  from jaxpoke import TABLE_I
  from jaxpoke.sim.episode import EpisodeConfig, run_episode

  name, start, goal, closed, seed = problem
  result = run_episode(
    TABLE_I[name], np.array(start), np.array(goal), EpisodeConfig(closed_loop=closed), seed=seed,
    object_id=name,
  )
  return digest(result)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--write", required=True, help="reference JSON to write")
  parser.add_argument("--only", type=int, nargs="*", help="indices into PROBLEMS")
  args = parser.parse_args()
  chosen = range(len(PROBLEMS)) if args.only is None else args.only
  reference = {}
  for i in chosen:
    problem = PROBLEMS[i]
    reference[problem_id(problem)] = run(problem)
    print(f"{problem_id(problem)}: {len(reference[problem_id(problem)]['pokes'])} pokes",
          file=sys.stderr, flush=True)
  with open(args.write, "w") as f:
    json.dump(reference, f, indent=1, sort_keys=True)
    f.write("\n")


if __name__ == "__main__":
  main()
