"""Whole-poke feasibility and planning: IK + directional mass + q_dot limits + Ruckig.

`check_poke` answers "can the robot deliver this impulse here, starting from its
current (possibly moving) state?" with a reason when not; `plan_poke_motion`
builds the full Sec. V-C chain (retract, avoid, launch, poke, brake) sampled at 1 kHz.

The clearance a move keeps from the table and the object is in
`jaxpoke.robot.clearance`; the run-up into the impact in `jaxpoke.robot.run_up`.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import numpy as np

from jaxpoke.robot import dynamics
from jaxpoke.robot.clearance import (CLEARANCE_SLACK, CONTACT_SLACK, PATH_CLEARANCE,
                                     TABLE_CLEARANCE, TOUCHING, check_clearance, clearance,
                                     required_clearance, segment_clearance, table_clearance)
from jaxpoke.robot.ik import IKSolution, horizontal_direction, poking_ik
from jaxpoke.robot.kinematics import tool_kinematics
from jaxpoke.robot.limits import max_pokable_mass
from jaxpoke.robot.model import LIMIT_SAFETY, validate_vector
from jaxpoke.robot.run_up import STRIKE_DISTANCE, decelerating_acceleration, poke_segments
from jaxpoke.robot.trajectory import (
  JointLimits,
  JointState,
  SampledTrajectory,
  Segment,
  check_joint_range,
  launch_distance_for,
  plan_brake,
  plan_segment,
  planning_limits,
  sample,
  transition_points,
)
from jaxpoke.robot.workspace_map import cached_radial_solutions

__all__ = [
  "CLEARANCE_SLACK", "CONTACT_SLACK", "LAUNCH_FACTORS", "LIFT_BACK_OFF", "LIFT_MIN",
  "MIDPOINT_PULLS", "PATH_CLEARANCE", "SPLIT_DEPTH", "STRIKE_DISTANCE", "TABLE_CLEARANCE",
  "TOUCHING", "TRANSIT_RAISE", "PokeFeasibility", "PokeMotion", "check_clearance", "check_poke",
  "clear_segments", "clearance", "decelerating_acceleration", "library_seeds", "nearest_rest_ik",
  "plan_poke_motion", "post_impact_velocity", "required_clearance", "segment_clearance",
  "table_clearance",
]

# [m] the tool lifts straight to the transit height first when it is more than this below it.
LIFT_MIN = 0.02
# [m] where the straight lift is blocked, the tool backs this far away along
# its axis while it lifts (an episode stalled with every lift from a tool
# resting against the object it had barely moved dipping into it).
LIFT_BACK_OFF = 0.03
# A rest-to-rest move that dips is split at its joint-space midpoint, lifted to
# its ends' height, this many times at most (up to 2**SPLIT_DEPTH moves).
SPLIT_DEPTH = 3
# Run-up lengths tried, in units of launch_distance_for(speed).
LAUNCH_FACTORS = (1.0, 0.7, 0.5)
# [m] transit waypoints (lift, retract, avoid) are raised by the first of
# these whose configuration clears the table and the object: with the tool
# level at the transit height, link 6 can hang over the object's top.
TRANSIT_RAISE = (0.0, 0.04, 0.08)


class PokeFeasibility(NamedTuple):
  """feasible: bool; reason: '' when feasible, else what failed (str).

  solution: the IKSolution used (or the best one tried); approach: Segment from
  the current state to the poke state; brake: Segment from the post-impact
  state to rest; post_impact_velocity: (7,) [rad/s] q_dot after the jump (eq. 10).
  """

  feasible: bool
  reason: str
  solution: IKSolution | None = None
  approach: Segment | None = None
  brake: Segment | None = None
  post_impact_velocity: np.ndarray | None = None


def library_seeds(point, direction, count: int = 4) -> np.ndarray:
  """(<= count, 7) [rad] IK seeds from the cached radial solutions at the point's height."""
  z_cm = int(np.clip(round(float(point[2]) * 100), 1, 60))
  return cached_radial_solutions(z_cm).seeds_for(point, direction, count)


def post_impact_velocity(q, pre_impact_velocity, impulse: float, direction, panda=None):
  """q_dot^+ = q_dot^- + M^-1 J^T (-iota u) [rad/s] (7,): the robot receives -iota u."""
  u = horizontal_direction(direction)
  return pre_impact_velocity + dynamics.joint_velocity_jump(q, -impulse * u, panda)


def check_poke(
  point,
  direction,
  impulse: float,
  object_mass: float,
  restitution: float,
  current: JointState,
  *,
  static_friction: float | None = None,
  seeds: np.ndarray | None = None,
  use_library: bool = True,
  num_random_seeds: int = 0,
  iterations: int = 30,
  limits: JointLimits | None = None,
  max_candidates: int = 3,
  num_library_seeds: int = 2,
  patience: int | None = 4,
  synchronize_brake: bool = True,
) -> PokeFeasibility:
  """Feasibility of poking `point` (3,) [m] along `direction` with `impulse` [N s].

  object_mass [kg], restitution e_r; current: the robot's state now (may move).
  static_friction mu_s: if given, also require object_mass <= m_max (eq. 20).
  Tries up to max_candidates IK solutions in rank order; each must be
  velocity-feasible, then Ruckig must reach (q, q_dot^-, 0) from `current`
  and stop from the post-impact state within the joint range.
  patience: IK iterations allowed to the other seeds once one has converged.
  synchronize_brake: the stop is checked as the poke will brake (plan_brake's
    synchronize): unsynchronised, each joint stops as fast as it can and
    travels least, so a synchronised check refused IK solutions whose
    unsynchronised brake stays in range (joint 5 by 3 mrad in Box 1 episodes).
  Raises ValueError only for malformed inputs; infeasibility is a result.
  """
  limits = planning_limits() if limits is None else limits
  point = validate_vector(point, 3, "point", "[m]")
  u = horizontal_direction(direction)
  all_seeds = [] if seeds is None else [np.asarray(seeds, float).reshape(-1, 7)]
  if use_library:
    all_seeds.append(library_seeds(point, u, num_library_seeds))
  seed_array = np.concatenate(all_seeds) if all_seeds else None
  if (seed_array is None or len(seed_array) == 0) and num_random_seeds == 0:
    num_random_seeds = 8  # nothing stored near this point: fall back to random seeds
  ik_args = dict(
    impulse=impulse, object_mass=object_mass, restitution=restitution, velocity_scale=LIMIT_SAFETY
  )
  try:
    solutions = poking_ik(
      point,
      u,
      seeds=seed_array,
      num_random_seeds=num_random_seeds,
      iterations=iterations,
      patience=patience,
      **ik_args,
    )
  except ValueError:
    try:  # the stored seeds did not converge: a slower search from random seeds
      solutions = poking_ik(point, u, num_random_seeds=16, iterations=100, **ik_args)
    except ValueError as error:
      return PokeFeasibility(False, f"unreachable: {error}")
  best = solutions[0]
  if not best.velocity_feasible:
    return PokeFeasibility(
      False,
      f"impulse infeasible: {impulse:.3f} N s needs V^- = {best.speed:.3f} m/s "
      f"(lambda = {best.directional_mass:.2f} kg), beyond {LIMIT_SAFETY} x the joint "
      "velocity limits in every IK solution",
      best,
    )
  reasons = []
  for solution in [s for s in solutions if s.velocity_feasible][:max_candidates]:
    if static_friction is not None:
      m_max = max_pokable_mass(solution.q, u, static_friction)
      if object_mass > m_max:
        reasons.append(f"object mass {object_mass} kg above m_max = {m_max:.2f} kg (eq. 20)")
        continue
    try:
      approach = plan_segment(
        current, JointState(solution.q, solution.joint_velocity), limits, label="approach"
      )
      after = post_impact_velocity(solution.q, solution.joint_velocity, impulse, u)
      brake = plan_brake(JointState(solution.q, after), limits, synchronize=synchronize_brake)
    except ValueError as error:
      reasons.append(str(error))
      continue
    return PokeFeasibility(True, "", solution, approach, brake, after)
  return PokeFeasibility(False, "trajectory infeasible: " + "; ".join(reasons), best)


class PokeMotion(NamedTuple):
  """Full poke motion: segments (retract, avoid, launch, poke, brake), sampled at 1 kHz.

  waypoints: dict label -> (3,) [m] tool-tip targets; impact_time: [s] time of the poke
  state in `trajectory.t`; solution: the IKSolution of the poke.
  """

  segments: list[Segment]
  trajectory: SampledTrajectory
  waypoints: dict
  impact_time: float
  solution: IKSolution


def nearest_rest_ik(point, u, previous_q) -> np.ndarray:
  """The rest IK solution at point along u nearest previous_q (raises ValueError
  where unreachable). Cached on the exact inputs: an episode's retries of one
  poke (heights, transition offsets, rehearsed corrections) solve the same
  lift and launch waypoints again, and each solve costs about 20 ms."""
  arrays = [np.ascontiguousarray(a, dtype=float) for a in (point, u, previous_q)]
  q, error = _cached_rest_ik(*(a.tobytes() for a in arrays))
  if error is not None:
    raise ValueError(error)
  return q.copy()


@functools.lru_cache(maxsize=2048)
def _cached_rest_ik(point: bytes, u: bytes, previous_q: bytes):
  point, u, previous_q = (np.frombuffer(b, dtype=float) for b in (point, u, previous_q))
  seeds = np.concatenate([previous_q[None], library_seeds(point, u)])
  try:
    solutions = poking_ik(point, u, seeds=seeds, num_random_seeds=4)
  except ValueError as error:
    return None, str(error)
  return min(solutions, key=lambda s: np.max(np.abs(s.q - previous_q))).q, None


def _clear_rest_ik(target, u, nearer, obstacle, raises=TRANSIT_RAISE):
  """(tool-tip point (3,), q (7,)): the rest configuration at target (raised
  by the first of `raises` [m] that works) whose arm clears the table by
  TABLE_CLEARANCE and the obstacle (raises == (0,): by 0)."""
  need = TABLE_CLEARANCE if any(raises) else 0.0
  best = -np.inf
  for dz in raises:
    point = np.asarray(target, float) + np.array([0.0, 0.0, dz])
    q = nearest_rest_ik(point, u, nearer)
    gap = float(clearance(q[None], obstacle)[0])
    if gap >= need:
      return point, q
    best = max(best, gap)
  raise ValueError(
    f"no rest configuration at {np.round(target, 3)} clears the table and the object "
    f"(best gap {best * 1e3:.0f} mm, needs {need * 1e3:.0f} mm)"
  )


# [m] how far towards the base a raised midpoint is pulled when it is out of reach.
MIDPOINT_PULLS = (0.08, 0.16)


def clear_segments(
  state: JointState, q_goal, limits: JointLimits, label: str,
  obstacle: Callable | None = None, depth: int = SPLIT_DEPTH, contact_slack: float = 0.0,
) -> list[Segment]:
  """Segments from `state` to rest at q_goal that keep clear of the table and the obstacle.

  One Ruckig segment where it clears them (`check_clearance`); else the move
  is split at its joint-space midpoint, whose tool tip is raised to the
  higher end's height and its tool axis levelled (IK nearest the midpoint),
  and each half is planned again, `depth` times at most. Why: a joint-space
  move between two horizontal-tool configurations that turn the tool far
  about the vertical can sweep the tool or the wrist through the table
  (17 of 36 planned motions in six Box 1 episodes dipped, to -0.17 m) or
  swing link 6 through the object.
  Raises ValueError when no split clears it.
  """
  if not (np.isfinite(contact_slack) and contact_slack >= 0):
    raise ValueError(f"contact_slack must be a finite number >= 0 [m], got {contact_slack!r}")
  q_goal = np.asarray(q_goal, float)
  segment = plan_segment(state, JointState(q_goal), limits, label=label)
  gap = segment_clearance(segment, obstacle)
  need = required_clearance(segment.start.q, q_goal, obstacle, True, contact_slack)
  if gap >= need:
    return [segment]
  if depth == 0:
    raise ValueError(
      f"{label}: the joint-space path passes {gap * 1e3:.0f} mm from the table or the "
      f"object (needs {need * 1e3:.0f} mm) after {SPLIT_DEPTH} splits"
    )
  q_a = np.asarray(state.q, float)
  tips, axes = tool_kinematics(np.stack([q_a, 0.5 * (q_a + q_goal), q_goal]))[:2]
  heading = axes[1, :2]
  if np.linalg.norm(heading) < 0.3:  # tool nearly vertical at the midpoint
    heading = axes[0, :2] + axes[2, :2]
  if np.linalg.norm(heading) < 1e-6:
    heading = axes[2, :2]
  top = max(tips[1, 2], tips[0, 2], tips[2, 2])
  # The joint-space midpoint's tip, else the ends' Cartesian midpoint, raised.
  middle = 0.5 * (tips[0, :2] + tips[2, :2])
  candidates = [np.array([tips[1, 0], tips[1, 1], top]), np.array([*middle, top + 0.04])]
  # Far out (r ~ 0.67 m) the raised midpoint is often out of reach: then one
  # pulled towards the base, which a move above the object can pass as well.
  radius = float(np.linalg.norm(middle))
  for pull in MIDPOINT_PULLS:
    if radius > pull + 0.3:
      candidates.append(np.array([*(middle * (radius - pull) / radius), top + 0.04]))
  # The midpoint's tool heading first; then the ends' and the radial one (the
  # Panda cannot point the tool at its base from 0.5 m out).
  via_error = None
  tries = [(c, h) for h in (heading, axes[0, :2], axes[2, :2]) for c in candidates]
  for via_point, h in tries + [(c, c[:2]) for c in candidates]:
    if np.linalg.norm(h) < 1e-6:
      continue
    try:
      h = np.asarray(h, float) / np.linalg.norm(h)
      q_via = nearest_rest_ik(via_point, np.array([*h, 0.0]), 0.5 * (q_a + q_goal))
      break
    except ValueError as error:
      via_error = error
  else:
    raise ValueError(
      f"{label}: the joint-space path passes {gap * 1e3:.0f} mm from the table or the "
      f"object and its midpoint {np.round(via_point, 3)} is unreachable: {via_error}"
    )
  first = clear_segments(state, q_via, limits, label, obstacle, depth - 1, contact_slack)
  return first + clear_segments(JointState(q_via), q_goal, limits, label, obstacle, depth - 1,
                                contact_slack)


def plan_poke_motion(
  current: JointState,
  start_point,
  point,
  direction,
  impulse: float,
  object_mass: float,
  restitution: float,
  box_diagonal: float,
  *,
  limits: JointLimits | None = None,
  dt: float = 1e-3,
  impact_deceleration: float = 0.0,
  transit_height: float | None = None,
  strike_distance: float = STRIKE_DISTANCE,
  obstacle: Callable | None = None,
) -> PokeMotion:
  """Plans current -> [lift ->] retract -> avoid -> launch -> poke -> brake (Sec. V-C).

  start_point: (2,) or (3,) [m] where the tool is now (previous poke point or
  rest position); point (3,) [m] poke point (its z is the tool height for
  all waypoints); box_diagonal [m] sets the retract/avoid offsets.
  impact_deceleration [m/s^2]: the tool reaches the poke state already
  decelerating along u at this rate (`decelerating_acceleration`; 0: at
  constant velocity, ddq = 0) and the brake starts from that acceleration,
  so that it leaves an object sliding at mu g instead of pushing it.
  transit_height [m]: tool height of the retract and avoid waypoints (None:
  the poke height); above the object, joint-space moves between them cannot
  sweep the tool or hand through it. A tool more than LIFT_MIN below it
  first lifts straight up (waypoint "lift"). An unreachable retract or avoid
  waypoint is replaced by the transition policy's other candidate (mirrored)
  before the poke is refused.
  strike_distance [m]: the tool covers about this much before the impact in
  a "strike" segment at the poke state's constant joint acceleration
  (`strike_segment`; 0: none), so an object a few millimetres nearer or
  farther than planned is met at nearly the planned speed.
  obstacle: sphere distances to the object (`clearance`); every segment keeps
  the arm clear of it and of the table (`clear_segments` splits the transit
  moves that do not; the run-up and the brake, which move at their ends, are
  refused; the tool's tip and rod are left to meet the object from the run-up on).
  A move into the launch point that no split clears goes through a "descend"
  waypoint above the launch point at the transit height instead.
  A lift that starts touching the table or the object (within TOUCHING) and
  cannot leave it cleanly may touch it by CONTACT_SLACK on its way up.
  Raises ValueError with the reason if any step is infeasible.
  """
  limits = planning_limits() if limits is None else limits
  point = validate_vector(point, 3, "point", "[m]")
  u = horizontal_direction(direction)
  # The brake below is unsynchronised while the tool decelerates through the
  # impact; the check plans the same one.
  check = check_poke(point, u, impulse, object_mass, restitution, current, limits=limits,
                     synchronize_brake=impact_deceleration <= 0)
  if not check.feasible:
    raise ValueError(f"poke infeasible: {check.reason}")
  sol = check.solution
  # The launch point on the poke's IK branch; nearer the poke point where the
  # full run-up starts out of reach (far from the base, pokes across the arm).
  for factor in LAUNCH_FACTORS:
    points = transition_points(
      point[:2],
      u[:2],
      np.asarray(start_point, float)[:2],
      box_diagonal,
      factor * launch_distance_for(sol.speed),
    )
    launch = np.array([*points.launch, point[2]])
    try:
      _, q_launch = _clear_rest_ik(launch, u, np.asarray(sol.q, float), obstacle, (0.0,))
      break
    except ValueError as error:
      launch_error = error
  else:
    raise ValueError(f"launch point {launch} unreachable: {launch_error}")
  segments, waypoints = [], {}
  state = current
  lift, lifts = None, []
  if transit_height is not None:
    # Straight up first when the tool is low: the joint-space move to the
    # retract waypoint rises while it moves sideways and can sweep the tool
    # rod through an object that stopped next to it.
    now = dynamics.tool_pose(np.asarray(current.q, float))
    if now.position[2] < transit_height - LIFT_MIN:
      axis = now.axis[:2] if np.linalg.norm(now.axis[:2]) > 0.5 else u[:2]
      axis = axis / np.linalg.norm(axis)
      target = np.array([now.position[0], now.position[1], transit_height])
      backed = np.array([*(now.position[:2] - LIFT_BACK_OFF * axis), transit_height])
      lifts = []
      for candidate in (target, backed):
        try:
          lifts.append(_clear_rest_ik(candidate, np.array([*axis, 0.0]),
                                      np.asarray(state.q, float), obstacle))
        except ValueError:
          pass  # no lift there: the next candidate, or the retract waypoint directly
      lift = lifts[0] if lifts else None
  start_xy = np.asarray(start_point, float)[:2]
  # Sec. V-C's other candidates: the retract on the other side of the start,
  # the avoid point on the other side of the launch-start chord.
  mirrored = {"retract": 2 * start_xy - points.retract,
              "avoid": points.launch + start_xy - points.avoid}
  # Waypoints solved backwards from the poke configuration: the launch (and
  # the fast run-up from it) then stays on the poke's IK branch, and a turn of
  # the tool happens in the transit, high above the table, where a dipping
  # move can be split (clear_segments).
  rest_q = {"launch": q_launch}
  waypoints["launch"] = launch
  nearer = q_launch
  for label, xy in (("avoid", points.avoid), ("retract", points.retract)):
    z = point[2] if transit_height is None else transit_height
    target = np.array([xy[0], xy[1], z])
    try:
      target, q = _clear_rest_ik(target, u, nearer, obstacle)
    except ValueError as error:
      other = np.array([*mirrored[label], z])
      try:
        target, q = _clear_rest_ik(other, u, nearer, obstacle)
      except ValueError:
        raise ValueError(f"{label} point {target} unreachable: {error}") from error
    rest_q[label], nearer = q, q
    waypoints[label] = target
  order = (["lift"] if lift is not None else []) + ["retract", "avoid", "launch"]
  if lift is not None:
    waypoints["lift"], rest_q["lift"] = lift
  for label in list(order):  # a "descend" waypoint may join order
    try:
      segments += clear_segments(state, rest_q[label], limits, label, obstacle)
    except ValueError as first:
      if label == "launch" and transit_height is not None:
        # Above the launch point first, then straight down behind the object:
        # the joint-space move from the avoid waypoint can swing the hand or
        # the tool through a tall object (the cylinder's last pokes).
        try:
          above, q_above = _clear_rest_ik(
            np.array([launch[0], launch[1], transit_height]), u, rest_q["launch"], obstacle
          )
          down = clear_segments(state, q_above, limits, "descend", obstacle)
          down += clear_segments(JointState(q_above), rest_q["launch"], limits, label, obstacle)
        except ValueError:
          raise first from None
        segments += down
        waypoints["descend"] = above
        order.insert(order.index("launch"), "descend")
        state = JointState(rest_q[label])
        continue
      if label != "lift":
        raise
      # From a start touching the object: straight up, then backed away along
      # the tool (a slanted rod that stopped against the object sweeps
      # through it going straight up), each allowed CONTACT_SLACK.
      last = first
      for point_q in lifts:
        try:
          segments += clear_segments(state, point_q[1], limits, label, obstacle,
                                     contact_slack=CONTACT_SLACK)
          waypoints["lift"], rest_q["lift"] = point_q
          break
        except ValueError as error:
          last = error
      else:
        raise last
    state = JointState(rest_q[label])
  waypoints = {label: waypoints[label] for label in order}
  ddq_poke = np.zeros(7)
  if impact_deceleration > 0:
    ddq_poke, _ = decelerating_acceleration(
      sol.q, sol.joint_velocity, u, impact_deceleration, limits
    )
  run_up = poke_segments(state, JointState(sol.q, sol.joint_velocity, ddq_poke), sol.speed,
                          limits, strike_distance)
  segments += run_up
  ddq_poke = segments[-1].end.ddq
  waypoints["poke"] = point
  impact_time = sum(s.duration for s in segments)
  segments.append(
    plan_brake(
      JointState(sol.q, check.post_impact_velocity, ddq_poke),
      limits,
      synchronize=impact_deceleration <= 0,
    )
  )
  # The run-up ends moving and the brake starts moving: no split helps them.
  for segment in run_up + segments[-1:]:
    check_clearance(segment, obstacle, tool=False)
  trajectory = sample(segments, dt)
  # A segment between states near a range end can overshoot it, and the
  # tracker then stalls that joint at the limit and arrives late and slow.
  check_joint_range(trajectory.q, limits, "trajectory")
  return PokeMotion(segments, trajectory, waypoints, impact_time, sol)
