"""Witness spheres on the arm and their distances to the table and the object.

A few spheres (a parent joint, a centre in that joint's frame, a radius)
stand for the tool and the wrist, the parts that come near the table and the
object while poking. The object is the PlanarObject's contour extruded from
the table to its height: a convex prism (polygon) or a cylinder.

Distances are signed (negative: penetration), surface to surface, with the
unit normal pointing from the obstacle to the sphere; d_dot = n^T J_p q_dot.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class WitnessSphere(NamedTuple):
  """joint: pinocchio joint id; offset: (3,) [m] centre in the joint frame; radius [m]; name."""

  joint: int
  offset: np.ndarray
  radius: float
  name: str


def panda_witnesses() -> tuple[WitnessSphere, ...]:
  """Spheres on the capsules of models/panda.xml near the tool (pinocchio joint ids 5-7).

  Tool tip and rod (link7 -> tool body at z 0.107, tip 0.17 further), the
  flange (link7_col and the tool mount), link6_col's two ends and middle, and
  the lower end of link5_col: the parts that come near the table and the
  object with the tool horizontal at poking height.
  """
  return (
    WitnessSphere(7, np.array([0.0, 0.0, 0.277]), 0.015, "tool_tip"),
    WitnessSphere(7, np.array([0.0, 0.0, 0.19]), 0.012, "tool_rod"),
    WitnessSphere(7, np.array([0.0, 0.0, 0.08]), 0.045, "flange"),
    WitnessSphere(7, np.array([0.0, 0.0, 0.0]), 0.045, "link7"),
    WitnessSphere(6, np.array([0.0, 0.0, -0.02]), 0.05, "link6_base"),
    WitnessSphere(6, np.array([0.088, 0.0, -0.02]), 0.05, "link6_end"),
    WitnessSphere(6, np.array([0.044, 0.0, -0.02]), 0.05, "link6_mid"),
    WitnessSphere(5, np.array([0.0, 0.0, -0.12]), 0.055, "link5_low"),
  )


class ObjectGeometry(NamedTuple):
  """Obstacle geometry in the object's body frame (origin at the CoM).

  contour: (V, 2) [m] convex polygon, counter-clockwise (unused when radius > 0);
  radius: [m] cylinder radius (0 for polygons); centre: (2,) [m] geometric
  centre; height: [m]; bound: [m] radius of a circle about `centre` holding
  the footprint (cheap early-out).
  """

  contour: np.ndarray
  radius: float
  centre: np.ndarray
  height: float
  bound: float


def object_geometry(obj) -> ObjectGeometry:
  """ObjectGeometry of a PlanarObject (host numpy)."""
  contour = np.asarray(obj.contour, float)
  centre = -np.asarray(obj.com_offset, float)
  radius = float(obj.radius) if obj.shape == "cylinder" else 0.0
  bound = radius if radius > 0 else float(np.max(np.linalg.norm(contour - centre, axis=1)))
  return ObjectGeometry(contour, radius, centre, float(np.asarray(obj.size)[2]), bound)


def _planar_distance(geometry: ObjectGeometry, p: np.ndarray):
  """Signed distance (n,) and outward gradient (n, 2) of body points p (n, 2) to the footprint."""
  if geometry.radius > 0:
    rel = p - geometry.centre
    r = np.linalg.norm(rel, axis=1)
    grad = rel / np.maximum(r, 1e-9)[:, None]
    return r - geometry.radius, grad
  a = geometry.contour
  e = np.roll(a, -1, axis=0) - a
  length = np.linalg.norm(e, axis=1)
  t = e / length[:, None]
  normal = np.stack([t[:, 1], -t[:, 0]], 1)
  rel = p[:, None, :] - a[None]  # (n, V, 2)
  plane = np.einsum("nvk,vk->nv", rel, normal)
  inside = np.all(plane <= 0, axis=1)
  along = np.clip(np.einsum("nvk,vk->nv", rel, t), 0.0, length)
  nearest = a[None] + along[..., None] * t[None]
  diff = p[:, None, :] - nearest
  dist = np.linalg.norm(diff, axis=2)
  j = np.argmin(dist, axis=1)
  idx = np.arange(len(p))
  out_d = dist[idx, j]
  out_g = diff[idx, j] / np.maximum(out_d, 1e-9)[:, None]
  jp = np.argmax(plane, axis=1)
  in_d = plane[idx, jp]
  d = np.where(inside, in_d, out_d)
  g = np.where(inside[:, None], normal[jp], out_g)
  return d, g


def object_distances(geometry: ObjectGeometry, pose, centres: np.ndarray, radii: np.ndarray):
  """Sphere-to-object distances.

  pose: (3,) [m, m, rad] object CoM pose; centres: (n, 3) [m] world sphere
  centres; radii: (n,) [m]. Returns (distance (n,) [m], normal (n, 3) world).
  """
  c, s = np.cos(pose[2]), np.sin(pose[2])
  rot = np.array([[c, -s], [s, c]])
  body = (centres[:, :2] - np.asarray(pose[:2])) @ rot  # world -> body: R^T x
  d_plane, g_plane = _planar_distance(geometry, body)
  dz = centres[:, 2] - geometry.height
  g_world = g_plane @ rot.T
  out_plane, out_z = np.maximum(d_plane, 0.0), np.maximum(dz, 0.0)
  outside = np.hypot(out_plane, out_z)
  inside = (d_plane <= 0) & (dz <= 0)
  dist = np.where(inside, np.maximum(d_plane, dz), outside)
  normal = np.zeros((len(centres), 3))
  top = inside & (dz > d_plane)
  side = inside & ~top
  normal[side, :2] = g_world[side]
  normal[top, 2] = 1.0
  out = ~inside
  w = np.maximum(outside, 1e-9)
  normal[out, :2] = g_world[out] * (out_plane[out] / w[out])[:, None]
  normal[out, 2] = out_z[out] / w[out]
  return dist - radii, normal


def table_distances(centres: np.ndarray, radii: np.ndarray, table_height: float = 0.0):
  """Sphere-to-table distances (n,) [m] and normals (n, 3) (+z)."""
  normal = np.zeros((len(centres), 3))
  normal[:, 2] = 1.0
  return centres[:, 2] - radii - table_height, normal
