"""`identify` and `identify_batch`: logs in, an `Identification` out."""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke import friction
from jaxpoke.identification.closed_form import IdentificationError, mu_d_closed_form
from jaxpoke.identification.data import (
  DEFAULT_POSE_NOISE,
  NUM_THETA,
  FitData,
  _check_guess,
  _free_mask,
  _pad,
  _parse_fit,
  _prepare,
  _Rows,
)
from jaxpoke.identification.model import LOSSES, FitConfig, fitted_object
from jaxpoke.identification.solver import FitResult, _robust_rho, fit_theta
from jaxpoke.identification.model import _residuals_and_jacobian
from jaxpoke.logs import PokeLog
from jaxpoke.objects import PlanarObject

# A fit has converged when its last accepted LM step moved theta less than
# this (log units: 0.1% in mu_d and s).
CONVERGED_STEP = 1e-3


@dataclasses.dataclass(frozen=True, eq=False)
class Identification:
  """What `identify` found (numpy; `identify_batch` adds a leading (B,) axis).

  mu_d, support_spread, e_r: () estimates; support_spread is 1 when not
    fitted; e_r is NaN when not fitted or not identifiable.
  com_offset: (2,) [m] CoM shift found in the body axes, NaN if not fitted.
  mu_d_se, support_spread_se, e_r_se: () standard errors (NaN if not fitted);
    com_offset_se: (2,) [m].
  residuals: (N, 3) [m, m, rad] predicted minus observed displacement, for
    every row with an observed outcome (missed rows too), NaN otherwise.
  outlier: (N,) rows flagged as outliers and left out of the final fit.
  missed: (N,) rows flagged missed by `logs.flag_rows`: never fitted.
  unusable: (N,) rows with a non-finite value the fit needs: never fitted.
  obj: the fitted PlanarObject (leaves (B, ...) in a batch).
  n_used: () rows in the final fit (usable minus outliers).
  converged: () bool.
  message: str (a tuple of B strings in a batch).
  """

  mu_d: Any
  support_spread: Any
  e_r: Any
  com_offset: Any
  mu_d_se: Any
  support_spread_se: Any
  e_r_se: Any
  com_offset_se: Any
  residuals: Any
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
      out[f.name] = jax.tree.map(lambda x: x[i], v) if f.name == "obj" else v[i]
    return Identification(**out)

  def __len__(self) -> int:
    return len(self.message) if isinstance(self.message, tuple) else 1


def _make_config(free, model, loss, jacobian, iterations, outlier_k, step, span) -> FitConfig:
  if model not in ("coupled", "energy"):
    raise IdentificationError(
      f"model must be 'coupled' or 'energy', got {model!r} (the fast table is built for one "
      "support layout, so it cannot fit the support spread)"
    )
  if loss not in LOSSES:
    raise IdentificationError(f"loss must be one of {LOSSES}, got {loss!r}")
  if jacobian not in ("autodiff", "fd"):
    raise IdentificationError(f"jacobian must be 'autodiff' or 'fd', got {jacobian!r}")
  robust, refit = iterations
  return FitConfig(
    model=model,
    free=tuple(bool(f) for f in free),
    loss=loss,
    robust_iterations=int(robust),
    refit_iterations=int(refit),
    outlier_k=float(outlier_k),
    jacobian=jacobian,
    step=float(step),
    span=float(span),
  )


def _theta0(obj: PlanarObject, rows: _Rows, free, e_r) -> np.ndarray:
  """Start: the guess, with mu_d from the median of eq. (32) over the usable rows."""
  theta = np.zeros(NUM_THETA)
  theta[0] = math.log(float(obj.mu_d))
  theta[2] = math.log1p(0.5 if e_r is None else float(e_r))
  if free[0]:
    d = rows.data
    speed = np.exp(theta[2] * d.velocity_row) * np.linalg.norm(d.impulse, axis=1) / float(obj.mass)
    dist = np.linalg.norm(d.observed[:, :2], axis=1)
    mu = mu_d_closed_form(speed, dist)[d.used & (dist > 0)]
    mu = mu[np.isfinite(mu) & (mu > 0)]
    if mu.size:
      theta[0] = float(np.log(np.median(mu)))
  return theta


def _summarise(
  objs: PlanarObject,
  rows_list: Sequence[_Rows],
  result: FitResult,
  free: np.ndarray,
  wants_e_r: bool,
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
  step = np.asarray(result.step_norm, float)
  damping = np.asarray(result.damping, float)
  n_in = np.asarray(result.n_inliers).astype(int)
  residuals, outlier, missed, unusable, messages, converged = [], [], [], [], [], []
  for b, rows in enumerate(rows_list):
    k = len(rows.observed)
    res = predicted[b, :k] - rows.observed
    res[:, 2] = np.mod(res[:, 2] + np.pi, 2 * np.pi) - np.pi
    residuals.append(pad_rows(res, np.nan))
    outlier.append(pad_rows(outlier_all[b, :k], False))
    missed.append(pad_rows(rows.missed, False))
    unusable.append(pad_rows(rows.unusable, False))
    ok = bool(step[b] < CONVERGED_STEP and damping[b] < 1e4 and np.all(np.isfinite(theta[b])))
    converged.append(ok)
    flagged = np.flatnonzero(outlier_all[b, :k])
    text = (
      f"{'converged' if ok else 'not converged'} (last step {step[b]:.2g}); "
      f"{n_in[b]} rows fitted; outliers {flagged.tolist()}; "
      f"missed {np.flatnonzero(rows.missed).tolist()}; "
      f"unusable {np.flatnonzero(rows.unusable).tolist()}"
    )
    if wants_e_r and not free[b, 2]:
      text += "; e_r not identifiable (no tool-velocity rows)"
    messages.append(text)
  fitted = jax.vmap(fitted_object)(objs, jnp.asarray(theta, objs.mass.dtype))
  return Identification(
    mu_d=mu,
    support_spread=s,
    e_r=np.where(free[:, 2], a - 1, np.nan),
    com_offset=np.where(free[:, 3:5], theta[:, 3:5], np.nan),
    mu_d_se=mu * se[:, 0],
    support_spread_se=s * se[:, 1],
    e_r_se=a * se[:, 2],
    com_offset_se=se[:, 3:5],
    residuals=np.stack(residuals),
    outlier=np.stack(outlier),
    missed=np.stack(missed),
    unusable=np.stack(unusable),
    obj=fitted,
    n_used=n_in,
    converged=np.array(converged),
    message=tuple(messages),
  )


def _as_list(obj_guesses) -> list[PlanarObject]:
  if isinstance(obj_guesses, PlanarObject):
    if np.ndim(obj_guesses.mass) == 0:
      return [obj_guesses]
    return [jax.tree.map(lambda x: x[i], obj_guesses) for i in range(np.shape(obj_guesses.mass)[0])]
  return list(obj_guesses)


def _stack(items: Sequence[PlanarObject]) -> PlanarObject:
  try:
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *items)
  except ValueError as e:
    raise IdentificationError(
      "obj_guesses must share one structure (shape, support kind, number of support points "
      f"and contour vertices) to be stacked; group them first ({e})"
    ) from None


@functools.lru_cache(maxsize=32)
def _batch_fn(config: FitConfig, chunk: int):
  """jit(lax.map over blocks of `chunk` objects of vmap(fit_theta))."""

  def one(args):
    obj, data, theta0, free = args
    return fit_theta(obj, data, theta0, config, free=free)

  @jax.jit
  def run(objs, data, theta0, free):
    # Blocks one after another keep a block's slides in cache on a CPU.
    return jax.lax.map(one, (objs, data, theta0, free), batch_size=chunk)

  return run


def identify_batch(
  obj_guesses: Sequence[PlanarObject] | PlanarObject,
  logs: Sequence[PokeLog],
  model: str = "coupled",
  fit: Sequence[str] = ("mu_d", "support", "e_r"),
  *,
  e_r: float | None = None,
  pose_noise: tuple[float, float] = DEFAULT_POSE_NOISE,
  loss: str = "huber",
  iterations: tuple[int, int] = (4, 2),
  outlier_k: float = 4.0,
  jacobian: str = "fd",
  step: float = friction.LOG_TIME_STEP,
  span: float = friction.LOG_TIME_SPAN,
  flag_options: dict | None = None,
  contact_delay=None,
  chunk: int = 64,
  return_timing: bool = False,
):
  """`identify` for B objects in one jit-compiled, vmapped fit.

  Args:
    obj_guesses: B objects of one structure (same shape and support kind,
      same number of support points and contour vertices), or one stacked
      PlanarObject with (B, ...) leaves.
    logs: B PokeLogs, one per object; padded to the longest with masks.
    chunk: objects per vmapped block (blocks run one after another).
    jacobian: "fd" by default here: three slides per iteration instead of
      forward mode's ~8-slide cost, same optimum (see FitConfig).
    return_timing: also return {"prepare_s", "compile_s", "run_s",
      "summarise_s"} (compile is lowering + XLA compile of the whole fit).
    contact_delay: as in `identify`: one number for all rows, or one entry
      (a number or an (N_i,) array) per log.
    Others as in `identify`; one configuration for all objects, with e_r left
    out per object where its log has no tool-velocity row.

  Returns:
    An `Identification` with a leading (B,) axis (`result[i]` is object
    i's), and the timing dict if asked.
  """
  t0 = time.perf_counter()
  singles = _as_list(obj_guesses)
  logs = list(logs)
  if not logs or len(singles) != len(logs):
    raise IdentificationError(
      f"identify_batch needs one log per object, got {len(singles)} objects and {len(logs)} logs"
    )
  fit = _parse_fit(fit)
  stacked = (
    obj_guesses
    if (isinstance(obj_guesses, PlanarObject) and np.ndim(obj_guesses.mass))
    else _stack(singles)
  )
  bad = [
    name
    for name, x in vars(stacked).items()
    if name not in ("shape", "support") and not np.all(np.isfinite(np.asarray(x)))
  ]
  if bad:
    raise IdentificationError(f"obj_guesses have non-finite fields {bad}: give finite guesses")
  rows_list, free_list, theta0 = [], [], []
  delays = (
    [contact_delay] * len(logs)
    if contact_delay is None or np.ndim(contact_delay) == 0
    else list(contact_delay)
  )
  if len(delays) != len(logs):
    raise IdentificationError(
      f"contact_delay needs one entry per log ({len(logs)}), got {len(delays)}"
    )
  for i, (o, lg) in enumerate(zip(singles, logs)):
    rows = _prepare(o, lg, pose_noise, flag_options, f"logs[{i}]", delays[i])
    free = _free_mask(fit, rows, e_r is not None, f"logs[{i}]")
    rows_list.append(rows)
    free_list.append(free)
    theta0.append(_theta0(o, rows, free, e_r))
  free = np.stack(free_list)
  config = _make_config(free.any(0), model, loss, jacobian, iterations, outlier_k, step, span)
  n = max(len(r.observed) for r in rows_list)
  dtype = stacked.mass.dtype
  data = FitData(*[np.stack(x) for x in zip(*[_pad(r.data, n) for r in rows_list])])
  data = jax.tree.map(lambda x: jnp.asarray(x, dtype if x.dtype.kind == "f" else x.dtype), data)
  args = (stacked, data, jnp.asarray(np.stack(theta0), dtype), jnp.asarray(free))
  t1 = time.perf_counter()
  compiled = _batch_fn(config, int(chunk)).lower(*args).compile()
  t2 = time.perf_counter()
  result = jax.block_until_ready(compiled(*args))
  t3 = time.perf_counter()
  out = _summarise(stacked, rows_list, result, free, "e_r" in fit)
  timing = {
    "prepare_s": t1 - t0,
    "compile_s": t2 - t1,
    "run_s": t3 - t2,
    "summarise_s": time.perf_counter() - t3,
  }
  return (out, timing) if return_timing else out


def identify(
  obj_guess: PlanarObject,
  log: PokeLog,
  model: str = "coupled",
  fit: Sequence[str] = ("mu_d", "support", "e_r"),
  *,
  e_r: float | None = None,
  pose_noise: tuple[float, float] = DEFAULT_POSE_NOISE,
  loss: str = "huber",
  iterations: tuple[int, int] = (5, 3),
  outlier_k: float = 4.0,
  jacobian: str = "fd",
  step: float = friction.LOG_TIME_STEP,
  span: float = friction.LOG_TIME_SPAN,
  flag_options: dict | None = None,
  contact_delay=None,
  solver: str = "lm",
) -> Identification:
  """Identifies one object's friction parameters from its poke log.

  Args:
    obj_guess: the object with nominal values; mass, inertia, shape and the
      support layout are taken as known, mu_d is the start where eq. (32)
      cannot give one.
    log: one object's `PokeLog`.
    model: "coupled" (default) or "energy" (the paper's decoupled model).
    fit: names from PARAMETERS ("mu_d", "support", "e_r", "com_offset").
      "e_r" is dropped (reported NaN) where no row gives a tool velocity.
    e_r: restitution for tool-velocity rows when "e_r" is not fitted; the
      start when it is (default 0.5).
    pose_noise: ([m], [rad]) std of one logged pose; sets the residual
      scale, hence the robust loss threshold and the outlier flags.
    loss: "huber", "cauchy" or "l2".
    iterations: (robust, refit) LM iterations before and after the outliers
      are flagged and dropped.
    outlier_k: rows with a residual component beyond outlier_k robust scales
      (1.4826 MAD, at least the nominal noise) are outliers.
    jacobian: "fd" (finite differences, the default) or "autodiff" (forward
      mode). Forward mode differentiates the coupled integrator's steps
      exactly, and at the default step that tangent is unreliable for fast
      spins: on one MuJoCo-made Box 1 poke at 10.5 rad/s it gave d turn /
      d log s = 12.1 against -4.2 by central differences, and the fit
      stalled at a support spread 29% off (experiments/identify_mujoco.py).
    step, span: coupled integrator settings (coarser is faster, less exact).
    flag_options: keyword arguments of `logs.flag_rows` (missed tolerances).
    contact_delay: [s] per row ((N,)) or for all rows: time from contact
      onset to the centroid of the contact force (half the duration of a
      constant push; a robot strike's from its force trace). None (0): an
      instantaneous impact, the paper's model. Friction acts during a long
      contact, so that the rest pose falls short of the impulsive one by
      about twist * delay (`model._delayed`). Measured in
      experiments/identify_mujoco.py: the 2 ms MuJoCo pushes bias mu_d by
      +0.6% without it (+0.02% with it); 30-40 ms Panda strikes bias e_r
      by -51% (-18% with it: friction during those strikes exceeds
      mu_d m g, which the first-order term does not know).
    solver: "lm" (Levenberg-Marquardt, default) or "lbfgs" (optax.lbfgs on
      the robust loss, then one LM refit pass for outliers and errors).

  Returns:
    An `Identification`.

  Raises:
    IdentificationError (a ValueError): empty log, no usable rows, fewer
      usable pokes than parameters, a non-finite guess, mu_d with e_r from
      tool velocities alone, an unknown option.
  """
  _check_guess(obj_guess)
  fit = _parse_fit(fit)
  rows = _prepare(obj_guess, log, pose_noise, flag_options, contact_delay=contact_delay)
  free = _free_mask(fit, rows, e_r is not None)
  config = _make_config(free, model, loss, jacobian, iterations, outlier_k, step, span)
  dtype = obj_guess.mass.dtype
  theta0 = jnp.asarray(_theta0(obj_guess, rows, free, e_r), dtype)
  data = jax.tree.map(
    lambda x: jnp.asarray(x, dtype if x.dtype.kind == "f" else x.dtype), rows.data
  )
  if solver == "lbfgs":
    theta0 = _lbfgs(obj_guess, data, theta0, config)
    config = dataclasses.replace(config, robust_iterations=0, refit_iterations=1)
  elif solver != "lm":
    raise IdentificationError(f"solver must be 'lm' or 'lbfgs', got {solver!r}")
  result = _fit_jit(obj_guess, data, theta0, config)
  batched = lambda x: jax.tree.map(lambda y: jnp.asarray(y)[None], x)
  out = _summarise(batched(obj_guess), [rows], batched(result), free[None], "e_r" in fit)
  return out[0]


@functools.partial(jax.jit, static_argnums=(3,))
def _fit_jit(obj, data, theta0, config):
  return fit_theta(obj, data, theta0, config)


@functools.partial(jax.jit, static_argnums=(3, 4))
def _lbfgs(obj, data, theta0, config, max_steps: int = 50):
  """optax.lbfgs with zoom line search on the robust loss, over the free entries."""
  import optax

  free = jnp.asarray(config.free)

  def value(z):
    r, _ = _residuals_and_jacobian(obj, data, jnp.where(free, z, theta0), config)
    return jnp.sum(jnp.where(data.used[:, None], _robust_rho(r, config.loss, config.delta), 0.0))

  opt = optax.lbfgs()
  value_and_grad = optax.value_and_grad_from_state(value)

  def body(carry, _):
    z, state = carry
    v, g = value_and_grad(z, state=state)
    updates, state = opt.update(g, state, z, value=v, grad=g, value_fn=value)
    return (optax.apply_updates(z, updates), state), None

  (z, _), _ = jax.lax.scan(body, (theta0, opt.init(theta0)), None, length=max_steps)
  return jnp.where(free, z, theta0)
