"""`plan(..., pokes_left=n)`: the closed loop's remaining poke budget.

The solver still solves every k <= K; only the choice of k is limited, so the
plan must be the best of the allowed k, and a new n must not recompile.
"""

import jax
import numpy as np
import pytest

from jaxpoke import TABLE_I
from jaxpoke.planning import plan, trace_count

OBJ = TABLE_I["box1"]
START = (0.45, -0.05, 0.0)
# Far and turned: the unconstrained plan takes several pokes.
GOAL = (0.62, 0.12, 1.2)


@pytest.fixture(scope="module")
def plans():
  key = jax.random.key(3)
  free = plan(OBJ, START, GOAL, key=key)
  limited = {n: plan(OBJ, START, GOAL, key=key, pokes_left=n) for n in (1, 2, 4)}
  return free, limited


def test_pokes_left_caps_k_and_keeps_the_best_allowed_plan(plans):
  free, limited = plans
  assert int(free.k) > 1, "the test goal should need several pokes"
  for n, p in limited.items():
    assert 1 <= int(p.k) <= n
    # The same solver run (same key): the allowed plan is the best of k <= n,
    # so its cost is never below the unconstrained plan's and falls with n.
    assert float(p.cost) >= float(free.cost) - 1e-7
  assert float(limited[1].cost) >= float(limited[2].cost) - 1e-7 >= float(limited[4].cost) - 2e-7
  np.testing.assert_allclose(limited[4].cost, free.cost, rtol=1e-6)
  # Pokes beyond k are zero: the executor never sees more than n pokes.
  one = limited[1]
  assert np.all(np.asarray(one.impulses)[1:] == 0)


def test_pokes_left_does_not_recompile():
  key = jax.random.key(4)
  plan(OBJ, START, GOAL, key=key, pokes_left=3)
  before = trace_count()
  plan(OBJ, START, GOAL, key=key, pokes_left=2)
  plan(OBJ, START, GOAL, key=key, pokes_left=1)
  assert trace_count() == before


@pytest.mark.parametrize("bad", [0, 5, -1, 1.5, True, "2"])
def test_pokes_left_out_of_range_is_refused(bad):
  with pytest.raises(ValueError, match="pokes_left must be an integer in 1..max_pokes"):
    plan(OBJ, START, GOAL, pokes_left=bad)


def test_min_pokes_takes_the_best_plan_of_exactly_that_many():
  # Near goal: the free plan takes one poke; asked for at least three, the
  # plan is the same solve's best 3-poke candidate, never cheaper, no recompile.
  key = jax.random.key(5)
  near = (0.52, -0.03, 0.2)
  free = plan(OBJ, START, near, key=key, pokes_left=3)
  before = trace_count()
  three = plan(OBJ, START, near, key=key, pokes_left=3, min_pokes=3)
  assert trace_count() == before
  assert int(free.k) < 3 and int(three.k) == 3
  assert float(three.cost) >= float(free.cost) - 1e-7
  assert np.all(np.linalg.norm(np.asarray(three.impulses)[:3], axis=1) > 0)


@pytest.mark.parametrize("bad", [0, 4, 1.5, True])
def test_min_pokes_out_of_range_is_refused(bad):
  with pytest.raises(ValueError, match="min_pokes must be an integer in 1..pokes_left = 3"):
    plan(OBJ, START, GOAL, pokes_left=3, min_pokes=bad)
