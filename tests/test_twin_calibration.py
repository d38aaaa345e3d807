"""twin_calibration: the pooled least squares against closed forms, and its
relinearisation against a nonlinear stand-in for the twin."""

import math

import numpy as np
import pytest

from jaxpoke import TABLE_I
from jaxpoke.sim import twin_calibration as tc

LINEAR_TOLERANCE = 1e-3  # relative: exact up to the prior's pull (sd 0.3 / 0.15 log)
RELINEARISED_TOLERANCE = 0.01  # relative, a nonlinear twin after relinearising


def test_slide_size_adds_the_turn_at_the_gyration_radius():
  assert tc.slide_size([0, 0, 0], [0.03, 0.04, 0.0], 0.1) == pytest.approx(0.05)
  assert tc.slide_size([0, 0, 3.0], [0, 0, 3.0 + 0.5], 0.1) == pytest.approx(0.05)
  # A turn across +-pi is the short way round.
  assert tc.slide_size([0, 0, 3.1], [0, 0, -3.1], 1.0) == pytest.approx(2 * math.pi - 6.2)


def _evidence(f, x_world, x_twin, step=tc.FD_STEP, sd=0.02):
  """Evidence of outcome function f(x) (2,) for a world at x_world, replayed at x_twin."""
  base = f(x_twin)
  jac = np.column_stack([(f(x_twin + step * np.eye(2)[k]) - base) / step for k in range(2)])
  return tc.PokeEvidence(f(x_world), base, np.asarray(x_twin, float), jac, np.full(2, sd))


def test_linear_outcomes_give_the_world_exactly():
  prior = TABLE_I["box1"]
  x0 = np.log([float(prior.mu_d), float(prior.mass)])
  x_world = x0 + np.array([0.2, -0.1])
  a = np.array([[0.17, 1.03], [-0.75, 0.15]])  # the twin's sensitivities on Box 1
  f = lambda x: a @ x + np.array([-1.7, -2.0])
  evidence = [_evidence(f, x_world, x0), _evidence(f, x_world, x0 + [0.1, 0.0])]
  cal = tc.calibrate(prior, evidence, prior_sd=(1e3, 1e3))
  assert cal.mu_d == pytest.approx(math.exp(x_world[0]), rel=LINEAR_TOLERANCE)
  assert cal.mass == pytest.approx(math.exp(x_world[1]), rel=LINEAR_TOLERANCE)
  assert cal.pokes == 2
  # With no evidence the prior itself comes back, with the prior's spread.
  alone = tc.calibrate(prior, [])
  assert alone.mu_d == pytest.approx(float(prior.mu_d))
  assert alone.mu_d_se == pytest.approx(tc.PRIOR_SD[0] * float(prior.mu_d))


def test_standard_errors_follow_the_evidence_sd():
  prior = TABLE_I["box1"]
  x0 = np.log([float(prior.mu_d), float(prior.mass)])
  f = lambda x: np.array([[0.0, 1.0], [-1.0, 0.0]]) @ x
  one = tc.calibrate(prior, [_evidence(f, x0, x0, sd=0.02)], prior_sd=(1e3, 1e3))
  assert one.mu_d_se / one.mu_d == pytest.approx(0.02, rel=1e-3)
  assert one.mass_se / one.mass == pytest.approx(0.02, rel=1e-3)


def test_relinearising_removes_the_bias_of_a_far_linearisation(monkeypatch):
  # A twin whose slide size goes as mu^-1.2 m^0.3 and impulse as m^0.9 mu^0.2,
  # curved in log space: replayed only at the prior, the estimate is biased.
  prior = TABLE_I["box1"]
  x_world = np.log([float(prior.mu_d) * 1.3, float(prior.mass) * 0.87])

  def outcome_at(x):
    size = math.exp(-1.2 * x[0] + 0.3 * x[1] + 1.5 * (x[0] - x_world[0]) ** 2 - 1.0)
    impulse = math.exp(0.9 * x[1] + 0.2 * x[0] + 1.0 * (x[1] - x_world[1]) ** 2)
    return size, impulse

  def replay(twin, motion, start):
    size, impulse = outcome_at(np.log([float(twin.mu_d), float(twin.mass)]))
    return np.array([start[0] + size, start[1], start[2]]), np.array([impulse, 0.0]), 1.0, True

  monkeypatch.setattr(tc, "replay", replay)
  make_twin = lambda obj: obj  # the stand-in replays the object itself
  start = np.zeros(3)
  size, impulse = outcome_at(x_world)
  world_rest, world_impulse = np.array([size, 0.0, 0.0]), np.array([impulse, 0.0])
  first = tc.poke_evidence(make_twin, prior, None, start, world_rest, world_impulse, 1.0, 1e-4)
  once = tc.calibrate(prior, [first])
  cal, evidence = tc.relinearised(make_twin, prior, [first], rounds=4)
  true_mu, true_mass = np.exp(x_world)
  assert abs(once.mu_d / true_mu - 1) > 0.02  # the far linearisation's bias
  assert cal.mu_d == pytest.approx(true_mu, rel=RELINEARISED_TOLERANCE)
  assert cal.mass == pytest.approx(true_mass, rel=RELINEARISED_TOLERANCE)
  assert np.max(np.abs(evidence[0].at - np.log([cal.mu_d, cal.mass]))) <= tc.FD_STEP


def test_a_poke_that_measures_nothing_gives_no_evidence(monkeypatch):
  prior = TABLE_I["box1"]
  monkeypatch.setattr(tc, "replay",
                      lambda twin, motion, start: (start, np.zeros(2), math.nan, False))
  start = np.zeros(3)
  assert tc.poke_evidence(lambda o: o, prior, None, start, start, np.zeros(2), 1.0, 1e-4) is None
  moved, impulse = np.array([0.1, 0.0, 0.0]), np.array([0.1, 0.0])
  # The world's poke moved, but the twin's tool never touched.
  assert tc.poke_evidence(lambda o: o, prior, None, start, moved, impulse, 1.0, 1e-4) is None
  # No measured tool speed: nothing to compare the impulse with.
  assert tc.poke_evidence(lambda o: o, prior, None, start, moved, impulse, math.nan, 1e-4) is None


def test_a_bad_prior_spread_is_refused():
  with pytest.raises(ValueError, match="prior_sd must be two finite numbers > 0"):
    tc.calibrate(TABLE_I["box1"], [], prior_sd=(0.3, -1.0))
