"""Fig. 6: the tool's coefficient of restitution against pre-impact speed in MuJoCo (eq. 33).

    python experiments/fig6_restitution.py --out experiments/results

For each Table I box and speed, the Panda (QP tracker, Ruckig poke motion
along +x at the box's centre of the -x face) hits the box once; e_r follows
eq. (33) from the box's speed just after contact ends (tactile impulse / m,
the momentum the tool gave) and the tool speed before it (encoders, J q_dot).
"""

import argparse
import json
import os

import numpy as np
from provenance import provenance


def one_poke(obj, speed, seed):
  from jaxpoke.control import Reference, tracking_planning_limits
  from jaxpoke.robot import JointState, Q_HOME, impulse_from_speed, plan_poke_motion, tool_pose
  from jaxpoke.robot.dynamics import translational_jacobian
  from jaxpoke.sim.config import EpisodeConfig
  from jaxpoke.sim.episode_sim import TOOL_EXEMPT, EpisodeSim
  from jaxpoke.sim.poke_motion import default_poke_height
  from jaxpoke.sim.scene import DT
  from jaxpoke.robot.model import TOOL_TIP_RADIUS

  pose = np.array([0.55, 0.0, 0.0])
  sim = EpisodeSim(obj, pose, EpisodeConfig(), np.random.default_rng(seed))
  length = float(np.asarray(obj.size)[0])
  target = np.array([pose[0] - length / 2 - TOOL_TIP_RADIUS, 0.0, default_poke_height(obj)])
  u = np.array([1.0, 0.0, 0.0])
  from jaxpoke.robot import directional_mass

  # impulse for this speed at a nominal lambda; the motion then sets V^- from the IK's lambda
  lam0 = 2.0
  impulse = impulse_from_speed(speed, float(obj.mass), lam0, 0.0)
  motion = plan_poke_motion(
    JointState(Q_HOME),
    tool_pose(Q_HOME).position[:2],
    target,
    u,
    impulse,
    float(obj.mass),
    0.0,
    0.31,
    limits=tracking_planning_limits(),
  )
  traj = motion.trajectory
  labels = [s.label for s in motion.segments]
  last_q = None
  before = None
  for k in range(len(traj.t)):
    q, dq = sim.robot_state()
    if not sim.contact_times:
      before = (q, dq)
    exempt = TOOL_EXEMPT if labels[traj.segment[k]] in ("poke", "brake") else frozenset()
    sim.tick(Reference(traj.q[k], traj.dq[k], traj.ddq[k]), exempt)
  if not sim.contact_times:
    return None
  t0, t1 = sim.contact_times[0], sim.contact_times[-1]
  iota = sim.tactile.impulse(t0 - 2 * DT, t1 + DT)[:2]
  q, dq = before
  tool_speed = float((translational_jacobian(q) @ dq)[:2] @ u[:2])
  lam = directional_mass(q, u)
  object_speed = float(iota @ u[:2]) / float(obj.mass)
  e_r = (float(obj.mass) + lam) / lam * object_speed / tool_speed - 1
  return dict(
    speed=tool_speed,
    planned_speed=float(motion.solution.speed),
    e_r=float(e_r),
    directional_mass=float(lam),
    impulse=float(iota @ u[:2]),
    contact_time=float(t1 - t0 + DT),
  )


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default="experiments/results")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--speeds", type=float, nargs="+", default=[0.2, 0.4, 0.6, 0.8, 1.0])
  parser.add_argument("--objects", nargs="+", default=["box1", "box2", "box3", "box4"])
  args = parser.parse_args()
  from jaxpoke import TABLE_I

  results = {}
  for name in args.objects:
    rows = []
    for v in args.speeds:
      try:
        row = one_poke(TABLE_I[name], v, args.seed)
      except ValueError as error:
        row = dict(speed=v, error=str(error)[:200])
      rows.append(row)
      if row and "e_r" in row:
        print(
          f"{name} V- {row['speed']:.3f} m/s  e_r {row['e_r']:.3f}  "
          f"lambda {row['directional_mass']:.2f} kg  contact {row['contact_time'] * 1e3:.0f} ms"
        )
      else:
        print(f"{name} V- {v}: {row}")
    results[name] = rows
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "fig6_restitution.json"), "w") as f:
    json.dump(dict(provenance=provenance(), **results), f, indent=2)
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(figsize=(6, 4))
  for name, rows in results.items():
    pts = [(r["speed"], r["e_r"]) for r in rows if r and "e_r" in r]
    if pts:
      ax.plot(*zip(*pts), "o-", label=name)
  ax.set_xlabel("pre-impact tool speed $V^-$ [m/s]")
  ax.set_ylabel("$e_r$ (eq. 33)")
  ax.set_title("MuJoCo tool-box restitution")
  ax.legend()
  fig.tight_layout()
  fig.savefig(os.path.join(args.out, "fig6_restitution.png"), dpi=120)


if __name__ == "__main__":
  main()
