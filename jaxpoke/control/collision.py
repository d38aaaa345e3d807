"""Witness spheres on the arm and their distances to the table and the object.

A few spheres (a parent joint, a centre in that joint's frame, a radius)
stand for the tool and the wrist, the parts that come near the table and the
object while poking. The object is the PlanarObject's contour extruded from
the table to its height: a convex prism (polygon) or a cylinder.

Distances are signed (negative: penetration), surface to surface, with the
unit normal pointing from the obstacle to the sphere; d_dot = n^T J_p q_dot.
"""

from __future__ import annotations

import functools
import math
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


class _Edges(NamedTuple):
  """A convex polygon's edges: unit normals (V, 2) outward and tangents (V, 2)
  (counter-clockwise), lengths (V,), and each edge's start a_v on them:
  normal_offset (V,) = a_v . normal_v, tangent_offset (V,) = a_v . tangent_v."""

  normal: np.ndarray
  tangent: np.ndarray
  length: np.ndarray
  normal_offset: np.ndarray
  tangent_offset: np.ndarray


@functools.lru_cache(maxsize=32)
def _edges_of(contour_bytes: bytes, n_vertices: int) -> _Edges:
  a = np.frombuffer(contour_bytes, float).reshape(n_vertices, 2)
  e = np.roll(a, -1, axis=0) - a
  length = np.linalg.norm(e, axis=1)
  t = e / length[:, None]
  normal = np.stack([t[:, 1], -t[:, 0]], 1)
  return _Edges(normal, t, length, (a * normal).sum(1), (a * t).sum(1))


def _edges(contour: np.ndarray) -> _Edges:
  """Edge data of a contour, computed once per contour (the tracker asks every tick)."""
  contour = np.ascontiguousarray(contour, float)
  return _edges_of(contour.tobytes(), len(contour))


class _Footprint(NamedTuple):
  """The footprint placed in the world: for a polygon, the edges' world normals
  and tangents stacked (2 V, 2) with their offsets (2 V,) (so that one product
  gives a point's across and along coordinates), the normals (V, 2), tangents
  (V, 2) and lengths (V,); for a cylinder, the world centre (2,) (others None)."""

  frames: np.ndarray | None
  offsets: np.ndarray | None
  normal: np.ndarray | None
  tangent: np.ndarray | None
  length: np.ndarray | None
  centre: np.ndarray


@functools.lru_cache(maxsize=8)
def _footprint_at(contour_bytes: bytes, n_vertices: int, centre_bytes: bytes, pose_bytes: bytes):
  pose = np.frombuffer(pose_bytes, float)
  c, s = math.cos(pose[2]), math.sin(pose[2])
  rotation_t = np.array([[c, s], [-s, c]])  # row vectors: v @ rotation_t = R v
  centre = np.frombuffer(centre_bytes, float).dot(rotation_t) + pose[:2]
  if n_vertices == 0:
    return _Footprint(None, None, None, None, None, centre)
  edges = _edges_of(contour_bytes, n_vertices)
  normal, tangent = edges.normal.dot(rotation_t), edges.tangent.dot(rotation_t)
  # a_w . n_w = a . n + t . n_w for a_w = R a + t.
  frames = np.concatenate((normal, tangent))
  offsets = np.concatenate((edges.normal_offset, edges.tangent_offset)) + frames.dot(pose[:2])
  return _Footprint(frames, offsets, normal, tangent, edges.length, centre)


def _footprint(geometry: ObjectGeometry, pose) -> _Footprint:
  """The footprint at a pose, computed once per (contour, pose): the camera
  changes the pose at its frame rate, the tracker asks at 1 kHz."""
  pose = np.ascontiguousarray(pose, float)
  if geometry.radius > 0:
    contour, n_vertices = b"", 0
  else:
    contour = np.ascontiguousarray(geometry.contour, float)
    contour, n_vertices = contour.tobytes(), len(contour)
  centre = np.ascontiguousarray(geometry.centre, float).tobytes()
  return _footprint_at(contour, n_vertices, centre, pose.tobytes())


def _planar_distance(geometry: ObjectGeometry, pose, p: np.ndarray):
  """Signed distance (n,) and outward gradient (n, 2) of world points p (n, 2) to the
  footprint at `pose` (all in the world frame)."""
  footprint = _footprint(geometry, pose)
  if geometry.radius > 0:
    rel = p - footprint.centre
    r = np.hypot(rel[:, 0], rel[:, 1])
    return r - geometry.radius, rel / np.maximum(r, 1e-9)[:, None]
  # Coordinates of p in each edge's frame (origin at its start): across the
  # edge (> 0 outside its line) and along it, (n, V) each, from one product.
  coordinates = p.dot(footprint.frames.T) - footprint.offsets
  n_edges = len(footprint.length)
  across, along = coordinates[:, :n_edges], coordinates[:, n_edges:]
  beyond = along - np.minimum(np.maximum(along, 0.0), footprint.length)  # past its ends
  dist2 = across * across + beyond * beyond  # squared distance to each edge segment
  idx = np.arange(len(p))
  nearest = np.argmin(dist2, axis=1)
  out_d = np.sqrt(dist2[idx, nearest])
  out_across, out_beyond = across[idx, nearest, None], beyond[idx, nearest, None]
  out_g = out_across * footprint.normal[nearest] + out_beyond * footprint.tangent[nearest]
  out_g /= np.maximum(out_d, 1e-9)[:, None]
  deepest = np.argmax(across, axis=1)
  in_d = across[idx, deepest]
  inside = in_d <= 0  # behind every edge's line
  d = np.where(inside, in_d, out_d)
  g = np.where(inside[:, None], footprint.normal[deepest], out_g)
  return d, g


def object_distances(geometry: ObjectGeometry, pose, centres: np.ndarray, radii: np.ndarray):
  """Sphere-to-object distances.

  pose: (3,) [m, m, rad] object CoM pose; centres: (n, 3) [m] world sphere
  centres; radii: (n,) [m]. Returns (distance (n,) [m], normal (n, 3) world).
  """
  d_plane, g_plane = _planar_distance(geometry, pose, centres[:, :2])
  dz = centres[:, 2] - geometry.height
  deepest = np.maximum(d_plane, dz)
  inside = deepest <= 0
  # Weights of the side normal g and of the top normal +z: outside, the
  # parts of the offset from the nearest point (out of the footprint, above
  # the top); inside, the nearest face alone (the side where d_plane >= dz).
  side = np.where(inside, d_plane >= dz, np.maximum(d_plane, 0.0))
  top = np.where(inside, d_plane < dz, np.maximum(dz, 0.0))
  norm = np.hypot(side, top)  # 1 inside, the distance outside
  dist = np.where(inside, deepest, norm)
  norm = np.maximum(norm, 1e-9)
  normal = np.empty((len(centres), 3))
  np.multiply(g_plane, (side / norm)[:, None], out=normal[:, :2])
  np.divide(top, norm, out=normal[:, 2])
  return dist - radii, normal


class PlacedFootprint(NamedTuple):
  """The object at one pose as Python floats, for point_distance (see there).

  edges: per edge (nx, ny, n_offset, tx, ty, t_offset, length): world normal,
  tangent and their offsets as in _Footprint, () for a cylinder; centre: (x, y)
  [m] world centre; radius [m] (0 for polygons); height [m].
  """

  edges: tuple
  centre: tuple
  radius: float
  height: float


def placed_footprint(geometry: ObjectGeometry, pose) -> PlacedFootprint:
  """The footprint at `pose` (3,) [m, m, rad] for point_distance (once per pose)."""
  footprint = _footprint(geometry, pose)
  edges = ()
  if geometry.radius <= 0:
    n_edges = len(footprint.length)
    edges = tuple(
      zip(
        *footprint.normal.T.tolist(),
        footprint.offsets[:n_edges].tolist(),
        *footprint.tangent.T.tolist(),
        footprint.offsets[n_edges:].tolist(),
        footprint.length.tolist(),
      )
    )
  centre = tuple(footprint.centre.tolist())
  return PlacedFootprint(edges, centre, float(geometry.radius), float(geometry.height))


def point_distance(footprint: PlacedFootprint, x: float, y: float, z: float):
  """object_distances for one world point (x, y, z) [m] and radius 0, in plain
  Python: (distance [m], nx, ny, nz). The tracker asks for the few spheres near
  the object at 1 kHz, where object_distances' ~40 numpy calls cost ~100 us
  whatever the number of points, and this ~4 us a point. Same arithmetic and
  tie-breaking (first nearest edge, first deepest), so the two agree to rounding."""
  if footprint.radius > 0:
    rx, ry = x - footprint.centre[0], y - footprint.centre[1]
    r = math.hypot(rx, ry)
    d_plane = r - footprint.radius
    scale = 1.0 / max(r, 1e-9)
    gx, gy = rx * scale, ry * scale
  else:
    nearest_d2, deepest_across = math.inf, -math.inf
    for edge in footprint.edges:
      nx, ny, n_offset, tx, ty, t_offset, length = edge
      across = nx * x + ny * y - n_offset
      along = tx * x + ty * y - t_offset
      # Past the edge's ends: along - clip(along, 0, length), without calls.
      beyond = along if along < 0.0 else (along - length if along > length else 0.0)
      d2 = across * across + beyond * beyond
      if d2 < nearest_d2:
        nearest_d2, nearest, nearest_across, nearest_beyond = d2, edge, across, beyond
      if across > deepest_across:
        deepest_across, deepest = across, edge
    if deepest_across <= 0:  # behind every edge's line
      d_plane, gx, gy = deepest_across, deepest[0], deepest[1]
    else:
      d_plane = math.sqrt(nearest_d2)
      scale = 1.0 / max(d_plane, 1e-9)
      gx = (nearest_across * nearest[0] + nearest_beyond * nearest[3]) * scale
      gy = (nearest_across * nearest[1] + nearest_beyond * nearest[4]) * scale
  dz = z - footprint.height
  if max(d_plane, dz) <= 0:  # inside: the nearest face alone
    if d_plane >= dz:
      return d_plane, gx, gy, 0.0
    return dz, 0.0, 0.0, 1.0
  side, top = max(d_plane, 0.0), max(dz, 0.0)
  norm = math.hypot(side, top)
  scale = 1.0 / max(norm, 1e-9)
  return norm, gx * side * scale, gy * side * scale, top * scale


# Tangent lines standing in for a cylinder's rim in clearance_planes (a
# circumscribed 16-gon: the bound is short of the distance by < 2% of the
# distance to the axis).
_RIM_TANGENTS = 16


def clearance_planes(geometry: ObjectGeometry, pose) -> np.ndarray:
  """Planes (K, 4) [1, 1, 1, m] whose largest signed distance, max_k P_k . [p, 1],
  is a lower bound of a world point p's distance to the object (exact inside a
  polygon prism): the footprint's edge lines (tangent lines of a cylinder's
  rim) and the top face. Depend on the pose only, so a caller may keep them."""
  pose = np.asarray(pose, float)
  if geometry.radius > 0:
    angle = np.arange(_RIM_TANGENTS) * (2 * np.pi / _RIM_TANGENTS)
    normal = np.stack([np.cos(angle), np.sin(angle)], 1)
    offset = normal @ geometry.centre + geometry.radius
  else:
    edges = _edges(geometry.contour)
    normal, offset = edges.normal, edges.normal_offset
  c, s = math.cos(pose[2]), math.sin(pose[2])
  world_normal = normal @ np.array([[c, s], [-s, c]])  # R n, body -> world
  planes = np.zeros((len(normal) + 1, 4))
  planes[:-1, :2] = world_normal
  planes[:-1, 3] = -(offset + world_normal @ pose[:2])
  planes[-1, 2:] = 1.0, -geometry.height  # the top face, z <= height
  return planes


def object_clearance_bound(geometry: ObjectGeometry, pose, centres: np.ndarray) -> np.ndarray:
  """A lower bound (n,) [m] of each centre's (n, 3) distance to the object, from
  clearance_planes: cheaper than object_distances, exact inside a polygon prism."""
  planes = clearance_planes(geometry, pose)
  return (centres @ planes[:, :3].T + planes[:, 3]).max(1)


def table_distances(centres: np.ndarray, radii: np.ndarray, table_height: float = 0.0):
  """Sphere-to-table distances (n,) [m] and normals (n, 3) (+z)."""
  normal = np.zeros((len(centres), 3))
  normal[:, 2] = 1.0
  return centres[:, 2] - radii - table_height, normal
