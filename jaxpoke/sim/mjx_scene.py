"""The MJX poke scene: models/scene_mjx.xml loaded once, batched over environments.

MJX (JAX MuJoCo) runs the same physics as C MuJoCo with fixed-size contact
arrays, so only the scene's two explicit contact pairs exist: tool tip - box
and box - table (models/scene_mjx.xml says why and how). An `MjxScene` holds
the C model, its `mjx.Model` and the ids the rollouts need.

Per-environment variation is a batched `mjx.Model`: `batch_model(scene,
params)` gives the fields an object changes (body mass, inertia and inverse
weights, box size and bounding radius, pair friction) a leading axis B and
returns the `in_axes` tree to `jax.vmap` over with. Everything else stays
shared, so B environments cost B copies of ~10 small arrays.

Only boxes with the CoM at the geometric centre are supported here (Table I
boxes): the geom sits at the body origin.

Also `free_object_mjcf`: the free-object scene of `jaxpoke.sim.free_object`
with the MJX solver settings, so C MuJoCo and MJX can run the same XML.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxpoke.sim import free_object

SCENE_MJX_XML = pathlib.Path(__file__).resolve().parents[2] / "models" / "scene_mjx.xml"

# Solver settings of scene_mjx.xml (physics notes, sec. 4: Menagerie's mjx_panda
# uses 5 / 8). 8 Newton iterations: the free slide moved by < 0.1 mm from 8 to 20.
TIMESTEP = 2e-3  # [s]
ITERATIONS = 8
LS_ITERATIONS = 8

ROBOT_DOF = 7
BOX_QPOS = slice(7, 14)  # free joint of the box: xyz, quaternion (w x y z)
BOX_QVEL = slice(7, 13)  # linear (world), angular (body)


class MjxScene(NamedTuple):
  """The compiled scene.

  mj_model: mujoco.MjModel; mjx_model: its mjx.Model (unbatched).
  box_body, box_geom, tip_geom, table_geom: ids; tip_pair, table_pair: pair ids.
  """

  mj_model: mujoco.MjModel
  mjx_model: mjx.Model
  box_body: int
  box_geom: int
  tip_geom: int
  table_geom: int
  tip_pair: int
  table_pair: int


def load_scene(timestep: float = TIMESTEP, iterations: int = ITERATIONS,
               ls_iterations: int = LS_ITERATIONS, path: str | pathlib.Path = SCENE_MJX_XML
               ) -> MjxScene:
  """Loads models/scene_mjx.xml with the given solver settings.

  Args:
    timestep: [s] physics step; keep <= 2.5 ms (solref time constant 5 ms
      needs >= 2 steps; MuJoCo clamps it otherwise, making contacts softer).
    iterations, ls_iterations: Newton solver iterations and line-search steps.
  """
  m = mujoco.MjModel.from_xml_path(str(path))
  m.opt.timestep = timestep
  m.opt.iterations = iterations
  m.opt.ls_iterations = ls_iterations
  ids = dict(
      box_body=m.body("box").id, box_geom=m.geom("box_geom").id,
      tip_geom=m.geom("tool_tip_col").id, table_geom=m.geom("table").id,
      tip_pair=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_PAIR, "tip_box"),
      table_pair=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_PAIR, "box_table"))
  return MjxScene(m, mjx.put_model(m), **ids)


# --------------------------------------------------------------------------
# Per-environment object parameters.


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BoxParams:
  """Per-environment box parameters, leading axis B on every field.

  mass: (B,) [kg]; size: (B, 3) [m] full extents (L, W, H);
  inertia: (B, 3) [kg m^2] principal moments about the CoM (ixx, iyy, izz);
  mu_d: (B,) box-table friction; mu_s: (B,) tool-box friction.
  """

  mass: jax.Array
  size: jax.Array
  inertia: jax.Array
  mu_d: jax.Array
  mu_s: jax.Array

  @property
  def num_envs(self) -> int:
    return int(np.shape(self.mass)[0])


def box_params(objects: Sequence) -> BoxParams:
  """`BoxParams` of `PlanarObject` boxes (CoM at the centre), one per environment.

  izz is obj.inertia; ixx, iyy are a homogeneous solid's, as in
  free_object.object_mjcf.
  """
  rows = []
  for obj in objects:
    if obj.shape != "box":
      raise ValueError(f"the MJX scene holds a box, got shape {obj.shape!r}")
    if np.any(np.abs(np.asarray(obj.com_offset)) > 1e-9) or abs(
        float(obj.com_height) - float(obj.size[2]) / 2) > 1e-9:
      raise ValueError("the MJX scene needs the CoM at the box centre")
    mass = float(obj.mass)
    length, width, height = (float(v) for v in np.asarray(obj.size))
    rows.append((mass, (length, width, height),
                 (mass * (width**2 + height**2) / 12, mass * (length**2 + height**2) / 12,
                  float(obj.inertia)), float(obj.mu_d), float(obj.mu_s)))
  mass, size, inertia, mu_d, mu_s = (np.asarray(c, dtype=float) for c in zip(*rows))
  return BoxParams(mass, size, inertia, mu_d, mu_s)


def _inverse_weights(scene: MjxScene, params: BoxParams) -> tuple[np.ndarray, np.ndarray]:
  """(B, 6) dof_invweight0 rows and (B, 2) body_invweight0 rows of the box.

  MuJoCo scales constraint regularisation by these (efc_diagApprox), computed
  at compile time from the mass: set here with mj_setConst so a changed mass
  gets the contact softness C MuJoCo would give it.
  """
  m = mujoco.MjModel.from_xml_path(str(SCENE_MJX_XML))
  d = mujoco.MjData(m)
  body, dof = scene.box_body, m.body_dofadr[scene.box_body]
  cache: dict = {}
  dofs, bodies = [], []
  for mass, inertia in zip(np.asarray(params.mass), np.asarray(params.inertia)):
    key = (float(mass), *map(float, inertia))
    if key not in cache:
      m.body_mass[body] = mass
      m.body_inertia[body] = inertia
      mujoco.mj_setConst(m, d)
      cache[key] = (m.dof_invweight0[dof:dof + 6].copy(), m.body_invweight0[body].copy())
    dofs.append(cache[key][0])
    bodies.append(cache[key][1])
  return np.asarray(dofs), np.asarray(bodies)


def batch_model(scene: MjxScene, params: BoxParams) -> tuple[mjx.Model, mjx.Model]:
  """(batched mjx.Model, in_axes) for `jax.vmap(f, in_axes=(in_axes, ...))`.

  The box's body_mass, body_inertia, body_invweight0, dof_invweight0,
  geom_size, geom_rbound and both pairs' friction get a leading axis B;
  everything else is shared (in_axes None).
  """
  m = scene.mjx_model
  b, g, dof = scene.box_body, scene.box_geom, int(scene.mj_model.body_dofadr[scene.box_body])
  n = params.num_envs
  tile = lambda x: jnp.broadcast_to(x, (n, *x.shape))
  half = jnp.asarray(params.size) / 2
  dof_w, body_w = _inverse_weights(scene, params)

  def friction(mu):
    # (tangent, tangent, torsion, roll, roll); condim 3 uses the first two.
    mu = jnp.asarray(mu)
    return jnp.stack([mu, mu, jnp.full_like(mu, 0.005), jnp.full_like(mu, 1e-4),
                      jnp.full_like(mu, 1e-4)], -1)

  pair_friction = tile(m.pair_friction)
  pair_friction = pair_friction.at[:, scene.tip_pair].set(friction(params.mu_s))
  pair_friction = pair_friction.at[:, scene.table_pair].set(friction(params.mu_d))
  fields = dict(
      body_mass=tile(m.body_mass).at[:, b].set(jnp.asarray(params.mass)),
      body_inertia=tile(m.body_inertia).at[:, b].set(jnp.asarray(params.inertia)),
      body_invweight0=tile(m.body_invweight0).at[:, b].set(jnp.asarray(body_w)),
      dof_invweight0=tile(m.dof_invweight0).at[:, dof:dof + 6].set(jnp.asarray(dof_w)),
      geom_size=tile(m.geom_size).at[:, g].set(half),
      geom_rbound=tile(m.geom_rbound).at[:, g].set(jnp.linalg.norm(half, axis=-1)),
      pair_friction=pair_friction,
  )
  batched = m.replace(**fields)
  in_axes = jax.tree_util.tree_map(lambda _: None, m)
  in_axes = in_axes.replace(**{k: 0 for k in fields})
  return batched, in_axes


def box_qpos(pose, height) -> jax.Array:
  """(..., 7) free-joint qpos of a box resting at world pose (x, y, theta), CoM at H/2."""
  pose = jnp.asarray(pose)
  half = pose[..., 2] / 2
  z = jnp.broadcast_to(jnp.asarray(height) / 2, pose.shape[:-1])
  zero = jnp.zeros_like(half)
  return jnp.stack([pose[..., 0], pose[..., 1], z, jnp.cos(half), zero, zero, jnp.sin(half)], -1)


# --------------------------------------------------------------------------
# The free-object scene with MJX solver settings.


def free_object_mjcf(obj, timestep: float = TIMESTEP, iterations: int = ITERATIONS,
                     ls_iterations: int = LS_ITERATIONS) -> str:
  """free_object.object_mjcf(obj) with the MJX solver (Newton, few iterations).

  Timesteps above free_object's 2.5 ms limit are allowed here on purpose (for
  the timestep study): MuJoCo then clamps solref's time constant to 2 steps.
  """
  xml = free_object.object_mjcf(obj, min(timestep, 2e-3))
  option = (f'timestep="{timestep:.9g}" solver="Newton" iterations="{iterations}" '
            f'ls_iterations="{ls_iterations}"')
  xml, count = re.subn(r'timestep="[^"]*"', option, xml, count=1)
  assert count == 1, "free_object.object_mjcf changed its <option>"
  return xml.replace("</option>", "").replace(
      'gravity="0 0 -9.81"/>', 'gravity="0 0 -9.81"><flag eulerdamp="disable"/></option>', 1)
