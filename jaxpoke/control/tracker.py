"""The 1 kHz joint-torque tracker: pinocchio model update -> build_qp -> OSQP -> tau.

`QPTracker.command(q, dq, reference, obstacle)` returns the torques
tau = M q_ddot + h for MuJoCo's motor actuators, and per-tick timings.
The tracker only tracks: references come from jaxpoke.robot (Ruckig).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from jaxpoke.control.collision import (
  ObjectGeometry,
  WitnessSphere,
  object_distances,
  panda_witnesses,
  table_distances,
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
_LOWER = np.tril_indices(7, -1)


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
  table and object clearance of the witness spheres."""

  tau: np.ndarray
  ddq: np.ndarray
  status: str
  relaxed: tuple
  timings: TickTimings
  clipped: bool
  min_distance: np.ndarray


class QPTracker:
  """Stateful wrapper: keeps the pinocchio data, the OSQP workspace and the last command.

  panda: PandaModel (a private copy of panda.xml by default);
  limits: enforced limits; ctrl_range: (7,) [N m] actuator limit the torques
  are checked against (Franka's TAU_MAX).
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
  ):
    self.panda = load_panda() if panda is None else panda
    self.model, self.data = self.panda.pin_model, self.panda.pin_model.createData()
    self.limits = enforced_limits() if limits is None else limits
    self.gains, self.collision, self.box = gains, collision, box
    self.witnesses = panda_witnesses() if witnesses is None else witnesses
    self.radii = np.array([w.radius for w in self.witnesses])
    self.names = [w.name for w in self.witnesses]
    self.ctrl_range = (
      franka_limits().tau_max if ctrl_range is None else np.asarray(ctrl_range, float)
    )
    self.table_height = table_height
    n_w = len(self.witnesses)
    self._parent_index = np.array([w.joint - 1 for w in self.witnesses])
    self._offsets = np.array([w.offset for w in self.witnesses], float)
    self._chain_mask = (np.arange(7)[None, :] <= self._parent_index[:, None]).astype(float)
    self.solver = QPSolver(2 * n_w)
    self.reset()

  def reset(self, q=None):
    """Forgets the last command (next tick starts from zero acceleration, gravity torque)."""
    self.prev_ddq = np.zeros(7)
    self.prev_tau = (
      None
      if q is None
      else np.array(pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, float)))
    )

  def _witness_rows(self, obstacle: Obstacle | None):
    data = self.data
    n = len(self.witnesses)
    # Revolute z joints: column i of a point's Jacobian is z_i x (p - o_i)
    # for the joints i up to the point's parent, from the placements
    # computeAllTerms already holds (one pinocchio call per joint, none per sphere).
    placements = [data.oMi[j] for j in range(1, 8)]
    rotations = np.array([pl.rotation for pl in placements])  # (7, 3, 3)
    origins = np.array([pl.translation for pl in placements])  # (7, 3)
    axes = rotations[:, :, 2]
    parent = self._parent_index
    centres = (rotations[parent] @ self._offsets[:, :, None])[:, :, 0] + origins[parent]
    diff = centres[:, None, :] - origins[None]  # (n, 7, 3)
    ax, ay, az = axes[None, :, 0], axes[None, :, 1], axes[None, :, 2]
    dx, dy, dz = diff[..., 0], diff[..., 1], diff[..., 2]
    jac_p = np.empty((n, 3, 7))
    mask = self._chain_mask
    jac_p[:, 0] = (ay * dz - az * dy) * mask
    jac_p[:, 1] = (az * dx - ax * dz) * mask
    jac_p[:, 2] = (ax * dy - ay * dx) * mask
    d_table, n_table = table_distances(centres, self.radii, self.table_height)
    active = np.ones(2 * n, bool)
    if obstacle is not None:
      g = obstacle.geometry
      c, s = np.cos(obstacle.pose[2]), np.sin(obstacle.pose[2])
      centre_xy = obstacle.pose[:2] + np.array([[c, -s], [s, c]]) @ g.centre
      far = (
        np.linalg.norm(centres[:, :2] - centre_xy, axis=1) - g.bound - self.radii
        > self.collision.d_influence
      )
      if far.all():
        d_obj, n_obj = np.full(n, 1.0), np.zeros((n, 3))
      else:
        d_obj, n_obj = object_distances(g, np.asarray(obstacle.pose, float), centres, self.radii)
      exempt = np.array([name in obstacle.exempt for name in self.names])
      active[n:] = ~exempt
    else:
      d_obj, n_obj = np.full(n, 1.0), np.zeros((n, 3))
      active[n:] = False
    distance = np.concatenate([d_table, d_obj])
    jac_rows = np.empty((2 * n, 7))
    jac_rows[:n] = jac_p[:, 2]  # table normal +z
    jac_rows[n:] = (n_obj[:, :, None] * jac_p).sum(1)
    return distance, jac_rows, active

  def command(self, q, dq, reference: Reference, obstacle: Obstacle | None = None) -> Command:
    """One tick: torques for the measured (q, dq) [rad, rad/s] tracking `reference`."""
    t0 = time.perf_counter()
    q = np.asarray(q, float)
    dq = np.asarray(dq, float)
    pin.computeAllTerms(self.model, self.data, q, dq)
    mass = np.array(self.data.M)  # pinocchio fills the upper triangle
    mass[_LOWER] = mass.T[_LOWER]
    bias = np.array(self.data.nle)
    if self.prev_tau is None:
      self.prev_tau = bias.copy()
    distance, jac_rows, active = self._witness_rows(obstacle)
    state = TrackerState(
      q, dq, mass, bias, self.prev_ddq, self.prev_tau, distance, jac_rows, active
    )
    t1 = time.perf_counter()
    qp = build_qp(state, reference, self.limits, self.gains, self.collision, self.box)
    t2 = time.perf_counter()
    solution = self.solver.solve(qp)
    t3 = time.perf_counter()
    tau = mass @ solution.x + bias
    clipped = bool(np.any(np.abs(tau) > self.ctrl_range))
    tau = np.clip(tau, -self.ctrl_range, self.ctrl_range)
    self.prev_ddq = solution.x
    self.prev_tau = tau
    n = len(self.witnesses)
    min_distance = np.array(
      [distance[:n].min(), distance[n:][active[n:]].min() if active[n:].any() else np.inf]
    )
    return Command(
      tau,
      solution.x,
      solution.status,
      solution.relaxed,
      TickTimings(t1 - t0, t2 - t1, t3 - t2),
      clipped,
      min_distance,
    )
