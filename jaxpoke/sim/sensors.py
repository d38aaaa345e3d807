"""Simulated sensors of the poking episode: a Kinect-like pose tracker and a tactile tool.

- `PoseCamera`: the object's planar pose at 30 Hz with Gaussian noise
  (2 mm, 0.01 rad, Kinect Azure-like) and a latency (50 ms): a frame taken at
  t is delivered at t + latency. `observe_rest` averages the frames of a
  resting object.
- `TactileSensor`: the contact force between the tool tip and the object
  (mujoco.mj_contactForce, world frame) summed over contacts at every physics
  step and reported at 100 Hz as the mean over each 10 ms period (a boxcar
  decimation filter, as an oversampling ADC gives), so that the 100 Hz trace
  integrates to the impulse exactly. `impulse(t0, t1)` integrates the
  reported samples over a window (paper Fig. 11).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

CAMERA_RATE = 30.0  # [Hz]
CAMERA_LATENCY = 0.05  # [s]
CAMERA_NOISE = (0.002, 0.01)  # [m], [rad] standard deviation per frame
TACTILE_RATE = 100.0  # [Hz]


def planar_pose(data: mujoco.MjData, qpos_adr: int, previous_theta: float | None = None):
  """(x, y, theta) of a free joint at qpos[adr:adr+7]; theta unwrapped near previous_theta."""
  x, y = data.qpos[qpos_adr], data.qpos[qpos_adr + 1]
  w, qx, qy, qz = data.qpos[qpos_adr + 3 : qpos_adr + 7]
  theta = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
  if previous_theta is not None:
    theta = previous_theta + (theta - previous_theta + math.pi) % (2 * math.pi) - math.pi
  return np.array([x, y, theta])


class Frame(NamedTuple):
  """t_taken [s]; t_delivered [s]; pose (3,) [m, m, rad] noisy."""

  t_taken: float
  t_delivered: float
  pose: np.ndarray


class PoseCamera:
  """30 Hz noisy, delayed pose track. Call `step(t, true_pose)` every physics step."""

  def __init__(
    self,
    rng: np.random.Generator,
    rate: float = CAMERA_RATE,
    latency: float = CAMERA_LATENCY,
    noise=CAMERA_NOISE,
  ):
    self.rng, self.period, self.latency = rng, 1.0 / rate, latency
    self.noise = np.array([noise[0], noise[0], noise[1]], float)
    self.frames: list[Frame] = []
    self._next = 0.0

  def step(self, t: float, true_pose: np.ndarray) -> None:
    if t + 1e-9 >= self._next:
      pose = np.asarray(true_pose, float) + self.rng.normal(0.0, 1.0, 3) * self.noise
      self.frames.append(Frame(t, t + self.latency, pose))
      self._next += self.period

  def latest(self, t: float) -> Frame | None:
    """The newest frame delivered by time t (None before the first)."""
    for f in reversed(self.frames):
      if f.t_delivered <= t + 1e-9:
        return f
    return None

  def delivered(self, t: float, since: float = -np.inf) -> list[Frame]:
    """Frames delivered by time t that were taken at or after `since`."""
    return [f for f in self.frames if f.t_delivered <= t + 1e-9 and f.t_taken >= since - 1e-9]

  def track(self, t0: float, t1: float) -> np.ndarray:
    """(T, 4) [s, m, m, rad] delivered frames taken in [t0, t1] (the pose track)."""
    rows = [(f.t_taken, *f.pose) for f in self.frames if t0 - 1e-9 <= f.t_taken <= t1 + 1e-9]
    return np.array(rows, float).reshape(-1, 4)


def average_pose(frames: list[Frame]) -> np.ndarray:
  """Mean pose (3,) of frames, the angle averaged on the circle about the first."""
  poses = np.array([f.pose for f in frames])
  ref = poses[0, 2]
  dtheta = (poses[:, 2] - ref + np.pi) % (2 * np.pi) - np.pi
  return np.array([poses[:, 0].mean(), poses[:, 1].mean(), ref + dtheta.mean()])


class TactileSensor:
  """Tool-tip/object contact force, 100 Hz boxcar samples. Call `step(t)` after each mj_step."""

  def __init__(
    self, model: mujoco.MjModel, tool_geom: int, object_body: int, rate: float = TACTILE_RATE
  ):
    self.model, self.tool_geom, self.object_body = model, tool_geom, object_body
    self.period = 1.0 / rate
    self.samples: list[tuple[float, float, float, float]] = []  # (t, fx, fy, fz) world
    self._buf = np.zeros(6)
    self.reset()

  def reset(self) -> None:
    """Forgets every sample (a scene reset to time 0)."""
    self.samples = []
    self._acc = np.zeros(3)
    self._acc_time = 0.0
    self._window_end = self.period

  def contact_force(self, data: mujoco.MjData) -> np.ndarray:
    """(3,) [N] world force the tool applies to the object now."""
    total = np.zeros(3)
    for i in range(data.ncon):
      con = data.contact[i]
      g1, g2 = con.geom1, con.geom2
      if self.tool_geom not in (g1, g2):
        continue
      other = g2 if g1 == self.tool_geom else g1
      if self.model.geom_bodyid[other] != self.object_body:
        continue
      mujoco.mj_contactForce(self.model, data, i, self._buf)
      # Contact frame rows: normal, tangents; force on geom2 from geom1 is +frame force.
      frame = con.frame.reshape(3, 3)
      force = frame.T @ self._buf[:3]
      total += force if g1 == self.tool_geom else -force
    return total

  def step(self, data: mujoco.MjData, dt: float) -> None:
    self._acc += self.contact_force(data) * dt
    self._acc_time += dt
    if data.time + 1e-9 >= self._window_end:
      mean = self._acc / max(self._acc_time, 1e-12)
      self.samples.append((self._window_end, *mean))
      self._acc[:] = 0.0
      self._acc_time = 0.0
      self._window_end += self.period

  def trace(self, t0: float, t1: float) -> np.ndarray:
    """(T, 4) [s, N, N, N] samples stamped in (t0, t1 + period]."""
    rows = [s for s in self.samples if t0 < s[0] <= t1 + self.period + 1e-9]
    return np.array(rows, float).reshape(-1, 4)

  def impulse(self, t0: float, t1: float) -> np.ndarray:
    """(3,) [N s] world impulse from the samples covering (t0, t1]."""
    tr = self.trace(t0, t1)
    return tr[:, 1:].sum(axis=0) * self.period if len(tr) else np.zeros(3)
