"""The planning entry point: `plan(obj, start, goal, ...) -> Plan`, and `plan_batch`.

Host side: validate the input, build the `Problem`, pick a cached jitted
solver. Replanning from an observed pose is the same call with the same
shapes, so it does not recompile (the solver is traced once per method,
budget, model, K and object shape).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke.objects import PlanarObject
from jaxpoke.planning.cem import cem, random_search
from jaxpoke.planning.gradient import gradient
from jaxpoke.planning.hybrid import GPU_BUDGET, hybrid
from jaxpoke.planning.problem import (DEFAULT_TOLERANCE, Problem, Weights, choose_k,
                                      cost_terms, from_bounded, make_problem, poke_masks,
                                      simulate)
from jaxpoke.programs import Program

METHODS = ("hybrid", "cem", "gradient", "random")
# Budgets tuned on the 2-core CPU for K = 4 and the fast model
# (experiments/bench_planning.py): hybrid meets 1 mm / 0.01 rad on reachable
# goals with a p50 latency under 10 ms.
DEFAULT_BUDGETS = {
    "hybrid": dict(num_samples=24, num_elites=6, iterations=3, num_polished=4, polish_steps=10),
    "cem": dict(num_samples=128, num_elites=12, iterations=12),
    "gradient": dict(num_starts=16, steps=150),
    "random": dict(num_samples=1024),
}
_FACTORIES = {"hybrid": hybrid, "cem": cem, "gradient": gradient, "random": random_search}
# Problems per chunk of plan_batch on a CPU: the chunk's working set stays in
# cache (measured in the benchmark), the chunks run one after another.
CPU_BATCH_CHUNK = 16


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Plan:
  """A poke plan (leading batch dims B... in `plan_batch`).

  Attributes:
    k: () int32 number of pokes, 1..K.
    points: (K, 2) [m] body-frame poke points (zero beyond k).
    impulses: (K, 2) [N s] body-frame impulses (zero beyond k).
    u: (K,) contour parameters (zero beyond k).
    alpha: (K,) [rad] impulse angles from the inward normal (zero beyond k).
    magnitude: (K,) [N s] impulse magnitudes (zero beyond k).
    poses: (K + 1, 3) [m, m, rad] predicted world poses: the start, then the
      rest pose after each poke (constant after poke k).
    world_points: (K, 2) [m] poke points in the world, at the pose before
      each poke (zero beyond k).
    cost: () weighted cost (with the penalty of any violation).
    translation_error: () [m] |goal_xy - predicted final xy|.
    rotation_error: () [rad] |wrap(goal theta - final theta)| under the symmetry.
    violation: () [m] summed constraint violation (0: every poke point inside W
      by the margin, every rest pose on the table).
    reachable: () bool, translation and rotation errors within the tolerance
      and no violation.
    tolerance: (2,) [m, rad] the tolerance `reachable` used.
  """

  k: jax.Array
  points: jax.Array
  impulses: jax.Array
  u: jax.Array
  alpha: jax.Array
  magnitude: jax.Array
  poses: jax.Array
  world_points: jax.Array
  cost: jax.Array
  translation_error: jax.Array
  rotation_error: jax.Array
  violation: jax.Array
  reachable: jax.Array
  tolerance: jax.Array

  @property
  def message(self):
    """Why the plan is or is not reachable (a list of messages for a batch)."""
    reachable = np.asarray(self.reachable)
    if reachable.ndim:
      return [jax.tree.map(lambda a, i=i: a.reshape((-1,) + a.shape[reachable.ndim:])[i],
                           self).message for i in range(reachable.size)]
    t, r = float(self.translation_error), float(self.rotation_error)
    tol_t, tol_r = (float(v) for v in np.asarray(self.tolerance))
    where = (f"{int(self.k)} poke(s) end {t * 1e3:.2f} mm and {r:.4f} rad from the goal")
    if bool(reachable):
      return f"goal reached within {tol_t * 1e3:g} mm / {tol_r:g} rad: {where}"
    why = []
    if t > tol_t or r > tol_r:
      why.append(f"the goal is not reachable within {tol_t * 1e3:g} mm / {tol_r:g} rad "
                 "under the constraints; this is the best reachable pose found")
    if float(self.violation) > 0:
      why.append(f"constraints violated by {float(self.violation) * 1e3:.2f} mm in all")
    return f"{'; '.join(why)}: {where}"


def _plan_from(problem: Problem, result, tolerance) -> Plan:
  K = problem.max_pokes
  mask = poke_masks(K, problem.start.dtype)[result.k - 1]
  pokes = from_bounded(problem, result.x)
  sim = simulate(problem, pokes, mask)
  terms = cost_terms(problem, sim, mask)
  tolerance = jnp.asarray(tolerance, problem.start.dtype)
  reachable = ((terms.translation <= tolerance[0]) & (terms.rotation <= tolerance[1])
               & (terms.violation <= 0))
  return Plan(k=result.k, points=sim.points, impulses=sim.impulses, u=pokes.u * mask,
              alpha=pokes.alpha * mask, magnitude=pokes.magnitude * mask, poses=sim.poses,
              world_points=sim.world_points * mask[:, None], cost=result.cost,
              translation_error=terms.translation, rotation_error=terms.rotation,
              violation=terms.violation, reachable=reachable, tolerance=tolerance)


_TRACES = {"count": 0}


def trace_count() -> int:
  """How many times a planner has been traced (compiled) in this process."""
  return _TRACES["count"]


def restart_keys(key: jax.Array, restarts: int) -> jax.Array:
  """The (restarts,) keys of `plan(..., restarts=)`: the key itself first (so
  one restart is the plain plan), then `jax.random.fold_in(key, r)`."""
  restarts = _restarts(restarts)
  if restarts == 1:
    return key[None]
  more = jax.vmap(lambda r: jax.random.fold_in(key, r))(jnp.arange(1, restarts))
  return jnp.concatenate([key[None], more])


def _solve_restarts(solver, problem, key, restarts: int):
  """x_per_k (K, K, 3), cost_per_k (K,): each k's best over the restarts."""
  if restarts == 1:
    result = solver.solve(problem, key)
    return result.x_per_k, result.cost_per_k
  results = jax.vmap(lambda k: solver.solve(problem, k))(restart_keys(key, restarts))
  # A NaN cost must not win over finite ones (argmin would pick it).
  cost = jnp.where(jnp.isnan(results.cost_per_k), jnp.inf, results.cost_per_k)
  best = jnp.argmin(cost, axis=0)  # (K,) restart per k
  rows = jnp.arange(problem.max_pokes)
  return results.x_per_k[best, rows], cost[best, rows]


@functools.lru_cache(maxsize=64)
def _compiled(method: str, budget: tuple, batched: bool, chunk: int | None, restarts: int = 1):
  solver = _FACTORIES[method](**dict(budget))

  def one(problem, key, tolerance, pokes):
    pokes_left, min_pokes = pokes[0], pokes[1]
    if problem.last_poke_index is not None:
      # The margin and least travel belong to the budget's last poke (traced: no recompiling).
      problem = problem.replace(last_poke_index=(pokes_left - 1).astype(jnp.int32))
    x_per_k, cost_per_k = _solve_restarts(solver, problem, key, restarts)
    # Traced, so a shrinking poke budget in a closed loop does not recompile:
    # the solver still solves every k <= K, only the choice of k is limited.
    ks = jnp.arange(1, problem.max_pokes + 1)
    allowed = (ks <= pokes_left) & (ks >= min_pokes)
    return _plan_from(problem, choose_k(x_per_k, jnp.where(allowed, cost_per_k, jnp.inf)),
                      tolerance)

  def run(problem, key, tolerance, pokes):
    _TRACES["count"] += 1  # runs at trace time only
    if not batched:
      return one(problem, key, tolerance, pokes)
    batch = jax.vmap(one, in_axes=(_problem_axes(problem), 0, None, None))
    n = problem.start.shape[0]
    if chunk is None or n <= chunk:
      return batch(problem, key, tolerance, pokes)
    # Cache-sized chunks one after another (n is a multiple of chunk).
    def split(a):
      return a.reshape((n // chunk, chunk) + a.shape[1:])
    chunked = (split(problem.start), split(problem.goal), split(key))

    def body(args):
      start, goal, k = args
      return batch(problem.replace(start=start, goal=goal), k, tolerance, pokes)

    out = jax.lax.map(body, chunked)
    return jax.tree.map(lambda a: a.reshape((n,) + a.shape[2:]), out)

  # One plan is waited for, a batch is a throughput (jaxpoke.compiler).
  return Program(f"plan-{method}", run, repr((budget, batched, chunk, restarts)),
                 latency=not batched)


def _problem_axes(problem: Problem):
  """vmap axes of a batched problem: start and goal batched, the rest shared."""
  axes = jax.tree.map(lambda _: None, problem)
  return axes.replace(start=0, goal=0)


def _check(method, budget, key, tolerance):
  if method not in METHODS:
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")
  merged = dict(DEFAULT_BUDGETS[method])
  unknown = set(budget or {}) - set(merged) - _extra_options(method)
  if unknown:
    raise ValueError(f"unknown budget options {sorted(unknown)} for method {method!r}; "
                     f"allowed: {sorted(set(merged) | _extra_options(method))}")
  merged.update(budget or {})
  if key is None:
    key = _default_key()
  tol = np.asarray(tolerance, dtype=float)
  if tol.shape != (2,) or not np.all(np.isfinite(tol)) or np.any(tol < 0):
    raise ValueError(f"tolerance must be (translation [m], rotation [rad]) >= 0, got {tolerance!r}")
  return tuple(sorted(merged.items())), key, tol


def _restarts(restarts) -> int:
  if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 1:
    raise ValueError(f"restarts must be an integer >= 1 (independent searches), got {restarts!r}")
  return int(restarts)


def _pokes(pokes_left, min_pokes, max_pokes) -> np.ndarray:
  """(2,) int32 (most, least) pokes a plan may take."""
  most = max_pokes if pokes_left is None else pokes_left
  # max_pokes itself is make_problem's to check.
  if pokes_left is not None and (
      isinstance(most, bool) or not isinstance(most, (int, np.integer))
      or not 1 <= int(most) <= int(max_pokes)):
    raise ValueError(f"pokes_left must be an integer in 1..max_pokes = {max_pokes}, "
                     f"got {pokes_left!r}")
  least = 1 if min_pokes is None else min_pokes
  if min_pokes is not None and (
      isinstance(least, bool) or not isinstance(least, (int, np.integer))
      or not 1 <= int(least) <= int(most)):
    raise ValueError(f"min_pokes must be an integer in 1..pokes_left = {int(most)}, "
                     f"got {min_pokes!r}")
  return np.array([most, least], np.int32)


@functools.lru_cache(maxsize=1)
def _default_key():
  return jax.random.key(0)


def _extra_options(method: str) -> set:
  return {"hybrid": {"polish", "learning_rate", "final_learning_rate"},
          "cem": {"momentum", "min_std"},
          "gradient": {"learning_rate", "final_learning_rate"},
          "random": set()}[method]


def plan(obj: PlanarObject, start, goal, max_pokes: int = 4, method: str = "hybrid",
         model: Any = "fast", weights=Weights(), key: jax.Array | None = None,
         workspace: Any = "default", table_bounds=None, symmetry: int = 1,
         max_impulse=None, tolerance=DEFAULT_TOLERANCE, budget: dict | None = None,
         pokes_left: int | None = None, restarts: int = 1, min_pokes: int | None = None,
         **problem_options) -> Plan:
  """Plans the fewest pokes that slide `obj` from `start` to `goal`.

  Args:
    obj: the object.
    start, goal: (3,) [m, m, rad] world poses (x, y, theta) of the CoM. The
      goal may lie outside the workspace.
    max_pokes: K, the most pokes considered; every k = 1..K is solved.
    method: "hybrid" (CEM then Gauss-Newton polish, the default), "cem",
      "gradient" (Adam from random starts) or "random" (random search).
    model: "fast" (coupled friction through its SlideTable, the default),
      "energy" (the paper's), "coupled" (integrated, slower) or a SlideTable.
    weights: `Weights(translation [1/m], rotation [1/rad], pokes [1/poke])`.
    key: PRNG key (default `jax.random.key(0)`); the plan is a deterministic
      function of it.
    workspace: "default" (`AnnulusSector()`), a workspace pytree, or None.
    table_bounds: None or (x_min, y_min, x_max, y_max) [m] for rest poses.
    symmetry: orientation symmetry order (2: a box's goal modulo pi).
    max_impulse: [N s] impulse bound (default from eq. 15, see problem.py).
    tolerance: (translation [m], rotation [rad]) for `Plan.reachable`.
    budget: solver options overriding DEFAULT_BUDGETS[method] (None on a GPU
      with method "hybrid": `jaxpoke.planning.hybrid.GPU_BUDGET`).
    pokes_left: the plan takes at most this many pokes, 1..max_pokes (None:
      max_pokes); a closed loop passes its remaining poke budget. Changing it
      does not recompile.
    min_pokes: the plan takes at least this many pokes, 1..pokes_left (None:
      1); a closed loop that wants a last poke after the approach passes
      pokes_left. Changing it does not recompile.
    restarts: independent searches from `restart_keys(key, restarts)` (one
      compiled program, vmapped); each k keeps its cheapest, so the plan
      costs at most the plain one's (up to float round-off: the vmapped
      first search is not bit-identical to the plain one). Cheaper is not
      better by every measure: it may end a little farther off in fewer
      pokes, or a few nanometres outside a constraint. The search is key-dependent where the
      feasible set is small: from the 120 accuracy-table starts, with the
      episode's options (the robot's impulse space), 72% of single searches
      planned within half the episode's tolerance, 87% of the best of 4 and
      93% of the best of 8 (experiments/bench_restarts.py). Changing it
      recompiles.
    **problem_options: cone_fraction, corner_margin, workspace_margin,
      penalty, execution_spread, last_poke_margin, last_poke_travel (see
      `make_problem`).

  Returns:
    `Plan`; if the goal cannot be met within `tolerance`, the best reachable
    plan with reachable False and a `message` saying so.

  Raises:
    ValueError: bad input (NaN poses, max_pokes < 1, unknown method or model,
      negative weights, ...).
  """
  if budget is None and method == "hybrid" and jax.default_backend() == "gpu":
    # One plan on a GPU is latency-bound by sequential kernels: one wide
    # round instead of several narrow ones (GPU_BUDGET).
    budget = GPU_BUDGET
  budget, key, tol = _check(method, budget, key, tolerance)
  restarts = _restarts(restarts)
  problem = make_problem(obj, start, goal, max_pokes, model, weights, workspace, table_bounds,
                         symmetry, max_impulse, **problem_options)
  pokes = _pokes(pokes_left, min_pokes, max_pokes)
  return _compiled(method, budget, False, None, restarts)(problem, key, tol, pokes)


def plan_batch(obj: PlanarObject, starts, goals, max_pokes: int = 4, method: str = "hybrid",
               model: Any = "fast", weights=Weights(), key: jax.Array | None = None,
               workspace: Any = "default", table_bounds=None, symmetry: int = 1,
               max_impulse=None, tolerance=DEFAULT_TOLERANCE, budget: dict | None = None,
               chunk: int | None = "auto", pokes_left: int | None = None,
               restarts: int = 1, min_pokes: int | None = None, **problem_options) -> Plan:
  """`plan` for B problems of one object: starts, goals (B, 3) -> Plan with leading B.

  Problem b uses `jax.random.fold_in(key, b)` (and its `restart_keys`). On a
  CPU the batch runs in chunks of CPU_BATCH_CHUNK problems (`chunk`; None:
  all at once).
  """
  budget, key, tol = _check(method, budget, key, tolerance)
  restarts = _restarts(restarts)
  starts = np.asarray(starts, dtype=float)
  goals = np.asarray(goals, dtype=float)
  if starts.ndim != 2 or starts.shape[1] != 3 or goals.shape != starts.shape:
    raise ValueError(f"starts and goals must both be (B, 3), got {starts.shape}, {goals.shape}")
  for name, value in (("starts", starts), ("goals", goals)):
    bad = ~np.all(np.isfinite(value), axis=1)
    if bad.any():
      raise ValueError(f"{name} must be finite; rows {np.flatnonzero(bad)[:10].tolist()} are not")
  n = len(starts)
  if chunk == "auto":
    chunk = CPU_BATCH_CHUNK if jax.default_backend() == "cpu" else None
  pad = 0 if chunk is None or n <= chunk else (-n) % chunk
  if pad:
    starts = np.concatenate([starts, np.repeat(starts[:1], pad, 0)])
    goals = np.concatenate([goals, np.repeat(goals[:1], pad, 0)])
  problem = make_problem(obj, starts, goals, max_pokes, model, weights, workspace, table_bounds,
                         symmetry, max_impulse, validate=False, **problem_options)
  keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n + pad))
  out = _compiled(method, budget, True, chunk, restarts)(problem, keys, tol,
                                                         _pokes(pokes_left, min_pokes, max_pokes))
  return jax.tree.map(lambda a: a[:n], out) if pad else out
