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
rows, then the collision rows, if the problem is still infeasible (counted
in `Solution.relaxed`).

Solving: P = I makes the QP a projection of x_des. `QPSolver` first tries the
exact solutions of jaxpoke.control.projection (clip to the box, or the box
and one binding row: ~99% of an episode's ticks, no OSQP), and asks OSQP
(warm-started, fixed sparsity pattern) only where those cannot decide.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp

from jaxpoke.control import projection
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


# The inputs of a tick, stacked as s = [q, dq, prev_ddq, bias, prev_tau, q_ref,
# dq_ref, ddq_ref, 1] (57,): every bound of the QP that is affine in them comes
# out of one matrix product (_Constants.affine @ s), ~20 numpy calls fewer per
# tick (each ~1-3 us on a 7-vector, whatever it computes).
_INPUTS = ("q", "dq", "prev_ddq", "bias", "prev_tau", "q_ref", "dq_ref", "ddq_ref")
# The affine outputs, 7 rows each, in this order. The box blocks' upper bounds
# are carried negated ("-"), so that one np.minimum moves a lower and an upper
# bound at once, and one np.maximum intersects two intervals.
_AFFINE = (
  "braking_lo",  # 2 a_brake (q_pred - q_min) / dt^2, q_pred = q + dq dt (semi-implicit Euler)
  "braking_hi",  # 2 a_brake (q_max - q_pred) / dt^2
  "jerk_lo",  # prev_ddq - dddq_max dt
  "-jerk_hi",  # -(prev_ddq + dddq_max dt)
  "position_lo",  # (q_min - q_pred) / dt^2
  "-position_hi",  # -(q_max - q_pred) / dt^2
  "velocity_lo",  # -dq / dt (and -v_max_lo / dt = -sqrt(braking_lo), not affine)
  "-velocity_hi",  # dq / dt (and -v_max_hi / dt)
  "torque_lo",  # -tau_max - bias
  "torque_rate_lo",  # prev_tau - dtau_max dt - bias
  "torque_hi",  # tau_max - bias
  "torque_rate_hi",  # prev_tau + dtau_max dt - bias
  "q_linear",  # -x_des = -(ddq_ref - Ks (q - q_ref) - Kd (dq - dq_ref))
)


class _Constants(NamedTuple):
  """What build_qp needs of (limits, gains, box) besides the state."""

  affine: np.ndarray  # (7 len(_AFFINE), 57) the affine bounds, as above
  ddq_max: np.ndarray  # (7,) [rad/s^2]
  neg_ddq_max: np.ndarray  # (7,)
  ddq_max4: np.ndarray  # (4, 7) ddq_max in every row
  neg_ddq_max2: np.ndarray  # (2, 7) -ddq_max in both rows
  dq_max_rate: np.ndarray  # (2, 7) dq_max / dt in both rows [rad/s^2]


_CONSTANTS: dict = {}
_ONE = np.ones(1)
_DEFAULT_GAINS = Gains()


def _affine_map(limits: TrackerLimits, gains: Gains, box: BoxSettings) -> np.ndarray:
  """The rows of _AFFINE as coefficients of s (see _INPUTS)."""
  dt = limits.dt
  eye = np.eye(NUM_JOINTS)
  brake = 2 * box.brake_fraction * np.asarray(limits.ddq_max, float) / dt**2
  terms = {  # output: ({input: coefficient (scalar or (7,), times the identity)}, constant (7,))
    "braking_lo": ({"q": brake, "dq": brake * dt}, -brake * limits.q_min),
    "braking_hi": ({"q": -brake, "dq": -brake * dt}, brake * limits.q_max),
    "jerk_lo": ({"prev_ddq": 1.0}, -limits.dddq_max * dt),
    "-jerk_hi": ({"prev_ddq": -1.0}, -limits.dddq_max * dt),
    "position_lo": ({"q": -1 / dt**2, "dq": -1 / dt}, limits.q_min / dt**2),
    "-position_hi": ({"q": 1 / dt**2, "dq": 1 / dt}, -limits.q_max / dt**2),
    "velocity_lo": ({"dq": -1 / dt}, 0.0),
    "-velocity_hi": ({"dq": 1 / dt}, 0.0),
    "torque_lo": ({"bias": -1.0}, -limits.tau_max),
    "torque_rate_lo": ({"prev_tau": 1.0, "bias": -1.0}, -limits.dtau_max * dt),
    "torque_hi": ({"bias": -1.0}, limits.tau_max),
    "torque_rate_hi": ({"prev_tau": 1.0, "bias": -1.0}, limits.dtau_max * dt),
    "q_linear": (
      {
        "q": gains.stiffness,
        "dq": gains.damping,
        "q_ref": -gains.stiffness,
        "dq_ref": -gains.damping,
        "ddq_ref": -1.0,
      },
      0.0,
    ),
  }
  out = np.zeros((NUM_JOINTS * len(_AFFINE), NUM_JOINTS * len(_INPUTS) + 1))
  for k, name in enumerate(_AFFINE):
    coefficients, constant = terms[name]
    rows = slice(NUM_JOINTS * k, NUM_JOINTS * (k + 1))
    for source, coefficient in coefficients.items():
      j = _INPUTS.index(source)
      out[rows, NUM_JOINTS * j : NUM_JOINTS * (j + 1)] = np.multiply(coefficient, eye)
    out[rows, -1] = constant
  return out


def _constants(limits: TrackerLimits, gains: Gains, box: BoxSettings) -> _Constants:
  """The constants of (limits, gains, box), computed once per triple of objects.

  The tracker builds a QP every millisecond from the same settings, so they are
  read once (treat them as immutable).
  """
  key = (id(limits), id(gains), id(box))
  hit = _CONSTANTS.get(key)
  if hit is not None and hit[0] is limits and hit[1] is gains and hit[2] is box:
    return hit[3]
  dt = limits.dt
  ddq_max = np.asarray(limits.ddq_max, float)
  constants = _Constants(
    _affine_map(limits, gains, box),
    ddq_max.copy(),
    -ddq_max,
    np.tile(ddq_max, (4, 1)),
    np.tile(-ddq_max, (2, 1)),
    np.tile(np.asarray(limits.dq_max, float) / dt, (2, 1)),
  )
  for array in constants:
    array.flags.writeable = False
  if len(_CONSTANTS) > 16:  # a few settings per process
    _CONSTANTS.clear()
  _CONSTANTS[key] = (limits, gains, box, constants)
  return constants


def box_bounds(state: TrackerState, limits: TrackerLimits, box: BoxSettings = BoxSettings()):
  """Lower and upper bounds (4, 7) of x from the box blocks, made consistent.

  Rows follow BOX_BLOCKS. Acceleration wins over position and velocity, which
  win over jerk: each lower-priority interval is moved to touch the
  higher-priority intersection when they do not overlap.
  """
  zero, none = np.zeros(NUM_JOINTS), np.zeros(0)
  c = _constants(limits, _DEFAULT_GAINS, box)  # the gains only enter q
  state = state._replace(bias=zero, prev_tau=zero)  # only the torque rows need them
  lower, upper, _ = _bounds(state, Reference(zero, zero, zero), c, none, none)
  n_box = len(BOX_BLOCKS) * NUM_JOINTS
  return lower[:n_box].reshape(-1, NUM_JOINTS), upper[:n_box].reshape(-1, NUM_JOINTS)


def _bounds(state: TrackerState, reference: Reference, c: _Constants, collision_lo, collision_hi):
  """The QP's bounds (lower, upper) in row_slices order, the collision rows' given,
  and its linear term q (7,) = -x_des."""
  inputs = np.concatenate(
    (state.q, state.dq, state.prev_ddq, state.bias, state.prev_tau, *reference, _ONE)
  )
  y = c.affine.dot(inputs).reshape(len(_AFFINE), NUM_JOINTS)  # .dot: faster than @ here
  # The velocity damper: q_dot + x dt within -+v_max, v_max = min(dq_max, sqrt(2 a gap)).
  y[6:8] -= np.minimum(c.dq_max_rate, np.sqrt(np.maximum(y[0:2], 0.0)))  # v_max / dt
  # Position and velocity rows [lo; -hi] against the acceleration limit, then
  # jerk against all three (the safety box). Every row has lo <= hi by
  # construction, so moving an interval to touch another is a min and a max.
  np.minimum(y[4:8], c.ddq_max4, out=y[4:8])
  safe = np.maximum(c.neg_ddq_max2, np.maximum(y[4:6], y[6:8]))  # [safe_lo; -safe_hi]
  reach = np.maximum(safe, -safe[::-1])  # [max(safe_lo, safe_hi); -min(safe_lo, safe_hi)]
  np.minimum(y[2:4], reach, out=y[2:4])
  box_hi = -y[3:8:2]  # jerk, position, velocity
  lower = np.concatenate((c.neg_ddq_max, y[2], y[4], y[6], y[8:10].ravel(), collision_lo))
  upper = np.concatenate((c.ddq_max, box_hi.ravel(), y[10:12].ravel(), collision_hi))
  return lower, upper, y[12]


def build_qp(
  state: TrackerState,
  reference: Reference,
  limits: TrackerLimits,
  gains: Gains = Gains(),
  collision: CollisionSettings = CollisionSettings(),
  box: BoxSettings = BoxSettings(),
) -> QP:
  """The QP of one tick (see the module docstring for every row).

  P is a shared read-only identity; A, l, u are new arrays each call.
  `limits`, `gains` and `box` are read once per object (see _constants).
  """
  d = state.collision_distance
  active = np.asarray(state.collision_active, bool) & (d < collision.d_influence)
  if np.count_nonzero(active):
    # Row scaled by 1/dt: J_n x >= (allowed - J_n dq) / dt, allowed [m/s] the slowest approach.
    span = collision.d_influence - collision.d_safe
    allowed = -collision.xi * (d - collision.d_safe) / span
    bound = (allowed - state.collision_jacobian.dot(state.dq)) / limits.dt
    collision_lo = np.where(active, bound, -INF)
  else:
    collision_lo = _filled(len(d), -INF)
  c = _constants(limits, gains, box)
  lower, upper, linear = _bounds(state, reference, c, collision_lo, _filled(len(d), INF))
  # Blocks in row_slices order: the box blocks (identity rows) come first.
  a = np.concatenate((_BOX_ROWS, state.mass_matrix, state.mass_matrix, state.collision_jacobian))
  return QP(P=_IDENTITY, q=linear, A=a, l=lower, u=upper)


@functools.lru_cache(maxsize=8)
def _filled(n: int, value: float) -> np.ndarray:
  """A read-only (n,) array of `value` (bounds of rows not enforced)."""
  out = np.full(n, value)
  out.flags.writeable = False
  return out


_N_BOX = len(BOX_BLOCKS) * NUM_JOINTS
_BOX_ROWS = np.tile(np.eye(NUM_JOINTS), (len(BOX_BLOCKS), 1))
_BOX_ROWS.flags.writeable = False
_IDENTITY = np.eye(NUM_JOINTS)
_IDENTITY.flags.writeable = False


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
  """x: (7,) [rad/s^2]; status: OSQP status string ("solved" when no OSQP was
  needed); iterations: OSQP iterations, all tries; relaxed: tuple of relaxed
  block names (() none); solved: bool; method: what found x: "box" (clip of
  x_des), "one_row" (one binding row, exact), "osqp", or "fallback" (nothing
  solved: x_des clipped to the acceleration limit)."""

  x: np.ndarray
  status: str
  iterations: int
  relaxed: tuple
  solved: bool
  method: str = "osqp"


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

_SAFE_BOX = [k for k, b in enumerate(BOX_BLOCKS) if b != "jerk"]


class QPSolver:
  """Exact projection first, then OSQP on a fixed sparsity pattern (`setup` once,
  `update` values only, warm-started from its last solve).

  For each relaxation stage (none, then RELAX_ORDER one block more at a
  time) `projection.project` tries to solve the QP exactly; where it cannot
  decide, OSQP does. A stage certified (or reported by OSQP) infeasible moves
  on to the next; relaxed rows get bounds +-inf, the pattern is unchanged.
  `Solution.relaxed` says which blocks were given up, `Solution.method` who
  solved. projection=False: OSQP only (the solver before the exact path).
  """

  def __init__(self, num_collision: int, projection: bool = True, **settings):
    self.num_collision = num_collision
    self.projection = projection
    self.rows = row_slices(num_collision)
    mask = structure(num_collision)
    r, c = np.nonzero(mask)
    order = np.lexsort((r, c))  # CSC: by column, then row
    self._r, self._c = r[order], c[order]
    self._n_rows = mask.shape[0]
    self._settings = dict(DEFAULT_OSQP_SETTINGS, **settings)
    self._solver = None
    self._p = None
    # Rows still enforced at each relaxation stage (none relaxed, then RELAX_ORDER).
    self._enforced = []
    for stage in range(len(RELAX_ORDER) + 1):
      enforced = np.ones(self._n_rows, bool)
      for block in RELAX_ORDER[:stage]:
        enforced[self.rows[block]] = False
      self._enforced.append(enforced)

  def _setup(self, qp: QP):
    a = sp.csc_matrix((np.ones(len(self._r)), (self._r, self._c)), shape=(self._n_rows, NUM_JOINTS))
    self._p = qp.P
    self._solver = osqp.OSQP()
    self._solver.setup(
      P=sp.csc_matrix(np.triu(qp.P)), q=qp.q, A=a, l=qp.l, u=qp.u, **self._settings
    )
    self._update_matrices(qp)

  def _update_matrices(self, qp: QP):
    if qp.P is not self._p and not np.array_equal(qp.P, self._p):  # build_qp's P is constant
      raise ValueError("QPSolver keeps P fixed; build a new solver for another P")
    self._solver.update(Ax=qp.A[self._r, self._c], q=qp.q, l=qp.l, u=qp.u)

  def solve(self, qp: QP) -> Solution:
    """Solves `qp` (same row layout as at construction)."""
    if qp.A.shape != (self._n_rows, NUM_JOINTS):
      raise ValueError(f"QP has {qp.A.shape[0]} rows, solver was built for {self._n_rows}")
    exact = self.projection and (qp.P is _IDENTITY or np.array_equal(qp.P, _IDENTITY))
    box_l = qp.l[:_N_BOX].reshape(len(BOX_BLOCKS), NUM_JOINTS)
    box_u = qp.u[:_N_BOX].reshape(len(BOX_BLOCKS), NUM_JOINTS)
    x_des = -qp.q
    iterations, status, result, osqp_loaded = 0, "", None, False
    unreachable = None  # matrix rows certified unreachable in the last stage's box
    for stage, enforced in enumerate(self._enforced):
      relaxed = RELAX_ORDER[:stage]
      # The same box (only jerk widens it) with a certified row still enforced: infeasible.
      same_box = unreachable is not None and relaxed[-1] != "jerk"
      if same_box and np.count_nonzero(enforced[_N_BOX:][unreachable]):
        continue
      l, u = qp.l, qp.u
      if stage:  # the relaxed blocks' rows are no longer enforced
        l, u = np.where(enforced, l, -INF), np.where(enforced, u, INF)
      unreachable = None
      if exact:
        keep = _SAFE_BOX if "jerk" in relaxed else slice(None)
        lo, hi = box_l[keep].max(0), box_u[keep].min(0)
        if not np.count_nonzero(lo > hi):  # an empty box is OSQP's to report
          found = projection.project(x_des, lo, hi, qp.A[_N_BOX:], l[_N_BOX:], u[_N_BOX:])
          if found.status == projection.OPTIMAL:
            return Solution(found.x, "solved", iterations, relaxed, True, found.method)
          if found.status == projection.INFEASIBLE:
            unreachable = found.unreachable
            continue
      if self._solver is None:
        self._setup(qp)
      elif not osqp_loaded:
        self._update_matrices(qp)
      osqp_loaded = True
      if stage:
        self._solver.update(l=l, u=u)
      result = self._solver.solve(raise_error=False)
      status = result.info.status
      iterations += int(result.info.iter)
      if _ok(status):
        break
    if result is None:  # every stage certified infeasible, OSQP never asked
      status = "primal infeasible"
    x = np.asarray(result.x, float) if result is not None else x_des
    solved = _ok(status) and np.all(np.isfinite(x))
    if solved:  # OSQP meets bounds to eps; the box rows (consistent) are met exactly
      keep = [k for k, b in enumerate(BOX_BLOCKS) if b not in relaxed]
      lo, hi = box_l[keep].max(0), box_u[keep].min(0)
      x = np.clip(x, np.minimum(lo, hi), np.maximum(lo, hi))
    else:  # never happens with a consistent box; keep the robot braking
      x = np.clip(x_des, qp.l[:NUM_JOINTS], qp.u[:NUM_JOINTS])
    return Solution(x, status, iterations, relaxed, bool(solved), "osqp" if solved else "fallback")


def _ok(status: str) -> bool:
  return status in ("solved", "solved inaccurate")


def solve(qp: QP, **settings) -> Solution:
  """One-shot solve of a QP (a fresh solver; tests and scripts). Trackers use QPSolver.

  settings: `projection` (bool) and OSQP settings.
  """
  n_c = qp.A.shape[0] - row_slices(0)["collision"].start
  return QPSolver(n_c, **settings).solve(qp)
