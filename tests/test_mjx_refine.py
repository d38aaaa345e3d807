"""MJX poke rollouts, their derivatives, and the MJX refiners (jaxpoke.sim.mjx_refine,
mjx_gradient) against C MuJoCo on the same scene and against its slopes.

The rollout's value and Jacobian compile together (about 2 minutes on the
2-core CPU); the refinement tests compile the planner and each refiner as
well (50 s and 115 s from an empty cache there).
"""

import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from jaxpoke import TABLE_I, contour_point, impulse_from_angle, wrap_angle
from jaxpoke.planning.problem import DEFAULT_CORNER_MARGIN
from jaxpoke.sim import free_object, mjx_gradient, mjx_refine, mjx_scene

_CACHE = pathlib.Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax_mjx"
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# MJX against C MuJoCo on the same timestep (the tolerances).
TRANSLATION_TOLERANCE = 2e-3  # [m]
ROTATION_TOLERANCE = 0.01  # [rad]
# d rest / d poke: MJX forward mode against the least-squares slope of C
# MuJoCo (converged solver, same timestep) over +-SECANT_HALF_WIDTH. Tight
# central differences are no reference: the rest pose jumps by ~0.1-0.3 mm
# and ~1-4 mrad every ~1e-3 rad of angle (the corner contacts hop after the
# poke); experiments/bench_mjx_gradient.py measured AD within 13-36% of this
# slope, the coupled model within 10-24%. Relative error of the Jacobian with
# rows weighted as the planner's cost (1 m ~ 10 rad) and columns scaled by
# each variable's range.
JACOBIAN_TOLERANCE = 0.4
SECANT_HALF_WIDTH = np.array([0.005, 0.005, 0.015])  # u, magnitude [N s], alpha [rad]
SECANT_POINTS = 9
JACOBIAN_WEIGHT = np.array([1.0, 1.0, 0.1])[:, None] * np.array([1.0, 0.3, 0.36])[None]

OBJ = TABLE_I["box1"]
POSE0 = np.array([0.5, 0.1, 0.3])
# Two pokes (u, magnitude [N s], alpha [rad]): the -x face, then the -y face.
POKES = np.array([[0.6, 0.12, 0.1], [0.85, 0.09, -0.15]])


def _point_impulse(v):
  point, normal = contour_point(OBJ, v[..., 0], DEFAULT_CORNER_MARGIN)
  return point, impulse_from_angle(normal, v[..., 1], v[..., 2])


def test_safe_sqrt_has_the_same_values_and_finite_derivatives():
  x = jnp.array([0.0, 1e-30, 0.25, 2.0, -1.0])
  got = mjx_gradient.safe_sqrt(x)
  want = jnp.sqrt(x)
  assert np.array_equal(np.asarray(got), np.asarray(want), equal_nan=True)
  grads = jax.vmap(jax.grad(mjx_gradient.safe_sqrt))(x)
  assert np.all(np.isfinite(np.asarray(grads)))
  np.testing.assert_allclose(grads[2:4], 0.5 / np.sqrt(x[2:4]), rtol=1e-6)
  from mujoco.mjx._src import solver

  before = solver.jp
  with mjx_gradient.safe_solver_sqrt():
    assert solver.jp.sqrt is mjx_gradient.safe_sqrt
    assert solver.jp.dot is jnp.dot
  assert solver.jp is before


@pytest.fixture(scope="module")
def rollout_and_jacobian():
  """Rest poses of POKES in MJX and d (pose after poke 1) / d (poke 1), one compilation."""
  xml = mjx_scene.free_object_mjcf(OBJ)
  mj_model = mujoco.MjModel.from_xml_string(xml)
  model = mjx.put_model(mj_model)
  rollout = mjx_refine.make_poke_rollout(mj_model)

  def poses(first):
    v = jnp.concatenate([first[None], jnp.asarray(POKES[1:], jnp.float32)])
    point, impulse = _point_impulse(v)
    out = rollout(model, POSE0, point[None], impulse[None], 2)
    return out.poses[0, 1], (out.poses[0], out.rested[0])

  jac = jax.jit(mjx_gradient.traced_safely(jax.jacfwd(poses, has_aux=True)))
  jacobian, (all_poses, rested) = jac(jnp.asarray(POKES[0], jnp.float32))
  return np.asarray(all_poses), bool(rested), np.asarray(jacobian)


def _c_poses(first):
  v = np.concatenate([first[None], POKES[1:]])
  point, impulse = (np.asarray(a, float) for a in _point_impulse(jnp.asarray(v, jnp.float32)))
  # Same timestep as MJX, C MuJoCo's converged default solver.
  return mjx_refine.simulate_pokes_c(
    free_object.object_mjcf(OBJ, mjx_scene.TIMESTEP), POSE0, point, impulse
  )


def test_poke_rollout_matches_c_mujoco(rollout_and_jacobian):
  poses, rested, _ = rollout_and_jacobian
  want = _c_poses(POKES[0])
  print("mjx", poses, "\nC", want)
  assert rested
  trans = np.hypot(*(poses[:, :2] - want[:, :2]).T)
  rot = np.abs(np.asarray(wrap_angle(jnp.asarray(poses[:, 2] - want[:, 2]))))
  assert np.all(trans <= TRANSLATION_TOLERANCE), trans
  assert np.all(rot <= ROTATION_TOLERANCE), rot
  assert np.all(np.hypot(*np.diff(want[:, :2], axis=0).T) > 0.03)  # both pokes moved it


def test_poke_jacobian_matches_the_c_mujoco_slope(rollout_and_jacobian):
  from jaxpoke import poke

  _, _, jacobian = rollout_and_jacobian
  offsets = np.linspace(-1, 1, SECANT_POINTS)[:, None] * SECANT_HALF_WIDTH
  slopes = []
  for j in range(3):
    x = offsets[:, j]
    y = np.array([_c_poses(POKES[0] + dx * np.eye(3)[j])[1] for dx in x])
    slopes.append(
      np.sum((x - x.mean())[:, None] * (y - y.mean(0)), 0) / np.sum((x - x.mean()) ** 2)
    )
  reference = np.stack(slopes, 1)

  def coupled(v):
    point, impulse = _point_impulse(v)
    return poke(OBJ, jnp.asarray(POSE0, jnp.float32), point, impulse, "coupled")

  analytic = np.asarray(jax.jacfwd(coupled)(jnp.asarray(POKES[0], jnp.float32)))
  error = lambda j: (
    np.linalg.norm((j - reference) * JACOBIAN_WEIGHT)
    / np.linalg.norm(  # noqa: E731
      reference * JACOBIAN_WEIGHT
    )
  )
  print(
    "MJX jacfwd\n",
    jacobian,
    "\nC MuJoCo slope\n",
    reference,
    "\ncoupled model\n",
    analytic,
    "\nrelative errors: MJX",
    error(jacobian),
    "coupled",
    error(analytic),
  )
  assert np.all(np.isfinite(jacobian))
  assert error(jacobian) <= JACOBIAN_TOLERANCE


@pytest.mark.parametrize("method", ["cem", "gauss_newton"])
def test_refined_plan_beats_the_analytic_plan_in_c_mujoco(method):
  from jaxpoke.planning import make_problem, plan

  start, goal = np.array([0.45, 0.05, 0.4]), np.array([0.62, -0.02, 0.9])
  analytic = plan(OBJ, start, goal, key=jax.random.key(0))
  mj_model = mujoco.MjModel.from_xml_string(mjx_scene.free_object_mjcf(OBJ))
  if method == "cem":
    refiner = mjx_refine.mjx_refiner(mj_model, num_samples=12, num_elites=4, iterations=2)
  else:
    refiner = mjx_refine.mjx_gauss_newton(mj_model, iterations=2)
  result = refiner.refine(
    mjx.put_model(mj_model), make_problem(OBJ, start, goal), analytic, jax.random.key(1)
  )
  assert float(result.plan.cost) <= float(result.initial.cost)
  assert np.all(np.diff(np.asarray(result.best_cost)) <= 0)
  # The reference: both plans executed by C MuJoCo on the scene MJX runs.
  scene = free_object.object_mjcf(OBJ, mjx_scene.TIMESTEP)

  def cost(p):
    final = mjx_refine.execute_plan_c(scene, p, analytic.poses[0])[-1]
    return np.linalg.norm(goal[:2] - final[:2]) + 0.1 * abs(float(wrap_angle(goal[2] - final[2])))

  before, after = cost(analytic), cost(result.plan)
  print(
    method,
    "C MuJoCo weighted error: analytic",
    before,
    "refined",
    after,
    "MJX",
    float(result.initial.cost),
    float(result.plan.cost),
  )
  assert after <= before


def test_held_line_search_keeps_values_and_finite_tangents_to_rest():
  # MJX 4.1's line search gave NaN tangents as a sliding box came to rest
  # (step 97 of this slide); the held step must change no value.
  xml = mjx_scene.free_object_mjcf(OBJ)
  mj_model = mujoco.MjModel.from_xml_string(xml)
  model = mjx.put_model(mj_model)
  d = mjx.make_data(mj_model)
  d = d.replace(qpos=d.qpos.at[:3].set(jnp.array([0.5, 0.1, float(mj_model.body_pos[1, 2])])))
  kick = jnp.zeros(mj_model.nv).at[0].set(0.5).at[1].set(0.1).at[5].set(2.0)

  plain = jax.jit(lambda d: mjx.step(model, d))

  def held_step(d, t):
    # The step and its tangent under the held line search (two compilations
    # in all: this and `plain`).
    def f(qpos, qvel):
      out = mjx.step(model, d.replace(qpos=qpos, qvel=qvel))
      return (out.qpos, out.qvel), out

    _, tangent, out = jax.jvp(f, (d.qpos, d.qvel), t, has_aux=True)
    return out, tangent

  held = jax.jit(mjx_gradient.traced_safely(held_step))
  for _ in range(50):
    d = plain(d)
  d_plain = d_held = d.replace(qvel=kick)
  t = (jnp.zeros(mj_model.nq), kick)
  rested_at = None
  for i in range(160):
    d_plain = plain(d_plain)
    d_held, t = held(d_held, t)
    assert np.array_equal(np.asarray(d_plain.qpos), np.asarray(d_held.qpos)), i
    assert np.array_equal(np.asarray(d_plain.qvel), np.asarray(d_held.qvel)), i
    assert all(np.all(np.isfinite(np.asarray(x))) for x in t), f"NaN tangent at step {i}"
    if rested_at is None and np.linalg.norm(np.asarray(d_held.qvel)[:2]) < 1e-4:
      rested_at = i
  assert rested_at is not None and rested_at < 150, rested_at
