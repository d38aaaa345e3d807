"""Impact: how an impulse at a contour point sets the object moving.

Object side, eq. (7)-(8): v+ = iota / m, omega+ = (p x iota)_z / I, in the
body frame, for an object at rest before the poke. Robot side, eq. (12)-(15):
the tool speed before impact that delivers a given impulse through the robot's
directional effective mass lambda and the restitution e_r.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpoke.objects import PlanarObject


def cross2(a: jax.Array, b: jax.Array) -> jax.Array:
  """z component of the cross product of planar vectors (..., 2)."""
  return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def impulse_to_twist(obj: PlanarObject, point: jax.Array, impulse: jax.Array) -> jax.Array:
  """Post-impact twist of an object at rest, eq. (7)-(8).

  Args:
    obj: the object.
    point: (..., 2) [m] poke point in the body frame (origin at the CoM).
    impulse: (..., 2) [N s] impulse in the body frame.

  Returns:
    (..., 3) [m/s, m/s, rad/s] body-frame twist (vx, vy, omega).
  """
  point = jnp.asarray(point, obj.mass.dtype)
  impulse = jnp.asarray(impulse, obj.mass.dtype)
  v = impulse / obj.mass
  omega = cross2(point, impulse) / obj.inertia
  return jnp.concatenate([v, omega[..., None]], -1)


def pre_impact_speed(impulse: jax.Array, object_mass: jax.Array, directional_mass: jax.Array,
                     restitution: jax.Array) -> jax.Array:
  """Tool speed V^- [m/s] that delivers `impulse` [N s], eq. (15).

  V^- = iota / (1 + e_r) * (m + lambda) / (lambda m).
  """
  return impulse / (1 + restitution) * (object_mass + directional_mass) / (
      directional_mass * object_mass)


def delivered_impulse(tool_speed: jax.Array, object_mass: jax.Array,
                      directional_mass: jax.Array, restitution: jax.Array) -> jax.Array:
  """Impulse [N s] that a tool at speed V^- [m/s] delivers, eq. (15) inverted."""
  return tool_speed * (1 + restitution) * directional_mass * object_mass / (
      object_mass + directional_mass)


def restitution_from_speeds(object_speed: jax.Array, tool_speed: jax.Array,
                            object_mass: jax.Array, directional_mass: jax.Array) -> jax.Array:
  """e_r from the object's speed after and the tool's before impact, eq. (33)."""
  return (object_mass + directional_mass) / directional_mass * object_speed / tool_speed - 1


def tool_velocity_for_impulse(obj: PlanarObject, point: jax.Array, normal: jax.Array,
                              impulse: jax.Array, restitution: jax.Array,
                              directional_mass: jax.Array = jnp.inf) -> jax.Array:
  """Tool velocity (..., 2) [m/s], body frame, whose impact delivers `impulse` at `point`.

  point (..., 2) [m] from the CoM, normal (..., 2) the contour's outward unit
  normal there, impulse (..., 2) [N s]; restitution e_r; directional_mass
  lambda [kg] of the robot (inf: a tool that does not slow down).
  A sticking impact with normal restitution e_r changes the contact's relative
  velocity by W J, W = I/m + r_perp r_perp^T / I_zz + I/lambda (the object's
  inverse mass at the point and the robot's): the tool's tangential velocity
  and (1 + e_r) x its normal one. Eq. (15) is the case r x J = 0: a tool along
  J off the CoM line meets a lighter effective mass (44% of Box 1's at its
  end) and the object leaves slower and turns less than planned.
  """
  r_perp = jnp.stack([-point[..., 1], point[..., 0]], -1)
  along = jnp.sum(r_perp * impulse, -1, keepdims=True)
  w = impulse * (1.0 / obj.mass + 1.0 / directional_mass) + r_perp * along / obj.inertia
  inward = -normal
  w_n = jnp.sum(w * inward, -1, keepdims=True)
  return w_n / (1.0 + restitution) * inward + (w - w_n * inward)
