"""Poking-workspace constraints for the planner, as frozen JAX pytrees.

Each workspace has `signed_distance(xy)`: xy (..., 2) [m] table coordinates in
the world frame -> (...,) [m], negative inside, zero on the boundary, and
`contains(xy)` -> (...,) bool. Both are pure jnp, so they jit, vmap and grad;
the gradient is finite everywhere (also at the centre of the annulus and
outside the grid of a GridWorkspace).

- `AnnulusSector`: closed form, the default region in front of a Panda base.
- `GridWorkspace`: a signed distance field on a regular grid (bilinear), built
  on the host from a boolean map, e.g. from jaxpoke.robot.workspace_map.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


def _safe_norm(v, axis=-1):
  """|v| with a zero (not NaN) gradient at v = 0."""
  squared = jnp.sum(v * v, axis=axis)
  positive = squared > 0
  return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AnnulusSector:
  """Ring sector {r_min <= |p - center| <= r_max, |angle(p - center) - heading| <= half_angle}.

  center: (2,) [m]; r_min, r_max: [m]; half_angle: [rad] in (0, pi]; heading: [rad].
  Defaults: a Panda base at the origin facing +x, poking with the tool tip at
  about 0.1 m height. r_min = 0.30 m keeps the tool and forearm clear of the
  base; r_max = 0.75 m is inside the horizontal-tool reach at that height
  (the computed map, experiments/fig2_workspace.py, reaches further but thins
  out); half_angle = 0.9 * pi/2 (81 deg) stays off the sides, where joint 1
  and the elbow run into their limits for some poke directions.

  The signed distance is max(radial, angular): exact inside and on the
  boundary, and outside a 1-Lipschitz lower bound of the Euclidean distance
  (smaller than it near the four corners), which is what a constraint needs.
  """

  center: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(2))
  r_min: float | jax.Array = 0.30
  r_max: float | jax.Array = 0.75
  half_angle: float | jax.Array = 0.9 * np.pi / 2
  heading: float | jax.Array = 0.0

  def signed_distance(self, xy):
    """xy: (..., 2) [m] -> (...,) [m], negative inside."""
    rel = jnp.asarray(xy) - jnp.asarray(self.center)
    r = _safe_norm(rel)
    radial = jnp.maximum(self.r_min - r, r - self.r_max)
    c, s = jnp.cos(self.heading), jnp.sin(self.heading)
    local_x = c * rel[..., 0] + s * rel[..., 1]
    local_y = -s * rel[..., 0] + c * rel[..., 1]
    # atan2 has no gradient at the origin: evaluate it at a dummy point there.
    at_origin = r <= 0
    phi = jnp.abs(
      jnp.arctan2(jnp.where(at_origin, 0.0, local_y), jnp.where(at_origin, 1.0, local_x))
    )
    excess = phi - self.half_angle  # > 0 outside the wedge
    # Distance to the nearest wedge ray: r sin|excess| up to 90 degrees, r beyond.
    to_ray = r * jnp.sin(jnp.clip(jnp.abs(excess), 0.0, jnp.pi / 2))
    angular = jnp.where(excess > 0, to_ray, -to_ray)
    return jnp.maximum(radial, angular)

  def contains(self, xy):
    """xy: (..., 2) [m] -> (...,) bool."""
    return self.signed_distance(xy) <= 0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GridWorkspace:
  """Signed distance field on a regular grid, bilinear in between.

  origin: (2,) [m] world (x, y) of sample sdf[0, 0].
  resolution: [m] grid spacing (same along x and y).
  sdf: (nx, ny) [m]; sdf[i, j] is the signed distance at
    origin + (i * resolution, j * resolution); negative inside.
  Outside the grid box the value at the nearest box point plus the distance
  to the box is returned, so the field keeps growing (and its gradient
  points back to the grid) instead of saturating.
  """

  origin: jax.Array
  resolution: float | jax.Array
  sdf: jax.Array

  @classmethod
  def from_occupancy(cls, inside, origin, resolution) -> "GridWorkspace":
    """Builds the SDF of a boolean map on the host (scipy EDT).

    inside: (nx, ny) bool, True where the workspace is; the cell centres are
    at origin + (i, j) * resolution. The boundary is placed half a cell
    outside the last inside cell. Cells beyond the map count as outside.
    Raises ValueError for an empty map or a map with fewer than 2 x 2 cells.
    """
    from scipy.ndimage import distance_transform_edt

    inside = np.asarray(inside, dtype=bool)
    if inside.ndim != 2 or min(inside.shape) < 2:
      raise ValueError(f"inside must be a 2-D bool map of at least 2 x 2, got {inside.shape}")
    if not inside.any():
      raise ValueError("inside is empty: a workspace needs at least one inside cell")
    if not resolution > 0:
      raise ValueError(f"resolution must be > 0 m, got {resolution}")
    padded = np.pad(inside, 1, constant_values=False)
    to_outside = distance_transform_edt(padded)[1:-1, 1:-1]
    to_inside = distance_transform_edt(~padded)[1:-1, 1:-1]
    sdf = np.where(inside, -(to_outside - 0.5), to_inside - 0.5) * resolution
    return cls(jnp.asarray(origin, dtype=float), float(resolution), jnp.asarray(sdf))

  @property
  def shape(self):
    return self.sdf.shape

  def signed_distance(self, xy):
    """xy: (..., 2) [m] -> (...,) [m], negative inside."""
    xy = jnp.asarray(xy)
    origin = jnp.asarray(self.origin)
    size = jnp.array(self.sdf.shape, dtype=xy.dtype) - 1.0
    upper = origin + size * self.resolution
    clamped = jnp.clip(xy, origin, upper)
    outside = _safe_norm(xy - clamped)
    f = (clamped - origin) / self.resolution
    cell = jnp.clip(jnp.floor(f), 0.0, size - 1.0)
    t = f - cell
    i = cell[..., 0].astype(jnp.int32)
    j = cell[..., 1].astype(jnp.int32)
    tx, ty = t[..., 0], t[..., 1]
    grid = jnp.asarray(self.sdf)
    value = (
      (1 - tx) * (1 - ty) * grid[i, j]
      + tx * (1 - ty) * grid[i + 1, j]
      + (1 - tx) * ty * grid[i, j + 1]
      + tx * ty * grid[i + 1, j + 1]
    )
    return value + outside

  def contains(self, xy):
    """xy: (..., 2) [m] -> (...,) bool."""
    return self.signed_distance(xy) <= 0

  def area(self) -> float:
    """Area [m^2] of the inside cells (host-side, for reports)."""
    return float(np.sum(np.asarray(self.sdf) < 0)) * float(self.resolution) ** 2

  def cell_centers(self) -> np.ndarray:
    """(nx, ny, 2) [m] world coordinates of the grid samples."""
    nx, ny = self.sdf.shape
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return np.asarray(self.origin) + self.resolution * np.stack([ix, iy], axis=-1)
