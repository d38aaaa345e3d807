"""The paper's closed-form estimators (Sec. V-A): eq. (32), eq. (33), mu_s at slip onset.

Host side (numpy): they read logs and traces, not tracers.
"""

from __future__ import annotations


import numpy as np

from jaxpoke.impact import delivered_impulse
from jaxpoke.logs import PokeLog, flag_rows, relative_displacement
from jaxpoke.objects import GRAVITY, PlanarObject


class IdentificationError(ValueError):
  """A log or guess that cannot be identified from, with the reason."""


# --------------------------------------------------------------------------
# Closed forms (paper, Sec. V-A).


def mu_d_closed_form(initial_speed, distance):
  """Eq. (32): mu_d = |c_dot0|^2 / (2 g |c_i|).

  Args:
    initial_speed: (...,) [m/s] CoM speed right after the poke.
    distance: (...,) [m] distance travelled to rest.

  Returns:
    (...,) mu_d; NaN where the distance is not positive.
  """
  v = np.asarray(initial_speed, float)
  d = np.asarray(distance, float)
  with np.errstate(divide="ignore", invalid="ignore"):
    return np.where(d > 0, v * v / (2 * GRAVITY * d), np.nan)


def restitution_closed_form(object_speed, tool_speed, object_mass, directional_mass):
  """Eq. (33): e_r = (m + lambda) / lambda * c_dot+ / V^- - 1 (arrays broadcast)."""
  m, lam = np.asarray(object_mass, float), np.asarray(directional_mass, float)
  return (m + lam) / lam * np.asarray(object_speed, float) / np.asarray(tool_speed, float) - 1


def static_friction_from_force(force_trace: np.ndarray, mass: float,
                               onset_time: float | None = None) -> float:
  """The table's static friction from a push at slip onset: mu_s = |f| / (m g).

  This is the object-table coefficient of the paper's eq. (19)-(20) and
  Sec. V-A, not `PlanarObject.mu_s` (tool on object, eq. 26): the paper uses
  one symbol for both.

  Args:
    force_trace: (T, 3) samples (t [s], fx [N], fy [N]) of one push
      (a `logs.Trace` row).
    mass: [kg].
    onset_time: [s] when the object started to slide (e.g. from the pose
      track); None takes the peak force, the breakaway of a slow push.

  Returns:
    mu_s, the largest |f| up to the onset over m g.
  """
  trace = np.asarray(force_trace, float)
  if trace.ndim != 2 or trace.shape[1] != 3 or len(trace) == 0:
    raise IdentificationError(f"force trace must be (T >= 1, 3), got {trace.shape}")
  force = np.hypot(trace[:, 1], trace[:, 2])
  if onset_time is not None:
    before = trace[:, 0] <= onset_time
    if not before.any():
      raise IdentificationError(f"no force sample at or before the onset t = {onset_time} s")
    force = force[before]
  return float(force.max() / (mass * GRAVITY))


def slip_onset_time(pose_track: np.ndarray, tolerance: float = 1e-3) -> float:
  """First time [s] the tracked pose (T, 4) moved more than `tolerance` [m] from its start."""
  track = np.asarray(pose_track, float)
  moved = np.hypot(track[:, 1] - track[0, 1], track[:, 2] - track[0, 2]) > tolerance
  if not moved.any():
    raise IdentificationError("the pose track never moves: no slip onset")
  return float(track[np.argmax(moved), 0])


def closed_form_estimates(obj: PlanarObject, log: PokeLog, e_r: float | None = None):
  """Per-row eq. (32) and (33) on a log, the paper's estimators.

  The initial speed is |impulse| / m where an impulse was measured, else
  delivered_impulse(|V|, m, lambda, e_r) / m when `e_r` is given (else NaN).

  Returns:
    dict of (N,) arrays: "mu_d" (eq. 32, NaN for missed and non-finite rows),
    "e_r" (eq. 33 where both an impulse and a tool velocity were logged), and
    "mu_d_median", the paper's estimate over the usable rows.
  """
  m = float(obj.mass)
  flags = flag_rows(log)
  speed = np.linalg.norm(log.impulse, axis=1) / m
  tool_speed = np.linalg.norm(log.tool_velocity, axis=1)
  if e_r is not None:
    from_tool = delivered_impulse(tool_speed, m, log.directional_mass, e_r) / m
    speed = np.where(np.isfinite(speed), speed, from_tool)
  distance = np.linalg.norm(relative_displacement(log)[:, :2], axis=1)
  mu = np.where(flags.usable, mu_d_closed_form(speed, distance), np.nan)
  e = restitution_closed_form(np.linalg.norm(log.impulse, axis=1) / m, tool_speed, m,
                              log.directional_mass)
  finite = mu[np.isfinite(mu)]
  return {"mu_d": mu, "e_r": e, "mu_d_median": float(np.median(finite)) if finite.size else np.nan}


