"""Ruckig segments reach their targets within the limits at 1 kHz; whole-poke checks."""

import numpy as np
import pytest

import jaxpoke.robot.clearance as arm_clearance
from jaxpoke.control.collision import ObjectGeometry, object_distances
from jaxpoke.robot import feasibility
from jaxpoke.robot.dynamics import tool_pose, translational_jacobian
from jaxpoke.robot.feasibility import (
  CLEARANCE_SLACK,
  PATH_CLEARANCE,
  STRIKE_DISTANCE,
  check_poke,
  clear_segments,
  clearance,
  nearest_rest_ik,
  plan_poke_motion,
  table_clearance,
)
from jaxpoke.robot.ik import poking_ik
from jaxpoke.robot.model import DDDQ_MAX, DDQ_MAX, DQ_MAX, LIMIT_SAFETY, Q_HOME, Q_MAX, Q_MIN
from jaxpoke.robot.trajectory import (
  CONTROL_PERIOD,
  JointState,
  plan_brake,
  plan_segment,
  planning_limits,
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


def test_a_blocked_straight_lift_backs_away_along_the_tool(monkeypatch):
  low = poking_ik(np.array([0.5, 0.0, 0.08]), np.array([1.0, 0.0, 0.0]), num_random_seeds=8)[0].q
  start = tool_pose(low)
  real = feasibility.clear_segments
  refused = []

  def clear_segments(state, q_goal, limits, label, *args, **kwargs):
    # A tool resting against an object it barely moved: going straight up
    # sweeps through it, with or without the contact slack.
    goal_xy = tool_pose(np.asarray(q_goal)).position[:2]
    if label == "lift" and np.linalg.norm(goal_xy - start.position[:2]) < 0.005:
      refused.append(kwargs.get("contact_slack", 0.0))
      raise ValueError("lift: the joint-space path passes -1 mm from the table or the object")
    return real(state, q_goal, limits, label, *args, **kwargs)

  monkeypatch.setattr(feasibility, "clear_segments", clear_segments)
  motion = plan_poke_motion(
    JointState(low), (0.5, 0.0), np.array([0.58, -0.08, 0.08]), (0.0, 1.0), 0.1, 0.3, 0.1,
    box_diagonal=0.2, transit_height=0.15,
  )
  assert refused == [0.0, feasibility.CONTACT_SLACK]  # straight up, then with the slack
  assert [s.label for s in motion.segments][:2] == ["lift", "retract"]
  axis = start.axis[:2] / np.linalg.norm(start.axis[:2])
  lifted = motion.waypoints["lift"]
  np.testing.assert_allclose(lifted[:2], start.position[:2] - feasibility.LIFT_BACK_OFF * axis,
                             atol=1e-9)
  assert lifted[2] == pytest.approx(0.15)


def test_unreachable_retract_falls_back_to_the_mirrored_candidate(monkeypatch):
  start = np.array([0.35, 0.0])
  points = transition_points((0.55, 0.1), (1.0, 0.0), start, 0.31, 0.1)
  real = feasibility.nearest_rest_ik
  refused = []

  def no_first_retract(target, u, previous_q):
    if not refused and np.allclose(target[:2], points.retract):
      refused.append(target)
      raise ValueError("no IK solution (test)")
    return real(target, u, previous_q)

  monkeypatch.setattr(feasibility, "nearest_rest_ik", no_first_retract)
  motion = plan_poke_motion(
    JointState(Q_HOME), start, np.array([0.55, 0.1, 0.1]), (1.0, 0.0), 0.3, 0.9, 0.5,
    box_diagonal=0.31, transit_height=0.15,
  )
  assert refused, "the retract waypoint was never asked for"
  np.testing.assert_allclose(motion.waypoints["retract"][:2], 2 * start - points.retract)
  assert motion.waypoints["retract"][2] == pytest.approx(0.15)


def test_a_move_that_dips_into_the_table_is_split_above_it():
  limits = planning_limits()
  # Two horizontal-tool rest poses 15 cm above the table whose headings differ by 3 rad.
  q_a = nearest_rest_ik(np.array([0.5, 0.0, 0.15]), np.array([np.cos(1.5), np.sin(1.5), 0]),
                        Q_HOME)
  q_b = nearest_rest_ik(np.array([0.35, -0.2, 0.15]),
                        np.array([np.cos(-1.5), np.sin(-1.5), 0]), q_a)
  plain = sample([plan_segment(JointState(q_a), JointState(q_b))])
  assert table_clearance(plain.q).min() < 0.0, "the joint-space move should dip (test premise)"
  segments = clear_segments(JointState(q_a), q_b, limits, "retract")
  assert len(segments) > 1
  traj = sample(segments)
  need = min(PATH_CLEARANCE, table_clearance(np.stack([q_a, q_b])).min() - CLEARANCE_SLACK)
  assert table_clearance(traj.q).min() >= need - 1e-3  # 1 kHz, against 10 ms checks
  _check_limits(traj)
  np.testing.assert_allclose(traj.q[-1], q_b, atol=1e-9)
  np.testing.assert_allclose(traj.dq[-1], 0.0, atol=_STATE_TOLERANCE)
  for a, b in zip(segments[:-1], segments[1:]):
    np.testing.assert_allclose(a.end.q, b.start.q, atol=1e-12)


def test_clearance_measures_every_geom_and_can_leave_the_tool_out():
  q = Q_HOME[None]
  tip = tool_pose(Q_HOME).position
  # A point obstacle at the tool tip: the tip sphere (15 mm) contains it.
  at_tip = lambda centres, radii: np.linalg.norm(centres - tip, axis=1) - radii
  assert clearance(q, at_tip)[0] == pytest.approx(-0.015, abs=1e-9)
  # Without the tip and rod the nearest geom is the tool mount (3 cm radius),
  # 0.14 m behind the tip along the tool axis (or the table, if nearer).
  expected = min(0.14 - 0.03, table_clearance(q)[0])
  assert clearance(q, at_tip, tool=False)[0] == pytest.approx(expected, abs=1e-9)
  assert clearance(q)[0] == pytest.approx(table_clearance(q)[0])


def test_poke_motion_keeps_the_arm_off_the_table_and_the_object():
  # A 10 cm cube whose -x side the tool pokes at (0.55, 0.1), 8 cm up, from
  # a rest low beside its -y side, as after a poke.
  box = ObjectGeometry(
    contour=np.array([[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]]),
    radius=0.0, centre=np.zeros(2), height=0.1, bound=0.0708,
  )
  pose = np.array([0.615, 0.1, 0.0])
  obstacle = lambda c, r: object_distances(box, pose, c, r)[0]
  rest = poking_ik(np.array([0.615, 0.02, 0.08]), np.array([0.0, 1.0, 0.0]),
                   num_random_seeds=8)[0].q
  motion = plan_poke_motion(
    JointState(rest), (0.615, 0.02), np.array([0.55, 0.1, 0.08]), (1.0, 0.0),
    0.2, 0.5, 0.3, box_diagonal=0.2, transit_height=0.15, obstacle=obstacle,
  )
  traj = motion.trajectory
  before = traj.t <= motion.impact_time - 0.02
  gaps = clearance(traj.q[before], obstacle, tool=False)
  ends = clearance(np.stack([traj.q[0], motion.solution.q]), obstacle, tool=False)
  assert gaps.min() >= min(PATH_CLEARANCE, ends.min() - CLEARANCE_SLACK) - 1e-3
  table_ends = clearance(traj.q[[0, -1]]).min()
  assert clearance(traj.q).min() >= min(PATH_CLEARANCE, table_ends - CLEARANCE_SLACK) - 1e-3



@pytest.mark.parametrize("start, goal, expected", [
    (0.05, 0.04, 0.003),  # both ends clear: PATH_CLEARANCE
    (0.005, 0.02, 0.001),  # a near end: CLEARANCE_SLACK below it
    (0.03, 0.001, 0.0),  # but never into contact where the start is clear
    (0.002, 0.02, 0.0),  # nor from a start 2 mm off (not TOUCHING)
    (0.0005, 0.02, -0.002),  # a start TOUCHING: may touch by CONTACT_SLACK
    (-0.001, 0.02, -0.003),  # a start in contact: CONTACT_SLACK below it
])
def test_required_clearance_of_a_move(monkeypatch, start, goal, expected):
  """What a move must clear, from its ends' clearances (the closed form), with
  CONTACT_SLACK as plan_poke_motion asks for it when no clear lift exists."""
  assert (arm_clearance.PATH_CLEARANCE, arm_clearance.CLEARANCE_SLACK, arm_clearance.TOUCHING,
          arm_clearance.CONTACT_SLACK) == (0.003, 0.004, 0.001, 0.002)
  monkeypatch.setattr(arm_clearance, "clearance", lambda q, obstacle, tool: np.array([start, goal]))
  need = arm_clearance.required_clearance(np.zeros(7), np.ones(7), None, True,
                                          arm_clearance.CONTACT_SLACK)
  assert need == pytest.approx(expected)
  # Without the slack (plan_poke_motion's default) no move goes into contact
  # but one that starts there.
  strict = arm_clearance.required_clearance(np.zeros(7), np.ones(7), None, True)
  assert strict == pytest.approx(max(expected, min(start, 0.0)))


@pytest.mark.parametrize("slack", [-0.001, float("nan")])
def test_clear_segments_refuses_a_bad_contact_slack(slack):
  with pytest.raises(ValueError, match="contact_slack must be a finite number >= 0"):
    clear_segments(JointState(Q_HOME), Q_HOME, planning_limits(), "lift", contact_slack=slack)


def test_an_unsynchronised_brake_stays_in_range_where_a_synchronised_one_leaves_it():
  # Joint 5 at 1 rad/s near its upper end while joint 1 is faster: stopping
  # together, joint 5 travels 0.071 rad; each on its own, 0.038 rad. check_poke
  # plans the brake the poke executes (plan_poke_motion: unsynchronised while
  # the tool decelerates through the impact).

  limits = planning_limits()
  q = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
  q[4] = limits.q_max[4] - 0.05
  dq = np.zeros(7)
  dq[4], dq[0] = 1.0, 1.9
  state = JointState(q, dq, np.zeros(7))
  with pytest.raises(ValueError, match="leaves joint 5's range"):
    plan_brake(state, limits)
  brake = plan_brake(state, limits, synchronize=False)
  times = np.linspace(0.0, brake.duration, 300)
  positions = np.array([brake.ruckig_trajectory.at_time(float(t))[0] for t in times])
  assert positions[:, 4].max() <= limits.q_max[4]
  np.testing.assert_allclose(positions[-1], brake.end.q, atol=1e-9)
  # Nearer the end, both leave the range.
  q[4] = limits.q_max[4] - 0.01
  with pytest.raises(ValueError, match="leaves joint 5's range"):
    plan_brake(JointState(q, dq, np.zeros(7)), limits, synchronize=False)


def test_a_dipping_launch_move_descends_from_above_the_launch_point(monkeypatch):
  real = feasibility.clear_segments

  def clear_segments(state, q_goal, limits, label, *args, **kwargs):
    # From the avoid waypoint, the move into the launch point swings the hand
    # through a tall object; from straight above it, it does not.
    start_z = tool_pose(np.asarray(state.q)).position[2]
    goal = tool_pose(np.asarray(q_goal)).position
    if label == "launch" and np.linalg.norm(
      tool_pose(np.asarray(state.q)).position[:2] - goal[:2]
    ) > 0.01:
      raise ValueError(f"launch: the joint-space path passes -70 mm (from z {start_z:.2f})")
    return real(state, q_goal, limits, label, *args, **kwargs)

  monkeypatch.setattr(feasibility, "clear_segments", clear_segments)
  motion = plan_poke_motion(
    JointState(Q_HOME), (0.35, 0.0), np.array([0.55, 0.1, 0.1]), (1.0, 0.0), 0.3, 0.9, 0.5,
    box_diagonal=0.31, transit_height=0.15,
  )
  labels = [s.label for s in motion.segments]
  assert labels.index("descend") < labels.index("launch") < labels.index("poke")
  above, launch = motion.waypoints["descend"], motion.waypoints["launch"]
  np.testing.assert_allclose(above[:2], launch[:2], atol=1e-9)
  assert above[2] == pytest.approx(0.15) and list(motion.waypoints)[-3:] == [
    "descend", "launch", "poke"]
  # Where the tool is at the end of the descend segment: above the launch point.
  end = np.flatnonzero(motion.trajectory.segment == labels.index("descend"))[-1]
  np.testing.assert_allclose(tool_pose(motion.trajectory.q[end]).position, above, atol=2e-3)


def test_an_unreachable_midpoint_heading_is_turned(monkeypatch):
  asked = []
  real = feasibility.nearest_rest_ik
  first_heading = []

  def ik(point, u, previous_q):
    # The midpoint's own heading is out of reach (a tool pointing at the base).
    asked.append(np.asarray(u, float).copy())
    if not first_heading:
      first_heading.append(asked[-1])
    if np.dot(u, first_heading[0]) > np.cos(np.deg2rad(10)):
      raise ValueError("unreachable (test)")
    return real(point, u, previous_q)

  a = poking_ik(np.array([0.45, -0.15, 0.2]), np.array([1.0, 0.0, 0.0]), num_random_seeds=8)[0].q
  b = poking_ik(np.array([0.45, 0.15, 0.2]), np.array([0.6, 0.8, 0.0]), num_random_seeds=8)[0].q
  calls = {"n": 0}

  def obstacle(centres, radii):
    # Blocks only the first, unsplit move (a wall the split's halves pass).
    calls["n"] += 1
    return np.full(len(radii), -0.05 if calls["n"] <= 1 else 1.0)

  monkeypatch.setattr(feasibility, "nearest_rest_ik", ik)
  segments = feasibility.clear_segments(JointState(a), b, feasibility.planning_limits(),
                                        "retract", obstacle)
  assert len(segments) >= 2 and len(asked) >= 2
  # Split at a midpoint whose tool turned away from the refused heading.
  assert np.dot(asked[-1], first_heading[0]) < np.cos(np.deg2rad(10))
