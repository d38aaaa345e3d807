"""CEM for the basin, then a gradient polish of the elites of every k."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpoke.planning.cem import Solver, cem
from jaxpoke.planning.gradient import adam_polish, cholesky_solve, gauss_newton_polish
from jaxpoke.planning.problem import (Problem, SolverResult, best_per_k, bounded_to_unbounded,
                                      choose_k, goal_rows, unbounded_to_bounded)

POLISHERS = ("gauss_newton", "adam")
# A budget for a GPU, where one plan's latency is its count of sequential
# kernels (a few us each), not its FLOPs: one round of 1024 uniform samples
# per k instead of 4 CEM rounds of 24, and 16 candidates per k polished for 3
# Gauss-Newton steps instead of 4 for 10. `plan(..., budget=GPU_BUDGET)`.
# Measured on the 2-core CPU (K = 4, fast model, Box 1): 1.000 of 3 x 200
# problems (random_problems seeds 0, 1, 2) within 1 mm / 0.01 rad, against
# 0.99 for the default budget, at 2 to 2.6x its CPU latency (p50 9-11 ms)
# and a quarter of its plan_batch throughput there: for single plans.
GPU_BUDGET = dict(num_samples=1024, iterations=0, num_polished=16, polish_steps=3)


def hybrid(num_samples: int = 24, num_elites: int = 6, iterations: int = 3,
           num_polished: int = 4, polish: str = "gauss_newton", polish_steps: int = 10,
           learning_rate: float = 0.1, final_learning_rate: float = 0.002,
           unroll: int | bool = 1, linear_solve=cholesky_solve) -> Solver:
  """CEM (`cem(num_samples, num_elites, iterations)`), then polish per k.

  The `num_polished` best candidates of each k (the best so far and the
  final population's best) are polished by `polish`: "gauss_newton"
  (Levenberg-Marquardt, `polish_steps` iterations; the default, it reaches
  sub-millimetre error in a few steps) or "adam" (`polish_steps` Adam steps
  at `learning_rate` decaying to `final_learning_rate`). Candidates before
  and after the polish compete, so polishing never makes a plan worse.
  `unroll` (Gauss-Newton iterations per loop trip, True: no loop) and
  `linear_solve` go to `gauss_newton_polish`.
  """
  if polish not in POLISHERS:
    raise ValueError(f"polish must be one of {POLISHERS}, got {polish!r}")
  if num_polished < 1 or num_polished > num_samples:
    raise ValueError(f"need 1 <= num_polished <= num_samples, got {num_polished}")
  search = cem(num_samples, num_elites, iterations)

  def solve(problem: Problem, key: jax.Array) -> SolverResult:
    x, cost, state = search.population(problem, key)
    x = x.at[:, 0].set(state.best_x)
    cost = cost.at[:, 0].set(state.best_cost)
    _, index = jax.lax.top_k(-cost, num_polished)
    starts = jnp.take_along_axis(x, index[:, :, None, None], axis=1)  # (K, P, K, 3)
    z = bounded_to_unbounded(starts)
    if polish == "adam":
      z = adam_polish(problem, z, polish_steps, learning_rate, final_learning_rate)
      candidates = jnp.concatenate([state.best_x[:, None], unbounded_to_bounded(z)], 1)
      return choose_k(*best_per_k(problem, candidates))
    z, r = gauss_newton_polish(problem, z, polish_steps, unroll=unroll, return_residuals=True,
                               linear_solve=linear_solve)
    # The polish's last residuals price its candidates: no model call more.
    candidates = jnp.concatenate([state.best_x[:, None], unbounded_to_bounded(z)], 1)
    cost = jnp.concatenate([state.best_cost[:, None], _cost_from_residuals(problem, r)], 1)
    cost = jnp.where(jnp.isfinite(cost), cost, jnp.inf)
    index = jnp.argmin(cost, axis=1)
    rows = jnp.arange(problem.max_pokes)
    return choose_k(candidates[rows, index], cost[rows, index])

  return Solver(solve)


def _cost_from_residuals(problem: Problem, r: jax.Array) -> jax.Array:
  """The weighted cost (K, M) of candidates from their `problem.residuals` (K, M, R)."""
  k = jnp.arange(1, problem.max_pokes + 1, dtype=r.dtype)[:, None]
  # r = (goal_residuals, penalty * violation_j), violations >= 0; the goal
  # rows come in (x, y, theta) triples: the final error, then the last
  # poke's priced step.
  g = goal_rows(problem)
  cost = problem.weights[2] * k + jnp.sum(r[..., g:], -1)
  for i in range(0, g, 3):
    cost = cost + jnp.sqrt(r[..., i] ** 2 + r[..., i + 1] ** 2) + jnp.abs(r[..., i + 2])
  return cost
