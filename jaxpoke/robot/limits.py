"""Poking limits of a configuration (paper Sec. III-C, eqs. 16 and 18-20)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxpoke.objects import GRAVITY
from jaxpoke.robot import dynamics
from jaxpoke.robot.model import (
  CARTESIAN_SPEED_MAX,
  DQ_MAX,
  LIMIT_SAFETY,
  TAU_MAX,
  PandaModel,
  validate_q,
)


class ImpulseLimit(NamedTuple):
  """Largest impulse along u that one configuration can deliver (eq. 16).

  max_speed: [m/s] largest pre-impact tool speed V^- along u with
    |J^+ u V^-| <= scale * DQ_MAX and V^- <= scale * CARTESIAN_SPEED_MAX.
  max_impulse: [N s] eq. (15) inverted at max_speed.
  directional_mass: lambda [kg]. limiting_joint: index 0..6, or -1 for the Cartesian limit.
  joint_velocity_per_speed: (7,) [rad/m] J^+ u.
  """

  max_speed: float
  max_impulse: float
  directional_mass: float
  limiting_joint: int
  joint_velocity_per_speed: np.ndarray


def max_speed_along(joint_velocity_per_speed, scale: float = LIMIT_SAFETY):
  """Largest V >= 0 with |a_i| V <= scale DQ_MAX_i and V <= scale * 1.7 m/s; (V, joint or -1).

  joint_velocity_per_speed: (..., 7) [rad/m] a = J^+ u. Batched over leading axes.
  """
  a = np.abs(np.asarray(joint_velocity_per_speed, dtype=float))
  with np.errstate(divide="ignore"):
    per_joint = np.where(a > 1e-12, scale * DQ_MAX / np.maximum(a, 1e-300), np.inf)
  joint = np.argmin(per_joint, axis=-1)
  speed = np.take_along_axis(per_joint, joint[..., None], axis=-1)[..., 0]
  cartesian = scale * CARTESIAN_SPEED_MAX
  limiting = np.where(speed < cartesian, joint, -1)
  return np.minimum(speed, cartesian), limiting


def impulse_limit(
  q,
  direction,
  object_mass: float,
  restitution: float,
  panda: PandaModel | None = None,
  scale: float = LIMIT_SAFETY,
) -> ImpulseLimit:
  """Max impulse [N s] deliverable along `direction` (3,) from q (7,) [rad], eq. (16).

  The tool speed is bounded by the joint velocity limits through the
  minimum-norm q_dot = J^+ u V^- and by Franka's Cartesian speed limit.
  """
  q = validate_q(q)
  u = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
  lam = dynamics.directional_mass(q, u, panda)
  per_speed = np.linalg.pinv(dynamics.translational_jacobian(q, panda)) @ u
  speed, joint = max_speed_along(per_speed, scale)
  impulse = dynamics.impulse_from_speed(float(speed), object_mass, lam, restitution)
  return ImpulseLimit(float(speed), impulse, lam, int(joint), per_speed)


def max_pokable_mass(
  q,
  direction,
  static_friction: float,
  torque_jump_limit=TAU_MAX,
  panda: PandaModel | None = None,
) -> float:
  """Eq. (20): m_max [kg] = min_i dtau_lim_i / (g mu_s |J^T u|_i).

  The robot must push with more than the static friction force m g mu_s
  (eq. 18); the torque jump that force causes (eq. 17) must stay within
  `torque_jump_limit` (7,) [N m]. The default is the torque limit TAU_MAX
  (the torque budget a jump may use); pass e.g. DTAU_MAX * dt for a
  rate-limited jump over one control period dt. Joints with J^T u = 0 do
  not limit.
  """
  q = validate_q(q)
  if not static_friction > 0:
    raise ValueError(f"static_friction mu_s must be > 0, got {static_friction}")
  u = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
  lever = np.abs(dynamics.translational_jacobian(q, panda).T @ u)
  with np.errstate(divide="ignore"):
    per_joint = np.where(
      lever > 1e-12,
      np.asarray(torque_jump_limit, float) / (GRAVITY * static_friction * lever),
      np.inf,
    )
  return float(per_joint.min())


def slide_distance(speed: float, kinetic_friction: float) -> float:
  """Distance [m] a pure slide at `speed` [m/s] travels: v^2 / (2 g mu_d)."""
  return speed**2 / (2.0 * GRAVITY * kinetic_friction)
