"""What the camera tells the episode: the pose error, pooled looks, the tolerance's edge."""

from __future__ import annotations

import math

import numpy as np

from jaxpoke.sim.config import check_frames

# A pose observed inside the tolerance by less than this many standard errors
# of the camera's average gets a second look (CameraConfig.confirm_frames).
CONFIRM_SIGMAS = 2.0


def pose_error(pose, goal, symmetry: int = 1) -> np.ndarray:
  """(translation [m], rotation [rad]) of a pose from the goal (rotation modulo 2 pi / symmetry)."""
  period = 2 * math.pi / symmetry
  d = (float(goal[2]) - float(pose[2]) + period / 2) % period - period / 2
  return np.array([math.hypot(pose[0] - goal[0], pose[1] - goal[1]), abs(d)])


def near_tolerance_edge(err, tolerance, camera_noise, frames: int,
                        sigmas: float = CONFIRM_SIGMAS) -> bool:
  """Whether a pose error (translation [m], rotation [rad]) observed as the
  average of `frames` camera frames (noise per frame (m, rad)) is within
  `sigmas` standard errors of the tolerance's edge, or beyond it.
  Raises ValueError for NaN or negative errors, tolerances or noise, frames < 1."""
  check_frames(frames, "frames")
  err = _non_negative_pair(err, "err")
  tolerance = _non_negative_pair(tolerance, "tolerance")
  sigma = _non_negative_pair(camera_noise, "camera_noise") / math.sqrt(frames)
  if not (math.isfinite(sigmas) and sigmas >= 0):
    raise ValueError(f"sigmas must be a finite number >= 0, got {sigmas!r}")
  return bool(np.any(err > tolerance - sigmas * sigma))


def _non_negative_pair(value, name: str) -> np.ndarray:
  pair = np.asarray(value, float)
  if pair.shape != (2,) or not np.all(np.isfinite(pair)) or np.any(pair < 0):
    raise ValueError(f"{name} must be two finite numbers >= 0 ([m], [rad]), got {value!r}")
  return pair


def pooled_pose(first, first_frames: int, second, second_frames: int) -> np.ndarray:
  """The average of two camera averages of a resting pose, weighted by their
  frames (the angle on the circle about the first).
  Raises ValueError for poses that are not finite (3,) or frames < 1."""
  check_frames(first_frames, "first_frames")
  check_frames(second_frames, "second_frames")
  first, second = np.asarray(first, float), np.asarray(second, float)
  for name, pose in (("first", first), ("second", second)):
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
      raise ValueError(f"{name} must be a finite (3,) pose [m, m, rad], got {pose!r}")
  turn = (second[2] - first[2] + math.pi) % (2 * math.pi) - math.pi
  weight = second_frames / (first_frames + second_frames)
  return first + weight * np.array([*(second[:2] - first[:2]), turn])

