"""Rigid objects lying on a table: the `PlanarObject` pytree and its factories.

Body frame: origin at the centre of mass (CoM), x along the object's length L,
y along its width W, z up, angles counter-clockwise. Every length is in metres,
every mass in kilograms.

Fields that a sweep or an identification varies (mass, inertia, mu, support
points and weights, contour) are pytree leaves, so `jax.vmap` and `jax.grad`
reach them. The shape kind and the support kind are static metadata: they pick
closed forms at trace time.

Factories (`box`, `cylinder`, `prism`) validate their input on the host with
numpy and raise `ValueError` saying what is wrong and what is allowed;
`PlanarObject(...)` itself does not validate, because JAX rebuilds it from
tracers inside `jit` and `vmap`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

GRAVITY = 9.81  # [m/s^2]

SHAPES = ("box", "cylinder", "prism")
SUPPORTS = ("uniform", "corners", "rim", "points")

# Resolution of the point set that stands for a uniform pressure patch in the
# coupled friction model: 8 x 8 cells keep the spin torque within 0.5% of the
# continuous patch (checked in tests) at 16 times the cost of 4 corners.
UNIFORM_GRID = 8
# Rings x sectors of the polar point set for a uniform disk.
DISK_RINGS, DISK_SECTORS = 5, 16
# Points on the rim of a cylinder for support="rim".
RIM_POINTS = 16
# Vertices of the polygon that stands for a cylinder's contour in plots only;
# poke points on a cylinder use the exact circle.
CIRCLE_VERTICES = 64


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlanarObject:
  """A rigid object resting on a planar table.

  Attributes:
    mass: () [kg].
    inertia: () [kg m^2], about the vertical axis through the CoM.
    mu_d: () dynamic (sliding) friction coefficient with the table.
    mu_s: () static friction coefficient between the poking tool and the
      object (bounds the impulse angle, eq. 26).
    size: (3,) [m] bounding extents (L, W, H) of the geometric shape.
    com_offset: (2,) [m] CoM minus geometric centre, in the body axes.
    com_height: () [m] height of the CoM above the table.
    radius: () [m] contour radius of a cylinder; 0 for polygons.
    contour: (V, 2) [m] convex contour polygon in the body frame,
      counter-clockwise (for a cylinder a fine polygon used for drawing).
    support_points: (P, 2) [m] body-frame points carrying the normal load.
    support_weights: (P,) share of the normal load at each point, sum 1.
    load_transfer: () share of the quasi-static normal-load shift that
      friction, acting com_height below the CoM, makes towards the leading
      edge (0 ignores it, 1 is a rigid object on a rigid table).
    shape: static, one of SHAPES.
    support: static, one of SUPPORTS; "uniform" selects closed forms.
  """

  mass: jax.Array
  inertia: jax.Array
  mu_d: jax.Array
  mu_s: jax.Array
  size: jax.Array
  com_offset: jax.Array
  com_height: jax.Array
  radius: jax.Array
  contour: jax.Array
  support_points: jax.Array
  support_weights: jax.Array
  load_transfer: jax.Array
  shape: str = dataclasses.field(default="box", metadata=dict(static=True))
  support: str = dataclasses.field(default="corners", metadata=dict(static=True))

  def replace(self, **changes: Any) -> "PlanarObject":
    """A copy with some fields changed (no validation: use inside jit/vmap)."""
    return dataclasses.replace(self, **changes)

  @property
  def geometric_centre(self) -> jax.Array:
    """(2,) [m] the geometric centre in the body frame."""
    return -self.com_offset

  def to_dict(self) -> dict:
    """A JSON-ready description that `from_dict` turns back into the object."""
    leaves = {
        f.name: np.asarray(getattr(self, f.name)).tolist()
        for f in dataclasses.fields(self)
        if f.name not in ("shape", "support")
    }
    return dict(leaves, shape=self.shape, support=self.support)


def from_dict(spec: dict) -> PlanarObject:
  """Builds an object from `to_dict` output or from a factory spec.

  A factory spec names the factory and its arguments, e.g.
  ``{"shape": "box", "mass": 0.21, "size": [0.237, 0.199, 0.102], "mu_d": 0.3}``.
  """
  spec = dict(spec)
  if "support_points" in spec:  # full to_dict output
    fields = {f.name for f in dataclasses.fields(PlanarObject)}
    unknown = set(spec) - fields
    if unknown:
      raise ValueError(f"unknown object fields {sorted(unknown)}; allowed: {sorted(fields)}")
    obj = PlanarObject(**{
        k: (v if k in ("shape", "support") else jnp.asarray(v, dtype=_float()))
        for k, v in spec.items()
    })
    check_object(obj)
    return obj
  shape = spec.pop("shape", None)
  factories = {"box": box, "cylinder": cylinder, "prism": prism}
  if shape not in factories:
    raise ValueError(f"object spec needs 'shape' in {sorted(factories)}, got {shape!r}")
  try:
    return factories[shape](**spec)
  except TypeError as e:
    raise ValueError(f"bad arguments for {shape}: {e}") from None


def load_object(path_or_name: str) -> PlanarObject:
  """A preset name from TABLE_I, or a JSON file holding a `from_dict` spec."""
  if path_or_name in TABLE_I:
    return TABLE_I[path_or_name]
  try:
    with open(path_or_name) as f:
      spec = json.load(f)
  except FileNotFoundError:
    raise ValueError(
        f"object {path_or_name!r} is neither a preset ({', '.join(TABLE_I)}) "
        "nor an existing JSON file") from None
  except json.JSONDecodeError as e:
    raise ValueError(f"object file {path_or_name!r} is not valid JSON: {e}") from None
  return from_dict(spec)


# --------------------------------------------------------------------------
# Factories.


def box(
    mass: float,
    size: Sequence[float] = (0.237, 0.199, 0.102),
    mu_d: float = 0.3,
    mu_s: float = 0.4,
    support: Any = "corners",
    com_offset: Sequence[float] = (0.0, 0.0),
    com_height: float | None = None,
    inertia: float | None = None,
    load_transfer: float = 1.0,
) -> PlanarObject:
  """A rectangular box of footprint L x W and height H.

  Args:
    mass: [kg].
    size: (L, W, H) [m]; x along L, y along W.
    mu_d: dynamic friction coefficient with the table.
    mu_s: static friction coefficient of the tool on the box (eq. 26).
    support: "corners" (4 bottom corners, as MuJoCo's box-plane contact),
      "uniform" (uniform pressure over the footprint), an array of points
      (P, 2) [m] in the body frame (load shared so the CoM is balanced), or a
      tuple (points, weights).
    com_offset: (2,) [m] CoM minus geometric centre.
    com_height: [m]; default H / 2.
    inertia: [kg m^2] about the vertical CoM axis; default homogeneous
      m (L^2 + W^2) / 12.
    load_transfer: share of the normal-load shift by friction below the CoM
      in the coupled model; 1 for a rigid object on a rigid table, 0 to
      ignore it.
  """
  size = _positive_vector("size", size, 3)
  length, width, height = size
  _positive("mass", mass)
  offset = _finite_vector("com_offset", com_offset, 2)
  half = np.array([length, width]) / 2
  corners = np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]], dtype=float) * half
  contour = corners - offset
  if inertia is None:
    inertia = mass * (length**2 + width**2) / 12
  if isinstance(support, str) and support == "uniform":
    cells = (np.arange(UNIFORM_GRID) + 0.5) / UNIFORM_GRID - 0.5
    gx, gy = np.meshgrid(cells * length, cells * width, indexing="ij")
    points = np.stack([gx.ravel(), gy.ravel()], -1) - offset
    support = ("uniform", points, None)
  elif isinstance(support, str) and support == "corners":
    support = ("corners", contour, None)
  return _build("box", mass, size, mu_d, mu_s, support, offset, com_height, inertia,
                0.0, contour, load_transfer)


def cylinder(
    mass: float,
    radius: float = 0.06,
    height: float = 0.15,
    mu_d: float = 0.3,
    mu_s: float = 0.4,
    support: Any = "uniform",
    com_offset: Sequence[float] = (0.0, 0.0),
    com_height: float | None = None,
    inertia: float | None = None,
    load_transfer: float = 1.0,
) -> PlanarObject:
  """An upright cylinder (a disk footprint).

  Args:
    support: "uniform" (uniform pressure over the disk), "rim" (a ring of
      points at the radius), points (P, 2) or (points, weights).
    inertia: default homogeneous m R^2 / 2.
    Others as in `box`.
  """
  _positive("radius", radius)
  _positive("height", height)
  _positive("mass", mass)
  offset = _finite_vector("com_offset", com_offset, 2)
  angles = 2 * np.pi * np.arange(CIRCLE_VERTICES) / CIRCLE_VERTICES
  contour = radius * np.stack([np.cos(angles), np.sin(angles)], -1) - offset
  if inertia is None:
    inertia = mass * radius**2 / 2
  if isinstance(support, str) and support == "uniform":
    # Equal-area rings, each point at its cell's area centroid radius.
    edges = radius * np.sqrt(np.arange(DISK_RINGS + 1) / DISK_RINGS)
    r_mid = (2 / 3) * (edges[1:] ** 3 - edges[:-1] ** 3) / (edges[1:] ** 2 - edges[:-1] ** 2)
    pts = []
    for i, r in enumerate(r_mid):
      phase = np.pi / DISK_SECTORS * (i % 2)
      a = phase + 2 * np.pi * np.arange(DISK_SECTORS) / DISK_SECTORS
      pts.append(r * np.stack([np.cos(a), np.sin(a)], -1))
    support = ("uniform", np.concatenate(pts) - offset, None)
  elif isinstance(support, str) and support == "rim":
    a = 2 * np.pi * np.arange(RIM_POINTS) / RIM_POINTS
    support = ("rim", radius * np.stack([np.cos(a), np.sin(a)], -1) - offset, None)
  size = (2 * radius, 2 * radius, height)
  return _build("cylinder", mass, size, mu_d, mu_s, support, offset, com_height, inertia,
                radius, contour, load_transfer)


def prism(
    mass: float,
    vertices: Sequence[Sequence[float]],
    height: float,
    mu_d: float = 0.3,
    mu_s: float = 0.4,
    support: Any = "corners",
    com_offset: Sequence[float] = (0.0, 0.0),
    com_height: float | None = None,
    inertia: float | None = None,
    load_transfer: float = 1.0,
) -> PlanarObject:
  """A right prism over any convex polygon (the paper's triangular prism).

  Args:
    vertices: (V, 2) [m] convex polygon, either orientation; it is shifted so
      that its area centroid is the geometric centre.
    support: "corners" (the polygon's vertices, as MuJoCo's mesh-plane
      contact), "uniform" (uniform pressure over the polygon), points, or
      (points, weights).
    inertia: default homogeneous, from the polygon's second moment.
  """
  _positive("height", height)
  _positive("mass", mass)
  verts = np.asarray(vertices, dtype=float)
  if verts.ndim != 2 or verts.shape[1] != 2 or verts.shape[0] < 3:
    raise ValueError(f"prism vertices must be (V >= 3, 2), got shape {verts.shape}")
  if not np.all(np.isfinite(verts)):
    raise ValueError("prism vertices must be finite")
  area, centroid, second_moment = _polygon_moments(verts)
  if area < 0:
    verts, area = verts[::-1], -area
  if area < 1e-8:
    raise ValueError(f"prism polygon is degenerate (area {area:.3g} m^2)")
  if not _is_convex(verts):
    raise ValueError("prism polygon must be convex (poke points use its outward normals)")
  offset = _finite_vector("com_offset", com_offset, 2)
  verts = verts - centroid
  contour = verts - offset
  if inertia is None:
    inertia = mass * abs(second_moment) / area
  if isinstance(support, str) and support == "uniform":
    lo, hi = verts.min(0), verts.max(0)
    n = 4 * UNIFORM_GRID
    gx, gy = np.meshgrid(*(lo[i] + (np.arange(n) + 0.5) / n * (hi[i] - lo[i]) for i in range(2)),
                         indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel()], -1)
    support = ("uniform", grid[_inside_convex(grid, verts)] - offset, None)
  elif isinstance(support, str) and support == "corners":
    support = ("corners", contour, None)
  size = tuple(verts.max(0) - verts.min(0)) + (height,)
  return _build("prism", mass, size, mu_d, mu_s, support, offset, com_height, inertia,
                0.0, contour, load_transfer)


# --------------------------------------------------------------------------
# Presets: the paper's Table I, plus the cylinder and prism of Sec. VI.
#
# The paper gives no friction values per box; mu_d = 0.3 and mu_s = 0.4 are
# placeholders typical of cardboard on wood (the paper's Fig. 2 uses 0.28).
# It omits the cylinder's and the prism's sizes: we take a 12 cm wide, 15 cm
# tall cylinder and a prism over an equilateral triangle of 20 cm sides,
# 10 cm tall. Supports follow MuJoCo's contacts (box corners, prism vertices,
# cylinder rim), since MuJoCo is the ground truth of our tests and demos; build
# your own with support="uniform" for a soft, flat-bottomed object.

def _table_i() -> dict[str, PlanarObject]:
  side = 0.2
  triangle = side * np.array([[1.0, 0.0], [-0.5, math.sqrt(3) / 2], [-0.5, -math.sqrt(3) / 2]])
  triangle /= math.sqrt(3)  # circumradius side / sqrt(3)
  return {
      "box1": box(0.21, (0.237, 0.199, 0.102)),
      "box2": box(0.32, (0.240, 0.145, 0.100)),
      "box3": box(0.91, (0.310, 0.225, 0.110)),
      "box4": box(1.12, (0.349, 0.206, 0.099)),
      "cylinder": cylinder(0.39, radius=0.06, height=0.15, support="rim"),
      "prism": prism(0.41, triangle, height=0.10),
  }


# --------------------------------------------------------------------------
# Validation and assembly (host side, numpy).


def _float():
  return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


def _positive(name: str, value: Any) -> float:
  try:
    v = float(value)
  except (TypeError, ValueError):
    raise ValueError(f"{name} must be a positive number, got {value!r}") from None
  if not math.isfinite(v) or v <= 0:
    raise ValueError(f"{name} must be a finite positive number, got {v}")
  return v


def _non_negative(name: str, value: Any) -> float:
  v = float(value)
  if not math.isfinite(v) or v < 0:
    raise ValueError(f"{name} must be a finite number >= 0, got {v}")
  return v


def _finite_vector(name: str, value: Any, n: int) -> np.ndarray:
  v = np.asarray(value, dtype=float)
  if v.shape != (n,):
    raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
  if not np.all(np.isfinite(v)):
    raise ValueError(f"{name} must be finite, got {v}")
  return v


def _positive_vector(name: str, value: Any, n: int) -> np.ndarray:
  v = _finite_vector(name, value, n)
  if np.any(v <= 0):
    raise ValueError(f"{name} must be positive in every entry, got {v}")
  return v


def _polygon_moments(verts: np.ndarray) -> tuple[float, np.ndarray, float]:
  """Signed area, centroid and polar second moment about the centroid."""
  x, y = verts[:, 0], verts[:, 1]
  xn, yn = np.roll(x, -1), np.roll(y, -1)
  cross = x * yn - xn * y
  area = cross.sum() / 2
  if abs(area) < 1e-12:
    return area, verts.mean(0), 0.0
  cx = ((x + xn) * cross).sum() / (6 * area)
  cy = ((y + yn) * cross).sum() / (6 * area)
  ixx = ((y**2 + y * yn + yn**2) * cross).sum() / 12
  iyy = ((x**2 + x * xn + xn**2) * cross).sum() / 12
  polar_origin = ixx + iyy
  polar = polar_origin - area * (cx**2 + cy**2)
  return area, np.array([cx, cy]), polar


def _is_convex(verts: np.ndarray) -> bool:
  d1 = np.roll(verts, -1, axis=0) - verts
  d2 = np.roll(d1, -1, axis=0)
  cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
  return bool(np.all(cross > -1e-12)) or bool(np.all(cross < 1e-12))


def _inside_convex(points: np.ndarray, verts: np.ndarray, margin: float = 0.0) -> np.ndarray:
  """Points strictly inside a counter-clockwise convex polygon."""
  edge = np.roll(verts, -1, axis=0) - verts
  rel = points[:, None, :] - verts[None]
  cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
  lengths = np.linalg.norm(edge, axis=-1)
  return np.all(cross / lengths > margin, axis=-1)


def balanced_weights(points: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
  """Normal-load shares that hold a rigid object in balance on its support.

  Moment balance about the CoM (the body origin) asks sum_i w_i r_i = 0. The
  shares closest to `base` (default equal) that satisfy it add a linear
  field, the pressure of a rigid body on a uniform elastic bed; where that
  field would pull (a far-off CoM), those points lift off and the rest is
  solved again, as the bed would.

  Raises:
    ValueError: if the CoM lies outside the support polygon (the object tips).
  """
  points = np.asarray(points, dtype=float)
  n = len(points)
  base = np.full(n, 1 / n) if base is None else np.asarray(base, dtype=float)
  active = np.ones(n, dtype=bool)
  target = np.array([1.0, 0.0, 0.0])
  for _ in range(n):
    a = np.concatenate([np.ones((1, active.sum())), points[active].T])
    # Minimise |w - base|^2 s.t. sum w = 1, sum w r = 0 (a 3-row equality).
    lagrange = np.linalg.lstsq(a @ a.T, target - a @ base[active], rcond=None)[0]
    weights = np.zeros(n)
    weights[active] = base[active] + a.T @ lagrange
    balanced = np.allclose(a @ weights[active], target, atol=1e-9)
    if balanced and np.all(weights >= -1e-12):
      weights = np.clip(weights, 0.0, None)
      return weights / weights.sum()
    if not balanced:
      break
    active &= weights > 0  # lift off every point the field would pull
    if active.sum() == 0:
      break
  raise ValueError(
      "the centre of mass lies outside the support polygon: the object would "
      "tip over (move com_offset inside the footprint)")


def _build(shape, mass, size, mu_d, mu_s, support, offset, com_height, inertia, radius,
           contour, load_transfer) -> PlanarObject:
  mu_d = _positive("mu_d", mu_d)
  mu_s = _positive("mu_s", mu_s)
  inertia = _positive("inertia", inertia)
  size = np.asarray(size, dtype=float)
  com_height = size[2] / 2 if com_height is None else _positive("com_height", com_height)
  kind, points, weights = _parse_support(support)
  points = np.asarray(points, dtype=float)
  if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
    raise ValueError(f"support points must be (P >= 1, 2), got shape {points.shape}")
  if not np.all(np.isfinite(points)):
    raise ValueError("support points must be finite")
  if weights is None:
    weights = balanced_weights(points)
  else:
    weights = np.asarray(weights, dtype=float)
    if weights.shape != (len(points),):
      raise ValueError(f"support weights must be ({len(points)},), got {weights.shape}")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0):
      raise ValueError("support weights must be finite and non-negative")
    if abs(weights.sum() - 1) > 1e-6:
      raise ValueError(f"support weights must sum to 1, got {weights.sum():.6g}")
    moment = np.linalg.norm(weights @ points)
    if moment > 1e-3 * float(np.max(size[:2])):
      raise ValueError(
          f"support load centre is {moment * 1e3:.2f} mm from the CoM: the object "
          "would not rest in balance (weights must satisfy sum w_i r_i = 0 in the "
          "body frame, whose origin is the CoM; pass points alone to balance them)")
  if np.any(np.abs(offset) >= np.asarray(size[:2]) / 2):
    raise ValueError(f"com_offset {offset} lies outside the footprint {size[:2]}")
  f = _float()
  # Converted on the host and placed as is: jnp.asarray(x, dtype) compiles a
  # conversion per shape (tens of ms each in a fresh process).
  def array(x):
    return jax.device_put(np.asarray(x, f))

  obj = PlanarObject(
      mass=array(mass), inertia=array(inertia), mu_d=array(mu_d), mu_s=array(mu_s),
      size=array(size), com_offset=array(offset), com_height=array(com_height),
      radius=array(radius), contour=array(contour), support_points=array(points),
      support_weights=array(weights),
      load_transfer=array(_non_negative("load_transfer", load_transfer)),
      shape=shape, support=kind)
  check_object(obj)
  return obj


def _parse_support(support: Any) -> tuple[str, np.ndarray, np.ndarray | None]:
  if isinstance(support, tuple) and len(support) == 3 and isinstance(support[0], str):
    return support  # produced by a factory
  if isinstance(support, str):
    raise ValueError(f"support {support!r} is not available for this shape; allowed: "
                     "'uniform', 'corners' (box, prism), 'rim' (cylinder), points (P, 2), "
                     "or (points, weights)")
  if isinstance(support, tuple) and len(support) == 2:
    return "points", support[0], support[1]
  return "points", support, None


def check_object(obj: PlanarObject) -> None:
  """Host-side checks of one concrete object: ValueError naming what is wrong."""
  if obj.shape not in SHAPES:
    raise ValueError(f"shape must be one of {SHAPES}, got {obj.shape!r}")
  if obj.support not in SUPPORTS:
    raise ValueError(f"support must be one of {SUPPORTS}, got {obj.support!r}")
  for name in ("mass", "inertia", "mu_d", "mu_s", "com_height"):
    v = np.asarray(getattr(obj, name))
    if v.shape != () or not np.isfinite(v) or v <= 0:
      raise ValueError(f"{name} must be a finite positive scalar, got {v}")
  contour = np.asarray(obj.contour)
  if contour.ndim != 2 or contour.shape[1] != 2 or len(contour) < 3:
    raise ValueError(f"contour must be (V >= 3, 2), got {contour.shape}")
  area, _, _ = _polygon_moments(contour)
  if area <= 1e-8:
    raise ValueError("contour must be a counter-clockwise polygon of positive area")
  if obj.shape == "cylinder" and not float(obj.radius) > 0:
    raise ValueError("a cylinder needs a positive radius")
  w = np.asarray(obj.support_weights)
  if abs(w.sum() - 1) > 1e-5 or np.any(w < 0):
    raise ValueError("support weights must be non-negative and sum to 1")


class _Presets(Mapping):
  """TABLE_I, built on first use: importing jaxpoke must not touch a device,
  or jax.distributed.initialize could no longer run (multi-host sweeps)."""

  _objects: dict | None = None

  def _built(self) -> dict:
    if self._objects is None:
      type(self)._objects = _table_i()
    return self._objects

  def __getitem__(self, name: str) -> PlanarObject:
    return self._built()[name]

  def __iter__(self):
    return iter(("box1", "box2", "box3", "box4", "cylinder", "prism"))

  def __len__(self) -> int:
    return 6

  def __contains__(self, name) -> bool:
    return name in ("box1", "box2", "box3", "box4", "cylinder", "prism")


TABLE_I: Mapping[str, PlanarObject] = _Presets()
