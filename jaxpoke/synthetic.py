"""Synthetic poke logs with known truth, for identification tests and benchmarks.

`synthetic_log(obj, n_pokes, key, ...)` pokes `obj` (the truth) n_pokes times
in sequence from a random start pose: each poke at a random contour point,
its impulse inside the tool's friction cone, the rest poses from the coupled
model (engine="model") or C MuJoCo (engine="mujoco"; pokes are short forces
at the poke point, `jaxpoke.sim.free_object`). The log records them as a vision
system and a robot would: every logged pose with Gaussian noise (each pose its
own measurement), a fraction of the rows corrupted by tracker glitches, a
fraction missed (the tool missed; the tracker reports the pose unchanged).
`synthetic_logs` does the same for many objects at once (one vmapped rollout).

In MuJoCo the object touches the table where its geom does (a box at its 4
bottom corners; mujoco_contacts="shape", `free_object.object_mjcf`) or on
small spheres ("feet") at its support points (mujoco_contacts="support",
`support_mjcf`): any point layout, whose load shares MuJoCo then decides.

The truth (mu_d, e_r, corrupted and missed rows, noise) goes in `log.meta`.
"""

from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke.contour import contour_point, friction_cone_angle, impulse_from_angle
from jaxpoke.impact import pre_impact_speed
from jaxpoke.logs import PokeLog
from jaxpoke.objects import PlanarObject
from jaxpoke.rollout import rollout

MODES = ("impulse", "velocity")
ENGINES = ("model", "mujoco")
MUJOCO_CONTACTS = ("shape", "support")
# [m] Radius of the spherical feet of mujoco_contacts="support": small against
# the footprint (the contact point moves by r * tilt while the object rocks).
FOOT_RADIUS = 0.002
# Tracker glitch of a corrupted row: a jump of this many metres in a random
# direction and this many radians either way (wrong blob, symmetric flip).
GLITCH_TRANSLATION = (0.03, 0.10)
GLITCH_ROTATION = (0.2, 0.8)
# Fraction of the friction cone used for impulse directions: pokes near the
# cone's edge slip on a real tool.
CONE_USE = 0.8


def _seed(key) -> np.random.Generator:
  if isinstance(key, (int, np.integer)):
    return np.random.default_rng(int(key))
  return np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())


def _as_list(objs) -> list[PlanarObject]:
  if isinstance(objs, PlanarObject):
    if np.ndim(objs.mass) == 0:
      return [objs]
    return [jax.tree.map(lambda x: x[i], objs) for i in range(np.shape(objs.mass)[0])]
  return list(objs)


@functools.partial(jax.jit, static_argnames=("corner_margin",))
def _pokes(objs, u, alpha_frac, speed, corner_margin):
  """Poke points and impulses for stacked objects: u, alpha_frac, speed (B, K)."""

  def one(obj, u, af, v):
    point, normal = contour_point(obj, u, corner_margin)
    alpha = af * CONE_USE * friction_cone_angle(obj)
    return point, impulse_from_angle(normal, v * obj.mass, alpha)

  return jax.vmap(one)(objs, u, alpha_frac, speed)


@jax.jit
def _rollout_model(objs, pose0, points, impulses):
  return jax.vmap(lambda o, p, q, i: rollout(o, p, q, i, "coupled"))(objs, pose0, points, impulses)


def support_mjcf(
  obj: PlanarObject,
  timestep: float = 1e-4,
  foot_radius: float = FOOT_RADIUS,
) -> str:
  """MJCF of `obj` standing on spherical feet at its support points (free body on a plane).

  The counterpart of `free_object.object_mjcf` for support layouts that no
  geom has (feet inside the footprint, three legs, an off-centre CoM): the
  body has the same inertial, frame and contact settings, but only the feet
  (radius foot_radius, bottoms at z = 0) touch the table. obj.support_weights
  are not imposed: MuJoCo shares the load among the feet itself. At rest it
  gives `objects.balanced_weights` (tests/test_identify_mujoco.py); while the
  object moves, redundant feet share it by MuJoCo's own rule (6 feet
  spinning: the 4 corners carry it all), which 3 feet, or 4 symmetric ones,
  leave no room for (experiments/identify_mujoco.py).
  """
  from jaxpoke.sim.free_object import SOLIMP, SOLREF, _vec, check_timestep, free_body_scene

  check_timestep(timestep)
  mass, izz, mu = float(obj.mass), float(obj.inertia), float(obj.mu_d)
  length, width, height = (float(v) for v in np.asarray(obj.size))
  com_height = float(obj.com_height)
  ixx, iyy = mass * (width**2 + height**2) / 12, mass * (length**2 + height**2) / 12
  contact = f'friction="{mu:.9g} 0 0" condim="3" solref="{_vec(SOLREF)}" solimp="{_vec(SOLIMP)}"'
  feet = "\n      ".join(
    f'<geom name="foot{i}" type="sphere" size="{foot_radius:.9g}" '
    f'pos="{_vec((x, y, foot_radius - com_height))}" {contact}/>'
    for i, (x, y) in enumerate(np.asarray(obj.support_points, float))
  )
  return free_body_scene(
    "support_object", timestep, contact, com_height, mass, (ixx, iyy, izz), feet
  )


def simulate_pokes_mjcf(
  xml: str, pose0, points, impulses, impulse_duration: float | None = None
) -> np.ndarray:
  """`free_object.simulate_pokes` for any scene XML with a free body named "object".

  Returns (K + 1, 3) [m, m, rad] world poses: the settled start, then the
  rest pose after each poke (a zero impulse is a missed poke: no force).
  """
  from jaxpoke.sim import free_object

  duration = free_object.IMPULSE_DURATION if impulse_duration is None else impulse_duration
  sim = free_object.FreeObjectSim(xml)
  poses = [sim.place(pose0)]
  for point, impulse in zip(np.asarray(points, float), np.asarray(impulses, float)):
    if np.any(impulse != 0):
      free_object._apply_poke(sim, point, impulse, duration)
      sim.run_to_rest(free_object.MAX_TIME)
    poses.append(sim.pose())
  return np.asarray(poses)


def _mujoco_scene(obj: PlanarObject, timestep: float, contacts: str) -> str:
  from jaxpoke.sim.free_object import object_mjcf

  return object_mjcf(obj, timestep) if contacts == "shape" else support_mjcf(obj, timestep)


def synthetic_logs(
  objs: Sequence[PlanarObject] | PlanarObject,
  n_pokes: int,
  key,
  *,
  noise_xy: float = 0.002,
  noise_theta: float = 0.01,
  corrupt_frac: float = 0.1,
  missed_frac: float = 0.0,
  mode: str = "impulse",
  e_r: float | Sequence[float] = 0.5,
  directional_mass: float | tuple[float, float] = 3.5,
  impulse_frac: float = 0.0,
  speed_range: tuple[float, float] = (0.4, 1.2),
  engine: str = "model",
  mujoco_timestep: float = 1e-4,
  mujoco_contacts: str = "shape",
  mujoco_impulse_duration: float | None = None,
  corner_margin: float = 0.01,
  object_ids: Sequence[str] | None = None,
) -> list[PokeLog]:
  """One synthetic log per object (objects of one structure when engine="model").

  Args:
    objs: the true objects (a list, or one stacked PlanarObject).
    n_pokes: pokes per object (K).
    key: a jax PRNG key or an int seed.
    noise_xy, noise_theta: [m], [rad] std of every logged pose.
    corrupt_frac: fraction of rows (rounded) whose pose_after is a glitch.
    missed_frac: fraction of rows (rounded, others than the corrupted) where
      the tool missed: the object stays and pose_after = pose_before.
    mode: "impulse" logs the measured impulse; "velocity" logs the tool
      velocity V^- = pre_impact_speed(|iota|, m, lambda, e_r) along the impulse
      and lambda (eq. 15) and no impulse, except in a fraction `impulse_frac`
      of the rows, where a force sensor measured the impulse too.
    e_r: true restitution, one value or one per object (velocity mode).
    directional_mass: [kg] lambda, or a (low, high) range sampled per poke.
    speed_range: [m/s] post-impact CoM speed, uniform.
    engine: "model" (coupled friction) or "mujoco" (C MuJoCo, about 0.1 s
      per poke at the default 1e-4 s timestep).
    mujoco_contacts: "shape" (the geom's own contacts: a box's corners) or
      "support" (feet at obj.support_points, `support_mjcf`).
    mujoco_impulse_duration: [s] how long each poke's force is held
      (default free_object.IMPULSE_DURATION, 2 ms).
    corner_margin: [m] poke points keep this far from polygon corners.
    object_ids: names of the objects (default "obj0", "obj1", ...).

  Returns:
    list of PokeLog, truth in each log's meta.
  """
  if mode not in MODES:
    raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
  if engine not in ENGINES:
    raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
  if mujoco_contacts not in MUJOCO_CONTACTS:
    raise ValueError(f"mujoco_contacts must be one of {MUJOCO_CONTACTS}, got {mujoco_contacts!r}")
  if n_pokes < 1:
    raise ValueError(f"n_pokes must be >= 1, got {n_pokes}")
  for name, frac in (
    ("corrupt_frac", corrupt_frac),
    ("missed_frac", missed_frac),
    ("impulse_frac", impulse_frac),
  ):
    if not 0 <= frac <= 1:
      raise ValueError(f"{name} must be in [0, 1], got {frac}")
  singles = _as_list(objs)
  b, k = len(singles), int(n_pokes)
  n_corrupt = int(round(corrupt_frac * k))
  n_missed = min(int(round(missed_frac * k)), k - n_corrupt)
  rng = _seed(key)
  stacked = (
    objs
    if isinstance(objs, PlanarObject) and np.ndim(objs.mass)
    else jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *singles)
  )
  dtype = stacked.mass.dtype
  u = rng.uniform(0, 1, (b, k))
  points, impulses = _pokes(
    stacked,
    jnp.asarray(u, dtype),
    jnp.asarray(rng.uniform(-1, 1, (b, k)), dtype),
    jnp.asarray(rng.uniform(*speed_range, (b, k)), dtype),
    corner_margin=float(corner_margin),
  )
  points, impulses = np.asarray(points, float), np.asarray(impulses, float)
  pose0 = np.concatenate([rng.uniform(-0.3, 0.3, (b, 2)), rng.uniform(-np.pi, np.pi, (b, 1))], 1)
  # Which rows are glitched and which missed: exact counts, random places.
  order = np.argsort(rng.uniform(size=(b, k)), axis=1)
  corrupt = np.zeros((b, k), bool)
  missed = np.zeros((b, k), bool)
  np.put_along_axis(corrupt, order[:, :n_corrupt], True, axis=1)
  np.put_along_axis(missed, order[:, n_corrupt : n_corrupt + n_missed], True, axis=1)
  applied = np.where(missed[..., None], 0.0, impulses)  # a missed poke moves nothing
  if engine == "model":
    poses = np.asarray(
      _rollout_model(
        stacked, jnp.asarray(pose0, dtype), jnp.asarray(points, dtype), jnp.asarray(applied, dtype)
      ),
      float,
    )
  else:
    poses = np.stack(
      [
        simulate_pokes_mjcf(
          _mujoco_scene(o, mujoco_timestep, mujoco_contacts),
          pose0[i],
          points[i],
          applied[i],
          mujoco_impulse_duration,
        )
        for i, o in enumerate(singles)
      ]
    )
  noise = lambda shape: rng.normal(size=shape) * np.array([noise_xy, noise_xy, noise_theta])
  before = poses[:, :-1] + noise((b, k, 3))
  after = poses[:, 1:] + noise((b, k, 3))
  direction = rng.uniform(0, 2 * np.pi, (b, k))
  jump = rng.uniform(*GLITCH_TRANSLATION, (b, k))
  glitch = np.stack(
    [
      jump * np.cos(direction),
      jump * np.sin(direction),
      rng.choice([-1, 1], (b, k)) * rng.uniform(*GLITCH_ROTATION, (b, k)),
    ],
    -1,
  )
  after = np.where(corrupt[..., None], after + glitch, after)
  after = np.where(missed[..., None], before, after)
  wrap = lambda a: np.mod(a + np.pi, 2 * np.pi) - np.pi  # vision reports wrapped angles
  before[..., 2], after[..., 2] = wrap(before[..., 2]), wrap(after[..., 2])
  e_r = np.broadcast_to(np.asarray(e_r, float), (b,))
  if isinstance(directional_mass, tuple):
    lam = rng.uniform(*directional_mass, (b, k))
  else:
    lam = np.full((b, k), float(directional_mass))
  logs = []
  for i, obj in enumerate(singles):
    m = float(obj.mass)
    imp = impulses[i]
    kwargs = {"impulse": imp}
    if mode == "velocity":
      mag = np.linalg.norm(imp, axis=1)
      tool = imp / mag[:, None] * pre_impact_speed(mag, m, lam[i], e_r[i])[:, None]
      sensed = np.zeros(k, bool)
      sensed[rng.permutation(k)[: int(round(impulse_frac * k))]] = True
      kwargs = {
        "impulse": np.where(sensed[:, None], imp, np.nan),
        "tool_velocity": tool,
        "directional_mass": lam[i],
      }
    name = f"obj{i}" if object_ids is None else object_ids[i]
    meta = {
      "synthetic": {
        "engine": engine,
        "mode": mode,
        "mu_d": float(obj.mu_d),
        "e_r": float(e_r[i]),
        **(
          {"mujoco_contacts": mujoco_contacts, "mujoco_timestep": mujoco_timestep}
          if engine == "mujoco"
          else {}
        ),
        "noise_xy_m": noise_xy,
        "noise_theta_rad": noise_theta,
        "corrupted_rows": np.flatnonzero(corrupt[i]).tolist(),
        "missed_rows": np.flatnonzero(missed[i]).tolist(),
      }
    }
    logs.append(
      PokeLog.from_arrays(
        object_id=[name] * k,
        pose_before=before[i],
        contact_point=points[i],
        pose_after=after[i],
        timestamp=np.arange(k, dtype=float),
        meta=meta,
        **kwargs,
      )
    )
  return logs


def synthetic_log(obj: PlanarObject, n_pokes: int, key, **kwargs) -> PokeLog:
  """One object's synthetic log; keyword arguments as `synthetic_logs`."""
  return synthetic_logs([obj], n_pokes, key, **kwargs)[0]


def straight_hit_logs(
  objs: Sequence[PlanarObject],
  n_hits: int,
  key,
  *,
  missed_frac: float = 0.7,
  missed_travel: tuple[float, float] = (0.0, 0.006),
  speed_range: tuple[float, float] = (1.1, 1.7),
  directional_mass: tuple[float, float] = (3.0, 8.0),
  e_r: float | Sequence[float] = 0.3,
  noise_xy: float = 0.002,
  mujoco_timestep: float = 1e-4,
  object_ids: Sequence[str] | None = None,
) -> list[PokeLog]:
  """Straight robot hits made in C MuJoCo, logged as a robot without a force sensor logs them.

  Each object is hit n_hits times in sequence along its x axis through its
  CoM (the tool at the centre of its -x face): the tool's speed V^- is
  uniform in speed_range and the robot's directional mass in
  directional_mass, the impulse is eq. (15)'s with the object's e_r, held
  `free_object.IMPULSE_DURATION` in MuJoCo. A share `missed_frac` of the
  hits grazed or missed: the object moved by a distance uniform in
  missed_travel [m] along the hit (turning by up to 0.02 rad), though the
  tool's speed is logged as for any hit. The log holds what a camera and
  the robot give (`identification.straight_hits.straight_hit_log`): start
  and end positions with noise_xy [m] noise, the start heading, no end
  heading, the tool speed, the directional mass and the direction.

  Returns:
    list of PokeLog, truth (mu_d, e_r, missed rows, true rest distances) in meta.
  """
  from jaxpoke.identification.straight_hits import straight_hit_log
  from jaxpoke.impact import delivered_impulse
  from jaxpoke.sim import free_object

  if not 0 <= missed_frac <= 1:
    raise ValueError(f"missed_frac must be in [0, 1], got {missed_frac}")
  if n_hits < 1:
    raise ValueError(f"n_hits must be >= 1, got {n_hits}")
  rng = _seed(key)
  e_r = np.broadcast_to(np.asarray(e_r, float), (len(objs),))
  logs = []
  for i, obj in enumerate(objs):
    m, half = float(obj.mass), float(np.asarray(obj.size)[0]) / 2
    sim = free_object.FreeObjectSim(_mujoco_scene(obj, mujoco_timestep, "shape"))
    pose = sim.place(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
    speed = rng.uniform(*speed_range, n_hits)
    lam = rng.uniform(*directional_mass, n_hits)
    missed = np.zeros(n_hits, bool)
    missed[rng.permutation(n_hits)[: int(round(missed_frac * n_hits))]] = True
    starts, ends, headings, travel = [], [], [], []
    for k in range(n_hits):
      starts.append(pose[:2].copy())
      headings.append(pose[2])
      if missed[k]:
        step = rng.uniform(*missed_travel)
        turn = rng.uniform(-0.02, 0.02)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        after = np.array([pose[0] + step * c, pose[1] + step * s, pose[2] + turn])
        sim.place(after)
        pose = sim.pose()
      else:
        impulse = delivered_impulse(speed[k], m, lam[k], e_r[i])
        free_object._apply_poke(
          sim, np.array([-half, 0.0]), np.array([impulse, 0.0]), free_object.IMPULSE_DURATION
        )
        sim.run_to_rest(free_object.MAX_TIME)
        pose = sim.pose()
      ends.append(pose[:2].copy())
      travel.append(float(np.hypot(*(pose[:2] - starts[-1]))))
    start = np.array(starts) + rng.normal(size=(n_hits, 2)) * noise_xy
    end = np.array(ends) + rng.normal(size=(n_hits, 2)) * noise_xy
    heading = np.array(headings)
    direction = np.column_stack([np.cos(heading), np.sin(heading)])
    name = f"obj{i}" if object_ids is None else object_ids[i]
    meta = {
      "synthetic": {
        "engine": "mujoco",
        "mode": "straight_hits",
        "mu_d": float(obj.mu_d),
        "e_r": float(e_r[i]),
        "mujoco_timestep": mujoco_timestep,
        "noise_xy_m": noise_xy,
        "missed_rows": np.flatnonzero(missed).tolist(),
        "true_travel_m": travel,
      }
    }
    logs.append(
      straight_hit_log(
        obj, name, start, end, speed, lam, direction, start_angle=heading,
        timestamp=np.arange(n_hits, dtype=float), meta=meta,
      )
    )
  return logs
