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
