"""The episode's MuJoCo scene: models/panda.xml, the table plane z = 0 and the object.

The object is generated from a `PlanarObject` (`object_body_mjcf`): box geom,
cylinder geom or the prism's extruded mesh (on feet where its support is a set
of points); elliptic cones; the object-table
contact and friction mu_d as in jaxpoke.sim.free_object; the tool tip against
the object with friction mu_s (MuJoCo takes the larger of the two geoms'
coefficients).
"""

from __future__ import annotations

import math

import numpy as np

from jaxpoke.robot.model import PANDA_XML
from jaxpoke.sim.free_object import SOLIMP, SOLREF

DT = 1e-3  # [s] physics and control period
FOOT_RADIUS = 0.003  # [m] the spheres an object on support points stands on


def _vec(values) -> str:
  return " ".join(f"{float(v):.9g}" for v in values)


def object_body_mjcf(obj, pose=(0.55, 0.0, 0.0), name: str = "object") -> tuple[str, str]:
  """(asset, body) MJCF snippets of a PlanarObject as a free body at `pose` (x, y, theta)."""
  mass, izz, mu = float(obj.mass), float(obj.inertia), float(obj.mu_d)
  length, width, height = (float(v) for v in np.asarray(obj.size))
  offset = np.asarray(obj.com_offset, float)
  com_height = float(obj.com_height)
  centre = (-offset[0], -offset[1], height / 2 - com_height)
  contact = (
    f'friction="{mu:.9g} 0 0" condim="3" solref="{_vec(SOLREF)}" '
    f'solimp="{_vec(SOLIMP)}" rgba="0.8 0.6 0.3 1"'
  )
  asset = ""
  if obj.shape == "box":
    geom = (
      f'<geom name="{name}" type="box" size="{_vec((length / 2, width / 2, height / 2))}"'
      f' pos="{_vec(centre)}" {contact}/>'
    )
    ixx, iyy = mass * (width**2 + height**2) / 12, mass * (length**2 + height**2) / 12
  elif obj.shape == "cylinder":
    radius = float(obj.radius)
    geom = (
      f'<geom name="{name}" type="cylinder" size="{_vec((radius, height / 2))}" '
      f'pos="{_vec(centre)}" {contact}/>'
    )
    ixx = iyy = mass * (3 * radius**2 + height**2) / 12
  elif obj.shape == "prism":
    contour = np.asarray(obj.contour, float)
    bottom = np.concatenate([contour, np.full((len(contour), 1), -com_height)], 1)
    top = bottom + np.array([0.0, 0.0, height])
    asset = f'<mesh name="{name}_mesh" vertex="{_vec(np.concatenate([bottom, top]).ravel())}"/>'
    geom = f'<geom name="{name}" type="mesh" mesh="{name}_mesh" {contact}/>'
    ixx = iyy = izz / 2 + mass * height**2 / 12
  else:
    raise ValueError(f"unknown shape {obj.shape!r}; allowed: box, cylinder, prism")
  if obj.support == "points":
    # The table touches the object only at its support points: a small sphere
    # at each, and the shape's geom meets the robot alone (contype 0 matches no
    # conaffinity of the table; panda.xml's geoms have contype 2).
    geom = geom.replace(f'<geom name="{name}" ', f'<geom name="{name}" contype="0" conaffinity="2" ', 1)
    for i, (px, py) in enumerate(np.asarray(obj.support_points, float)):
      geom += (
        f'\n      <geom name="{name}_foot{i}" type="sphere" size="{FOOT_RADIUS:.9g}" '
        f'pos="{_vec((px, py, FOOT_RADIUS - com_height))}" {contact}/>'
      )
  x, y, theta = (float(v) for v in pose)
  quat = (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))
  body = (
    f'<body name="{name}" pos="{x:.9g} {y:.9g} {com_height + 1e-4:.9g}" '
    f'quat="{_vec(quat)}">\n      <freejoint name="{name}_free"/>\n'
    f'      <inertial pos="0 0 0" mass="{mass:.9g}" diaginertia="{_vec((ixx, iyy, izz))}"/>'
    f"\n      {geom}\n    </body>"
  )
  return asset, body


def tool_solref_ok(solref, timestep: float = DT) -> bool:
  """Whether (time constant [s], damping ratio) is a tool contact MuJoCo can
  integrate at `timestep`: the time constant at least 2 timesteps, damping > 0."""
  solref = np.asarray(solref, float)
  return bool(solref.shape == (2,) and np.all(np.isfinite(solref))
              and solref[0] >= 2 * timestep and solref[1] > 0)


def episode_mjcf(obj, pose=(0.55, 0.0, 0.0), timestep: float = DT, tool_solref=None) -> str:
  """The episode scene as one MJCF string: panda.xml + table + the object at `pose`.

  The tool tip's friction is set to obj.mu_s (tool-object friction, eq. 26).
  tool_solref: (time constant [s], damping ratio) of the tool tip's contacts
  with SOLIMP (None: panda.xml's, MuJoCo's default 0.02 s, which MuJoCo
  averages with the object's SOLREF to a 12.5 ms time constant).
  """
  text = PANDA_XML.read_text()
  asset, body = object_body_mjcf(obj, pose)
  mu_s = float(obj.mu_s)
  tip = 'friction="0.1 0.005 0.0001"'
  if tip not in text:
    raise ValueError("panda.xml changed: tool_tip_col friction attribute not found")
  contact = f'friction="{mu_s:.9g} 0.005 0.0001"'
  if tool_solref is not None:
    solref = np.asarray(tool_solref, float)
    if not tool_solref_ok(solref, timestep):
      raise ValueError(
        f"tool_solref must be (time constant >= 2 timesteps = {2 * timestep:g} s, "
        f"damping ratio > 0), got {tool_solref!r}"
      )
    contact += f' solref="{_vec(solref)}" solimp="{_vec(SOLIMP)}"'
  text = text.replace(tip, contact, 1)
  head = '<compiler angle="radian" autolimits="true"/>'
  option = (
    f'{head}\n  <option timestep="{timestep:.9g}" cone="elliptic" '
    'integrator="implicitfast"/>\n  <visual><global offwidth="640" offheight="480"/>'
    "</visual>"
  )
  if asset:
    option += f"\n  <asset>{asset}</asset>"
  text = text.replace(head, option, 1)
  world = (
    f'  <light pos="0.5 0 2.0" dir="0 0 -1" directional="true"/>\n'
    f'    <geom name="table" type="plane" size="2 2 0.05" rgba="0.75 0.6 0.45 1" '
    f'friction="{float(obj.mu_d):.9g} 0 0" condim="3" solref="{_vec(SOLREF)}" '
    f'solimp="{_vec(SOLIMP)}"/>\n    {body}\n  </worldbody>'
  )
  return text.replace("</worldbody>", world, 1)
