"""The exact projection path of QPSolver against OSQP alone, on random tracker QPs."""

import collections

import numpy as np
import osqp
import scipy.sparse as sp

from jaxpoke.control import (
  QPSolver,
  Reference,
  TrackerState,
  build_qp,
  enforced_limits,
  projection,
  row_slices,
)
from jaxpoke.control.qp import RELAX_ORDER
from jaxpoke.robot import mass_matrix

# [rad/s^2] Exact path against OSQP polished at eps 1e-10 (OSQP's own error
# is ~1e-7 there; the tracker's OSQP at eps 1e-4 differs by up to ~0.1).
_TOLERANCE = 1e-5
# OSQP run to (near) exactness with its own rho adaptation (the tracker's
# fixed 25-iteration interval stalls at eps 1e-10), in the reference and in
# the projection solver's OSQP fallback alike, so both decide feasibility alike.
_ACCURATE = {
  "eps_abs": 1e-10,
  "eps_rel": 1e-10,
  "max_iter": 200_000,
  "polishing": True,
  "adaptive_rho_interval": 0,
  "check_termination": 25,
}
# [N m, rad/s^2] OSQP at the tracker's eps 1e-4 meets the rows to this (test_control_qp).
_OSQP_BOUND_TOL = 1e-2
_NUM_COLLISION = 16
LIMITS = enforced_limits()


def _random_qp(rng, scale):
  """A tracker QP at a random state, with x_des = the last command + a pull of size `scale`."""
  q = rng.uniform(LIMITS.q_min, LIMITS.q_max)
  near_end = rng.random(7) < 0.2
  q[near_end] = np.where(
    rng.random(near_end.sum()) < 0.5, LIMITS.q_min[near_end] + 0.01, LIMITS.q_max[near_end] - 0.01
  )
  dq = rng.uniform(-0.3, 0.3, 7) * LIMITS.dq_max
  m = mass_matrix(q)
  bias = rng.normal(0.0, 5.0, 7)
  prev_ddq = rng.uniform(-0.5, 0.5, 7) * LIMITS.ddq_max
  prev_tau = m @ prev_ddq + bias + rng.normal(0.0, 0.2, 7)  # torque rate is 1 N m a tick
  distance = rng.uniform(0.0, 0.15, _NUM_COLLISION)  # a fifth inside the damper's reach
  jacobian = rng.normal(0.0, 0.1, (_NUM_COLLISION, 7))
  active = rng.random(_NUM_COLLISION) < 0.6
  state = TrackerState(q, dq, m, bias, prev_ddq, prev_tau, distance, jacobian, active)
  # q_ref = q, dq_ref = dq: x_des is the reference acceleration itself.
  pull = rng.normal(0.0, 1.0, 7) * rng.uniform(0, 1, 7) ** 3  # mostly along a few joints
  reference = Reference(q, dq, prev_ddq + scale * pull)
  return build_qp(state, reference, LIMITS)


def _reference_solve(qp):
  """(relaxed blocks, x) by a fresh, accurate OSQP per relaxation stage (None, None: unsolved)."""
  for stage in range(len(RELAX_ORDER) + 1):
    l, u = _stage_bounds(qp, RELAX_ORDER[:stage])
    solver = osqp.OSQP()
    solver.setup(
      P=sp.csc_matrix(np.eye(7)),
      q=qp.q,
      A=sp.csc_matrix(qp.A),
      l=l,
      u=u,
      verbose=False,
      **_ACCURATE,
    )
    result = solver.solve(raise_error=False)
    if result.info.status in ("solved", "solved inaccurate"):
      return RELAX_ORDER[:stage], result.x
  return None, None


def _stage_bounds(qp, relaxed):
  rows = row_slices(_NUM_COLLISION)
  l, u = qp.l.copy(), qp.u.copy()
  for block in relaxed:
    l[rows[block]], u[rows[block]] = -np.inf, np.inf
  return l, u


def test_projection_solver_matches_osqp_on_random_qps():
  rng = np.random.default_rng(0)
  fast = QPSolver(_NUM_COLLISION, projection=True, **_ACCURATE)
  paths = collections.Counter()
  moved_by_rows = 0
  for k in range(400):
    qp = _random_qp(rng, scale=(0.1, 1.0, 3.0, 30.0)[k % 4])
    got = fast.solve(qp)
    relaxed, x = _reference_solve(qp)
    paths[got.method] += 1
    if got.method in ("box", "one_row"):  # an exact answer meets its stage's bounds
      l, u = _stage_bounds(qp, got.relaxed)
      assert np.all((qp.A @ got.x >= l - 1e-9) & (qp.A @ got.x <= u + 1e-9)), k
    if relaxed is None and not got.solved:  # both found every stage infeasible
      continue
    if relaxed != got.relaxed:
      # Only where OSQP misses a feasible point on a nearly empty set (it
      # then relaxes more than needed, or nothing solves); the exact path
      # never gives up a block that OSQP keeps.
      assert got.solved and (relaxed is None or len(got.relaxed) < len(relaxed)), (k, got, relaxed)
      paths["osqp missed"] += 1
      continue
    np.testing.assert_allclose(got.x, x, atol=_TOLERANCE, err_msg=f"instance {k}")
    paths["relaxed"] += bool(relaxed)
    if got.method == "one_row":  # the row moved x off the clipped reference
      keep = [0, 2, 3] if "jerk" in relaxed else [0, 1, 2, 3]
      box_lo, box_hi = qp.l[:28].reshape(4, 7)[keep], qp.u[:28].reshape(4, 7)[keep]
      moved_by_rows += np.abs(np.clip(-qp.q, box_lo.max(0), box_hi.min(0)) - x).max() > 1e-2
  # Every path is exercised, so the comparison is not all clip(x_des).
  print(paths, moved_by_rows)
  assert paths["box"] >= 40 and paths["one_row"] >= 40 and paths["osqp"] >= 10, paths
  assert paths["relaxed"] >= 10 and paths["osqp missed"] <= 4, paths
  assert moved_by_rows >= 40, (moved_by_rows, paths)


def test_project_certifies_optimum_infeasibility_and_gives_up():
  x_des = np.array([3.0, 0.0])
  lo, hi = np.full(2, -1.0), np.full(2, 1.0)
  # x_0 + x_1 <= 0.5: the optimum of the box and this row is (1, -0.5)
  # (x_0 held at its bound, x_1 moved off 0 by the row's multiplier).
  found = projection.project(
    x_des, lo, hi, np.array([[1.0, 1.0]]), np.array([-np.inf]), np.array([0.5])
  )
  assert found.status == projection.OPTIMAL and found.method == "one_row"
  np.testing.assert_allclose(found.x, [1.0, -0.5], atol=1e-12)
  # Inside the box, x_0 - x_1 >= 2.5 cannot hold (at most 2).
  found = projection.project(
    x_des, lo, hi, np.array([[1.0, -1.0]]), np.array([2.5]), np.array([np.inf])
  )
  assert found.status == projection.INFEASIBLE
  # Two rows that must both bind: no single-row relaxation meets the other one.
  rows = np.array([[1.0, 1.0], [1.0, -1.0]])
  found = projection.project(x_des, lo, hi, rows, np.full(2, -np.inf), np.array([0.5, 0.5]))
  assert found.status == projection.UNKNOWN
  # Nothing broken: the clip of x_des.
  found = projection.project(x_des, lo, hi, rows, np.full(2, -np.inf), np.full(2, 5.0))
  assert found.method == "box"
  np.testing.assert_array_equal(found.x, [1.0, 0.0])


def test_osqp_ticks_between_exact_ticks_see_the_current_qp():
  """OSQP is loaded with each tick's matrices even after ticks it did not see."""
  rng = np.random.default_rng(1)
  solver = QPSolver(_NUM_COLLISION)  # the tracker's settings
  paths = collections.Counter()
  for k in range(120):
    qp = _random_qp(rng, scale=(0.1, 3.0, 30.0)[k % 3])
    sol = solver.solve(qp)
    paths[sol.method] += 1
    if sol.method == "osqp":
      l, u = _stage_bounds(qp, sol.relaxed)
      assert np.all((qp.A @ sol.x >= l - _OSQP_BOUND_TOL) & (qp.A @ sol.x <= u + _OSQP_BOUND_TOL))
  assert paths["osqp"] >= 10 and paths["box"] + paths["one_row"] >= 30, paths
