"""Gradient solvers in the unbounded encoding z (every z is feasible).

- `gradient(...)`: optax Adam on the smoothed weighted cost from many random
  starts at once, every k <= K in one batch.
- `gauss_newton_polish`: Levenberg-Marquardt on the least-squares residuals
  of `problem.residuals` (goal error and violations). The goal is 3
  equations in 3k unknowns, so near a solution the Gauss-Newton step
  converges quadratically where Adam creeps: it is what takes a CEM elite to
  sub-millimetre error in a few iterations (`hybrid`). Its damped normal
  equations are small (3 + K unknowns in the residual space, 6 + K with an
  execution spread) and solved by
  `cholesky_solve` in element ops, not a library call: on a GPU the
  polish's latency is its count of sequential kernels, not its FLOPs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxpoke.contour import contour_point, impulse_from_angle
from jaxpoke.friction import slide
from jaxpoke.impact import impulse_to_twist
from jaxpoke.planning.cem import Solver
from jaxpoke.planning.problem import (SMOOTHING, Problem, Rollout, SolverResult, best_per_k,
                                      bounded_to_unbounded, chain_poses, choose_k, evaluate,
                                      from_bounded, goal_residuals, goal_rows, poke_masks,
                                      sample_bounded, unbounded_to_bounded, violations)
from jaxpoke.rollout import body_points_to_world


def adam_polish(problem: Problem, z: jax.Array, steps: int, learning_rate: float,
                final_learning_rate: float) -> jax.Array:
  """Adam on candidates z (K, M, K, 3) (row i with k = i + 1); returns the best z seen."""
  masks = poke_masks(problem.max_pokes, z.dtype)[:, None, :]

  def loss(z):
    cost, _ = evaluate(problem, unbounded_to_bounded(z), masks, SMOOTHING)
    cost = jnp.where(jnp.isfinite(cost), cost, 1e6)
    return jnp.sum(cost), cost

  schedule = optax.exponential_decay(learning_rate, max(steps, 1),
                                     final_learning_rate / learning_rate)
  opt = optax.adam(schedule)

  def step(carry, _):
    z, state, best_z, best_cost = carry
    (_, cost), g = jax.value_and_grad(loss, has_aux=True)(z)
    better = cost < best_cost
    best_z = jnp.where(better[..., None, None], z, best_z)
    best_cost = jnp.where(better, cost, best_cost)
    g = jnp.where(jnp.isfinite(g), g, 0.0)
    updates, state = opt.update(g, state, z)
    return (optax.apply_updates(z, updates), state, best_z, best_cost), None

  init = (z, opt.init(z), z, jnp.full(z.shape[:2], jnp.inf, z.dtype))
  (z, _, best_z, best_cost), _ = jax.lax.scan(step, init, None, length=steps)
  final, _ = loss(z)
  return jnp.where((final < best_cost)[..., None, None], z, best_z)


def gradient(num_starts: int = 32, steps: int = 150, learning_rate: float = 0.3,
             final_learning_rate: float = 0.003) -> Solver:
  """Adam from `num_starts` uniform random starts per k, every k at once.

  Args:
    num_starts: random starts per k.
    steps: Adam steps.
    learning_rate, final_learning_rate: exponential decay between them (z units).
  """
  if num_starts < 1 or steps < 0:
    raise ValueError(f"need num_starts >= 1 and steps >= 0, got {num_starts}, {steps}")

  def solve(problem: Problem, key: jax.Array) -> SolverResult:
    K = problem.max_pokes
    x = sample_bounded(key, (K, num_starts, K), problem.start.dtype)
    z = adam_polish(problem, bounded_to_unbounded(x), steps, learning_rate, final_learning_rate)
    return choose_k(*best_per_k(problem, unbounded_to_bounded(z)))

  return Solver(solve)


def _poke_parts(problem: Problem, z: jax.Array, mask: jax.Array) -> jax.Array:
  """One poke from rest: z (3,) -> body displacement (3), body poke point (2) and,
  with an impulse space, the body impulse (2) [N s] and the outward normal (2)."""
  obj = problem.obj
  pokes = from_bounded(problem, unbounded_to_bounded(z))
  point, normal = contour_point(obj, pokes.u, problem.corner_margin)
  impulse = impulse_from_angle(normal, pokes.magnitude * mask, pokes.alpha)
  model = problem.table if problem.model == "fast" else problem.model
  delta = slide(obj, impulse_to_twist(obj, point, impulse), model)
  if not _needs_impulses(problem):  # static: fewer tangents for the chain
    return jnp.concatenate([delta, point])
  return jnp.concatenate([delta, point, impulse, normal])


def _needs_impulses(problem: Problem) -> bool:
  """Whether the constraints see the impulses (impulse space, last-poke margin), static."""
  return problem.impulse_space is not None or problem.last_poke_margin is not None


def _chain_residuals(problem: Problem, parts: jax.Array, mask: jax.Array) -> jax.Array:
  """`residuals` from the per-poke parts (K, 5 or 9) of `_poke_parts`."""
  poses = chain_poses(problem.start, parts[:, :3])
  points = parts[:, 3:5]
  if not _needs_impulses(problem):  # only the poke points enter the constraints
    impulses = normals = jnp.zeros_like(points)
  else:
    impulses, normals = parts[:, 5:7], parts[:, 7:9]
  sim = Rollout(points * mask[:, None], impulses, poses,
                body_points_to_world(poses[:-1], points), normals)
  return jnp.concatenate([goal_residuals(problem, poses, mask),
                          problem.penalty * violations(problem, sim, mask)])


def residuals_and_jacobian(problem: Problem, z: jax.Array, mask: jax.Array):
  """`problem.residuals` (R,) of one candidate z (K, 3) and its Jacobian (R, 3K).

  Non-finite values (a model blow-up) come back as r = 1e3, J = 0.
  """
  K = problem.max_pokes
  n = 3 * K
  # Each poke starts from rest, so its body-frame displacement depends on
  # its own 3 variables only: differentiate the K slides with 3 tangents
  # each, and the cheap SE(2) chain and constraints with 5K tangents (9K
  # with an impulse space), instead of the whole rollout with 3K tangents.
  jac_parts, parts = jax.vmap(jax.jacfwd(lambda zj, mj: (lambda p: (p, p))(
      _poke_parts(problem, zj, mj)), has_aux=True))(z, mask)  # (K, P, 3), (K, P)
  chain = lambda p: (lambda r: (r, r))(_chain_residuals(problem, p, mask))  # noqa: E731
  jac_chain, r = jax.jacfwd(chain, has_aux=True)(parts)  # (R, K, P), (R,)
  # The chain rule as a product and a sum (one fused reduction), not a
  # batched matmul: a cuBLAS call of its own on a GPU.
  jac = jnp.sum(jac_chain[..., None] * jac_parts, -2).reshape(r.shape[0], n)
  ok = jnp.all(jnp.isfinite(r)) & jnp.all(jnp.isfinite(jac))
  return jnp.where(ok, r, 1e3), jnp.where(ok, jac, 0.0)


def cholesky_solve(a: jax.Array, b: jax.Array) -> jax.Array:
  """x (..., n) with a x = b, for symmetric positive definite a (..., n, n), b (..., n).

  Cholesky and both substitutions unrolled into element ops on the (...,)
  entries, n^3 / 6 multiply-adds, for the small (n <= 10 or so) systems of
  `gauss_newton_polish`: XLA fuses them with each other, where
  jnp.linalg.solve is a pivoted LU and two triangular solves, each a library
  call (LAPACK; cuSolver and cuBLAS on a GPU), and on a CPU a pivot loop.
  A matrix that is not positive definite gives NaN.
  """
  n = a.shape[-1]
  low = [[None] * n for _ in range(n)]  # a = L L^T, L below the diagonal
  inv = [None] * n  # 1 / L_jj: n reciprocal square roots are the only costly ops
  for j in range(n):
    inv[j] = jax.lax.rsqrt(a[..., j, j] - sum(low[j][k] * low[j][k] for k in range(j)))
    for i in range(j + 1, n):
      low[i][j] = (a[..., i, j] - sum(low[i][k] * low[j][k] for k in range(j))) * inv[j]
  y = []
  for i in range(n):
    y.append((b[..., i] - sum(low[i][k] * y[k] for k in range(i))) * inv[i])
  x = [None] * n
  for i in reversed(range(n)):
    x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) * inv[i]
  return jnp.stack(x, -1)


def damped_step(jac: jax.Array, r: jax.Array, damping: jax.Array,
                solve=cholesky_solve) -> jax.Array:
  """The Levenberg-Marquardt step dz (..., n) of J (..., R, n), r (..., R):
  (J^T J + damping (diag J^T J + 1e-9)) dz = -J^T r.

  Solved in the residual space, R = 3 + K (6 + K) rows against n = 3K unknowns: with
  D = diag J^T J + 1e-9 and J' = J D^-1/2, dz = -D^-1/2 J'^T (J' J'^T +
  damping I)^-1 r, whose R x R matrix is positive definite; `solve(a, b)`
  solves it (`cholesky_solve`, or jnp.linalg.solve to compare).
  """
  scale = jax.lax.rsqrt(jnp.sum(jac * jac, -2) + 1e-9)  # D^-1/2, (..., n)
  scaled = jac * scale[..., None, :]
  gram = jnp.sum(scaled[..., :, None, :] * scaled[..., None, :, :], -1)
  gram = gram + damping[..., None, None] * jnp.eye(r.shape[-1], dtype=r.dtype)
  w = solve(gram, r)
  return -scale * jnp.sum(scaled * w[..., :, None], -2)


class _LMState(NamedTuple):
  z: jax.Array  # (..., K, 3)
  r: jax.Array  # (..., R)
  jac: jax.Array  # (..., R, 3K)
  damping: jax.Array  # (...,)


def gauss_newton_polish(problem: Problem, z: jax.Array, iterations: int,
                        damping: float = 1e-3, unroll: int | bool = 1,
                        return_residuals: bool = False, linear_solve=cholesky_solve):
  """Levenberg-Marquardt on candidates z (K, M, K, 3), row i with k = i + 1.

  Each iteration takes one damped Gauss-Newton step (`damped_step`, which
  solves with `linear_solve`), keeps it if the sum of squares fell
  (lambda / 3) and rejects it otherwise (lambda * 10). `unroll`: iterations
  per loop trip of the scan (True: no loop; more to compile, fewer
  loop-carried copies). Returns the polished z, and with `return_residuals`
  also its residuals (K, M, goal_rows + K).
  """
  K = problem.max_pokes
  n = 3 * K
  masks = jnp.broadcast_to(poke_masks(K, z.dtype)[:, None, :], z.shape[:-1])

  batched = jax.vmap(jax.vmap(lambda z, m: residuals_and_jacobian(problem, z, m)))
  # The first iteration's zero step evaluates the start (an infinite sum of
  # squares accepts it): one copy of the model in the compiled program.
  R = goal_rows(problem) + K
  state = _LMState(z, jnp.full(z.shape[:2] + (R,), jnp.inf, z.dtype),
                   jnp.zeros(z.shape[:2] + (R, n), z.dtype),
                   jnp.full(z.shape[:2], damping, z.dtype))

  def step(state, _):
    dz = damped_step(state.jac, jnp.where(jnp.isfinite(state.r), state.r, 0.0), state.damping,
                     linear_solve)
    dz = jnp.where(jnp.isfinite(dz), dz, 0.0)
    z_try = state.z + dz.reshape(state.z.shape)
    r_try, jac_try = batched(z_try, masks)
    better = jnp.sum(r_try * r_try, -1) < jnp.sum(state.r * state.r, -1)
    first = jnp.isinf(state.r[..., 0])
    pick = lambda a, b: jnp.where(better.reshape(better.shape + (1,) * (a.ndim - 2)), a, b)  # noqa: E731
    damping_next = jnp.where(first, state.damping, jnp.clip(
        jnp.where(better, state.damping / 3, state.damping * 10), 1e-9, 1e6))
    return _LMState(pick(z_try, state.z), pick(r_try, state.r), pick(jac_try, state.jac),
                    damping_next), None

  state, _ = jax.lax.scan(step, state, None, length=iterations + 1, unroll=unroll)
  return (state.z, state.r) if return_residuals else state.z
