"""A planned poke made into an arm motion: where the tool meets the object, IK and Ruckig.

`poke_geometry` turns poke j of a plan into a world point, normal, tool
direction and the equivalent point-mass impulse; `poke_motion` plans the arm's
run-up, strike and brake for it (jaxpoke.robot.plan_poke_motion), with the
tool's speed from eq. (15) and the current e_r, and refuses an approach that
passes too near the object (`approach_clearance`).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke.contour import contour_point, distance_to_contour
from jaxpoke.control.collision import object_distances
from jaxpoke.impact import tool_velocity_for_impulse
from jaxpoke.objects import GRAVITY
from jaxpoke.robot import JointState, plan_poke_motion, tool_pose
from jaxpoke.robot.kinematics import tool_kinematics
from jaxpoke.robot.model import TOOL_TIP_RADIUS
from jaxpoke.rollout import poke

IMPULSE_RETRIES = (1.0, 0.8, 0.6, 0.4)  # impulse scales tried when a poke is infeasible
# Tool deceleration at impact, in units of the object's mu_d g: the tool must
# fall behind the sliding object at once or it catches up and pushes it.
IMPACT_DECELERATION = 2.5
# [s] the deceleration at the impact changes the tool speed by 5% in 5 ms
# (speed / STRIKE_SPEED_TIME): slow pokes at the full IMPACT_DECELERATION
# met an object 2-3 mm early at 1.5 times the planned speed.
STRIKE_SPEED_TIME = 0.1
# [m] the retract and avoid waypoints are this far above the object's top.
TRANSIT_CLEARANCE = 0.05
# Before APPROACH_GUARD [s] ahead of the planned impact, and farther than
# APPROACH_GUARD_DISTANCE [m] from where the tip meets the object, the tool tip
# keeps APPROACH_CLEARANCE [m] from the object (`approach_clearance`). The
# distance is for slow pokes: at 0.02-0.08 m/s the last 20 ms are 0.4-1.6 mm
# of a straight run-up, which meets the surface at an angle and so passes
# 0.4-1.2 mm from it.
APPROACH_GUARD = 0.02
APPROACH_GUARD_DISTANCE = 0.005
APPROACH_CLEARANCE = 0.002
TOOL_ROD_RADIUS = 0.01  # [m] models/panda.xml tool_rod_col
ROD_SAMPLES = (0.025, 0.06, 0.1, 0.14)  # [m] behind the tip along the tool axis


def rotation(theta: float) -> np.ndarray:
  """(2, 2) rotation by theta [rad]."""
  c, s = math.cos(theta), math.sin(theta)
  return np.array([[c, -s], [s, c]])


def default_poke_height(obj) -> float:
  """Tool-tip height [m]: 2 cm under the object's top, at most 0.1 m.

  Low pokes bring link 6 within millimetres of the table while the tool is
  horizontal (IK solutions at 0.056 m clear it by 11 mm, and the joint-space
  launch segment dips below it); the Panda also reaches more poke directions
  higher up (20/24 test pokes at 0.1 m against 15/24 at 0.056 m).
  """
  height = float(np.asarray(obj.size)[2])
  return float(np.clip(height - 0.02, 0.04, 0.1))


def poke_geometry(obj, p, j, pose_ref, e_r, impact_model, loss=0.0, gain=1.0,
                  directional_mass=math.inf):
  """Where and how the tool meets poke j of plan p at pose_ref: (world poke
  point (2,) [m], world normal (2,), world tool direction (2,), magnitude
  [N s] of the equivalent point-mass impulse) (see poke_motion).

  directional_mass: the robot's lambda [kg] in the rigid impact's tool
  direction (inf for the motion, which adds it in eq. (15); the impulse
  space's own lambda where the planner's lookup is wanted)."""
  point_body = np.asarray(p.points[j], float)
  impulse_body = np.asarray(p.impulses[j], float)
  magnitude = float(np.linalg.norm(impulse_body))
  if magnitude > 0 and (loss > 0 or gain != 1.0):
    impulse_body = impulse_body * (gain * magnitude + loss) / magnitude
    magnitude = gain * magnitude + loss
  _, normal_body = contour_point(obj, float(p.u[j]), 0.01)
  rot = rotation(float(pose_ref[2]))
  world_point = pose_ref[:2] + rot @ point_body
  normal = rot @ np.asarray(normal_body, float)
  direction = rot @ impulse_body / max(magnitude, 1e-12)
  if impact_model == "rigid":
    # Tool direction from the rigid-body impact; eq. (15) (inside
    # plan_poke_motion: V = magnitude (1/m + 1/lambda) / (1 + e_r)) then gives
    # the speed from this equivalent point-mass impulse.
    # The object's inverse mass only (lambda = inf): eq. (15) in
    # plan_poke_motion adds the robot's 1 / lambda to the speed.
    velocity = np.asarray(
      tool_velocity_for_impulse(
        obj, jnp.asarray(point_body), jnp.asarray(normal_body), jnp.asarray(impulse_body), e_r,
        directional_mass,
      ),
      float,
    )
    speed = float(np.linalg.norm(velocity))
    direction = rot @ velocity / max(speed, 1e-12)
    magnitude = speed * (1.0 + e_r) * float(obj.mass)
  return world_point, normal, direction, magnitude


def space_without_poke(obj, space, p, j, pose_ref):
  """The impulse space without poke j of plan p at pose_ref (ImpulseSpace.without),
  looked up where the planner looks it up: its world point, along the tool
  velocity of the space's own impact model (e_r, lambda; jaxpoke.planning.problem)."""
  xy, _, direction, _ = poke_geometry(
    obj, p, j, np.asarray(pose_ref, float), float(space.restitution), "rigid",
    directional_mass=float(space.directional_mass),
  )
  return space.without(xy, math.atan2(direction[1], direction[0]))


def poke_motion(
  sim, obj, p, j, pose_ref, height, diagonal, e_r, limits, scales=IMPULSE_RETRIES, loss=0.0,
  gain=1.0,
):
  """IK + Ruckig for poke j of plan p at pose_ref; (motion or None, impulse scale, reasons).

  scales: impulse scales tried in turn while the impulse is what fails.
  loss [N s]: added to the impulse's magnitude (friction during the contact);
  gain: multiplies it first (1 / sqrt(slide gain))."""
  world_point, normal, direction, magnitude = poke_geometry(
    obj, p, j, pose_ref, e_r, sim.config.impact_model, loss, gain
  )
  q_now, _ = sim.robot_state()
  tool_xy = tool_pose(q_now).position[:2]
  # The tool leaves the object decelerating faster than friction stops it,
  # but slowly enough that meeting the object a few ms early or late hardly
  # changes the speed (STRIKE_SPEED_TIME).
  # Without eq. (15)'s 1 / lambda term: at most the planned speed.
  tool_speed = magnitude / ((1.0 + e_r) * float(obj.mass))
  deceleration = min(
    IMPACT_DECELERATION * float(obj.mu_d) * GRAVITY, tool_speed / STRIKE_SPEED_TIME
  )
  transit = float(np.asarray(obj.size)[2]) + TRANSIT_CLEARANCE
  geometry, pose_now = sim.geometry, np.asarray(pose_ref, float)
  obstacle = lambda centres, radii: object_distances(geometry, pose_now, centres, radii)[0]
  reasons = []
  for z in (height, min(height + 0.015, float(np.asarray(obj.size)[2]) - 0.012)):
    target = np.array([*(world_point + TOOL_TIP_RADIUS * normal), z])
    for scale in scales:
      # The retract and avoid waypoints pass above the object (transit
      # height), so a shorter offset still clears it.
      for diag in (diagonal, 0.7 * diagonal, 0.4 * diagonal):
        try:
          motion = plan_poke_motion(
            JointState(q_now, np.zeros(7)),
            tool_xy,
            target,
            np.array([*direction, 0.0]),
            scale * magnitude,
            float(obj.mass),
            e_r,
            diag,
            limits=limits,
            impact_deceleration=deceleration,
            transit_height=transit,
            obstacle=obstacle,
          )
          clearance = approach_clearance(obj, pose_ref, motion)
          if clearance < APPROACH_CLEARANCE:
            raise ValueError(
              f"avoid: the approach passes {clearance * 1e3:.1f} mm from the object "
              f"before the impact (needs {APPROACH_CLEARANCE * 1e3:.0f} mm)"
            )
          return motion, scale, reasons
        except ValueError as error:
          reasons.append(str(error))
          if "retract" not in str(error) and "avoid" not in str(error):
            break  # a smaller transition only helps unreachable waypoints
      if "impulse infeasible" not in reasons[-1] and "trajectory" not in reasons[-1]:
        break  # unreachable: a smaller impulse does not help
  return None, 1.0, reasons


def approach_clearance(obj, pose, motion) -> float:
  """Smallest gap [m] between the tool tip and the object (at `pose`) before the impact.

  Over the samples of motion.trajectory up to APPROACH_GUARD before the
  planned impact and farther than APPROACH_GUARD_DISTANCE from the planned tip
  position at impact (motion.waypoints["poke"]), with the tip low enough to
  touch the object's sides: the joint-space segments between waypoints do not
  move the tip along straight lines, and a tilted approach near a corner can
  meet the object early (then the object is pushed, not poked). The run-up
  itself nears the surface as s cos(angle to its normal) at s from the impact.
  Negative: the path goes through it.
  """
  traj = motion.trajectory
  before = traj.t <= motion.impact_time - APPROACH_GUARD
  # The lift starts where the last poke left the tool, often millimetres from
  # the object, and moves it straight up: not an approach.
  labels = [segment.label for segment in motion.segments]
  if "lift" in labels:
    before &= traj.segment != labels.index("lift")
  if not before.any():
    return math.inf
  tip, axis = tool_kinematics(traj.q[before])[:2]
  far = np.linalg.norm(tip - np.asarray(motion.waypoints["poke"], float), axis=1)
  far = far > APPROACH_GUARD_DISTANCE
  if not far.any():
    return math.inf
  tip, axis = tip[far], axis[far]
  # The tip sphere and points of the rod behind it (both horizontal at impact).
  spheres = [(tip, TOOL_TIP_RADIUS)] + [(tip - d * axis, TOOL_ROD_RADIUS) for d in ROD_SAMPLES]
  top = float(np.asarray(obj.size)[2])
  rot = rotation(float(pose[2]))
  gap = math.inf
  for centre, radius in spheres:
    low = centre[:, 2] < top + radius
    if low.any():
      body = (centre[low, :2] - np.asarray(pose[:2], float)) @ rot  # world -> body (rows)
      gap = min(gap, float(np.min(contour_distances(obj, body)) - radius))
  return gap


@functools.cache
def _jitted_distance_to_contour():
  return jax.jit(distance_to_contour)


def contour_distances(obj, body: np.ndarray) -> np.ndarray:
  """distance_to_contour of body points (n, 2), padded to a power of two.

  Eager jnp operations compile once per input shape and every trajectory has
  its own number of samples: unpadded, an episode spent 24 of its 42 s of
  wall time in 300 XLA compilations."""
  n = len(body)
  size = max(64, 1 << max(n - 1, 0).bit_length())
  padded = np.concatenate([body, np.repeat(body[-1:], size - n, axis=0)])
  return np.asarray(_jitted_distance_to_contour()(obj, padded))[:n]


def predicted_pose(obj, p, j, pose_ref, scale: float) -> np.ndarray:
  """The planner model's rest pose (3,) after poke j of plan p at pose_ref, its impulse scaled."""
  if scale == 1.0:
    return np.asarray(p.poses[j + 1], float)
  # The plan's rest pose is for the unscaled impulse.
  impulse = scale * np.asarray(p.impulses[j], float)
  return np.asarray(
    poke(obj, jnp.asarray(pose_ref), jnp.asarray(p.points[j], float), jnp.asarray(impulse)), float
  )
