"""`identify` and `identify_batch`: logs in, an `Identification` out."""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke import friction
from jaxpoke.identification.bounds import DEFAULT_BOUNDS, Bounds
from jaxpoke.identification.closed_form import IdentificationError, mu_d_closed_form
from jaxpoke.identification.data import (
  DEFAULT_MODEL_ERROR,
  DEFAULT_POSE_NOISE,
  _check_noise,
  NUM_THETA,
  FitData,
  _check_guess,
  _free_mask,
  _pad,
  _parse_fit,
  _prepare,
  _Rows,
)
from jaxpoke.identification.flags import MissedRule, RowReasons
from jaxpoke.identification.result import Identification, summarise
from jaxpoke.identification.model import LOSSES, FitConfig
from jaxpoke.identification.solver import _robust_rho, fit_theta
from jaxpoke.identification.model import _residuals_and_jacobian
from jaxpoke.logs import PokeLog
from jaxpoke.objects import PlanarObject
from jaxpoke.programs import Program

# LM iterations (robust phase, refit on the inliers), for both entry points.
DEFAULT_ITERATIONS = (4, 2)


def _make_config(free, model, loss, jacobian, iterations, outlier_k, step, span,
                 bounds: Bounds) -> FitConfig:
  if model not in ("coupled", "energy"):
    raise IdentificationError(
      f"model must be 'coupled' or 'energy', got {model!r} (the fast table is built for one "
      "support layout, so it cannot fit the support spread)"
    )
  if loss not in LOSSES:
    raise IdentificationError(f"loss must be one of {LOSSES}, got {loss!r}")
  if jacobian not in ("autodiff", "fd"):
    raise IdentificationError(f"jacobian must be 'autodiff' or 'fd', got {jacobian!r}")
  if not isinstance(bounds, Bounds):
    raise IdentificationError(
      f"bounds must be a jaxpoke.identify.Bounds, got {type(bounds).__name__}"
    )
  try:
    robust, refit = (int(i) for i in iterations)
  except (TypeError, ValueError):
    raise IdentificationError(
      f"iterations must be (robust, refit) integers, got {iterations!r}"
    ) from None
  if robust < 0 or refit < 1:
    raise IdentificationError(
      f"iterations must be (robust >= 0, refit >= 1), got {iterations!r}"
    )
  lower, upper = bounds.theta()
  return FitConfig(
    model=model,
    free=tuple(bool(f) for f in free),
    loss=loss,
    robust_iterations=robust,
    refit_iterations=refit,
    outlier_k=float(outlier_k),
    jacobian=jacobian,
    step=float(step),
    span=float(span),
    lower=lower,
    upper=upper,
  )


def _theta0(obj: PlanarObject, rows: _Rows, free, e_r, combined, bounds: Bounds) -> np.ndarray:
  """Start: the guess, with mu_d from the median of eq. (32) over the usable rows."""
  theta = np.zeros(NUM_THETA)
  theta[0] = math.log(float(obj.mu_d))
  theta[2] = 0.0 if combined else math.log1p(0.5 if e_r is None else float(e_r))
  if free[0]:
    d = rows.data
    speed = np.exp(theta[2] * d.velocity_row) * np.linalg.norm(d.impulse, axis=1) / float(obj.mass)
    dist = np.linalg.norm(d.observed[:, :2], axis=1)
    mu = mu_d_closed_form(speed, dist)[d.used & (dist > 0)]
    mu = mu[np.isfinite(mu) & (mu > 0)]
    if mu.size:
      theta[0] = float(np.log(np.median(mu)))
  lower, upper = bounds.theta()
  # Start inside the bounds, off them: a start on a bound reads as a fit ending there.
  margin = 10 * 1e-3
  return np.where(free, np.clip(theta, np.add(lower, margin), np.subtract(upper, margin)), theta)


def _placeholder_rows(log) -> _Rows:
  """Rows of a log that cannot be fitted: all unused, so the batch runs around them."""
  n = len(log) if isinstance(log, PokeLog) and len(log) else 1
  data = FitData(
    points=np.zeros((n, 2)),
    impulse=np.tile([1.0, 0.0], (n, 1)),
    velocity_row=np.zeros(n),
    observed=np.zeros((n, 3)),
    sigma=np.ones((n, 3)),
    used=np.zeros(n, bool),
    contact_delay=np.zeros(n),
    seen=np.zeros((n, 3), bool),
  )
  reasons = RowReasons(
    reason=np.full(n, "", dtype="<U10"), shortest_slide=np.full(n, np.nan),
    angle_observed=np.zeros(n, bool),
  )
  return _Rows(data=data, observed=np.full((n, 3), np.nan), reasons=reasons, n_used=0,
               has_velocity=False, has_impulse=False)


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
def _batch_fn(config: FitConfig, chunk: int, single: bool = False):
  """jit(lax.map over blocks of `chunk` objects of vmap(fit_theta)); a single
  object's fit is waited for (jaxpoke.compiler), a batch's is a throughput."""

  def one(args):
    obj, data, theta0, free = args
    return fit_theta(obj, data, theta0, config, free=free)

  def run(objs, data, theta0, free):
    # Blocks one after another keep a block's slides in cache on a CPU.
    return jax.lax.map(one, (objs, data, theta0, free), batch_size=chunk)

  return Program("identify", run, repr((config, chunk)), latency=single)


def _e_r_low(fit, e_r, bounds: Bounds) -> float:
  """The least restitution a tool-velocity row can have, for the missed-row test."""
  return bounds.e_r[0] if ("e_r" in fit or e_r is None) else float(e_r)


def _prepare_logs(singles, logs, fit, e_r, pose_noise, model_error, rule, bounds, delays, strict):
  """Per log: rows, free mask, combined flag and the problem ('' if none).

  strict: raise the first problem (identify); else record it and go on (a
  batch fits the other objects).
  """
  rows_list, free_list, combined, problems = [], [], [], []
  for i, (o, lg) in enumerate(zip(singles, logs)):
    name = "log" if strict else f"logs[{i}]"
    try:
      rows = _prepare(o, lg, pose_noise, model_error, rule, bounds, _e_r_low(fit, e_r, bounds),
                      name, delays[i])
      free, comb = _free_mask(fit, rows, e_r is not None, name)
      problem = ""
    except IdentificationError as error:
      if strict:
        raise
      rows, free, comb, problem = _placeholder_rows(lg), np.zeros(NUM_THETA, bool), False, str(error)
    rows_list.append(rows)
    free_list.append(free)
    combined.append(comb)
    problems.append(problem)
  return rows_list, np.stack(free_list), combined, problems


def _run(stacked, singles, rows_list, free, combined, problems, object_ids, fit, e_r, config,
         bounds, chunk, theta0=None):
  """One jit-compiled fit of B prepared objects; (Identification, timing)."""
  t1 = time.perf_counter()
  if theta0 is None:
    theta0 = np.stack([
      _theta0(o, r, f, e_r, c, bounds) for o, r, f, c in zip(singles, rows_list, free, combined)
    ])
  n = max(len(r.observed) for r in rows_list)
  dtype = stacked.mass.dtype
  data = FitData(*[np.stack(x) for x in zip(*[_pad(r.data, n) for r in rows_list])])
  # Converted on the host: an eager jnp conversion compiles a program per shape.
  data = jax.tree.map(lambda x: np.asarray(x, dtype if x.dtype.kind == "f" else x.dtype), data)
  args = (stacked, data, np.asarray(theta0, dtype), np.asarray(free))
  compiled = _batch_fn(config, int(chunk), len(rows_list) == 1).compiled(*args)
  t2 = time.perf_counter()
  result = jax.block_until_ready(compiled(*args))
  t3 = time.perf_counter()
  out = summarise(stacked, rows_list, result, free, "e_r" in fit, combined, problems,
                   object_ids, bounds)
  timing = {"compile_s": t2 - t1, "run_s": t3 - t2, "summarise_s": time.perf_counter() - t3}
  return out, timing


def _log_object_id(log) -> str:
  if isinstance(log, PokeLog) and len(log):
    return str(log.object_id[0])
  return ""


def identify_batch(
  obj_guesses: Sequence[PlanarObject] | PlanarObject | Mapping[str, PlanarObject],
  logs: Sequence[PokeLog] | PokeLog,
  model: str = "coupled",
  fit: Sequence[str] = ("mu_d", "support", "e_r"),
  *,
  e_r: float | None = None,
  pose_noise: tuple[float, float] = DEFAULT_POSE_NOISE,
  model_error: tuple[float, float] = DEFAULT_MODEL_ERROR,
  loss: str = "huber",
  iterations: tuple[int, int] = DEFAULT_ITERATIONS,
  outlier_k: float = 4.0,
  jacobian: str = "fd",
  step: float = friction.LOG_TIME_STEP,
  span: float = friction.LOG_TIME_SPAN,
  flag_options: dict | None = None,
  bounds: Bounds = DEFAULT_BOUNDS,
  contact_delay=None,
  chunk: int = 64,
  return_timing: bool = False,
):
  """`identify` for B objects in one jit-compiled, vmapped fit.

  Two forms:

  - obj_guesses a sequence of B objects of one structure (same shape and
    support kind, same number of support points and contour vertices), or
    one stacked PlanarObject with (B, ...) leaves, and logs B PokeLogs, one
    per object: returns one batched `Identification` (`result[i]` is
    object i's).
  - obj_guesses a mapping object_id -> guess (an object table) and logs one
    PokeLog (or several) holding many objects: the rows are split by
    object_id, objects of one structure are fitted together, and a dict
    object_id -> `Identification` comes back, in the order the objects first
    appear in the logs. An object of the log without a guess, or a guess
    without rows, is reported invalid with the reason (obj None).

  A log that cannot be fitted (no usable row, too few pokes, ...) does not
  stop the others: its object is returned invalid with the reason, NaN
  estimates.

  Args:
    chunk: objects per vmapped block (blocks run one after another).
    return_timing: also return {"prepare_s", "compile_s", "run_s",
      "summarise_s"} (compile is lowering + XLA compile of the whole fit);
      with a mapping, summed over the structure groups.
    contact_delay: as in `identify`: one number for all rows, or one entry
      (a number or an (N_i,) array) per log (a mapping: per object_id).
    Others as in `identify` (the same defaults, so that one log gives the
    same estimate through either); one configuration for all objects, with
    e_r left out per object where its log has no tool-velocity row.
  """
  options = dict(model=model, fit=fit, e_r=e_r, pose_noise=pose_noise, model_error=model_error,
                 loss=loss,
                 iterations=iterations, outlier_k=outlier_k, jacobian=jacobian, step=step,
                 span=span, flag_options=flag_options, bounds=bounds, chunk=chunk)
  if isinstance(obj_guesses, Mapping):
    out, timing = _identify_table(obj_guesses, logs, contact_delay, options)
    return (out, timing) if return_timing else out
  t0 = time.perf_counter()
  singles = _as_list(obj_guesses)
  logs = [logs] if isinstance(logs, PokeLog) else list(logs)
  if not logs or len(singles) != len(logs):
    raise IdentificationError(
      f"identify_batch needs one log per object, got {len(singles)} objects and {len(logs)} logs"
      " (or pass a mapping object_id -> guess and the whole log)"
    )
  fit = _parse_fit(fit)
  rule = MissedRule.from_options(flag_options)
  _check_noise(pose_noise, model_error)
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
  delays = (
    [contact_delay] * len(logs)
    if contact_delay is None or np.ndim(contact_delay) == 0
    else list(contact_delay)
  )
  if len(delays) != len(logs):
    raise IdentificationError(
      f"contact_delay needs one entry per log ({len(logs)}), got {len(delays)}"
    )
  rows_list, free, combined, problems = _prepare_logs(
    singles, logs, fit, e_r, pose_noise, model_error, rule, bounds, delays, strict=False
  )
  config = _make_config(free.any(0), model, loss, jacobian, iterations, outlier_k, step, span,
                        bounds)
  ids = [_log_object_id(lg) for lg in logs]
  prepare_s = time.perf_counter() - t0
  out, timing = _run(stacked, singles, rows_list, free, combined, problems, ids, fit, e_r, config,
                     bounds, chunk)
  timing = {"prepare_s": prepare_s, **timing}
  return (out, timing) if return_timing else out


def _structure(obj: PlanarObject):
  """What must agree for objects to be stacked in one batch."""
  leaves, treedef = jax.tree.flatten(obj)
  return treedef, tuple((np.shape(x), np.asarray(x).dtype.str) for x in leaves)


def _failed(object_id: str, reason: str, n: int) -> Identification:
  nan, nan2 = np.float64(np.nan), np.full(2, np.nan)
  return Identification(
    valid=False, reason=reason, object_id=object_id, mu_d=nan, support_spread=nan, e_r=nan,
    com_offset=nan2, mu_d_se=nan, support_spread_se=nan, e_r_se=nan, com_offset_se=nan2, dof=0,
    combination=None, residuals=np.full((n, 3), np.nan), row_flags=("",) * n,
    outlier=np.zeros(n, bool), missed=np.zeros(n, bool), unusable=np.zeros(n, bool), obj=None,
    n_used=0, converged=False, message=f"not fitted: {reason}",
  )


def _identify_table(table: Mapping[str, PlanarObject], logs, contact_delay, options):
  """identify_batch's mapping form: dict object_id -> Identification."""
  from jaxpoke.logs import concatenate

  logs = [logs] if isinstance(logs, PokeLog) else list(logs)
  for i, lg in enumerate(logs):
    if not isinstance(lg, PokeLog):
      raise IdentificationError(f"logs[{i}] must be a jaxpoke.logs.PokeLog, got {type(lg).__name__}")
  parts: dict[str, list[PokeLog]] = {}
  for lg in logs:
    for object_id, rows in lg.by_object().items():
      parts.setdefault(object_id, []).append(rows)
  per_object = {
    k: v[0] if len(v) == 1 else concatenate(v, meta={}) for k, v in parts.items()
  }
  if contact_delay is not None and np.ndim(contact_delay) == 0:
    delay_of = lambda k: contact_delay
  elif contact_delay is None:
    delay_of = lambda k: None
  elif isinstance(contact_delay, Mapping):
    delay_of = lambda k: contact_delay.get(k)
  else:
    raise IdentificationError(
      "with an object table, contact_delay must be one number or a mapping object_id -> delay"
    )
  results: dict[str, Identification] = {}
  for object_id, lg in per_object.items():
    if object_id not in table:
      results[object_id] = _failed(
        object_id, f"no guess for object {object_id!r} in the object table "
        f"(it has {sorted(table)[:6]})", len(lg)
      )
  groups: dict = {}
  for object_id in per_object:
    if object_id in table:
      _check_guess(table[object_id], f"obj_guesses[{object_id!r}]")
      groups.setdefault(_structure(table[object_id]), []).append(object_id)
  timing = {"prepare_s": 0.0, "compile_s": 0.0, "run_s": 0.0, "summarise_s": 0.0}
  for members in groups.values():
    batch, t = identify_batch(
      [table[k] for k in members], [per_object[k] for k in members],
      contact_delay=[delay_of(k) for k in members], return_timing=True, **options,
    )
    for key in timing:
      timing[key] += t[key]
    for i, k in enumerate(members):
      one = batch[i]
      n = len(per_object[k])
      trim = lambda x: x[:n]
      results[k] = dataclasses.replace(
        one, residuals=trim(one.residuals), row_flags=one.row_flags[:n], outlier=trim(one.outlier),
        missed=trim(one.missed), unusable=trim(one.unusable),
      )
  for object_id in table:
    if object_id not in per_object:
      results[object_id] = _failed(object_id, f"the logs have no rows of {object_id!r}", 0)
  order = list(per_object) + [k for k in table if k not in per_object]
  return {k: results[k] for k in order}, timing


def identify(
  obj_guess: PlanarObject,
  log: PokeLog,
  model: str = "coupled",
  fit: Sequence[str] = ("mu_d", "support", "e_r"),
  *,
  e_r: float | None = None,
  pose_noise: tuple[float, float] = DEFAULT_POSE_NOISE,
  model_error: tuple[float, float] = DEFAULT_MODEL_ERROR,
  loss: str = "huber",
  iterations: tuple[int, int] = DEFAULT_ITERATIONS,
  outlier_k: float = 4.0,
  jacobian: str = "fd",
  step: float = friction.LOG_TIME_STEP,
  span: float = friction.LOG_TIME_SPAN,
  flag_options: dict | None = None,
  bounds: Bounds = DEFAULT_BOUNDS,
  contact_delay=None,
  solver: str = "lm",
) -> Identification:
  """Identifies one object's friction parameters from its poke log.

  Args:
    obj_guess: the object with nominal values; mass, inertia, shape and the
      support layout are taken as known, mu_d is the start where eq. (32)
      cannot give one.
    log: one object's `PokeLog`. An end orientation may be missing (NaN) on
      any row: that row is fitted on its end position.
    model: "coupled" (default) or "energy" (the paper's decoupled model).
    fit: names from PARAMETERS ("mu_d", "support", "e_r", "com_offset").
      "e_r" is dropped (reported NaN) where no row gives a tool velocity.
      With tool velocities only, mu_d and e_r are not identifiable apart:
      the fit reports their combination (1 + e_r)^2 / mu_d
      (`Identification.combination`) and NaN for each.
    e_r: restitution for tool-velocity rows when "e_r" is not fitted; the
      start when it is (default 0.5).
    pose_noise: ([m], [rad]) std of one logged pose; sets the residual
      scale, hence the robust loss threshold and the outlier flags.
    model_error: (share of the displacement, share of the turn): the
      friction model's own error, one standard deviation, added to the
      residual scale (`data.residual_scale`); (0, 0) trusts the model fully.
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
    flag_options: `flags.MissedRule` fields: ratio (a row is missed below
      this share of its shortest plausible slide, default 0.2),
      position_tolerance [m] and angle_tolerance [rad] (missed when it moved
      no more), min_speed [m/s] (a measured impulse below min_speed * m is
      no contact).
    bounds: `Bounds` of the fitted parameters (default mu_d in (0.01, 1.5]);
      the fit stays inside them and a fit that ends on one is invalid.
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
    An `Identification`; check `valid` (and `reason`) before using it. The
    same log through `identify_batch` gives the same estimate.

  Raises:
    IdentificationError (a ValueError): empty log, no usable rows, fewer
      usable pokes than parameters, a non-finite guess, tool-velocity rows
      without e_r, an unknown option.
  """
  _check_guess(obj_guess)
  fit = _parse_fit(fit)
  rule = MissedRule.from_options(flag_options)
  _check_noise(pose_noise, model_error)
  if solver not in ("lm", "lbfgs"):
    raise IdentificationError(f"solver must be 'lm' or 'lbfgs', got {solver!r}")
  rows_list, free, combined, problems = _prepare_logs(
    [obj_guess], [log], fit, e_r, pose_noise, model_error, rule, bounds, [contact_delay],
    strict=True
  )
  config = _make_config(free[0], model, loss, jacobian, iterations, outlier_k, step, span, bounds)
  stacked = jax.tree.map(lambda x: jax.device_put(np.asarray(x)[None]), obj_guess)
  theta0 = np.stack([_theta0(obj_guess, rows_list[0], free[0], e_r, combined[0], bounds)])
  if solver == "lbfgs":
    dtype = obj_guess.mass.dtype
    data = jax.tree.map(
      lambda x: jnp.asarray(x, dtype if x.dtype.kind == "f" else x.dtype), rows_list[0].data
    )
    theta0 = np.asarray(_lbfgs(obj_guess, data, jnp.asarray(theta0[0], dtype), config))[None]
    config = dataclasses.replace(config, robust_iterations=0, refit_iterations=1)
  out, _ = _run(stacked, [obj_guess], rows_list, free, combined, problems,
                [_log_object_id(log)], fit, e_r, config, bounds, 1, theta0)
  return out[0]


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
