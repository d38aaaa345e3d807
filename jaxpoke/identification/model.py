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
  return obj.replace(mu_d=jnp.exp(theta[0]), support_points=points, support_weights=weights,
                     com_offset=obj.com_offset + shift, contour=obj.contour - shift)


def _predict(obj, data: FitData, theta, twist_scale, config):
  """(N, 3) predicted displacement of the logged reference point (the guessed CoM).

  twist_scale: () extra log scale of every twist (the tangent that carries
  mu_d and e_r, see the module docstring).
  """
  fitted = fitted_object(obj, theta)
  shift = theta[3:5]
  log_a = theta[2] * data.velocity_row + twist_scale
  twist = impulse_to_twist(fitted, data.points - shift, data.impulse) * jnp.exp(log_a)[:, None]
  if config.model == "energy":
    # The paper's decoupled model with C_f = mu_d m g s friction_arm(guess).
    arm = jnp.exp(theta[1]) * friction.friction_arm(obj)
    v, w = twist[:, :2], twist[:, 2]
    mu = fitted.mu_d
    travel = v * friction._safe_norm(v)[:, None] / (2 * GRAVITY * mu)
    turn = obj.inertia * w * jnp.abs(w) / (2 * mu * obj.mass * GRAVITY * arm)
    rest = jnp.concatenate([travel, turn[:, None]], -1)
  else:
    rest = friction.slide_coupled(fitted, twist, config.step, config.span)
  # The log tracks the guessed CoM, shift behind the true one.
  c, s = jnp.cos(rest[:, 2]), jnp.sin(rest[:, 2])
  rotated = jnp.stack([c * shift[0] - s * shift[1], s * shift[0] + c * shift[1]], -1)
  return rest.at[:, :2].add(shift - rotated)


def _residuals_and_jacobian(obj, data, theta, config):
  """Whitened residuals (N, 3) of every row and their Jacobian (N, 3, 5) in theta.

  The model is linearised in psi = (twist scale, log s, com dx, com dy); the
  mu_d column is -1/2 and the e_r column velocity_row times the twist-scale
  column (scaling law), so (mu_d, s, e_r) cost two tangents.
  """
  free = config.free
  tangents = [0] + [j for j in (1, 3, 4) if free[j]]  # 0 = twist scale

  def model(psi):
    th = theta
    for k, j in enumerate(tangents[1:], 1):
      th = th.at[j].add(psi[k])
    diff = _predict(obj, data, th, psi[0], config) - data.observed
    # Logged angles are wrapped: compare turns modulo 2 pi.
    diff = diff.at[:, 2].set(jnp.mod(diff[:, 2] + jnp.pi, 2 * jnp.pi) - jnp.pi)
    return diff / data.sigma

  psi0 = jnp.zeros(len(tangents), theta.dtype)
  if config.jacobian == "fd":
    # One batched call over the base point and its perturbations: one copy
    # of the integrator in the program, and wider vectors.
    psis = jnp.concatenate([psi0[None], FD_STEP * jnp.eye(len(tangents), dtype=theta.dtype)])
    out = jax.vmap(model)(psis)
    r = out[0]
    jpsi = jnp.moveaxis((out[1:] - r) / FD_STEP, 0, -1)
  else:
    r, lin = jax.linearize(model, psi0)
    jpsi = jax.vmap(lin, out_axes=-1)(jnp.eye(len(tangents), dtype=theta.dtype))
  scale_col = jpsi[..., 0]
  cols = [jnp.zeros_like(scale_col)] * NUM_THETA
  cols[0] = -0.5 * scale_col
  cols[2] = data.velocity_row[:, None] * scale_col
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

  @property
  def delta(self) -> float:
    return LOSS_DELTA[self.loss]


