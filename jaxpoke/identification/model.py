"""The fit's model: predicted rest poses of logged pokes as a function of theta.

theta: (5,) = (log mu_d, log s, log(1 + e_r), com dx [m], com dy [m]). Log
space keeps mu_d, s and 1 + e_r positive and makes their errors relative.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from jaxpoke import friction
from jaxpoke.identification.bounds import DEFAULT_BOUNDS
from jaxpoke.identification.data import INDEX, NUM_THETA, PARAMETERS, FitData  # noqa: F401
from jaxpoke.impact import impulse_to_twist
from jaxpoke.objects import GRAVITY, PlanarObject

LOSSES = ("huber", "cauchy", "l2")
# Thresholds in units of the residual scale: 95% efficiency under Gaussian noise.
LOSS_DELTA = {"huber": 1.345, "cauchy": 2.385, "l2": math.inf}
# Tangent step of the finite-difference Jacobian, in log units (metres for the
# CoM): well above float32 rounding of a slide, well below its curvature.
FD_STEP = 1e-3

# The model: rest poses of every row as a function of theta.


def _balanced_weights(points, base):
  """jnp version of objects.balanced_weights (the min-change balanced shares)."""
  a = jnp.concatenate([jnp.ones((1, points.shape[0]), points.dtype), points.T])
  b = jnp.array([1.0, 0.0, 0.0], points.dtype)
  w = base + a.T @ jnp.linalg.solve(a @ a.T, b - a @ base)
  w = jnp.clip(w, 0.0, None)
  return w / jnp.sum(w)


def fitted_object(obj: PlanarObject, theta: jax.Array) -> PlanarObject:
  """The object of theta: mu_d, support spread and CoM offset applied to the guess.

  theta: (5,) = (log mu_d, log s, log(1 + e_r), com dx [m], com dy [m]);
  the CoM moves by (dx, dy) in the body axes, the support and contour stay
  where they are on the body (so they shift by -(dx, dy) in the body frame)
  and the load shares rebalance about the new CoM. Inertia is kept.
  """
  shift = theta[3:5]
  points = jnp.exp(theta[1]) * obj.support_points - shift
  moved = jnp.any(shift != 0)
  weights = jnp.where(moved, _balanced_weights(points, obj.support_weights), obj.support_weights)
  return obj.replace(
    mu_d=jnp.exp(theta[0]),
    support_points=points,
    support_weights=weights,
    com_offset=obj.com_offset + shift,
    contour=obj.contour - shift,
  )


def _delayed(rest, twist, delay):
  """Rest poses (N, 3) of pokes whose contact force has its centroid `delay` (N,) [s] late.

  A force spread over the contact (a 2 ms push, a robot strike's ~30 ms)
  starts the object moving, and friction acting, before the impulse is all
  delivered. To first order in the delay t_c (exact for a straight slide
  under constant friction: d = J^2 / (2 mu g m^2) - t_c J / m), the motion
  is the impulsive one that started t_c earlier from a pose set back by
  twist * t_c: rest = (-twist t_c) composed with the impulsive rest pose.
  """
  turn = -twist[:, 2] * delay
  c, s = jnp.cos(turn), jnp.sin(turn)
  x = c * rest[:, 0] - s * rest[:, 1] - twist[:, 0] * delay
  y = s * rest[:, 0] + c * rest[:, 1] - twist[:, 1] * delay
  return jnp.stack([x, y, rest[:, 2] + turn], -1)


def _to_logged(rest, twist, delay, shift):
  """CoM rest poses -> the logged reference point (the guessed CoM, shift behind the true one)."""
  rest = _delayed(rest, twist, delay)
  c, s = jnp.cos(rest[:, 2]), jnp.sin(rest[:, 2])
  rotated = jnp.stack([c * shift[0] - s * shift[1], s * shift[0] + c * shift[1]], -1)
  return rest.at[:, :2].add(shift - rotated)


def _predict(obj, data: FitData, theta, twist_scale, config):
  """(N, 3) predicted displacement of the logged reference point (the guessed CoM).

  twist_scale: () extra log scale of every twist (the tangent that carries
  mu_d and e_r, see the module docstring). Also returns (rest, twist): the
  CoM rest poses and the twists without twist_scale, for the delay term.
  """
  fitted = fitted_object(obj, theta)
  shift = theta[3:5]
  log_a = theta[2] * data.velocity_row
  twist = impulse_to_twist(fitted, data.points - shift, data.impulse) * jnp.exp(log_a)[:, None]
  scaled = twist * jnp.exp(twist_scale)
  if config.model == "energy":
    # The paper's decoupled model with C_f = mu_d m g s friction_arm(guess).
    arm = jnp.exp(theta[1]) * friction.friction_arm(obj)
    v, w = scaled[:, :2], scaled[:, 2]
    mu = fitted.mu_d
    travel = v * friction._safe_norm(v)[:, None] / (2 * GRAVITY * mu)
    turn = obj.inertia * w * jnp.abs(w) / (2 * mu * obj.mass * GRAVITY * arm)
    rest = jnp.concatenate([travel, turn[:, None]], -1)
  else:
    rest = friction.slide_coupled(fitted, scaled, config.step, config.span)
  # The delay term takes the twist without twist_scale: the scaling law that
  # gives the mu_d column then holds; its own e_r derivative is added in
  # _residuals_and_jacobian.
  return _to_logged(rest, twist, data.contact_delay, shift), (rest, twist)


def _residuals_and_jacobian(obj, data, theta, config):
  """Whitened residuals (N, 3) of every row and their Jacobian (N, 3, 5) in theta.

  The model is linearised in psi = (twist scale, log s, com dx, com dy); the
  mu_d column is -1/2 and the e_r column velocity_row times the twist-scale
  column (scaling law), so (mu_d, s, e_r) cost two tangents. The contact
  delay term, linear in the twist, adds its own (cheap, analytic) part to
  the e_r column.
  """
  free = config.free
  tangents = [0] + [j for j in (1, 3, 4) if free[j]]  # 0 = twist scale

  def model(psi):
    th = theta
    for k, j in enumerate(tangents[1:], 1):
      th = th.at[j].add(psi[k])
    predicted, aux = _predict(obj, data, th, psi[0], config)
    diff = predicted - data.observed
    # Logged angles are wrapped: compare turns modulo 2 pi.
    diff = diff.at[:, 2].set(jnp.mod(diff[:, 2] + jnp.pi, 2 * jnp.pi) - jnp.pi)
    # Unobserved components (an end orientation not logged) add nothing.
    return jnp.where(data.seen, diff / data.sigma, 0.0), aux

  psi0 = jnp.zeros(len(tangents), theta.dtype)
  if config.jacobian == "fd":
    # One batched call over the base point and its perturbations: one copy
    # of the integrator in the program, and wider vectors.
    psis = jnp.concatenate([psi0[None], FD_STEP * jnp.eye(len(tangents), dtype=theta.dtype)])
    out, aux = jax.vmap(model)(psis)
    r, aux = out[0], jax.tree.map(lambda x: x[0], aux)
    jpsi = jnp.moveaxis((out[1:] - r) / FD_STEP, 0, -1)
  else:
    r, lin, aux = jax.linearize(model, psi0, has_aux=True)
    jpsi = jax.vmap(lin, out_axes=-1)(jnp.eye(len(tangents), dtype=theta.dtype))
  rest, twist = aux
  shift = theta[3:5]
  _, delay_col = jax.jvp(
    lambda a: jnp.where(
      data.seen, _to_logged(rest, twist * jnp.exp(a), data.contact_delay, shift) / data.sigma, 0.0
    ),
    (jnp.zeros((), theta.dtype),),
    (jnp.ones((), theta.dtype),),
  )
  scale_col = jpsi[..., 0]
  cols = [jnp.zeros_like(scale_col)] * NUM_THETA
  cols[0] = -0.5 * scale_col
  cols[2] = data.velocity_row[:, None] * (scale_col + delay_col)
  for k, j in enumerate(tangents[1:], 1):
    cols[j] = jpsi[..., k]
  # Every row is evaluated (missed ones too, for their residuals); the
  # solver's weights leave unused rows out.
  return r, jnp.stack(cols, -1) * jnp.asarray(free, theta.dtype)


@dataclasses.dataclass(frozen=True)
class FitConfig:
  """Static configuration of a fit (hashable; picks the compiled program).

  model: "coupled" or "energy".
  free: (5,) bools, which entries of theta are fitted.
  loss: one of LOSSES; delta: its threshold in residual-scale units.
  robust_iterations: LM iterations on the robust loss before outliers are
    flagged; refit_iterations: LM iterations on the inliers after.
  outlier_k: rows with a component beyond outlier_k robust scales are outliers.
  jacobian: "autodiff" (forward mode) or "fd" (forward differences, ~3x
    cheaper for the coupled model, for large batches).
  step, span: integrator settings of the coupled model.
  lower, upper: (5,) bounds of theta (`Bounds.theta`); LM steps are
    projected onto them.
  """

  model: str = "coupled"
  free: tuple = (True, True, False, False, False)
  loss: str = "huber"
  robust_iterations: int = 4
  refit_iterations: int = 2
  outlier_k: float = 4.0
  jacobian: str = "autodiff"
  step: float = friction.LOG_TIME_STEP
  span: float = friction.LOG_TIME_SPAN
  lower: tuple = DEFAULT_BOUNDS.theta()[0]
  upper: tuple = DEFAULT_BOUNDS.theta()[1]

  @property
  def delta(self) -> float:
    return LOSS_DELTA[self.loss]
