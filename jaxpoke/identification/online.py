"""Online identification: refine the estimate with each poke of an episode.

An optax-style factory: `online_identifier(obj_guess, ...)` returns pure
`init()` / `update(state, poke)` functions over an `OnlineState`. Each update
appends the poke to a fixed-size buffer and runs a few robust Gauss-Newton
(LM) steps from the previous estimate on the buffered pokes plus a Gaussian
prior around the guess: the MAP estimate, warm-started, so it is exact after
enough steps and never double counts a poke. Fixed shapes: one compilation.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke import friction
from jaxpoke.identification.data import (
  DEFAULT_POSE_NOISE,
  NUM_THETA,
  FitData,
  _check_guess,
  _parse_fit,
)
from jaxpoke.identification.model import INDEX, FitConfig
from jaxpoke.identification.solver import fit_theta
from jaxpoke.impact import delivered_impulse
from jaxpoke.logs import PokeLog, relative_displacement

# Prior standard deviations around the guess, in theta units (log mu_d,
# log s, log(1 + e_r), com [m], com [m]): a factor ~1.6 on mu_d, 30% on s.
DEFAULT_PRIOR_SD = (0.5, 0.3, 0.3, 0.02, 0.02)


class Poke(NamedTuple):
  """One logged poke (arrays; NaN where not measured).

  point: (2,) [m] body-frame contact point.
  impulse: (2,) [N s] body frame, NaN if not measured.
  tool_velocity: (2,) [m/s] body frame, NaN if not logged.
  directional_mass: () [kg], NaN if unknown.
  displacement: (3,) [m, m, rad] observed rest pose relative to the start
    (`logs.relative_displacement`).
  contact_delay: () [s] from contact onset to the contact force's centroid
    (0: an instantaneous impact; see `identify`'s contact_delay).
  """

  point: jax.Array
  impulse: jax.Array
  tool_velocity: jax.Array
  directional_mass: jax.Array
  displacement: jax.Array
  contact_delay: jax.Array = 0.0


def poke_from_log(log: PokeLog, i: int) -> Poke:
  """Row i of a log as a `Poke`."""
  return Poke(
    point=log.contact_point[i],
    impulse=log.impulse[i],
    tool_velocity=log.tool_velocity[i],
    directional_mass=log.directional_mass[i],
    displacement=relative_displacement(log)[i],
  )


class OnlineState(NamedTuple):
  """theta: (5,) estimate; covariance: (5, 5); data: FitData with `capacity`
  rows; count: () pokes seen (the buffer keeps the latest `capacity`)."""

  theta: jax.Array
  covariance: jax.Array
  data: FitData
  count: jax.Array


class OnlineIdentifier(NamedTuple):
  init: Callable[[], OnlineState]
  update: Callable[[OnlineState, Poke], OnlineState]
  estimate: Callable[[OnlineState], dict]


def online_identifier(
  obj_guess,
  fit: Sequence[str] = ("mu_d", "support"),
  *,
  e_r: float | None = None,
  capacity: int = 32,
  steps: int = 2,
  prior_sd: Sequence[float] = DEFAULT_PRIOR_SD,
  pose_noise: tuple[float, float] = DEFAULT_POSE_NOISE,
  loss: str = "huber",
  model: str = "coupled",
  jacobian: str = "fd",
  missed_tolerance: tuple[float, float] = (1e-3, 5e-3),
) -> OnlineIdentifier:
  """An online identifier for one object.

  Args:
    obj_guess: the nominal object (the prior mean).
    fit: names from PARAMETERS; e_r is fitted only once a tool-velocity poke
      arrives (before that it stays at its start).
    e_r: restitution start (default 0.5) or, if "e_r" is not fitted, the
      value used for tool-velocity pokes.
    capacity: pokes kept (the oldest drop out of the fit, not of the prior).
    steps: LM iterations per update.
    jacobian: "fd" by default (about 3x cheaper per update than forward mode).
    prior_sd: (5,) prior standard deviation in theta units.
    pose_noise: ([m], [rad]) std of one logged pose.
    missed_tolerance: ([m], [rad]) a poke that moved less is missed and
      skipped (as `logs.flag_rows`).

  Returns:
    OnlineIdentifier(init, update, estimate), pure and jit-compiled.
  """
  _check_guess(obj_guess)
  fit = _parse_fit(fit)
  if e_r is None and "e_r" not in fit:
    e_r_value = math.nan  # tool-velocity pokes are then refused (row unused)
  else:
    e_r_value = 0.5 if e_r is None else float(e_r)
  free = np.zeros(NUM_THETA, bool)
  for p in fit:
    free[list(INDEX[p])] = True
  config = FitConfig(
    model=model,
    free=tuple(bool(f) for f in free),
    loss=loss,
    robust_iterations=int(steps),
    refit_iterations=0,
    jacobian=jacobian,
    step=friction.LOG_TIME_STEP,
    span=friction.LOG_TIME_SPAN,
  )
  dtype = obj_guess.mass.dtype
  theta_prior = np.zeros(NUM_THETA)
  theta_prior[0] = math.log(float(obj_guess.mu_d))
  theta_prior[2] = math.log1p(e_r_value) if math.isfinite(e_r_value) else 0.0
  theta_prior = jnp.asarray(theta_prior, dtype)
  prior_sd = jnp.asarray(prior_sd, dtype)
  mass = obj_guess.mass
  sxy, sth = pose_noise

  def init() -> OnlineState:
    z = lambda *s: jnp.zeros((capacity,) + s, dtype)
    data = FitData(
      points=z(2),
      impulse=z(2).at[:, 0].set(1.0),
      velocity_row=z(),
      observed=z(3),
      sigma=jnp.ones((capacity, 3), dtype),
      used=jnp.zeros(capacity, bool),
      contact_delay=z(),
      seen=jnp.zeros((capacity, 3), bool),
    )
    cov = jnp.diag(jnp.where(jnp.asarray(free), prior_sd**2, 0.0))
    return OnlineState(theta=theta_prior, covariance=cov, data=data, count=jnp.zeros((), jnp.int32))

  @jax.jit
  def update(state: OnlineState, poke: Poke) -> OnlineState:
    poke = jax.tree.map(lambda x: jnp.asarray(x, dtype), poke)
    has_impulse = jnp.all(jnp.isfinite(poke.impulse))
    speed = jnp.linalg.norm(jnp.nan_to_num(poke.tool_velocity))
    lam = jnp.nan_to_num(poke.directional_mass, nan=0.0)
    has_velocity = jnp.all(jnp.isfinite(poke.tool_velocity)) & (lam > 0) & (speed > 0)
    base = (
      jnp.nan_to_num(poke.tool_velocity)
      / jnp.maximum(speed, 1e-12)
      * delivered_impulse(speed, mass, jnp.maximum(lam, 1e-6), 0.0)
    )
    velocity_row = ~has_impulse & has_velocity
    impulse = jnp.where(has_impulse, jnp.nan_to_num(poke.impulse), base)
    disp = poke.displacement
    # An end orientation alone may be missing: the poke is fitted on its position.
    finite = jnp.all(jnp.isfinite(disp[:2])) & jnp.all(jnp.isfinite(poke.point))
    moved = (jnp.linalg.norm(jnp.nan_to_num(disp[:2])) > missed_tolerance[0]) | (
      jnp.abs(jnp.nan_to_num(disp[2])) > missed_tolerance[1]
    )
    usable_e_r = has_impulse | jnp.asarray("e_r" in fit or math.isfinite(e_r_value))
    used = finite & moved & (has_impulse | has_velocity) & usable_e_r
    seen = jnp.isfinite(disp) & used
    disp = jnp.nan_to_num(disp)
    sig_xy = jnp.sqrt(2 * sxy**2 + jnp.sum(disp[:2] ** 2) * sth**2)
    k = state.count % capacity
    d = state.data
    data = FitData(
      points=d.points.at[k].set(jnp.nan_to_num(poke.point)),
      impulse=d.impulse.at[k].set(jnp.where(used, impulse, jnp.array([1.0, 0.0], dtype))),
      velocity_row=d.velocity_row.at[k].set(velocity_row.astype(dtype)),
      observed=d.observed.at[k].set(jnp.where(used, disp, 0.0)),
      sigma=d.sigma.at[k].set(jnp.stack([sig_xy, sig_xy, math.sqrt(2) * sth])),
      used=d.used.at[k].set(used),
      contact_delay=d.contact_delay.at[k].set(
        jnp.where(used & jnp.isfinite(poke.contact_delay), poke.contact_delay, 0.0)
      ),
      seen=d.seen.at[k].set(seen),
    )
    # e_r enters only through tool-velocity pokes; before one, it stays put.
    free_now = jnp.asarray(free).at[2].set(free[2] & jnp.any(data.used & (data.velocity_row > 0)))
    result = fit_theta(
      obj_guess, data, state.theta, config, free=free_now, prior_mean=theta_prior, prior_sd=prior_sd
    )
    return OnlineState(
      theta=result.theta, covariance=result.covariance, data=data, count=state.count + 1
    )

  def estimate(state: OnlineState) -> dict:
    """mu_d, support_spread, e_r, com_offset and standard errors (host floats)."""
    theta = np.asarray(state.theta, float)
    se = np.sqrt(np.maximum(np.diag(np.asarray(state.covariance, float)), 0.0))
    return {
      "mu_d": math.exp(theta[0]),
      "mu_d_se": math.exp(theta[0]) * se[0],
      "support_spread": math.exp(theta[1]),
      "support_spread_se": math.exp(theta[1]) * se[1],
      "e_r": math.expm1(theta[2]) if free[2] else math.nan,
      "e_r_se": math.exp(theta[2]) * se[2] if free[2] else math.nan,
      "com_offset": theta[3:5] if free[3] else np.full(2, np.nan),
      "n_pokes": int(state.count),
    }

  return OnlineIdentifier(init=init, update=update, estimate=estimate)
