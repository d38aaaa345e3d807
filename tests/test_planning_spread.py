"""The planner's execution spread: pricing a plan's last poke for a closed loop.

Feedback corrects every executed poke's error except the last one's, so
`make_problem(..., execution_spread=(s_t, s_r))` adds w1 s_t |travel| +
w2 s_r |turn| of the last active poke to the cost. Checked against the
definition on hand-made poses, the solver's residual pricing against the
evaluated cost, the structured Jacobian against autodiff, gradients at zero
impulse, and a plan's shape on a long straight goal.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpoke import TABLE_I
from jaxpoke.planning import hybrid, make_problem, plan
from jaxpoke.planning import problem as P
from jaxpoke.planning.gradient import residuals_and_jacobian

OBJ = TABLE_I["box1"]
SPREAD = (0.1, 0.2)
COST_TOLERANCE = 1e-5  # relative, float32
JACOBIAN_TOLERANCE = 1e-4  # relative to the largest entry, float32


def _problem(spread=SPREAD, **kwargs):
  return make_problem(OBJ, np.array([0.5, 0.0, 0.2]), np.array([0.7, 0.1, 0.8]),
                      model="energy", execution_spread=spread, **kwargs)


def test_last_poke_step_is_the_step_where_the_mask_ends():
  poses = jnp.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.2], [0.1, 0.3, 0.5], [0.1, 0.3, 0.5]])
  np.testing.assert_allclose(P.last_poke_step(poses, jnp.array([1.0, 1.0, 0.0])),
                             [0.0, 0.3, 0.3], atol=1e-7)
  np.testing.assert_allclose(P.last_poke_step(poses, jnp.array([1.0, 0.0, 0.0])),
                             [0.1, 0.0, 0.2], atol=1e-7)
  np.testing.assert_allclose(P.last_poke_step(poses, jnp.zeros(3)), np.zeros(3), atol=0)


def test_the_cost_adds_the_priced_last_poke():
  with_spread, plain = _problem(), _problem(spread=None)
  x = P.sample_bounded(jax.random.key(1), (5, 4)) * jnp.array([1.0, 0.5, 0.8])
  mask = P.poke_masks(4)[jnp.array([0, 1, 2, 3, 2])]
  cost, terms = P.evaluate(with_spread, x, mask)
  base, base_terms = P.evaluate(plain, x, mask)
  sim = P.simulate(plain, P.from_bounded(plain, x), mask)
  k = np.asarray(jnp.sum(mask, -1)).astype(int)
  poses = np.asarray(sim.poses)
  step = np.stack([poses[i, k[i]] - poses[i, k[i] - 1] for i in range(len(k))])
  travel, turn = np.hypot(step[:, 0], step[:, 1]), np.abs(step[:, 2])
  np.testing.assert_allclose(terms.last_travel, travel, rtol=1e-5)
  np.testing.assert_allclose(terms.last_turn, turn, rtol=1e-5, atol=1e-7)
  w = np.asarray(plain.weights)
  np.testing.assert_allclose(cost, base + w[0] * SPREAD[0] * travel + w[1] * SPREAD[1] * turn,
                             rtol=COST_TOLERANCE)
  assert float(base_terms.last_travel) == 0.0  # no spread: nothing priced


def test_hybrid_prices_polished_candidates_with_the_spread():
  pr = make_problem(OBJ, np.array([0.5, 0.0, 0.0]), np.array([0.7, 0.1, 0.5]), model="energy",
                    max_pokes=2, execution_spread=SPREAD)
  result = jax.jit(hybrid(num_samples=8, num_elites=4, iterations=1, num_polished=2,
                          polish_steps=2).solve)(pr, jax.random.key(0))
  cost, _ = P.evaluate(pr, result.x_per_k, P.poke_masks(2))
  np.testing.assert_allclose(result.cost_per_k, cost, rtol=COST_TOLERANCE)


def test_structured_jacobian_with_the_spread_matches_autodiff():
  pr = _problem()
  z = P.bounded_to_unbounded(P.sample_bounded(jax.random.key(3), (4,)) * jnp.array(
      [1.0, 0.6, 0.6]) + jnp.array([0.0, 0.2, 0.0]))
  mask = jnp.array([1.0, 1.0, 1.0, 0.0])
  r, jac = jax.jit(residuals_and_jacobian)(pr, z, mask)
  assert r.shape == (P.goal_rows(pr) + 4,) == (10,)
  np.testing.assert_allclose(r, jax.jit(P.residuals)(pr, z, mask), atol=1e-6)
  full = jax.jit(jax.jacfwd(lambda p, zz: P.residuals(p, zz.reshape(4, 3), mask), argnums=1))(
      pr, z.reshape(12))
  np.testing.assert_allclose(jac, full, atol=JACOBIAN_TOLERANCE * float(jnp.max(jnp.abs(full))))


@pytest.mark.parametrize("smoothing", [0.0, 1e-3])
def test_gradient_is_finite_at_zero_impulse(smoothing):
  pr = _problem()
  x = jnp.zeros((4, 3)).at[:, 0].set(0.3)  # every magnitude 0: the object never moves
  mask = P.poke_masks(4)[3]
  grad = jax.grad(lambda xx: P.evaluate(pr, xx, mask, smoothing)[0])(x)
  assert np.all(np.isfinite(np.asarray(grad)))


@pytest.mark.parametrize("spread", [(0.1,), (0.1, -0.1), (1.0, 0.1), (np.nan, 0.1)])
def test_bad_spread_is_refused(spread):
  with pytest.raises(ValueError, match="execution_spread must be None or two numbers in"):
    _problem(spread=spread)


def test_a_long_straight_goal_ends_with_a_short_poke():
  """Without the spread the fewest pokes win; with it the last poke is short."""
  start, goal = np.array([0.5, 0.0, 0.0]), np.array([0.72, 0.0, 0.0])
  options = dict(model="energy", max_pokes=3, workspace=None, key=jax.random.key(0))
  plain = plan(OBJ, start, goal, **options)
  spread = plan(OBJ, start, goal, execution_spread=(0.1, 0.1), **options)

  def last_travel(p):
    poses = np.asarray(p.poses)
    k = int(p.k)
    return float(np.hypot(*(poses[k, :2] - poses[k - 1, :2])))

  assert float(plain.translation_error) < 2e-3 and float(spread.translation_error) < 2e-3
  assert int(spread.k) >= 2
  assert last_travel(spread) < 0.3 * last_travel(plain)
