"""Straight-hit logs (positions, tool speed and inertia along a known direction) as poke logs.

Many robot logs of object hits hold less than a `PokeLog` asks for: the
object's position before and after (a camera or a tape), the tool's speed
and the robot's directional inertia along the direction of the hit, and no
force sensor and no end orientation. `straight_hit_log` turns such rows into
a `PokeLog`: the hit's line runs through the object's CoM (or beside it, by
`lateral_offset`), so the contact point is where that line enters the
object's contour from behind; the tool velocity is the speed along the
direction, in the body frame; the end orientation is NaN unless given, and
the fit then uses the end positions alone.

What such a log can identify: with tool speeds only, the rest poses see
(1 + e_r)^2 / mu_d (`identify` reports that combination), and a hit
through the CoM does not spin the object, so the support layout is not seen.

  log = straight_hit_log(table, object_id, start, end, speed, inertia, direction)
  results = identify_batch(table, log, fit=("mu_d", "e_r"))
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from jaxpoke.identification.closed_form import IdentificationError
from jaxpoke.logs import PokeLog
from jaxpoke.objects import PlanarObject


def entry_point(contour: np.ndarray, direction: np.ndarray, offset: float = 0.0) -> np.ndarray:
  """(2,) [m] where the line along `direction` (body frame) enters the convex contour.

  The line passes `offset` [m] to the left of the CoM (the body origin);
  the point is the contour's intersection farthest back along the direction.
  """
  contour = np.asarray(contour, float)
  u = np.asarray(direction, float) / np.linalg.norm(direction)
  left = np.array([-u[1], u[0]])
  origin = offset * left
  best = None
  for a, b in zip(contour, np.roll(contour, -1, axis=0)):
    edge = b - a
    m = np.array([u, -edge]).T  # origin + t u = a + s edge
    if abs(np.linalg.det(m)) < 1e-12:
      continue
    t, s = np.linalg.solve(m, a - origin)
    if -1e-9 <= s <= 1 + 1e-9 and (best is None or t < best):
      best = t
  if best is None:
    raise IdentificationError(
      f"a hit {offset:+.3f} m beside the CoM along {u.round(3).tolist()} misses the object's "
      "contour: |lateral_offset| must be within the object's half width"
    )
  return origin + best * u


def straight_hit_log(
  objects: PlanarObject | Mapping[str, PlanarObject],
  object_id: Sequence[str] | str,
  start: np.ndarray,
  end: np.ndarray,
  tool_speed: np.ndarray,
  directional_mass: np.ndarray,
  direction: np.ndarray,
  *,
  start_angle: np.ndarray | None = None,
  end_angle: np.ndarray | None = None,
  lateral_offset: np.ndarray | None = None,
  timestamp: np.ndarray | None = None,
  meta: Mapping | None = None,
) -> PokeLog:
  """A validated `PokeLog` of N straight hits.

  Args:
    objects: the objects' models (one, or a table object_id -> model); only
      their contours are read, for the contact points.
    object_id: (N,) names (or one name for all rows).
    start, end: (N, 2) [m] world positions of the object (its CoM) before
      and after the hit.
    tool_speed: (N,) [m/s] the tool's speed along `direction` just before
      contact (> 0).
    directional_mass: (N,) [kg] the robot's effective mass along `direction`
      (lambda of eq. 15).
    direction: (N, 2) or (2,) world direction of the hit (normalised here).
    start_angle: (N,) [rad] the object's heading before the hit; None: each
      hit runs along the object's x axis (heading = the direction's angle).
    end_angle: (N,) [rad] the heading after, or None (not observed: NaN).
    lateral_offset: (N,) [m] the hit line's distance to the left of the CoM
      (default 0: through the CoM).
    timestamp, meta: as `PokeLog.from_arrays`.

  Raises:
    IdentificationError naming the argument and what is allowed; the log's
    own checks raise `logs.LogError`.
  """
  start, end = np.asarray(start, float), np.asarray(end, float)
  n = len(start)
  ids = [object_id] * n if isinstance(object_id, str) else [str(i) for i in object_id]

  def column(name, value, shape, default=None):
    if value is None:
      return default
    value = np.asarray(value, float)
    if value.shape == shape[1:] and len(shape) > 1:
      value = np.broadcast_to(value, shape)
    if value.shape != shape:
      raise IdentificationError(f"{name} must have shape {shape}, got {value.shape}")
    return value

  if start.shape != (n, 2) or end.shape != (n, 2):
    raise IdentificationError(
      f"start and end must be (N, 2) world positions [m], got {start.shape} and {end.shape}"
    )
  if len(ids) != n:
    raise IdentificationError(f"object_id needs {n} entries (one per row), got {len(ids)}")
  speed = column("tool_speed", tool_speed, (n,))
  lam = column("directional_mass", directional_mass, (n,))
  u = column("direction", direction, (n, 2))
  norm = np.linalg.norm(u, axis=1)
  if not np.all(np.isfinite(norm) & (norm > 0)):
    raise IdentificationError("direction must be finite and non-zero on every row")
  u = u / norm[:, None]
  if not np.all(np.isfinite(speed) & (speed > 0)):
    raise IdentificationError("tool_speed must be finite and > 0 m/s on every row")
  heading = np.arctan2(u[:, 1], u[:, 0])
  theta0 = column("start_angle", start_angle, (n,), heading)
  theta1 = column("end_angle", end_angle, (n,), np.full(n, np.nan))
  offset = column("lateral_offset", lateral_offset, (n,), np.zeros(n))
  table = objects if isinstance(objects, Mapping) else None
  missing = sorted({i for i in ids if table is not None and i not in table})
  if missing:
    raise IdentificationError(f"objects has no model for {missing[:6]}; it has {sorted(table)[:6]}")
  points, tool = np.zeros((n, 2)), np.zeros((n, 2))
  for k in range(n):
    obj = table[ids[k]] if table is not None else objects
    c, s = np.cos(theta0[k]), np.sin(theta0[k])
    body = np.array([c * u[k, 0] + s * u[k, 1], -s * u[k, 0] + c * u[k, 1]])
    points[k] = entry_point(np.asarray(obj.contour), body, offset[k])
    tool[k] = speed[k] * body
  return PokeLog.from_arrays(
    object_id=ids,
    pose_before=np.column_stack([start, theta0]),
    contact_point=points,
    pose_after=np.column_stack([end, theta1]),
    tool_velocity=tool,
    directional_mass=lam,
    timestamp=timestamp,
    meta={"source": "jaxpoke.identify.straight_hit_log"} | dict(meta or {}),
  )
