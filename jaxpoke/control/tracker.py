"""The 1 kHz joint-torque tracker: pinocchio model update -> build_qp -> QPSolver -> tau.

`QPTracker.command(q, dq, reference, obstacle)` returns the torques
tau = M q_ddot + h for MuJoCo's motor actuators, and per-tick timings.
The tracker only tracks: references come from jaxpoke.robot (Ruckig).

The tick has a budget of ~150 us and numpy spends ~1-3 us per call on arrays
this small, whatever the call computes: the model update reads pinocchio once
(computeAllTerms: M, h, the joint Jacobians and placements), the witness
spheres come out of one matrix product with the placements, and the object
distances are computed, in plain Python (collision.point_distance), only for
the spheres within reach of the damper (experiments/bench_tracker.py measures it).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from jaxpoke.control.collision import (
  ObjectGeometry,
  WitnessSphere,
  clearance_planes,
  panda_witnesses,
  placed_footprint,
  point_distance,
)
from jaxpoke.control.limits import TrackerLimits, franka_limits
from jaxpoke.control.qp import (
  BoxSettings,
  CollisionSettings,
  Gains,
  QPSolver,
  Reference,
  TrackerState,
  build_qp,
)
from jaxpoke.robot.model import PandaModel, load_panda

# The QP enforces this fraction of Franka's velocity, acceleration and torque
# limits, so that integration error and impacts stay clear of the real ones
# (which the episode counts as violations).
ENFORCED_FRACTION = 0.95
# pinocchio fills the upper triangle of M only.
_UPPER = np.triu(np.ones((7, 7), bool))


def _sphere_features(witnesses, joints, table_offset) -> np.ndarray:
  """(23 n, 16 len(joints)): the spheres' features, linear in their parents'
  homogeneous placements H (J, 4, 4), flattened: features = it @ H.ravel().

  With c = H [offset; 1] = [p; 1] (H's last row is [0, 0, 0, 1]), in blocks:
  [p; 1] (4, n); the point-Jacobian weights (3 n, 6), rows (axis, sphere): a
  point p moves at J_lin + J_ang x p, so its axis-a velocity row is w_a . J
  with w_x = [1, 0, 0, 0, p_z, -p_y], w_y = [0, 1, 0, -p_z, 0, p_x],
  w_z = [0, 0, 1, p_y, -p_x, 0]; and p_z - radius - table_height (n,).
  """
  n = len(witnesses)
  weights = np.zeros((3, 6, 4))  # [axis, Jacobian row, coordinate of [p; 1]]
  for axis in range(3):
    weights[axis, axis, 3] = 1.0  # J_lin row of the axis, times the 1
  weights[0, 4, 2], weights[0, 5, 1] = 1.0, -1.0
  weights[1, 3, 2], weights[1, 5, 0] = -1.0, 1.0
  weights[2, 3, 1], weights[2, 4, 0] = 1.0, -1.0
  out = np.zeros((23 * n, 16 * len(joints)))
  for k, w in enumerate(witnesses):
    slot = slice(16 * joints.index(w.joint), 16 * joints.index(w.joint) + 16)
    point = np.zeros((4, 16))  # [p; 1] = point @ H.ravel()
    for r in range(4):
      point[r, 4 * r : 4 * r + 4] = np.append(np.asarray(w.offset, float), 1.0)
    out[k : 4 * n : n, slot] = point
    for axis in range(3):
      rows = 4 * n + (axis * n + k) * 6
      out[rows : rows + 6, slot] = weights[axis] @ point
    out[22 * n + k, slot] = point[2] - table_offset[k] * point[3]
  return out


def enforced_limits(fraction: float = ENFORCED_FRACTION, dt: float = 1e-3) -> TrackerLimits:
  """franka_limits with dq, ddq and tau scaled by `fraction` (range, jerk, torque rate kept)."""
  full = franka_limits(dt)
  return full._replace(
    dq_max=fraction * full.dq_max, ddq_max=fraction * full.ddq_max, tau_max=fraction * full.tau_max
  )


class Obstacle(NamedTuple):
  """The object as the tracker sees it: geometry, pose (3,) [m, m, rad], and the
  names of witness spheres allowed to touch it now (the poke window)."""

  geometry: ObjectGeometry
  pose: np.ndarray
  exempt: frozenset = frozenset()


class TickTimings(NamedTuple):
  """[s] spent in the model update (pinocchio + witnesses), build_qp and the OSQP solve."""

  model: float
  build: float
  solve: float


class Command(NamedTuple):
  """tau: (7,) [N m]; ddq: (7,) commanded [rad/s^2]; status: OSQP status;
  relaxed: blocks relaxed; timings: TickTimings; clipped: tau beyond the
  actuator range (should never be True); min_distance: (2,) [m] smallest
  table and enforced object clearance of the witness spheres (the object's is
  exact within the damper's reach, else 1 m; inf with none enforced); method: Solution.method
  ("box", "one_row": exact without OSQP; "osqp"; "fallback")."""

  tau: np.ndarray
  ddq: np.ndarray
  status: str
  relaxed: tuple
  timings: TickTimings
  clipped: bool
  min_distance: np.ndarray
  method: str = "osqp"


class QPTracker:
  """Stateful wrapper: keeps the pinocchio data, the OSQP workspace and the last command.

  panda: PandaModel (a private copy of panda.xml by default);
  limits: enforced limits; ctrl_range: (7,) [N m] actuator limit the torques
  are checked against (Franka's TAU_MAX); projection: solve exactly without
  OSQP where one matrix row at most binds (QPSolver), False: OSQP every tick.
  """

  def __init__(
    self,
    panda: PandaModel | None = None,
    limits: TrackerLimits | None = None,
    gains: Gains = Gains(),
    collision: CollisionSettings = CollisionSettings(),
    box: BoxSettings = BoxSettings(),
    witnesses: tuple[WitnessSphere, ...] | None = None,
    ctrl_range=None,
    table_height: float = 0.0,
    projection: bool = True,
  ):
    self.panda = load_panda() if panda is None else panda
    self.model, self.data = self.panda.pin_model, self.panda.pin_model.createData()
    self._placements = self.data.oMi  # a live view of data's joint placements
    self.limits = enforced_limits() if limits is None else limits
    self.gains, self.collision, self.box = gains, collision, box
    self.witnesses = panda_witnesses() if witnesses is None else witnesses
    self.radii = np.array([w.radius for w in self.witnesses])
    self._radii = self.radii.tolist()
    self.names = [w.name for w in self.witnesses]
    self.ctrl_range = (
      franka_limits().tau_max if ctrl_range is None else np.asarray(ctrl_range, float)
    )
    self.table_height = table_height
    n_w = len(self.witnesses)
    self._joints = sorted({w.joint for w in self.witnesses})  # placements read each tick
    self._features = _sphere_features(self.witnesses, self._joints, self.radii + table_height)
    # Joint i moves a sphere only if i is its parent or before it (columns 0..joint-1).
    parents = np.array([w.joint for w in self.witnesses])
    self._chain_mask = (np.arange(7)[None, :] < parents[:, None]).astype(float)
    self._zero_rows = np.zeros((n_w, 7))
    self._far_distance = np.ones(n_w)
    self._far_margin = self.radii + collision.d_influence
    self._active_cache: dict = {}
    self._map_key, self._map, self._placed = None, None, None
    self.solver = QPSolver(2 * n_w, projection=projection)
    self.reset()

  def reset(self, q=None):
    """Forgets the last command (next tick starts from zero acceleration, gravity torque)."""
    self.prev_ddq = np.zeros(7)
    self.prev_tau = (
      None
      if q is None
      else np.array(pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, float)))
    )

  def _active(self, obstacle: Obstacle | None):
    """(2 n,) bool rows to enforce (every table row, object rows of spheres not
    exempt), and the object clearance to report while the object is far (1 m, or
    inf with no object row enforced)."""
    key = None if obstacle is None else frozenset(obstacle.exempt)  # the same set if frozen
    hit = self._active_cache.get(key)
    if hit is None:
      exempt = [True] * len(self.names) if key is None else [n in key for n in self.names]
      active = np.concatenate([np.ones(len(self.names), bool), ~np.array(exempt, bool)])
      active.flags.writeable = False
      if len(self._active_cache) > 64:  # exempt sets come from a few poke windows
        self._active_cache.clear()
      hit = self._active_cache[key] = (active, 1.0 if not all(exempt) else np.inf)
    return hit

  def _feature_map(self, obstacle: Obstacle | None, active: np.ndarray) -> np.ndarray:
    """_features, followed with an obstacle by its clearance_planes' slack at the
    sphere centres ((K n, 16 J)): plane values minus the sphere's reach (radius +
    d_influence), plus 1e6 for spheres whose object row is not `active`, so that
    one matrix product gives both and a sphere needs its exact distance only
    where its largest slack is <= 0. Also sets self._placed (placed_footprint).
    Recomputed only when the pose, geometry or exemptions change (the camera
    updates the pose at its frame rate, the tracker runs at 1 kHz)."""
    if obstacle is None:
      return self._features
    pose = np.asarray(obstacle.pose, float)
    key = (obstacle.geometry, pose.tobytes(), active)
    cached = self._map_key
    if cached is None or key[0] is not cached[0] or key[1] != cached[1] or active is not cached[2]:
      n = len(self.witnesses)
      planes = clearance_planes(obstacle.geometry, pose)
      points = self._features[: 4 * n].reshape(4, n, -1)  # the [p; 1] rows
      offset = self._far_margin + 1e6 * (active[n:] - 1.0)  # (n,) [m], -1e6 if not active
      # The [p; 1] rows' last one is 1 for every placement: it carries the offset.
      values = np.einsum("kc,cnf->knf", planes, points) - offset[:, None] * points[3]
      self._map_key = key
      self._map = np.concatenate((self._features, values.reshape(len(planes) * n, -1)))
      self._placed = placed_footprint(obstacle.geometry, pose)
    return self._map

  def _witness_rows(self, obstacle: Obstacle | None):
    """Distances (2 n,) [m] (table, then object), Jacobian rows (2 n, 7), active (2 n,)
    and the smallest table and enforced object distance (2,) [m].

    Needs computeAllTerms' placements and data.J (world frame, column i
    [o_i x z_i; z_i] for the revolute joints): see _sphere_features.
    """
    n = len(self.witnesses)
    active, far_clearance = self._active(obstacle)
    placements = np.array([self._placements[j].homogeneous for j in self._joints])
    # ndarray.dot: ~1 us faster than @ on these small operands.
    out = self._feature_map(obstacle, active).dot(placements.reshape(-1))
    jac = self.data.J  # (6, 7) view, valid until the next pinocchio call
    weights = out[4 * n : 22 * n].reshape(3 * n, 6)  # rows (axis, sphere)
    table_rows = weights[2 * n :].dot(jac) * self._chain_mask  # the table normal is +z
    d_table = out[22 * n : 23 * n]
    table_min = min(d_table.tolist())
    near = ()
    if obstacle is not None:  # exact distances only within reach of the damper
      slack = out[23 * n :].reshape(-1, n).max(0)
      if slack.min() <= 0.0:
        near = np.flatnonzero(slack <= 0.0).tolist()
    if not near:  # every object row inactive (1 m: beyond any influence distance)
      jac_rows = np.concatenate((table_rows, self._zero_rows))
      distance = np.concatenate((d_table, self._far_distance))
      return distance, jac_rows, active, np.array([table_min, far_clearance])
    # Enforced spheres within reach: exact distance and normal; the others stay
    # 1 m away with zero rows, like the far ones (their rows are inactive either way).
    centres = out[: 3 * n].tolist()
    d_obj = [1.0] * n
    normal = [[0.0] * n, [0.0] * n, [0.0] * n]  # (3, n) x, y, z
    for k in near:
      d, normal[0][k], normal[1][k], normal[2][k] = point_distance(
        self._placed, centres[k], centres[n + k], centres[2 * n + k]
      )
      d_obj[k] = d - self._radii[k]
    # Row k = (sum over axes of n_a,k w_a,k) . J: the normal's weights, then one product.
    normal_weights = (np.array(normal)[:, :, None] * weights.reshape(3, n, 6)).sum(0)
    object_rows = normal_weights.dot(jac) * self._chain_mask
    jac_rows = np.concatenate((table_rows, object_rows))
    distance = np.concatenate((d_table, d_obj))
    return distance, jac_rows, active, np.array([table_min, min(d_obj[k] for k in near)])

  def command(self, q, dq, reference: Reference, obstacle: Obstacle | None = None) -> Command:
    """One tick: torques for the measured (q, dq) [rad, rad/s] tracking `reference`."""
    t0 = time.perf_counter()
    q = np.asarray(q, float)
    dq = np.asarray(dq, float)
    pin.computeAllTerms(self.model, self.data, q, dq)
    upper = self.data.M
    mass = np.where(_UPPER, upper, upper.T)
    bias = self.data.nle.copy()
    if self.prev_tau is None:
      self.prev_tau = bias.copy()
    distance, jac_rows, active, min_distance = self._witness_rows(obstacle)
    state = TrackerState(
      q, dq, mass, bias, self.prev_ddq, self.prev_tau, distance, jac_rows, active
    )
    t1 = time.perf_counter()
    qp = build_qp(state, reference, self.limits, self.gains, self.collision, self.box)
    t2 = time.perf_counter()
    solution = self.solver.solve(qp)
    t3 = time.perf_counter()
    tau = mass.dot(solution.x) + bias
    clipped = bool(np.count_nonzero(np.abs(tau) > self.ctrl_range))
    if clipped:
      tau = np.clip(tau, -self.ctrl_range, self.ctrl_range)
    self.prev_ddq = solution.x
    self.prev_tau = tau
    return Command(
      tau,
      solution.x,
      solution.status,
      solution.relaxed,
      TickTimings(t1 - t0, t2 - t1, t3 - t2),
      clipped,
      min_distance,
      solution.method,
    )
