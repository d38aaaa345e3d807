"""Executing a poke's motion at 1 kHz and measuring its impact from the tactile trace.

`execute_motion` tracks the motion tick by tick and stops it where the tool
falls behind its reference; `measure_impact` reads the impact window, the
tactile impulse, the tool's speed before contact and the object's momentum
change; `restitution_sample` turns them into one e_r observation (eq. 33).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from jaxpoke.control import Reference
from jaxpoke.robot.dynamics import tool_pose, translational_jacobian
from jaxpoke.sim.episode_sim import POKE_WINDOW_SEGMENTS, TOOL_EXEMPT, EpisodeSim
from jaxpoke.sim.estimates import (IMPACT_WINDOW, MIN_TOOL_SPEED, impact_window,
                                   restitution_eq33, restitution_rigid)
from jaxpoke.sim.poke_motion import rotation
from jaxpoke.sim.scene import DT

# [m] a poke whose tool is this far behind its reference when the poke
# segment begins is aborted (the QP's collision avoidance held it back above
# the object, and it would then strike the object from above and pin it);
# the robot holds ABORT_HOLD [s] and the loop replans. So is one whose tool
# falls this far behind later, before the planned impact: it would catch up
# at several times the planned speed (a 40 mm lag in a poke segment struck
# at 0.46 m/s instead of 0.13 and slid the object 56 mm instead of 3).
TRACKING_ABORT = 0.01
# [rad] outside the poke window a motion is stopped the same way when a joint
# is this far from its reference (the tracker stays within ~0.01 rad; a
# held-back arm that catches up later does so at its velocity limits).
TRANSIT_ABORT = 0.1
ABORT_HOLD = 0.3
IMPACT_BUFFER = 60  # ticks around the planned impact whose states are kept


class Execution(NamedTuple):
  """A tracked motion: t_start [s] its first tick; impact_error [m] |tool tip -
  planned| at the planned impact time (NaN if not reached); states: tick ->
  (q (7,), dq (7,), object velocity (2,) [m/s], time [s]) around the impact;
  abort: why the motion was stopped ("" if it ran to its end); commands: tick
  -> the tracker's last commanded (ddq (7,), tau (7,)) before it, for the
  ticks of `states` (a replay that starts there starts the tracker there)."""

  t_start: float
  impact_error: float
  states: dict
  abort: str
  commands: dict = {}


class ImpactMeasurement(NamedTuple):
  """What the tool's contact sensor and the robot's joints say of one poke (world frame).

  contact: the tool touched the object; impulse (2,) [N s] tactile, over the
  impact window; momentum_change (2,) [N s] and table_impulse (2,) [N s]:
  MuJoCo's m dv and the table's friction over that window (truth, for
  evaluation only); tool_speed [m/s] along the tool's direction just before
  contact (NaN without); t_impact [s] first contact (the planned time without);
  duration [s] of the window (NaN without); segment: the motion segment of
  the first contact; notes: what was cut from the window."""

  contact: bool
  impulse: np.ndarray
  momentum_change: np.ndarray
  table_impulse: np.ndarray
  tool_speed: float
  t_impact: float
  duration: float
  segment: str
  notes: tuple


def execute_motion(sim: EpisodeSim, motion) -> Execution:
  """Tracks `motion` from sim's state, the tool tip and rod exempt from
  collision avoidance in the poke window; stops where the tool lags."""
  traj = motion.trajectory
  labels = [s.label for s in motion.segments]
  exempt_mask = np.array([labels[k] in POKE_WINDOW_SEGMENTS for k in traj.segment])
  t_start = sim.data.time
  sim.reset_contacts()
  k_impact = int(round(motion.impact_time / DT))
  impact_error = math.nan
  states, commands = {}, {}
  abort = ""
  for k in range(len(traj.t)):
    ref = Reference(traj.q[k], traj.dq[k], traj.ddq[k])
    if exempt_mask[k] and k < k_impact and not sim.contact_times:
      # In the poke, before the impact: a tool far behind its reference
      # (collision avoidance held it back, or the tracker lost it) would
      # catch up at any speed; stop and plan again instead.
      tip = tool_pose(traj.q[k]).position
      lag = float(np.linalg.norm(sim.data.site("tool_tip").xpos - tip))
      if lag > TRACKING_ABORT:
        when = "when the poke began" if k == 0 or not exempt_mask[k - 1] else "before the impact"
        abort = f"the tool was {lag * 1e3:.0f} mm behind its reference {when}"
        break
    elif not exempt_mask[k]:
      joint_lag = float(np.max(np.abs(sim.data.qpos[:7] - traj.q[k])))
      if joint_lag > TRANSIT_ABORT:
        abort = (
          f"a joint was {joint_lag:.2f} rad from its reference in the "
          f"{labels[traj.segment[k]]} segment"
        )
        break
    if abs(k - k_impact) < IMPACT_BUFFER or sim.contact_times:
      q, dq = sim.robot_state()
      states[k] = (
        q,
        dq,
        sim.data.qvel[sim.object_qvel : sim.object_qvel + 2].copy(),
        sim.data.time,
      )
      commands[k] = (sim.tracker.prev_ddq.copy(), np.array(sim.tracker.prev_tau, float))
    sim.tick(ref, TOOL_EXEMPT if exempt_mask[k] else frozenset())
    if k + 1 == k_impact:  # state after this tick is at the planned impact time
      impact_error = float(
        np.linalg.norm(sim.data.site("tool_tip").xpos - motion.waypoints["poke"])
      )
  return Execution(t_start, impact_error, states, abort, commands)


def measure_impact(sim: EpisodeSim, motion, execution: Execution, tool_direction, mass: float,
                   n: int) -> ImpactMeasurement:
  """The impact of poke n (its number, for the notes) from sim's contact ticks
  and tactile trace after `execution`; tool_direction (2,) world, unit."""
  traj = motion.trajectory
  labels = [s.label for s in motion.segments]
  t_start, states = execution.t_start, execution.states
  t_impact = t_start + motion.impact_time
  if not sim.contact_times:
    zero = np.zeros(2)
    return ImpactMeasurement(False, zero, zero, zero, math.nan, t_impact, math.nan, "", ())
  notes = []
  t0, t1, held, later = impact_window(sim.contact_times)
  if held > IMPACT_WINDOW:
    notes.append(
      f"poke {n}: the tool stayed against the object for {held:.2f} s (a push); "
      f"the tactile impulse is its first {IMPACT_WINDOW * 1e3:.0f} ms"
    )
  if later:
    notes.append(
      f"poke {n}: the tool touched the object again {later[0][0] - t0 - held:.2f} s after "
      f"the first touch ended ({len(later)} more touch(es)); the tactile impulse is the "
      "first touch's alone"
    )
  duration = t1 - t0 + DT
  k0 = min(max(int(round((t0 - t_start) / DT)) - 1, 0), len(traj.t) - 1)
  segment = labels[traj.segment[k0]]
  impulse = sim.tactile.impulse(t0 - 2 * DT, t1 + DT)[:2]
  ticks = sorted(states)
  before = [k for k in ticks if states[k][3] < t0 - 0.5 * DT]
  after = [k for k in ticks if states[k][3] > t1 + 0.5 * DT]
  tool_speed = math.nan
  if before:
    qb, dqb, vb, _ = states[before[-1]]
    tool_v = translational_jacobian(qb) @ dqb
    tool_speed = float(tool_v[:2] @ tool_direction)
  else:
    vb = np.zeros(2)
  va = states[after[0]][2] if after else sim.data.qvel[sim.object_qvel : sim.object_qvel + 2]
  momentum = mass * (np.asarray(va) - np.asarray(vb))
  table = sim.table_impulse(t0, t1)[:2]
  return ImpactMeasurement(True, impulse, momentum, table, tool_speed, t0, duration, segment,
                           tuple(notes))


def restitution_sample(obj, impact_model: str, impact: ImpactMeasurement, point, normal,
                       directional_mass: float, pose, impulse_direction,
                       tool_direction) -> float | None:
  """One e_r observation from a poke that touched, or None where the tool's
  measured speed is too low (below MIN_TOOL_SPEED) to divide by.

  point, normal (2,): the executed poke's body-frame point and outward normal;
  pose (3,): the pose it was planned at; impulse_direction, tool_direction
  (2,): world unit vectors of the commanded impulse and the tool's motion."""
  speed = impact.tool_speed
  if not (speed and speed > MIN_TOOL_SPEED):
    return None
  rot = rotation(float(pose[2]))
  if impact_model == "rigid":
    return restitution_rigid(
      obj, point, rot.T @ impact.impulse, normal, directional_mass,
      speed * tool_direction @ (-rot @ normal),
    )
  object_speed = float(impact.impulse @ impulse_direction) / float(obj.mass)
  return restitution_eq33(object_speed, speed, float(obj.mass), directional_mass)
