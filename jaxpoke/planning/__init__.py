"""Poke planning (Sec. IV, eq. 21-30): the problem, its solvers and `plan`.

- `definition`: `Problem`, `Weights`, `make_problem` and their defaults.
- `problem`: decision variables, cost, constraints (and `definition`'s names).
- `cem`, `gradient`, `hybrid`: solver factories returning pure, jit-able
  `solve(problem, key) -> SolverResult`.
- `plan`: `plan(obj, start, goal, ...) -> Plan`, `plan_batch`.
- `plot`: `plot_plan(obj, plan, goal, path)`.
"""

from jaxpoke.planning.cem import CEMSolver, Solver, cem, random_search
from jaxpoke.planning.gradient import gauss_newton_polish, gradient
from jaxpoke.planning.hybrid import GPU_BUDGET, hybrid
from jaxpoke.planning.plan import (DEFAULT_BUDGETS, METHODS, Plan, plan, plan_batch, restart_keys,
                                   trace_count)
from jaxpoke.planning.plot import plot_plan
from jaxpoke.planning.problem import (Problem, SolverResult, Weights, default_max_impulse,
                                      make_problem, random_problems)

__all__ = [
    "CEMSolver", "DEFAULT_BUDGETS", "GPU_BUDGET", "METHODS", "Plan", "Problem", "Solver", "SolverResult",
    "Weights", "cem", "default_max_impulse", "gauss_newton_polish", "gradient", "hybrid",
    "make_problem", "plan", "plan_batch", "plot_plan", "random_problems", "random_search",
    "restart_keys", "trace_count",
]
