"""MJX scene and rollouts (jaxpoke.sim.mjx_scene, mjx_rollout) against C MuJoCo and momentum.

Kept to two compilations (the free slide's and the strike's, about 2 minutes
together on the 2-core CPU); JAX's persistent compilation cache under
.pytest_cache makes reruns faster.
"""

import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from jaxpoke import TABLE_I
from jaxpoke.sim import free_object, mjx_rollout, mjx_scene

_CACHE = pathlib.Path(__file__).resolve().parents[1] / ".pytest_cache" / "jax_mjx"
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# MJX against C MuJoCo on the same XML and timestep (the tolerances).
TRANSLATION_TOLERANCE = 2e-3  # [m]
ROTATION_TOLERANCE = 0.01  # [rad]
# Horizontal momentum of the box right after the contact against the
# impulses integrated up to that step (tip + table), relative: Newton's law
# holds step by step, so only rounding remains.
MOMENTUM_TOLERANCE = 0.01

FREE_TWIST = (0.7, 0.25, 1.5)  # [m/s, m/s, rad/s] body frame
STRIKE_MASSES = (0.2, 0.8, 2.0)  # [kg]
# jaxpoke.robot.poking_ik((0.4165, 0, 0.082), +x, impulse 0.12 N s, 0.21 kg, e_r 0.11)[0],
# stored so that the test needs no pinocchio (the GPU image has none).
Q_IMPACT = np.array([-0.8401162, -1.58827218, 2.51874067, -2.84760148, -1.9401195,
                     2.44538456, -2.73319883])  # [rad]
DQ_IMPACT = np.array([-1.19981677, -1.70493747, -0.798010596, 1.43774017, -0.309763012,
                      -0.0709464196, 0.0])  # [rad/s]


def test_free_slide_matches_c_mujoco():
  obj = TABLE_I["box1"]
  xml = mjx_scene.free_object_mjcf(obj)
  model = mujoco.MjModel.from_xml_string(xml)
  slide = mjx_rollout.make_free_slide(model, slide_time=0.6)
  got = np.asarray(slide(mjx.put_model(model), jnp.asarray([FREE_TWIST])))[0]
  sim = free_object.FreeObjectSim(xml)
  want = free_object.twist_in_sim(sim, np.asarray(FREE_TWIST), max_time=2.0)
  print("mjx", got, "C", want)
  assert np.hypot(*(got - want)[:2]) <= TRANSLATION_TOLERANCE
  assert abs(got[2] - want[2]) <= ROTATION_TOLERANCE
  assert np.hypot(*want[:2]) > 0.05  # it slid


@pytest.fixture(scope="module")
def strikes():
  """One straight strike of Box 1's -x face, three environments of different masses."""
  scene = mjx_scene.load_scene()
  height = float(TABLE_I["box1"].size[2])
  objects = [TABLE_I["box1"].replace(mass=jnp.asarray(m)) for m in STRIKE_MASSES]
  params = mjx_scene.box_params(objects)
  model, in_axes = mjx_scene.batch_model(scene, params)
  dt = float(scene.mj_model.opt.timestep)
  ref = mjx_rollout.strike_reference(Q_IMPACT, DQ_IMPACT, 1.0, np.zeros(7), dt,
                                     before=0.06, after=0.6)
  n = len(objects)
  refs = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), ref)
  qpos = jnp.concatenate([jnp.broadcast_to(ref.q[0], (n, 7)),
                          mjx_scene.box_qpos(jnp.array([[0.55, 0.0, 0.0]] * n), height)], -1)
  qvel = jnp.zeros((n, 13)).at[:, :7].set(ref.dq[0])
  strike = mjx_rollout.make_strike(scene, ref.q.shape[0])
  return params, strike(model, in_axes, qpos, qvel, refs)


def test_strike_speeds_ordered_by_mass(strikes):
  params, result = strikes
  speed = np.hypot(*np.asarray(result.post_twist)[:, :2].T)
  travel = np.asarray(result.rest_pose)[:, 0] - 0.55
  print("speed", speed, "travel", travel, "contact steps", result.contact_steps)
  assert np.all(np.asarray(result.contact_steps) > 0)
  assert np.all(np.diff(speed) < 0) and np.all(np.diff(travel) < 0)
  assert np.all(travel > 0.005)


def test_strike_impulse_matches_momentum(strikes):
  """m v after the contact = tip impulse + table impulse (horizontal), both integrated in MJX.

  The tip's impulse alone is 15-22% above m v, in C MuJoCo on the same
  scene too: the table's friction during the 4-6 ms contact. The tip's own
  friction (mu_s 0.4, saturated along the face) presses the box into the
  table with ~0.4 of the strike's impulse, and mu_d 0.3 of that is lost;
  with mu_s near 0 the gap is 9% (weight share, the box's hop and rock).
  """
  params, result = strikes
  momentum = np.asarray(params.mass)[:, None] * np.asarray(result.post_twist)[:, :2]
  tip, table = np.asarray(result.impulse_to_post), np.asarray(result.table_impulse)
  print("m v", momentum, "\ntip", tip, "\ntable", table, "\ntip z", result.tip_impulse_z)
  error = np.linalg.norm(tip + table[:, :2] - momentum, axis=-1) / np.linalg.norm(momentum, axis=-1)
  assert np.all(error <= MOMENTUM_TOLERANCE), error
  assert np.all(tip[:, 0] > 0)  # pushed along +x
  # `impulse` also counts any later touch (the 2 kg box is touched again after
  # it separated, +0.7%): the balance needs the impulse up to post_twist.
  assert np.all(np.linalg.norm(tip, axis=-1) <= np.linalg.norm(result.impulse, axis=-1) * 1.001)


def test_strike_table_friction_within_its_cone(strikes):
  """The table's friction impulse is at most mu_d times its normal impulse (Coulomb)."""
  params, result = strikes
  table = np.asarray(result.table_impulse)
  friction = np.hypot(table[:, 0], table[:, 1])
  mu = np.asarray(params.mu_d)
  print("friction", friction, "normal", table[:, 2], "mu * normal", mu * table[:, 2])
  assert np.all(table[:, 2] > 0)
  assert np.all(friction <= mu * table[:, 2] * (1 + 1e-3))
