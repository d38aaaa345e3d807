"""The world an episode runs in, apart from what the controller believes of it.

`World` is what MuJoCo simulates: the object as it really is and the scene's
own contact settings. The controller never reads it: it plans, aims and
rehearses with its belief (a `PlanarObject`) and its own measurements.
`Mismatch` is a distribution of worlds around a belief, `draw_world` one
draw of it, reproducible from a seed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxpoke.objects import PlanarObject, box, cylinder, prism
from jaxpoke.sim.scene import DT, tool_solref_ok


@dataclasses.dataclass(frozen=True)
class World:
  """obj: the object MuJoCo simulates; tool_solref: (time constant [s],
  damping ratio) of the tool tip's contacts (None: panda.xml's)."""

  obj: PlanarObject
  tool_solref: tuple | None = None

  def __post_init__(self):
    if not isinstance(self.obj, PlanarObject):
      raise ValueError(f"World.obj must be a PlanarObject, got {type(self.obj).__name__}")
    if self.tool_solref is not None and not tool_solref_ok(self.tool_solref):
      # Checked where the world is made, as the scene will check it.
      raise ValueError(
        f"World.tool_solref must be None or (time constant [s] >= 2 timesteps = {2 * DT:g} s, "
        f"damping ratio > 0), got {self.tool_solref!r}"
      )


def as_world(world) -> World:
  """A World from a World or a PlanarObject (panda.xml's tool contact)."""
  if isinstance(world, World):
    return world
  if isinstance(world, PlanarObject):
    return World(world)
  raise ValueError(f"world must be a World or a PlanarObject, got {type(world).__name__}")


def check_belief(world: World, belief: PlanarObject) -> None:
  """Raises ValueError unless the belief is an object of the world's shape class."""
  if not isinstance(belief, PlanarObject):
    raise ValueError(f"belief must be a PlanarObject, got {type(belief).__name__}")
  if belief.shape != world.obj.shape:
    raise ValueError(
      f"belief is a {belief.shape} but the world's object is a {world.obj.shape}: the "
      "controller must know the object's shape class"
    )
  # The support may differ (a world on feet, a belief on corners); the outline may not.
  if np.shape(belief.contour) != np.shape(world.obj.contour):
    raise ValueError(
      "belief and world differ in their number of contour vertices "
      f"({np.shape(belief.contour)} against {np.shape(world.obj.contour)})"
    )
  bad = [
    name for name in ("mass", "inertia", "mu_d", "mu_s")
    if not (math.isfinite(float(getattr(belief, name))) and float(getattr(belief, name)) > 0)
  ]
  if bad:
    raise ValueError(f"belief has non-finite or non-positive {bad}: give a physical prior")


def _range(value, name: str) -> tuple[float, float]:
  try:
    low, high = (float(v) for v in value)
  except (TypeError, ValueError):
    raise ValueError(f"Mismatch.{name} must be (low, high), got {value!r}") from None
  if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high):
    raise ValueError(
      f"Mismatch.{name} must be two finite scales 0 < low <= high, got {value!r}"
    )
  return low, high


def _radius(value) -> float:
  try:
    radius = float(value)
  except (TypeError, ValueError):
    raise ValueError(f"Mismatch.com_offset must be a radius [m], got {value!r}") from None
  if not (math.isfinite(radius) and 0 <= radius <= 0.05):
    raise ValueError(f"Mismatch.com_offset must be a radius 0 <= r <= 0.05 m, got {value!r}")
  return radius


# What a box can stand on, as fractions of its footprint (L, W) from the
# geometric centre: its 4 corners (MuJoCo's box-plane contact), 6 feet (2 x 3,
# inset by a tenth) or 25 points (a 5 x 5 grid of cell centres, a flat bottom).
SUPPORT_LAYOUTS = {
  "corners": None,
  "six_feet": np.array([(x, y) for x in (-0.4, 0.0, 0.4) for y in (-0.4, 0.4)]),
  "grid25": np.array([(x, y) for x in np.linspace(-0.4, 0.4, 5) for y in np.linspace(-0.4, 0.4, 5)]),
}


def _layouts(value) -> tuple:
  layouts = (value,) if isinstance(value, str) else tuple(value)
  if not layouts or any(layout not in SUPPORT_LAYOUTS for layout in layouts):
    raise ValueError(
      f"Mismatch.support must be a non-empty list of {sorted(SUPPORT_LAYOUTS)}, got {value!r}"
    )
  return layouts


@dataclasses.dataclass(frozen=True)
class Mismatch:
  """Worlds around a belief: each parameter of the belief scaled by a factor
  drawn uniformly from its (low, high) range (1, 1: the belief's own).

  mu_d: table friction; mass: mass, with the inertia scaled alike (the same
  shape, denser or lighter); tool_time_constant: the tool tip's contact
  time constant, MuJoCo's default 0.02 s scaled (critically damped; the
  belief keeps panda.xml's). In this scene the tool's restitution follows
  the contact's softness more than its damping: at 0.3 m/s on Box 1, e_r by
  eq. (33) is 0.59 at 0.0125 s, 0.75 at 0.02 s, and 0.54-0.64 for damping
  ratios 0.35-2 (a position-controlled arm drives the contact).

  com_offset: [m] the largest distance of the world's CoM from the belief's,
  drawn uniformly over the disc of that radius (0: the belief's CoM). The
  camera sees the object's shape, so it reports the pose of the point the
  belief takes for the CoM; the world's CoM is elsewhere by the draw.

  support: the layouts a box's world stands on, one drawn with equal odds
  (`SUPPORT_LAYOUTS`; a belief on corners then meets feet it does not know
  of); cylinders and prisms keep their own."""

  mu_d: tuple = (0.7, 1.3)
  mass: tuple = (0.85, 1.15)
  tool_time_constant: tuple = (0.5, 1.5)
  com_offset: float = 0.01
  support: tuple = ("corners", "six_feet", "grid25")

  def __post_init__(self):
    for name in ("mu_d", "mass", "tool_time_constant"):
      _range(getattr(self, name), name)
    _radius(self.com_offset)
    _layouts(self.support)


NO_MISMATCH = Mismatch(mu_d=(1.0, 1.0), mass=(1.0, 1.0), tool_time_constant=(1.0, 1.0),
                       com_offset=0.0, support=("corners",))
DEFAULT_TOOL_TIME_CONSTANT = 0.02  # [s] MuJoCo's default solref, panda.xml's tool tip
DEFAULT_TOOL_DAMPING_RATIO = 1.0  # critically damped, as MuJoCo's default


def draw_world(belief: PlanarObject, mismatch: Mismatch, rng: np.random.Generator) -> World:
  """One world of `mismatch` around `belief`; the draw order is fixed (mu_d,
  mass, tool_time_constant, com_offset, support), and a parameter without
  spread draws nothing. A tool range of (1, 1) keeps panda.xml's contact."""
  if not isinstance(mismatch, Mismatch):
    raise ValueError(f"mismatch must be a Mismatch, got {type(mismatch).__name__}")
  mu_scale = rng.uniform(*_range(mismatch.mu_d, "mu_d"))
  mass_scale = rng.uniform(*_range(mismatch.mass, "mass"))
  tool = _range(mismatch.tool_time_constant, "tool_time_constant")
  tool_solref = None
  if tool != (1.0, 1.0):
    scale = rng.uniform(*tool)
    tool_solref = (DEFAULT_TOOL_TIME_CONSTANT * scale, DEFAULT_TOOL_DAMPING_RATIO)
  obj = scaled_object(belief, mu_d=mu_scale, mass=mass_scale)
  radius = _radius(mismatch.com_offset)
  if radius > 0:
    r, angle = radius * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
    shift = r * np.array([math.cos(angle), math.sin(angle)])
    obj = with_com_offset(obj, np.asarray(belief.com_offset, float) + shift)
  layouts = _layouts(mismatch.support)
  if belief.shape == "box" and len(layouts) > 1:
    layout = layouts[int(rng.integers(len(layouts)))]
    if layout != "corners":
      obj = on_support(obj, layout)
  return World(obj, tool_solref)


def on_support(obj: PlanarObject, layout: str) -> PlanarObject:
  """The box obj standing on one of `SUPPORT_LAYOUTS` (its load shares balanced
  about its CoM); the scene gives such a box a foot at each support point."""
  if obj.shape != "box":
    raise ValueError(f"support layouts are for boxes, got a {obj.shape}")
  if layout not in SUPPORT_LAYOUTS:
    raise ValueError(f"layout must be one of {sorted(SUPPORT_LAYOUTS)}, got {layout!r}")
  fractions = SUPPORT_LAYOUTS[layout]
  if fractions is None:
    return _rebuilt(obj, obj.com_offset, "corners")
  points = fractions * np.asarray(obj.size, float)[:2] + np.asarray(obj.geometric_centre, float)
  return _rebuilt(obj, obj.com_offset, points)


def with_support_spread(obj: PlanarObject, spread: float) -> PlanarObject:
  """obj with its support points spread by `spread` about the geometric centre
  (< 1: drawn in, as feet or a flat bottom carry a box nearer its middle than
  its corners do) and their load shares balanced about the CoM; the scene
  stands such an object on a foot at each point. 1: obj itself."""
  spread = float(spread)
  if not (math.isfinite(spread) and spread > 0):
    raise ValueError(f"the support spread must be a finite number > 0, got {spread!r}")
  if spread == 1.0:
    return obj
  centre = np.asarray(obj.geometric_centre, float)
  points = spread * (np.asarray(obj.support_points, float) - centre) + centre
  return _rebuilt(obj, obj.com_offset, points)


def with_com_offset(obj: PlanarObject, com_offset) -> PlanarObject:
  """obj with its CoM at com_offset (2,) [m] from the geometric centre (body
  axes): the same shape, mass, inertia about the CoM, friction, support kind
  and load transfer, the contour and support points about the new CoM and the
  load shares balanced about it."""
  if obj.support not in ("corners", "uniform", "rim"):
    raise ValueError(
      f"with_com_offset rebuilds supports 'corners', 'uniform' and 'rim', not {obj.support!r}"
    )
  return _rebuilt(obj, com_offset, obj.support)


def _rebuilt(obj: PlanarObject, com_offset, support) -> PlanarObject:
  """obj made again by its factory with this CoM offset and support (a kind, or
  body-frame points about the new CoM); mass, inertia, friction and load
  transfer kept."""
  common = dict(
    mu_d=float(obj.mu_d), mu_s=float(obj.mu_s), support=support,
    com_offset=tuple(float(v) for v in com_offset), com_height=float(obj.com_height),
    inertia=float(obj.inertia), load_transfer=float(obj.load_transfer),
  )
  size = np.asarray(obj.size, float)
  if obj.shape == "box":
    return box(float(obj.mass), tuple(size), **common)
  if obj.shape == "cylinder":
    return cylinder(float(obj.mass), radius=float(obj.radius), height=float(size[2]), **common)
  if obj.shape == "prism":
    vertices = np.asarray(obj.contour, float) - np.asarray(obj.geometric_centre, float)
    return prism(float(obj.mass), vertices, height=float(size[2]), **common)
  raise ValueError(f"unknown shape {obj.shape!r}; allowed: box, cylinder, prism")


def scaled_object(obj: PlanarObject, mu_d: float = 1.0, mass: float = 1.0) -> PlanarObject:
  """obj with mu_d and mass scaled (the inertia with the mass)."""
  for name, value in (("mu_d", mu_d), ("mass", mass)):
    if not (math.isfinite(float(value)) and float(value) > 0):
      raise ValueError(f"the {name} scale must be a finite number > 0, got {value!r}")
  return obj.replace(
    mu_d=obj.mu_d * mu_d, mass=obj.mass * mass, inertia=obj.inertia * mass,
  )


def describe(world: World, belief: PlanarObject) -> str:
  """One line: the world's parameters against the belief's."""
  parts = []
  for name, unit in (("mu_d", ""), ("mass", " kg")):
    w, b = float(getattr(world.obj, name)), float(getattr(belief, name))
    parts.append(f"{name} {w:.3g}{unit} (belief {b:.3g}, {100 * (w / b - 1):+.0f}%)")
  if world.obj.support != belief.support:
    parts.append(f"on {len(world.obj.support_points)} support points (belief "
                 f"{len(belief.support_points)})")
  shift = np.asarray(world.obj.com_offset, float) - np.asarray(belief.com_offset, float)
  if np.any(shift):
    parts.append(f"CoM {1e3 * math.hypot(*shift):.3g} mm from the belief's")
  if world.tool_solref is not None:
    parts.append(f"tool contact time constant {1e3 * world.tool_solref[0]:.3g} ms (belief "
                 f"{1e3 * DEFAULT_TOOL_TIME_CONSTANT:.3g} ms)")
  return ", ".join(parts)
