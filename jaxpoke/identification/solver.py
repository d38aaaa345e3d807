"""The robust Levenberg-Marquardt fit of theta (pure JAX: jit and vmap over objects)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxpoke.identification.data import FitData
from jaxpoke.identification.model import NUM_THETA, FitConfig, _residuals_and_jacobian
from jaxpoke.objects import PlanarObject


# [theta units] standard errors below this count as this for the convergence test.
ABSOLUTE_STEP = 1e-3


class FitResult(NamedTuple):
  """Raw fit output (arrays; leading batch dims under vmap).

  theta: (5,); covariance: (5, 5) of theta, the larger of the two below
    entry by entry on the diagonal (see `fit_theta`);
  covariance_model: (5, 5) Gauss-Newton information scaled by the residual
    variance; covariance_rows: (5, 5) the per-row (sandwich) estimate;
  residuals: (N, 3) whitened;
  predicted: (N, 3) [m, m, rad] model displacement of every row at theta;
  outlier: (N,) bool; scale: (3,) robust residual scale (whitened units);
  step_norm: () last LM step; damping: () last LM damping; n_inliers: ();
  remaining: () the Gauss-Newton step still left at theta, in standard
    errors (largest over the free entries): small when converged.
  """

  theta: jax.Array
  covariance: jax.Array
  covariance_model: jax.Array
  covariance_rows: jax.Array
  residuals: jax.Array
  predicted: jax.Array
  outlier: jax.Array
  scale: jax.Array
  step_norm: jax.Array
  damping: jax.Array
  n_inliers: jax.Array
  remaining: jax.Array


def _robust_weight(r, loss, delta):
  a = jnp.abs(r) / delta
  if loss == "huber":
    return jnp.where(a <= 1, 1.0, 1.0 / jnp.maximum(a, 1e-12))
  if loss == "cauchy":
    return 1.0 / (1.0 + a * a)
  return jnp.ones_like(r)


def _robust_rho(r, loss, delta):
  if loss == "huber":
    a = jnp.abs(r)
    return jnp.where(a <= delta, 0.5 * r * r, delta * (a - 0.5 * delta))
  if loss == "cauchy":
    return 0.5 * delta**2 * jnp.log1p((r / delta) ** 2)
  return 0.5 * r * r


def _robust_scale(r, used):
  """(3,) 1.4826 MAD of each residual component over used rows, at least 1."""
  a = jnp.where(used[:, None], jnp.abs(r), jnp.nan)
  return jnp.maximum(1.4826 * jnp.nanmedian(a, axis=0), 1.0)


def fit_theta(obj: PlanarObject, data: FitData, theta0: jax.Array, config: FitConfig,
              free: jax.Array | None = None, prior_mean: jax.Array | None = None,
              prior_sd: jax.Array | None = None) -> FitResult:
  """Robust LM fit of theta (5,) for one object's padded pokes (jit/vmap friendly).

  Args:
    obj: the guess (mass, inertia, support layout known).
    data: FitData with N rows.
    theta0: (5,) start.
    config: static FitConfig; config.free says which Jacobian columns exist.
    free: (5,) bool, traced: the entries fitted for this object (a subset of
      config.free; e.g. e_r off where a log has no tool velocities).
    prior_mean, prior_sd: (5,) Gaussian prior on theta (default: none).

  Returns:
    FitResult.
  """
  free = jnp.asarray(config.free) if free is None else jnp.asarray(free) & jnp.asarray(config.free)
  prior_mean = theta0 if prior_mean is None else prior_mean
  prior_sd = jnp.full(NUM_THETA, jnp.inf, theta0.dtype) if prior_sd is None else prior_sd
  prior_prec = jnp.where(free, 1.0 / jnp.asarray(prior_sd, theta0.dtype) ** 2, 0.0)
  fmask = free.astype(theta0.dtype)
  lower = jnp.asarray(config.lower, theta0.dtype)
  upper = jnp.asarray(config.upper, theta0.dtype)
  theta0 = jnp.where(free, jnp.clip(theta0, lower, upper), theta0)
  used = data.used
  n_iter = config.robust_iterations + config.refit_iterations

  def loss(r, robust, inlier):
    rows = jnp.where(robust, _robust_rho(r, config.loss, config.delta), 0.5 * r * r)
    keep = jnp.where(robust, used, inlier)
    return jnp.sum(jnp.where(keep[:, None], rows, 0.0))

  def objective(theta, r, robust, inlier):
    d = theta - prior_mean
    return loss(r, robust, inlier) + 0.5 * jnp.sum(prior_prec * d * d)

  def iteration(carry, i):
    theta, r, jac, damping, inlier, _ = carry
    # Iteration 0 only evaluates theta0; LM step j = i - 1 follows.
    first = i == 0
    robust = i - 1 < config.robust_iterations
    # Flag outliers once, when the robust phase ends, and refit on the rest.
    scale = _robust_scale(r, used)
    flagged = jnp.any(jnp.abs(r) > config.outlier_k * scale, axis=1) & used
    enough = jnp.sum(used & ~flagged) >= jnp.sum(free)
    inlier = jnp.where(i - 1 == config.robust_iterations, used & ~(flagged & enough), inlier)
    w = jnp.where(robust, _robust_weight(r, config.loss, config.delta), 1.0)
    w = w * jnp.where(robust, used, inlier)[:, None]
    h = jnp.einsum("nc,nci,ncj->ij", w, jac, jac) + jnp.diag(prior_prec)
    g = jnp.einsum("nc,nci,nc->i", w, jac, r) + prior_prec * (theta - prior_mean)
    h = h + damping * jnp.diag(jnp.diag(h)) + jnp.diag(jnp.where(free, 1e-9, 1.0))
    step = jnp.where(free & ~first, -jnp.linalg.solve(h, jnp.where(free, g, 0.0)), 0.0)
    # Projected onto the bounds: a fit never leaves the plausible range.
    trial = jnp.where(free, jnp.clip(theta + step, lower, upper), theta)
    step = trial - theta
    r_new, jac_new = _residuals_and_jacobian(obj, data, trial, config)
    jac_new = jac_new * fmask
    ok = first | (jnp.all(jnp.isfinite(r_new)) & (
        objective(trial, r_new, robust, inlier) <= objective(theta, r, robust, inlier)))
    pick = lambda a, b: jnp.where(ok, a, b)
    damping = jnp.where(first, damping, pick(damping * 0.3, damping * 10.0))
    carry = (pick(trial, theta), pick(r_new, r), pick(jac_new, jac), damping, inlier,
             jnp.max(jnp.abs(step)))
    return carry, None

  n = data.used.shape[0]
  zeros = jnp.zeros((n, 3), theta0.dtype)
  init = (theta0, zeros, jnp.zeros((n, 3, NUM_THETA), theta0.dtype),
          jnp.asarray(1e-3, theta0.dtype), used, jnp.asarray(0.0, theta0.dtype))
  (theta, r, jac, damping, inlier, step_norm), _ = jax.lax.scan(
      iteration, init, jnp.arange(n_iter + 1))
  cov_model, cov_rows, remaining = _covariances(
      r, jac, inlier, free, prior_prec, prior_prec * (theta - prior_mean))
  # The per-row estimate sees what the residual variance alone misses: model
  # errors that are larger on some rows, or shared by a row's three
  # components; the model estimate keeps a lucky small spread of few rows
  # from shrinking the errors. The larger of the two is reported.
  scale = jnp.sqrt(jnp.maximum(jnp.diag(cov_rows), 0.0) / jnp.maximum(jnp.diag(cov_model), 1e-30))
  scale = jnp.where(free, jnp.maximum(scale, 1.0), 1.0)
  cov = cov_model * scale[:, None] * scale[None, :]
  outlier = used & ~inlier
  predicted = r * data.sigma + data.observed  # theta wrapped near the observation
  return FitResult(theta=theta, covariance=cov, covariance_model=cov_model,
                   covariance_rows=cov_rows, residuals=r, predicted=predicted, outlier=outlier,
                   scale=_robust_scale(r, inlier), step_norm=step_norm, damping=damping,
                   n_inliers=jnp.sum(inlier), remaining=remaining)


def _covariances(r, jac, inlier, free, prior_prec, prior_grad):
  """(model, per-row, remaining step in standard errors) of the inlier least-squares fit.

  model: Gauss-Newton (Fisher) information scaled by the residual variance
  (inflates the errors when the noise was understated). per-row: the
  sandwich H^-1 (sum_i g_i g_i^T) H^-1 n / (n - p) over inlier rows i, g_i =
  J_i^T r_i; it counts a row, not a residual component, as one observation.
  """
  w = inlier[:, None].astype(r.dtype) * jnp.ones_like(r)
  info = jnp.einsum("nc,nci,ncj->ij", w, jac, jac)
  n_rows = jnp.sum(inlier)
  n_free = jnp.sum(free)
  dof = jnp.maximum(3 * n_rows - n_free, 1)
  variance = jnp.maximum(jnp.sum(w * r * r) / dof, 1e-12)
  info = info + jnp.diag(prior_prec) / variance
  info = info + jnp.diag(jnp.where(free, 0.0, 1.0))
  both = free[:, None] & free[None, :]
  inv = jnp.where(both, jnp.linalg.inv(info), 0.0)
  cov_model = inv * variance
  g_rows = jnp.einsum("nc,nci,nc->ni", w, jac, r)  # (N, 5)
  meat = jnp.einsum("ni,nj->ij", g_rows, g_rows)
  small = n_rows / jnp.maximum(n_rows - n_free, 1)
  cov_rows = jnp.where(both, inv @ meat @ inv, 0.0) * small
  # The Gauss-Newton step left at theta, of the refit's objective.
  hessian = jnp.einsum("nc,nci,ncj->ij", w, jac, jac) + jnp.diag(prior_prec)
  hessian = hessian + jnp.diag(jnp.where(free, 1e-12, 1.0))
  grad = jnp.where(free, jnp.sum(g_rows, 0) + prior_grad, 0.0)
  newton = jnp.where(free, jnp.linalg.solve(hessian, grad), 0.0)
  se = jnp.sqrt(jnp.maximum(jnp.diag(cov_model), 1e-30))
  # In standard errors, but never below ABSOLUTE_STEP: a near-noiseless log has
  # tiny errors, and a step of 1e-5 in log mu_d is converged whatever they are.
  remaining = jnp.max(jnp.where(free, jnp.abs(newton) / jnp.maximum(se, ABSOLUTE_STEP), 0.0))
  return cov_model, cov_rows, remaining


# --------------------------------------------------------------------------
# Public result and entry points.


