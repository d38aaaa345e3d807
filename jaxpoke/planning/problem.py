"""The poke-planning problem of Sec. IV, eq. (21)-(30): variables, cost, constraints.

Decision variables, per poke j < K (a prefix of k <= K pokes is active, the
others are zero impulses):

- u_j in [0, 1): contour parameter; the poke point is
  `contour_point(obj, u_j, corner_margin)` in the body frame.
- magnitude_j in [0, max_impulse] [N s].
- alpha_j in (-cone, cone) [rad] from the inward normal, cone < atan(mu_s)
  (eq. 26).

Solvers see them in one of two encodings of shape (..., K, 3):

- bounded `x = (u, s, a)`: u in [0, 1), s = magnitude / max_impulse in
  [0, 1], a = alpha / cone in [-1, 1] (CEM samples here, with clipping and
  u taken modulo 1);
- unbounded `z`: u = z0 mod 1, s = sigmoid(z1), a = tanh(z2) (gradient
  solvers optimise here, so every z is feasible).

Cost (eq. 30): w1 |goal_xy - c_final| + w2 |wrap(theta_goal - theta_final)|
+ w3 k, plus `penalty` [1/m] times the constraint violations: every active
poke point (in the world, at the pose before that poke) inside the workspace
W by `workspace_margin`, and optionally every rest pose's CoM inside the
table bounds. The goal may lie outside W.

The problem itself (`Problem`, `make_problem` and their defaults) is defined
in `jaxpoke.planning.definition` and importable from here too; this module
holds the encodings, the model run, the cost and constraints, and the
solvers' common result.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxpoke.contour import contour_point, impulse_from_angle
from jaxpoke.friction import slide
from jaxpoke.impact import impulse_to_twist, tool_velocity_for_impulse
from jaxpoke.planning.definition import (DEFAULT_CONE_FRACTION, DEFAULT_CORNER_MARGIN,
                                         DEFAULT_DIRECTIONAL_MASS, DEFAULT_PENALTY,
                                         DEFAULT_RESTITUTION, DEFAULT_TOOL_SPEED,
                                         DEFAULT_WORKSPACE_MARGIN, Problem, Weights,
                                         check_last_poke_margin, check_last_poke_travel,
                                         default_max_impulse, make_problem, random_problems)
from jaxpoke.rollout import body_points_to_world, body_to_world, body_vectors_to_world

IMPULSE_VIOLATION_SCALE = 0.1  # [m] per peak tool speed of excess tool speed
# [m] per rad by which the last poke's angle leaves its narrower cone
# (Problem.last_poke_margin): 0.1 rad beyond it counts as 1 cm outside W.
MARGIN_VIOLATION_SCALE = 0.1
# [m, rad] |.| is smoothed as sqrt(x^2 + eps^2) - eps in gradient solvers;
# eps far below the accuracy targets (1 mm, 0.01 rad).
SMOOTHING = 1e-5
# Goal tolerance for `reachable` [m], [rad]: the planner's accuracy targets.
DEFAULT_TOLERANCE = (1e-3, 1e-2)

__all__ = [
  "DEFAULT_CONE_FRACTION", "DEFAULT_CORNER_MARGIN", "DEFAULT_DIRECTIONAL_MASS", "DEFAULT_PENALTY",
  "DEFAULT_RESTITUTION", "DEFAULT_TOLERANCE", "DEFAULT_TOOL_SPEED", "DEFAULT_WORKSPACE_MARGIN",
  "IMPULSE_VIOLATION_SCALE", "MARGIN_VIOLATION_SCALE", "SMOOTHING", "Pokes", "Problem",
  "Rollout", "SolverResult", "Terms", "Weights", "best_per_k", "bounded_to_unbounded",
  "chain_poses", "check_last_poke_margin", "check_last_poke_travel", "choose_k", "cost_terms",
  "default_max_impulse", "evaluate", "from_bounded", "goal_residuals", "goal_rows",
  "impulse_angle", "last_poke", "last_poke_step", "make_problem", "margin_poke", "poke_masks",
  "random_problems", "residuals", "rotation_error", "sample_bounded", "simulate",
  "tool_speed_excess", "tool_velocity", "unbounded_to_bounded", "violations", "weighted_cost",
]


# --------------------------------------------------------------------------
# Encodings of the decision variables.


class Pokes(NamedTuple):
  """Physical decision variables, each (..., K)."""

  u: jax.Array  # contour parameter in [0, 1)
  magnitude: jax.Array  # [N s]
  alpha: jax.Array  # [rad] from the inward normal


def from_bounded(problem: Problem, x: jax.Array) -> Pokes:
  """x: (..., K, 3) = (u, s, a) -> Pokes; clips s to [0, 1] and a to [-1, 1]."""
  return Pokes(jnp.mod(x[..., 0], 1.0),
               problem.max_impulse * jnp.clip(x[..., 1], 0.0, 1.0),
               problem.cone * jnp.clip(x[..., 2], -1.0, 1.0))


def unbounded_to_bounded(z: jax.Array) -> jax.Array:
  """z (..., K, 3) -> x: u = z0 mod 1, s = sigmoid(z1), a = tanh(z2)."""
  return jnp.stack([jnp.mod(z[..., 0], 1.0), jax.nn.sigmoid(z[..., 1]), jnp.tanh(z[..., 2])], -1)


def bounded_to_unbounded(x: jax.Array, saturation: float = 6.0) -> jax.Array:
  """The inverse of `unbounded_to_bounded`, with z1 and z2 clipped to +-saturation."""
  t = math.tanh(saturation)
  s = jnp.clip(x[..., 1], 1 - t, t)  # sigmoid(6) ~ 1 - 2.5e-3
  a = jnp.clip(x[..., 2], -t, t)
  z1 = jnp.clip(jnp.log(s) - jnp.log1p(-s), -saturation, saturation)
  return jnp.stack([jnp.mod(x[..., 0], 1.0), z1, jnp.arctanh(a)], -1)


def sample_bounded(key: jax.Array, shape: tuple, dtype=jnp.float32) -> jax.Array:
  """Uniform samples (*shape, 3) of the bounded box [0,1) x [0,1] x [-1,1]."""
  lo = jnp.array([0.0, 0.0, -1.0], dtype)
  hi = jnp.array([1.0, 1.0, 1.0], dtype)
  return jax.random.uniform(key, tuple(shape) + (3,), dtype, lo, hi)


def poke_masks(max_pokes: int, dtype=jnp.float32) -> jax.Array:
  """(K, K): row i is the mask of a plan of k = i + 1 pokes."""
  i = jnp.arange(max_pokes)
  return (i[None, :] <= i[:, None]).astype(dtype)


# --------------------------------------------------------------------------
# Rollout, cost terms and residuals.


class Rollout(NamedTuple):
  """A candidate's physics, leading dims as the candidate's."""

  points: jax.Array  # (..., K, 2) [m] body frame, zero where inactive
  impulses: jax.Array  # (..., K, 2) [N s] body frame, zero where inactive
  poses: jax.Array  # (..., K + 1, 3) world poses before each poke and at rest
  world_points: jax.Array  # (..., K, 2) [m] poke points in the world
  normals: jax.Array  # (..., K, 2) outward unit contour normals, body frame


class Terms(NamedTuple):
  """Cost terms, each (...,)."""

  translation: jax.Array  # [m] |goal_xy - c_final|
  rotation: jax.Array  # [rad] |wrap(theta_goal - theta_final)| under the symmetry
  pokes: jax.Array  # k
  violation: jax.Array  # [m] summed constraint violations
  # The last active poke's |travel| [m] and |turn| [rad]; 0 unless the
  # problem has an execution_spread.
  last_travel: jax.Array = 0.0
  last_turn: jax.Array = 0.0


def chain_poses(start: jax.Array, deltas: jax.Array) -> jax.Array:
  """World poses (..., K + 1, 3) from a start (..., 3) and K body-frame rest
  displacements (..., K, 3), one per poke: `rollout` with the slides given."""
  poses = [jnp.broadcast_to(start, jnp.broadcast_shapes(start.shape[:-1], deltas.shape[:-2])
                            + (3,))]
  for j in range(deltas.shape[-2]):
    poses.append(body_to_world(poses[-1], deltas[..., j, :]))
  return jnp.stack(poses, -2)


def simulate(problem: Problem, pokes: Pokes, mask: jax.Array) -> Rollout:
  """Runs the model on candidates; `mask` (..., K) switches pokes off."""
  obj = problem.obj
  points, normals = contour_point(obj, pokes.u, problem.corner_margin)
  impulses = impulse_from_angle(normals, pokes.magnitude * mask, pokes.alpha)
  model = problem.table if problem.model == "fast" else problem.model
  # Every poke starts from rest, so its slide does not depend on the pose:
  # the K slides run as one batch (not `rollout`'s scan of K model calls,
  # each a round of kernel launches on a GPU) and only the SE(2) chain is
  # sequential.
  poses = chain_poses(problem.start, slide(obj, impulse_to_twist(obj, points, impulses), model))
  world = body_points_to_world(poses[..., :-1, :], points)
  return Rollout(points * mask[..., None], impulses, poses, world, normals)


def rotation_error(problem: Problem, theta: jax.Array) -> jax.Array:
  """Signed goal-minus-final angle wrapped to (-pi/n, pi/n] under the symmetry."""
  period = 2 * jnp.pi / problem.symmetry
  d = problem.goal[2] - theta
  return jnp.mod(d + period / 2, period) - period / 2


def violations(problem: Problem, sim: Rollout, mask: jax.Array) -> jax.Array:
  """(..., K) [m] constraint violation of each poke (0 when satisfied)."""
  v = jnp.zeros(sim.points.shape[:-1], sim.poses.dtype)
  if problem.workspace is not None:
    sd = problem.workspace.signed_distance(sim.world_points)
    v = v + mask * jax.nn.relu(sd + problem.workspace_margin)
  if problem.table_bounds is not None:
    rest = sim.poses[..., 1:, :2]
    lo, hi = problem.table_bounds[:2], problem.table_bounds[2:]
    v = v + mask * jnp.sum(jax.nn.relu(lo - rest) + jax.nn.relu(rest - hi), -1)
  if problem.impulse_space is not None:
    v = v + mask * tool_speed_excess(problem, sim, mask)
  if problem.last_poke_margin is not None:
    # Relative slack: a share of 1 must add nothing at the cone's edge (atan2 round-off).
    bound = problem.last_poke_margin[0] * problem.cone * (1 + 1e-5)
    v = v + MARGIN_VIOLATION_SCALE * margin_poke(problem, mask) * jax.nn.relu(
        jnp.abs(impulse_angle(sim)) - bound)
  if problem.last_poke_travel is not None:
    travel = _norm(sim.poses[..., 1:, :2] - sim.poses[..., :-1, :2], 0.0)
    v = v + margin_poke(problem, mask) * jax.nn.relu(problem.last_poke_travel - travel)
  return v


def margin_poke(problem: Problem, mask: jax.Array) -> jax.Array:
  """(..., K) one at the budget's last poke (`Problem.last_poke_index`) where active.

  Only a plan that uses its whole budget has it active: a plan with a poke
  to spare leaves that poke to correct the others and keeps no margin."""
  index = jnp.arange(mask.shape[-1]) == problem.last_poke_index
  return mask * index.astype(mask.dtype)


def last_poke(mask: jax.Array) -> jax.Array:
  """(..., K) one at the last active poke of prefix masks (`poke_masks`), else zero."""
  following = jnp.concatenate([mask[..., 1:], jnp.zeros_like(mask[..., :1])], -1)
  return mask - following


def impulse_angle(sim: Rollout) -> jax.Array:
  """(..., K) [rad] each impulse's angle from the inward normal (0 where it is zero)."""
  inward = -sim.normals
  along = jnp.sum(inward * sim.impulses, -1)
  across = inward[..., 0] * sim.impulses[..., 1] - inward[..., 1] * sim.impulses[..., 0]
  # atan2 has no gradient at a zero impulse (an inactive poke): a dummy there.
  moving = along * along + across * across > 0  # not (along, across) != 0: underflow
  return jnp.where(moving, jnp.arctan2(jnp.where(moving, across, 0.0),
                                       jnp.where(moving, along, 1.0)), 0.0)


def tool_velocity(problem: Problem, sim: Rollout) -> jax.Array:
  """(..., K, 2) [m/s] world tool velocity each poke needs (rigid impact, the space's e_r,
  lambda)."""
  space = problem.impulse_space
  body = tool_velocity_for_impulse(problem.obj, sim.points, sim.normals, sim.impulses,
                                   space.restitution, space.directional_mass)
  return body_vectors_to_world(sim.poses[..., :-1, :], body)


def tool_speed_excess(problem: Problem, sim: Rollout, mask: jax.Array | None = None) -> jax.Array:
  """(..., K) [m] how far each poke's tool speed exceeds the space's, as a violation.

  A tool speed 10% of the space's peak beyond it counts as a poke point 1 cm
  outside W (IMPULSE_VIOLATION_SCALE). With a `last_poke_margin` (and the
  masks), the budget's last poke's limit is its speed share of the space's."""
  space = problem.impulse_space
  velocity = tool_velocity(problem, sim)
  speed = _norm(velocity, 0.0)
  moving = speed > 0
  # atan2 has no gradient at a zero velocity (an inactive poke): a dummy there.
  angle = jnp.arctan2(jnp.where(moving, velocity[..., 1], 0.0),
                      jnp.where(moving, velocity[..., 0], 1.0))
  limit = space.max_speed(sim.world_points, angle)
  if problem.last_poke_margin is not None and mask is not None:
    limit = limit * (1 - (1 - problem.last_poke_margin[1]) * margin_poke(problem, mask))
  peak = jnp.max(space.values)
  return IMPULSE_VIOLATION_SCALE * jax.nn.relu(speed - limit) / peak


def last_poke_step(poses: jax.Array, mask: jax.Array) -> jax.Array:
  """World step (..., 3) of the last active poke: poses (..., K + 1, 3), masks (..., K).

  Masks are prefixes (`poke_masks`), so the last active poke is where the
  mask drops from 1 to 0; no active poke gives zeros."""
  steps = poses[..., 1:, :] - poses[..., :-1, :]
  return jnp.sum(steps * last_poke(mask)[..., None], -2)


def _norm(v: jax.Array, smoothing: float) -> jax.Array:
  """|v| over the last axis; sqrt(|v|^2 + eps^2) - eps with smoothing > 0, else with
  a finite gradient (0) at v = 0."""
  squared = jnp.sum(v * v, -1)
  if smoothing > 0:
    return jnp.sqrt(squared + smoothing * smoothing) - smoothing
  positive = squared > 0
  return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def cost_terms(problem: Problem, sim: Rollout, mask: jax.Array, smoothing: float = 0.0) -> Terms:
  """Cost terms; `smoothing` > 0 replaces |.| by sqrt(x^2 + eps^2) - eps."""
  final = sim.poses[..., -1, :]
  dxy = problem.goal[:2] - final[..., :2]
  dtheta = rotation_error(problem, final[..., 2])
  if smoothing > 0:
    eps2 = smoothing * smoothing
    translation = jnp.sqrt(jnp.sum(dxy * dxy, -1) + eps2) - smoothing
    rotation = jnp.sqrt(dtheta * dtheta + eps2) - smoothing
  else:
    translation = jnp.linalg.norm(dxy, axis=-1)
    rotation = jnp.abs(dtheta)
  k = jnp.sum(mask, -1) * jnp.ones_like(translation)
  terms = Terms(translation, rotation, k, jnp.sum(violations(problem, sim, mask), -1))
  if problem.execution_spread is None:  # static: no extra work for open-loop plans
    return terms
  step = last_poke_step(sim.poses, mask)
  return terms._replace(last_travel=_norm(step[..., :2], smoothing),
                        last_turn=_norm(step[..., 2:], smoothing))


def weighted_cost(problem: Problem, terms: Terms) -> jax.Array:
  w = problem.weights
  cost = (w[0] * terms.translation + w[1] * terms.rotation + w[2] * terms.pokes
          + problem.penalty * terms.violation)
  if problem.execution_spread is None:
    return cost
  s = problem.execution_spread
  return cost + w[0] * s[0] * terms.last_travel + w[1] * s[1] * terms.last_turn


def goal_rows(problem: Problem) -> int:
  """How many leading rows of `residuals` price the goal: 3, or 6 with an execution_spread."""
  return 3 if problem.execution_spread is None else 6


def goal_residuals(problem: Problem, poses: jax.Array, mask: jax.Array) -> jax.Array:
  """(w1 dx, w1 dy, w2 dtheta) of the final pose, and with an execution_spread
  (w1 s_t, w1 s_t, w2 s_r) times the last poke's world step: (goal_rows,)."""
  final = poses[-1]
  w = problem.weights
  goal = jnp.concatenate([w[0] * (problem.goal[:2] - final[:2]),
                          w[1] * rotation_error(problem, final[2])[None]])
  if problem.execution_spread is None:
    return goal
  s = problem.execution_spread
  scale = jnp.stack([w[0] * s[0], w[0] * s[0], w[1] * s[1]])
  return jnp.concatenate([goal, scale * last_poke_step(poses, mask)])


def evaluate(problem: Problem, x: jax.Array, mask: jax.Array, smoothing: float = 0.0):
  """Bounded candidates x (..., K, 3), masks (..., K) -> (cost (...,), Terms)."""
  sim = simulate(problem, from_bounded(problem, x), mask)
  terms = cost_terms(problem, sim, mask, smoothing)
  return weighted_cost(problem, terms), terms


def residuals(problem: Problem, z: jax.Array, mask: jax.Array) -> jax.Array:
  """Least-squares residuals (goal_rows + K,) of one unbounded candidate z (K, 3).

  (`goal_residuals`, penalty * violation_j): the sum of squares is a smooth
  stand-in for the weighted cost (whose k term is constant here).
  """
  sim = simulate(problem, from_bounded(problem, unbounded_to_bounded(z)), mask)
  return jnp.concatenate([goal_residuals(problem, sim.poses, mask),
                          problem.penalty * violations(problem, sim, mask)])


# --------------------------------------------------------------------------
# What every solver returns, and the choice of k.


class SolverResult(NamedTuple):
  """The best plan a solver found: one candidate per k, and the chosen one.

  Attributes:
    x: (K, 3) bounded variables of the chosen plan (pokes >= k unused).
    k: () int32 number of active pokes of the chosen plan, 1..K.
    cost: () weighted cost of the chosen plan.
    x_per_k: (K, K, 3) the best candidate for each k = 1..K.
    cost_per_k: (K,) their weighted costs.
  """

  x: jax.Array
  k: jax.Array
  cost: jax.Array
  x_per_k: jax.Array
  cost_per_k: jax.Array


def best_per_k(problem: Problem, x: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Candidates x (K, M, K, 3), row i with k = i + 1 -> (K, K, 3), (K,) exact best."""
  masks = poke_masks(problem.max_pokes, x.dtype)[:, None, :]
  cost, _ = evaluate(problem, x, masks)
  cost = jnp.where(jnp.isfinite(cost), cost, jnp.inf)
  index = jnp.argmin(cost, axis=1)
  rows = jnp.arange(problem.max_pokes)
  return x[rows, index], cost[rows, index]


def choose_k(x_per_k: jax.Array, cost_per_k: jax.Array) -> SolverResult:
  """Keeps the k of least weighted cost (ties: fewer pokes)."""
  i = jnp.argmin(cost_per_k)
  return SolverResult(x_per_k[i], (i + 1).astype(jnp.int32), cost_per_k[i], x_per_k, cost_per_k)
