"""The friction models against C MuJoCo (`jaxpoke.sim.free_object`).

Ground truth: elliptic cone, the box's 4 corner contacts, timestep GT_TIMESTEP.
Choice of timestep (120 twists of box1-4, 2 worker processes on the 2-core CI
CPU; reference 5e-5 s): 1e-4 s takes 7 s and differs from the reference by
0.3 / 1.8 mm and 0.003 / 0.024 rad (median / p95); 2e-4 s takes 2.5 s and
differs by 0.4 / 2.1 mm and 0.004 / 0.030 rad; 5e-4 s takes 1.5 s and
differs by 0.5 / 2.2 mm and 0.004 / 0.033 rad. Every option fits the time budget, so
we use the physics notes' 1e-4 s. MuJoCo's own noise (the box rocks on 2-3 of
its corners while it slides, see `free_object.SOLREF`) is a third of the
translation and 60% of the rotation p95 tolerance below.

Measured here (seed 0, 1e-4 s), with the coupled model's load transfer (the
default, load_transfer = 1): coupled 1.13 / 3.41 mm, 0.0073 / 0.029 rad;
energy 7.3 / 28 mm, 0.19 / 0.65 rad. Without load transfer the coupled
translation p95 was 5.1 mm, over the issue's 5 mm.
"""

import numpy as np
import pytest

from jaxpoke import TABLE_I, GRAVITY, impulse_to_twist, rollout, slide
from jaxpoke.friction import gyration_radius
from jaxpoke.sim import free_object

# The issue's acceptance thresholds for the coupled model (and the fast one).
TRANSLATION_MEDIAN = 1.5e-3  # [m]
TRANSLATION_P95 = 5e-3  # [m]
ROTATION_MEDIAN = 0.01  # [rad]
ROTATION_P95 = 0.04  # [rad]
# The short force of `simulate_pokes` delivers impulse_to_twist's twist within
# this fraction of |(v, k omega)| (friction during the 2 ms costs ~1%).
IMPULSE_TOLERANCE = 0.02
# A pure slide travels v^2 / (2 g mu) within this fraction.
PURE_SLIDE_TOLERANCE = 0.005
# A 2-poke sequence in MuJoCo against `rollout` (coupled): the coupled model's
# error plus the poke's 2 ms of acceleration (~1.5 v * duration, 3 mm at 1 m/s).
POKE_TRANSLATION = 6e-3  # [m]
POKE_ROTATION = 0.03  # [rad]
# Contacts stiff enough that the object does not sink visibly.
MAX_SINK = 5e-5  # [m]

GT_TIMESTEP = 1e-4  # [s]
SEED = 0
N_TWISTS = 120
BOXES = ("box1", "box2", "box3", "box4")


def errors(predicted, truth):
  """Translation [m] and rotation [rad] error of each rest pose."""
  diff = np.asarray(predicted) - np.asarray(truth)
  return np.hypot(diff[:, 0], diff[:, 1]), np.abs(diff[:, 2])


def summary(predicted, truth):
  translation, rotation = errors(predicted, truth)
  return dict(translation_median=np.median(translation),
              translation_p95=np.percentile(translation, 95),
              rotation_median=np.median(rotation), rotation_p95=np.percentile(rotation, 95))


@pytest.fixture(scope="module")
def ground_truth():
  """N_TWISTS twists spread over box1..box4 and their MuJoCo rest poses."""
  twists = free_object.random_twists(np.random.default_rng(SEED), N_TWISTS)
  names = np.array([BOXES[i % len(BOXES)] for i in range(N_TWISTS)])
  truth = np.zeros_like(twists)
  with free_object.worker_pool(2) as pool:
    for name in BOXES:
      rows = names == name
      truth[rows] = free_object.simulate_twists(TABLE_I[name], twists[rows],
                                                timestep=GT_TIMESTEP, pool=pool)
  return names, twists, truth


def predict(names, twists, model):
  out = np.zeros_like(twists)
  for name in BOXES:
    rows = names == name
    out[rows] = np.asarray(slide(TABLE_I[name], twists[rows], model))
  return out


def assert_within_issue_tolerances(stats):
  print({k: round(float(v), 5) for k, v in stats.items()})
  assert stats["translation_median"] <= TRANSLATION_MEDIAN, stats
  assert stats["translation_p95"] <= TRANSLATION_P95, stats
  assert stats["rotation_median"] <= ROTATION_MEDIAN, stats
  assert stats["rotation_p95"] <= ROTATION_P95, stats


def test_coupled_matches_mujoco(ground_truth):
  names, twists, truth = ground_truth
  assert_within_issue_tolerances(summary(predict(names, twists, "coupled"), truth))


def test_fast_matches_mujoco(ground_truth):
  names, twists, truth = ground_truth
  assert_within_issue_tolerances(summary(predict(names, twists, "fast"), truth))


def test_energy_model_is_worse(ground_truth):
  names, twists, truth = ground_truth
  energy = summary(predict(names, twists, "energy"), truth)
  coupled = summary(predict(names, twists, "coupled"), truth)
  print("energy", {k: round(float(v), 5) for k, v in energy.items()})
  for key in energy:
    assert energy[key] > coupled[key], (key, energy, coupled)


@pytest.mark.parametrize("direction", [0.0, np.pi / 4, 2.0])
def test_pure_slide_travels_energy_distance(direction):
  obj = TABLE_I["box1"]
  speed = 1.0
  twist = (speed * np.cos(direction), speed * np.sin(direction), 0.0)
  rest = free_object.simulate_twist(obj, twist, timestep=GT_TIMESTEP)
  expected = speed**2 / (2 * GRAVITY * float(obj.mu_d))
  assert abs(np.hypot(rest[0], rest[1]) / expected - 1) < PURE_SLIDE_TOLERANCE, rest
  # Along the initial velocity; the elliptic cone does not bend the path.
  assert abs(np.arctan2(rest[1], rest[0]) - np.arctan2(twist[1], twist[0])) < 0.02


@pytest.mark.parametrize("name", list(TABLE_I))
def test_scene_rests_on_its_contacts(name):
  import mujoco
  obj = TABLE_I[name]
  sim = free_object.FreeObjectSim(free_object.object_mjcf(obj, GT_TIMESTEP))
  sim.place((0.0, 0.0, 0.0))
  mujoco.mj_forward(sim.model, sim.data)
  assert 0 <= float(obj.com_height) - sim.data.qpos[2] < MAX_SINK
  expected_contacts = {"box": 4, "cylinder": 3, "prism": 3}[obj.shape]
  assert sim.data.ncon == expected_contacts
  np.testing.assert_allclose(sim.model.body_mass[sim.body], float(obj.mass), rtol=1e-6)
  np.testing.assert_allclose(sim.model.body_inertia[sim.body][2], float(obj.inertia), rtol=1e-6)
  np.testing.assert_allclose(sim.model.body_ipos[sim.body], 0.0, atol=1e-12)


@pytest.mark.parametrize("name", ["box1", "box4"])
def test_two_poke_sequence_matches_rollout(name):
  obj = TABLE_I[name]
  mass = float(obj.mass)
  length, width = float(obj.size[0]), float(obj.size[1])
  points = np.array([[-0.45 * length, 0.03], [0.02, -width / 2]])
  impulses = np.array([[0.9 * mass, 0.0], [0.1 * mass, 0.7 * mass]])
  poses, twists = free_object.simulate_pokes(obj, (0.1, 0.2, 0.3), points, impulses,
                                             timestep=GT_TIMESTEP, return_twists=True)
  # The short force gives the momentum of the ideal impulse.
  k = float(gyration_radius(obj))
  scale = np.array([1.0, 1.0, k])
  predicted_twists = np.asarray(impulse_to_twist(obj, points, impulses))
  relative = (np.linalg.norm((twists - predicted_twists) * scale, axis=-1)
              / np.linalg.norm(predicted_twists * scale, axis=-1))
  assert np.all(relative < IMPULSE_TOLERANCE), relative
  predicted = np.asarray(rollout(obj, poses[0], points, impulses, "coupled"))
  translation, rotation = errors(predicted, poses)
  assert np.all(translation < POKE_TRANSLATION), translation
  assert np.all(rotation < POKE_ROTATION), rotation
  # The pokes really moved the object, by much more than the tolerance.
  assert np.all(np.hypot(*np.diff(poses[:, :2], axis=0).T) > 0.05)


def test_skipped_poke_leaves_object_in_place():
  obj = TABLE_I["box2"]
  poses = free_object.simulate_pokes(obj, (0.0, 0.0, 0.0), [[0.0, 0.0]], [[0.0, 0.0]])
  np.testing.assert_allclose(poses[1], poses[0], atol=1e-9)
