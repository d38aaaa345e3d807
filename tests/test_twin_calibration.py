"""twin_calibration: the pooled least squares against closed forms, and its
relinearisation against a nonlinear stand-in for the twin."""

import math

import numpy as np
import pytest

from jaxpoke import TABLE_I
from jaxpoke.sim import twin_calibration as tc

LINEAR_TOLERANCE = 1e-3  # relative: exact up to the prior's pull (sd 1e3 here)
RELINEARISED_TOLERANCE = 0.01  # relative, a nonlinear twin after relinearising
# The twin's sensitivities on Box 1 (rows: log J/V, log size/V^2, log duration;
# columns: log mu_d, log mass, log tool time constant), roughly as measured.
SENSITIVITIES = np.array([[0.17, 1.03, -0.2], [-0.75, 0.15, 0.3], [0.05, 0.3, 0.6]])


def test_slide_size_adds_the_turn_at_the_gyration_radius():
  assert tc.slide_size([0, 0, 0], [0.03, 0.04, 0.0], 0.1) == pytest.approx(0.05)
  assert tc.slide_size([0, 0, 3.0], [0, 0, 3.0 + 0.5], 0.1) == pytest.approx(0.05)
  # A turn across +-pi is the short way round.
  assert tc.slide_size([0, 0, 3.1], [0, 0, -3.1], 1.0) == pytest.approx(2 * math.pi - 6.2)


def _evidence(f, x_world, x_twin, step=tc.FD_STEP, sd=0.02):
  """Evidence of outcome function f(x) (3,) for a world at x_world, replayed at x_twin."""
  base = f(x_twin)
  jac = np.column_stack([(f(x_twin + step * np.eye(3)[k]) - base) / step for k in range(3)])
  return tc.PokeEvidence(f(x_world), base, np.asarray(x_twin, float), jac, np.full(3, sd))


def test_linear_outcomes_give_the_world_exactly():
  prior = tc.Belief(TABLE_I["box1"])
  x0 = prior.log_parameters()
  x_world = x0 + np.array([0.2, -0.1, 0.3])
  f = lambda x: SENSITIVITIES @ x + np.array([-1.7, -2.0, -3.5])
  evidence = [_evidence(f, x_world, x0), _evidence(f, x_world, x0 + [0.1, 0.0, 0.0])]
  cal = tc.calibrate(prior, evidence, prior_sd=(1e3, 1e3, 1e3))
  assert cal.mu_d == pytest.approx(math.exp(x_world[0]), rel=LINEAR_TOLERANCE)
  assert cal.mass == pytest.approx(math.exp(x_world[1]), rel=LINEAR_TOLERANCE)
  assert cal.tool_time_constant == pytest.approx(math.exp(x_world[2]), rel=LINEAR_TOLERANCE)
  assert cal.pokes == 2
  # With no evidence the prior itself comes back, with the prior's spread.
  alone = tc.calibrate(prior, [])
  assert alone.mu_d == pytest.approx(float(prior.obj.mu_d))
  assert alone.mu_d_se == pytest.approx(tc.PRIOR_SD[0] * float(prior.obj.mu_d))
  assert alone.tool_time_constant == pytest.approx(tc.TOOL_TIME_CONSTANT)


def test_an_outcome_that_measures_nothing_leaves_its_parameter_to_the_rest():
  # A push held to the end of the window has no duration (sd inf): the tool
  # contact is then what the prior says, mu_d and mass still the world's.
  prior = tc.Belief(TABLE_I["box1"])
  x0 = prior.log_parameters()
  f = lambda x: SENSITIVITIES @ x
  x_world = x0 + np.array([0.2, -0.1, 0.0])
  e = _evidence(f, x_world, x0)
  e = e._replace(sd=np.array([0.02, 0.02, math.inf]))
  cal = tc.calibrate(prior, [e], prior_sd=(1e3, 1e3, 1e-6))
  assert cal.mu_d == pytest.approx(math.exp(x_world[0]), rel=LINEAR_TOLERANCE)
  assert cal.mass == pytest.approx(math.exp(x_world[1]), rel=LINEAR_TOLERANCE)


def test_standard_errors_follow_the_evidence_sd():
  prior = tc.Belief(TABLE_I["box1"])
  x0 = prior.log_parameters()
  f = lambda x: np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ x
  one = tc.calibrate(prior, [_evidence(f, x0, x0, sd=0.02)], prior_sd=(1e3, 1e3, 1e3))
  assert one.mu_d_se / one.mu_d == pytest.approx(0.02, rel=1e-3)
  assert one.mass_se / one.mass == pytest.approx(0.02, rel=1e-3)
  assert one.tool_time_constant_se / one.tool_time_constant == pytest.approx(0.02, rel=1e-3)


def test_relinearising_removes_the_bias_of_a_far_linearisation(monkeypatch):
  # A twin whose outcomes are curved in log space: replayed only at the
  # prior, the estimate is biased; replayed again at the estimate, it is not.
  prior = tc.Belief(TABLE_I["box1"])
  x_world = prior.log_parameters() + np.log([1.3, 0.87, 1.4])

  def outcomes_at(x):
    d = x - x_world
    curved = np.array([1.5 * d[0] ** 2, 1.0 * d[1] ** 2, 0.8 * d[2] ** 2])
    return SENSITIVITIES @ x + curved + np.array([0.0, 0.0, -1.0])  # a 25 ms contact

  def replay(twin, motion, start):  # the stand-in replays the belief itself
    log_impulse, log_size, log_duration = outcomes_at(twin.log_parameters())
    rest = np.array([start[0] + math.exp(log_size), start[1], start[2]])
    return tc.Replay(rest, np.array([math.exp(log_impulse), 0.0]), 1.0,
                     math.exp(log_duration), True)

  monkeypatch.setattr(tc, "replay", replay)
  make_twin = lambda belief: belief
  start = np.zeros(3)
  log_impulse, log_size, log_duration = outcomes_at(x_world)
  world = (np.array([math.exp(log_size), 0.0, 0.0]), np.array([math.exp(log_impulse), 0.0]),
           1.0, math.exp(log_duration))
  assert math.exp(log_duration) < 0.06  # inside the impact window: it counts
  first = tc.poke_evidence(make_twin, prior, None, start, *world, 1e-4)
  flat = (1e3, 1e3, 1e3)  # no prior pull: the data alone
  once = tc.calibrate(prior, [first], prior_sd=flat)
  cal, evidence = tc.relinearised(make_twin, prior, [first], rounds=6, tolerance=0.02,
                                  prior_sd=flat)
  truth = np.exp(x_world)
  assert abs(once.mu_d / truth[0] - 1) > 0.02  # the far linearisation's bias
  assert cal.mu_d == pytest.approx(truth[0], rel=RELINEARISED_TOLERANCE)
  assert cal.mass == pytest.approx(truth[1], rel=RELINEARISED_TOLERANCE)
  assert cal.tool_time_constant == pytest.approx(truth[2], rel=RELINEARISED_TOLERANCE)
  here = tc.calibrated_belief(prior, cal).log_parameters()
  assert np.max(np.abs(evidence[0].at - here)) <= 0.02


def test_a_poke_that_measures_nothing_gives_no_evidence(monkeypatch):
  prior = tc.Belief(TABLE_I["box1"])
  monkeypatch.setattr(tc, "replay", lambda twin, motion, start: tc.Replay(
    start, np.zeros(2), math.nan, math.nan, False))
  start = np.zeros(3)
  none = lambda *world: tc.poke_evidence(lambda b: b, prior, None, start, *world, 1e-4)
  assert none(start, np.zeros(2), 1.0, 0.03) is None  # the world's object never moved
  moved, impulse = np.array([0.1, 0.0, 0.0]), np.array([0.1, 0.0])
  assert none(moved, impulse, 1.0, 0.03) is None  # the twin's tool never touched
  assert none(moved, impulse, math.nan, 0.03) is None  # no tool speed to compare with


def test_the_belief_moves_with_its_object_and_tool():
  prior = tc.Belief(TABLE_I["box3"])
  moved = tc.moved(prior, prior.log_parameters() + np.log([1.2, 0.9, 0.5]))
  assert float(moved.obj.mu_d) == pytest.approx(1.2 * float(prior.obj.mu_d), rel=1e-6)
  assert float(moved.obj.mass) == pytest.approx(0.9 * float(prior.obj.mass), rel=1e-6)
  assert float(moved.obj.inertia) == pytest.approx(0.9 * float(prior.obj.inertia), rel=1e-6)
  assert moved.tool_solref == pytest.approx((0.5 * tc.TOOL_TIME_CONSTANT, 1.0))


def test_a_bad_prior_spread_is_refused():
  with pytest.raises(ValueError, match="prior_sd must be 3 finite numbers > 0"):
    tc.calibrate(tc.Belief(TABLE_I["box1"]), [], prior_sd=(0.3, -1.0, 0.4))
