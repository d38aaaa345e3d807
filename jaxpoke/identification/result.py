"""What identification returns: `Identification`, `Combination`, and how a fit is judged."""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke.identification.bounds import Bounds, at_bound
from jaxpoke.identification.closed_form import IdentificationError
from jaxpoke.identification.data import _Rows
from jaxpoke.identification.model import fitted_object
from jaxpoke.identification.solver import FitResult
from jaxpoke.objects import PlanarObject
from jaxpoke.programs import Program

# One compiled program (eagerly, vmap dispatches each op: 0.6 s per call).
_fitted_objects = Program("fitted-objects", jax.vmap(fitted_object))

# A fit has converged when the Gauss-Newton step left at its end is below
# this many standard errors in every fitted parameter: more iterations would
# move it by much less than its uncertainty.
CONVERGED_STEP = 0.25
# A fit that rejects more than this share of the rows that moved as
# outliers explains too little of its log to be a result.
MAX_OUTLIER_SHARE = 0.5


@dataclasses.dataclass(frozen=True)
class Combination:
  """A combination of parameters that the log identifies where its parts are not.

  name: e.g. "(1 + e_r)^2 / mu_d"; value, se: its estimate and standard error;
  ties: the parameters it ties; separate_with: the data that would separate them.
  """

  name: str
  value: float
  se: float
  ties: tuple[str, ...]
  separate_with: str


@dataclasses.dataclass(frozen=True, eq=False)
class Identification:
  """What `identify` found (numpy; `identify_batch` adds a leading (B,) axis).

  valid: () bool; False when the fit is not a result (it ended on a bound,
    rejected most of the rows that moved, did not converge, or its log could
    not be fitted); reason: str saying why ('' when valid). The estimates of
    an invalid fit are kept for diagnosis (NaN where nothing was fitted).
  object_id: str, the log's object.
  mu_d, support_spread, e_r: () estimates; support_spread is 1 when not
    fitted; e_r is NaN when not fitted or not identifiable; mu_d and e_r are
    NaN where only their `combination` is identified.
  com_offset: (2,) [m] CoM shift found in the body axes, NaN if not fitted.
  mu_d_se, support_spread_se, e_r_se: () standard errors (NaN if not fitted);
    com_offset_se: (2,) [m]. `interval` turns them into confidence intervals.
  dof: () degrees of freedom of the errors (rows fitted minus parameters).
  combination: a `Combination` where only a combination is identified, else None.
  residuals: (N, 3) [m, m, rad] predicted minus observed displacement, for
    every row with an observed outcome (missed rows too), NaN otherwise.
  row_flags: (N,) str, why each row was left out ('' if fitted): one of
    `flags.REASONS` ("non_finite", "no_contact", "missed", "outlier").
  outlier: (N,) rows flagged as outliers and left out of the final fit.
  missed: (N,) rows flagged missed or no_contact: never fitted.
  unusable: (N,) rows with a non-finite value the fit needs: never fitted.
  obj: the fitted PlanarObject (leaves (B, ...) in a batch); where only a
    combination is identified it carries mu_d / (1 + e_r)^2 and predicts the
    logged tool-velocity pokes with e_r = 0.
  n_used: () rows in the final fit (usable minus outliers).
  converged: () bool.
  message: str, a one-line summary (a tuple of B strings in a batch).
  """

  valid: Any
  reason: Any
  object_id: Any
  mu_d: Any
  support_spread: Any
  e_r: Any
  com_offset: Any
  mu_d_se: Any
  support_spread_se: Any
  e_r_se: Any
  com_offset_se: Any
  dof: Any
  combination: Any
  residuals: Any
  row_flags: Any
  outlier: Any
  missed: Any
  unusable: Any
  obj: PlanarObject
  n_used: Any
  converged: Any
  message: Any

  def __getitem__(self, i: int) -> "Identification":
    """Object i of a batched result."""
    out = {}
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      # Sliced on the host: an eager slice compiles a program per leaf shape.
      if f.name == "obj":
        out[f.name] = jax.tree.map(lambda x: jax.device_put(np.asarray(x)[i]), v)
      else:
        out[f.name] = v[i]
    return Identification(**out)

  def __len__(self) -> int:
    return len(self.message) if isinstance(self.message, tuple) else 1

  def interval(self, name: str, level: float = 0.95):
    """(low, high) confidence interval of "mu_d", "support_spread", "e_r" or "com_offset".

    Student-t quantiles with `dof` degrees of freedom; mu_d and the support
    spread are fitted in log space, so their intervals are log-symmetric.
    """
    from scipy.stats import t as student_t

    if name not in ("mu_d", "support_spread", "e_r", "com_offset"):
      raise IdentificationError(
        f"interval takes 'mu_d', 'support_spread', 'e_r' or 'com_offset', got {name!r}"
      )
    if not 0 < level < 1:
      raise IdentificationError(f"level must be in (0, 1), got {level!r}")
    value = np.asarray(getattr(self, name), float)
    se = np.asarray(getattr(self, name + "_se"), float)
    q = student_t.ppf(0.5 + level / 2, np.maximum(np.asarray(self.dof, float), 1.0))
    q = np.reshape(q, np.shape(q) + (1,) * (value.ndim - np.ndim(q)))
    if name in ("mu_d", "support_spread"):
      spread = np.exp(q * se / value)
      return value / spread, value * spread
    return value - q * se, value + q * se


def validity(theta, free, bounds, converged, remaining, n_outliers, n_moved, problem) -> str:
  """'' for a result, else why it is not one."""
  if problem:
    return problem
  reasons = []
  if not np.all(np.isfinite(theta)):
    reasons.append("the fit diverged (non-finite estimate)")
  hit = at_bound(theta, free, bounds)
  if hit:
    reasons.append(
      f"{', '.join(hit)}: the log puts it at or beyond its plausible range, or the model "
      "does not explain the log (check the missed rows, the guess and the units)"
    )
  if n_moved and n_outliers > MAX_OUTLIER_SHARE * n_moved:
    reasons.append(
      f"{n_outliers} of the {n_moved} rows that moved were rejected as outliers: the model "
      "explains too little of the log"
    )
  if not np.isfinite(remaining):
    reasons.append(
      "the errors are not finite: the rows left after missed rows and outliers do not pin "
      "every fitted parameter (e.g. mu_d and e_r from tool velocities alone); fit fewer"
    )
  elif not converged:
    reasons.append(
      f"not converged: a step of {remaining:.2g} standard errors remains (raise iterations)"
    )
  return "; ".join(reasons)


def summarise(
  objs: PlanarObject,
  rows_list: Sequence[_Rows],
  result: FitResult,
  free: np.ndarray,
  wants_e_r: bool,
  combined: Sequence[bool],
  problems: Sequence[str],
  object_ids: Sequence[str],
  bounds: Bounds,
) -> Identification:
  """Batched host-side Identification; objs and result have a leading (B,) axis."""
  theta = np.asarray(result.theta, float)
  cov = np.asarray(result.covariance, float)
  se = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))
  se = np.where(free, se, np.nan)
  mu, s, a = np.exp(theta[:, 0]), np.exp(theta[:, 1]), np.exp(theta[:, 2])
  n = max(len(r.observed) for r in rows_list)
  pad_rows = lambda x, v: np.concatenate([x, np.full((n - len(x),) + x.shape[1:], v, x.dtype)])
  predicted = np.asarray(result.predicted, float)
  outlier_all = np.asarray(result.outlier)
  remaining = np.asarray(result.remaining, float)
  damping = np.asarray(result.damping, float)
  n_in = np.asarray(result.n_inliers).astype(int)
  free_count = free.sum(1)
  out = dict(residuals=[], outlier=[], missed=[], unusable=[], row_flags=[], message=[],
             converged=[], valid=[], reason=[], combination=[])
  for b, rows in enumerate(rows_list):
    k = len(rows.observed)
    res = predicted[b, :k] - rows.observed
    res[:, 2] = np.mod(res[:, 2] + np.pi, 2 * np.pi) - np.pi
    outlier = outlier_all[b, :k]
    flags = np.where(outlier, "outlier", rows.reasons.reason).astype("<U10")
    out["residuals"].append(pad_rows(res, np.nan))
    out["outlier"].append(pad_rows(outlier, False))
    out["missed"].append(pad_rows(rows.missed, False))
    out["unusable"].append(pad_rows(rows.unusable, False))
    out["row_flags"].append(tuple(flags.tolist()))
    ok = bool(
      not problems[b] and remaining[b] < CONVERGED_STEP and damping[b] < 1e4
      and np.all(np.isfinite(theta[b]))
    )
    out["converged"].append(ok)
    reason = validity(theta[b], free[b], bounds, ok, remaining[b], int(outlier.sum()),
                       rows.n_used, problems[b])
    out["valid"].append(not reason)
    out["reason"].append(reason)
    combo = None
    if combined[b] and not problems[b]:
      combo = Combination(
        name="(1 + e_r)^2 / mu_d",
        value=float(1 / mu[b]),
        se=float(se[b, 0] / mu[b]),
        ties=("mu_d", "e_r"),
        separate_with=(
          "rows with a measured impulse (a force or tactile sensor), or a known mu_d "
          "(fit e_r) or a known e_r (pass e_r=, fit mu_d)"
        ),
      )
    out["combination"].append(combo)
    if problems[b]:
      text = f"not fitted: {problems[b]}"
    else:
      text = (
        f"{'valid' if not reason else 'INVALID'}; {n_in[b]} rows fitted; "
        f"outliers {np.flatnonzero(outlier).tolist()}; "
        f"missed {np.flatnonzero(rows.missed).tolist()}; "
        f"unusable {np.flatnonzero(rows.unusable).tolist()}"
      )
      if combo is not None:
        text += (
          f"; only {combo.name} = {combo.value:.4g} +- {combo.se:.2g} is identified (tool "
          f"velocities alone); to separate mu_d and e_r add {combo.separate_with}"
        )
      elif wants_e_r and not free[b, 2]:
        text += (
          "; e_r not identifiable: every fitted row has a measured impulse, which e_r does not "
          "enter (e_r needs rows with a tool velocity and no measured impulse)"
        )
      if reason:
        text += f"; {reason}"
    out["message"].append(text)
  fitted = _fitted_objects(objs, np.asarray(theta, objs.mass.dtype))
  failed = np.array([bool(p) for p in problems])
  combined = np.asarray(combined, bool)
  nan_if = lambda x, mask: np.where(mask.reshape(mask.shape + (1,) * (np.ndim(x) - 1)), np.nan, x)
  return Identification(
    valid=np.array(out["valid"]),
    reason=tuple(out["reason"]),
    object_id=tuple(object_ids),
    mu_d=nan_if(mu, failed | combined),
    support_spread=nan_if(s, failed),
    e_r=nan_if(np.where(free[:, 2], a - 1, np.nan), failed),
    com_offset=nan_if(np.where(free[:, 3:5], theta[:, 3:5], np.nan), failed),
    mu_d_se=nan_if(mu * se[:, 0], failed | combined),
    support_spread_se=nan_if(s * se[:, 1], failed),
    e_r_se=nan_if(a * se[:, 2], failed),
    com_offset_se=nan_if(se[:, 3:5], failed),
    dof=np.maximum(n_in - free_count, 0),
    combination=tuple(out["combination"]),
    residuals=np.stack(out["residuals"]),
    row_flags=tuple(out["row_flags"]),
    outlier=np.stack(out["outlier"]),
    missed=np.stack(out["missed"]),
    unusable=np.stack(out["unusable"]),
    obj=fitted,
    n_used=n_in,
    converged=np.array(out["converged"]),
    message=tuple(out["message"]),
  )
