"""The robot's impulse space: the pytree's interpolation, and the table against the motion planner."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpoke.impulse_space import ImpulseSpace


def _space():
  rng = np.random.default_rng(0)
  return ImpulseSpace(np.array([0.1, -0.2]), 0.3, 0.05, rng.uniform(0.0, 1.0, size=(5, 8, 6)))


def _polar_point(space, i, j):
  r = space.radius0 + i * space.radius_step
  a = -np.pi + 2 * np.pi * j / space.shape[1]
  return np.asarray(space.center) + r * np.array([np.cos(a), np.sin(a)]), a


def test_exact_at_samples_and_periodic():
  space = _space()
  for i, j, k in [(0, 0, 0), (2, 3, 5), (4, 7, 1), (1, 4, 3)]:
    xy, a = _polar_point(space, i, j)
    psi = 2 * np.pi * k / space.shape[2]
    for turn in (0.0, 2 * np.pi, -4 * np.pi):  # the direction is an angle
      value = float(space.max_speed(jnp.asarray(xy), a + psi + turn))
      assert value == pytest.approx(space.values[i, j, k], abs=1e-5)


def test_trilinear_between_samples_and_zero_outside():
  space = _space()
  xy0, a = _polar_point(space, 1, 2)
  xy1, _ = _polar_point(space, 2, 2)
  mid = 0.5 * (xy0 + xy1)  # halfway in radius, same azimuth
  psi = 2 * np.pi * 3 / space.shape[2]
  expected = 0.5 * (space.values[1, 2, 3] + space.values[2, 2, 3])
  assert float(space.max_speed(jnp.asarray(mid), a + psi)) == pytest.approx(expected, abs=1e-5)
  half_psi = psi + np.pi / space.shape[2]  # halfway to the next direction sample
  expected = 0.5 * (space.values[1, 2, 3] + space.values[1, 2, 4])
  assert float(space.max_speed(jnp.asarray(xy0), a + half_psi)) == pytest.approx(expected, abs=1e-5)
  far = np.asarray(space.center) + np.array([2.0, 0.0])
  assert float(space.max_speed(jnp.asarray(far), 0.3)) == 0.0
  assert float(space.max_speed(jnp.asarray(space.center), 0.3)) == 0.0  # inside radius0


def test_jit_vmap_grad_finite_everywhere():
  space = _space()
  pts = jnp.array([[0.1, -0.2], [0.5, 0.1], [0.3, -0.2], [3.0, 3.0]])
  angles = jnp.array([0.0, 1.0, -2.0, 0.5])
  values = jax.jit(jax.vmap(space.max_speed))(pts, angles)
  assert values.shape == (4,) and bool(jnp.all(values >= 0))
  grads = jax.vmap(jax.grad(space.max_speed, argnums=(0, 1)))(pts, angles)
  assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
  # A pytree: the values are a leaf.
  scaled = jax.jit(lambda s: s.max_speed(pts[1], angles[1]))(
    dataclasses.replace(space, values=2 * space.values)
  )
  assert float(scaled) == pytest.approx(2 * float(values[1]), rel=1e-5)


def test_without_zeroes_only_the_samples_around_a_poke():
  space = _space()
  xy0, a = _polar_point(space, 2, 3)
  xy1, _ = _polar_point(space, 3, 3)
  xy = 0.6 * xy0 + 0.4 * xy1  # between radii 2 and 3, at azimuth 3
  direction = a + 2 * np.pi * 4.5 / space.shape[2]  # between psi samples 4 and 5
  cut = space.without(xy, direction)
  assert float(cut.max_speed(jnp.asarray(xy), direction)) == pytest.approx(0.0, abs=1e-7)
  changed = np.argwhere(np.asarray(cut.values) != np.asarray(space.values))
  # The trilinear cell's corners: radii 2-3, azimuths 3-4, psi 4-5.
  assert {tuple(c) for c in changed} <= {(i, j, k) for i in (2, 3) for j in (3, 4) for k in (4, 5)}
  assert len(changed) >= 4 and cut.shape == space.shape
  # Elsewhere nothing changed, and the original is untouched.
  far, _ = _polar_point(space, 0, 0)
  assert float(cut.max_speed(jnp.asarray(far), 0.3)) == float(space.max_speed(jnp.asarray(far), 0.3))
  assert cut.values is not space.values and np.all(np.asarray(space.values) == _space().values)
  with pytest.raises(ValueError, match="finite"):
    space.without([np.nan, 0.0], 0.0)


def test_bad_values_are_refused():
  with pytest.raises(ValueError, match="finite"):
    ImpulseSpace(np.zeros(2), 0.2, 0.02, np.full((3, 4, 4), np.nan))
  with pytest.raises(ValueError, match="R, A, P"):
    ImpulseSpace(np.zeros(2), 0.2, 0.02, np.zeros((3, 4)))
  with pytest.raises(ValueError, match=">= 0"):
    ImpulseSpace(np.zeros(2), 0.2, 0.02, -np.ones((3, 4, 4)))
  with pytest.raises(ValueError, match="radius_step"):
    ImpulseSpace(np.zeros(2), 0.2, 0.0, np.zeros((3, 4, 4)))
  with pytest.raises(ValueError, match="radius0"):
    ImpulseSpace(np.zeros(2), float("nan"), 0.02, np.zeros((3, 4, 4)))
  with pytest.raises(ValueError, match="restitution"):
    ImpulseSpace(np.zeros(2), 0.2, 0.02, np.zeros((3, 4, 4)), restitution=1.5)
  with pytest.raises(ValueError, match="directional_mass"):
    ImpulseSpace(np.zeros(2), 0.2, 0.02, np.zeros((3, 4, 4)), directional_mass=-1.0)


def test_episode_refuses_a_bad_margin():
  from jaxpoke import TABLE_I
  from jaxpoke.sim.config import EpisodeConfig, PlannerConfig
  from jaxpoke.sim.replanner import planner_options

  for margin in (0.0, 1.5, float("nan")):
    with pytest.raises(ValueError, match="impulse_space_margin"):
      planner_options(TABLE_I["box1"],
                      EpisodeConfig(planner=PlannerConfig(impulse_space_margin=margin)))


@pytest.fixture(scope="module")
def box1_space():
  from jaxpoke import TABLE_I
  from jaxpoke.robot.workspace_map import impulse_space
  from jaxpoke.sim.poke_motion import default_poke_height

  obj = TABLE_I["box1"]
  height = default_poke_height(obj)
  return obj, height, impulse_space(0.11, 3.5, z=height)


# Measured on 200 random pokes of Box 1 (r 0.33-0.65 m, |azimuth| < 0.45 rad):
# at 0.8 x the table's speed 121 of 129 were feasible for plan_poke_motion
# (the rest: retract or avoid waypoints, which depend on where the tool is,
# and Ruckig); where the table says 0, 55 of 71 were infeasible even at 0.2 m/s.
FEASIBLE_FRACTION = 0.8
INFEASIBLE_FRACTION = 0.6


def test_table_predicts_the_motion_planner(box1_space):
  from jaxpoke.control import tracking_planning_limits
  from jaxpoke.impact import delivered_impulse
  from jaxpoke.robot import JointState, plan_poke_motion, tool_pose
  from jaxpoke.robot.model import Q_HOME

  obj, height, space = box1_space
  rng = np.random.default_rng(5)
  n = 40
  r, a = rng.uniform(0.33, 0.65, n), rng.uniform(-0.45, 0.45, n)
  phi = rng.uniform(-np.pi, np.pi, n)
  xy = np.stack([r * np.cos(a), r * np.sin(a)], 1)
  table = np.asarray(space.max_speed(jnp.asarray(xy), jnp.asarray(phi)))
  limits = tracking_planning_limits()
  start = tool_pose(Q_HOME).position[:2]
  mass = float(obj.mass)

  def feasible(i, speed):
    # plan_poke_motion takes the impulse; eq. (15) at a large lambda keeps V <= speed.
    impulse = float(delivered_impulse(speed, mass, 1e3, 0.11))
    try:
      plan_poke_motion(
        JointState(Q_HOME, np.zeros(7)),
        start,
        np.array([*xy[i], height]),
        np.array([np.cos(phi[i]), np.sin(phi[i]), 0.0]),
        impulse,
        mass,
        0.11,
        0.14,
        limits=limits,
        transit_height=float(obj.size[2]) + 0.05,
      )
      return True
    except ValueError:
      return False

  yes = [feasible(i, 0.8 * table[i]) for i in np.flatnonzero(table > 0.1)]
  no = [not feasible(i, 0.2) for i in np.flatnonzero(table == 0)]
  assert len(yes) >= 10 and len(no) >= 5
  assert np.mean(yes) >= FEASIBLE_FRACTION, (np.mean(yes), len(yes))
  assert np.mean(no) >= INFEASIBLE_FRACTION, (np.mean(no), len(no))


def test_table_is_the_best_ik_speed(box1_space):
  """Without erosion, every sample is the best solution's speed times a launch fraction."""
  from jaxpoke.robot.workspace_map import impulse_space, radial_solutions

  _, height, _ = box1_space
  sol = radial_solutions(height, num_directions=12, radial_step=0.05, num_seeds=3)
  space = impulse_space(0.3, 2.0, solutions=sol, erode=None)
  assert space.shape == (len(sol.radii), 36, 12)
  assert (space.restitution, space.directional_mass) == (0.3, 2.0)
  best = np.where(sol.valid, sol.max_speed, 0.0).max(-1)  # (R, P), before joint 1's range
  values = np.asarray(space.values)
  assert np.all(values <= best[:, None, :] + 1e-12)
  # Near azimuth 0 joint 1 is in range for every solution: the fraction alone scales it.
  front = values[:, 18, :]  # azimuth 0
  fraction = front[best > 0] / best[best > 0]
  assert np.all(np.isin(np.round(fraction, 6), np.round(np.append(np.linspace(0.1, 1, 10), 0), 6)))
  assert np.mean(fraction == 1.0) > 0.3
  along = np.asarray(impulse_space(0.3, 2.0, solutions=sol).values)
  everywhere = np.asarray(impulse_space(0.3, 2.0, solutions=sol, erode="all").values)
  np.testing.assert_array_equal(
    along, np.minimum(values, np.minimum(np.roll(values, 1, 2), np.roll(values, -1, 2)))
  )
  assert np.all(everywhere <= along + 1e-12) and everywhere.sum() < along.sum()
  with pytest.raises(ValueError, match="erode"):
    impulse_space(0.3, 2.0, solutions=sol, erode=True)


def test_exclusion_looks_the_poke_up_where_the_planner_does():
  """An infeasible poke leaves the space at the planner's own lookup: the tool
  direction of the space's impact model (e_r, lambda), not the arm's motion's."""
  from jaxpoke import TABLE_I
  from jaxpoke.planning import plan
  from jaxpoke.planning.problem import Pokes, make_problem, poke_masks, simulate, tool_velocity
  from jaxpoke.sim.poke_motion import poke_geometry, space_without_poke

  obj = TABLE_I["box1"]
  space = ImpulseSpace(np.zeros(2), 0.3, 0.05, np.ones((8, 36, 36)), restitution=0.3,
                       directional_mass=1.5)
  start, goal = np.array([0.5, -0.05, 0.3]), np.array([0.62, 0.05, -0.2])
  p = jax.tree.map(np.asarray, plan(obj, start, goal, max_pokes=2, impulse_space=space))
  problem = make_problem(obj, start, goal, 2, impulse_space=space)
  mask = poke_masks(2)[int(p.k) - 1]
  sim = simulate(problem, Pokes(jnp.asarray(p.u), jnp.asarray(p.magnitude), jnp.asarray(p.alpha)),
                 mask)
  velocity = np.asarray(tool_velocity(problem, sim))
  for j in range(int(p.k)):
    xy, _, direction, _ = poke_geometry(obj, p, j, np.asarray(p.poses[j], float), 0.3, "rigid",
                                        directional_mass=1.5)
    np.testing.assert_allclose(xy, p.world_points[j], atol=1e-6)
    np.testing.assert_allclose(direction, velocity[j] / np.linalg.norm(velocity[j]), atol=1e-5)
    # The motion's own direction (lambda = inf, the episode's e_r) differs.
    _, _, motion, _ = poke_geometry(obj, p, j, np.asarray(p.poses[j], float), 0.11, "rigid")
    assert np.linalg.norm(motion - direction) > 1e-4
    # The episode's exclusion zeroes the space exactly where the planner looks.
    pruned = space_without_poke(obj, space, p, j, np.asarray(p.poses[j], float))
    angle = math.atan2(velocity[j][1], velocity[j][0])
    assert float(space.max_speed(jnp.asarray(p.world_points[j]), angle)) == 1.0
    assert float(pruned.max_speed(jnp.asarray(p.world_points[j]), angle)) == 0.0
