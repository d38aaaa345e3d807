"""Poke logs as padded fit arrays (host side), and the checks that refuse bad input."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import numpy as np

from jaxpoke.identification.bounds import Bounds
from jaxpoke.identification.closed_form import IdentificationError
from jaxpoke.identification.flags import MissedRule, RowReasons, flag_log
from jaxpoke.impact import delivered_impulse
from jaxpoke.logs import PokeLog, relative_displacement
from jaxpoke.objects import PlanarObject

# theta layout: log mu_d, log s, log(1 + e_r), com dx [m], com dy [m].
PARAMETERS = ("mu_d", "support", "e_r", "com_offset")
INDEX = {"mu_d": (0,), "support": (1,), "e_r": (2,), "com_offset": (3, 4)}
NUM_THETA = 5
DEFAULT_POSE_NOISE = (0.002, 0.01)  # [m], [rad] std of one logged pose
# The friction model's own error, as shares of the displacement and of the
# turn (one standard deviation), added to the pose noise in the residual scale.
DEFAULT_MODEL_ERROR = (0.01, 0.05)

# --------------------------------------------------------------------------
# Fit data: a log turned into padded arrays (host side).


class FitData(NamedTuple):
  """One object's pokes as arrays, padded to N rows (a pytree; leading batch dims ok).

  points: (N, 2) [m] body-frame contact points.
  impulse: (N, 2) [N s] body-frame impulse at e_r = 0 for tool-velocity
    rows (scaled by 1 + e_r in the model), the measured impulse otherwise.
  velocity_row: (N,) 1.0 where the impulse comes from a tool velocity.
  observed: (N, 3) [m, m, rad] relative displacement; 0 where not observed.
  sigma: (N, 3) [m, m, rad] residual scale of each component.
  used: (N,) bool, rows that enter the fit.
  contact_delay: (N,) [s] from contact onset to the centroid of the contact
    force (0 for an instantaneous impact; see `model._delayed`).
  seen: (N, 3) bool, components of the displacement that were observed (a
    log without end orientations fits positions alone).
  """

  points: jax.Array
  impulse: jax.Array
  velocity_row: jax.Array
  observed: jax.Array
  sigma: jax.Array
  used: jax.Array
  contact_delay: jax.Array
  seen: jax.Array


@dataclasses.dataclass(frozen=True)
class _Rows:
  data: FitData  # numpy arrays
  observed: np.ndarray  # (N, 3), NaN where not observed
  reasons: RowReasons
  n_used: int
  has_velocity: bool
  has_impulse: bool

  @property
  def missed(self) -> np.ndarray:
    return self.reasons.rows("missed") | self.reasons.rows("no_contact")

  @property
  def unusable(self) -> np.ndarray:
    return self.reasons.rows("non_finite")


def _contact_delays(contact_delay, n: int, name: str) -> np.ndarray:
  """(n,) [s] per-row contact delays from None (0), a number or an (n,) array."""
  delay = np.zeros(n) if contact_delay is None else np.asarray(contact_delay, float)
  delay = np.broadcast_to(delay, (n,)) if delay.ndim == 0 else delay
  if delay.shape != (n,) or not np.all(np.isfinite(delay)) or np.any(delay < 0):
    raise IdentificationError(
      f"{name}: contact_delay must be a finite number >= 0 [s] or one per row ({n},), got "
      f"shape {delay.shape}"
    )
  return np.array(delay, float)


def _check_log(log: PokeLog, name: str) -> None:
  if not isinstance(log, PokeLog):
    raise IdentificationError(f"{name} must be a jaxpoke.logs.PokeLog, got {type(log).__name__}")
  if len(log) == 0:
    raise IdentificationError(f"{name} is empty: identification needs logged pokes")
  ids = dict.fromkeys(log.object_id.tolist())
  if len(ids) > 1:
    raise IdentificationError(
      f"{name} holds {len(ids)} objects ({', '.join(list(ids)[:4])}...); identify one "
      "object at a time, e.g. log.by_object()[object_id], or pass identify_batch a mapping "
      "object_id -> guess and the whole log"
    )


def _prepare(
  obj: PlanarObject,
  log: PokeLog,
  pose_noise,
  model_error,
  rule: MissedRule,
  bounds: Bounds,
  e_r_low: float,
  name="log",
  contact_delay=None,
) -> _Rows:
  _check_log(log, name)
  delay = _contact_delays(contact_delay, len(log), name)
  m = float(obj.mass)
  reasons = flag_log(m, log, rule, bounds, e_r_low, delay)
  used = reasons.usable
  if not used.any():
    raise IdentificationError(f"{name} has no usable rows:\n{reasons.describe()}")
  has_impulse = np.isfinite(log.impulse).all(axis=1)
  speed = np.linalg.norm(np.nan_to_num(log.tool_velocity), axis=1)
  direction = np.nan_to_num(log.tool_velocity) / np.maximum(speed, 1e-12)[:, None]
  base = (
    direction
    * delivered_impulse(speed, m, np.nan_to_num(log.directional_mass, nan=1.0), 0.0)[:, None]
  )
  impulse = np.where(has_impulse[:, None], np.nan_to_num(log.impulse), base)
  velocity_row = (~has_impulse).astype(float)
  observed = relative_displacement(log)
  sigma = residual_scale(observed, pose_noise, model_error)
  seen = np.isfinite(observed) & used[:, None]
  data = FitData(
    points=np.nan_to_num(np.asarray(log.contact_point, float)),
    impulse=np.nan_to_num(impulse),
    velocity_row=velocity_row,
    observed=np.nan_to_num(observed),
    sigma=sigma,
    used=used,
    contact_delay=delay,
    seen=seen,
  )
  return _Rows(
    data=data,
    observed=observed,
    reasons=reasons,
    n_used=int(used.sum()),
    has_velocity=bool((used & ~has_impulse).any()),
    has_impulse=bool((used & has_impulse).any()),
  )


def residual_scale(observed: np.ndarray, pose_noise, model_error) -> np.ndarray:
  """(N, 3) [m, m, rad] residual scale of observed displacements (N, 3).

  Both ends of a displacement add their pose noise, and the angle noise of
  the first pose swings the displacement; the model's own error grows with
  the displacement and the turn (model_error: shares of each). Without the
  model term, rows of MuJoCo-made logs whose spin the coupled model gets a
  few percent wrong pulled mu_d by more than its standard error
  (experiments/identify_calibration.py).
  """
  sxy, sth = pose_noise
  exy, eth = model_error
  dist2 = np.sum(np.nan_to_num(observed[:, :2]) ** 2, axis=1)
  turn2 = np.nan_to_num(observed[:, 2]) ** 2
  sig_xy = np.sqrt(2 * sxy**2 + dist2 * (sth**2 + exy**2))
  sig_th = np.sqrt(2 * sth**2 + turn2 * eth**2)
  return np.stack([sig_xy, sig_xy, sig_th], 1)


def _check_noise(pose_noise, model_error) -> None:
  for name, value, units in (("pose_noise", pose_noise, "([m], [rad])"),
                             ("model_error", model_error, "(share of the displacement, of the turn)")):
    try:
      a, b = (float(v) for v in value)
    except (TypeError, ValueError):
      raise IdentificationError(f"{name} must be two numbers {units}, got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and a >= 0 and b >= 0):
      raise IdentificationError(f"{name} must be two finite numbers >= 0 {units}, got {value!r}")
  if float(pose_noise[0]) == 0 or float(pose_noise[1]) == 0:
    raise IdentificationError(f"pose_noise must be > 0 in both entries, got {pose_noise!r}")


def _pad(data: FitData, n: int) -> FitData:
  extra = n - data.used.shape[0]
  pad = lambda x, v: np.concatenate([x, np.full((extra,) + x.shape[1:], v, x.dtype)])
  return FitData(
    points=pad(data.points, 0.0),
    impulse=pad(data.impulse, 1.0),
    velocity_row=pad(data.velocity_row, 0.0),
    observed=pad(data.observed, 0.0),
    sigma=pad(data.sigma, 1.0),
    used=pad(data.used, False),
    contact_delay=pad(data.contact_delay, 0.0),
    seen=pad(data.seen, False),
  )


def _check_guess(obj: PlanarObject, name="obj_guess"):
  if not isinstance(obj, PlanarObject):
    raise IdentificationError(f"{name} must be a PlanarObject, got {type(obj).__name__}")
  bad = [
    f.name
    for f in dataclasses.fields(obj)
    if f.name not in ("shape", "support")
    and not np.all(np.isfinite(np.asarray(getattr(obj, f.name))))
  ]
  if bad:
    raise IdentificationError(f"{name} has non-finite fields {bad}: give a finite initial guess")


def _parse_fit(fit) -> tuple[str, ...]:
  fit = (fit,) if isinstance(fit, str) else tuple(fit)
  unknown = [f for f in fit if f not in PARAMETERS]
  if unknown or not fit:
    raise IdentificationError(f"fit must name some of {PARAMETERS}, got {fit!r}")
  return tuple(p for p in PARAMETERS if p in fit)


def _free_mask(fit, rows: _Rows, e_r_given: bool, name="log") -> tuple[np.ndarray, bool]:
  """(free (5,) bool, combined): which entries of theta the log can fit.

  combined: mu_d and e_r were asked for but only tool velocities were
  logged, so the rest poses see (1 + e_r)^2 / mu_d alone (slide(mu, a v) =
  slide(mu / a^2, v)); the fit then holds e_r at 0 and its mu_d is
  mu_d / (1 + e_r)^2, reported as that combination.
  """
  free = np.zeros(NUM_THETA, bool)
  for p in fit:
    free[list(INDEX[p])] = True
  if "e_r" in fit and not rows.has_velocity:
    free[2] = False  # no tool-velocity row: e_r does not enter, reported NaN
  combined = bool(free[0] and free[2] and not rows.has_impulse)
  if combined:
    free[2] = False
  if rows.has_velocity and not free[2] and not e_r_given and not combined:
    raise IdentificationError(
      f"{name} has tool-velocity rows: pass e_r= (restitution) or fit 'e_r'"
    )
  n_free = int(free.sum())
  if rows.n_used < n_free:
    raise IdentificationError(
      f"{name}: {rows.n_used} usable pokes for {n_free} parameters; log more pokes"
    )
  return free, combined


# --------------------------------------------------------------------------
