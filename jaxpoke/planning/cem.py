"""Derivative-free solvers: the cross-entropy method, and plain random search.

Both search every k = 1..K at once: the population has shape
(K, num_samples, K, 3), row i masked to its first i + 1 pokes, and the k of
least weighted cost wins (`problem.choose_k`). They work in the bounded
encoding x = (u, s, a) of `problem`: u is periodic, so its mean is a
circular mean and its spread is measured around it; s and a are clipped.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxpoke.planning.problem import (Problem, SolverResult, best_per_k, choose_k, evaluate,
                                      poke_masks, sample_bounded)


class Solver(NamedTuple):
  """A planner: `solve(problem, key) -> SolverResult`, pure and jit-able."""

  solve: Callable[[Problem, jax.Array], SolverResult]


class CEMSolver(NamedTuple):
  """CEM: `solve(problem, key)`, and `population(problem, key) -> (x, cost, state)`
  with the final population (K, N, K, 3), its costs (K, N) and the `CEMState`."""

  solve: Callable[[Problem, jax.Array], SolverResult]
  population: Callable


class CEMState(NamedTuple):
  """Per-k search state; leading axis k - 1."""

  mean: jax.Array  # (K, K, 3)
  std: jax.Array  # (K, K, 3)
  best_x: jax.Array  # (K, K, 3)
  best_cost: jax.Array  # (K,)


def _elite_stats(x: jax.Array, cost: jax.Array, num_elites: int):
  """Mean and spread (K, K, 3) of the num_elites best rows of x (K, N, K, 3)."""
  _, index = jax.lax.top_k(-cost, num_elites)  # (K, E)
  elites = jnp.take_along_axis(x, index[:, :, None, None], axis=1)  # (K, E, K, 3)
  angle = 2 * jnp.pi * elites[..., 0]
  mean_u = jnp.mod(jnp.arctan2(jnp.mean(jnp.sin(angle), 1), jnp.mean(jnp.cos(angle), 1))
                   / (2 * jnp.pi), 1.0)
  du = jnp.mod(elites[..., 0] - mean_u[:, None] + 0.5, 1.0) - 0.5
  mean = jnp.concatenate([mean_u[..., None], jnp.mean(elites[..., 1:], 1)], -1)
  spread = jnp.concatenate([jnp.sqrt(jnp.mean(du * du, 1))[..., None],
                            jnp.std(elites[..., 1:], 1)], -1)
  return mean, spread


def _clip_bounded(x: jax.Array) -> jax.Array:
  return jnp.stack([jnp.mod(x[..., 0], 1.0), jnp.clip(x[..., 1], 0.0, 1.0),
                    jnp.clip(x[..., 2], -1.0, 1.0)], -1)


def cem(num_samples: int = 64, num_elites: int = 8, iterations: int = 8,
        momentum: float = 0.1, min_std: float = 1e-3) -> Solver:
  """The cross-entropy method over every k <= K in one batch.

  Args:
    num_samples: candidates per k and iteration.
    num_elites: best candidates per k that set the next distribution.
    iterations: sampling rounds after the first, uniform one.
    momentum: share of the old mean and spread kept in each update.
    min_std: floor of the spread (bounded units), keeps the search alive.

  Returns:
    `CEMSolver`; its `population` feeds `hybrid`.
  """
  if num_elites < 1 or num_elites > num_samples:
    raise ValueError(f"need 1 <= num_elites <= num_samples, got {num_elites}, {num_samples}")
  if iterations < 0:
    raise ValueError(f"iterations must be >= 0, got {iterations}")

  def population(problem: Problem, key: jax.Array):
    """Runs CEM; returns (final population x (K, N, K, 3), its cost (K, N), state)."""
    K = problem.max_pokes
    dtype = problem.start.dtype
    masks = poke_masks(K, dtype)[:, None, :]
    rows = jnp.arange(K)
    shape = (K, num_samples, K)

    # One scan over every round, the first one uniform: a single copy of the
    # rollout in the compiled program (compile time grows with each copy).
    def step(carry, inputs):
      state, _, _ = carry
      first, key = inputs
      uniform_key, normal_key = jax.random.split(key)
      gaussian = _clip_bounded(state.mean[:, None] + state.std[:, None]
                               * jax.random.normal(normal_key, shape + (3,), dtype))
      x = jnp.where(first, sample_bounded(uniform_key, shape, dtype), gaussian)
      x = x.at[:, 0].set(jnp.where(first, x[:, 0], state.best_x))  # elitism
      cost, _ = evaluate(problem, x, masks)
      cost = jnp.where(jnp.isfinite(cost), cost, jnp.inf)
      i = jnp.argmin(cost, 1)
      better = cost[rows, i] < state.best_cost
      best_x = jnp.where(better[:, None, None], x[rows, i], state.best_x)
      best_cost = jnp.where(better, cost[rows, i], state.best_cost)
      mean, std = _elite_stats(x, cost, num_elites)
      keep = jnp.where(first, 0.0, momentum)
      mean_u = state.mean[..., 0] + (
          jnp.mod(mean[..., 0] - state.mean[..., 0] + 0.5, 1.0) - 0.5) * (1 - keep)
      mean = jnp.concatenate([jnp.mod(mean_u, 1.0)[..., None],
                              keep * state.mean[..., 1:] + (1 - keep) * mean[..., 1:]], -1)
      std = jnp.maximum(keep * state.std + (1 - keep) * std, min_std)
      return (CEMState(mean, std, best_x, best_cost), x, cost), None

    zeros = jnp.zeros((K, K, 3), dtype)
    state = CEMState(zeros, zeros, zeros + 0.5, jnp.full((K,), jnp.inf, dtype))
    init = (state, jnp.zeros(shape + (3,), dtype), jnp.zeros(shape[:2], dtype))
    rounds = iterations + 1
    first = jnp.arange(rounds) == 0
    (state, x, cost), _ = jax.lax.scan(step, init, (first, jax.random.split(key, rounds)))
    return x, cost, state

  def solve(problem: Problem, key: jax.Array) -> SolverResult:
    _, _, state = population(problem, key)
    return choose_k(state.best_x, state.best_cost)

  return CEMSolver(solve, population)


def random_search(num_samples: int = 1024) -> Solver:
  """Baseline: num_samples uniform candidates per k, keep the best."""

  def solve(problem: Problem, key: jax.Array) -> SolverResult:
    K = problem.max_pokes
    x = sample_bounded(key, (K, num_samples, K), problem.start.dtype)
    return choose_k(*best_per_k(problem, x))

  return Solver(solve)
