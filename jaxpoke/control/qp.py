"""The tracking QP of one control tick: build it (numpy) and solve it (OSQP).

Decision variable: x = q_ddot (7,) [rad/s^2], the commanded joint acceleration.

    minimise   |x - q_ddot_des|^2,
    q_ddot_des = q_ddot_ref - Ks (q - q_ref) - Kd (q_dot - q_dot_ref),
    subject to l <= A x <= u,

with the rows of A (`row_slices`), every one a bound on x over the next
control period dt (MuJoCo's semi-implicit Euler: q_dot+ = q_dot + x dt,
q+ = q + q_dot+ dt):

- "acceleration" (I):  |x| <= ddq_max.
- "jerk" (I):          |x - x_prev| <= dddq_max dt (x_prev: last command).
- "position" (I):      q_min <= q + q_dot dt + x dt^2 <= q_max.
- "velocity" (I):      the velocity damper "can still brake": q_dot + x dt lies
  within +-min(dq_max, sqrt(2 a_brake gap)), gap = distance of q + q_dot dt to
  the range end, a_brake = brake_fraction x ddq_max.
- "torque" (M):        -tau_max <= M x + h <= tau_max.
- "torque_rate" (M):   |M x + h - tau_prev| <= dtau_max dt.
- "collision" (J_n):   per witness sphere and obstacle, the velocity damper
  d_dot+ = J_n (q_dot + x dt) >= -xi (d - d_safe) / (d_influence - d_safe)
  while d < d_influence (rows scaled by 1/dt; inactive rows have l = -inf).

Priorities: the box rows are made consistent before the solver sees them
(acceleration beats position and velocity, which beat jerk), so the box part
is never infeasible; `QPSolver` relaxes the torque-rate rows, then the jerk
rows, then the collision rows, if OSQP still reports the problem infeasible
(counted in `Solution.relaxed`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp

from jaxpoke.control.limits import TrackerLimits

NUM_JOINTS = 7
BOX_BLOCKS = ("acceleration", "jerk", "position", "velocity")
MATRIX_BLOCKS = ("torque", "torque_rate")
INF = np.inf
# Blocks given up, in this order, when OSQP finds the QP infeasible: Franka's
# torque-rate and jerk limits protect the gearbox; collisions and the joint
# range, velocity, acceleration and torque limits are kept to the last.
RELAX_ORDER = ("torque_rate", "jerk", "collision")


class TrackerState(NamedTuple):
  """What the QP needs of the robot now.

  q, dq: (7,) [rad], [rad/s] measured; mass_matrix: (7, 7) [kg m^2] M(q);
  bias: (7,) [N m] h(q, dq) = Coriolis + gravity (tau = M q_ddot + h);
  prev_ddq: (7,) [rad/s^2] last commanded acceleration; prev_tau: (7,) [N m]
  last commanded torque; collision_distance: (C,) [m] signed distances;
  collision_jacobian: (C, 7) [m/rad] n^T J_p rows (d_dot = row @ dq);
  collision_active: (C,) bool, rows to enforce.
  """

  q: np.ndarray
  dq: np.ndarray
  mass_matrix: np.ndarray
  bias: np.ndarray
  prev_ddq: np.ndarray
  prev_tau: np.ndarray
  collision_distance: np.ndarray
  collision_jacobian: np.ndarray
  collision_active: np.ndarray


class Reference(NamedTuple):
  """q: (7,) [rad]; dq: (7,) [rad/s]; ddq: (7,) [rad/s^2] reference sample."""

  q: np.ndarray
  dq: np.ndarray
  ddq: np.ndarray


@dataclasses.dataclass(frozen=True)
class Gains:
  """PD gains of q_ddot_des: stiffness [1/s^2], damping [1/s] (critically damped default)."""

  stiffness: float = 1600.0
  damping: float = 80.0


@dataclasses.dataclass(frozen=True)
class CollisionSettings:
  """Velocity damper: d_influence [m] where it starts, d_safe [m] it never crosses, xi [m/s]."""

  d_influence: float = 0.03
  d_safe: float = 0.002
  xi: float = 0.5


@dataclasses.dataclass(frozen=True)
class BoxSettings:
  """brake_fraction: share of ddq_max the velocity damper plans to brake with."""

  brake_fraction: float = 0.5


class QP(NamedTuple):
  """min 0.5 x^T P x + q^T x s.t. l <= A x <= u.

  P: (7, 7); q: (7,); A: (R, 7) dense, rows as `row_slices`; l, u: (R,).
  """

  P: np.ndarray
  q: np.ndarray
  A: np.ndarray
  l: np.ndarray
  u: np.ndarray


def row_slices(num_collision: int) -> dict[str, slice]:
  """Row ranges of A by block name, for `num_collision` collision rows."""
  out, start = {}, 0
  for name in BOX_BLOCKS + MATRIX_BLOCKS:
    out[name] = slice(start, start + NUM_JOINTS)
    start += NUM_JOINTS
  out["collision"] = slice(start, start + num_collision)
  return out


def desired_acceleration(state: TrackerState, reference: Reference, gains: Gains) -> np.ndarray:
  """q_ddot_des (7,) [rad/s^2] = q_ddot_ref - Ks (q - q_ref) - Kd (dq - dq_ref)."""
  return (
    reference.ddq
    - gains.stiffness * (state.q - reference.q)
    - gains.damping * (state.dq - reference.dq)
  )


def box_bounds(state: TrackerState, limits: TrackerLimits, box: BoxSettings = BoxSettings()):
  """Lower and upper bounds (4, 7) of x from the box blocks, made consistent.

  Rows follow BOX_BLOCKS. Acceleration wins over position and velocity, which
  win over jerk: each lower-priority interval is moved to touch the
  higher-priority intersection when they do not overlap.
  """
  dt = limits.dt
  q, dq = state.q, state.dq
  lo, hi = np.empty((4, NUM_JOINTS)), np.empty((4, NUM_JOINTS))
  lo[0], hi[0] = -limits.ddq_max, limits.ddq_max
  jerk = limits.dddq_max * dt
  lo[1], hi[1] = state.prev_ddq - jerk, state.prev_ddq + jerk
  q_pred = q + dq * dt
  gap_hi, gap_lo = limits.q_max - q_pred, q_pred - limits.q_min
  lo[2], hi[2] = -gap_lo / dt**2, gap_hi / dt**2
  brake2 = 2 * box.brake_fraction * limits.ddq_max
  v_hi = np.minimum(limits.dq_max, np.sqrt(brake2 * np.maximum(gap_hi, 0.0)))
  v_lo = -np.minimum(limits.dq_max, np.sqrt(brake2 * np.maximum(gap_lo, 0.0)))
  lo[3], hi[3] = (v_lo - dq) / dt, (v_hi - dq) / dt
  # Position and velocity rows against the acceleration limit, then jerk
  # against all three (rows 0, 2, 3 = the safety box).
  lo[2:], hi[2:] = _touch(lo[2:], hi[2:], lo[0], hi[0])
  safe_lo = np.maximum(np.maximum(lo[0], lo[2]), lo[3])
  safe_hi = np.minimum(np.minimum(hi[0], hi[2]), hi[3])
  lo[1], hi[1] = _touch(lo[1], hi[1], np.minimum(safe_lo, safe_hi), np.maximum(safe_lo, safe_hi))
  return lo, hi


def _touch(lo, hi, ref_lo, ref_hi):
  """Moves [lo, hi] to overlap [ref_lo, ref_hi] where they are disjoint (elementwise)."""
  lo = np.where(lo > ref_hi, ref_hi, lo)
  hi = np.where(hi < ref_lo, ref_lo, hi)
  return np.minimum(lo, hi), np.maximum(lo, hi)


def build_qp(
  state: TrackerState,
  reference: Reference,
  limits: TrackerLimits,
  gains: Gains = Gains(),
  collision: CollisionSettings = CollisionSettings(),
  box: BoxSettings = BoxSettings(),
) -> QP:
  """The QP of one tick (see the module docstring for every row)."""
  dt = limits.dt
  n_c = len(state.collision_distance)
  rows = row_slices(n_c)
  n_rows = rows["collision"].stop
  a = np.zeros((n_rows, NUM_JOINTS))
  lower = np.empty(n_rows)
  upper = np.empty(n_rows)
  eye = np.eye(NUM_JOINTS)
  box_lo, box_hi = box_bounds(state, limits, box)
  n_box = len(BOX_BLOCKS) * NUM_JOINTS  # the box blocks come first, in order
  a[:n_box] = np.tile(eye, (len(BOX_BLOCKS), 1))
  lower[:n_box], upper[:n_box] = box_lo.ravel(), box_hi.ravel()
  m, h = state.mass_matrix, state.bias
  a[rows["torque"]] = m
  lower[rows["torque"]], upper[rows["torque"]] = -limits.tau_max - h, limits.tau_max - h
  a[rows["torque_rate"]] = m
  step = limits.dtau_max * dt
  lower[rows["torque_rate"]] = state.prev_tau - step - h
  upper[rows["torque_rate"]] = state.prev_tau + step - h
  if n_c:
    jac = state.collision_jacobian
    d = state.collision_distance
    span = collision.d_influence - collision.d_safe
    allowed = -collision.xi * (d - collision.d_safe) / span  # [m/s] slowest approach
    # Row scaled by 1/dt: J_n x >= (allowed - J_n dq) / dt.
    bound = (allowed - jac @ state.dq) / dt
    active = np.asarray(state.collision_active, bool) & (d < collision.d_influence)
    a[rows["collision"]] = jac
    lower[rows["collision"]] = np.where(active, bound, -INF)
    upper[rows["collision"]] = INF
  x_des = desired_acceleration(state, reference, gains)
  return QP(P=eye.copy(), q=-x_des, A=a, l=lower, u=upper)


def structure(num_collision: int) -> np.ndarray:
  """(R, 7) bool: the structural non-zeros of A (identity blocks, dense matrix rows)."""
  rows = row_slices(num_collision)
  mask = np.zeros((rows["collision"].stop, NUM_JOINTS), bool)
  for name in BOX_BLOCKS:
    mask[rows[name]] = np.eye(NUM_JOINTS, dtype=bool)
  for name in MATRIX_BLOCKS + ("collision",):
    mask[rows[name]] = True
  return mask


class Solution(NamedTuple):
  """x: (7,) [rad/s^2]; status: OSQP status string; iterations: int;
  relaxed: () tuple of relaxed block names ('' none); solved: bool."""

  x: np.ndarray
  status: str
  iterations: int
  relaxed: tuple
  solved: bool


DEFAULT_OSQP_SETTINGS = dict(
  verbose=False,
  polishing=False,
  warm_starting=True,
  adaptive_rho_interval=25,
  eps_abs=1e-4,
  eps_rel=1e-4,
  max_iter=400,
  check_termination=5,
)


class QPSolver:
  """OSQP on a fixed sparsity pattern: `setup` once, then `update` values only.

  Warm-started from the previous tick. If OSQP reports the problem
  infeasible (or stops early), the torque-rate rows and then the collision
  rows are relaxed (bounds set to +-inf, pattern unchanged) and the problem
  solved again; `Solution.relaxed` says which.
  """

  def __init__(self, num_collision: int, **settings):
    self.num_collision = num_collision
    self.rows = row_slices(num_collision)
    mask = structure(num_collision)
    r, c = np.nonzero(mask)
    order = np.lexsort((r, c))  # CSC: by column, then row
    self._r, self._c = r[order], c[order]
    self._n_rows = mask.shape[0]
    self._settings = dict(DEFAULT_OSQP_SETTINGS, **settings)
    self._solver = None
    self._p = None

  def _setup(self, qp: QP):
    a = sp.csc_matrix((np.ones(len(self._r)), (self._r, self._c)), shape=(self._n_rows, NUM_JOINTS))
    self._p = qp.P.copy()
    self._solver = osqp.OSQP()
    self._solver.setup(
      P=sp.csc_matrix(np.triu(qp.P)), q=qp.q, A=a, l=qp.l, u=qp.u, **self._settings
    )
    self._update_matrices(qp)

  def _update_matrices(self, qp: QP):
    if not np.array_equal(qp.P, self._p):  # build_qp's P is constant: set once
      raise ValueError("QPSolver keeps P fixed; build a new solver for another P")
    self._solver.update(Ax=qp.A[self._r, self._c], q=qp.q, l=qp.l, u=qp.u)

  def solve(self, qp: QP) -> Solution:
    """Solves `qp` (same row layout as at construction)."""
    if qp.A.shape != (self._n_rows, NUM_JOINTS):
      raise ValueError(f"QP has {qp.A.shape[0]} rows, solver was built for {self._n_rows}")
    if self._solver is None:
      self._setup(qp)
    else:
      self._update_matrices(qp)
    result = self._solver.solve(raise_error=False)
    status = result.info.status
    iterations = int(result.info.iter)
    relaxed: tuple = ()
    if not _ok(status):
      l, u = qp.l.copy(), qp.u.copy()
      for block in RELAX_ORDER:
        rows = self.rows[block]
        l[rows], u[rows] = -INF, INF
        relaxed = relaxed + (block,)
        self._solver.update(l=l, u=u)
        result = self._solver.solve(raise_error=False)
        status = result.info.status
        iterations += int(result.info.iter)
        if _ok(status):
          break
    x = np.asarray(result.x, float)
    solved = _ok(status) and np.all(np.isfinite(x))
    if solved:  # OSQP meets bounds to eps; the box rows (consistent) are met exactly
      n_box = len(BOX_BLOCKS) * NUM_JOINTS
      keep = [k for k, b in enumerate(BOX_BLOCKS) if b not in relaxed]
      lo = qp.l[:n_box].reshape(-1, NUM_JOINTS)[keep].max(0)
      hi = qp.u[:n_box].reshape(-1, NUM_JOINTS)[keep].min(0)
      x = np.clip(x, np.minimum(lo, hi), np.maximum(lo, hi))
    if not solved:  # never happens with a consistent box; keep the robot braking
      x = np.clip(-qp.q, qp.l[:NUM_JOINTS], qp.u[:NUM_JOINTS])
    return Solution(x, status, iterations, relaxed, bool(solved))


def _ok(status: str) -> bool:
  return status in ("solved", "solved inaccurate")


def solve(qp: QP, **settings) -> Solution:
  """One-shot solve of a QP (a fresh OSQP; tests and scripts). Trackers use QPSolver."""
  n_c = qp.A.shape[0] - row_slices(0)["collision"].start
  return QPSolver(n_c, **settings).solve(qp)
