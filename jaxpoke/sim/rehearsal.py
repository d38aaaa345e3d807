"""Rehearsing a poke in a copy of the episode's scene before executing it.

The planner's friction and impact models predict a poke's rest pose; the arm
delivers the impulse through a 30 ms soft contact while the QP tracker brakes
it, and on Box 1 the same poke repeated with fresh camera noise travelled
0.853 of its prediction with 1.7% scatter, while different pokes scattered
by 15%. The miss is a property of the poke, so a simulator of the arm and the
object can measure it before the arm moves: `rehearse` plays the run-up,
impact and brake of a planned motion in a `EpisodeSim` of the same scene with
the object at its observed pose, and `rehearsed_scale` turns the travel it
measured into the impulse scale that hits the planned travel (the slide grows
as the impulse squared).

In MuJoCo the twin is the world's own model, so this is the best case of
model-predictive aiming: a real arm's twin would differ from it.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

# The scale applied per rehearsal is kept within these bounds: a poke that
# travels less than a quarter or more than four times its plan in the twin
# has met something the plan does not know, and scaling will not fix it.
SCALE_BOUNDS = (0.5, 2.0)


def twin_of(sim):
  """A fresh EpisodeSim of sim's scene for rehearsals: noiseless camera, no timings."""
  import dataclasses

  from jaxpoke.sim.episode import EpisodeSim

  config = dataclasses.replace(sim.config, camera_noise=(0.0, 0.0), record_timings=False)
  return EpisodeSim(sim.obj, sim.obstacle_pose, config, np.random.default_rng(0))


def _reset(twin, q, pose) -> None:
  """Robot at rest at q, object at rest at the planar pose (x, y, theta)."""
  m, d = twin.model, twin.data
  mujoco.mj_resetData(m, d)
  d.qpos[:7] = q
  a = twin.object_qpos
  d.qpos[a] = pose[0]
  d.qpos[a + 1] = pose[1]
  half = 0.5 * float(pose[2])
  d.qpos[a + 3 : a + 7] = (math.cos(half), 0.0, 0.0, math.sin(half))
  mujoco.mj_forward(m, d)
  twin.tracker.reset(q)
  twin.theta = float(pose[2])
  twin.obstacle_pose = np.asarray(pose, float).copy()
  twin.camera.frames.clear()
  twin.contact_times = []


def run_up_start(motion) -> int:
  """Index of the trajectory sample where the run-up ("poke" segment) begins."""
  labels = [s.label for s in motion.segments]
  starts = np.flatnonzero(np.array([labels[k] == "poke" for k in motion.trajectory.segment]))
  if starts.size == 0:
    raise ValueError(f"the motion has no run-up (segments {labels})")
  return int(starts[0])


def rehearse(twin, motion, pose, max_wait: float = 4.0) -> tuple[np.ndarray, bool]:
  """Plays motion's run-up, impact and brake in the twin from the object at pose (3,).

  The robot starts at rest where the run-up starts (the launch waypoint),
  as in the episode. Returns (the object's rest pose (3,), whether the tool
  touched it)."""
  from jaxpoke.control import Reference
  from jaxpoke.sim.episode import POKE_WINDOW_SEGMENTS, REST_HOLD, TOOL_EXEMPT

  traj = motion.trajectory
  labels = [s.label for s in motion.segments]
  k0 = run_up_start(motion)
  _reset(twin, traj.q[k0], pose)
  for k in range(k0, len(traj.t)):
    exempt = TOOL_EXEMPT if labels[traj.segment[k]] in POKE_WINDOW_SEGMENTS else frozenset()
    twin.tick(Reference(traj.q[k], traj.dq[k], traj.ddq[k]), exempt)
  hold = Reference(traj.q[-1], np.zeros(7), np.zeros(7))
  dt = twin.model.opt.timestep
  calm, t0 = 0.0, twin.data.time
  while calm < REST_HOLD and twin.data.time - t0 < max_wait:
    twin.tick(hold)
    calm = calm + dt if twin.object_resting() else 0.0
  return twin.object_pose(), bool(twin.contact_times)


def rehearsed_scale(pose, planned_pose, rehearsed_pose, min_travel: float = 1e-3) -> float:
  """Impulse scale that brings the rehearsed travel to the planned one.

  pose: the start (3,); planned_pose, rehearsed_pose: rest poses (3,). The
  rest displacement grows as the impulse squared (rate-independent friction),
  so the scale is sqrt(planned / rehearsed travel), within SCALE_BOUNDS.
  Returns 1 when either travel is below min_travel [m] (nothing to measure)."""
  start = np.asarray(pose, float)[:2]
  planned = float(np.linalg.norm(np.asarray(planned_pose, float)[:2] - start))
  rehearsed = float(np.linalg.norm(np.asarray(rehearsed_pose, float)[:2] - start))
  if planned < min_travel or rehearsed < min_travel:
    return 1.0
  return float(np.clip(math.sqrt(planned / rehearsed), *SCALE_BOUNDS))
