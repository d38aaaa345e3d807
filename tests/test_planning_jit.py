"""`plan` inside the caller's jit and vmap: the same plans as called eagerly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpoke

# Inside the caller's jit, XLA fuses the planner into the caller's program,
# so it rounds differently in float32, and CEM's search may take another path
# to a plan of the same quality: the same count of pokes, reach and cost (to
# the planner's own tolerance), and poses that are its pokes' rollout.
_COST_TOLERANCE = 1e-3  # [cost] a plan's cost at the tolerance's edge is ~5e-3

_OBJ = jaxpoke.TABLE_I["box1"]
_START, _GOAL = jnp.array([0.45, -0.1, 0.0]), jnp.array([0.6, 0.1, 0.8])


def _same_quality(a, b, start):
  assert int(a.k) == int(b.k)
  assert bool(a.reachable) == bool(b.reachable)
  assert abs(float(a.cost) - float(b.cost)) <= _COST_TOLERANCE, (float(a.cost), float(b.cost))
  # a's poses are what its pokes do in the model.
  pose = jnp.asarray(start)
  for j in range(int(a.k)):
    pose = jaxpoke.poke(_OBJ, pose, a.points[j], a.impulses[j], "fast")
    np.testing.assert_allclose(np.asarray(pose), np.asarray(a.poses[j + 1]), atol=1e-4)


def test_plan_under_the_callers_jit_is_the_eager_plan():
  key = jax.random.key(3)
  eager = jaxpoke.plan(_OBJ, _START, _GOAL, key=key)
  jitted = jax.jit(lambda s, g, k: jaxpoke.plan(_OBJ, s, g, key=k))(_START, _GOAL, key)
  _same_quality(jitted, eager, _START)


def test_plan_under_the_callers_vmap_is_each_rows_plan():
  starts = jnp.stack([_START, _START + jnp.array([0.03, 0.01, 0.2]), _START])
  goals = jnp.stack([_GOAL, _GOAL, _GOAL - jnp.array([0.05, 0.0, 0.3])])
  keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(3))
  batched = jax.vmap(lambda s, g, k: jaxpoke.plan(_OBJ, s, g, key=k))(starts, goals, keys)
  for i in range(3):
    _same_quality(jax.tree.map(lambda a, i=i: a[i], batched),
                  jaxpoke.plan(_OBJ, starts[i], goals[i], key=keys[i]), starts[i])


def test_a_traced_pose_of_the_wrong_shape_is_refused():
  with pytest.raises(ValueError, match=r"start must be a pose \(x, y, theta\) of shape \(3,\)"):
    jax.jit(lambda s: jaxpoke.plan(_OBJ, s, _GOAL))(jnp.zeros(2))
  with pytest.raises(ValueError, match="goal must be finite"):
    jaxpoke.plan(_OBJ, _START, jnp.array([0.6, jnp.nan, 0.0]))
