"""The robust Levenberg-Marquardt fit of theta (pure JAX: jit and vmap over objects)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxpoke.identification.data import FitData
from jaxpoke.identification.model import NUM_THETA, FitConfig, _residuals_and_jacobian
from jaxpoke.objects import PlanarObject


class FitResult(NamedTuple):
  """Raw fit output (arrays; leading batch dims under vmap).

  theta: (5,); covariance: (5, 5) of theta; residuals: (N, 3) whitened;
  predicted: (N, 3) [m, m, rad] model displacement of every row at theta;
  outlier: (N,) bool; scale: (3,) robust residual scale (whitened units);
  step_norm: () last LM step; damping: () last LM damping; n_inliers: ().
  """

  theta: jax.Array
  covariance: jax.Array
  residuals: jax.Array
  predicted: jax.Array
  outlier: jax.Array
  scale: jax.Array
  step_norm: jax.Array
  damping: jax.Array
  n_inliers: jax.Array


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
    trial = theta + step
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
  # Fisher information of the inlier least-squares fit, scaled by the
  # residual variance (inflates the errors when the noise was understated).
  w = inlier[:, None].astype(r.dtype)
  info = jnp.einsum("nc,nci,ncj->ij", w * jnp.ones_like(r), jac, jac)
  n_res = 3 * jnp.sum(inlier)
  dof = jnp.maximum(n_res - jnp.sum(free), 1)
  variance = jnp.maximum(jnp.sum(w * r * r) / dof, 1e-12)
  info = info + jnp.diag(prior_prec) / variance
  info = info + jnp.diag(jnp.where(free, 0.0, 1.0))
  cov = jnp.where(free[:, None] & free[None, :], jnp.linalg.inv(info) * variance, 0.0)
  outlier = used & ~inlier
  predicted = r * data.sigma + data.observed  # theta wrapped near the observation
  return FitResult(theta=theta, covariance=cov, residuals=r, predicted=predicted, outlier=outlier,
                   scale=_robust_scale(r, inlier), step_norm=step_norm, damping=damping,
                   n_inliers=jnp.sum(inlier))


# --------------------------------------------------------------------------
# Public result and entry points.


