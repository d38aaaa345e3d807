"""Planning: the problem's pieces, every solver, `plan` and MuJoCo execution.

One compiled planner (hybrid, fast model, K = 4) serves most tests, so the
file stays within a few minutes on a 2-core CPU.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpoke import TABLE_I, contour_point, distance_to_contour
from jaxpoke.planning import (Weights, cem, gradient, hybrid, make_problem, plan, plan_batch,
                              random_search, restart_keys, trace_count)
from jaxpoke.planning import problem as P
from jaxpoke.planning.gradient import cholesky_solve, damped_step, residuals_and_jacobian
from jaxpoke.planning.hybrid import GPU_BUDGET
from jaxpoke.rollout import body_points_to_world, rollout, wrap_angle
from jaxpoke.impulse_space import ImpulseSpace
from jaxpoke.workspace import AnnulusSector

# Model-predicted accuracy on reachable goals (goals within 0.6 m, 1.5 rad).
TRANSLATION_TOLERANCE = 1e-3  # [m]
ROTATION_TOLERANCE = 1e-2  # [rad]
SUCCESS_RATE = 0.95
NUM_PROBLEMS = 40
# MuJoCo-executed median error with the fast (coupled) model.
MUJOCO_TRANSLATION_MEDIAN = 5e-3  # [m]
MUJOCO_ROTATION_MEDIAN = 0.03  # [rad]
MUJOCO_PROBLEMS = 8
ON_CONTOUR_TOLERANCE = 1e-5  # [m]
JACOBIAN_TOLERANCE = 1e-4  # relative to the largest entry, float32
SOLVE_TOLERANCE = 1e-4  # relative to the largest entry of the solution, float32
ROLLOUT_TOLERANCE = 1e-6  # [m, rad] simulate against rollout, float32
COST_TOLERANCE = 1e-5  # relative, cost from residuals against the evaluated cost

OBJ = TABLE_I["box1"]


@pytest.fixture(scope="module")
def problems():
  return P.random_problems(0, NUM_PROBLEMS, OBJ)


@pytest.fixture(scope="module")
def plans(problems):
  starts, goals = problems
  return [plan(OBJ, s, g, key=jax.random.key(i)) for i, (s, g) in enumerate(zip(starts, goals))]


# --------------------------------------------------------------------------
# The problem, without a solver.


def test_default_max_impulse_follows_eq15():
  # 1.5 m/s, lambda 3.5 kg, e_r 0: iota = V lambda m / (m + lambda).
  m = float(OBJ.mass)
  expected = 1.5 * 3.5 * m / (m + 3.5)
  assert float(P.default_max_impulse(OBJ)) == pytest.approx(expected, rel=1e-6)
  assert float(make_problem(OBJ, np.zeros(3), np.ones(3)).max_impulse) == pytest.approx(
      expected, rel=1e-6)


def test_encodings_round_trip_and_bounds():
  x = P.sample_bounded(jax.random.key(1), (5, 4))
  z = P.bounded_to_unbounded(x)
  back = P.unbounded_to_bounded(z)
  np.testing.assert_allclose(back, x, atol=3e-3)
  pr = make_problem(OBJ, np.zeros(3), np.ones(3), model="energy")
  pokes = P.from_bounded(pr, P.unbounded_to_bounded(10 * jax.random.normal(jax.random.key(2),
                                                                           (100, 4, 3))))
  assert np.all((pokes.u >= 0) & (pokes.u < 1))
  assert np.all((pokes.magnitude >= 0) & (pokes.magnitude <= pr.max_impulse))
  assert np.all(np.abs(pokes.alpha) < math.atan(float(OBJ.mu_s)))


def test_rotation_error_symmetry():
  pr = make_problem(OBJ, np.zeros(3), np.array([0.5, 0.0, 0.3]), model="energy", symmetry=2)
  assert float(P.rotation_error(pr, jnp.asarray(0.3 + math.pi))) == pytest.approx(0.0, abs=1e-6)
  assert abs(float(P.rotation_error(pr, jnp.asarray(0.3 + math.pi / 2)))) == pytest.approx(
      math.pi / 2, abs=1e-5)
  plain = make_problem(OBJ, np.zeros(3), np.array([0.5, 0.0, 0.3]), model="energy")
  assert abs(float(P.rotation_error(plain, jnp.asarray(0.3 + math.pi)))) == pytest.approx(
      math.pi, abs=1e-5)


def test_violations_of_workspace_and_table():
  pr = make_problem(OBJ, np.array([0.5, 0.0, 0.0]), np.zeros(3), model="energy",
                    table_bounds=(0.0, -0.5, 1.0, 0.5), max_pokes=2)
  poses = jnp.array([[0.5, 0.0, 0.0], [0.5, 0.7, 0.0], [0.5, 0.7, 0.0]])
  world = jnp.array([[0.5, 0.0], [0.5, 0.9]])  # the second poke point is outside W
  sim = P.Rollout(jnp.ones((2, 2)), jnp.ones((2, 2)), poses, world, jnp.ones((2, 2)))
  v = P.violations(pr, sim, jnp.array([1.0, 1.0]))
  sd = float(pr.workspace.signed_distance(world[1]))
  assert float(v[0]) == pytest.approx(0.2)  # rest pose 1 is 0.2 m off the table
  assert float(v[1]) == pytest.approx(sd + P.DEFAULT_WORKSPACE_MARGIN + 0.2, rel=1e-5)
  masked = P.violations(pr, sim, jnp.array([1.0, 0.0]))  # inactive pokes are free
  assert float(masked[1]) == 0.0


def test_simulate_matches_rollout():
  """simulate slides every poke at once and chains the poses: rollout's scan, reordered."""
  pr = make_problem(OBJ, np.array([0.5, 0.1, 0.4]), np.zeros(3))
  x = P.sample_bounded(jax.random.key(5), (3, 6, 4))
  mask = P.poke_masks(4)[jnp.array([0, 1, 3])][:, None, :]
  pokes = P.from_bounded(pr, x)
  sim = P.simulate(pr, pokes, mask)
  points, _ = contour_point(OBJ, pokes.u, pr.corner_margin)
  expected = rollout(OBJ, pr.start, points, sim.impulses, pr.table)
  np.testing.assert_allclose(sim.poses, expected, atol=ROLLOUT_TOLERANCE)


@pytest.mark.parametrize("n", [1, 4, 7, 12])
def test_cholesky_solve_matches_linalg_solve(n):
  rng = np.random.default_rng(n)
  m = rng.normal(size=(3, 2, n, n)).astype(np.float32)
  a = m @ np.swapaxes(m, -1, -2) + 0.5 * np.eye(n, dtype=np.float32)
  b = rng.normal(size=(3, 2, n)).astype(np.float32)
  expected = np.linalg.solve(a.astype(np.float64), b[..., None].astype(np.float64))[..., 0]
  x = jax.jit(cholesky_solve)(a, b)
  np.testing.assert_allclose(x, expected, atol=SOLVE_TOLERANCE * np.abs(expected).max())
  assert np.all(np.isnan(cholesky_solve(-np.eye(n, dtype=np.float32), b[0, 0])))


def test_damped_step_solves_the_normal_equations():
  """The residual-space step is the Levenberg-Marquardt step, with masked pokes (zero
  columns) and satisfied constraints (zero rows) in the Jacobian."""
  rng = np.random.default_rng(0)
  jac = rng.normal(size=(4, 7, 12))
  jac[:, :, 9:] = 0.0  # the last poke is masked
  jac[:, 5:] = 0.0  # two constraints hold
  r = rng.normal(size=(4, 7))
  damping = np.array([1e-3, 1e-1, 1.0, 10.0])
  jt = np.swapaxes(jac, -1, -2)
  normal = jt @ jac
  diag = np.diagonal(normal, axis1=-2, axis2=-1)
  lhs = normal + (damping[:, None] * (diag + 1e-9))[..., None] * np.eye(12)
  expected = np.linalg.solve(lhs, -(jt @ r[..., None]))[..., 0]
  dz = jax.jit(damped_step)(*(jnp.asarray(v, jnp.float32) for v in (jac, r, damping)))
  np.testing.assert_allclose(dz, expected, atol=SOLVE_TOLERANCE * np.abs(expected).max())
  assert np.all(np.asarray(dz)[:, 9:] == 0)


def _synthetic_space(seed=0):
  """An ImpulseSpace with random tool speeds [m/s], some zero (not pokable)."""
  rng = np.random.default_rng(seed)
  values = np.clip(rng.normal(0.8, 0.5, size=(20, 12, 12)), 0.0, None)
  return ImpulseSpace(np.zeros(2), 0.2, 0.04, values, restitution=0.2, directional_mass=3.0)


def test_impulse_space_violation_matches_its_definition():
  space = _synthetic_space()
  pr = make_problem(OBJ, np.array([0.5, 0.0, 0.3]), np.zeros(3), model="energy", max_pokes=2,
                    impulse_space=space, workspace=None)
  m, lam = float(OBJ.mass), 3.0
  assert float(pr.max_impulse) == pytest.approx(space.peak() * 1.2 * lam * m / (m + lam), rel=1e-6)
  pokes = P.Pokes(jnp.array([0.1, 0.6]), jnp.array([0.2, 0.05]), jnp.array([0.1, -0.2]))
  sim = P.simulate(pr, pokes, jnp.ones(2))
  velocity = np.asarray(P.tool_velocity(pr, sim))
  # The rigid impact with that tool velocity (and the robot's lambda) gives back the impulse.
  for j in range(2):
    theta = float(sim.poses[j, 2])
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    v_body = rot.T @ velocity[j]
    r, n = np.asarray(sim.points[j]), np.asarray(sim.normals[j])
    r_perp = np.array([-r[1], r[0]])
    w_matrix = np.eye(2) * (1 / m + 1 / lam) + np.outer(r_perp, r_perp) / float(OBJ.inertia)
    inward = -n
    change = v_body + 0.2 * (v_body @ inward) * inward  # tangential, and (1 + e) x normal
    np.testing.assert_allclose(np.linalg.solve(w_matrix, change), sim.impulses[j], atol=1e-6)
  speed = np.linalg.norm(velocity, axis=1)
  limit = space.max_speed(sim.world_points, np.arctan2(velocity[:, 1], velocity[:, 0]))
  expected = P.IMPULSE_VIOLATION_SCALE * np.maximum(speed - limit, 0.0) / space.peak()
  np.testing.assert_allclose(P.violations(pr, sim, jnp.ones(2)), expected, atol=1e-6)
  with pytest.raises(ValueError, match="ImpulseSpace"):
    make_problem(OBJ, np.zeros(3), np.zeros(3), impulse_space="robot")


@pytest.mark.parametrize("with_space, key, mask, offset", [
    (False, 3, [1.0, 1.0, 1.0, 0.0], 0.2),
    (True, 4, [1.0, 1.0, 0.0, 0.0], 0.3),
], ids=["plain", "impulse_space"])
def test_structured_jacobian_matches_the_full_one(with_space, key, mask, offset):
  pr = make_problem(OBJ, np.array([0.5, 0.0, 0.2]), np.array([0.7, 0.2, 1.0]), model="energy",
                    impulse_space=_synthetic_space(1) if with_space else None)
  z = P.bounded_to_unbounded(P.sample_bounded(jax.random.key(key), (4,)) * jnp.array(
      [1.0, 0.6, 0.6]) + jnp.array([0.0, offset, 0.0]))
  mask = jnp.array(mask)
  r, jac = jax.jit(residuals_and_jacobian)(pr, z, mask)
  np.testing.assert_allclose(r, jax.jit(P.residuals)(pr, z, mask), atol=1e-6)
  full = jax.jit(jax.jacfwd(lambda p, zz: P.residuals(p, zz.reshape(4, 3), mask), argnums=1))(
      pr, z.reshape(12))
  assert np.all(np.isfinite(jac))
  np.testing.assert_allclose(jac, full, atol=JACOBIAN_TOLERANCE * float(jnp.max(jnp.abs(full))))


def test_plans_keep_within_the_impulse_space():
  """A space whose tool moves only about +x (world): every planned poke is deliverable."""
  values = np.zeros((30, 36, 36))
  directions = 2 * np.pi * np.arange(36) / 36
  azimuths = -np.pi + 2 * np.pi * np.arange(36) / 36
  world = azimuths[:, None] + directions[None, :]
  values[:] = np.where(np.cos(world) > np.cos(np.radians(35)), 1.5, 0.0)[None]
  space = ImpulseSpace(np.zeros(2), 0.2, 0.025, values, restitution=0.1, directional_mass=3.5)
  start, goal = np.array([0.45, 0.0, 0.0]), np.array([0.6, 0.03, 0.3])
  p = plan(OBJ, start, goal, key=jax.random.key(0), workspace=None, impulse_space=space,
           budget=dict(num_samples=256, num_elites=16, iterations=8))
  assert int(p.k) >= 1 and float(p.translation_error) < 0.01
  pr = make_problem(OBJ, start, goal, workspace=None, impulse_space=space)
  k = int(p.k)
  mask = (np.arange(4) < k).astype(np.float32)
  sim = P.simulate(pr, P.Pokes(p.u, p.magnitude, p.alpha), jnp.asarray(mask))
  velocity = np.asarray(P.tool_velocity(pr, sim))[:k]
  angle = np.arctan2(velocity[:, 1], velocity[:, 0])
  assert np.all(np.cos(angle) > np.cos(np.radians(40)))  # the tool moves only about +x
  limit = np.asarray(space.max_speed(sim.world_points[:k], angle))
  assert np.all(np.linalg.norm(velocity, axis=1) <= limit + 1e-5)
  assert float(p.violation) == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------------
# Every solver factory: jit-able, finite, shapes, deterministic.


@pytest.mark.parametrize("factory", [
    lambda: cem(num_samples=16, num_elites=4, iterations=2),
    lambda: gradient(num_starts=4, steps=10),
    lambda: hybrid(num_samples=8, num_elites=4, iterations=1, num_polished=2, polish_steps=2,
                   polish="adam"),
    lambda: random_search(num_samples=32),
], ids=["cem", "gradient", "hybrid_adam", "random"])
def test_solver_factories(factory):
  # Energy model and K = 2 keep the compile short; vmap over problems is
  # exercised by plan_batch.
  pr = make_problem(OBJ, np.array([0.5, 0.0, 0.0]), np.array([0.7, 0.1, 0.5]), model="energy",
                    max_pokes=2)
  solve = jax.jit(factory().solve)
  a = solve(pr, jax.random.key(0))
  b = solve(pr, jax.random.key(0))
  assert a.x.shape == (2, 3) and a.x_per_k.shape == (2, 2, 3) and a.cost_per_k.shape == (2,)
  assert 1 <= int(a.k) <= 2
  assert np.all(np.isfinite(a.cost_per_k))
  assert float(a.cost) == float(jnp.min(a.cost_per_k))
  np.testing.assert_array_equal(a.x, b.x)


def test_hybrid_costs_are_the_evaluated_costs():
  """hybrid prices polished candidates from their residuals: the weighted cost."""
  pr = make_problem(OBJ, np.array([0.5, 0.0, 0.0]), np.array([0.7, 0.1, 0.5]), model="energy",
                    max_pokes=2)
  result = jax.jit(hybrid(num_samples=8, num_elites=4, iterations=1, num_polished=2,
                          polish_steps=2).solve)(pr, jax.random.key(0))
  cost, _ = P.evaluate(pr, result.x_per_k, P.poke_masks(2))
  np.testing.assert_allclose(result.cost_per_k, cost, rtol=COST_TOLERANCE)


def test_coupled_model_plans():
  p = plan(OBJ, [0.5, 0.0, 0.0], [0.62, 0.05, 0.3], max_pokes=2, model="coupled",
           method="random", budget=dict(num_samples=16))
  assert np.all(np.isfinite(np.asarray(p.poses)))
  assert 1 <= int(p.k) <= 2


# --------------------------------------------------------------------------
# plan(): accuracy, constraints, determinism, replanning, reachability.


def test_accuracy_on_reachable_goals(plans):
  t = np.array([float(p.translation_error) for p in plans])
  r = np.array([float(p.rotation_error) for p in plans])
  ok = (t <= TRANSLATION_TOLERANCE) & (r <= ROTATION_TOLERANCE)
  assert ok.mean() >= SUCCESS_RATE, (t[~ok], r[~ok])
  reachable = np.array([bool(p.reachable) for p in plans])
  np.testing.assert_array_equal(reachable, ok & np.array([float(p.violation) == 0 for p in plans]))


def test_gpu_budget_accuracy_on_reachable_goals(problems):
  starts, goals = problems
  ok = []
  for i, (s, g) in enumerate(zip(starts, goals)):
    p = plan(OBJ, s, g, key=jax.random.key(i), budget=GPU_BUDGET)
    ok.append(float(p.translation_error) <= TRANSLATION_TOLERANCE
              and float(p.rotation_error) <= ROTATION_TOLERANCE)
  assert np.mean(ok) >= SUCCESS_RATE


def test_pokes_on_contour_in_cone_inside_workspace(plans):
  cone = math.atan(float(OBJ.mu_s))
  workspace = AnnulusSector()
  for p in plans:
    k = int(p.k)
    points, impulses = np.asarray(p.points), np.asarray(p.impulses)
    poses, world = np.asarray(p.poses), np.asarray(p.world_points)
    assert np.all(np.abs(np.asarray(distance_to_contour(OBJ, points[:k]))) <= ON_CONTOUR_TOLERANCE)
    assert np.all(np.abs(np.asarray(p.alpha)[:k]) < cone)
    assert np.all(np.asarray(p.magnitude) <= float(P.default_max_impulse(OBJ)) * (1 + 1e-6))
    np.testing.assert_allclose(np.linalg.norm(impulses, axis=-1), np.asarray(p.magnitude),
                               atol=1e-6)
    np.testing.assert_allclose(world[:k], body_points_to_world(poses[:k], points[:k]), atol=1e-6)
    assert np.all(np.asarray(workspace.contains(world[:k])))
    # Unused pokes are zeros and leave the pose alone.
    assert np.all(points[k:] == 0) and np.all(impulses[k:] == 0)
    np.testing.assert_allclose(poses[k:], np.broadcast_to(poses[k], poses[k:].shape))


def test_impulse_angle_from_inward_normal(plans):
  from jaxpoke.contour import contour_point
  p = plans[0]
  k = int(p.k)
  _, normal = contour_point(OBJ, p.u[:k], P.DEFAULT_CORNER_MARGIN)
  impulse = np.asarray(p.impulses)[:k]
  inward = -np.asarray(normal)
  angle = np.arctan2(inward[:, 0] * impulse[:, 1] - inward[:, 1] * impulse[:, 0],
                     np.sum(inward * impulse, -1))
  np.testing.assert_allclose(angle, np.asarray(p.alpha)[:k], atol=1e-5)


def test_deterministic_for_a_key(problems):
  s, g = problems[0][3], problems[1][3]
  a = plan(OBJ, s, g, key=jax.random.key(7))
  b = plan(OBJ, s, g, key=jax.random.key(7))
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(x, y)


def test_restarts_keep_each_k_at_its_best_over_the_restarts(problems):
  s, g = problems[0][2], problems[1][2]
  key = jax.random.key(3)
  keys = restart_keys(key, 3)
  # The first restart's key is the plain plan's.
  np.testing.assert_array_equal(jax.random.key_data(keys[0]), jax.random.key_data(key))
  # A weak search, so that each key ends elsewhere and the choice matters.
  weak = dict(budget=dict(num_samples=8, num_elites=2, iterations=1, num_polished=2,
                          polish_steps=2))
  alone = [plan(OBJ, s, g, key=k, **weak) for k in keys]
  costs = [float(p.cost) for p in alone]
  assert np.ptp(costs) > 1e-3 * max(costs)
  both = plan(OBJ, s, g, key=key, restarts=3, **weak)
  # The best of each k over the restarts makes the plan the cheapest of the
  # three (vmapped, a search rounds differently in float32: 2e-5 here,
  # against the keys' 1e-3 spread).
  assert float(both.cost) == pytest.approx(min(costs), rel=1e-4)
  best = alone[int(np.argmin(costs))]
  assert int(both.k) == int(best.k)
  np.testing.assert_allclose(np.asarray(both.poses), np.asarray(best.poses), atol=1e-4)
  # plan_batch: row b is plan with fold_in(key, b) and the same restarts.
  batch = plan_batch(OBJ, np.stack([s, s]), np.stack([g, g]), key=key, restarts=2, **weak)
  for b in range(2):
    row = plan(OBJ, s, g, key=jax.random.fold_in(key, b), restarts=2, **weak)
    assert float(batch.cost[b]) == pytest.approx(float(row.cost), rel=1e-4)


@pytest.mark.parametrize("restarts", [0, 2.0, True, "4"])
def test_bad_restarts_are_refused(restarts):
  with pytest.raises(ValueError, match="restarts must be an integer >= 1"):
    plan(OBJ, [0.5, 0.0, 0.0], [0.6, 0.0, 0.0], restarts=restarts)
  with pytest.raises(ValueError, match="restarts must be an integer >= 1"):
    restart_keys(jax.random.key(0), restarts)


def test_replanning_does_not_recompile(problems):
  s, g = problems[0][5], problems[1][5]
  first = plan(OBJ, s, g)
  before = trace_count()
  observed = np.asarray(first.poses[1]) + np.array([0.003, -0.002, 0.01])  # perturbed pose
  again = plan(OBJ, observed, g, key=jax.random.key(1))
  plan(OBJ, [0.5, 0.1, 0.0], [0.6, 0.0, 1.0], weights=Weights(2.0, 0.2, 1e-3),
       key=jax.random.key(2))
  assert trace_count() == before
  assert float(again.translation_error) <= 10 * TRANSLATION_TOLERANCE


def test_unreachable_goal_gives_best_reachable_plan():
  start = np.array([0.5, 0.0, 0.0])
  goal = np.array([5.5, 0.0, 0.0])  # 5 m away, far beyond K pokes
  p = plan(OBJ, start, goal)
  assert not bool(p.reachable)
  assert "not reachable" in p.message
  assert float(p.violation) == 0.0  # it stays inside the constraints
  final = np.asarray(p.poses)[int(p.k)]
  assert np.linalg.norm(goal[:2] - final[:2]) < np.linalg.norm(goal[:2] - start[:2]) - 0.3
  assert float(p.translation_error) == pytest.approx(np.linalg.norm(goal[:2] - final[:2]),
                                                      rel=1e-5)


def test_goal_outside_workspace_is_reached():
  start = np.array([0.6, 0.0, 0.0])
  goal = np.array([0.85, 0.05, 0.2])  # beyond r_max = 0.75
  assert not bool(AnnulusSector().contains(goal[:2]))
  p = plan(OBJ, start, goal)
  assert bool(p.reachable), p.message
  assert "reached" in p.message


def test_plan_batch_matches_shapes_and_accuracy(problems):
  starts, goals = problems[0][:6], problems[1][:6]
  out = plan_batch(OBJ, starts, goals, key=jax.random.key(0), chunk=4)  # 2 chunks, padded
  assert out.points.shape == (6, 4, 2) and out.poses.shape == (6, 5, 3)
  assert np.mean(np.asarray(out.reachable)) >= 5 / 6
  assert len(out.message) == 6


@pytest.mark.parametrize("kwargs, match", [
    (dict(start=[np.nan, 0.0, 0.0]), "start must be finite"),
    (dict(goal=[0.0, np.inf, 0.0]), "goal must be finite"),
    (dict(goal=[0.0, 0.0]), "goal must be a pose"),
    (dict(max_pokes=0), "max_pokes must be an integer >= 1"),
    (dict(method="genetic"), "method must be one of"),
    (dict(model="mujoco"), "model must be one of"),
    (dict(weights=(1.0, -0.1, 0.001)), "weights must be three finite numbers >= 0"),
    (dict(tolerance=(-1.0, 0.01)), "tolerance"),
    (dict(budget=dict(num_sampels=3)), "unknown budget options"),
    (dict(workspace="everywhere"), "workspace must be"),
    (dict(max_impulse=-1.0), "max_impulse"),
])
def test_bad_input_is_refused(kwargs, match):
  args = dict(start=[0.5, 0.0, 0.0], goal=[0.6, 0.0, 0.0])
  args.update(kwargs)
  start, goal = args.pop("start"), args.pop("goal")
  with pytest.raises(ValueError, match=match):
    plan(OBJ, start, goal, **args)


def test_plan_batch_refuses_nan_rows():
  starts = np.zeros((3, 3))
  starts[1, 2] = np.nan
  with pytest.raises(ValueError, match=r"starts must be finite; rows \[1\]"):
    plan_batch(OBJ, starts, np.ones((3, 3)))


def test_plot_plan(plans, problems, tmp_path):
  from jaxpoke.planning.plot import plot_plan
  path = tmp_path / "plan.png"
  plot_plan(OBJ, plans[0], problems[1][0], str(path), workspace=AnnulusSector())
  assert path.stat().st_size > 10_000


# --------------------------------------------------------------------------
# MuJoCo execution of planned impulses.


def test_mujoco_executed_error(plans, problems):
  free_object = pytest.importorskip("jaxpoke.sim.free_object")
  _, goals = problems
  t, r = [], []
  for p, goal in zip(plans[:MUJOCO_PROBLEMS], goals[:MUJOCO_PROBLEMS]):
    poses = free_object.execute_plan(OBJ, p)
    t.append(np.linalg.norm(poses[-1, :2] - goal[:2]))
    r.append(abs(float(wrap_angle(goal[2] - poses[-1, 2]))))
  assert free_object.TIMESTEP <= 1e-4
  assert np.median(t) <= MUJOCO_TRANSLATION_MEDIAN, t
  assert np.median(r) <= MUJOCO_ROTATION_MEDIAN, r


def test_grid_workspace_in_the_problem():
  from jaxpoke.workspace import GridWorkspace
  inside = np.zeros((20, 20), bool)
  inside[5:15, 5:15] = True  # cells 0.05 m: x, y in [0.25, 0.70] m
  grid = GridWorkspace.from_occupancy(inside, origin=(0.0, -0.5), resolution=0.05)
  pr = make_problem(OBJ, np.array([0.5, 0.0, 0.0]), np.zeros(3), model="energy",
                    workspace=grid, workspace_margin=0.0, max_pokes=1)
  poses = jnp.array([[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]])
  sim_in = P.Rollout(jnp.ones((1, 2)), jnp.ones((1, 2)), poses, jnp.array([[0.45, -0.05]]),
                     jnp.ones((1, 2)))
  sim_out = sim_in._replace(world_points=jnp.array([[0.9, -0.05]]))
  assert float(P.violations(pr, sim_in, jnp.ones(1))[0]) == 0.0
  assert float(P.violations(pr, sim_out, jnp.ones(1))[0]) > 0.1
