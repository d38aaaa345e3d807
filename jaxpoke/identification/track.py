"""Friction and mass from the camera's track of each slide.

A rest pose fixes only J^2 / (mu_d m^2): an object 10% heavier than believed
slides as far as one with 20% less friction, so a fit of rest poses to the
tactile impulse with the believed mass returns mu_d (m_world / m_belief)^2,
and a controller that plans with it misses by the mass error squared. The
camera sees the slide as well: its duration, t ~ J / (mu_d m g), separates
the two. `fit_slide_tracks` fits (log mu_d, log m) to every tracked frame of
every poke with the coupled model (Levenberg-Marquardt, forward-difference
Jacobian, a Gaussian prior about the guess); the inertia scales with the
mass (the same shape, denser or lighter), the support stays the guess's.

The tool's push lasts tens of milliseconds, and the table brakes the object
while it does: a 30 ms push loses about 7% of the impulse of a 0.3-friction
slide. As `identification.model._delayed` does for rest poses, a slide whose
contact force has its centroid t_c after contact onset is the impulsive
slide started t_c earlier from a pose set back by twist * t_c (exact for a
straight slide under constant friction).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke import friction
from jaxpoke.impact import impulse_to_twist
from jaxpoke.objects import PlanarObject, check_object

MAX_FRAMES = 128  # frames kept per poke (4.3 s at 30 Hz; the latest are dropped)
MAX_POKES = 8  # pokes kept (the latest; the prior still counts)
DEFAULT_PRIOR_SD = (0.5, 0.3)  # (log mu_d, log mass): a factor ~1.6 and 30%
DEFAULT_NOISE = (0.002, 0.01)  # [m], [rad] std of one camera frame
ITERATIONS = 8
FD_STEP = 1e-3  # [log units] of the forward-difference Jacobian


class SlideTrack(NamedTuple):
  """One poke's slide as the camera saw it (body frame of the pose before).

  point: (2,) [m] contact point; impulse: (2,) [N s] the measured impulse;
  times: (F,) [s] frame times after contact onset (negative before it);
  displacement: (F, 3) [m, m, rad] each frame's pose relative to the start;
  contact_delay: [s] from contact onset to the contact force's centroid.
  """

  point: np.ndarray
  impulse: np.ndarray
  times: np.ndarray
  displacement: np.ndarray
  contact_delay: float = 0.0


class TrackFit(NamedTuple):
  """mu_d, mass [kg] and their standard errors; residual_rms in camera-noise
  units (about 1 when the model explains the track); pokes and frames used."""

  mu_d: float
  mu_d_se: float
  mass: float
  mass_se: float
  residual_rms: float
  pokes: int
  frames: int


def slide_track(point, impulse, frames, pose_before, t_contact: float,
                contact_delay: float = 0.0) -> SlideTrack:
  """A SlideTrack from world-frame camera frames (T, 4) [s, m, m, rad].

  impulse: (2,) [N s] body frame; pose_before: (3,) the observed world pose
  before the poke; t_contact [s]: contact onset; contact_delay [s]: onset to
  the force's centroid. Angles are unwrapped along the track (a slide may
  spin past pi).
  """
  frames = np.asarray(frames, float).reshape(-1, 4)
  pose_before = np.asarray(pose_before, float)
  c, s = math.cos(pose_before[2]), math.sin(pose_before[2])
  dx, dy = frames[:, 1] - pose_before[0], frames[:, 2] - pose_before[1]
  turn = np.unwrap(np.mod(frames[:, 3] - pose_before[2] + np.pi, 2 * np.pi) - np.pi)
  disp = np.column_stack([c * dx + s * dy, -s * dx + c * dy, turn])
  return SlideTrack(np.asarray(point, float), np.asarray(impulse, float),
                    frames[:, 0] - float(t_contact), disp, float(contact_delay))


def _check_tracks(tracks: Sequence[SlideTrack]) -> None:
  if len(tracks) == 0:
    raise ValueError("fit_slide_tracks needs at least one SlideTrack, got none")
  for i, t in enumerate(tracks):
    if np.shape(t.point) != (2,) or np.shape(t.impulse) != (2,):
      raise ValueError(f"track {i}: point and impulse must be (2,) vectors")
    n = np.shape(t.times)[0] if np.ndim(t.times) == 1 else -1
    if n < 1 or np.shape(t.displacement) != (n, 3):
      raise ValueError(f"track {i}: times must be (F,) with F >= 1 and displacement (F, 3), got "
                       f"{np.shape(t.times)} and {np.shape(t.displacement)}")
    bad = [name for name in ("point", "impulse", "times", "displacement", "contact_delay")
           if not np.all(np.isfinite(getattr(t, name)))]
    if t.contact_delay < 0:
      raise ValueError(f"track {i}: contact_delay must be >= 0 [s], got {t.contact_delay}")
    if bad:
      raise ValueError(f"track {i} has non-finite {bad}")


def _pack(tracks: Sequence[SlideTrack], dtype):
  """Fixed-shape arrays of the latest MAX_POKES tracks, MAX_FRAMES frames each."""
  tracks = list(tracks)[-MAX_POKES:]
  p = MAX_POKES
  points, impulses = np.zeros((p, 2)), np.zeros((p, 2))
  impulses[:, 0] = 1.0  # padding: any finite slide, weighted out
  times, disp, weight = np.zeros((p, MAX_FRAMES)), np.zeros((p, MAX_FRAMES, 3)), np.zeros(
    (p, MAX_FRAMES))
  delay = np.zeros(p)
  for i, t in enumerate(tracks):
    n = min(len(t.times), MAX_FRAMES)
    points[i], impulses[i], delay[i] = t.point, t.impulse, t.contact_delay
    times[i, :n], disp[i, :n], weight[i, :n] = t.times[:n], t.displacement[:n], 1.0
  put = lambda x: jax.device_put(np.asarray(x, dtype))
  return put(points), put(impulses), put(delay), put(times), put(disp), put(weight)


def _track_model(obj, points, impulses, delay, times, log_mu, log_mass):
  """(P, F, 3) model displacement at each frame time for one (log mu_d, log mass)."""
  mass_scale = jnp.exp(log_mass)
  fitted = obj.replace(mu_d=obj.mu_d * jnp.exp(log_mu), mass=obj.mass * mass_scale,
                       inertia=obj.inertia * mass_scale)
  twist = impulse_to_twist(fitted, points, impulses)
  _, path = friction._integrate(fitted, twist, friction.LOG_TIME_STEP, friction.LOG_TIME_SPAN,
                                keep_path=True)  # (S, 7, P)
  path = jnp.moveaxis(path, 2, 0)  # (P, S, 7)
  start = jnp.zeros_like(path[:, :1])
  path = jnp.concatenate([start, path], 1)

  def at_times(p, w, t_c, t):
    pose = jnp.stack([jnp.interp(t, p[:, 6], p[:, k]) for k in range(3)], -1)  # ends at rest
    # Started t_c early, set back by twist * t_c; at rest until the centroid.
    turn = -w[2] * t_c
    c, s = jnp.cos(turn), jnp.sin(turn)
    x = c * pose[:, 0] - s * pose[:, 1] - w[0] * t_c
    y = s * pose[:, 0] + c * pose[:, 1] - w[1] * t_c
    moved = jnp.stack([x, y, pose[:, 2] + turn], -1)
    return jnp.where((t >= t_c)[:, None], moved, 0.0)

  return jax.vmap(at_times)(path, twist, delay, times)


@jax.jit
def _fit(obj, points, impulses, delay, times, disp, weight, prior_sd, noise):
  """LM on (log mu_d, log mass) relative to obj; returns (x, covariance, rms)."""
  sigma = jnp.stack([noise[0], noise[0], noise[1]])
  dtype = obj.mass.dtype

  def residuals(x):
    model = _track_model(obj, points, impulses, delay, times, x[0], x[1])
    r = (model - disp) / sigma * weight[..., None]
    return jnp.concatenate([r.reshape(-1), x / prior_sd])

  def step(carry, _):
    x, damping = carry
    xs = jnp.concatenate([x[None], x[None] + FD_STEP * jnp.eye(2, dtype=dtype)])
    rs = jax.vmap(residuals)(xs)
    r = rs[0]
    jac = ((rs[1:] - r) / FD_STEP).T  # (R, 2)
    h = jac.T @ jac
    g = jac.T @ r
    delta = -jnp.linalg.solve(h + damping * jnp.diag(jnp.diag(h)), g)
    delta = jnp.clip(delta, -0.5, 0.5)  # a factor e^0.5 at most per step
    better = jnp.sum(residuals(x + delta) ** 2) < jnp.sum(r**2)
    x = jnp.where(better, x + delta, x)
    damping = jnp.where(better, damping * 0.3, damping * 10.0)
    return (x, damping), None

  x0 = jnp.zeros(2, dtype)
  (x, _), _ = jax.lax.scan(step, (x0, jnp.asarray(1e-3, dtype)), None, length=ITERATIONS)
  xs = jnp.concatenate([x[None], x[None] + FD_STEP * jnp.eye(2, dtype=dtype)])
  rs = jax.vmap(residuals)(xs)
  jac = ((rs[1:] - rs[0]) / FD_STEP).T
  n = jnp.maximum(jnp.sum(weight) * 3, 1.0)
  frames_r = rs[0][:-2]
  rms = jnp.sqrt(jnp.sum(frames_r**2) / n)
  # Model error beyond the camera's noise widens the errors (never narrows them).
  cov = jnp.linalg.inv(jac.T @ jac) * jnp.maximum(rms, 1.0) ** 2
  return x, cov, rms


def fit_slide_tracks(
  obj_guess: PlanarObject,
  tracks: Sequence[SlideTrack],
  *,
  prior_sd: tuple = DEFAULT_PRIOR_SD,
  noise: tuple = DEFAULT_NOISE,
) -> TrackFit:
  """mu_d and mass that explain every tracked frame of every poke.

  Args:
    obj_guess: the believed object (the prior mean; its shape and support are kept).
    tracks: SlideTracks (`slide_track`), the latest MAX_POKES used.
    prior_sd: (2,) prior standard deviations of log mu_d and log mass.
    noise: ([m], [rad]) standard deviation of one camera frame.
  Raises ValueError for an invalid guess, no track, or non-finite tracks.
  """
  check_object(obj_guess)
  _check_tracks(tracks)
  prior_sd, noise = (np.asarray(v, float) for v in (prior_sd, noise))
  if prior_sd.shape != (2,) or not np.all(prior_sd > 0) or not np.all(np.isfinite(prior_sd)):
    raise ValueError(f"prior_sd must be two finite numbers > 0, got {prior_sd.tolist()}")
  if noise.shape != (2,) or not np.all(noise > 0) or not np.all(np.isfinite(noise)):
    raise ValueError(f"noise must be two finite numbers > 0 ([m], [rad]), got {noise.tolist()}")
  dtype = obj_guess.mass.dtype
  packed = _pack(tracks, dtype)
  x, cov, rms = _fit(obj_guess, *packed, jax.device_put(prior_sd.astype(dtype)),
                     jax.device_put(noise.astype(dtype)))
  x, cov = np.asarray(x, float), np.asarray(cov, float)
  se = np.sqrt(np.maximum(np.diag(cov), 0.0))
  mu_d = float(obj_guess.mu_d) * math.exp(x[0])
  mass = float(obj_guess.mass) * math.exp(x[1])
  used = list(tracks)[-MAX_POKES:]
  return TrackFit(mu_d=mu_d, mu_d_se=mu_d * se[0], mass=mass, mass_se=mass * se[1],
                  residual_rms=float(rms), pokes=len(used),
                  frames=int(sum(min(len(t.times), MAX_FRAMES) for t in used)))
