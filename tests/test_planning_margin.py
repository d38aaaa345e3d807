"""The planner's last-poke margin: room left on a plan's last poke for a closed loop.

`make_problem(..., last_poke_margin=(cone share, speed share))` makes the last
active poke keep |alpha| within that share of the cone and its tool speed
within that share of the impulse space's, as a constraint violation. Checked
against the closed form on hand-made candidates, the structured Jacobian
against autodiff, gradients at zero impulse, and a plan that keeps the margin.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpoke import TABLE_I
from jaxpoke.impulse_space import ImpulseSpace
from jaxpoke.planning import make_problem, plan
from jaxpoke.planning import problem as P
from jaxpoke.planning.gradient import residuals_and_jacobian

OBJ = TABLE_I["box1"]
START, GOAL = np.array([0.5, 0.0, 0.2]), np.array([0.62, 0.06, 0.5])


def _problem(margin, **kwargs):
  return make_problem(OBJ, START, GOAL, model="energy", last_poke_margin=margin, **kwargs)


def _space(speed=1.0):
  return ImpulseSpace(np.zeros(2), 0.2, 0.05, np.full((12, 36, 36), speed), restitution=0.11,
                      directional_mass=3.5)


def _candidates(alpha_share, s=0.5):
  """x (3, 4, 3): every poke at u 0.1-0.4, magnitude share s, angle alpha_share of the cone."""
  u = jnp.array([0.1, 0.2, 0.3, 0.4])
  one = jnp.stack([u, jnp.full(4, s), jnp.full(4, alpha_share)], -1)
  return jnp.stack([one, one, one])


def test_bad_margins_are_refused():
  for bad in ((0.0, 1.0), (1.0, 1.2), (0.5,), (float("nan"), 1.0), "tight"):
    with pytest.raises(ValueError, match="last_poke_margin must be None or two numbers"):
      _problem(bad)


def test_only_the_budgets_last_poke_pays_for_leaving_its_cone():
  margin, share = 0.75, 0.9
  x = _candidates(share)
  mask = P.poke_masks(4)[jnp.array([0, 2, 3])]  # k = 1, 3, 4
  plain = _problem(None)
  sim = P.simulate(plain, P.from_bounded(plain, x), mask)
  base = np.asarray(P.violations(plain, sim, mask))
  cone = float(plain.cone)
  excess = P.MARGIN_VIOLATION_SCALE * (share - margin) * cone
  # A budget of 4 (make_problem's default): only the 4-poke plan's 4th poke;
  # the 1- and 3-poke plans have pokes to spare.
  tight = _problem((margin, 1.0))
  expected = np.zeros((3, 4))
  expected[2, 3] = excess
  np.testing.assert_allclose(np.asarray(P.violations(tight, sim, mask)) - base, expected,
                             rtol=1e-4, atol=1e-9)
  # A budget of 3 (plan's pokes_left): the 3rd poke of the plans that reach it.
  expected = np.zeros((3, 4))
  expected[[1, 2], [2, 2]] = excess
  three = tight.replace(last_poke_index=np.int32(2))
  np.testing.assert_allclose(np.asarray(P.violations(three, sim, mask)) - base, expected,
                             rtol=1e-4, atol=1e-9)
  # Inside the margin, or a margin of (1, 1) even on the cone's edge: nothing added.
  for problem, xs in ((three, _candidates(0.7)), (_problem((1.0, 1.0)), _candidates(1.0)),
                      (_problem((1.0, 1.0)), _candidates(-1.0))):
    sim = P.simulate(problem, P.from_bounded(problem, xs), mask)
    np.testing.assert_array_equal(P.violations(problem, sim, mask), P.violations(plain, sim, mask))


def test_impulse_angle_is_the_angle_from_the_inward_normal():
  problem = _problem(None)
  x = _candidates(-0.6)
  sim = P.simulate(problem, P.from_bounded(problem, x), jnp.ones((3, 4)))
  np.testing.assert_allclose(P.impulse_angle(sim), -0.6 * float(problem.cone), rtol=1e-5)
  zero = P.simulate(problem, P.from_bounded(problem, x), jnp.zeros((3, 4)))
  np.testing.assert_array_equal(P.impulse_angle(zero), 0.0)


def test_the_last_poke_gets_its_speed_share_of_the_space():
  space = _space(2.5)
  plain = _problem(None, impulse_space=space, max_impulse=0.4)
  tight = _problem((1.0, 0.5), impulse_space=space, max_impulse=0.4).replace(
    last_poke_index=np.int32(1))
  x = _candidates(0.2, s=0.6)
  mask = P.poke_masks(4)[jnp.array([1])]
  sim = P.simulate(plain, P.from_bounded(plain, x[:1]), mask)
  speed = np.linalg.norm(np.asarray(P.tool_velocity(plain, sim)), axis=-1)[0]
  assert speed[0] < 2.5 and 1.25 < speed[1] < 2.5  # last: within the space, beyond half of it
  excess = np.asarray(P.violations(tight, sim, mask) - P.violations(plain, sim, mask))[0]
  expected = P.IMPULSE_VIOLATION_SCALE * (speed[1] - 1.25) / 2.5
  np.testing.assert_allclose(excess, [0.0, expected, 0.0, 0.0], rtol=1e-4, atol=1e-9)


def _check_structured_jacobian(problem, mask, candidates):
  """The structured residual Jacobian of each candidate z against autodiff, with
  finite values and gradients; returns the last candidate's residuals."""
  for z in candidates:
    r, jac = residuals_and_jacobian(problem, z, mask)
    ref = jax.jacfwd(lambda zz: P.residuals(problem, zz, mask))(z).reshape(r.shape[0], -1)
    np.testing.assert_allclose(r, P.residuals(problem, z, mask), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(jac, ref, atol=1e-4 * float(jnp.max(jnp.abs(ref))) + 1e-7)
    grad = jax.grad(lambda zz: jnp.sum(P.residuals(problem, zz, mask) ** 2))(z)
    assert np.all(np.isfinite(np.asarray(jac))) and np.all(np.isfinite(np.asarray(grad)))
  return r


@pytest.mark.parametrize("with_space", [True, False], ids=["space", "margin_only"])
def test_structured_jacobian_matches_autodiff_and_is_finite_at_zero_impulse(with_space):
  extra = dict(impulse_space=_space(0.8), max_impulse=0.4) if with_space else {}
  problem = _problem((0.6, 0.8), **extra).replace(last_poke_index=np.int32(2))
  mask = P.poke_masks(4)[2]
  _check_structured_jacobian(problem, mask, (
      jnp.array([[0.1, 0.3, 1.5], [0.4, 0.2, -1.2], [0.7, -0.5, 2.0], [0.2, 0.0, 0.0]]),
      jnp.array([[0.1, -40.0, 0.5], [0.4, -60.0, 0.0], [0.7, -60.0, -0.3], [0.2, 0.0, 0.0]])))
  # The margin binds in the first candidate: its 3rd poke is beyond 0.6 of the cone.
  r, _ = residuals_and_jacobian(problem, jnp.array([[0.1, 0.3, 1.5], [0.4, 0.2, -1.2],
                                                    [0.7, -0.5, 2.0], [0.2, 0.0, 0.0]]), mask)
  assert float(r[3 + 2]) > 0


def test_a_plan_keeps_the_budgets_last_poke_inside_the_margin():
  from jaxpoke.planning import trace_count

  cone = float(_problem(None).cone)
  # (1, 1) adds no margin and compiles the planner every margin shares.
  free = plan(OBJ, START, GOAL, max_pokes=2, model="energy", key=jax.random.key(3),
              last_poke_margin=(1.0, 1.0), pokes_left=1)
  traces = trace_count()
  kept = plan(OBJ, START, GOAL, max_pokes=2, model="energy", key=jax.random.key(3),
              last_poke_margin=(0.5, 1.0), pokes_left=1)
  spare = plan(OBJ, START, GOAL, max_pokes=2, model="energy", key=jax.random.key(3),
               last_poke_margin=(0.5, 1.0), pokes_left=2)
  assert trace_count() == traces
  # One poke reaches the goal with 73% of the cone.
  assert bool(free.reachable) and int(free.k) == 1
  assert abs(float(free.alpha[0])) > 0.5 * cone
  # With one poke in the budget and half the cone for it, it cannot.
  assert abs(float(kept.alpha[0])) <= 0.5 * cone * (1 + 1e-4) or float(kept.violation) > 0
  assert not bool(kept.reachable)
  # With two, the one-poke plan leaves a poke to spare and keeps no margin.
  assert bool(spare.reachable) and int(spare.k) == 1
  np.testing.assert_allclose(spare.alpha[0], free.alpha[0], rtol=1e-3)


def _travel_problem(travel, **kwargs):
  return make_problem(OBJ, START, GOAL, model="energy", last_poke_travel=travel, **kwargs)


def test_bad_least_travels_are_refused():
  for bad in (-0.01, float("nan"), float("inf"), "far", (0.02,), True):
    with pytest.raises(ValueError, match="last_poke_travel must be None or one finite number"):
      _travel_problem(bad)


def test_only_the_budgets_last_poke_pays_for_travelling_too_little():
  x = _candidates(0.2, s=0.3)
  mask = P.poke_masks(4)[jnp.array([0, 2, 3])]  # k = 1, 3, 4
  plain = _problem(None)
  sim = P.simulate(plain, P.from_bounded(plain, x), mask)
  travel = np.linalg.norm(np.diff(np.asarray(sim.poses)[..., :2], axis=-2), axis=-1)  # (3, 4)
  least = 1.5 * float(travel[2, 3])  # the 4-poke plan's last poke travels 2/3 of it
  base = np.asarray(P.violations(plain, sim, mask))
  expected = np.zeros((3, 4))
  expected[2, 3] = least - travel[2, 3]
  four = _travel_problem(least)
  np.testing.assert_allclose(np.asarray(P.violations(four, sim, mask)) - base, expected,
                             rtol=1e-4, atol=1e-9)
  # A budget of 3: the 3rd poke of the 3- and 4-poke plans, by its own shortfall.
  three = four.replace(last_poke_index=np.int32(2))
  expected = np.zeros((3, 4))
  expected[[1, 2], [2, 2]] = np.maximum(least - travel[[1, 2], [2, 2]], 0.0)
  assert expected[1, 2] > 0
  np.testing.assert_allclose(np.asarray(P.violations(three, sim, mask)) - base, expected,
                             rtol=1e-4, atol=1e-9)
  # A least travel below the poke's, or of 0, adds nothing.
  for problem in (_travel_problem(0.5 * float(travel.min())), _travel_problem(0.0)):
    np.testing.assert_array_equal(P.violations(problem, sim, mask), base)


def test_least_travel_jacobian_matches_autodiff_and_is_finite_at_zero_impulse():
  problem = _travel_problem(0.05, impulse_space=_space(0.8), max_impulse=0.4).replace(
      last_poke_index=np.int32(2))
  mask = P.poke_masks(4)[2]
  # The second candidate's 3rd poke has no impulse at all: zero travel.
  r = _check_structured_jacobian(problem, mask, (
      jnp.array([[0.1, 0.3, 1.5], [0.4, 0.2, -1.2], [0.7, -0.5, 2.0], [0.2, 0.0, 0.0]]),
      jnp.array([[0.1, -40.0, 0.5], [0.4, -60.0, 0.0], [0.7, -1e4, -0.3], [0.2, 0.0, 0.0]])))
  # The tiny 3rd poke of the second candidate is short of 5 cm: it pays nearly all of it.
  assert float(r[3 + 2]) == pytest.approx(problem.penalty * 0.05, rel=1e-3)


def test_a_plan_keeps_the_budgets_last_poke_long_enough():
  from jaxpoke.planning import trace_count

  goal = np.array([0.7, -0.15, -0.8])  # two pokes of the energy model, the last 18 cm
  options = dict(max_pokes=2, model="energy", key=jax.random.key(3), pokes_left=2)
  free = plan(OBJ, START, goal, last_poke_travel=0.0, **options)
  traces = trace_count()
  kept = plan(OBJ, START, goal, last_poke_travel=0.2, **options)
  assert trace_count() == traces  # the least travel is traced

  def travel(p):
    return np.linalg.norm(np.diff(np.asarray(p.poses)[: int(p.k) + 1, :2], axis=0), axis=1)

  assert bool(free.reachable) and int(free.k) == int(kept.k) == 2
  assert travel(free)[-1] < 0.2 <= travel(kept)[-1] * (1 + 1e-3)
  assert float(kept.violation) == 0
  # With a poke to spare (budget 3) the same two pokes keep no least travel.
  spare = plan(OBJ, START, goal, last_poke_travel=0.2,
               **{**options, "max_pokes": 3, "pokes_left": 3})
  assert bool(spare.reachable) and int(spare.k) == 2 and travel(spare)[-1] < 0.2
