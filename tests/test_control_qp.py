"""The tracking QP keeps every limit when the reference breaks it (built and solved)."""

import numpy as np
import pytest

from jaxpoke.control import (
  Gains,
  QPSolver,
  Reference,
  TrackerState,
  build_qp,
  desired_acceleration,
  enforced_limits,
  row_slices,
  solve,
)
from jaxpoke.robot import Q_HOME, mass_matrix

# Solver tolerance on a bound [rad/s^2 or N m] (OSQP eps 1e-4 after its row
# scaling; 1e-2 N m is 0.1% of the smallest torque limit, inside the tracker's 5% margin).
_BOUND_TOL = 1e-2
# Tolerance on the next state's limits [rad], [rad/s].
_STATE_TOL = 1e-6

LIMITS = enforced_limits()
DT = LIMITS.dt


def _state(q, dq, prev_ddq=None, prev_tau=None, distance=(), jac=None):
  m = mass_matrix(q)
  bias = np.zeros(7)  # gravity-free: the bounds are what is tested
  n = len(distance)
  prev_ddq = np.zeros(7) if prev_ddq is None else prev_ddq
  return TrackerState(
    np.asarray(q, float),
    np.asarray(dq, float),
    m,
    bias,
    prev_ddq,
    m @ prev_ddq if prev_tau is None else prev_tau,
    np.asarray(distance, float),
    np.zeros((n, 7)) if jac is None else np.asarray(jac, float),
    np.ones(n, bool),
  )


def _satisfied(qp, x, tol=_BOUND_TOL):
  ax = qp.A @ x
  return np.all(ax >= qp.l - tol) & np.all(ax <= qp.u + tol)


@pytest.mark.parametrize("projection", [True, False])
@pytest.mark.parametrize("case", ["position", "velocity", "acceleration", "torque"])
def test_reference_breaking_a_limit_is_clipped(case, projection):
  q = Q_HOME.copy()
  dq = np.zeros(7)
  ref_q, ref_dq, ref_ddq = q.copy(), np.zeros(7), np.zeros(7)
  if case == "position":  # joint 4 near its upper limit and moving up, reference beyond it
    q[3] = LIMITS.q_max[3] - 0.01
    dq[3] = 0.3
    ref_q[3], ref_dq[3] = LIMITS.q_max[3] + 0.1, 1.0
  elif case == "velocity":
    dq[0] = LIMITS.dq_max[0] - 1e-3
    ref_dq[0], ref_ddq[0] = 3.0, 50.0
  elif case == "acceleration":
    ref_ddq[:] = 100.0
  else:  # huge acceleration on the wrist: torque rows bind first?
    ref_ddq[4:] = 1e4
  # prev command at the desired value so jerk does not hide the tested limit
  state = _state(q, dq, prev_ddq=np.clip(ref_ddq, -LIMITS.ddq_max, LIMITS.ddq_max))
  qp = build_qp(state, Reference(ref_q, ref_dq, ref_ddq), LIMITS)
  x_des = -qp.q
  rows = row_slices(0)
  # Inspect without a solver: the reference's acceleration breaks the built bounds.
  assert not _satisfied(qp, x_des)
  # The box rows are consistent (l <= u) so the QP is feasible.
  assert np.all(qp.l <= qp.u + 1e-12)
  sol = solve(qp, projection=projection)
  assert sol.solved, sol.status
  x = sol.x
  assert _satisfied(qp, x) or sol.relaxed
  dq_next = dq + x * DT
  q_next = q + dq_next * DT
  assert np.all(q_next <= LIMITS.q_max + _STATE_TOL) and np.all(q_next >= LIMITS.q_min - _STATE_TOL)
  assert np.all(np.abs(dq_next) <= LIMITS.dq_max + _STATE_TOL)
  assert np.all(np.abs(x) <= LIMITS.ddq_max + _BOUND_TOL)
  tau = state.mass_matrix @ x + state.bias
  assert np.all(np.abs(tau) <= LIMITS.tau_max + _BOUND_TOL)
  assert (
    np.all(np.abs(tau - state.prev_tau) <= LIMITS.dtau_max * DT + _BOUND_TOL)
    or "torque_rate" in sol.relaxed
  )
  assert rows["torque"].stop - rows["torque"].start == 7


def test_jerk_rows_relative_to_previous_command():
  q = Q_HOME.copy()
  prev = np.full(7, 2.0)
  state = _state(q, np.zeros(7), prev_ddq=prev, prev_tau=mass_matrix(q) @ prev)
  qp = build_qp(state, Reference(q, np.zeros(7), np.full(7, -10.0)), LIMITS)
  jerk = row_slices(0)["jerk"]
  np.testing.assert_allclose(qp.l[jerk], prev - LIMITS.dddq_max * DT)
  np.testing.assert_allclose(qp.u[jerk], prev + LIMITS.dddq_max * DT)
  x = solve(qp).x
  assert np.all(np.abs(x - prev) <= LIMITS.dddq_max * DT + _BOUND_TOL)


@pytest.mark.parametrize("projection", [True, False])
def test_collision_damper_row(projection):
  q = Q_HOME.copy()
  jac = np.zeros((1, 7))
  jac[0, 1] = 0.5  # d_dot = 0.5 dq_2
  dq = np.zeros(7)
  dq[1] = -0.112  # approaching at 0.056 m/s, just above the damper's 0.054
  state = _state(q, dq, distance=[0.005], jac=jac)
  qp = build_qp(state, Reference(q, dq, np.zeros(7)), LIMITS)
  row = row_slices(1)["collision"]
  assert np.isfinite(qp.l[row]).all()  # active inside the influence distance
  x = solve(qp, projection=projection).x
  d_dot_next = jac[0] @ (dq + x * DT)
  from jaxpoke.control import CollisionSettings

  c = CollisionSettings()
  assert d_dot_next >= -c.xi * (0.005 - c.d_safe) / (c.d_influence - c.d_safe) - 1e-4
  far = build_qp(_state(q, dq, distance=[0.5], jac=jac), Reference(q, dq, np.zeros(7)), LIMITS)
  assert np.isneginf(far.l[row]).all()


def test_fixed_pattern_warm_start_updates():
  solver = QPSolver(0)
  q = Q_HOME.copy()
  for k in range(20):
    ref = Reference(q + 0.01 * k, np.zeros(7), np.zeros(7))
    sol = solver.solve(build_qp(_state(q, np.zeros(7)), ref, LIMITS))
    assert sol.solved


def _touch(lo, hi, ref_lo, ref_hi):
  lo = np.where(lo > ref_hi, ref_hi, lo)
  hi = np.where(hi < ref_lo, ref_lo, hi)
  return np.minimum(lo, hi), np.maximum(lo, hi)


def test_built_bounds_match_the_formulas():
  """build_qp's fused arithmetic against the module docstring's rows, written out."""
  rng = np.random.default_rng(0)
  dt, brake = DT, 2 * 0.5 * LIMITS.ddq_max
  for k in range(50):
    q = rng.uniform(LIMITS.q_min, LIMITS.q_max)
    j = k % 7  # near an end of its range
    q[j] = LIMITS.q_min[j] + 0.002 if k % 2 else LIMITS.q_max[j] - 0.002
    dq = rng.normal(0.0, 1.0, 7)
    state = _state(q, dq, prev_ddq=rng.normal(0, 5, 7), prev_tau=rng.normal(0, 10, 7))
    state = state._replace(bias=rng.normal(0, 10, 7))
    ref = Reference(q + rng.normal(0, 0.01, 7), rng.normal(0, 1, 7), rng.normal(0, 10, 7))
    qp = build_qp(state, ref, LIMITS)
    q_pred = q + dq * dt
    gap_lo, gap_hi = q_pred - LIMITS.q_min, LIMITS.q_max - q_pred
    v_hi = np.minimum(LIMITS.dq_max, np.sqrt(brake * np.maximum(gap_hi, 0)))
    v_lo = -np.minimum(LIMITS.dq_max, np.sqrt(brake * np.maximum(gap_lo, 0)))
    acc = (-LIMITS.ddq_max, LIMITS.ddq_max)
    pos = _touch(-gap_lo / dt**2, gap_hi / dt**2, *acc)
    vel = _touch((v_lo - dq) / dt, (v_hi - dq) / dt, *acc)
    safe_lo, safe_hi = (
      np.maximum.reduce([acc[0], pos[0], vel[0]]),
      np.minimum.reduce([acc[1], pos[1], vel[1]]),
    )
    jerk = _touch(
      state.prev_ddq - LIMITS.dddq_max * dt,
      state.prev_ddq + LIMITS.dddq_max * dt,
      np.minimum(safe_lo, safe_hi),
      np.maximum(safe_lo, safe_hi),
    )
    h, step = state.bias, LIMITS.dtau_max * dt
    lower = np.concatenate(
      [acc[0], jerk[0], pos[0], vel[0], -LIMITS.tau_max - h, state.prev_tau - step - h]
    )
    upper = np.concatenate(
      [acc[1], jerk[1], pos[1], vel[1], LIMITS.tau_max - h, state.prev_tau + step - h]
    )
    # [rad/s^2] the position rows are ~q / dt^2 ~ 3e6: float rounding is ~1e-9.
    np.testing.assert_allclose(qp.l, lower, rtol=1e-12, atol=1e-8)
    np.testing.assert_allclose(qp.u, upper, rtol=1e-12, atol=1e-8)
    x_des = ref.ddq - 1600.0 * (q - ref.q) - 80.0 * (dq - ref.dq)
    np.testing.assert_allclose(-qp.q, x_des, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(-qp.q, desired_acceleration(state, ref, Gains()), atol=1e-9)
