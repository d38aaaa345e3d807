"""Rehearsing a poke in a copy of the episode's scene before executing it.

The planner's friction and impact models predict a poke's rest pose; the arm
delivers the impulse through a 30 ms soft contact while the QP tracker brakes
it, and on Box 1 the same poke repeated with fresh camera noise travelled
0.853 of its prediction with 1.7% scatter, while different pokes scattered
by 15%. The miss is a property of the poke, so a simulator of the arm and the
object can measure it before the arm moves: `rehearse` plays the run-up,
impact and brake of a planned motion in an `EpisodeSim` of the same scene with
the object at its observed pose. `corrected_command` takes a Newton step on
the rest pose it measured, in the poke's contour parameter, angle and log
impulse, with the planner's coupled model's Jacobian (the episode's default);
`rehearsed_scale` only rescales the impulse to the planned travel (the slide
grows as the impulse squared). The model's Jacobian is the twin's only to
first order: `broyden_update` corrects it from each rehearsed step, and
`bounded_least_squares` keeps the step inside the cone and the poke's edge.

`rehearse_and_correct` is the episode's loop: rehearse, correct, rehearse the
correction, and execute the rehearsed poke that landed nearest the plan. With
perfect knowledge the twin is the world's own scene, the best case of
model-predictive aiming; with a belief it is the belief's scene, which
`twin_calibration` corrects after each poke.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from types import SimpleNamespace
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxpoke.contour import contour_point, impulse_from_angle
from jaxpoke.control import Reference
from jaxpoke.planning.problem import DEFAULT_CORNER_MARGIN
from jaxpoke.robot.model import validate_vector
from jaxpoke.rollout import poke
from jaxpoke.sim.config import EpisodeConfig
from jaxpoke.sim.episode_sim import POKE_WINDOW_SEGMENTS, REST_HOLD, TOOL_EXEMPT, EpisodeSim
from jaxpoke.sim.observation import pose_error

# The scale applied per rehearsal is kept within these bounds: a poke that
# travels less than a quarter or more than four times its plan in the twin
# has met something the plan does not know, and scaling will not fix it.
SCALE_BOUNDS = (0.5, 2.0)
# A pose correction moves the poke point at most this far along the contour
# [m] and turns the impulse at most this much [rad] per rehearsal: the
# model's Jacobian is trusted near the planned poke only.
MAX_POINT_SHIFT = 0.015
MAX_ANGLE_STEP = 0.15
# Rehearsals stop once the impulse scale they ask for is within this of 1
# ("travel"), or once the rehearsed rest pose is within this of the planned
# one ([m], [rad]; "pose": a repeated poke scatters by about 1.5% of its travel).
REHEARSAL_SETTLED = 0.01
REHEARSAL_TOLERANCE = (0.001, 0.004)
# [s] a twin's tool this long off the object has left it: a replay may hold
# the arm still from then on and let the object slide alone (the tracker's QP
# is most of a tick's cost); the rest poses agree with the tracked arm's to a
# few micrometres, up to 1 mm where the braking tool would touch it again.
COAST_AFTER = 0.03
# A correction the arm cannot make (joint range, speed) is tried again at
# these fractions of its step before it is given up.
REHEARSAL_STEP_FRACTIONS = (1.0, 0.5, 0.25)


def twin_of(sim, scene=None):
  """A fresh EpisodeSim for rehearsals: noiseless camera, no timings.

  scene: the World the twin simulates (the controller's model of it; None:
  sim's own world, perfect knowledge)."""
  config = dataclasses.replace(
    sim.config, camera=dataclasses.replace(sim.config.camera, noise=(0.0, 0.0)),
    record_timings=False,
  )
  scene = sim.world if scene is None else scene
  return EpisodeSim(scene, sim.obstacle_pose, config, np.random.default_rng(0))


def reset_twin(twin, q, pose) -> None:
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
  twin.tactile.reset()
  twin.reset_contacts()


def run_up_start(motion) -> int:
  """Index of the trajectory sample where the run-up ("poke" segment) begins."""
  labels = [s.label for s in motion.segments]
  starts = np.flatnonzero(np.array([labels[k] == "poke" for k in motion.trajectory.segment]))
  if starts.size == 0:
    raise ValueError(f"the motion has no run-up (segments {labels})")
  return int(starts[0])


def rehearse(twin, motion, pose, max_wait: float = 4.0,
             before_contact: list | None = None,
             coast_after: float | None = None,
             robot_start: tuple | None = None) -> tuple[np.ndarray, bool]:
  """Plays motion's run-up, impact and brake in the twin from the object at pose (3,).

  The robot starts at rest where the run-up starts (the launch waypoint),
  as in the episode, or at robot_start = (trajectory index k, q (7,), dq
  (7,)[, the tracker's last ddq (7,) and tau (7,)]), a state the arm was
  measured in on its way there (the tracker's torque rate limit makes a
  tracker started from rest lag a moving arm). Returns (the
  object's rest pose (3,), whether the tool touched it). before_contact: a
  list that gets the joints' (q, dq) of the last tick before the tool
  touched. coast_after [s]: once the tool has been off the object this long,
  the arm is held still and the object slides to rest alone
  (`EpisodeSim.coast`); None: the tracker runs to the end."""
  traj = motion.trajectory
  labels = [s.label for s in motion.segments]
  k0 = run_up_start(motion)
  if robot_start is None:
    reset_twin(twin, traj.q[k0], pose)
  else:
    k, q, dq, *last = robot_start
    if not k >= k0:
      raise ValueError(f"robot_start's index {k} is before the run-up ({k0})")
    k0 = k
    reset_twin(twin, q, pose)
    twin.data.qvel[:7] = dq
    mujoco.mj_forward(twin.model, twin.data)
    if last:
      twin.tracker.prev_ddq, twin.tracker.prev_tau = (np.array(v, float) for v in last)

  def left() -> bool:
    times = twin.contact_times
    return coast_after is not None and bool(times) and twin.data.time - times[-1] > coast_after

  for k in range(k0, len(traj.t)):
    if left():
      break
    exempt = TOOL_EXEMPT if labels[traj.segment[k]] in POKE_WINDOW_SEGMENTS else frozenset()
    if before_contact is not None and not twin.contact_times:
      before_contact[:] = [c.copy() for c in twin.robot_state()]
    twin.tick(Reference(traj.q[k], traj.dq[k], traj.ddq[k]), exempt)
  hold = Reference(traj.q[-1], np.zeros(7), np.zeros(7))
  dt = twin.model.opt.timestep
  calm, t0 = 0.0, twin.data.time
  while calm < REST_HOLD and twin.data.time - t0 < max_wait:
    if left():
      twin.coast(max_wait - (twin.data.time - t0))
      break
    twin.tick(hold)
    calm = calm + dt if twin.object_resting() else 0.0
  return twin.object_pose(), bool(twin.contact_times)


def rehearsed_scale(pose, planned_pose, rehearsed_pose, min_travel: float = 1e-3) -> float:
  """Impulse scale that brings the rehearsed travel to the planned one.

  pose: the start (3,); planned_pose, rehearsed_pose: rest poses (3,). The
  rest displacement grows as the impulse squared (rate-independent friction),
  so the scale is sqrt(planned / rehearsed travel), within SCALE_BOUNDS.
  Returns 1 when either travel is below min_travel [m] (nothing to measure)."""
  start = validate_vector(pose, 3, "pose", "[m, m, rad]")[:2]
  planned_pose = validate_vector(planned_pose, 3, "planned_pose", "[m, m, rad]")
  rehearsed_pose = validate_vector(rehearsed_pose, 3, "rehearsed_pose", "[m, m, rad]")
  planned = float(np.linalg.norm(planned_pose[:2] - start))
  rehearsed = float(np.linalg.norm(rehearsed_pose[:2] - start))
  if planned < min_travel or rehearsed < min_travel:
    return 1.0
  return float(np.clip(math.sqrt(planned / rehearsed), *SCALE_BOUNDS))


class PokeCommand(NamedTuple):
  """A poke as the planner parameterises it: contour parameter u, angle alpha
  [rad] from the inward normal, magnitude [N s] of the impulse on the object."""

  u: float
  alpha: float
  magnitude: float

  def toward(self, other: "PokeCommand", fraction: float) -> "PokeCommand":
    """The command `fraction` of the way to other (u and alpha linearly, the
    magnitude geometrically, as the Newton step moves them)."""
    f = float(fraction)
    if not 0 <= f <= 1:
      raise ValueError(f"fraction must be in [0, 1], got {fraction!r}")
    _check_command(self)
    _check_command(other)
    du = (other.u - self.u + 0.5) % 1.0 - 0.5  # u is periodic (a cylinder's contour)
    return PokeCommand(
      u=(self.u + f * du) % 1.0,
      alpha=self.alpha + f * (other.alpha - self.alpha),
      magnitude=self.magnitude * (other.magnitude / self.magnitude) ** f,
    )

  def point_and_impulse(self, obj, corner_margin: float = DEFAULT_CORNER_MARGIN):
    """Body-frame poke point (2,) [m] and impulse (2,) [N s]."""
    point, normal = contour_point(obj, jnp.asarray(self.u), corner_margin)
    impulse = impulse_from_angle(normal, jnp.asarray(self.magnitude), jnp.asarray(self.alpha))
    return np.asarray(point, float), np.asarray(impulse, float)


def command_step(start: PokeCommand, end: PokeCommand) -> np.ndarray:
  """(3,) step from start to end in (u, alpha, log magnitude), u wrapped to the
  nearest way round the contour: the coordinates of the Newton step."""
  _check_command(start)
  _check_command(end)
  return np.array([
    (end.u - start.u + 0.5) % 1.0 - 0.5,
    end.alpha - start.alpha,
    math.log(end.magnitude / start.magnitude),
  ])


def pose_difference(end, start) -> np.ndarray:
  """(3,) end - start of two planar poses, the angle wrapped to [-pi, pi)."""
  d = validate_vector(end, 3, "end", "[m, m, rad]") - validate_vector(start, 3, "start", "[m, m, rad]")
  d[2] = (d[2] + math.pi) % (2 * math.pi) - math.pi
  return d


def rest_pose_jacobian(obj, pose, command: PokeCommand) -> np.ndarray:
  """(3, 3) Jacobian of the coupled model's rest pose in (u, alpha, log magnitude)."""
  pose = validate_vector(pose, 3, "pose", "[m, m, rad]")
  _check_command(command)
  _, jac = rest_pose_and_jacobian(
    obj, jnp.asarray(pose, float), jnp.array([command.u, command.alpha, math.log(command.magnitude)])
  )
  return np.asarray(jac, float)


def broyden_update(jacobian, step, response, min_step: float = 1e-9) -> np.ndarray:
  """Broyden's rank-one update of a (3, 3) Jacobian after a rehearsed step.

  The model's Jacobian is the twin's only to first order (MuJoCo's poke
  slides 0.83-0.90 as far and turns about 10% more on big pokes); the update
  makes it reproduce the measured response (3,) to step (3,) exactly, and
  leaves it unchanged orthogonal to the step."""
  jac = np.asarray(jacobian, float)
  step = np.asarray(step, float)
  response = np.asarray(response, float)
  if not (np.all(np.isfinite(jac)) and np.all(np.isfinite(step)) and np.all(np.isfinite(response))):
    raise ValueError("broyden_update needs a finite Jacobian, step and response")
  norm = float(step @ step)
  if norm < min_step**2:
    return jac
  return jac + np.outer(response - jac @ step, step) / norm


@functools.partial(jax.jit, static_argnames=("corner_margin",))
def rest_pose_and_jacobian(obj, pose, command, corner_margin: float = DEFAULT_CORNER_MARGIN):
  """The coupled model's rest pose (3,) and its Jacobian (3, 3) in (u, alpha, log magnitude)."""

  def rest(c):
    point, normal = contour_point(obj, c[0], corner_margin)
    return poke(obj, pose, point, impulse_from_angle(normal, jnp.exp(c[2]), c[1]), "coupled")

  # One forward-mode pass gives the value with the Jacobian.
  jac, value = jax.jacfwd(lambda c: (lambda r: (r, r))(rest(c)), has_aux=True)(command)
  return value, jac


def corrected_command(
  obj,
  pose,
  command: PokeCommand,
  target,
  rehearsed,
  cone: float,
  max_shift: float = MAX_POINT_SHIFT,
  max_turn: float = MAX_ANGLE_STEP,
  max_log_scale: float = math.log(SCALE_BOUNDS[1]),
  jacobian=None,
  weights=None,
) -> PokeCommand:
  """One Newton step on the rehearsed rest pose: the command whose rest pose is target.

  The twin's rest pose for `command` missed `target` (both (3,) world poses)
  by r = target - rehearsed; the planner's coupled model gives the rest
  pose's Jacobian A in (u, alpha, log magnitude) at the command, and the step
  solves A d = r (least squares: a poke through the CoM cannot turn the
  object). The step is clipped (the poke point moves at most max_shift [m]
  along the contour, alpha at most max_turn [rad] and stays within +-cone,
  the magnitude by at most exp(max_log_scale)), since A is the model's and
  the twin's response is only close to it. jacobian: a (3, 3) Jacobian to use
  instead of the model's at command (a Broyden-updated one, `broyden_update`).
  weights: (3,) > 0 scales of the residual's (x, y, theta) in the least
  squares (the episode's 1 / tolerance); None: 1 each."""
  pose = validate_vector(pose, 3, "pose", "[m, m, rad]")
  target = validate_vector(target, 3, "target", "[m, m, rad]")
  rehearsed = validate_vector(rehearsed, 3, "rehearsed", "[m, m, rad]")
  _check_command(command)
  if not (math.isfinite(cone) and cone > 0):
    raise ValueError(f"cone must be a finite angle > 0 [rad], got {cone!r}")
  if jacobian is None:
    jac = rest_pose_jacobian(obj, pose, command)
  else:
    jac = np.asarray(jacobian, float)
    if jac.shape != (3, 3) or not np.all(np.isfinite(jac)):
      raise ValueError(f"jacobian must be a finite (3, 3) array, got shape {jac.shape}")
  if weights is None:
    w = np.ones(3)
  else:
    w = validate_vector(weights, 3, "weights", "[1/m, 1/m, 1/rad]")
    if not np.all(w > 0):
      raise ValueError(f"weights must be > 0, got {weights!r}")
  residual = pose_difference(target, rehearsed)
  perimeter, low, high = edge_range(obj, command.u)
  u0 = float(command.u) % 1.0
  # The step's bounds: the trust region, the poke's own edge and the cone. A
  # step solved without them and clipped afterwards would move the other
  # coordinates as if the clipped one had moved (alpha often sits on the cone).
  # Where a command sits outside its edge or cone by more than a trust
  # step, the step is the one back onto it.
  inside_low = np.array([low - u0, -cone - command.alpha, -np.inf])
  inside_high = np.array([high - u0, cone - command.alpha, np.inf])
  trust = np.array([max_shift / perimeter, max_turn, max_log_scale])
  lower, upper = np.maximum(-trust, inside_low), np.minimum(trust, inside_high)
  back = lower > upper
  lower[back] = upper[back] = np.clip(0.0, inside_low, inside_high)[back]
  du, dalpha, dlog = bounded_least_squares(jac * w[:, None], residual * w, lower, upper)
  return PokeCommand(
    u=float(np.clip(command.u + du, low, high)) % 1.0,
    alpha=float(np.clip(command.alpha + dalpha, -cone, cone)),
    magnitude=float(command.magnitude * math.exp(dlog)),
  )


def bounded_least_squares(a, b, lower, upper, rcond: float = 1e-6) -> np.ndarray:
  """argmin |a x - b| with lower <= x <= upper, exactly, for small problems (n <= 6).

  Enumerates the 3^n active sets (each coordinate free, at its lower or at
  its upper bound), solves for the free ones and keeps the best feasible
  solution: the convex problem's optimum has one of these active sets. A
  single pass that fixes the coordinates leaving their bounds is not enough
  (on random 3 x 3 problems it missed the optimum in 30-70% of cases)."""
  a, b = np.asarray(a, float), np.asarray(b, float)
  lower, upper = np.asarray(lower, float), np.asarray(upper, float)
  if not (np.all(lower <= upper) and np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
    raise ValueError("bounded_least_squares needs finite a, b and lower <= upper")
  n = a.shape[1]
  if n > 6:
    raise ValueError(f"bounded_least_squares enumerates 3^n active sets: n <= 6, got {n}")
  best, best_residual = None, np.inf
  for states in itertools.product((0, 1, 2), repeat=n):  # 0 free, 1 lower, 2 upper
    x = np.zeros(n)
    fixed = np.array([state != 0 for state in states])
    for i, state in enumerate(states):
      if state:
        x[i] = lower[i] if state == 1 else upper[i]
    if not np.all(np.isfinite(x)):
      continue  # an infinite bound is never active
    free = ~fixed
    if free.any():
      x[free], *_ = np.linalg.lstsq(a[:, free], b - a[:, fixed] @ x[fixed], rcond=rcond)
      if np.any(x[free] < lower[free] - 1e-12) or np.any(x[free] > upper[free] + 1e-12):
        continue
    residual = float(np.linalg.norm(a @ x - b))
    if residual < best_residual - 1e-15:
      best, best_residual = x, residual
  return np.clip(best, lower, upper)


def _check_command(command: PokeCommand) -> None:
  values = (command.u, command.alpha, command.magnitude)
  if not all(math.isfinite(float(v)) for v in values) or not command.magnitude > 0:
    raise ValueError(
      f"a poke command needs finite u and alpha [rad] and a magnitude > 0 [N s], got {command}"
    )


def edge_range(obj, u: float, corner_margin: float = DEFAULT_CORNER_MARGIN):
  """(usable perimeter [m], u range (low, high)) a correction keeps u in: the
  poke's own edge for a polygon (another face would be another poke), the
  whole contour for a cylinder."""
  if obj.shape == "cylinder":
    return 2 * math.pi * float(obj.radius), -math.inf, math.inf
  contour = np.asarray(obj.contour, float)
  length = np.linalg.norm(np.roll(contour, -1, axis=0) - contour, axis=-1)
  usable = np.maximum(length - 2 * corner_margin, 0.0)
  cumulative = np.concatenate([[0.0], np.cumsum(usable)]) / usable.sum()
  u = float(u) % 1.0
  i = int(np.clip(np.searchsorted(cumulative, u, side="right") - 1, 0, len(usable) - 1))
  # Just inside the edge's half-open range [u_i, u_i+1).
  return float(usable.sum()), float(cumulative[i]), float(cumulative[i + 1]) - 1e-9


class ExecutedPoke(NamedTuple):
  """What the arm executes for a poke: its motion, the body-frame point (2,) [m],
  impulse (2,) [N s] and contour parameter it was planned with (the plan's, or
  the rehearsals' correction), the impulse scale the rehearsals chose, each
  rehearsal's travel [m] and the kept rehearsal's miss from the target
  (translation [m], rotation [rad]; () without rehearsals)."""

  motion: Any
  point: np.ndarray
  impulse: np.ndarray
  u: float
  gain: float
  rehearsed_travel: tuple
  rehearsal_miss: tuple = ()


def rehearse_and_correct(
  twin: EpisodeSim, obj, p, j: int, pose_ref, scale: float, target, motion,
  config: EpisodeConfig, plan_motion: Callable, notes: list, n: int,
) -> ExecutedPoke:
  """Rehearses poke j of plan p (RehearsalConfig.count) and corrects it.

  target: the planner model's rest pose for the poke; plan_motion(candidate
  plan) -> (motion or None, reasons) plans a corrected poke as the episode
  does. Every command executed has been rehearsed: the one whose rehearsed
  rest pose came nearest the target (a correction that is not rehearsed
  again can land further off than the poke it corrects). Returns the
  ExecutedPoke; notes gets what could not be corrected (n: the poke's number)."""
  cone = float(config.planner.cone_fraction) * math.atan(float(obj.mu_s))
  if config.last_poke.fallback is not None and abs(float(p.alpha[j])) > cone:
    # A last poke planned with more room (LastPokeConfig.fallback)
    # is corrected within that room's cone.
    cone = float(config.last_poke.fallback[1]) * math.atan(float(obj.mu_s))
  tol_t, tol_r = config.tolerance
  planned = PokeCommand(float(p.u[j]), float(p.alpha[j]), scale * float(p.magnitude[j]))
  current = planned
  point, impulse = np.asarray(p.points[j], float), scale * np.asarray(p.impulses[j], float)
  u = float(p.u[j])
  travel = []
  best = None  # (miss, command, motion, point, impulse, u, rest pose) of the nearest rehearsal
  jacobian = None
  trust = 1.0  # fraction of the Newton step taken: halved after each step that missed further
  for r in range(config.rehearsal.count):
    rest, touched = rehearse(twin, motion, pose_ref)
    if not np.all(np.isfinite(rest)):
      notes.append(f"poke {n}: a rehearsal ended with a non-finite pose; kept the nearest")
      break
    travel.append(float(np.linalg.norm(rest[:2] - np.asarray(pose_ref)[:2])))
    if not touched:
      if best is None:
        break  # the plan's own poke: nothing better to execute
      notes.append(f"poke {n}: a rehearsed correction missed the object; kept the nearest")
      break
    miss = pose_error(rest, target)
    score = (miss[0] / tol_t) ** 2 + (miss[1] / tol_r) ** 2
    if config.rehearsal.correction == "pose" and best is not None:
      # The secant from the nearest rehearsal to this one, for the next step.
      jacobian = broyden_update(
        jacobian, command_step(best[1], current), pose_difference(rest, best[6])
      )
    if best is None or score < best[0]:
      best = (score, current, motion, point, impulse, u, rest)
    else:
      trust *= 0.5
    if r == config.rehearsal.count - 1:
      break  # a further correction would go out unrehearsed
    base, base_rest = best[1], best[6]
    if config.rehearsal.correction == "travel":
      factor = rehearsed_scale(pose_ref, target, base_rest)
      if abs(factor - 1.0) < REHEARSAL_SETTLED:
        break
      proposal = base._replace(magnitude=base.magnitude * factor)
    else:
      nearest = pose_error(base_rest, target)
      if nearest[0] < REHEARSAL_TOLERANCE[0] and nearest[1] < REHEARSAL_TOLERANCE[1]:
        break
      if jacobian is None:
        jacobian = rest_pose_jacobian(obj, pose_ref, base)
      proposal = corrected_command(
        obj, pose_ref, base, target, base_rest, cone, jacobian=jacobian,
        weights=(1 / tol_t, 1 / tol_t, 1 / tol_r),
      )
    for fraction in REHEARSAL_STEP_FRACTIONS:
      step = base.toward(proposal, trust * fraction)
      candidate = with_command(obj, p, j, step)
      better, reasons = plan_motion(candidate)
      if better is not None:
        break
    if better is None:
      notes.append(f"poke {n}: the rehearsed correction is infeasible ({reasons[-1][:120]}); "
                   "kept the nearest rehearsed poke")
      break
    if fraction < 1.0:
      notes.append(f"poke {n}: {fraction:g} of the rehearsed correction was feasible")
    motion, current = better, step
    point, impulse, u = candidate.points[j], candidate.impulses[j], float(candidate.u[j])
  miss = ()
  if best is not None:
    _, current, motion, point, impulse, u, rest = best
    miss = tuple(float(v) for v in pose_error(rest, target))
  return ExecutedPoke(motion, point, impulse, u, current.magnitude / planned.magnitude,
                      tuple(travel), miss)


def with_command(obj, p, j, command):
  """Plan p's arrays with poke j replaced by a rehearsal's PokeCommand (what
  `poke_motion` reads: points, impulses, u)."""
  point, impulse = command.point_and_impulse(obj)
  points, impulses, u = (np.array(a, float, copy=True) for a in (p.points, p.impulses, p.u))
  points[j], impulses[j], u[j] = point, impulse, command.u
  return SimpleNamespace(points=points, impulses=impulses, u=u)
