"""CEM for the basin, then a gradient polish of the elites of every k."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpoke.planning.cem import Solver, cem
from jaxpoke.planning.gradient import adam_polish, gauss_newton_polish
from jaxpoke.planning.problem import (Problem, SolverResult, best_per_k, bounded_to_unbounded,
                                      choose_k, unbounded_to_bounded)

POLISHERS = ("gauss_newton", "adam")


def hybrid(num_samples: int = 24, num_elites: int = 6, iterations: int = 3,
           num_polished: int = 4, polish: str = "gauss_newton", polish_steps: int = 10,
           learning_rate: float = 0.1, final_learning_rate: float = 0.002) -> Solver:
  """CEM (`cem(num_samples, num_elites, iterations)`), then polish per k.

  The `num_polished` best candidates of each k (the best so far and the
  final population's best) are polished by `polish`: "gauss_newton"
  (Levenberg-Marquardt, `polish_steps` iterations; the default, it reaches
  sub-millimetre error in a few steps) or "adam" (`polish_steps` Adam steps
  at `learning_rate` decaying to `final_learning_rate`). Candidates before
  and after the polish compete, so polishing never makes a plan worse.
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
    if polish == "gauss_newton":
      z = gauss_newton_polish(problem, z, polish_steps)
    else:
      z = adam_polish(problem, z, polish_steps, learning_rate, final_learning_rate)
    candidates = jnp.concatenate([state.best_x[:, None], unbounded_to_bounded(z)], 1)
    return choose_k(*best_per_k(problem, candidates))

  return Solver(solve)
