"""Jerk-limited joint trajectories for a poke with Ruckig (paper Sec. V-B, V-C).

A poke motion is a chain of Ruckig segments (intermediate waypoints are Ruckig
Pro only): current state -> retract -> avoid -> launch (each at rest) -> poke
state (q_poke, q_dot_poke, ddq = 0 or, with feasibility.plan_poke_motion's
impact_deceleration, already decelerating) -> impact -> braking to rest. Every
segment is time-optimal within LIMIT_SAFETY (0.9) of Franka's velocity,
acceleration and jerk limits; the community Ruckig does not enforce the joint
range, so the braking segment (velocity interface) and the whole sampled poke
motion (plan_poke_motion) are checked against it afterwards.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import ruckig

from jaxpoke.robot.model import (
  DDDQ_MAX,
  DDQ_MAX,
  DQ_MAX,
  LIMIT_SAFETY,
  NUM_JOINTS,
  Q_MAX,
  Q_MIN,
  validate_q,
  validate_vector,
)

CONTROL_PERIOD = 1e-3  # [s] sampling of the trajectories, Franka's 1 kHz


class JointLimits(NamedTuple):
  """Per-joint bounds (7,): q_min, q_max [rad], dq_max [rad/s], ddq_max [rad/s^2], dddq_max [rad/s^3]."""

  q_min: np.ndarray
  q_max: np.ndarray
  dq_max: np.ndarray
  ddq_max: np.ndarray
  dddq_max: np.ndarray


def planning_limits(safety: float = LIMIT_SAFETY) -> JointLimits:
  """Franka's limits with velocity, acceleration and jerk scaled by `safety` in (0, 1].

  The joint range is not shrunk (IK solutions use all of it); a tracking
  controller needs headroom on the derivatives, which is what `safety` gives.
  """
  if not 0 < safety <= 1:
    raise ValueError(f"safety factor must be in (0, 1], got {safety}")
  return JointLimits(
    Q_MIN.copy(), Q_MAX.copy(), safety * DQ_MAX, safety * DDQ_MAX, safety * DDDQ_MAX
  )


class JointState(NamedTuple):
  """q: (7,) [rad], dq: (7,) [rad/s], ddq: (7,) [rad/s^2]."""

  q: np.ndarray
  dq: np.ndarray = np.zeros(NUM_JOINTS)
  ddq: np.ndarray = np.zeros(NUM_JOINTS)


class Segment(NamedTuple):
  """One segment. label: str; duration [s]; ruckig_trajectory: a ruckig.Trajectory
  (or, for `strike_segment`, an object with the same at_time)."""

  label: str
  duration: float
  start: JointState
  end: JointState
  ruckig_trajectory: object


class SampledTrajectory(NamedTuple):
  """t: (T,) [s]; q, dq, ddq: (T, 7); segment: (T,) int index of the segment of each sample."""

  t: np.ndarray
  q: np.ndarray
  dq: np.ndarray
  ddq: np.ndarray
  segment: np.ndarray


def _check_state(state: JointState, limits: JointLimits, name: str) -> JointState:
  q = validate_q(state.q)
  dq = validate_vector(state.dq, NUM_JOINTS, f"{name}.dq", "[rad/s]")
  ddq = validate_vector(state.ddq, NUM_JOINTS, f"{name}.ddq", "[rad/s^2]")
  tol = 1e-9
  for values, bound, what in (
    (dq, limits.dq_max, "velocity"),
    (ddq, limits.ddq_max, "acceleration"),
  ):
    bad = np.flatnonzero(np.abs(values) > bound + tol)
    if bad.size:
      j = bad[0]
      raise ValueError(
        f"{name}: joint {j + 1} {what} {values[j]:.4f} exceeds the planning "
        f"limit {bound[j]:.4f} (LIMIT_SAFETY x Franka's limit)"
      )
  return JointState(q, dq, ddq)


def _input(start: JointState, limits: JointLimits) -> ruckig.InputParameter:
  inp = ruckig.InputParameter(NUM_JOINTS)
  inp.current_position = start.q
  inp.current_velocity = start.dq
  inp.current_acceleration = start.ddq
  inp.max_velocity = limits.dq_max
  inp.max_acceleration = limits.ddq_max
  inp.max_jerk = limits.dddq_max
  return inp


def plan_segment(
  start: JointState, target: JointState, limits: JointLimits | None = None, label: str = "segment"
) -> Segment:
  """Time-optimal jerk-limited segment from `start` to `target` (both may be moving).

  Raises ValueError if a state is invalid or Ruckig finds no trajectory
  within the joint range (e.g. the target velocity points out of the range
  too fast to stop).
  """
  limits = planning_limits() if limits is None else limits
  start = _check_state(start, limits, f"{label} start")
  target = _check_state(target, limits, f"{label} target")
  inp = _input(start, limits)
  inp.target_position = target.q
  inp.target_velocity = target.dq
  inp.target_acceleration = target.ddq
  inp.min_position = limits.q_min
  inp.max_position = limits.q_max
  trajectory = ruckig.Trajectory(NUM_JOINTS)
  try:
    result = ruckig.Ruckig(NUM_JOINTS).calculate(inp, trajectory)
  except (RuntimeError, ruckig.RuckigError) as error:  # invalid input
    raise ValueError(f"{label}: Ruckig rejected the input: {error}") from error
  if result not in (ruckig.Result.Working, ruckig.Result.Finished):
    raise ValueError(f"{label}: Ruckig found no trajectory ({result})")
  return Segment(label, float(trajectory.duration), start, target, trajectory)


class _ConstantAcceleration:
  """q(t) = q0 + dq0 t + ddq t^2 / 2 over [0, duration]: Ruckig's at_time interface."""

  def __init__(self, start: JointState, duration: float):
    self.start, self.duration = start, float(duration)

  def at_time(self, t: float):
    t = min(max(float(t), 0.0), self.duration)
    s = self.start
    return s.q + s.dq * t + 0.5 * s.ddq * t * t, s.dq + s.ddq * t, s.ddq.copy()


def strike_segment(
  end: JointState, duration: float, limits: JointLimits | None = None, label: str = "strike"
) -> Segment:
  """The last `duration` [s] before `end` at end's constant joint acceleration.

  Its start is end integrated backwards, so the motion into `end` needs no
  planning; chained after a Ruckig segment to its start, the tool meets an
  object a little early or late at nearly the planned speed (a time-optimal
  segment straight into `end` brakes hard just before it, and an object met
  3-6 ms early was hit at up to twice the planned speed).
  Raises ValueError if the start leaves the joint range or velocity limits.
  """
  limits = planning_limits() if limits is None else limits
  end = _check_state(end, limits, f"{label} end")
  duration = float(duration)
  if not duration > 0:
    raise ValueError(f"{label}: duration must be > 0 s, got {duration}")
  start = JointState(
    end.q - end.dq * duration + 0.5 * end.ddq * duration**2,
    end.dq - end.ddq * duration,
    end.ddq.copy(),
  )
  # Where a joint's velocity crosses zero inside [0, T], q has its extreme.
  with np.errstate(divide="ignore", invalid="ignore"):
    t_turn = np.where(end.ddq != 0, -start.dq / end.ddq, 0.0)
  t_turn = np.clip(np.nan_to_num(t_turn), 0.0, duration)
  turn = start.q + start.dq * t_turn + 0.5 * end.ddq * t_turn**2
  check_joint_range(np.stack([start.q, end.q, turn]), limits, f"{label}")
  if np.any(np.abs(start.dq) > limits.dq_max):
    raise ValueError(f"{label}: start velocity {start.dq} exceeds the velocity limits")
  return Segment(label, duration, start, end, _ConstantAcceleration(start, duration))


def check_joint_range(positions: np.ndarray, limits, what: str) -> None:
  """Raises ValueError if sampled joint positions (T, 7) [rad] leave the range.

  Ruckig (community) does not enforce min/max_position, so sampled motions
  are checked here.
  """
  low, high = positions.min(axis=0), positions.max(axis=0)
  bad = np.flatnonzero((low < limits.q_min) | (high > limits.q_max))
  if bad.size:
    j = bad[0]
    raise ValueError(
      f"{what} leaves joint {j + 1}'s range "
      f"([{low[j]:.3f}, {high[j]:.3f}] vs [{limits.q_min[j]:.3f}, {limits.q_max[j]:.3f}])"
    )


def plan_brake(
  start: JointState,
  limits: JointLimits | None = None,
  label: str = "brake",
  synchronize: bool = True,
) -> Segment:
  """Time-optimal jerk-limited stop from a moving state (velocity interface, to dq = ddq = 0).

  synchronize: all joints stop together (Ruckig's time synchronisation);
  False lets each joint stop as fast as it can, so joints that would be
  slowed down to wait for the slowest keep braking (the tool then leaves a
  poked object faster, at the price of a curved stopping path).

  Raises ValueError if the stop leaves the joint range. The start velocity
  may exceed the planning velocity limit slightly (post-impact states do
  not), but not Franka's limit.
  """
  limits = planning_limits() if limits is None else limits
  q = validate_q(start.q)
  dq = validate_vector(start.dq, NUM_JOINTS, f"{label} start.dq", "[rad/s]")
  ddq = validate_vector(start.ddq, NUM_JOINTS, f"{label} start.ddq", "[rad/s^2]")
  if np.any(np.abs(dq) > DQ_MAX):
    raise ValueError(f"{label}: start velocity {dq} exceeds Franka's joint velocity limits")
  inp = _input(JointState(q, dq, ddq), limits)
  inp.control_interface = ruckig.ControlInterface.Velocity
  inp.target_velocity = np.zeros(NUM_JOINTS)
  inp.target_acceleration = np.zeros(NUM_JOINTS)
  inp.max_velocity = np.maximum(limits.dq_max, np.abs(dq))
  if not synchronize:
    inp.synchronization = ruckig.Synchronization.No
  trajectory = ruckig.Trajectory(NUM_JOINTS)
  try:
    result = ruckig.Ruckig(NUM_JOINTS).calculate(inp, trajectory)
  except (RuntimeError, ruckig.RuckigError) as error:
    raise ValueError(f"{label}: Ruckig rejected the input: {error}") from error
  if result not in (ruckig.Result.Working, ruckig.Result.Finished):
    raise ValueError(f"{label}: Ruckig found no braking trajectory ({result})")
  # position_extrema is not reliable with the velocity interface (ruckig 0.19
  # reports 0 as a bound), so check the positions sampled at 1 kHz.
  times = np.append(np.arange(0.0, trajectory.duration, CONTROL_PERIOD), trajectory.duration)
  positions = np.array([trajectory.at_time(float(t))[0] for t in times])
  check_joint_range(positions, limits, f"{label}: braking")
  end_q, _, _ = trajectory.at_time(trajectory.duration)
  return Segment(
    label,
    float(trajectory.duration),
    JointState(q, dq, ddq),
    JointState(np.array(end_q)),
    trajectory,
  )


def sample(segments: list[Segment], dt: float = CONTROL_PERIOD) -> SampledTrajectory:
  """Samples chained segments on one grid t = 0, dt, 2 dt, ... (1 kHz default)
  plus the last segment's end.

  One grid for the whole motion, not one per segment: a controller that
  plays one sample per tick then keeps sample k at time k dt (per-segment
  grids added up to a tick per segment, and the impact came 3-6 ticks later
  than impact_time / dt)."""
  durations = np.array([seg.duration for seg in segments], float)
  ends = np.cumsum(durations)
  starts = ends - durations
  total = float(ends[-1])
  t = np.arange(0.0, total, dt)
  if t.size == 0 or total - t[-1] > 1e-12:
    t = np.append(t, total)
  ids = np.minimum(np.searchsorted(ends, t, side="right"), len(segments) - 1)
  qs, dqs, ddqs = [], [], []
  for time, k in zip(t, ids):
    q, dq, ddq = segments[k].ruckig_trajectory.at_time(float(min(time - starts[k],
                                                                 durations[k])))
    qs.append(q), dqs.append(dq), ddqs.append(ddq)
  return SampledTrajectory(t, np.array(qs), np.array(dqs), np.array(ddqs), ids)


class TransitionPoints(NamedTuple):
  """Sec. V-C waypoints on the table, (2,) [m] each: retract, avoid, launch."""

  retract: np.ndarray
  avoid: np.ndarray
  launch: np.ndarray


def transition_points(
  poke_point, direction, start_point, box_diagonal: float, launch_distance: float
) -> TransitionPoints:
  """The transition motion policy of Sec. V-C in 2-D.

  poke_point p_k (2,) [m], direction u (2,) impulse direction, start_point (2,)
  [m] (previous poke point or rest position), box_diagonal [m], launch_distance [m].
  - launch = p_k - launch_distance * u (behind the poke point).
  - avoid: equidistant from launch and start, on their perpendicular bisector at
    half the box diagonal from their midpoint; of the two candidates the paper
    keeps "the one closest to p_launch", which is ambiguous (both are equally
    far), so we keep the one farther from the poke point (the box side).
  - retract = start + box_diagonal * n, n normal to u, on the side of avoid.
  """
  p = np.asarray(poke_point, float)[:2]
  u = np.asarray(direction, float)[:2]
  u = u / np.linalg.norm(u)
  start = np.asarray(start_point, float)[:2]
  launch = p - launch_distance * u
  middle = 0.5 * (launch + start)
  chord = launch - start
  if np.linalg.norm(chord) < 1e-9:
    chord = u
  normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
  candidates = [middle + 0.5 * box_diagonal * normal, middle - 0.5 * box_diagonal * normal]
  avoid = max(candidates, key=lambda c: np.linalg.norm(c - p))
  side = np.array([-u[1], u[0]])
  if side @ (avoid - start) < 0:
    side = -side
  return TransitionPoints(start + box_diagonal * side, avoid, launch)


def launch_distance_for(
  speed: float, acceleration: float = 4.0, minimum: float = 0.05, maximum: float = 0.30
) -> float:
  """Launch distance [m] behind the poke point to reach `speed` [m/s].

  speed^2 / (2 a) at a nominal tool acceleration a [m/s^2] (well inside
  Franka's 13 m/s^2 so the joint-space segment has room), clipped.
  """
  return float(np.clip(minimum + speed**2 / (2 * acceleration), minimum, maximum))
