"""The QP tracker follows a Ruckig poke trajectory in MuJoCo (free space)."""

import numpy as np

from jaxpoke import TABLE_I
from jaxpoke.control import Reference, tracking_planning_limits
from jaxpoke.robot import JointState, Q_HOME, plan_poke_motion, tool_pose
from jaxpoke.sim.config import EpisodeConfig
from jaxpoke.sim.episode_sim import EpisodeSim

# Tool-tip position error at the planned impact time [m] (the brief's target).
_IMPACT_TOLERANCE = 1e-3


def test_tracks_poke_trajectory_to_impact():
  obj = TABLE_I["box1"]
  # The object far to the side: free-space tracking of a poke along +x.
  sim = EpisodeSim(obj, (0.55, 0.45, 0.0), EpisodeConfig(), np.random.default_rng(0))
  target = np.array([0.42, 0.0, 0.09])
  motion = plan_poke_motion(
    JointState(Q_HOME),
    tool_pose(Q_HOME).position[:2],
    target,
    np.array([1.0, 0.0, 0.0]),
    0.1,
    0.21,
    0.11,
    0.31,
    limits=tracking_planning_limits(),
  )
  traj = motion.trajectory
  k_impact = int(round(motion.impact_time / 1e-3))
  error = None
  for k in range(k_impact):
    sim.tick(Reference(traj.q[k], traj.dq[k], traj.ddq[k]))
  error = np.linalg.norm(sim.data.site("tool_tip").xpos - motion.waypoints["poke"])
  assert error <= _IMPACT_TOLERANCE, error
  assert sim.violations.position == 0 and sim.violations.torque == 0
  assert sim.violations.robot_table == 0


def test_poke_reference_leaves_the_sliding_object():
  """With impact_deceleration the reference tool speed along u stays below the
  object's after impact (eq. 15's post-impact speed, then mu_d g friction), so
  the tool does not catch the object up and push it."""
  from jaxpoke.robot.dynamics import translational_jacobian

  obj = TABLE_I["box1"]
  mass, e_r, mu_g = float(obj.mass), 0.11, float(obj.mu_d) * 9.81
  target = np.array([0.5, 0.0, 0.09])
  for a in (2.5 * mu_g,):
    motion = plan_poke_motion(
      JointState(Q_HOME),
      tool_pose(Q_HOME).position[:2],
      target,
      np.array([1.0, 0.0, 0.0]),
      0.15,
      mass,
      e_r,
      0.31,
      limits=tracking_planning_limits(),
      impact_deceleration=a,
    )
    brake = motion.segments[-1]
    lam, speed = float(motion.solution.directional_mass), float(motion.solution.speed)
    v_object = speed * (1 + e_r) * lam / (mass + lam)  # eq. (9)-(15), object after impact
    t = np.arange(0.0, brake.duration, 1e-3)
    tool = np.array(
      [
        (translational_jacobian(q) @ dq)[0]
        for q, dq, _ in (brake.ruckig_trajectory.at_time(float(s)) for s in t)
      ]
    )
    obj_speed = np.maximum(v_object - mu_g * t, 0.0)
    gap = np.cumsum(obj_speed - tool) * 1e-3  # [m] object ahead of the tool
    assert np.all(gap[1:][tool[1:] > 0.0] > 0.0), gap.min()
    if a > 0:
      # The poke state already decelerates the tool (finite differences of J dq;
      # joint acceleration limits cap it near mu g in this configuration).
      seg = motion.segments[-2]
      q1, dq1, _ = seg.ruckig_trajectory.at_time(seg.duration - 1e-4)
      q2, dq2, _ = seg.ruckig_trajectory.at_time(seg.duration)
      accel = (translational_jacobian(q2) @ dq2 - translational_jacobian(q1) @ dq1) / 1e-4
      assert accel[0] < -0.5 * mu_g, accel
