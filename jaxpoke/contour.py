"""The object's contour gamma(u): poke points, outward normals, friction cone.

u in [0, 1) runs counter-clockwise around the perimeter, proportional to arc
length. A polygon's corners have no normal; each edge owns the half-open range
[u_i, u_i+1) and its own normal, and `corner_margin` keeps poke points that
far from every corner (the planner's default), where the tool would slip.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpoke.objects import PlanarObject


def _edges(obj: PlanarObject, corner_margin):
  start = obj.contour
  edge = jnp.roll(start, -1, axis=0) - start
  length = jnp.linalg.norm(edge, axis=-1)
  usable = jnp.maximum(length - 2 * corner_margin, 0.0)
  return start, edge, length, usable


def contour_point(obj: PlanarObject, u: jax.Array, corner_margin: float = 0.0):
  """Point on the contour and its outward unit normal.

  Args:
    obj: the object.
    u: (...,) contour parameter, taken modulo 1.
    corner_margin: [m] distance kept from polygon corners (ignored for a
      cylinder, whose contour is smooth).

  Returns:
    point: (..., 2) [m] body frame.
    normal: (..., 2) outward unit normal.
  """
  u = jnp.mod(jnp.asarray(u, obj.contour.dtype), 1.0)
  if obj.shape == "cylinder":
    angle = 2 * jnp.pi * u
    normal = jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    return obj.radius * normal - obj.com_offset, normal
  start, edge, length, usable = _edges(obj, corner_margin)
  cumulative = jnp.concatenate([jnp.zeros(1, usable.dtype), jnp.cumsum(usable)])
  s = u * cumulative[-1]
  index = jnp.clip(jnp.searchsorted(cumulative, s, side="right") - 1, 0, len(usable) - 1)
  along = corner_margin + (s - cumulative[index])
  direction = edge[index] / length[index][..., None]
  point = start[index] + along[..., None] * direction
  # Counter-clockwise polygon: the outward normal is the edge turned clockwise.
  normal = jnp.stack([direction[..., 1], -direction[..., 0]], -1)
  return point, normal


def friction_cone_angle(obj: PlanarObject) -> jax.Array:
  """Largest impulse angle from the inward normal that does not slip, eq. (26)."""
  return jnp.arctan(obj.mu_s)


def impulse_from_angle(normal: jax.Array, magnitude: jax.Array, alpha: jax.Array):
  """Impulse (..., 2) [N s] of `magnitude` at angle `alpha` [rad] from the inward normal.

  alpha > 0 turns the impulse counter-clockwise from -normal.
  """
  inward = -normal
  c, s = jnp.cos(alpha), jnp.sin(alpha)
  rotated = jnp.stack([c * inward[..., 0] - s * inward[..., 1],
                       s * inward[..., 0] + c * inward[..., 1]], -1)
  return magnitude[..., None] * rotated


def distance_to_contour(obj: PlanarObject, point: jax.Array) -> jax.Array:
  """Signed distance (...,) [m] of a body-frame point to the contour (< 0 inside)."""
  point = jnp.asarray(point, obj.contour.dtype)
  if obj.shape == "cylinder":
    return jnp.linalg.norm(point + obj.com_offset, axis=-1) - obj.radius
  start, edge, length, _ = _edges(obj, 0.0)
  direction = edge / length[:, None]
  normal = jnp.stack([direction[:, 1], -direction[:, 0]], -1)
  rel = point[..., None, :] - start
  # Convex polygon: the signed distance is exact inside and on the faces; the
  # corner regions outside take the distance to the nearest segment.
  plane = jnp.max(jnp.sum(rel * normal, -1), axis=-1)
  along = jnp.clip(jnp.sum(rel * direction, -1), 0.0, length)
  nearest = start + along[..., None] * direction
  segment = jnp.min(jnp.linalg.norm(point[..., None, :] - nearest, axis=-1), axis=-1)
  return jnp.where(plane > 0, segment, plane)


def on_contour(obj: PlanarObject, point: jax.Array, tolerance: float = 1e-4) -> jax.Array:
  """Whether body-frame points (..., 2) lie on the contour within `tolerance` [m]."""
  return jnp.abs(distance_to_contour(obj, point)) <= tolerance
