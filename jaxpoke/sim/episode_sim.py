"""One episode's MuJoCo model and data, the QP tracker, the sensors and the limit counters.

`EpisodeSim.tick` is one 1 kHz step: the tracker's torques, mj_step, the limit
and contact bookkeeping, the tactile sensor and the camera. The episode
(jaxpoke.sim.episode) and the rehearsal twin (jaxpoke.sim.rehearsal) each own one.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import mujoco
import numpy as np

from jaxpoke.control import Obstacle, QPTracker, Reference, object_geometry
from jaxpoke.robot.model import DQ_MAX, Q_HOME, TAU_MAX, load_panda
from jaxpoke.sim.config import EpisodeConfig
from jaxpoke.sim.poke_motion import rotation
from jaxpoke.sim.scene import DT, episode_mjcf
from jaxpoke.sim.sensors import PoseCamera, TactileSensor, average_pose, planar_pose
from jaxpoke.sim.world import World, as_world

POKE_WINDOW_SEGMENTS = ("poke", "strike", "brake")  # tool tip and rod may touch the object here
TOOL_EXEMPT = frozenset({"tool_tip", "tool_rod"})
REST_SPEED = 2e-3  # [m/s] object speed below which it counts as resting
REST_SPIN = 1e-2  # [rad/s]
REST_HOLD = 0.05  # [s] resting this long before the camera is read
MAX_SLIDE_TIME = 4.0  # [s] give up waiting for rest after this


@dataclasses.dataclass
class Violations:
  """Ticks at which a Franka limit was exceeded in MuJoCo (must all be 0).

  position: q outside [Q_MIN, Q_MAX]; velocity: |dq| > DQ_MAX; torque:
  commanded |tau| beyond the actuator range (clip active); relaxed: QP ticks
  whose torque-rate or collision rows had to be relaxed; robot_table:
  steps with a robot-table contact; arm_object: steps with a contact between
  the object and any robot geom but the tool tip.
  """

  position: int = 0
  velocity: int = 0
  torque: int = 0
  relaxed: int = 0
  robot_table: int = 0
  arm_object: int = 0

  def total(self) -> int:
    return self.position + self.velocity + self.torque


class EpisodeSim:
  """MuJoCo model + data, the tracker, the sensors and the bookkeeping of one episode.

  world: the World (or a PlanarObject) MuJoCo simulates, with the object at
  `start` (3,); known: the object the tracker avoids (the controller's
  belief of its shape; None: the world's object).
  """

  def __init__(self, world: World, start, config: EpisodeConfig, rng: np.random.Generator,
               q0=Q_HOME, known=None):
    self.world = as_world(world)
    obj = self.world.obj
    self.obj, self.config = obj, config
    # The camera sees the object's shape and reports the pose of the point the
    # controller takes for the CoM (known's), which is off the world's CoM by
    # this body-frame vector where the two CoMs differ.
    seen = obj if known is None else known
    self.seen_offset = np.asarray(seen.com_offset, float) - np.asarray(obj.com_offset, float)
    self._sees_offset = bool(np.any(self.seen_offset))  # object_pose runs every tick
    start = np.asarray(start, float)
    self.model = mujoco.MjModel.from_xml_string(
      episode_mjcf(obj, self._com_pose(start), tool_solref=self.world.tool_solref)
    )
    self.data = mujoco.MjData(self.model)
    m = self.model
    self.object_body = m.body("object").id
    self.object_qpos = int(m.jnt_qposadr[m.joint("object_free").id])
    self.object_qvel = int(m.jnt_dofadr[m.joint("object_free").id])
    self.tool_geom = m.geom("tool_tip_col").id
    self.table_geom = m.geom("table").id
    self.object_geom = m.geom("object").id
    # The geoms the table carries the object on: the shape's, or its feet.
    self.object_table_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == self.object_body
                               and m.geom_contype[g] & m.geom_conaffinity[self.table_geom]}
    self.robot_bodies = set(range(1, self.object_body))
    self.q_min, self.q_max = m.jnt_range[:7, 0].copy(), m.jnt_range[:7, 1].copy()
    self.dq_max, self.tau_max = DQ_MAX, TAU_MAX
    # Per-tick checks on 7-vectors: np.any and set lookups cost more than the
    # physics step here (profiled with the QP tracker's benchmark).
    self._q_low, self._q_high = self.q_min - 1e-9, self.q_max + 1e-9
    self._robot_geom = np.isin(m.geom_bodyid, list(self.robot_bodies))
    self.data.qpos[:7] = q0
    mujoco.mj_forward(m, self.data)
    self.tracker = QPTracker(load_panda())
    self.tracker.reset(q0)
    self.geometry = object_geometry(obj if known is None else known)
    self.camera = PoseCamera(rng, latency=config.camera.latency, noise=config.camera.noise)
    self.tactile = TactileSensor(m, self.tool_geom, self.object_body)
    self.violations = Violations()
    self.timings: list = []
    self.theta = float(start[2])
    self.obstacle_pose = np.asarray(start, float)
    self.loop_wall = 0.0
    self.reset_contacts()
    self._wrench = np.zeros(6)
    self.frame_hook: Callable | None = None
    # (t [s], theta [rad]) of every step when a list: a twin's slide, read at
    # the camera's frame times (twin_calibration.replay).
    self.turn_log: list | None = None

  def reset_contacts(self) -> None:
    """Forgets the tool's contacts (before a poke): contact_times [s], every
    tick the tool touched the object; table_ticks: (t [s], impulse (3,) [N s])
    of the table on the object in each tick while the tool touched it and
    2.5 ticks after (table_impulse sums a window of them)."""
    self.contact_times: list = []
    self.table_ticks: list = []

  def table_impulse(self, t0: float, t1: float) -> np.ndarray:
    """(3,) [N s] world impulse of the table on the object over the contact
    window [t0, t1] [s] (impact_window's) and 2.5 ticks after it."""
    total = np.zeros(3)
    for t, impulse in self.table_ticks:
      if t0 <= t < t1 + 2.5 * DT:
        total += impulse
    return total

  # -- state -------------------------------------------------------------
  def object_pose(self) -> np.ndarray:
    """(x, y, theta) of the object's seen point (its CoM with perfect knowledge)."""
    pose = planar_pose(self.data, self.object_qpos, self.theta)
    self.theta = float(pose[2])
    if self._sees_offset:
      pose[:2] += rotation(pose[2]) @ self.seen_offset
    return pose

  def _com_pose(self, seen_pose) -> np.ndarray:
    """The world CoM's pose where the seen point is at seen_pose."""
    if not self._sees_offset:
      return seen_pose
    pose = np.array(seen_pose, float)
    pose[:2] -= rotation(pose[2]) @ self.seen_offset
    return pose

  def object_twist(self) -> np.ndarray:
    v = self.data.qvel[self.object_qvel : self.object_qvel + 6]
    return np.array([v[0], v[1], v[5]])

  def object_resting(self) -> bool:
    v = self.object_twist()
    return math.hypot(v[0], v[1]) < REST_SPEED and abs(v[2]) < REST_SPIN

  def robot_state(self):
    return self.data.qpos[:7].copy(), self.data.qvel[:7].copy()

  # -- one tick ----------------------------------------------------------
  def tick(self, reference, exempt: frozenset = frozenset()):
    d, m = self.data, self.model
    start = time.perf_counter()
    q, dq = d.qpos[:7], d.qvel[:7]
    cmd = self.tracker.command(
      q, dq, reference, Obstacle(self.geometry, self.obstacle_pose, exempt)
    )
    d.ctrl[:7] = cmd.tau
    if self.config.record_timings:
      self.timings.append(cmd.timings)
    v = self.violations
    v.torque += int(cmd.clipped)
    v.relaxed += int(bool(cmd.relaxed))
    mujoco.mj_step(m, d)
    q, dq = d.qpos[:7], d.qvel[:7]
    v.position += bool(np.count_nonzero((q < self._q_low) | (q > self._q_high)))
    v.velocity += bool(np.count_nonzero(np.abs(dq) > self.dq_max))
    table, arm, tool = False, False, False
    geoms = d.contact.geom
    robot_contacts = d.ncon and np.count_nonzero(self._robot_geom[geoms])
    for g1, g2 in geoms.tolist() if robot_contacts else ():
      b1, b2 = m.geom_bodyid[g1], m.geom_bodyid[g2]
      robot1, robot2 = b1 in self.robot_bodies, b2 in self.robot_bodies
      if not (robot1 or robot2):
        continue
      other_geom = g2 if robot1 else g1
      robot_geom = g1 if robot1 else g2
      if other_geom == self.table_geom:
        table = True
      elif m.geom_bodyid[other_geom] == self.object_body:
        if robot_geom == self.tool_geom:
          tool = True
        else:
          arm = True
    v.robot_table += int(table)
    v.arm_object += int(arm)
    if tool:
      self.contact_times.append(d.time)
    if self.contact_times and d.time - self.contact_times[-1] < 2.5 * DT:
      self.table_ticks.append((d.time, self._table_force() * m.opt.timestep))
    self.tactile.step(d, m.opt.timestep)
    true_pose = self.object_pose()
    if self.turn_log is not None:
      self.turn_log.append((d.time, float(true_pose[2])))
    n_frames = len(self.camera.frames)
    self.camera.step(d.time, true_pose)
    latest = self.camera.latest(d.time)
    if latest is not None:
      self.obstacle_pose = latest.pose
    self.loop_wall += time.perf_counter() - start
    if self.frame_hook is not None and len(self.camera.frames) > n_frames:
      self.frame_hook(self)

  def _table_force(self) -> np.ndarray:
    """(3,) [N] world force of the table on the object now."""
    d, m = self.data, self.model
    total = np.zeros(3)
    for i in range(d.ncon):
      con = d.contact[i]
      if self.table_geom not in (con.geom1, con.geom2) or not (
          {con.geom1, con.geom2} & self.object_table_geoms):
        continue
      mujoco.mj_contactForce(m, d, i, self._wrench)
      force = con.frame.reshape(3, 3).T @ self._wrench[:3]
      total += force if con.geom2 != self.table_geom else -force
    return total

  def coast(self, max_wait: float = MAX_SLIDE_TIME) -> None:
    """Steps the object until it rests (REST_HOLD) with the arm held still
    where it is, without the tracker: for a twin once its tool has left the
    object, whose slide the arm no longer touches (no sensors, no checks)."""
    d, m = self.data, self.model
    q = d.qpos[:7].copy()
    dt = m.opt.timestep
    calm, t0 = 0.0, d.time
    while calm < REST_HOLD and d.time - t0 < max_wait:
      d.qpos[:7], d.qvel[:7] = q, 0.0
      mujoco.mj_step(m, d)
      pose = self.object_pose()  # follows theta through the turn
      if self.turn_log is not None:
        self.turn_log.append((d.time, float(pose[2])))
      calm = calm + dt if self.object_resting() else 0.0
    d.qpos[:7], d.qvel[:7] = q, 0.0
    mujoco.mj_forward(m, d)

  def hold(self, q, duration: float):
    ref = Reference(np.asarray(q, float), np.zeros(7), np.zeros(7))
    for _ in range(int(round(duration / self.model.opt.timestep))):
      self.tick(ref)

  def observe(self, q_hold, max_wait: float = MAX_SLIDE_TIME, frames: int | None = None):
    """Holds the robot at q_hold until the object rests, then averages camera frames
    (`frames`, default CameraConfig.rest_frames).

    Returns (observed pose (3,), time the object came to rest [s])."""
    ref = Reference(np.asarray(q_hold, float), np.zeros(7), np.zeros(7))
    dt = self.model.opt.timestep
    calm, t0 = 0.0, self.data.time
    while calm < REST_HOLD and self.data.time - t0 < max_wait:
      self.tick(ref)
      calm = calm + dt if self.object_resting() else 0.0
    t_rest = self.data.time
    count = int(frames or self.config.camera.rest_frames)
    while True:
      delivered = self.camera.delivered(self.data.time, since=t_rest)
      if len(delivered) >= count:
        return average_pose(delivered[:count]), t_rest
      self.tick(ref)
