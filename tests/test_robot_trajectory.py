"""Ruckig segments reach their targets within the limits at 1 kHz; whole-poke checks."""

import numpy as np
import pytest

from jaxpoke.robot.dynamics import translational_jacobian
from jaxpoke.robot.feasibility import check_poke, plan_poke_motion
from jaxpoke.robot.model import DDDQ_MAX, DDQ_MAX, DQ_MAX, LIMIT_SAFETY, Q_HOME, Q_MAX, Q_MIN
from jaxpoke.robot.trajectory import (
  CONTROL_PERIOD,
  JointState,
  plan_brake,
  plan_segment,
  sample,
  transition_points,
)

_STATE_TOLERANCE = 1e-8  # end state vs target [rad, rad/s]
_LIMIT_SLACK = 1e-6  # relative slack on sampled limits
# Jerk from differences of accelerations sampled at 1 kHz: a jerk limit is a
# bound on the slope, so a finite difference respects it up to round-off.
_JERK_SLACK = 1e-3


def _check_limits(traj, safety=LIMIT_SAFETY):
  assert np.all(traj.q >= Q_MIN - 1e-9) and np.all(traj.q <= Q_MAX + 1e-9)
  assert np.all(np.abs(traj.dq) <= safety * DQ_MAX * (1 + _LIMIT_SLACK))
  assert np.all(np.abs(traj.ddq) <= safety * DDQ_MAX * (1 + _LIMIT_SLACK))
  dt = np.diff(traj.t)[:, None]
  ok = dt[:, 0] > 1e-9
  jerk = np.diff(traj.ddq, axis=0)[ok] / dt[ok]
  assert np.all(np.abs(jerk) <= safety * DDDQ_MAX * (1 + _JERK_SLACK))


def test_segment_from_moving_state_reaches_moving_target():
  rng = np.random.default_rng(0)
  start = JointState(Q_HOME, rng.uniform(-0.5, 0.5, 7), rng.uniform(-2, 2, 7))
  target_q = Q_HOME + rng.uniform(-0.4, 0.4, 7)
  target = JointState(target_q, rng.uniform(-0.8, 0.8, 7))
  seg = plan_segment(start, target)
  traj = sample([seg])
  assert np.allclose(np.diff(traj.t[:-1]), CONTROL_PERIOD)
  np.testing.assert_allclose(traj.q[-1], target.q, atol=_STATE_TOLERANCE)
  np.testing.assert_allclose(traj.dq[-1], target.dq, atol=_STATE_TOLERANCE)
  np.testing.assert_allclose(traj.ddq[-1], 0.0, atol=_STATE_TOLERANCE)
  np.testing.assert_allclose(traj.q[0], start.q, atol=_STATE_TOLERANCE)
  _check_limits(traj)


def test_brake_stops_within_limits():
  seg = plan_brake(JointState(Q_HOME, 0.5 * DQ_MAX * np.array([1, -1, 1, -1, 1, -1, 1])))
  traj = sample([seg])
  np.testing.assert_allclose(traj.dq[-1], 0.0, atol=_STATE_TOLERANCE)
  _check_limits(traj)


def test_bad_states_raise():
  with pytest.raises(ValueError, match="velocity"):
    plan_segment(JointState(Q_HOME, DQ_MAX), JointState(Q_HOME))
  with pytest.raises(ValueError, match="outside"):
    plan_segment(JointState(Q_HOME), JointState(Q_MAX + 0.1))


def test_check_poke_feasible_and_reasons():
  current = JointState(Q_HOME)
  ok = check_poke(np.array([0.5, 0.1, 0.1]), np.array([1.0, 0.0]), 0.3, 0.9, 0.5, current)
  assert ok.feasible, ok.reason
  assert ok.approach.end.dq == pytest.approx(ok.solution.joint_velocity)
  # The impact slows the arm down: |J q_dot+| < |J q_dot-| along u.
  jac = translational_jacobian(ok.solution.q)
  u = np.array([1.0, 0.0, 0.0])
  before, after = u @ jac @ ok.solution.joint_velocity, u @ jac @ ok.post_impact_velocity
  assert before == pytest.approx(ok.solution.speed)
  assert 0 <= after < before
  too_hard = check_poke(np.array([0.5, 0.1, 0.1]), np.array([1.0, 0.0]), 8.0, 0.9, 0.5, current)
  assert not too_hard.feasible and "impulse infeasible" in too_hard.reason
  far = check_poke(np.array([1.6, 0.0, 0.1]), np.array([1.0, 0.0]), 0.3, 0.9, 0.5, current)
  assert not far.feasible and "unreachable" in far.reason
  heavy = check_poke(
    np.array([0.5, 0.1, 0.1]), np.array([1.0, 0.0]), 0.3, 400.0, 0.5, current, static_friction=0.3
  )
  assert not heavy.feasible and "m_max" in heavy.reason


def test_full_poke_motion_is_continuous_and_within_limits():
  motion = plan_poke_motion(
    JointState(Q_HOME),
    (0.35, 0.0),
    np.array([0.55, 0.1, 0.1]),
    (1.0, 0.0),
    0.3,
    0.9,
    0.5,
    box_diagonal=0.31,
  )
  labels = [s.label for s in motion.segments]
  assert labels == ["retract", "avoid", "launch", "poke", "strike", "brake"]
  traj = motion.trajectory
  _check_limits(traj, safety=1.0)  # the brake may start at the post-impact speed
  # Poke state at impact time: the planned q and q_dot.
  k = np.argmin(np.abs(traj.t - motion.impact_time))
  np.testing.assert_allclose(traj.q[k], motion.solution.q, atol=2e-3)
  # Segments join with continuous position and velocity.
  for a, b in zip(motion.segments[:-1], motion.segments[1:]):
    np.testing.assert_allclose(a.end.q, b.start.q, atol=1e-12)
  np.testing.assert_allclose(traj.dq[-1], 0.0, atol=_STATE_TOLERANCE)


def test_strike_meets_the_object_at_the_planned_speed_a_little_early_or_late():
  from jaxpoke.robot.dynamics import tool_pose, translational_jacobian
  from jaxpoke.robot.feasibility import STRIKE_DISTANCE

  speed = 0.3
  motion = plan_poke_motion(
    JointState(Q_HOME),
    (0.35, 0.0),
    np.array([0.55, 0.1, 0.1]),
    (1.0, 0.0),
    speed * (1 + 0.5) * 0.9 / (1 + 0.9 / 3.0),  # about 0.3 m/s at lambda ~ 3 kg
    0.9,
    0.5,
    box_diagonal=0.31,
  )
  strike = motion.segments[-2]
  assert strike.label == "strike"
  # The Ruckig segment ends exactly where the strike starts, velocity included.
  np.testing.assert_allclose(motion.segments[-3].end.dq, strike.start.dq, atol=1e-12)
  q_end, dq_end, _ = strike.ruckig_trajectory.at_time(strike.duration)
  np.testing.assert_allclose(q_end, motion.solution.q, atol=1e-12)
  np.testing.assert_allclose(dq_end, motion.solution.joint_velocity, atol=1e-12)
  # The tip covers about STRIKE_DISTANCE along u in it, nearly straight.
  start_tip = tool_pose(strike.start.q).position
  end_tip = tool_pose(q_end).position
  assert np.linalg.norm(end_tip - start_tip) == pytest.approx(STRIKE_DISTANCE, rel=0.2)
  # Met 5 ms early or at the planned time, the tool moves at the planned speed
  # within 5% (a time-optimal segment into the poke state brakes hard there).
  planned = motion.solution.speed
  for early in (0.005, 0.0):
    q, dq, _ = strike.ruckig_trajectory.at_time(strike.duration - early)
    v = translational_jacobian(q) @ dq
    assert v[0] == pytest.approx(planned, rel=0.05)


def test_transition_points_geometry():
  pts = transition_points((0.5, 0.0), (1.0, 0.0), (0.3, 0.2), box_diagonal=0.3, launch_distance=0.1)
  np.testing.assert_allclose(pts.launch, [0.4, 0.0])
  assert np.linalg.norm(pts.avoid - pts.launch) == pytest.approx(
    np.linalg.norm(pts.avoid - [0.3, 0.2])
  )
  assert np.linalg.norm(pts.retract - [0.3, 0.2]) == pytest.approx(0.3)


def test_low_tool_lifts_straight_up_before_the_transit():
  from jaxpoke.robot.dynamics import tool_pose
  from jaxpoke.robot.ik import poking_ik

  low = poking_ik(np.array([0.5, 0.0, 0.08]), np.array([1.0, 0.0, 0.0]), num_random_seeds=8)[0].q
  motion = plan_poke_motion(
    JointState(low),
    (0.5, 0.0),
    np.array([0.58, -0.08, 0.08]),
    (0.0, 1.0),
    0.1,
    0.3,
    0.1,
    box_diagonal=0.2,
    transit_height=0.15,
  )
  labels = [s.label for s in motion.segments]
  assert labels[:2] == ["lift", "retract"]
  lift = motion.trajectory.segment == 0
  tips = np.array([tool_pose(q).position for q in motion.trajectory.q[lift][::20]])
  assert tips[-1, 2] == pytest.approx(0.15, abs=2e-3)
  # Joint-space, so not exactly vertical, but it does not sweep sideways.
  assert np.max(np.linalg.norm(tips[:, :2] - tips[0, :2], axis=1)) < 0.03


def test_unreachable_retract_falls_back_to_the_mirrored_candidate(monkeypatch):
  import jaxpoke.robot.feasibility as feasibility

  start = np.array([0.35, 0.0])
  points = transition_points((0.55, 0.1), (1.0, 0.0), start, 0.31, 0.1)
  real = feasibility._nearest_rest_ik
  refused = []

  def no_first_retract(target, u, previous_q):
    if not refused and np.allclose(target[:2], points.retract):
      refused.append(target)
      raise ValueError("no IK solution (test)")
    return real(target, u, previous_q)

  monkeypatch.setattr(feasibility, "_nearest_rest_ik", no_first_retract)
  motion = plan_poke_motion(
    JointState(Q_HOME), start, np.array([0.55, 0.1, 0.1]), (1.0, 0.0), 0.3, 0.9, 0.5,
    box_diagonal=0.31, transit_height=0.15,
  )
  assert refused, "the retract waypoint was never asked for"
  np.testing.assert_allclose(motion.waypoints["retract"][:2], 2 * start - points.retract)
  assert motion.waypoints["retract"][2] == pytest.approx(0.15)
