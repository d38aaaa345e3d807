"""QP joint-torque tracker (numpy + OSQP), mink-style: `build_qp` apart from `solve`.

- `limits`: `TrackerLimits`, `franka_limits`, `tracking_planning_limits`.
- `qp`: `TrackerState`, `Reference`, `build_qp(state, reference, limits) -> QP`,
  `QPSolver` (fixed pattern, warm start), `solve(qp)`.
- `collision`: witness spheres, distances to the table and the object.
- `tracker`: `QPTracker.command(q, dq, reference, obstacle) -> Command` (tau).
"""

from jaxpoke.control.collision import (ObjectGeometry, WitnessSphere, object_distances,
                                       object_geometry, panda_witnesses, table_distances)
from jaxpoke.control.limits import (TRACKING_JERK, TrackerLimits, franka_limits,
                                    tracking_planning_limits)
from jaxpoke.control.qp import (QP, BoxSettings, CollisionSettings, Gains, QPSolver, Reference,
                                Solution, TrackerState, box_bounds, build_qp,
                                desired_acceleration, row_slices, solve, structure)
from jaxpoke.control.tracker import (Command, Obstacle, QPTracker, TickTimings,
                                     enforced_limits)

__all__ = [
    "BoxSettings", "CollisionSettings", "Command", "Gains", "ObjectGeometry", "Obstacle", "QP",
    "QPSolver", "QPTracker", "Reference", "Solution", "TRACKING_JERK", "TickTimings",
    "TrackerLimits", "TrackerState", "WitnessSphere", "box_bounds", "build_qp",
    "desired_acceleration", "enforced_limits", "franka_limits", "object_distances",
    "object_geometry", "panda_witnesses", "row_slices", "solve", "structure",
    "table_distances", "tracking_planning_limits",
]
