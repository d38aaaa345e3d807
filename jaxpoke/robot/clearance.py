"""How near the arm comes to the table and the object, and how near a move may come.

`clearance` of configurations, `segment_clearance` along a Ruckig segment,
`required_clearance` of a move from its ends' clearances, and
`check_clearance`, which refuses a segment that comes nearer.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from jaxpoke.robot.kinematics import arm_capsules, arm_spheres, capsule_heights, sphere_centres
from jaxpoke.robot.trajectory import Segment

# [m] least planned gap between the arm's collision geoms and the table or
# the object: TABLE_CLEARANCE at the transit waypoints' rest configurations,
# PATH_CLEARANCE along a move (where its ends allow it). Joint-space moves
# swept the tool and wrist through the table and the QP's damper (3 cm
# influence, 2 mm stop, witness spheres only) held the arm back until it
# caught up at its velocity limits; the wrist capsule has no witness and hit.
TABLE_CLEARANCE = 0.01
PATH_CLEARANCE = 0.003
CLEARANCE_STEP = 0.01  # [s] sampling of a segment for the table check
# A move may come this much nearer than its nearer end (never into contact
# where both ends are clear): joint-space moves are not straight lines, and
# a lift that starts at the object it poked moves within millimetres of it.
CLEARANCE_SLACK = 0.004
# [m] a start within TOUCHING of contact is touching; a lift from there that
# cannot leave cleanly may touch by up to CONTACT_SLACK (plan_poke_motion): a
# prism episode stalled when every lift from 0.3 mm dipped 1 mm into contact,
# and allowed at once, a Box 2 episode's arm touched the box for 164 ms.
TOUCHING = 0.001
CONTACT_SLACK = 0.002


def table_clearance(q) -> np.ndarray:
  """(N,) [m] gap between the table (z = 0) and the lowest collision geom of
  the arm and tool (models/panda.xml capsules, exact) for q (N, 7)."""
  return np.min(capsule_heights(np.atleast_2d(np.asarray(q, float))), axis=1)


# The tool's tip and rod touch the object by design from the run-up on (the
# episode checks their approach); the rest of the arm never may.
TOOL_GEOMS = ("tool_tip_col", "tool_rod_col")


def clearance(q, obstacle: Callable | None = None, tool: bool = True) -> np.ndarray:
  """(N,) [m] least gap of the arm's collision geoms to the table and the obstacle.

  q: (N, 7) [rad]. obstacle(centres (M, 3) [m], radii (M,) [m]) -> (M,) [m]
  signed sphere distances (e.g. the object's, jaxpoke.control.collision
  .object_distances), checked with the spheres of `arm_spheres`; None: the
  table alone. tool: False leaves the tool's tip and rod out of the obstacle check.
  """
  q = np.atleast_2d(np.asarray(q, float))
  gap = table_clearance(q)
  if obstacle is None:
    return gap
  spheres = arm_spheres()
  if not tool:
    names = arm_capsules().names
    keep = np.array([names[g] not in TOOL_GEOMS for g in spheres.geom])
    spheres = spheres._replace(**{f: getattr(spheres, f)[keep] for f in spheres._fields})
  centres = sphere_centres(q, spheres)
  n, m = centres.shape[:2]
  distance = np.asarray(obstacle(centres.reshape(-1, 3), np.tile(spheres.radius, n)), float)
  return np.minimum(gap, distance.reshape(n, m).min(axis=1))


def segment_clearance(
  segment: Segment, obstacle: Callable | None = None, tool: bool = True,
  step: float = CLEARANCE_STEP,
) -> float:
  """[m] least `clearance` along a segment, sampled every `step` [s] and at its ends."""
  t = np.append(np.arange(0.0, segment.duration, step), segment.duration)
  q = np.array([segment.ruckig_trajectory.at_time(float(x))[0] for x in t])
  return float(np.min(clearance(q, obstacle, tool)))


def required_clearance(q_a, q_b, obstacle, tool, contact_slack: float = 0.0) -> float:
  """[m] the least `clearance` a move from q_a to q_b must keep (`check_clearance`).

  Low pokes put link 6 within millimetres of the table at the poke state
  itself, and a lift starts at the object it poked: a move may come
  CLEARANCE_SLACK nearer than its ends, but not into contact, unless it
  starts within TOUCHING of it: the robot is where it is, and leaving may
  then touch by contact_slack (CONTACT_SLACK for a lift, `plan_poke_motion`).
  """
  start, goal = clearance(np.stack([q_a, q_b]), obstacle, tool)
  leaving = min(start, 0.0) - (contact_slack if start < TOUCHING else 0.0)
  return min(PATH_CLEARANCE, max(min(start, goal) - CLEARANCE_SLACK, leaving))


def check_clearance(segment: Segment, obstacle: Callable | None = None, tool: bool = True,
                    contact_slack: float = 0.0):
  """Raises ValueError when `segment` passes nearer the table or the obstacle
  than PATH_CLEARANCE, or than CLEARANCE_SLACK nearer than its ends where they
  are nearer (contact_slack [m]: into contact, from a start touching it)."""
  gap = segment_clearance(segment, obstacle, tool)
  need = required_clearance(segment.start.q, segment.end.q, obstacle, tool, contact_slack)
  if gap < need:
    raise ValueError(
      f"{segment.label}: the joint-space path passes {gap * 1e3:.0f} mm from the table "
      f"or the object (needs {need * 1e3:.0f} mm)"
    )
