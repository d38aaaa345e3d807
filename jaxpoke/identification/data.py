"""Poke logs as padded fit arrays (host side), and the checks that refuse bad input."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import numpy as np

from jaxpoke.identification.closed_form import IdentificationError
from jaxpoke.impact import delivered_impulse
from jaxpoke.logs import PokeLog, flag_rows, relative_displacement
from jaxpoke.objects import PlanarObject

# theta layout: log mu_d, log s, log(1 + e_r), com dx [m], com dy [m].
PARAMETERS = ("mu_d", "support", "e_r", "com_offset")
INDEX = {"mu_d": (0,), "support": (1,), "e_r": (2,), "com_offset": (3, 4)}
NUM_THETA = 5
DEFAULT_POSE_NOISE = (0.002, 0.01)  # [m], [rad] std of one logged pose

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
  """

  points: jax.Array
  impulse: jax.Array
  velocity_row: jax.Array
  observed: jax.Array
  sigma: jax.Array
  used: jax.Array
  contact_delay: jax.Array


@dataclasses.dataclass(frozen=True)
class _Rows:
  data: FitData  # numpy arrays
  observed: np.ndarray  # (N, 3), NaN where not observed
  missed: np.ndarray
  unusable: np.ndarray  # non-finite rows
  n_used: int
  has_velocity: bool
  has_impulse: bool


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


def _prepare(
  obj: PlanarObject, log: PokeLog, pose_noise, flag_options, name="log", contact_delay=None
) -> _Rows:
  if not isinstance(log, PokeLog):
    raise IdentificationError(f"{name} must be a jaxpoke.logs.PokeLog, got {type(log).__name__}")
  if len(log) == 0:
    raise IdentificationError(f"{name} is empty: identification needs logged pokes")
  ids = dict.fromkeys(log.object_id.tolist())
  if len(ids) > 1:
    raise IdentificationError(
      f"{name} holds {len(ids)} objects ({', '.join(list(ids)[:4])}...); identify one "
      "object at a time, e.g. log.by_object()[object_id], or use identify_batch"
    )
  flags = flag_rows(log, **(flag_options or {}))
  used = flags.usable
  if not used.any():
    raise IdentificationError(f"{name} has no usable rows:\n{flags.describe()}")
  m = float(obj.mass)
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
  sxy, sth = pose_noise
  # Residual scale of a displacement between two noisy poses: both ends add
  # their noise, and the angle noise of the first pose swings the displacement.
  dist2 = np.sum(np.nan_to_num(observed[:, :2]) ** 2, axis=1)
  sig_xy = np.sqrt(2 * sxy**2 + dist2 * sth**2)
  sigma = np.stack([sig_xy, sig_xy, np.full_like(sig_xy, math.sqrt(2) * sth)], 1)
  data = FitData(
    points=np.asarray(log.contact_point, float),
    impulse=impulse,
    velocity_row=velocity_row,
    observed=np.nan_to_num(observed),
    sigma=sigma,
    used=used,
    contact_delay=_contact_delays(contact_delay, len(log), name),
  )
  return _Rows(
    data=data,
    observed=observed,
    missed=np.asarray(flags.missed),
    unusable=np.asarray(flags.non_finite),
    n_used=int(used.sum()),
    has_velocity=bool((used & ~has_impulse).any()),
    has_impulse=bool((used & has_impulse).any()),
  )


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


def _free_mask(fit, rows: _Rows, e_r_given: bool, name="log") -> np.ndarray:
  free = np.zeros(NUM_THETA, bool)
  for p in fit:
    free[list(INDEX[p])] = True
  if "e_r" in fit and not rows.has_velocity:
    free[2] = False  # no tool-velocity row: e_r does not enter, reported NaN
  if free[0] and free[2] and not rows.has_impulse:
    raise IdentificationError(
      f"{name}: with tool velocities only, rest poses identify (1 + e_r)^2 / mu_d but not "
      "mu_d and e_r apart (slide(mu, a v) = slide(mu / a^2, v)); fit one of them with the "
      "other known, or add rows with a measured impulse"
    )
  if rows.has_velocity and not free[2] and not e_r_given:
    raise IdentificationError(
      f"{name} has tool-velocity rows: pass e_r= (restitution) or fit 'e_r'"
    )
  n_free = int(free.sum())
  if rows.n_used < n_free:
    raise IdentificationError(
      f"{name}: {rows.n_used} usable pokes for {n_free} parameters; log more pokes"
    )
  return free


# --------------------------------------------------------------------------
