"""twin_calibration: the pooled least squares against closed forms, its
relinearisation against a nonlinear stand-in for the twin, and the belief's
support spread and CoM shift."""

import math

import numpy as np
import pytest

from jaxpoke import TABLE_I
from jaxpoke.sim import twin_calibration as tc

LINEAR_TOLERANCE = 1e-3  # relative: exact up to the prior's pull (sd 1e3 here)
RELINEARISED_TOLERANCE = 0.01  # relative, a nonlinear twin after relinearising
FLAT = (1e3,) * tc.NUM_PARAMETERS  # no prior pull: the data alone
# The twin's sensitivities on Box 1, roughly as measured: rows log J/V, log
# size/V^2, log duration, rotation share, heading; columns log mu_d, log
# mass, log tool time constant, log spread, CoM shift x, y [m].
SENSITIVITIES = np.array([
  [0.17, 1.03, -0.2, 0.0, 0.0, 0.0],
  [-0.75, 0.15, 0.3, 0.1, 0.0, 2.0],
  [0.05, 0.3, 0.6, 0.0, 0.0, 0.0],
  [0.02, 0.0, 0.0, -0.4, 4.0, -15.0],
  [0.0, 0.0, 0.0, 0.05, -12.0, 3.0],
])


def test_slide_size_adds_the_turn_at_the_gyration_radius():
  assert tc.slide_size([0, 0, 0], [0.03, 0.04, 0.0], 0.1) == pytest.approx(0.05)
  assert tc.slide_size([0, 0, 3.0], [0, 0, 3.0 + 0.5], 0.1) == pytest.approx(0.05)
  # A turn across +-pi is the short way round.
  assert tc.slide_size([0, 0, 3.1], [0, 0, -3.1], 1.0) == pytest.approx(2 * math.pi - 6.2)


def test_outcomes_read_the_rotation_share_and_heading_in_the_start_frame():
  obj = TABLE_I["box1"]
  k = math.sqrt(float(obj.inertia) / float(obj.mass))
  start = np.array([0.5, 0.1, math.pi / 2])
  # 30 mm along the body's y axis (world -x at theta = pi/2), turning by 0.2 rad.
  rest = start + np.array([-0.03, 0.0, 0.2])
  y = tc.outcome(obj, start, rest, np.array([0.1, 0.0]), 0.5, 0.02)
  assert y[3] == pytest.approx(math.atan2(0.2 * k, 0.03))
  assert y[4] == pytest.approx(math.pi / 2)
  assert y[1] == pytest.approx(math.log(math.hypot(0.03, 0.2 * k) / 0.25))


def test_the_seen_and_belief_frames_are_a_body_frame_shift():
  pose = np.array([0.4, -0.1, math.pi / 2])
  shift = (0.01, 0.0)
  np.testing.assert_allclose(tc.to_belief_frame(pose, shift), [0.4, -0.09, math.pi / 2])
  np.testing.assert_allclose(tc.to_seen_frame(tc.to_belief_frame(pose, shift), shift), pose)


def _evidence(f, x_world, x_twin, free, sd=0.02):
  """Evidence of outcome function f(x) for a world at x_world, replayed at x_twin."""
  base = f(x_twin)
  jac = np.zeros((len(base), tc.NUM_PARAMETERS))
  for k in np.flatnonzero(free):
    step = tc.FD_STEPS[k] * np.eye(tc.NUM_PARAMETERS)[k]
    jac[:, k] = (f(x_twin + step) - base) / tc.FD_STEPS[k]
  return tc.PokeEvidence(f(x_world), base, np.asarray(x_twin, float), jac,
                         np.full(len(base), sd))


def test_linear_outcomes_give_the_world_exactly():
  prior = tc.Belief(TABLE_I["box1"])
  free = prior.free()
  assert free.all()  # a box on its corners: its spread and CoM are identified too
  x0 = prior.log_parameters()
  x_world = x0 + np.array([0.2, -0.1, 0.3, -0.4, 0.006, -0.004])
  # Two pokes in other directions: each sees the CoM's shift along other axes.
  f = lambda x: SENSITIVITIES @ x + np.array([-1.7, -2.0, -3.5, 0.1, 0.0])
  g = lambda x: SENSITIVITIES[:, [0, 1, 2, 3, 5, 4]] @ x + np.array([-1.5, -2.2, -3.4, 0.0, 0.2])
  evidence = [_evidence(f, x_world, x0, free),
              _evidence(g, x_world, x0 + [0.1, 0, 0, 0, 0.002, 0], free)]
  cal = tc.calibrate(prior, evidence, prior_sd=FLAT)
  np.testing.assert_allclose(cal.parameters(), x_world, atol=LINEAR_TOLERANCE)
  assert cal.pokes == 2
  here = tc.calibrated_belief(prior, cal)
  assert here.support_spread == pytest.approx(math.exp(-0.4), rel=LINEAR_TOLERANCE)
  np.testing.assert_allclose(here.com_shift, (0.006, -0.004), atol=1e-6)
  # With no evidence the prior itself comes back, with the prior's spread.
  alone = tc.calibrate(prior, [])
  assert alone.mu_d == pytest.approx(float(prior.obj.mu_d))
  assert alone.mu_d_se == pytest.approx(tc.PRIOR_SD[0] * float(prior.obj.mu_d))
  assert alone.tool_time_constant == pytest.approx(tc.TOOL_TIME_CONSTANT)
  assert alone.com_shift == (0.0, 0.0) and alone.com_shift_se[0] == pytest.approx(tc.PRIOR_SD[4])


def test_without_structure_the_support_and_com_stay_the_priors():
  prior = tc.Belief(TABLE_I["box1"], structure=False)
  free = prior.free()
  np.testing.assert_array_equal(free, [True, True, True, False, False, False])
  x0 = prior.log_parameters()
  x_world = x0 + np.array([0.2, -0.1, 0.3, 0.0, 0.0, 0.0])
  f = lambda x: SENSITIVITIES @ x
  cal = tc.calibrate(prior, [_evidence(f, x_world, x0, free)], prior_sd=FLAT)
  np.testing.assert_allclose(cal.parameters(), x_world, atol=LINEAR_TOLERANCE)
  assert cal.support_spread == 1.0 and math.isnan(cal.support_spread_se)
  # A cylinder's rim is MuJoCo's own contact: its spread is not identified, its CoM is.
  np.testing.assert_array_equal(tc.Belief(TABLE_I["cylinder"]).free(),
                                [True, True, True, False, True, True])


def test_an_outcome_that_measures_nothing_leaves_its_parameter_to_the_rest():
  # A push held to the end of the window has no duration (sd inf): the tool
  # contact is then what the prior says, the rest still the world's.
  prior = tc.Belief(TABLE_I["box1"])
  x0 = prior.log_parameters()
  f = lambda x: SENSITIVITIES @ x
  g = lambda x: SENSITIVITIES[:, [0, 1, 2, 3, 5, 4]] @ x
  x_world = x0 + np.array([0.2, -0.1, 0.0, -0.2, 0.003, 0.002])
  held = np.array([0.02, 0.02, math.inf, 0.02, 0.02])
  evidence = [_evidence(h, x_world, x0, prior.free())._replace(sd=held) for h in (f, g)]
  sd = list(FLAT)
  sd[2] = 1e-6
  cal = tc.calibrate(prior, evidence, prior_sd=tuple(sd))
  np.testing.assert_allclose(cal.parameters(), x_world, atol=LINEAR_TOLERANCE)


def test_standard_errors_follow_the_evidence_sd():
  prior = tc.Belief(TABLE_I["box1"], structure=False)
  x0 = prior.log_parameters()
  f = lambda x: np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ x[:3]
  one = tc.calibrate(prior, [_evidence(f, x0, x0, prior.free(), sd=0.02)], prior_sd=FLAT)
  assert one.mu_d_se / one.mu_d == pytest.approx(0.02, rel=1e-3)
  assert one.mass_se / one.mass == pytest.approx(0.02, rel=1e-3)
  assert one.tool_time_constant_se / one.tool_time_constant == pytest.approx(0.02, rel=1e-3)


def test_the_slide_size_sd_is_what_the_evidence_leaves_of_the_size():
  # One poke with as many outcomes as parameters, no prior pull: the
  # parameters are known only through the mix the outcomes measure, each
  # to its sd, so the size's sd is the measurement's own (0.02), though
  # mu_d alone is known worse (0.029).
  prior = tc.Belief(TABLE_I["box1"], structure=False)
  x0 = prior.log_parameters()
  mix = SENSITIVITIES[:3, :3]
  f = lambda x: mix @ x[:3]
  cal = tc.calibrate(prior, [_evidence(f, x0 + [0.2, -0.1, 0.3, 0, 0, 0], x0, prior.free())],
                     prior_sd=FLAT)
  assert cal.size_sd == pytest.approx(0.02, rel=1e-3)
  assert cal.mu_d_se / cal.mu_d > 1.3 * cal.size_sd
  # Without a poke there is no slide to speak of.
  assert math.isnan(tc.calibrate(prior, []).size_sd)
  # The closed form: g C g for the size row g and a covariance C.
  e = _evidence(f, x0, x0, prior.free())
  cov = np.diag([0.01, 0.04, 0.09])
  g = mix[1]
  assert tc.slide_size_sd(e, cov, prior.free()) == pytest.approx(math.sqrt(g @ cov @ g))


def _rest_for(y, start, gyration):
  """The rest pose (seen frame) whose outcomes (tool speed 1) are y's size,
  rotation share and heading."""
  size, share, heading = math.exp(y[1]), y[3], y[4]
  distance, turn = size * math.cos(share), size * math.sin(share) / gyration
  travel = tc.rotation(start[2]) @ (distance * np.array([math.cos(heading), math.sin(heading)]))
  return np.array([start[0] + travel[0], start[1] + travel[1], start[2] + turn])


def _box1_stand_in():
  """(prior Belief, gyration radius [m], prior parameters, start pose) of the
  stand-in twins below: Box 1 at its prior, poked from (0.5, 0, 0.4)."""
  prior = tc.Belief(TABLE_I["box1"])
  obj = prior.obj
  gyration = math.sqrt(float(obj.inertia) / float(obj.mass))
  return prior, gyration, prior.log_parameters(), np.array([0.5, 0.0, 0.4])


def test_relinearising_removes_the_bias_of_a_far_linearisation(monkeypatch):
  # A twin whose outcomes are curved in its parameters: replayed only at the
  # prior, the estimate is biased; replayed again at the estimate, it is not.
  # The stand-in plays in the belief's CoM frame, as the twin does.
  prior, gyration, x0, start = _box1_stand_in()
  x_world = x0 + np.array([*np.log([1.3, 0.87, 1.4, 0.7]), 0.004, -0.003])
  offset = np.array([-1.7, -2.0, -3.5, 0.3, 0.2])
  # Two pokes ("motions" 0 and 1) that see the CoM's shift along other axes.
  sensitivities = (SENSITIVITIES, SENSITIVITIES[:, [0, 1, 2, 3, 5, 4]])

  def outcomes_at(x, motion):
    d = x - x_world
    curved = np.array([1.5 * d[0] ** 2, 1.0 * d[1] ** 2, 0.8 * d[2] ** 2, 0.5 * d[3] ** 2,
                       300.0 * d[4] ** 2])
    return sensitivities[motion] @ x + curved + offset

  def replay(twin, motion, start_b, robot_start=None):  # the stand-in replays the belief itself
    y = outcomes_at(twin.log_parameters(), motion)
    start = tc.to_seen_frame(start_b, twin.com_shift)
    rest = tc.to_belief_frame(_rest_for(y, start, gyration), twin.com_shift)
    return tc.Replay(rest, np.array([math.exp(y[0]), 0.0]), 1.0, math.exp(y[2]), True)

  monkeypatch.setattr(tc, "replay", replay)
  make_twin = lambda belief: belief
  pokes = []
  for motion in (0, 1):
    y = outcomes_at(x_world, motion)
    assert math.exp(y[2]) < 0.06  # inside the impact window: it counts
    world = (_rest_for(y, start, gyration), np.array([math.exp(y[0]), 0.0]), 1.0,
             math.exp(y[2]))
    pokes.append(tc.poke_evidence(make_twin, prior, motion, start, *world, 1e-4, 1e-4))
  once = tc.calibrate(prior, pokes, prior_sd=FLAT)
  cal, evidence = tc.relinearised(make_twin, prior, pokes, rounds=8, prior_sd=FLAT,
                                  tolerance=np.array([0.02] * 4 + [2e-4] * 2))
  assert abs(once.mu_d / math.exp(x_world[0]) - 1) > 0.02  # the far linearisation's bias
  np.testing.assert_allclose(cal.parameters()[:4], x_world[:4], atol=RELINEARISED_TOLERANCE)
  np.testing.assert_allclose(cal.parameters()[4:], x_world[4:], atol=3e-4)
  here = tc.calibrated_belief(prior, cal).log_parameters()
  assert np.max(np.abs(evidence[0].at - here)[:4]) <= 0.02


def test_the_duration_row_ignores_the_ticks_a_spread_or_com_step_moves(monkeypatch):
  # The tactile duration is counted in 1 ms ticks: a stand-in twin whose
  # duration jumps a whole tick at the spread's and the CoM's steps (and
  # moves smoothly with the mass and the tool contact) gives a duration row
  # with the mass and tool columns only.
  prior, gyration, x0, start = _box1_stand_in()

  def replay(twin, motion, start_b, robot_start=None):
    d = twin.log_parameters() - x0
    y = SENSITIVITIES @ d + np.array([-1.7, -2.0, -3.5, 0.3, 0.2])
    ticks = 30 + np.any(np.abs(d[3:]) > 0)  # one tick more at a structure step
    duration = ticks * 1e-3 * math.exp(0.3 * d[1] + 0.6 * d[2])
    rest = tc.to_belief_frame(_rest_for(y, start, gyration), twin.com_shift)
    return tc.Replay(rest, np.array([math.exp(y[0]), 0.0]), 1.0, duration, True)

  monkeypatch.setattr(tc, "replay", replay)
  world = replay(prior, None, start)
  evidence = tc.poke_evidence(lambda b: b, prior, None, start,
                              tc.to_seen_frame(world.rest, prior.com_shift), world.impulse,
                              1.0, world.duration, 1e-4, 1e-4)
  np.testing.assert_allclose(evidence.jacobian[2, 1:3], [0.3, 0.6], rtol=1e-6)
  np.testing.assert_array_equal(evidence.jacobian[2, 3:], 0.0)
  np.testing.assert_allclose(evidence.jacobian[3, 4:], SENSITIVITIES[3, 4:], rtol=1e-6)


def test_a_poke_that_measures_nothing_gives_no_evidence(monkeypatch):
  prior = tc.Belief(TABLE_I["box1"])
  monkeypatch.setattr(tc, "replay", lambda twin, motion, start, robot_start=None: tc.Replay(
    start, np.zeros(2), math.nan, math.nan, False))
  start = np.zeros(3)
  none = lambda *world: tc.poke_evidence(lambda b: b, prior, None, start, *world, 1e-4)
  assert none(start, np.zeros(2), 1.0, 0.03) is None  # the world's object never moved
  moved, impulse = np.array([0.1, 0.0, 0.0]), np.array([0.1, 0.0])
  assert none(moved, impulse, 1.0, 0.03) is None  # the twin's tool never touched
  assert none(moved, impulse, math.nan, 0.03) is None  # no tool speed to compare with


def test_the_belief_moves_with_its_object_and_tool():
  prior = tc.Belief(TABLE_I["box3"])
  x = prior.log_parameters() + np.array([*np.log([1.2, 0.9, 0.5, 1.0]), 0.0, 0.0])
  moved = tc.moved(prior, x)
  assert float(moved.obj.mu_d) == pytest.approx(1.2 * float(prior.obj.mu_d), rel=1e-6)
  assert float(moved.obj.mass) == pytest.approx(0.9 * float(prior.obj.mass), rel=1e-6)
  assert float(moved.obj.inertia) == pytest.approx(0.9 * float(prior.obj.inertia), rel=1e-6)
  assert moved.tool_solref == pytest.approx((0.5 * tc.TOOL_TIME_CONSTANT, 1.0))
  assert moved.obj.support == prior.obj.support  # spread 1, no shift: the prior's corners


def test_the_belief_draws_its_support_in_and_moves_its_com():
  prior = tc.Belief(TABLE_I["box3"])
  base = prior.obj
  x = prior.log_parameters() + np.array([0.0, 0.0, 0.0, math.log(0.6), 0.005, -0.002])
  moved = tc.moved(prior, x)
  assert moved.support_spread == pytest.approx(0.6) and moved.com_shift == (0.005, -0.002)
  np.testing.assert_allclose(moved.obj.com_offset, np.asarray(base.com_offset) + [0.005, -0.002],
                             atol=1e-9)
  # Support points at 0.6 of the corners' distance from the geometric centre,
  # in balance about the new CoM; the outline is the prior's, about the new CoM.
  about_centre = np.asarray(moved.obj.support_points) - np.asarray(moved.obj.geometric_centre)
  np.testing.assert_allclose(about_centre, 0.6 * (np.asarray(base.support_points)
                                                  - np.asarray(base.geometric_centre)), atol=1e-7)
  np.testing.assert_allclose(np.asarray(moved.obj.support_weights) @ np.asarray(
    moved.obj.support_points), 0.0, atol=1e-7)
  np.testing.assert_allclose(np.asarray(moved.obj.contour) - np.asarray(moved.obj.geometric_centre),
                             np.asarray(base.contour) - np.asarray(base.geometric_centre), atol=1e-7)
  assert moved.obj.support == "points"  # the scene stands it on feet
  # The calibration's ranges: no spread beyond SPREAD_RANGE, no CoM off the footprint.
  far = tc.moved(prior, x + np.array([0, 0, 0, -5.0, 1.0, 0]))
  assert far.support_spread == pytest.approx(tc.SPREAD_RANGE[0])
  assert far.com_shift[0] == pytest.approx(tc.MAX_COM_SHIFT * float(base.size[0]) / 2)


def test_a_bad_prior_spread_is_refused():
  with pytest.raises(ValueError, match="prior_sd must be 6 finite numbers > 0"):
    tc.calibrate(tc.Belief(TABLE_I["box1"]), [], prior_sd=(0.3, -1.0, 0.4, 0.3, 0.006, 0.006))


def test_the_spin_is_the_slope_of_the_early_frames_through_the_start():
  # Frames of a steady 1.5 rad/s turn from a start at 3.0 rad, taken at 30 Hz
  # from 0.1 s before contact: the turn crosses +-pi and is unwrapped; the
  # frames before contact and after SPIN_WINDOW do not count.
  t_contact, rate = 2.0, 1.5
  times = t_contact - 0.1 + np.arange(20) / 30.0
  angle = 3.0 + rate * np.clip(times - t_contact, 0.0, None)
  track = np.column_stack([times, np.zeros((20, 2)), (angle + math.pi) % (2 * math.pi) - math.pi])
  tau, turns = tc.spin_frames(track, t_contact, 3.0)
  assert np.all((tau > 0) & (tau <= tc.SPIN_WINDOW + 1e-9)) and len(tau) == 6
  np.testing.assert_allclose(turns, rate * tau, atol=1e-12)
  assert tc.spin_rate(tau, turns) == pytest.approx(rate)
  # The slope through the start: sum(t * turn) / sum(t^2), not a free line.
  assert tc.spin_rate([1.0, 2.0], [1.0, 1.0]) == pytest.approx(3.0 / 5.0)
  assert math.isnan(tc.spin_rate([], []))


def test_the_spin_row_reads_the_twin_at_the_worlds_frame_times(monkeypatch):
  # A stand-in twin whose turn after contact is rate * t with rate linear in
  # the CoM's y shift: the world's frames (noise-free) give its rate, the
  # evidence's spin row is rate / |J| and its jacobian the rate's slope / |J|.
  prior, gyration, x0, start = _box1_stand_in()
  j, slope = 0.2, 200.0  # [N s]; [rad/s per m of CoM shift]
  rate_at = lambda x: 2.0 + slope * (x[5] - x0[5])

  def replay(twin, motion, start_b, robot_start=None):
    x = twin.log_parameters()
    y = SENSITIVITIES @ (x - x0) + np.array([-1.7, -2.0, -3.5, 0.3, 0.2])
    rest = tc.to_belief_frame(_rest_for(y, start, gyration), twin.com_shift)
    t = np.arange(-0.05, 0.5, 1e-3)
    turn = np.stack([t, rate_at(x) * np.clip(t, 0.0, None)])
    return tc.Replay(rest, np.array([j, 0.0]), 1.0, 0.03, True, turn)

  monkeypatch.setattr(tc, "replay", replay)
  x_world = x0 + np.array([0, 0, 0, 0, 0, 0.004])
  world = replay(tc.moved(prior, x_world), None, start)
  t_contact = 1.234  # the world's clock differs from the twin's
  frames = t_contact - 0.1 + np.arange(12) / 30.0
  track = np.column_stack([frames, np.zeros((12, 2)),
                           start[2] + rate_at(x_world) * np.clip(frames - t_contact, 0, None)])
  rest = tc.to_seen_frame(world.rest, (0.0, 0.004))
  evidence = tc.poke_evidence(lambda b: b, prior, None, start, rest, world.impulse, 1.0, 0.03,
                              1e-4, 1e-4, None, track, t_contact, 0.01)
  assert evidence.world[5] == pytest.approx(rate_at(x_world) / j)
  assert evidence.twin[5] == pytest.approx(2.0 / j)
  np.testing.assert_allclose(evidence.jacobian[5], [0, 0, 0, 0, 0, slope / j], atol=1e-6)
  tau = (frames - t_contact)[(frames > t_contact) & (frames <= t_contact + tc.SPIN_WINDOW)]
  frame_sd = 0.01 / math.sqrt(tau @ tau) / j
  assert evidence.sd[5] == pytest.approx(math.hypot(
    frame_sd, tc.REPEAT_LEVER * slope / j, tc.REPEAT_SCATTER * evidence.world[5]))
  # Without the camera's frames the spin measures nothing.
  blind = tc.poke_evidence(lambda b: b, prior, None, start, rest, world.impulse, 1.0, 0.03,
                           1e-4, 1e-4)
  assert blind.sd[5] == math.inf and blind.jacobian[5].tolist() == [0.0] * tc.NUM_PARAMETERS


def test_a_poke_the_twin_cannot_play_is_left_out(monkeypatch):
  # Two pokes the twin explains and, between them, one whose angles are 25
  # sd from anything the parameters give: it is left out (with its residual),
  # and the estimate is the two good pokes' alone.
  prior = tc.Belief(TABLE_I["box1"])
  x0, free = prior.log_parameters(), prior.free()
  x_world = x0 + np.array([0.2, -0.1, 0.1, -0.2, 0.003, 0.002])
  f = lambda x: SENSITIVITIES @ x
  g = lambda x: SENSITIVITIES[:, [0, 1, 2, 3, 5, 4]] @ x
  pokes = {"first": _evidence(f, x_world, x0, free)._replace(poke=("first",)),
           "last": _evidence(g, x_world, x0, free)._replace(poke=("last",))}
  pokes["odd"] = pokes["first"]._replace(world=pokes["first"].world + [0, 0, 0, 0.5, -0.5],
                                         poke=("odd",))
  monkeypatch.setattr(tc, "poke_evidence", lambda make_twin, belief, name: pokes[name])
  online = tc.OnlineCalibration(prior, lambda belief: belief)
  for tag, name in enumerate(("first", "odd", "last")):
    online.add(tag, name)
    online.settle()
  ((tag, rms),) = online.left_out
  assert tag == 1 and rms > tc.OUTLIER_RMS
  alone, _ = tc.relinearised(lambda belief: belief, prior, [pokes["first"], pokes["last"]])
  np.testing.assert_allclose(online.calibration.parameters(), alone.parameters(), atol=1e-12)
  assert online.calibration.pokes == 2
  # The good pokes themselves sit well inside the gate at the estimate.
  assert all(tc.residual_rms(e, online.calibration, free) < 1.0 for e in online.evidence)
