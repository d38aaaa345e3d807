"""Rehearsing a poke in the scene's copy: the impulse scale and the twin's reset."""

import math

import numpy as np
import pytest

from jaxpoke import TABLE_I
from jaxpoke.sim.config import CameraConfig, EpisodeConfig, PlannerConfig, RehearsalConfig
from jaxpoke.sim.episode_sim import EpisodeSim
from jaxpoke.sim.rehearsal import SCALE_BOUNDS, rehearsed_scale, reset_twin, twin_of
from jaxpoke.sim.replanner import planner_options


def test_rehearsed_scale_follows_the_square_law():
  start = np.array([0.5, 0.0, 0.0])
  planned = np.array([0.6, 0.0, 0.2])
  # The twin's object stopped at 81% of the planned travel: sqrt(1 / 0.81).
  rehearsed = np.array([0.5 + 0.081, 0.0, 0.15])
  assert rehearsed_scale(start, planned, rehearsed) == pytest.approx(1 / 0.9, rel=1e-12)
  # Direction does not matter, only how far it went.
  sideways = np.array([0.5, 0.121, 0.0])
  assert rehearsed_scale(start, planned, sideways) == pytest.approx(math.sqrt(0.1 / 0.121))
  # A poke that hardly moved the twin's object is clipped, not scaled by 10.
  assert rehearsed_scale(start, planned, np.array([0.5005, 0.0, 0.0]), 1e-4) == SCALE_BOUNDS[1]
  # Below min_travel nothing is measured.
  assert rehearsed_scale(start, start + [5e-4, 0, 0], planned) == 1.0


def test_twin_reset_places_robot_and_object_at_rest():
  obj = TABLE_I["box1"]
  sim = EpisodeSim(obj, (0.55, 0.0, 0.0), EpisodeConfig(), np.random.default_rng(0))
  twin = twin_of(sim)
  assert twin.config.camera.noise == (0.0, 0.0) and not twin.config.record_timings
  q = np.array([0.1, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
  reset_twin(twin, q, (0.6, -0.05, 0.7))
  np.testing.assert_allclose(twin.robot_state()[0], q)
  np.testing.assert_allclose(twin.object_pose(), (0.6, -0.05, 0.7), atol=1e-12)
  assert not np.any(twin.data.qvel)
  # The real scene is untouched.
  np.testing.assert_allclose(sim.object_pose(), (0.55, 0.0, 0.0), atol=1e-9)


def test_rehearsals_are_checked():
  box = TABLE_I["box1"]
  for bad in (-1, 11, 1.5, True, "2"):
    with pytest.raises(ValueError, match=r"rehearsal.count must be an integer in \[0, 10\]"):
      planner_options(box, EpisodeConfig(rehearsal=RehearsalConfig(count=bad),
                                         planner=PlannerConfig(impulse_space=False)))


def test_exclude_infeasible_is_checked():
  box = TABLE_I["box1"]
  for bad in (0, 1, "yes", None):
    with pytest.raises(ValueError, match="exclude_infeasible must be True or False"):
      planner_options(box, EpisodeConfig(planner=PlannerConfig(exclude_infeasible=bad,
                                                               impulse_space=False)))
  planner_options(box, EpisodeConfig(planner=PlannerConfig(exclude_infeasible=False,
                                                           impulse_space=False)))


def _model_rest(obj, pose, command):
  from jaxpoke.sim.rehearsal import rest_pose_and_jacobian

  c = np.array([command.u, command.alpha, math.log(command.magnitude)])
  return np.asarray(rest_pose_and_jacobian(obj, np.asarray(pose, float), c)[0], float)


def test_rest_pose_jacobian_matches_central_differences():
  from jaxpoke.sim.rehearsal import rest_pose_and_jacobian

  obj, pose = TABLE_I["box1"], np.array([0.5, 0.0, 0.3])
  c = np.array([0.13, 0.1, math.log(0.12)])
  _, jac = rest_pose_and_jacobian(obj, pose, c)
  h = np.array([2e-3, 2e-3, 2e-3])  # float32: steps well above round-off
  fd = np.stack(
    [
      (np.asarray(rest_pose_and_jacobian(obj, pose, c + h[i] * np.eye(3)[i])[0])
       - np.asarray(rest_pose_and_jacobian(obj, pose, c - h[i] * np.eye(3)[i])[0])) / (2 * h[i])
      for i in range(3)
    ],
    -1,
  )
  np.testing.assert_allclose(np.asarray(jac), fd, rtol=1e-2, atol=2e-4)


def test_corrected_command_converges_when_the_twin_is_the_model():
  from jaxpoke.sim.rehearsal import PokeCommand, corrected_command

  obj, pose = TABLE_I["box1"], np.array([0.5, 0.0, 0.3])
  wanted = PokeCommand(0.13, 0.1, 0.12)
  target = _model_rest(obj, pose, wanted)
  command = PokeCommand(0.125, 0.0, 0.11)  # 1 cm of travel and 0.03 rad off
  for _ in range(3):
    command = corrected_command(obj, pose, command, target, _model_rest(obj, pose, command), 0.23)
  np.testing.assert_allclose(_model_rest(obj, pose, command), target, atol=1e-6)
  np.testing.assert_allclose(command, wanted, atol=1e-4)


def test_corrected_command_keeps_its_face_the_cone_and_the_step_bounds():
  from jaxpoke.sim.rehearsal import MAX_POINT_SHIFT, PokeCommand, corrected_command, edge_range

  obj, pose = TABLE_I["box1"], np.array([0.5, 0.0, 0.0])
  start = PokeCommand(0.01, 0.2, 0.1)  # near the start of the first edge
  rest = _model_rest(obj, pose, start)
  # A target far beyond what one step may reach, turned the other way.
  target = rest + np.array([0.3, -0.3, -1.0])
  step = corrected_command(obj, pose, start, target, rest, cone=0.22)
  perimeter, low, high = edge_range(obj, start.u)
  assert low <= step.u <= high
  assert abs(step.u - start.u) * perimeter <= MAX_POINT_SHIFT + 1e-12
  assert abs(step.alpha) <= 0.22
  assert 0.5 * start.magnitude <= step.magnitude <= 2.0 * start.magnitude


def test_toward_interpolates_on_the_periodic_contour():
  from jaxpoke.sim.rehearsal import PokeCommand

  a, b = PokeCommand(0.98, 0.0, 0.1), PokeCommand(0.02, 0.2, 0.4)
  half = a.toward(b, 0.5)
  assert half.u == pytest.approx(0.0, abs=1e-12) or half.u == pytest.approx(1.0)
  assert half.alpha == pytest.approx(0.1) and half.magnitude == pytest.approx(0.2)
  assert a.toward(b, 1.0).u == pytest.approx(0.02) and a.toward(b, 0.0) == a


def test_rehearsal_helpers_refuse_bad_input():
  from jaxpoke.sim.estimates import slide_gain_estimate, slide_gain_observation
  from jaxpoke.sim.rehearsal import PokeCommand, corrected_command

  obj, pose = TABLE_I["box1"], np.array([0.5, 0.0, 0.0])
  good = PokeCommand(0.1, 0.0, 0.1)
  with pytest.raises(ValueError, match="magnitude > 0"):
    corrected_command(obj, pose, PokeCommand(0.1, 0.0, -0.1), pose + 0.01, pose, 0.2)
  with pytest.raises(ValueError, match="finite u and alpha"):
    corrected_command(obj, pose, PokeCommand(0.1, float("nan"), 0.1), pose + 0.01, pose, 0.2)
  with pytest.raises(ValueError, match="target must be finite"):
    corrected_command(obj, pose, good, [np.nan, 0.0, 0.0], pose, 0.2)
  with pytest.raises(ValueError, match="cone must be"):
    corrected_command(obj, pose, good, pose + 0.01, pose, -0.2)
  with pytest.raises(ValueError, match="planned_pose must be finite"):
    rehearsed_scale(pose, [np.nan, 0.0, 0.0], pose + 0.01)
  with pytest.raises(ValueError, match="fraction must be"):
    good.toward(good, 1.5)
  with pytest.raises(ValueError, match="travel and camera"):
    slide_gain_observation(float("nan"), 0.1, 0.1, 0.1, 1e-3)
  with pytest.raises(ValueError, match="one or more"):
    slide_gain_estimate([])
  with pytest.raises(ValueError, match="finite and > 0"):
    slide_gain_estimate([(0.88, 625.0), (float("nan"), 1.0)])


def test_bounded_least_squares_moves_the_free_coordinates_for_a_bounded_one():
  from jaxpoke.sim.rehearsal import bounded_least_squares

  a = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1.0]])
  x_true = np.array([0.3, -0.2, 0.5])
  b = a @ x_true
  inf = np.full(3, np.inf)
  np.testing.assert_allclose(bounded_least_squares(a, b, -inf, inf), x_true, atol=1e-12)
  # x2 capped at 0.1: the reference is the least squares over x0, x1 with x2 = 0.1.
  upper = np.array([np.inf, np.inf, 0.1])
  x = bounded_least_squares(a, b, -inf, upper)
  ref, *_ = np.linalg.lstsq(a[:, :2], b - a[:, 2] * 0.1, rcond=None)
  np.testing.assert_allclose(x, [*ref, 0.1], atol=1e-12)
  # Clipping the free solution instead leaves a larger residual.
  clipped = np.minimum(x_true, upper)
  assert np.linalg.norm(a @ x - b) < np.linalg.norm(a @ clipped - b) - 1e-3
  with pytest.raises(ValueError, match="lower <= upper"):
    bounded_least_squares(a, b, inf, -inf)


def test_corrected_command_on_the_cone_uses_the_other_coordinates():
  from jaxpoke.sim.rehearsal import PokeCommand, corrected_command, rest_pose_jacobian

  obj, pose = TABLE_I["box1"], np.array([0.5, 0.0, 0.3])
  cone = 0.2
  start = PokeCommand(0.13, cone, 0.12)  # on the cone's edge
  rest = _model_rest(obj, pose, start)
  jac = rest_pose_jacobian(obj, pose, start)
  # A target the model reaches by turning alpha further out and moving u.
  target = rest + jac @ np.array([0.004, 0.05, 0.05])
  step = corrected_command(obj, pose, start, target, rest, cone)
  assert step.alpha == pytest.approx(cone)
  # The best step with alpha fixed, from the same linear model.
  ref, *_ = np.linalg.lstsq(jac[:, [0, 2]], target - rest, rcond=None)
  assert step.u - start.u == pytest.approx(ref[0], rel=1e-6)
  assert math.log(step.magnitude / start.magnitude) == pytest.approx(ref[1], rel=1e-6)


def test_broyden_update_reproduces_the_measured_response():
  from jaxpoke.sim.rehearsal import PokeCommand, broyden_update, command_step, pose_difference

  rng = np.random.default_rng(3)
  jac = rng.normal(size=(3, 3))
  step = np.array([0.01, -0.02, 0.1])
  response = np.array([0.004, -0.003, 0.05])
  updated = broyden_update(jac, step, response)
  np.testing.assert_allclose(updated @ step, response, atol=1e-12)
  ortho = np.cross(step, [1.0, 0.0, 0.0])
  np.testing.assert_allclose(updated @ ortho, jac @ ortho, atol=1e-12)
  np.testing.assert_array_equal(broyden_update(jac, np.zeros(3), response), jac)
  with pytest.raises(ValueError, match="finite"):
    broyden_update(jac, step, [np.nan, 0.0, 0.0])
  # Steps in the Newton coordinates: u the short way round, log magnitude.
  a, b = PokeCommand(0.99, 0.1, 0.1), PokeCommand(0.01, 0.0, 0.2)
  np.testing.assert_allclose(command_step(a, b), [0.02, -0.1, math.log(2.0)], atol=1e-12)
  np.testing.assert_allclose(pose_difference([0, 0, 3.1], [0, 0, -3.1]),
                             [0, 0, 6.2 - 2 * math.pi], atol=1e-12)


def _fake_rehearsals(monkeypatch, world):
  """rehearse_and_correct with a twin that is `world(point, impulse) -> rest pose` and
  an arm that can make every correction: returns run(rehearsals) -> (executed, log)."""
  from types import SimpleNamespace

  from jaxpoke.sim import rehearsal
  from jaxpoke.sim.rehearsal import PokeCommand, rehearse_and_correct

  obj, pose = TABLE_I["box1"], np.array([0.5, 0.0, 0.3])
  planned = PokeCommand(0.13, 0.05, 0.12)
  point, impulse = planned.point_and_impulse(obj)
  p = SimpleNamespace(
    u=np.array([planned.u]), alpha=np.array([planned.alpha]),
    magnitude=np.array([planned.magnitude]), points=point[None], impulses=impulse[None],
  )
  target = _model_rest(obj, pose, planned)
  log = []

  def rehearse(twin, motion, start):
    rest = world(np.asarray(motion.points[0]), np.asarray(motion.impulses[0]))
    log.append(rest)
    return rest, True

  monkeypatch.setattr(rehearsal, "rehearse", rehearse)

  def run(rehearsals):
    log.clear()
    config = EpisodeConfig(rehearsal=RehearsalConfig(count=rehearsals))
    executed = rehearse_and_correct(None, obj, p, 0, pose, 1.0, target, p, config,
                                    lambda candidate: (candidate, []), [], 1)
    return executed, list(log), target

  return obj, pose, run


def test_rehearsals_execute_the_nearest_rehearsed_poke(monkeypatch):
  import jax.numpy as jnp

  from jaxpoke.rollout import poke

  def short_world(point, impulse):  # slides 0.8 as far, a little sideways
    rest = poke(obj, jnp.asarray(pose), jnp.asarray(point), jnp.asarray(0.9 * impulse), "coupled")
    return np.asarray(rest, float) + np.array([0.0, 0.002, 0.01])

  obj, pose, run = _fake_rehearsals(monkeypatch, short_world)
  executed, log, target = run(4)
  misses = [pose_error_of(rest, target) for rest in log]
  # The corrections close in on the target, and the poke sent is the nearest rehearsed one.
  assert misses[-1] < 0.2 * misses[0]
  rest = short_world(executed.point, executed.impulse)
  assert pose_error_of(rest, target) == pytest.approx(min(misses))
  assert len(executed.rehearsed_travel) == len(log) <= 4
  # Its miss in the twin is reported: translation [m] and rotation [rad].
  d = rest - np.asarray(target)
  np.testing.assert_allclose(executed.rehearsal_miss, [math.hypot(d[0], d[1]), abs(d[2])],
                             rtol=1e-9, atol=1e-12)

  # A world where every correction lands far off: the plan's own poke goes out.
  planned_point = None

  def jumpy_world(point, impulse):
    nonlocal planned_point
    planned_point = point if planned_point is None else planned_point
    off = 0.0 if np.allclose(point, planned_point) else 0.05
    return short_world(point, impulse) + np.array([off, off, 0.0])

  obj, pose, run = _fake_rehearsals(monkeypatch, jumpy_world)
  executed, log, _ = run(3)
  assert len(log) == 3 and executed.gain == 1.0
  np.testing.assert_allclose(executed.point, planned_point)


def pose_error_of(rest, target):
  # In units of the default 5 mm / 0.02 rad tolerance.
  d = np.asarray(rest) - np.asarray(target)
  return math.hypot(math.hypot(d[0], d[1]) / 0.005, d[2] / 0.02)


def test_bounded_least_squares_matches_scipy_on_random_problems():
  from scipy.optimize import lsq_linear

  from jaxpoke.sim.rehearsal import bounded_least_squares

  rng = np.random.default_rng(7)
  for _ in range(200):
    a, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    lower, upper = -rng.uniform(0.05, 0.5, 3), rng.uniform(0.05, 0.5, 3)
    x = bounded_least_squares(a, b, lower, upper)
    ref = lsq_linear(a, b, bounds=(lower, upper), method="bvls").x
    assert np.all(x >= lower) and np.all(x <= upper)
    assert np.linalg.norm(a @ x - b) <= np.linalg.norm(a @ ref - b) + 1e-9


def test_observe_averages_the_frames_it_is_asked_for():
  from jaxpoke.sim.sensors import average_pose

  obj = TABLE_I["box1"]
  sim = EpisodeSim(obj, (0.55, 0.0, 0.3), EpisodeConfig(camera=CameraConfig(rest_frames=4)),
                   np.random.default_rng(2))
  q, _ = sim.robot_state()
  short, t_rest = sim.observe(q)
  long, t_rest_long = sim.observe(q, frames=60)
  frames = sim.camera.delivered(sim.data.time, since=t_rest_long)
  assert len(frames) == 60
  np.testing.assert_allclose(long, average_pose(frames), atol=1e-12)
  # 60 frames of 2 mm / 0.01 rad noise: within 4 standard errors of the true pose.
  true = sim.object_pose()
  assert np.all(np.abs(long - true) < 4 * np.array([0.002, 0.002, 0.01]) / np.sqrt(60))
  assert np.all(np.abs(short - true) < 4 * np.array([0.002, 0.002, 0.01]) / np.sqrt(4))


def test_a_coasting_replay_rests_where_the_tracked_arm_leaves_the_object(monkeypatch):
  """Holding the twin's arm still once its tool has left the object changes
  the rest pose by micrometres and skips most of the tracker's ticks."""
  from jaxpoke.contour import contour_point
  from jaxpoke.robot import JointState, plan_poke_motion
  from jaxpoke.robot.model import Q_HOME, TOOL_TIP_RADIUS
  from jaxpoke.sim import rehearsal
  from jaxpoke.sim.poke_motion import TRANSIT_CLEARANCE, default_poke_height

  obj = TABLE_I["box1"]
  pose = np.array([0.55, 0.0, 0.0])
  point, normal = (np.asarray(v, float) for v in contour_point(obj, 0.6, 0.01))
  target = np.array([*(pose[:2] + point + TOOL_TIP_RADIUS * normal), default_poke_height(obj)])
  e_r, mass = 0.6, float(obj.mass)
  motion = plan_poke_motion(
    JointState(Q_HOME), (0.4, 0.0), target, (*-normal, 0.0), 0.3 * (1 + e_r) * mass, mass,
    e_r, 0.2, transit_height=float(obj.size[2]) + TRANSIT_CLEARANCE,
  )
  twin = twin_of(EpisodeSim(obj, pose, EpisodeConfig(), np.random.default_rng(0)))
  ticks = []  # the joints' (q, dq) and the last command at each of the tracker's ticks
  tracker = twin.tracker
  plain_command = tracker.command
  monkeypatch.setattr(tracker, "command", lambda q, dq, *a: ticks.append(
    (q.copy(), dq.copy(), tracker.prev_ddq.copy(), np.array(tracker.prev_tau, float)))
    or plain_command(q, dq, *a))
  tracked, touched = rehearsal.rehearse(twin, motion, pose)
  contact = twin.contact_times[0]
  tracked_ticks = list(ticks)
  ticks.clear()
  coasted, touched_too = rehearsal.rehearse(twin, motion, pose,
                                            coast_after=rehearsal.COAST_AFTER)
  assert touched and touched_too
  assert np.linalg.norm(tracked[:2] - pose[:2]) > 0.02  # it slid
  np.testing.assert_allclose(coasted, tracked, atol=2e-5)
  assert len(ticks) <= len(tracked_ticks) - 50  # the brake and the slide's ticks
  # Started from the arm's state and the tracker's last command 50 ticks
  # before contact, as a replay starts from the joints' measurements: the
  # same rest pose, a tenth of the ticks.
  k0 = rehearsal.run_up_start(motion)
  i = int(round(contact / 1e-3)) - 50
  ticks.clear()
  late, _ = rehearsal.rehearse(twin, motion, pose, coast_after=rehearsal.COAST_AFTER,
                               robot_start=(k0 + i, *tracked_ticks[i]))
  np.testing.assert_allclose(late, tracked, atol=1e-4)
  assert len(ticks) < 0.2 * len(tracked_ticks)
  with pytest.raises(ValueError, match="before the run-up"):
    rehearsal.rehearse(twin, motion, pose, robot_start=(k0 - 1, *tracked_ticks[0][:2]))
