"""Robot-side impact dynamics at the tool tip (paper Sec. III-B, eqs. 9-15 and 17).

All functions take a configuration q: (7,) [rad] and work in the world frame.
Impulses and forces are the ones the robot applies to the object (along +u);
the robot receives the opposite, hence the minus signs in the velocity jump.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from jaxpoke.robot.model import PandaModel, default_panda, validate_q, validate_vector

try:  # the gufuncs behind np.linalg.solve, without its per-call errstate setup (~10 us)
  from numpy.linalg import _umath_linalg as _gufuncs

  _SOLVE, _SOLVE1 = _gufuncs.solve, _gufuncs.solve1
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
  _SOLVE = _SOLVE1 = None

_LOWER = np.tril_indices(7, -1)


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """np.linalg.solve(a, b) for float64 arrays: the same LAPACK call and result, faster.

  Falls back to np.linalg.solve (which raises LinAlgError) when the fast
  path fails or gives a non-finite result, e.g. for a singular a.
  """
  if _SOLVE is not None and a.dtype == np.float64 and b.dtype == np.float64:
    try:
      x = _SOLVE1(a, b) if b.ndim == a.ndim - 1 else _SOLVE(a, b)
    except (RuntimeWarning, FloatingPointError, ValueError, TypeError):
      x = None
    if x is not None and np.isfinite(x).all():
      return x
  return np.linalg.solve(a, b)


class ToolPose(NamedTuple):
  """position: (3,) [m]; rotation: (3, 3) world-from-tool; axis: (3,) tool z axis."""

  position: np.ndarray
  rotation: np.ndarray
  axis: np.ndarray


def _panda(panda: PandaModel | None) -> PandaModel:
  return default_panda() if panda is None else panda


def tool_pose(q, panda: PandaModel | None = None) -> ToolPose:
  """World pose of the tool_tip site. q: (7,) [rad]."""
  panda = _panda(panda)
  q = validate_q(q, check_range=False)
  pin.framesForwardKinematics(panda.pin_model, panda.pin_data, q)
  placement = panda.pin_data.oMf[panda.tool_frame]
  rotation = np.array(placement.rotation)
  return ToolPose(np.array(placement.translation), rotation, rotation[:, 2].copy())


def tool_jacobian(q, panda: PandaModel | None = None) -> np.ndarray:
  """(6, 7) Jacobian of the tool tip, world-aligned: rows [linear (m/rad); angular (1/1)]."""
  panda = _panda(panda)
  q = validate_q(q, check_range=False)
  return np.array(
    pin.computeFrameJacobian(
      panda.pin_model, panda.pin_data, q, panda.tool_frame, pin.LOCAL_WORLD_ALIGNED
    )
  )


def translational_jacobian(q, panda: PandaModel | None = None) -> np.ndarray:
  """(3, 7) [m/rad] Jacobian of the tool-tip position in the world frame."""
  return tool_jacobian(q, panda)[:3]


def mass_matrix(q, panda: PandaModel | None = None) -> np.ndarray:
  """(7, 7) [kg m^2] joint-space inertia matrix M(q) (symmetric)."""
  panda = _panda(panda)
  q = validate_q(q, check_range=False)
  return _mass_matrix(q, panda)


def _mass_matrix(q: np.ndarray, panda: PandaModel) -> np.ndarray:
  """mass_matrix without the checks (q: valid float (7,) array)."""
  full = np.array(pin.crba(panda.pin_model, panda.pin_data, q))
  full[_LOWER] = full.T[_LOWER]  # crba fills the upper triangle only
  return full


def _translational_jacobian(q: np.ndarray, panda: PandaModel) -> np.ndarray:
  """translational_jacobian without the checks (q: valid float (7,) array)."""
  return pin.computeFrameJacobian(
    panda.pin_model, panda.pin_data, q, panda.tool_frame, pin.LOCAL_WORLD_ALIGNED
  )[:3]


def effective_mass(q, panda: PandaModel | None = None) -> np.ndarray:
  """(3, 3) [kg] translational effective mass Lambda = (J M^-1 J^T)^-1 at the tool tip.

  Raises ValueError at a singular configuration (J M^-1 J^T not invertible).
  """
  jac = translational_jacobian(q, panda)
  inverse_lambda = jac @ np.linalg.solve(mass_matrix(q, panda), jac.T)
  if np.linalg.cond(inverse_lambda) > 1e10:
    raise ValueError("configuration is singular for the tool tip: J M^-1 J^T not invertible")
  return np.linalg.inv(inverse_lambda)


def _unit(direction) -> np.ndarray:
  u = validate_vector(direction, 3, "direction", "(unit vector)")
  norm = np.linalg.norm(u)
  if norm < 1e-9:
    raise ValueError("direction must be a non-zero 3-vector")
  return u / norm


def directional_mass(q, direction, panda: PandaModel | None = None) -> float:
  """lambda = u^T Lambda u [kg], u = direction / |direction| (3,), the paper's eq. (15).

  Note: the paper's definition; the mass the object actually feels along u is
  1 / (u^T Lambda^-1 u) <= lambda (equal when u is an eigenvector of Lambda).
  """
  u = _unit(direction)
  return float(u @ effective_mass(q, panda) @ u)


def pre_impact_speed(impulse: float, object_mass: float, lam: float, restitution: float) -> float:
  """Eq. (15): tool speed V^- [m/s] before impact that gives an impulse [N s].

  V^- = iota / (1 + e_r) * (m + lambda) / (lambda m), with object mass m [kg],
  directional mass lam [kg] and coefficient of restitution e_r in [0, 1].
  """
  _check_impact_args(impulse, object_mass, lam, restitution)
  return impulse / (1.0 + restitution) * (object_mass + lam) / (lam * object_mass)


def impulse_from_speed(speed: float, object_mass: float, lam: float, restitution: float) -> float:
  """Inverse of eq. (15): impulse [N s] delivered by a tool speed V^- [m/s]."""
  _check_impact_args(speed, object_mass, lam, restitution)
  return speed * (1.0 + restitution) * lam * object_mass / (object_mass + lam)


def _check_impact_args(value, object_mass, lam, restitution):
  if not np.isfinite(value) or value < 0:
    raise ValueError(f"impulse/speed must be finite and >= 0, got {value}")
  if not np.isfinite(object_mass) or object_mass <= 0:
    raise ValueError(f"object_mass must be > 0 kg, got {object_mass}")
  if not np.isfinite(lam) or lam <= 0:
    raise ValueError(f"directional mass must be > 0 kg, got {lam}")
  if not 0.0 <= restitution <= 1.0:
    raise ValueError(f"restitution e_r must be in [0, 1], got {restitution}")


def joint_velocity_jump(q, impulse_on_robot, panda: PandaModel | None = None) -> np.ndarray:
  """Eq. (10): Delta q_dot = M^-1 J^T iota [rad/s], (7,).

  impulse_on_robot: (3,) [N s] impulse the robot receives (= -impulse on the object).
  """
  iota = validate_vector(impulse_on_robot, 3, "impulse_on_robot", "[N s]")
  panda = _panda(panda)
  q = validate_q(q, check_range=False)
  jac = _translational_jacobian(q, panda)
  return solve(_mass_matrix(q, panda), jac.T @ iota)


def torque_jump(q, force_on_robot, panda: PandaModel | None = None) -> np.ndarray:
  """Eq. (17): Delta tau = J^T f [N m], (7,), for an impact force f (3,) [N] on the robot."""
  force = validate_vector(force_on_robot, 3, "force_on_robot", "[N]")
  return translational_jacobian(q, panda).T @ force


def joint_velocity_for_tool_velocity(q, tool_velocity, panda: PandaModel | None = None):
  """Minimum-norm q_dot = J^+ V [rad/s] (7,) for a tool-tip velocity V (3,) [m/s]."""
  velocity = validate_vector(tool_velocity, 3, "tool_velocity", "[m/s]")
  return np.linalg.pinv(translational_jacobian(q, panda)) @ velocity
