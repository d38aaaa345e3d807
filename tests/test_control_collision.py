"""Witness-sphere distances and Jacobian rows against independent references."""

import matplotlib.path
import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial import cKDTree

from jaxpoke import TABLE_I
from jaxpoke.control import (
  ObjectGeometry,
  Obstacle,
  QPTracker,
  object_distances,
  object_geometry,
)
from jaxpoke.control.collision import object_clearance_bound, placed_footprint, point_distance
from jaxpoke.robot import Q_HOME, tool_pose

# [m] Nearest-sample distance to a surface sampled every 1 mm overestimates
# the true distance by at most ~0.7 mm.
_SAMPLED_TOL = 1.5e-3
# [m/rad] Central differences with a 1e-6 rad step.
_FD_TOL = 1e-6
# [m] Rounding only.
_EXACT_TOL = 1e-12


def _prism_surface(geometry, spacing=1e-3):
  """Points (N, 3) every `spacing` on the object's side walls (z from -5 cm) and top face."""
  if geometry.radius > 0:
    angle = np.arange(0.0, 2 * np.pi, spacing / geometry.radius)
    rim = geometry.centre + geometry.radius * np.stack([np.cos(angle), np.sin(angle)], 1)
  else:
    a = geometry.contour
    b = np.roll(a, -1, axis=0)
    rim = np.concatenate(
      [
        a_i
        + np.linspace(0.0, 1.0, int(np.linalg.norm(b_i - a_i) / spacing) + 1)[:, None] * (b_i - a_i)
        for a_i, b_i in zip(a, b)
      ]
    )
  z = np.arange(-0.05, geometry.height, spacing)
  walls = np.concatenate([np.column_stack([rim, np.full(len(rim), zi)]) for zi in z])
  lo, hi = rim.min(0), rim.max(0)
  gx, gy = np.meshgrid(np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing))
  grid = np.column_stack([gx.ravel(), gy.ravel()])
  grid = grid[matplotlib.path.Path(rim).contains_points(grid)]
  top = np.column_stack([grid, np.full(len(grid), geometry.height)])
  return np.concatenate([walls, top]), matplotlib.path.Path(rim)


@pytest.mark.parametrize("name", ["box1", "cylinder", "prism"])
def test_object_distances_match_sampled_surface(name):
  geometry = object_geometry(TABLE_I[name])
  surface, footprint = _prism_surface(geometry)
  tree = cKDTree(surface)
  rng = np.random.default_rng(0)
  # Body frame = world at pose 0; points around and inside the object, up to 10 cm off.
  points = np.column_stack(
    [rng.uniform(-0.25, 0.25, 400), rng.uniform(-0.25, 0.25, 400), rng.uniform(0.0, 0.25, 400)]
  )
  distance, _ = object_distances(geometry, np.zeros(3), points, np.zeros(len(points)))
  inside = footprint.contains_points(points[:, :2]) & (points[:, 2] <= geometry.height)
  sampled = np.where(inside, -1.0, 1.0) * tree.query(points)[0]
  np.testing.assert_allclose(distance, sampled, atol=_SAMPLED_TOL)
  assert np.all(object_clearance_bound(geometry, np.zeros(3), points) <= distance + _EXACT_TOL)
  # The normal is the distance's gradient (central differences), at a moved pose too.
  pose = np.array([0.5, -0.1, 0.7])
  c, s = np.cos(pose[2]), np.sin(pose[2])
  world = np.column_stack([pose[:2] + points[:, :2] @ np.array([[c, s], [-s, c]]), points[:, 2]])
  distance_w, normal_w = object_distances(geometry, pose, world, np.zeros(len(points)))
  np.testing.assert_allclose(distance_w, distance, atol=_EXACT_TOL * 1e3)
  step = 1e-6
  gradient = np.stack(
    [
      (
        object_distances(geometry, pose, world + step * e, np.zeros(len(points)))[0]
        - object_distances(geometry, pose, world - step * e, np.zeros(len(points)))[0]
      )
      / (2 * step)
      for e in np.eye(3)
    ],
    1,
  )
  smooth = np.abs(np.linalg.norm(gradient, axis=1) - 1.0) < 1e-4  # off the medial axis
  assert smooth.mean() > 0.9
  np.testing.assert_allclose(normal_w[smooth], gradient[smooth], atol=1e-4)


@pytest.mark.parametrize("name", ["box1", "box4", "cylinder", "prism"])
def test_point_distance_matches_object_distances(name):
  """The tracker's plain-Python distance against the vectorised one it replaces,
  inside, outside, above and beside the object, at moved poses."""
  geometry = object_geometry(TABLE_I[name])
  rng = np.random.default_rng(1)
  for pose in (np.zeros(3), np.array([0.5, -0.1, 0.7]), np.array([0.4, 0.2, -2.9])):
    centre = pose[:2] + geometry.centre
    points = np.column_stack(
      [
        centre[0] + rng.uniform(-1.5, 1.5, 300) * geometry.bound,
        centre[1] + rng.uniform(-1.5, 1.5, 300) * geometry.bound,
        rng.uniform(-0.02, 2.0 * geometry.height, 300),
      ]
    )
    distance, normal = object_distances(geometry, pose, points, np.zeros(len(points)))
    footprint = placed_footprint(geometry, pose)
    single = np.array([point_distance(footprint, *p) for p in points.tolist()])
    assert (distance < 0).mean() > 0.05 and (distance > 0).mean() > 0.5  # both sides drawn
    np.testing.assert_allclose(single[:, 0], distance, atol=_EXACT_TOL)
    np.testing.assert_allclose(single[:, 1:], normal, atol=_EXACT_TOL)


def _centres(tracker, q):
  data = tracker.model.createData()
  pin.forwardKinematics(tracker.model, data, q)
  return np.array([data.oMi[w.joint].act(np.asarray(w.offset, float)) for w in tracker.witnesses])


def test_witness_rows_match_finite_differences():
  tracker = QPTracker()
  rng = np.random.default_rng(0)
  for _ in range(5):
    q = Q_HOME + rng.normal(0.0, 0.3, 7)
    centres = _centres(tracker, q)
    # A box whose top is 2 cm under the tool tip, so that the object rows are
    # computed (not the far early-out).
    tip = tool_pose(q).position
    contour = np.array([[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
    geometry = ObjectGeometry(contour, 0.0, np.zeros(2), tip[2] - 0.02, 0.15)
    obstacle = Obstacle(geometry, np.array([tip[0] + 0.05, tip[1], 0.4]))
    pin.computeAllTerms(tracker.model, tracker.data, q, np.zeros(7))
    distance, rows, active, min_distance = tracker._witness_rows(obstacle)
    n = len(tracker.witnesses)
    d_obj, normal = object_distances(geometry, obstacle.pose, centres, tracker.radii)
    np.testing.assert_allclose(distance[:n], centres[:, 2] - tracker.radii, atol=_EXACT_TOL)
    # Exact where the clearance bound is within the damper's reach; the others
    # are reported 1 m away with zero rows, and really are beyond its reach.
    reach = object_clearance_bound(geometry, obstacle.pose, centres) - tracker.radii
    near = reach <= tracker.collision.d_influence
    assert active.all() and near.any() and not near.all()
    np.testing.assert_allclose(distance[n:][near], d_obj[near], atol=_EXACT_TOL)
    assert np.all(distance[n:][~near] == 1.0) and np.all(rows[n:][~near] == 0.0)
    assert np.all(d_obj[~near] > tracker.collision.d_influence)
    assert min_distance[1] == pytest.approx(d_obj[near].min(), abs=_EXACT_TOL)
    # Exempt spheres (the poke window's) are neither enforced nor measured.
    exempt = frozenset(w.name for w, k in zip(tracker.witnesses, near) if k)
    _, exempt_rows, exempt_active, exempt_min = tracker._witness_rows(
      obstacle._replace(exempt=exempt)
    )
    assert not exempt_active[n:][near].any() and exempt_active[n:][~near].all()
    assert np.all(exempt_rows[n:] == 0.0) and exempt_min[1] == 1.0
    normal = np.where(near[:, None], normal, 0.0)
    step = 1e-6
    for j in range(7):
      e = np.zeros(7)
      e[j] = step
      velocity = (_centres(tracker, q + e) - _centres(tracker, q - e)) / (2 * step)  # (n, 3)
      np.testing.assert_allclose(rows[:n, j], velocity[:, 2], atol=_FD_TOL)
      np.testing.assert_allclose(rows[n:, j], (normal * velocity).sum(1), atol=_FD_TOL)
