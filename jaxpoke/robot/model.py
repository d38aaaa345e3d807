"""The Panda poking model: MJCF paths, Franka limits, loaded pinocchio/MuJoCo models.

`models/panda.xml` is the single source of the robot. It is loaded once into
pinocchio (dynamics, kinematics) and, on request, into MuJoCo (simulation, tests).
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import numpy as np
import pinocchio as pin

MODELS_DIR = pathlib.Path(__file__).resolve().parents[2] / "models"
PANDA_XML = MODELS_DIR / "panda.xml"
SCENE_XML = MODELS_DIR / "scene.xml"

NUM_JOINTS = 7
TOOL_TIP_SITE = "tool_tip"
# Tip sphere radius of the poking tool [m] (panda.xml, geom tool_tip_col).
TOOL_TIP_RADIUS = 0.015

# Franka's published control parameters (physics.md sec. 5), per joint 1..7.
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])  # [rad]
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])  # [rad]
DQ_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # [rad/s]
DDQ_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])  # [rad/s^2]
DDDQ_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])  # [rad/s^3]
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # [N m]
DTAU_MAX = np.full(7, 1000.0)  # [N m/s]
# Cartesian limits of the flange (Franka docs).
CARTESIAN_SPEED_MAX = 1.7  # [m/s]
CARTESIAN_ACCEL_MAX = 13.0  # [m/s^2]

# Planned motions use this fraction of every limit above, so that a tracking
# controller has headroom (Franka aborts on a limit violation).
LIMIT_SAFETY = 0.9

# "ready" pose, tool pointing down (panda.xml keyframe "home") [rad].
Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])

# Tolerance when testing q against the joint range [rad] (float round-off).
_RANGE_TOL = 1e-9
_Q_LOW, _Q_HIGH = Q_MIN - _RANGE_TOL, Q_MAX + _RANGE_TOL


@dataclasses.dataclass(frozen=True)
class PandaModel:
  """Pinocchio model of panda.xml plus the frame ids used by jaxpoke.

  pin_model: pinocchio.Model (nq = nv = 7).
  pin_data: a pinocchio.Data scratch buffer (not thread safe; one per thread).
  tool_frame: frame id of the `tool_tip` site.
  q_min, q_max: (7,) [rad] joint range; dq_max: (7,) [rad/s]; tau_max: (7,) [N m].
  """

  pin_model: object
  pin_data: object
  tool_frame: int
  q_min: np.ndarray = dataclasses.field(default_factory=lambda: Q_MIN.copy())
  q_max: np.ndarray = dataclasses.field(default_factory=lambda: Q_MAX.copy())
  dq_max: np.ndarray = dataclasses.field(default_factory=lambda: DQ_MAX.copy())
  tau_max: np.ndarray = dataclasses.field(default_factory=lambda: TAU_MAX.copy())


def load_panda(xml_path: str | pathlib.Path = PANDA_XML) -> PandaModel:
  """Loads panda.xml into pinocchio (a new model each call)."""
  pin_model = pin.buildModelFromMJCF(str(xml_path))
  if pin_model.nq != NUM_JOINTS:
    raise ValueError(f"{xml_path}: expected {NUM_JOINTS} joints, got nq={pin_model.nq}")
  if not pin_model.existFrame(TOOL_TIP_SITE):
    raise ValueError(f"{xml_path}: no site named {TOOL_TIP_SITE!r}")
  return PandaModel(pin_model, pin_model.createData(), pin_model.getFrameId(TOOL_TIP_SITE))


@functools.lru_cache(maxsize=1)
def default_panda() -> PandaModel:
  """The cached PandaModel of models/panda.xml."""
  return load_panda()


def load_mujoco(xml_path: str | pathlib.Path = SCENE_XML):
  """Returns (mujoco.MjModel, mujoco.MjData) of an MJCF file (default: the scene)."""
  # MuJoCo loads only where a caller simulates; the robot model itself needs Pinocchio.
  import mujoco

  m = mujoco.MjModel.from_xml_path(str(xml_path))
  return m, mujoco.MjData(m)


def validate_q(q, *, check_range: bool = True) -> np.ndarray:
  """Checks a joint configuration and returns it as a float (7,) array.

  Raises ValueError naming the problem: wrong shape, non-finite entries, or
  (when check_range) a joint outside [Q_MIN, Q_MAX].
  """
  q = np.asarray(q, dtype=float)
  if q.shape == (NUM_JOINTS,):  # fast path for the common valid case (NaN fails both tests)
    if check_range:
      if ((q >= _Q_LOW) & (q <= _Q_HIGH)).all():
        return q
    elif np.isfinite(q).all():
      return q
  if q.shape != (NUM_JOINTS,):
    raise ValueError(f"q must have shape ({NUM_JOINTS},) [rad], got {q.shape}")
  if not np.all(np.isfinite(q)):
    raise ValueError(f"q must be finite, got {q}")
  if check_range:
    bad = np.flatnonzero((q < Q_MIN - _RANGE_TOL) | (q > Q_MAX + _RANGE_TOL))
    if bad.size:
      j = bad[0]
      raise ValueError(
        f"q[{j}] = {q[j]:.4f} rad is outside joint {j + 1}'s range "
        f"[{Q_MIN[j]:.4f}, {Q_MAX[j]:.4f}] rad"
      )
  return q


def validate_vector(v, size: int, name: str, unit: str) -> np.ndarray:
  """Checks that v is a finite float array of shape (size,); returns it."""
  v = np.asarray(v, dtype=float)
  if v.shape == (size,) and np.isfinite(v).all():
    return v
  if v.shape != (size,):
    raise ValueError(f"{name} must have shape ({size},) {unit}, got {v.shape}")
  if not np.all(np.isfinite(v)):
    raise ValueError(f"{name} must be finite, got {v}")
  return v
