"""Rehearsing a poke in the scene's copy: the impulse scale and the twin's reset."""

import math

import numpy as np
import pytest

from jaxpoke import TABLE_I
from jaxpoke.sim.episode import EpisodeConfig, EpisodeSim, planner_options
from jaxpoke.sim.rehearsal import SCALE_BOUNDS, _reset, rehearsed_scale, twin_of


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
  assert twin.config.camera_noise == (0.0, 0.0) and not twin.config.record_timings
  q = np.array([0.1, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
  _reset(twin, q, (0.6, -0.05, 0.7))
  np.testing.assert_allclose(twin.robot_state()[0], q)
  np.testing.assert_allclose(twin.object_pose(), (0.6, -0.05, 0.7), atol=1e-12)
  assert not np.any(twin.data.qvel)
  # The real scene is untouched.
  np.testing.assert_allclose(sim.object_pose(), (0.55, 0.0, 0.0), atol=1e-9)


def test_rehearsals_are_checked():
  box = TABLE_I["box1"]
  for bad in (-1, 6, 1.5, True, "2"):
    with pytest.raises(ValueError, match="rehearsals must be"):
      planner_options(box, EpisodeConfig(rehearsals=bad, impulse_space=False))


def _model_rest(obj, pose, command):
  from jaxpoke.sim.rehearsal import _rest_pose_jacobian

  c = np.array([command.u, command.alpha, math.log(command.magnitude)])
  return np.asarray(_rest_pose_jacobian(obj, np.asarray(pose, float), c)[0], float)


def test_rest_pose_jacobian_matches_central_differences():
  from jaxpoke.sim.rehearsal import _rest_pose_jacobian

  obj, pose = TABLE_I["box1"], np.array([0.5, 0.0, 0.3])
  c = np.array([0.13, 0.1, math.log(0.12)])
  _, jac = _rest_pose_jacobian(obj, pose, c)
  h = np.array([2e-3, 2e-3, 2e-3])  # float32: steps well above round-off
  fd = np.stack(
    [
      (np.asarray(_rest_pose_jacobian(obj, pose, c + h[i] * np.eye(3)[i])[0])
       - np.asarray(_rest_pose_jacobian(obj, pose, c - h[i] * np.eye(3)[i])[0])) / (2 * h[i])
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
  from jaxpoke.sim.rehearsal import MAX_POINT_SHIFT, PokeCommand, _edge_range, corrected_command

  obj, pose = TABLE_I["box1"], np.array([0.5, 0.0, 0.0])
  start = PokeCommand(0.01, 0.2, 0.1)  # near the start of the first edge
  rest = _model_rest(obj, pose, start)
  # A target far beyond what one step may reach, turned the other way.
  target = rest + np.array([0.3, -0.3, -1.0])
  step = corrected_command(obj, pose, start, target, rest, cone=0.22)
  perimeter, low, high = _edge_range(obj, start.u)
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
  from jaxpoke.sim.episode import slide_gain_estimate, slide_gain_observation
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
