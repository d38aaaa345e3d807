"""Ground truth: a free object sliding on a table in C MuJoCo (numpy).

The reference engine of the friction tests and of the planners' validation:
the object is a free body on a plane, with MuJoCo's elliptic friction cone
(the default pyramidal cone is anisotropic, see physics notes, sec. 1).

- `object_mjcf(obj)`: the scene as an MJCF string.
- `simulate_twist(obj, twist)`: rest pose after a body-frame twist, the
  counterpart of `jaxpoke.slide`; `simulate_twists` runs a batch over worker
  processes.
- `simulate_pokes(obj, pose0, points, impulses)`: a poke sequence executed as
  short constant forces, the counterpart of `jaxpoke.rollout`.

Body frame as in `jaxpoke.objects`: origin at the CoM, z up. MuJoCo's contact
points are its own, not the object's `support_points`: a box touches the
plane at its 4 bottom corners, a mesh (the prism) at up to 3 vertices, a
cylinder at 3 points of its rim.
"""

from __future__ import annotations

import math
import multiprocessing
from typing import Sequence

import mujoco
import numpy as np

TIMESTEP = 1e-4  # [s] ground-truth default (physics notes: converged to ~0.3 mm there)
MAX_TIME = 10.0  # [s] longest slide simulated before giving up on rest
SETTLE_TIME = 0.02  # [s] the object settles into the stiff contact before a slide
IMPULSE_DURATION = 2e-3  # [s] a poke is impulse / duration held for this long
# Rest: CoM speed and spin below these at REST_CHECKS consecutive checks, one
# check every REST_CHECK_INTERVAL. Friction decelerates at mu g ~ 3 m/s^2, so the
# last 1e-4 m/s of a slide lasts ~30 us: resting is detected within one check.
REST_SPEED = 1e-4  # [m/s]
REST_SPIN = 1e-3  # [rad/s]
REST_CHECKS = 2
REST_CHECK_INTERVAL = 1e-3  # [s]
# Contact softness. solref (time constant 5 ms, critically damped) must stay
# >= 2 timesteps, so timesteps up to 2.5 ms are allowed; with solimp (0.95,
# 0.99, width 1 mm) the Table I objects sink by 3 um. While it slides, a box
# rocks on 2-3 of its corners (fewer than 4 contacts in almost every step, tilt
# rate ~0.1 rad/s), which makes fast spins sensitive to the timestep. Among
# (2 ms, 0.99/0.999), (5 ms, 0.95/0.99), (20 ms, 0.9/0.95), 5 ms gave the
# smallest change from 1e-4 s to 5e-5 s over 120 box twists: 0.3 / 1.8 mm and
# 0.003 / 0.024 rad (median / p95), against 0.4 / 2.9 mm and 0.006 / 0.040 rad
# for 2 ms.
SOLREF = (0.005, 1.0)
SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)


def _f(x) -> float:
  return float(np.asarray(x))


def _vec(values: Sequence[float]) -> str:
  return " ".join(f"{float(v):.9g}" for v in values)


def object_mjcf(obj, timestep: float = TIMESTEP) -> str:
  """The MJCF of `obj` (a `PlanarObject`) as a free body on a plane at z = 0.

  The body frame is the object's CoM frame; the geom is placed so that its
  centre lies at (-com_offset, H/2 - com_height) in it. The inertial is set
  explicitly: mass, CoM at the body origin, izz = obj.inertia (ixx and iyy of
  a homogeneous solid; they barely matter for a flat slide). Both geoms get
  friction mu_d (MuJoCo combines by max), condim 3 (no torsional or rolling
  friction), and the stiff SOLREF / SOLIMP contact.

  Args:
    obj: the object; shape "box", "cylinder" or "prism".
    timestep: [s] the integration step (<= SOLREF[0] / 2 = 2.5 ms).

  Returns:
    The MJCF string; the object body is named "object".
  """
  check_timestep(timestep)
  mass = _f(obj.mass)
  izz = _f(obj.inertia)
  mu = _f(obj.mu_d)
  length, width, height = (float(v) for v in np.asarray(obj.size))
  offset = np.asarray(obj.com_offset, dtype=float)
  com_height = _f(obj.com_height)
  centre = (-offset[0], -offset[1], height / 2 - com_height)
  contact = (f'friction="{mu:.9g} 0 0" condim="3" solref="{_vec(SOLREF)}" '
             f'solimp="{_vec(SOLIMP)}"')
  asset = ""
  if obj.shape == "box":
    geom = f'<geom name="object" type="box" size="{_vec((length / 2, width / 2, height / 2))}" '
    geom += f'pos="{_vec(centre)}" {contact}/>'
    ixx = mass * (width**2 + height**2) / 12
    iyy = mass * (length**2 + height**2) / 12
  elif obj.shape == "cylinder":
    radius = _f(obj.radius)
    geom = f'<geom name="object" type="cylinder" size="{_vec((radius, height / 2))}" '
    geom += f'pos="{_vec(centre)}" {contact}/>'
    ixx = iyy = mass * (3 * radius**2 + height**2) / 12
  elif obj.shape == "prism":
    # The contour is already in the body frame; extrude it from the table
    # (z = -com_height) to the top. MuJoCo re-centres a mesh internally but
    # keeps its vertices where they are in the body frame.
    contour = np.asarray(obj.contour, dtype=float)
    bottom = np.concatenate([contour, np.full((len(contour), 1), -com_height)], 1)
    top = bottom + np.array([0.0, 0.0, height])
    asset = f'<asset><mesh name="prism" vertex="{_vec(np.concatenate([bottom, top]).ravel())}"/>'
    asset += "</asset>"
    geom = f'<geom name="object" type="mesh" mesh="prism" {contact}/>'
    ixx = iyy = izz / 2 + mass * height**2 / 12
  else:
    raise ValueError(f"unknown shape {obj.shape!r}; allowed: box, cylinder, prism")
  return free_body_scene("free_object", timestep, contact, com_height, mass,
                         (ixx, iyy, izz), geom, asset)


def check_timestep(timestep: float) -> None:
  """Raises ValueError if `timestep` [s] is too large for the stiff SOLREF contact."""
  if timestep * 2 > SOLREF[0] + 1e-12:
    raise ValueError(f"timestep {timestep} s is too large for the contact time constant "
                     f"{SOLREF[0]} s (need timestep <= {SOLREF[0] / 2} s)")


def free_body_scene(model: str, timestep: float, table_contact: str, com_height: float,
                    mass: float, inertia, geoms: str, asset: str = "") -> str:
  """MJCF of a free body "object" (CoM frame, `geoms` in it) above a table plane at z = 0.

  table_contact: the contact attributes of the table geom; inertia: the
  diagonal (ixx, iyy, izz) [kg m^2] about the CoM.
  """
  return f"""<mujoco model="{model}">
  <option timestep="{timestep:.9g}" cone="elliptic" integrator="implicitfast" gravity="0 0 -9.81"/>
  {asset}
  <worldbody>
    <geom name="table" type="plane" size="0 0 1" {table_contact}/>
    <body name="object" pos="0 0 {com_height:.9g}">
      <freejoint name="object"/>
      <inertial pos="0 0 0" mass="{mass:.9g}" diaginertia="{_vec(inertia)}"/>
      {geoms}
    </body>
  </worldbody>
</mujoco>
"""


# --------------------------------------------------------------------------
# Stepping (plain MjModel / MjData; no object needed, so workers get the XML).


class FreeObjectSim:
  """One model and its data, with the object's planar pose unwrapped in time."""

  def __init__(self, xml: str):
    self.model = mujoco.MjModel.from_xml_string(xml)
    self.data = mujoco.MjData(self.model)
    self.body = self.model.body("object").id
    self.com_height = float(self.model.body_pos[self.body][2])
    self.theta = 0.0  # unwrapped yaw, kept up to date by `yaw`

  def place(self, pose: Sequence[float], settle_time: float = SETTLE_TIME) -> np.ndarray:
    """Resets to `pose` (x, y, theta) at rest on the table, settles; returns the pose."""
    m, d = self.model, self.data
    mujoco.mj_resetData(m, d)
    x, y, theta = (float(v) for v in pose)
    d.qpos[:3] = (x, y, self.com_height)
    d.qpos[3:7] = (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))
    self.theta = theta
    mujoco.mj_forward(m, d)
    self.step(settle_time)
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    return self.pose()

  def yaw(self) -> float:
    w, qx, qy, qz = self.data.qpos[3:7]
    raw = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    # Between two reads the body turns far less than pi: unwrap to the nearest.
    self.theta += (raw - self.theta + math.pi) % (2 * math.pi) - math.pi
    return self.theta

  def pose(self) -> np.ndarray:
    return np.array([self.data.qpos[0], self.data.qpos[1], self.yaw()])

  def step(self, duration: float) -> None:
    n = int(round(duration / self.model.opt.timestep))
    if n > 0:
      mujoco.mj_step(self.model, self.data, nstep=n)

  def resting(self) -> bool:
    v = self.data.qvel
    return math.hypot(v[0], v[1]) < REST_SPEED and abs(v[5]) < REST_SPIN

  def run_to_rest(self, max_time: float) -> bool:
    """Steps until the object rests; False if max_time passed first."""
    m, d = self.model, self.data
    every = max(1, int(round(REST_CHECK_INTERVAL / m.opt.timestep)))
    start, calm = d.time, 0
    while d.time - start < max_time:
      mujoco.mj_step(m, d, nstep=every)
      self.yaw()
      calm = calm + 1 if self.resting() else 0
      if calm >= REST_CHECKS:
        return True
    return False


def _relative(start: np.ndarray, end: np.ndarray) -> np.ndarray:
  """`end` in the body frame of `start` (both world poses (3,))."""
  c, s = math.cos(start[2]), math.sin(start[2])
  dx, dy = end[0] - start[0], end[1] - start[1]
  return np.array([c * dx + s * dy, -s * dx + c * dy, end[2] - start[2]])


def twist_in_sim(sim: FreeObjectSim, twist: np.ndarray, max_time: float) -> np.ndarray:
  start = sim.place((0.0, 0.0, 0.0))
  d = sim.data
  c, s = math.cos(start[2]), math.sin(start[2])
  vx, vy, omega = (float(v) for v in twist)
  d.qvel[:] = 0.0
  # Free joint: linear velocity of the body origin (the CoM) in the world,
  # angular velocity in the body frame (z is shared while the object is flat).
  d.qvel[0] = c * vx - s * vy
  d.qvel[1] = s * vx + c * vy
  d.qvel[5] = omega
  sim.run_to_rest(max_time)
  return _relative(start, sim.pose())


def simulate_twist(obj, twist: Sequence[float], timestep: float = TIMESTEP,
                   max_time: float = MAX_TIME) -> np.ndarray:
  """MuJoCo rest pose after a post-impact twist, the counterpart of `jaxpoke.slide`.

  The object is placed at rest at the pose (0, 0, 0), settles for
  SETTLE_TIME, then starts with the twist and runs until it rests (or
  max_time passes).

  Args:
    obj: the `PlanarObject`.
    twist: (3,) [m/s, m/s, rad/s] body-frame twist (vx, vy, omega) of the CoM.
    timestep: [s] MuJoCo timestep.
    max_time: [s] longest slide simulated.

  Returns:
    (3,) [m, m, rad] rest pose (dx, dy, dtheta) relative to the settled start,
    in its body frame; dtheta unwrapped.
  """
  sim = FreeObjectSim(object_mjcf(obj, timestep))
  return twist_in_sim(sim, np.asarray(twist, dtype=float), max_time)


_WORKER: dict = {}


def _worker_twist(args) -> np.ndarray:
  xml, twist, max_time = args
  # One model per worker process and scene, rebuilt from the XML string.
  if _WORKER.get("xml") != xml:
    _WORKER.update(xml=xml, sim=FreeObjectSim(xml))
  return twist_in_sim(_WORKER["sim"], twist, max_time)


def worker_pool(processes: int = 2):
  """A pool of spawned worker processes for `simulate_twists(..., pool=...)`.

  Spawned, not forked: the parent usually runs JAX, whose threads do not
  survive a fork. Spawning re-imports the main module, so a script that
  creates a pool needs the `if __name__ == "__main__":` guard. Starting a
  worker costs ~1-2 s (it imports jaxpoke, hence JAX): reuse one pool over
  many batches. Use it as a context manager.
  """
  return multiprocessing.get_context("spawn").Pool(processes)


def simulate_twists(obj, twists, timestep: float = TIMESTEP, max_time: float = MAX_TIME,
                    processes: int = 2, pool=None) -> np.ndarray:
  """`simulate_twist` over a batch, in worker processes.

  Each worker rebuilds the MjModel from the MJCF string (once per scene).
  Threads would not help: the MuJoCo bindings hold the GIL while stepping
  (measured: 2 threads no faster than 1).

  Args:
    twists: (..., 3) body-frame twists.
    processes: worker processes of a pool made for this call (see
      `worker_pool`); 1 runs in this process.
    pool: an existing `worker_pool` to use instead (processes is then ignored).

  Returns:
    (..., 3) rest poses, as `simulate_twist`.
  """
  twists = np.asarray(twists, dtype=float)
  if twists.shape[-1:] != (3,):
    raise ValueError(f"twists must have shape (..., 3), got {twists.shape}")
  flat = twists.reshape(-1, 3)
  xml = object_mjcf(obj, timestep)
  jobs = [(xml, t, max_time) for t in flat]
  if pool is not None:
    out = pool.map(_worker_twist, jobs, chunksize=1)
  elif processes <= 1 or len(jobs) <= 1:
    out = [_worker_twist(j) for j in jobs]
  else:
    with worker_pool(min(processes, len(jobs))) as own:
      out = own.map(_worker_twist, jobs, chunksize=1)
  return np.asarray(out, dtype=float).reshape(twists.shape)


# --------------------------------------------------------------------------
# Pokes as short forces.


def _apply_poke(sim: FreeObjectSim, point: np.ndarray, impulse: np.ndarray, duration: float,
                record: list | None = None) -> None:
  """Holds force impulse / duration at the body point `point`, at CoM height.

  The force's direction is fixed in the world at the start of the poke (the
  tool pushes along a fixed line); the point moves with the body, so the
  torque about the CoM is recomputed each step.
  """
  m, d = sim.model, sim.data
  theta = sim.yaw()
  c, s = math.cos(theta), math.sin(theta)
  force = np.array([c * impulse[0] - s * impulse[1], s * impulse[0] + c * impulse[1]]) / duration
  steps = max(1, int(round(duration / m.opt.timestep)))
  for _ in range(steps):
    th = sim.yaw()
    c, s = math.cos(th), math.sin(th)
    rx, ry = c * point[0] - s * point[1], s * point[0] + c * point[1]
    d.xfrc_applied[sim.body] = (force[0], force[1], 0.0, 0.0, 0.0,
                                rx * force[1] - ry * force[0])
    mujoco.mj_step(m, d)
  d.xfrc_applied[sim.body] = 0.0
  if record is not None:
    record.append(_body_twist(sim))


def _body_twist(sim: FreeObjectSim) -> np.ndarray:
  """Current (vx, vy, omega) of the CoM in the body frame."""
  v = sim.data.qvel
  th = sim.yaw()
  c, s = math.cos(th), math.sin(th)
  return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[5]])


def simulate_pokes(obj, pose0: Sequence[float], points, impulses, timestep: float = TIMESTEP,
                   impulse_duration: float = IMPULSE_DURATION, max_time: float = MAX_TIME,
                   return_twists: bool = False):
  """Executes a poke sequence in MuJoCo, the counterpart of `jaxpoke.rollout`.

  Each poke is a constant horizontal force impulse / impulse_duration at the
  poke point, at the CoM height (so it does not tip the object), held for
  impulse_duration; the object then slides to rest before the next poke. A
  zero impulse skips the poke. Friction acts during the force too, so the
  object leaves with about mu_d g impulse_duration (6 mm/s at mu 0.3, 2 ms)
  less speed than `impulse_to_twist` says.

  Args:
    obj: the `PlanarObject`.
    pose0: (3,) [m, m, rad] world start pose of the CoM.
    points: (K, 2) [m] body-frame poke points.
    impulses: (K, 2) [N s] body-frame impulses (rotated into the world by the
      object's yaw when each poke starts).
    timestep: [s] MuJoCo timestep.
    impulse_duration: [s] how long each force is held.
    max_time: [s] longest wait for rest after each poke.
    return_twists: also return the body-frame twists right after each force.

  Returns:
    (K + 1, 3) [m, m, rad] world poses: the settled start, then the rest pose
    after each poke (theta unwrapped). With return_twists, also (K, 3)
    [m/s, m/s, rad/s] twists.
  """
  points = np.asarray(points, dtype=float).reshape(-1, 2)
  impulses = np.asarray(impulses, dtype=float).reshape(-1, 2)
  if len(points) != len(impulses):
    raise ValueError(f"points {points.shape} and impulses {impulses.shape} differ in length")
  sim = FreeObjectSim(object_mjcf(obj, timestep))
  poses = [sim.place(pose0)]
  twists: list = []
  for point, impulse in zip(points, impulses):
    if np.any(impulse != 0):
      _apply_poke(sim, point, impulse, impulse_duration, twists)
      sim.run_to_rest(max_time)
    else:
      twists.append(np.zeros(3))
    poses.append(sim.pose())
  poses = np.asarray(poses)
  return (poses, np.asarray(twists).reshape(-1, 3)) if return_twists else poses


def random_twists(rng: np.random.Generator, n: int, speed=(0.2, 1.4),
                  max_spin: float = 6.0) -> np.ndarray:
  """The test twists of the physics issue: (n, 3) body-frame (vx, vy, omega).

  |v| uniform in `speed` [m/s] in a uniform direction, omega uniform in
  +-max_spin [rad/s].
  """
  magnitude = rng.uniform(speed[0], speed[1], n)
  angle = rng.uniform(-np.pi, np.pi, n)
  omega = rng.uniform(-max_spin, max_spin, n)
  return np.stack([magnitude * np.cos(angle), magnitude * np.sin(angle), omega], -1)


def execute_plan(obj, plan, compensate: bool = False, **simulate_options) -> np.ndarray:
  """A `jaxpoke.planning.Plan`'s impulses applied to the free object: (k + 1, 3) poses.

  Each poke is a force held IMPULSE_DURATION, during which table friction
  takes mu_d m g IMPULSE_DURATION of the impulse; `compensate` adds that back
  along the impulse, as a robot's impact controller would.
  """
  k = int(plan.k)
  impulses = np.asarray(plan.impulses, dtype=float)[:k]
  if compensate:
    loss = float(obj.mu_d) * float(obj.mass) * 9.81 * IMPULSE_DURATION
    norm = np.linalg.norm(impulses, axis=-1, keepdims=True)
    impulses = impulses * (1 + loss / np.maximum(norm, 1e-12))
  return simulate_pokes(obj, np.asarray(plan.poses[0], dtype=float),
                        np.asarray(plan.points, dtype=float)[:k], impulses, **simulate_options)
