"""Poking-aware inverse kinematics (paper Sec. V-A).

Task: tool tip at a poke point p (3,) [m] with the tool axis horizontal along
the impulse direction u (the roll about the tool axis is free): 3 position +
2 axis constraints, 7 joints, so a 2-D family of solutions. We solve it by
damped least squares from several seeds at once, clamp to the joint range,
deduplicate, and rank (see `rank_key`).

Residual: e = [p - tip(q); u - axis(q)] (6,), Jacobian [J_p; J_axis] (6, 7);
u - axis has only 2 independent components near the solution, which damped
least squares handles without choosing a basis.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from jaxpoke.robot import dynamics
from jaxpoke.robot.kinematics import tool_kinematics
from jaxpoke.robot.model import (
  CARTESIAN_SPEED_MAX,
  DQ_MAX,
  LIMIT_SAFETY,
  Q_MAX,
  Q_MIN,
  PandaModel,
  default_panda,
  validate_q,
  validate_vector,
)

POSITION_TOLERANCE = 1e-3  # [m]
AXIS_TOLERANCE = np.deg2rad(1.0)  # [rad]
# Solutions closer than this (max joint difference) are the same solution [rad].
DUPLICATE_DISTANCE = 0.05
# Stay this far inside the joint range so that q passes validate_q and Ruckig [rad].
_RANGE_MARGIN = 1e-4
# Below this batch size the per-seed pinocchio loop beats the numpy batch.
_PINOCCHIO_BATCH = 12
_Q_MID = 0.5 * (Q_MIN + Q_MAX)


class IKSolution(NamedTuple):
  """One poking configuration.

  q: (7,) [rad]; position_error: [m]; axis_error: [rad] angle between tool axis and u;
  directional_mass: lambda = u^T Lambda u [kg];
  speed: pre-impact tool speed V^- [m/s] for the requested impulse (nan if none given);
  joint_velocity: (7,) [rad/s] q_dot = J^+ u V^- (zeros if no impulse given);
  velocity_feasible: |q_dot| <= LIMIT_SAFETY * DQ_MAX and V^- within the Cartesian limit;
  limit_margin: min over joints of the distance to the nearest limit / range width [-].
  """

  q: np.ndarray
  position_error: float
  axis_error: float
  directional_mass: float
  speed: float
  joint_velocity: np.ndarray
  velocity_feasible: bool
  limit_margin: float


def horizontal_direction(direction) -> np.ndarray:
  """(3,) unit vector from a (2,) or (3,) horizontal direction; ValueError otherwise."""
  d = np.asarray(direction, dtype=float)
  if d.shape == (2,):
    d = np.array([d[0], d[1], 0.0])
  d = validate_vector(d, 3, "direction", "(horizontal, (2,) or (3,))")
  norm = np.linalg.norm(d[:2])
  if norm < 1e-9 or abs(d[2]) > 1e-6 * max(norm, 1.0):
    raise ValueError(f"poke direction must be horizontal and non-zero, got {d}")
  return np.array([d[0] / norm, d[1] / norm, 0.0])


def _pinocchio_kinematics(q: np.ndarray, panda: PandaModel):
  """Same outputs as kinematics.tool_kinematics (without origins), via pinocchio."""
  n = q.shape[0]
  tip, axis = np.empty((n, 3)), np.empty((n, 3))
  jac_pos, jac_axis = np.empty((n, 3, 7)), np.empty((n, 3, 7))
  model, data = panda.pin_model, panda.pin_data
  for k in range(n):
    jac = pin.computeFrameJacobian(model, data, q[k], panda.tool_frame, pin.LOCAL_WORLD_ALIGNED)
    placement = data.oMf[panda.tool_frame]
    tip[k] = placement.translation
    axis[k] = placement.rotation[:, 2]
    jac_pos[k] = jac[:3]
    w, a = jac[3:], axis[k]  # d axis = omega x axis, column by column
    jac_axis[k] = w[[1, 2, 0]] * a[[2, 0, 1]][:, None] - w[[2, 0, 1]] * a[[1, 2, 0]][:, None]
  return tip, axis, jac_pos, jac_axis


def _kinematics(q, panda):
  if q.shape[0] <= _PINOCCHIO_BATCH:
    return _pinocchio_kinematics(q, panda)
  return tool_kinematics(q)[:4]


def _dls_step(jac, err, damping, max_step, posture):
  """One damped least-squares step (n, 7); `posture` (n, 7) or None is a null-space bias."""
  gram = jac @ jac.transpose(0, 2, 1) + damping**2 * np.eye(6)
  if posture is None:
    step = np.einsum("nji,nj->ni", jac, np.linalg.solve(gram, err[..., None])[..., 0])
  else:
    # Damped pseudo-inverse J^T (J J^T + d^2 I)^-1, shape (n, 7, 6).
    pseudo_inverse = np.linalg.solve(gram, jac).transpose(0, 2, 1)
    step = np.einsum("nij,nj->ni", pseudo_inverse, err)
    step += posture - np.einsum("nij,njk,nk->ni", pseudo_inverse, jac, posture)
  norm = np.linalg.norm(step, axis=1, keepdims=True)
  return step * np.minimum(1.0, max_step / np.maximum(norm, 1e-12))


def _residuals(q, points, directions, panda):
  tip, axis, jac_pos, jac_axis = _kinematics(q, panda)
  err = np.concatenate([points - tip, directions - axis], axis=1)
  pos_err = np.linalg.norm(err[:, :3], axis=1)
  ang_err = np.arccos(np.clip(np.sum(axis * directions, axis=1), -1.0, 1.0))
  return err, np.concatenate([jac_pos, jac_axis], axis=1), pos_err, ang_err


def _solve_small(
  q, pos_err, ang_err, points, directions, lo, hi, iterations, damping, max_step, patience, panda
):
  """solve_batch's main loop, one problem at a time (in place on q, pos_err, ang_err).

  Same steps as the batched loop (pinocchio kinematics, damped least squares,
  clamping, the same stopping rules) without the per-iteration batch bookkeeping,
  which dominates for the few seeds of a latency-bound call.
  """
  model, data, frame = panda.pin_model, panda.pin_data, panda.tool_frame
  world = pin.LOCAL_WORLD_ALIGNED
  compute_jacobian, solve1 = pin.computeFrameJacobian, dynamics.solve
  tol_pos, tol_ang = 0.1 * POSITION_TOLERANCE, 0.1 * AXIS_TOLERANCE
  damping2 = damping**2
  diagonal = np.arange(6), np.arange(6)
  jac = np.empty((6, 7))
  err = np.empty(6)
  active = list(range(q.shape[0]))
  point_list, direction_list = points.tolist(), directions.tolist()
  first_converged = None
  for it in range(iterations + 1):
    still = []
    steps = []
    for k in active:
      qk = q[k]
      full = compute_jacobian(model, data, qk, frame, world)
      placement = data.oMf[frame]
      t0, t1, t2 = placement.translation.tolist()
      a0, a1, a2 = placement.rotation[:, 2].tolist()
      p0, p1, p2 = point_list[k]
      e0, e1, e2 = p0 - t0, p1 - t1, p2 - t2
      d0, d1, d2 = direction_list[k]
      p_err = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
      a_err = math.acos(min(1.0, max(-1.0, a0 * d0 + a1 * d1 + a2 * d2)))
      pos_err[k], ang_err[k] = p_err, a_err
      if p_err < tol_pos and a_err < tol_ang:
        continue
      still.append(k)
      if it == iterations:
        continue
      w = full[3:]
      jac[:3] = full[:3]
      jac[3] = w[1] * a2 - w[2] * a1  # d axis = omega x axis, column by column
      jac[4] = w[2] * a0 - w[0] * a2
      jac[5] = w[0] * a1 - w[1] * a0
      err[:] = (e0, e1, e2, d0 - a0, d1 - a1, d2 - a2)
      gram = jac @ jac.T
      gram[diagonal] += damping2
      step = jac.T @ solve1(gram, err)
      norm = math.sqrt((step * step).sum())
      steps.append((k, step * min(1.0, max_step / max(norm, 1e-12))))
    if first_converged is None and len(still) < len(active):
      first_converged = it
    active = still
    if not active or it == iterations:
      break
    if patience is not None and first_converged is not None and it - first_converged >= patience:
      break
    for k, step in steps:
      qk = q[k]
      qk += step
      np.maximum(qk, lo, out=qk)
      np.minimum(qk, hi, out=qk)


def solve_batch(
  points: np.ndarray,
  directions: np.ndarray,
  seeds: np.ndarray,
  *,
  iterations: int = 100,
  damping: float = 0.02,
  max_step: float = 0.4,
  polish_iterations: int = 0,
  posture_gain: float = 0.1,
  patience: int | None = None,
  panda: PandaModel | None = None,
):
  """Damped least squares for N independent poking-IK problems.

  points: (N, 3) [m], directions: (N, 3) unit horizontal, seeds: (N, 7) [rad].
  Problems stop updating once within a tenth of the 1 mm / 1 degree tolerances.
  polish_iterations: extra steps on the converged problems with a pull of
    posture_gain [-] per step towards mid-range, projected into the task null
    space (bigger joint-limit margins); kept only where still converged.
  patience: if set, stop all problems this many iterations after the first one
    converged (latency-bound callers: one good solution is enough).
  Returns (q (N, 7) [rad], position_error (N,) [m], axis_error (N,) [rad]).
  """
  panda = default_panda() if panda is None else panda
  lo, hi = Q_MIN + _RANGE_MARGIN, Q_MAX - _RANGE_MARGIN
  q = np.clip(np.array(seeds, dtype=float), lo, hi)
  pos_err = np.full(q.shape[0], np.inf)
  ang_err = np.full(q.shape[0], np.inf)
  if q.shape[0] <= _PINOCCHIO_BATCH:
    _solve_small(
      q,
      pos_err,
      ang_err,
      np.asarray(points, float),
      np.asarray(directions, float),
      lo,
      hi,
      iterations,
      damping,
      max_step,
      patience,
      panda,
    )
    idx = np.arange(0)
  else:
    idx = np.arange(q.shape[0])
  first_converged = None
  for it in range(iterations + 1 if idx.size else 0):
    err, jac, pos_err[idx], ang_err[idx] = _residuals(q[idx], points[idx], directions[idx], panda)
    keep = (pos_err[idx] >= 0.1 * POSITION_TOLERANCE) | (ang_err[idx] >= 0.1 * AXIS_TOLERANCE)
    if first_converged is None and not keep.all():
      first_converged = it
    idx, err, jac = idx[keep], err[keep], jac[keep]
    if idx.size == 0 or it == iterations:
      break
    if patience is not None and first_converged is not None and it - first_converged >= patience:
      break
    q[idx] = np.clip(q[idx] + _dls_step(jac, err, damping, max_step, None), lo, hi)
  if polish_iterations > 0:
    ok = np.flatnonzero((pos_err <= POSITION_TOLERANCE) & (ang_err <= AXIS_TOLERANCE))
    polished = q[ok].copy()
    for _ in range(polish_iterations):
      err, jac, _, _ = _residuals(polished, points[ok], directions[ok], panda)
      posture = posture_gain * (_Q_MID - polished)
      polished = np.clip(polished + _dls_step(jac, err, damping, max_step, posture), lo, hi)
    # Finish with plain steps so the task residual is back at its tolerance.
    for _ in range(3):
      err, jac, _, _ = _residuals(polished, points[ok], directions[ok], panda)
      polished = np.clip(polished + _dls_step(jac, err, damping, max_step, None), lo, hi)
    _, _, p_err, a_err = _residuals(polished, points[ok], directions[ok], panda)
    better = (p_err <= 0.2 * POSITION_TOLERANCE) & (a_err <= 0.2 * AXIS_TOLERANCE)
    q[ok[better]], pos_err[ok[better]], ang_err[ok[better]] = (
      polished[better],
      p_err[better],
      a_err[better],
    )
  return q, pos_err, ang_err


def random_seeds(point, num_seeds: int, rng: np.random.Generator) -> np.ndarray:
  """(num_seeds, 7) [rad] seeds: uniform in the joint range, joint 1 facing the point."""
  seeds = rng.uniform(Q_MIN, Q_MAX, size=(num_seeds, 7))
  azimuth = np.arctan2(point[1], point[0])
  seeds[:, 0] = np.clip(azimuth + rng.normal(0.0, 0.3, num_seeds), Q_MIN[0], Q_MAX[0])
  return seeds


def deduplicate(q: np.ndarray, distance: float = DUPLICATE_DISTANCE) -> np.ndarray:
  """Indices of the rows of q (N, 7) kept, dropping rows within `distance` of an earlier one."""
  kept: list[int] = []
  for i in range(q.shape[0]):
    if all(np.max(np.abs(q[i] - q[j])) > distance for j in kept):
      kept.append(i)
  return np.array(kept, dtype=int)


def limit_margin(q: np.ndarray) -> np.ndarray:
  """(...,) min over joints of distance to the nearest joint limit / range width [-]."""
  return np.min(np.minimum(q - Q_MIN, Q_MAX - q) / (Q_MAX - Q_MIN), axis=-1)


def rank_key(solution: IKSolution):
  """Ranking: velocity-feasible first, then larger joint-limit margin, then larger lambda.

  The paper needs a feasible joint velocity for V^- (Sec. V-A), so that comes
  first. The margin leaves room for the launch and braking motions around
  the poke configuration. A larger directional mass needs a lower V^- for
  the same impulse (eq. 15), so it breaks remaining ties. Margins are
  compared in steps of 0.02 so that nearly equal margins defer to lambda.
  """
  return (
    not solution.velocity_feasible,
    -round(solution.limit_margin / 0.02),
    -solution.directional_mass,
  )


def poking_ik(
  point,
  direction,
  *,
  impulse: float | None = None,
  object_mass: float | None = None,
  restitution: float = 0.5,
  seeds: np.ndarray | None = None,
  num_random_seeds: int = 8,
  iterations: int = 100,
  patience: int | None = None,
  rng: np.random.Generator | None = None,
  panda: PandaModel | None = None,
  velocity_scale: float = LIMIT_SAFETY,
) -> list[IKSolution]:
  """Joint configurations that poke `point` along `direction`, best first.

  point: (3,) [m] world position of the tool-tip centre at impact.
  direction: (2,) or (3,) horizontal impulse direction (normalised here).
  impulse: [N s] desired impulse magnitude on the object; with object_mass [kg]
    and restitution e_r it gives V^- (eq. 15) and the needed q_dot = J^+ u V^-.
  seeds: (S, 7) [rad] extra seeds tried first (e.g. SeedLibrary.seeds_for);
    num_random_seeds random seeds are added (rng defaults to a fixed seed).
  patience: see solve_batch (None: every seed runs to convergence or `iterations`).
  Returns deduplicated solutions within 1 mm and 1 degree, ranked by `rank_key`.
  Raises ValueError if the inputs are malformed or no seed converges (unreachable).
  """
  panda = default_panda() if panda is None else panda
  point = validate_vector(point, 3, "point", "[m]")
  u = horizontal_direction(direction)
  if impulse is not None:
    if object_mass is None:
      raise ValueError("object_mass [kg] is needed with an impulse")
    if not (np.isfinite(impulse) and impulse > 0):
      raise ValueError(f"impulse must be > 0 N s, got {impulse}")
  all_seeds = [] if seeds is None else [np.asarray(seeds, dtype=float).reshape(-1, 7)]
  if num_random_seeds > 0:
    rng = np.random.default_rng(0) if rng is None else rng  # only built when used
    all_seeds.append(random_seeds(point, num_random_seeds, rng))
  if not all_seeds:
    raise ValueError("no seeds: pass seeds or num_random_seeds > 0")
  seed_array = np.concatenate(all_seeds)
  n = seed_array.shape[0]
  q, pos_err, ang_err = solve_batch(
    np.tile(point, (n, 1)),
    np.tile(u, (n, 1)),
    seed_array,
    iterations=iterations,
    patience=patience,
    panda=panda,
  )
  ok = (pos_err <= POSITION_TOLERANCE) & (ang_err <= AXIS_TOLERANCE)
  if not ok.any():
    best = int(np.argmin(pos_err + ang_err))
    raise ValueError(
      f"point {point} [m] with horizontal direction {u[:2]} is unreachable: no IK "
      f"solution within {POSITION_TOLERANCE * 1e3:.0f} mm and 1 deg from {n} seeds "
      f"(best: {pos_err[best] * 1e3:.1f} mm, {np.rad2deg(ang_err[best]):.1f} deg)"
    )
  q, pos_err, ang_err = q[ok], pos_err[ok], ang_err[ok]
  order = np.argsort(pos_err / POSITION_TOLERANCE + ang_err / AXIS_TOLERANCE, kind="stable")
  q, pos_err, ang_err = q[order], pos_err[order], ang_err[order]
  kept = deduplicate(q)
  solutions = [
    describe_solution(
      q[i],
      u,
      float(pos_err[i]),
      float(ang_err[i]),
      impulse,
      object_mass,
      restitution,
      panda,
      velocity_scale,
    )
    for i in kept
  ]
  return sorted(solutions, key=rank_key)


def describe_solution(
  q,
  u,
  position_error,
  axis_error,
  impulse,
  object_mass,
  restitution,
  panda,
  velocity_scale=LIMIT_SAFETY,
) -> IKSolution:
  """Fills an IKSolution: lambda, V^- and q_dot for the requested impulse."""
  panda = default_panda() if panda is None else panda
  q = validate_q(q, check_range=False)
  jac = dynamics._translational_jacobian(q, panda)
  inverse_lambda = jac @ dynamics.solve(dynamics._mass_matrix(q, panda), jac.T)
  lam = float(u @ dynamics.solve(inverse_lambda, u))
  per_speed = jac.T @ dynamics.solve(jac @ jac.T, u)  # J^+ u for a full-rank 3 x 7 J
  if impulse is None:
    speed, joint_velocity, feasible = float("nan"), np.zeros(7), True
  else:
    speed = dynamics.pre_impact_speed(impulse, object_mass, lam, restitution)
    joint_velocity = per_speed * speed
    feasible = bool(speed <= _max_speed(per_speed, velocity_scale))
  return IKSolution(
    np.array(q),
    position_error,
    axis_error,
    lam,
    speed,
    joint_velocity,
    feasible,
    float(limit_margin(q)),
  )


def _max_speed(per_speed: np.ndarray, scale: float) -> float:
  """limits.max_speed_along(per_speed, scale)[0] for one (7,) vector (same arithmetic)."""
  a = np.abs(per_speed)
  moving = a > 1e-12
  speed = float(np.min(scale * DQ_MAX[moving] / a[moving], initial=np.inf))
  return min(speed, scale * CARTESIAN_SPEED_MAX)
