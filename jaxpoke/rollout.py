"""Pokes in the world: one poke's rest pose, and sequences of pokes."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpoke._checks import require_finite
from jaxpoke.friction import Model, slide
from jaxpoke.impact import impulse_to_twist
from jaxpoke.objects import PlanarObject


def wrap_angle(angle: jax.Array) -> jax.Array:
  """Angle wrapped to [-pi, pi), in JAX (jittable).

  Poke logs wrap with numpy to (-pi, pi]: `jaxpoke.logs.wrap_angle_np`.
  """
  return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


def body_to_world(pose: jax.Array, delta: jax.Array) -> jax.Array:
  """Composes a world pose (..., 3) with a body-frame displacement (..., 3)."""
  c, s = jnp.cos(pose[..., 2]), jnp.sin(pose[..., 2])
  return jnp.stack([
      pose[..., 0] + c * delta[..., 0] - s * delta[..., 1],
      pose[..., 1] + s * delta[..., 0] + c * delta[..., 1],
      pose[..., 2] + delta[..., 2],
  ], -1)


def world_to_body(pose: jax.Array, points: jax.Array) -> jax.Array:
  """World points (..., 2) in the body frame of `pose` (..., 3)."""
  c, s = jnp.cos(pose[..., 2]), jnp.sin(pose[..., 2])
  dx, dy = points[..., 0] - pose[..., 0], points[..., 1] - pose[..., 1]
  return jnp.stack([c * dx + s * dy, -s * dx + c * dy], -1)


def body_vectors_to_world(pose: jax.Array, vectors: jax.Array) -> jax.Array:
  """Body-frame vectors (..., 2) (velocities, impulses) of an object at `pose` (..., 3) in the world."""
  c, s = jnp.cos(pose[..., 2]), jnp.sin(pose[..., 2])
  return jnp.stack([c * vectors[..., 0] - s * vectors[..., 1],
                    s * vectors[..., 0] + c * vectors[..., 1]], -1)


def body_points_to_world(pose: jax.Array, points: jax.Array) -> jax.Array:
  """Body-frame points (..., 2) of an object at `pose` (..., 3) in the world."""
  c, s = jnp.cos(pose[..., 2]), jnp.sin(pose[..., 2])
  return jnp.stack([
      pose[..., 0] + c * points[..., 0] - s * points[..., 1],
      pose[..., 1] + s * points[..., 0] + c * points[..., 1],
  ], -1)


def poke(obj: PlanarObject, pose: jax.Array, point: jax.Array, impulse: jax.Array,
         model: Model = "coupled") -> jax.Array:
  """World rest pose after one poke of an object at rest.

  Args:
    obj: the object.
    pose: (..., 3) [m, m, rad] world pose (x, y, theta) of the CoM before.
    point: (..., 2) [m] poke point in the body frame.
    impulse: (..., 2) [N s] impulse in the body frame.
    model: friction model, see `jaxpoke.slide`.

  Returns:
    (..., 3) [m, m, rad] world rest pose; theta is not wrapped, so that
    sequences accumulate turns.
  """
  pose = jnp.asarray(pose, obj.mass.dtype)
  for name, value in (("pose", pose), ("point", point), ("impulse", impulse)):
    require_finite(name, jnp.asarray(value))
  twist = impulse_to_twist(obj, point, impulse)
  return body_to_world(pose, slide(obj, twist, model))


def rollout(obj: PlanarObject, pose0: jax.Array, points: jax.Array, impulses: jax.Array,
            model: Model = "coupled") -> jax.Array:
  """Poses through a sequence of pokes.

  Args:
    obj: the object.
    pose0: (..., 3) world start pose.
    points: (..., K, 2) [m] body-frame poke points, one per poke.
    impulses: (..., K, 2) [N s] body-frame impulses; a zero impulse is a
      skipped poke (the object stays).

  Returns:
    (..., K + 1, 3) world poses: the start, then the rest pose after each poke.
  """
  pose0 = jnp.asarray(pose0, obj.mass.dtype)
  points = jnp.asarray(points, obj.mass.dtype)
  impulses = jnp.asarray(impulses, obj.mass.dtype)
  if points.shape[-1] != 2 or impulses.shape[-1] != 2 or points.ndim < 2:
    raise ValueError(f"points and impulses must be (..., K, 2), got {points.shape} and "
                     f"{impulses.shape}")
  for name, value in (("pose0", pose0), ("points", points), ("impulses", impulses)):
    require_finite(name, value)
  points, impulses = jnp.broadcast_arrays(points, impulses)
  lead = jnp.broadcast_shapes(pose0.shape[:-1], points.shape[:-2])
  pose0 = jnp.broadcast_to(pose0, lead + (3,))
  points = jnp.broadcast_to(points, lead + points.shape[-2:])
  impulses = jnp.broadcast_to(impulses, lead + impulses.shape[-2:])

  def step(pose, poke_k):
    point, impulse = poke_k
    rest = poke(obj, pose, point, impulse, model)
    return rest, rest

  # Scan over the poke axis, with the batch riding along inside each poke.
  xs = (jnp.moveaxis(points, -2, 0), jnp.moveaxis(impulses, -2, 0))
  _, poses = jax.lax.scan(step, pose0, xs)
  return jnp.concatenate([pose0[..., None, :], jnp.moveaxis(poses, 0, -2)], -2)
