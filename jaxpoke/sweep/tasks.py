"""What one case computes: its parameters, its object, and the task's outputs.

Everything here is pure JAX over one case (a scalar case index), so the
runner vmaps it over a block of cases and shards the blocks over devices.
Case i's parameters are a function of i alone (the grid's mixed-radix digits
of i, or a random draw from `fold_in(key(seed), i)`), so a chunk computes the
same rows however the sweep is cut into chunks, devices or hosts.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke.contour import contour_point, impulse_from_angle
from jaxpoke.friction import slide_coupled, slide_energy, slide_fast, slide_table_for
from jaxpoke.impact import delivered_impulse, impulse_to_twist, pre_impact_speed
from jaxpoke.objects import PlanarObject
from jaxpoke.planning import cem, gradient, hybrid, make_problem, random_search
from jaxpoke.planning.problem import cost_terms, from_bounded, poke_masks, simulate
from jaxpoke.rollout import body_to_world
from jaxpoke.sweep.config import (DEFAULTS, PLAN_DEFAULT_TOOL_SPEED, SweepConfig, base_object,
                                  columns)


# --------------------------------------------------------------------------
# Objects per case.


def scaled_box(base: PlanarObject, length: jax.Array, width: jax.Array,
               mass: jax.Array | None = None) -> PlanarObject:
  """`base` (a box with a centred CoM) resized to length x width [m], jittable.

  Contour and support points ("corners" or "uniform") scale with the
  footprint, the support weights stay (they balance a centred CoM for any
  footprint), and the inertia follows the homogeneous-box law
  I = I_base (m / m_base) (L^2 + W^2) / (L_base^2 + W_base^2). For a box from
  `jaxpoke.box(m, (L, W, H))` this equals `jaxpoke.box(mass, (length, width, H))`.
  """
  mass = base.mass if mass is None else mass
  length0, width0 = base.size[0], base.size[1]
  scale = jnp.stack([length / length0, width / width0])
  inertia = base.inertia * (mass / base.mass) * (
      (length * length + width * width) / (length0 * length0 + width0 * width0))
  return base.replace(mass=mass, inertia=inertia, size=jnp.stack([length, width, base.size[2]]),
                      contour=base.contour * scale, support_points=base.support_points * scale)


def case_object(base: PlanarObject, p: dict) -> PlanarObject:
  """The object of one case: `base` with the case's object parameters.

  mass scales the inertia (the gyration radius stays); length/width resize a
  box (`scaled_box`), radius a cylinder; spread scales the support points
  about the CoM (a base narrower or wider than the footprint); mu_d, mu_s.
  """
  mass = p["mass"]
  if "length" in p:
    obj = scaled_box(base, p["length"], p["width"], mass)
  elif "radius" in p:
    s = p["radius"] / base.radius
    obj = base.replace(mass=mass, inertia=base.inertia * (mass / base.mass) * s * s,
                       radius=p["radius"],
                       size=jnp.stack([2 * p["radius"], 2 * p["radius"], base.size[2]]),
                       contour=base.contour * s, support_points=base.support_points * s)
  else:
    obj = base.replace(mass=mass, inertia=base.inertia * (mass / base.mass))
  return obj.replace(support_points=obj.support_points * p["spread"], mu_d=p["mu_d"],
                     mu_s=p["mu_s"])


# --------------------------------------------------------------------------
# Parameters per case.


def constants(cfg: SweepConfig) -> dict:
  """Arrays every case reads (passed to the device once, replicated)."""
  obj = base_object(cfg.object)
  dtype = np.dtype(cfg.dtype)
  obj = jax.tree.map(lambda x: np.asarray(x, dtype), obj)
  design = {a.name: np.asarray(a.values, dtype) for a in cfg.axes if a.kind == "values"}
  consts: dict[str, Any] = dict(base=obj, design=design, table=None, problem=None)
  if cfg.model == "fast" and cfg.task != "plan":
    consts["table"] = jax.tree.map(lambda x: np.asarray(x, dtype),
                                   slide_table_for(base_object(cfg.object)))
  if cfg.task == "plan":
    consts["problem"] = _base_problem(cfg, obj)
  return consts


def _base_problem(cfg: SweepConfig, obj: PlanarObject):
  o = cfg.plan
  return make_problem(base_object(cfg.object), np.zeros(3), np.zeros(3), o["max_pokes"],
                      cfg.model, tuple(o["weights"]),
                      "default" if o["workspace"] == "default" else None, None, o["symmetry"],
                      o.get("max_impulse"), cone_fraction=o["cone_fraction"])


def case_params(cfg: SweepConfig, consts: dict, index: jax.Array) -> dict:
  """Every active parameter of case `index` (a () int32), as () arrays."""
  dtype = jnp.dtype(cfg.dtype)
  base = consts["base"]
  p = {}
  if cfg.design == "grid":
    stride = 1
    for axis in reversed(cfg.axes):  # C order: the last axis varies fastest
      n = len(axis.values)
      p[axis.name] = consts["design"][axis.name][(index // stride) % n]
      stride *= n
  else:
    key = jax.random.fold_in(jax.random.key(cfg.seed), index)
    for j, axis in enumerate(cfg.axes):
      k = jax.random.fold_in(key, j)
      if axis.kind == "values":
        values = consts["design"][axis.name]
        p[axis.name] = values[jax.random.randint(k, (), 0, len(axis.values))]
      elif axis.log:
        p[axis.name] = jnp.exp(jax.random.uniform(k, (), dtype, np.log(axis.low),
                                                  np.log(axis.high)))
      else:
        p[axis.name] = jax.random.uniform(k, (), dtype, axis.low, axis.high)
  defaults = dict(DEFAULTS, mass=base.mass, mu_d=base.mu_d, mu_s=base.mu_s,
                  length=base.size[0], width=base.size[1], radius=base.radius,
                  tool_speed=PLAN_DEFAULT_TOOL_SPEED)
  for name in cfg.params:
    if name not in p:
      p[name] = jnp.asarray(cfg.fixed.get(name, defaults.get(name)), dtype)
  return p


# --------------------------------------------------------------------------
# Tasks: one case's outputs.


def _slide_model(cfg: SweepConfig, consts: dict):
  if cfg.model == "energy":
    return slide_energy
  if cfg.model == "coupled":
    return slide_coupled
  return lambda obj, twist: slide_fast(obj, twist, consts["table"])


def _slide(cfg, consts, p, obj):
  twist = jnp.stack([p["vx"], p["vy"], p["omega"]])
  rest = _slide_model(cfg, consts)(obj, twist)
  return dict(dx=rest[0], dy=rest[1], dtheta=rest[2], distance=jnp.hypot(rest[0], rest[1]))


def _poke(cfg, consts, p, obj):
  point, normal = contour_point(obj, p["u"], p["corner_margin"])
  lam, e_r = p["directional_mass"], p["e_r"]
  out = {}
  if "impulse" in p:
    magnitude = p["impulse"]
    out["tool_speed"] = pre_impact_speed(magnitude, obj.mass, lam, e_r)
  else:
    magnitude = delivered_impulse(p["tool_speed"], obj.mass, lam, e_r)
    out["impulse"] = magnitude
  impulse = impulse_from_angle(normal, magnitude, p["angle"])
  twist = impulse_to_twist(obj, point, impulse)
  rest = _slide_model(cfg, consts)(obj, twist)
  pose = jnp.stack([p["x0"], p["y0"], p["theta0"]])
  world = body_to_world(pose, rest)
  moving = magnitude > 0
  gain = jnp.where(moving, rest[2] / jnp.where(moving, magnitude, 1.0), 0.0)
  out.update(vx=twist[0], vy=twist[1], omega=twist[2], dx=rest[0], dy=rest[1], dtheta=rest[2],
             distance=jnp.hypot(rest[0], rest[1]), x=world[0], y=world[1], theta=world[2],
             rotation_gain=gain, in_cone=jnp.abs(p["angle"]) <= jnp.arctan(obj.mu_s))
  return out


def _plan(cfg, consts, p, obj, index):
  o = cfg.plan
  factories = dict(hybrid=hybrid, cem=cem, gradient=gradient, random=random_search)
  solver = factories[o["method"]](**o["budget"])
  base = consts["problem"]
  dtype = obj.mass.dtype
  if "max_impulse" in o:
    max_impulse = base.max_impulse
  else:
    max_impulse = delivered_impulse(p["tool_speed"], obj.mass, p["directional_mass"], p["e_r"])
  problem = base.replace(obj=obj, start=jnp.stack([p["x0"], p["y0"], p["theta0"]]),
                         goal=jnp.stack([p["gx"], p["gy"], p["gtheta"]]),
                         max_impulse=jnp.asarray(max_impulse, dtype),
                         cone=jnp.asarray(o["cone_fraction"], dtype) * jnp.arctan(obj.mu_s))
  key = jax.random.fold_in(jax.random.key(o["seed"]), index)
  result = solver.solve(problem, key)
  mask = poke_masks(problem.max_pokes, dtype)[result.k - 1]
  pokes = from_bounded(problem, result.x)
  sim = simulate(problem, pokes, mask)
  terms = cost_terms(problem, sim, mask)
  tol = o["tolerance"]
  reachable = (terms.translation <= tol[0]) & (terms.rotation <= tol[1]) & (terms.violation <= 0)
  final = sim.poses[-1]
  return dict(k=result.k, cost=result.cost, translation_error=terms.translation,
              rotation_error=terms.rotation, violation=terms.violation, reachable=reachable,
              x=final[0], y=final[1], theta=final[2],
              total_impulse=jnp.sum(pokes.magnitude * mask), max_impulse=problem.max_impulse,
              u0=pokes.u[0], alpha0=pokes.alpha[0], magnitude0=pokes.magnitude[0])


def case_outputs(cfg: SweepConfig, consts: dict, index: jax.Array) -> dict:
  """One row: case index, parameters and outputs of case `index` (a () int32)."""
  p = case_params(cfg, consts, index)
  obj = case_object(consts["base"], p)
  if cfg.task == "slide":
    out = _slide(cfg, consts, p, obj)
  elif cfg.task == "poke":
    out = _poke(cfg, consts, p, obj)
  else:
    out = _plan(cfg, consts, p, obj, index)
  row = dict(case=index, **{k: p[k] for k in cfg.params}, **out)
  kinds = columns(cfg)
  dtype = jnp.dtype(cfg.dtype)
  cast = {"float": dtype, "int": jnp.int32, "bool": jnp.bool_}
  return {k: jnp.asarray(row[k]).astype(cast[kinds[k]]) for k in kinds}
