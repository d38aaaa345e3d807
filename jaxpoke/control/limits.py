"""Limits the QP tracker enforces, and trajectory limits it can track.

`TrackerLimits` holds Franka's published limits (jaxpoke.robot.model) in the
form the QP needs. `tracking_planning_limits` gives Ruckig limits that a
torque-rate-limited tracker can follow: Franka allows 1000 N m/s of torque
rate, and tau_dot ~ M q_dddot, so a Ruckig reference at 0.9 x Franka's jerk
(6750 rad/s^3 on joint 1, M_11 ~ 1 kg m^2) would ask for ~7000 N m/s and the
tracker would lag it by ~10 ms each jerk phase.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxpoke.robot.model import (
  DDDQ_MAX,
  DDQ_MAX,
  DQ_MAX,
  DTAU_MAX,
  LIMIT_SAFETY,
  Q_MAX,
  Q_MIN,
  TAU_MAX,
)
from jaxpoke.robot.trajectory import CONTROL_PERIOD, JointLimits

# Jerk [rad/s^3] of references planned for the tracker: with M's largest row
# sum ~ 1.5 kg m^2 this keeps M q_dddot under ~600 N m/s, 60% of Franka's rate.
TRACKING_JERK = 250.0


class TrackerLimits(NamedTuple):
  """Per-joint bounds (7,) and the control period.

  q_min, q_max [rad]; dq_max [rad/s]; ddq_max [rad/s^2]; dddq_max [rad/s^3];
  tau_max [N m]; dtau_max [N m/s]; dt [s] control period.
  """

  q_min: np.ndarray
  q_max: np.ndarray
  dq_max: np.ndarray
  ddq_max: np.ndarray
  dddq_max: np.ndarray
  tau_max: np.ndarray
  dtau_max: np.ndarray
  dt: float = CONTROL_PERIOD


def franka_limits(dt: float = CONTROL_PERIOD) -> TrackerLimits:
  """Franka's limits (physics notes sec. 5), unscaled: what Franka checks."""
  return TrackerLimits(
    Q_MIN.copy(),
    Q_MAX.copy(),
    DQ_MAX.copy(),
    DDQ_MAX.copy(),
    DDDQ_MAX.copy(),
    TAU_MAX.copy(),
    DTAU_MAX.copy(),
    float(dt),
  )


def tracking_planning_limits(
  safety: float = LIMIT_SAFETY, jerk: float = TRACKING_JERK
) -> JointLimits:
  """Ruckig limits for references the QP tracker follows (see module docstring).

  Velocity and acceleration at `safety` x Franka's, jerk min(safety x Franka's, jerk).
  """
  return JointLimits(
    Q_MIN.copy(),
    Q_MAX.copy(),
    safety * DQ_MAX,
    safety * DDQ_MAX,
    np.minimum(safety * DDDQ_MAX, jerk),
  )
