"""fit_slide_tracks against closed forms and the coupled model's own slides."""

import math

import numpy as np
import pytest

from jaxpoke import TABLE_I, friction
from jaxpoke.identification.track import MAX_FRAMES, SlideTrack, fit_slide_tracks, slide_track
from jaxpoke.impact import impulse_to_twist
from jaxpoke.objects import GRAVITY
from jaxpoke.sim.world import scaled_object

CAMERA_RATE = 30.0  # [Hz]
NOISE = np.array([0.002, 0.002, 0.01])  # [m, m, rad] per frame, as the episode's camera
NOISELESS_TOLERANCE = 0.02  # relative, from exact frames (the model's path is RK4 in log time)
NOISY_TOLERANCE = 0.05  # relative, from two noisy slides


def _frame_times(duration, rng):
  return np.arange(-0.1, duration + 0.6, 1 / CAMERA_RATE) + rng.uniform(0, 1 / CAMERA_RATE)


def _model_track(world, point, impulse, rng, noise=0.0):
  """Frames of the coupled model's slide of `world` (the reference path)."""
  t, pose, _ = friction.slide_trajectory(world, impulse_to_twist(world, point, impulse))
  t, pose = np.asarray(t), np.asarray(pose)
  times = _frame_times(t[-1], rng)
  disp = np.stack([np.interp(times, t, pose[:, k]) for k in range(3)], -1)
  return SlideTrack(np.asarray(point, float), np.asarray(impulse, float), times,
                    disp + noise * rng.normal(size=disp.shape) * NOISE)


def _pokes(obj, rng, n):
  out = []
  for _ in range(n):
    point = np.asarray(obj.contour[rng.integers(len(obj.contour))], float) * 0.95
    direction = -point / np.linalg.norm(point) + rng.normal(0, 0.4, 2)
    out.append((point, direction / np.linalg.norm(direction) * float(obj.mass) * 0.9))
  return out


def test_a_straight_slide_gives_mu_d_and_mass_of_the_closed_form():
  # Box 1 hit through its CoM slides straight: with the push's force centroid
  # t_c after contact onset and friction from the onset, x(t) = (J (t - t_c)
  # - mu m g (t^2 - t_c^2) / 2) / m from t_c until it stops at J / (mu m g)
  # (to O(t_c^2)). The track is built from that, not the model.
  belief = TABLE_I["box1"]
  world = scaled_object(belief, mu_d=1.25, mass=0.88)
  mu, m = float(world.mu_d), float(world.mass)
  rng = np.random.default_rng(0)
  tracks = []
  for j, t_c in ((0.8, 0.0), (1.1, 0.01)):
    impulse = np.array([j * float(belief.mass), 0.0])
    v = impulse[0] / m
    stop = v / (mu * GRAVITY)
    times = _frame_times(stop, rng)
    t = np.clip(times, t_c, stop)
    x = np.where(times < t_c, 0.0, v * (t - t_c) - 0.5 * mu * GRAVITY * (t**2 - t_c**2))
    point = np.array([-float(belief.contour[:, 0].max()), 0.0])
    tracks.append(SlideTrack(point, impulse, times, np.column_stack([x, 0 * x, 0 * x]), t_c))
  fit = fit_slide_tracks(belief, tracks)
  assert fit.mu_d == pytest.approx(mu, rel=NOISELESS_TOLERANCE)
  assert fit.mass == pytest.approx(m, rel=NOISELESS_TOLERANCE)
  assert fit.residual_rms < 0.5


@pytest.mark.parametrize("name", ["box1", "cylinder", "prism"])
def test_noisy_tracks_separate_mu_d_from_mass(name):
  # The rest poses alone would give mu_d (m_world / m_belief)^2, 1.2 * 0.9^2
  # = 0.97 of the belief's: the slides' durations put it at 1.2.
  belief = TABLE_I[name]
  world = scaled_object(belief, mu_d=1.2, mass=0.9)
  rng = np.random.default_rng(1)
  tracks = [_model_track(world, p, j, rng, noise=1.0) for p, j in _pokes(belief, rng, 2)]
  fit = fit_slide_tracks(belief, tracks)
  assert fit.mu_d == pytest.approx(float(world.mu_d), rel=NOISY_TOLERANCE)
  assert fit.mass == pytest.approx(float(world.mass), rel=NOISY_TOLERANCE)
  # The standard errors are honest: the truth within 3 of them.
  assert abs(fit.mu_d - float(world.mu_d)) < 3 * fit.mu_d_se
  assert abs(fit.mass - float(world.mass)) < 3 * fit.mass_se
  assert 0.7 < fit.residual_rms < 1.3  # the camera's own noise
  assert fit.pokes == 2 and fit.frames == sum(len(t.times) for t in tracks)


def test_the_belief_itself_is_found_where_the_world_is_the_belief():
  belief = TABLE_I["box3"]
  rng = np.random.default_rng(2)
  tracks = [_model_track(belief, p, j, rng) for p, j in _pokes(belief, rng, 2)]
  fit = fit_slide_tracks(belief, tracks)
  assert fit.mu_d == pytest.approx(float(belief.mu_d), rel=1e-3)
  assert fit.mass == pytest.approx(float(belief.mass), rel=1e-3)


def test_slide_track_turns_world_frames_into_the_start_body_frame():
  before = np.array([0.5, -0.2, 3.0])
  c, s = math.cos(before[2]), math.sin(before[2])
  body = np.array([[0.0, 0.0, 0.0], [0.05, 0.01, 0.2], [0.1, 0.02, 0.5]])
  world = np.column_stack([before[0] + c * body[:, 0] - s * body[:, 1],
                           before[1] + s * body[:, 0] + c * body[:, 1],
                           np.mod(before[2] + body[:, 2] + np.pi, 2 * np.pi) - np.pi])
  frames = np.column_stack([[1.0, 1.1, 1.2], world])  # the angle wraps past pi
  track = slide_track([0.01, 0.0], [0.2, 0.0], frames, before, t_contact=1.05,
                      contact_delay=0.004)
  np.testing.assert_allclose(track.displacement, body, atol=1e-12)
  np.testing.assert_allclose(track.times, [-0.05, 0.05, 0.15])
  assert track.contact_delay == 0.004


def test_frames_beyond_the_limit_are_dropped_from_the_end():
  belief = TABLE_I["box1"]
  rng = np.random.default_rng(3)
  (p, j), = _pokes(belief, rng, 1)
  track = _model_track(belief, p, j, rng)
  rest = track.displacement[-1]
  extra = MAX_FRAMES  # a long look at the rest pose
  long = SlideTrack(p, j, np.concatenate([track.times, track.times[-1] + 0.1 + np.arange(extra)]),
                    np.concatenate([track.displacement, np.tile(rest, (extra, 1))]))
  assert fit_slide_tracks(belief, [long]).frames == MAX_FRAMES


def test_bad_tracks_are_refused_with_what_is_wrong():
  belief = TABLE_I["box1"]
  good = SlideTrack(np.zeros(2), np.array([0.1, 0.0]), np.zeros(3), np.zeros((3, 3)))
  with pytest.raises(ValueError, match="at least one"):
    fit_slide_tracks(belief, [])
  with pytest.raises(ValueError, match="non-finite"):
    fit_slide_tracks(belief, [good._replace(displacement=np.full((3, 3), np.nan))])
  with pytest.raises(ValueError, match=r"\(F, 3\)"):
    fit_slide_tracks(belief, [good._replace(displacement=np.zeros((2, 3)))])
  with pytest.raises(ValueError, match="prior_sd"):
    fit_slide_tracks(belief, [good], prior_sd=(0.5, -1.0))
  with pytest.raises(ValueError, match="mu_d"):
    fit_slide_tracks(belief.replace(mu_d=belief.mu_d * np.nan), [good])
