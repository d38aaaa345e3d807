"""The run-up into the impact: a decelerating poke state and the strike before it.

`decelerating_acceleration` gives the poke state a joint acceleration that
slows the tool along the poke direction; `poke_segments` plans the launch
point to the poke state, ending in a constant-acceleration "strike".
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from jaxpoke.robot import dynamics
from jaxpoke.robot.ik import horizontal_direction
from jaxpoke.robot.trajectory import (JointLimits, JointState, check_joint_range, plan_segment,
                                      strike_segment)

# [m] the "strike" before the impact covers about this much at the poke
# state's joint acceleration (plan_poke_motion), in STRIKE_DURATION [s]:
# observed poses are 1-2 mm off, and contacts came up to 6 ms early.
STRIKE_DISTANCE = 0.025
STRIKE_DURATION = (0.01, 0.08)


def decelerating_acceleration(
  q, dq, direction, deceleration: float, limits: JointLimits, panda=None, fraction: float = 0.8
) -> tuple[np.ndarray, float]:
  """Joint acceleration (7,) [rad/s^2] that decelerates the tool tip along u at impact.

  Solves J ddq = -a u - J_dot dq (tool-tip linear acceleration, world frame;
  the drift J_dot dq from pinocchio; the tool's angular acceleration is left
  free) with the least ddq in units of limits.ddq_max (weighted minimum norm),
  for a [m/s^2] the largest in [0, deceleration] whose ddq stays within
  `fraction` x limits.ddq_max (ddq is affine in a: a closed form per joint).
  Returns (ddq, a used); (zeros, 0) when even a = 0 does not fit (the poke
  then arrives at constant velocity, as without this option).
  Why: with jerk-limited braking from ddq = 0 the tool decelerates slower
  than the object (mu g) right after impact, catches it up and pushes it.
  """
  panda = dynamics._panda(panda)
  model, data = panda.pin_model, panda.pin_data
  q = np.asarray(q, float)
  dq = np.asarray(dq, float)
  u = horizontal_direction(direction)
  pin.forwardKinematics(model, data, q, dq, np.zeros(7))
  pin.updateFramePlacements(model, data)
  drift = np.array(
    pin.getFrameClassicalAcceleration(model, data, panda.tool_frame, pin.LOCAL_WORLD_ALIGNED).linear
  )
  jac = dynamics.translational_jacobian(q, panda)
  bound = fraction * np.asarray(limits.ddq_max, float)
  weight = bound**2
  gain = (weight[:, None] * jac.T) @ np.linalg.inv((jac * weight) @ jac.T)
  slope, offset = -gain @ u, -gain @ drift  # ddq(a) = a slope + offset
  if np.any(np.abs(offset) > bound):
    return np.zeros(7), 0.0
  with np.errstate(divide="ignore"):
    room = np.where(slope > 0, (bound - offset) / slope, (-bound - offset) / slope)
  a = max(0.0, min(float(deceleration), float(np.min(room[slope != 0], initial=np.inf))))
  # A joint that decelerates into the poke state was faster just before it:
  # |dq| + ddq^2 / (2 jerk) must stay within the velocity limit (else Ruckig
  # has no approach); shrink a until it does.
  for _ in range(20):
    ddq = a * slope + offset
    braking = np.sign(ddq) == -np.sign(dq)
    peak = np.abs(dq) + np.where(braking, ddq**2 / (2 * limits.dddq_max), 0.0)
    if np.all(peak <= 0.98 * limits.dq_max) or a == 0.0:
      break
    a = 0.0 if a < 0.05 else 0.7 * a
  ddq = a * slope + offset
  if np.any(np.abs(dq) + ddq**2 / (2 * limits.dddq_max) > 0.98 * limits.dq_max):
    return np.zeros(7), 0.0
  return ddq, a


def poke_segments(state, poke: JointState, speed: float, limits, strike_distance: float):
  """launch state -> poke state: [Ruckig "poke" segment, "strike" segment], or
  the Ruckig segment alone where no strike fits; decelerating at the poke
  state where that fits, else at constant velocity."""
  options = [poke] + ([JointState(poke.q, poke.dq)] if np.any(poke.ddq) else [])
  error = None
  for target in options:
    if strike_distance > 0:
      duration = float(np.clip(strike_distance / max(speed, 1e-6), *STRIKE_DURATION))
      try:
        strike = strike_segment(target, duration, limits)
        into = plan_segment(state, strike.start, limits, label="poke")
        # Into a moving strike start Ruckig can overshoot a joint's range
        # (joint 4 near its end): then strike without it.
        extrema = into.ruckig_trajectory.position_extrema  # no sampling needed
        check_joint_range(np.array([[x.min for x in extrema], [x.max for x in extrema]]),
                          limits, "poke")
        return [into, strike]
      except ValueError as e:
        error = e
    try:
      return [plan_segment(state, target, limits, label="poke")]
    except ValueError as e:
      error = e
  raise error
