"""World and belief apart: MuJoCo runs the world, the controller sees only its belief."""

import math

import jax
import mujoco
import numpy as np
import pytest

from jaxpoke import TABLE_I, planning
from jaxpoke.sim import EpisodeConfig, EstimateConfig, run_episode
from jaxpoke.sim import episode, replanner, twin_calibration
from jaxpoke.sim.episode_sim import EpisodeSim
from jaxpoke.sim.twin_calibration import to_belief_frame
from jaxpoke.sim.world import (NO_MISMATCH, SUPPORT_LAYOUTS, Mismatch, World, check_belief,
                               describe, draw_world, on_support, scaled_object, with_com_offset,
                               with_support_spread)

_START, _GOAL = (0.5, -0.05, 0.0), (0.62, -0.02, 0.0)


class _Stop(Exception):
  """Raised from the progress callback once the first poke is about to be executed."""


def _spy_calibrations(monkeypatch) -> list:
  """The Calibration of every poke the episode settles its belief from."""
  settled = []
  plain = twin_calibration.OnlineCalibration.settle

  def settle(self, *args, **kwargs):
    out = plain(self, *args, **kwargs)
    if out is not None:
      settled.append(out[1])
    return out

  monkeypatch.setattr(twin_calibration.OnlineCalibration, "settle", settle)
  return settled


def _spy_plans(monkeypatch) -> list:
  """(obj, start, goal) of every planning call the episode makes."""
  calls = []
  plain = replanner.plan_pokes

  def plan_spy(obj, start, goal, *args, **kwargs):
    calls.append((obj, np.asarray(start, float), np.asarray(goal, float)))
    return plain(obj, start, goal, *args, **kwargs)

  monkeypatch.setattr(replanner, "plan_pokes", plan_spy)
  return calls


def _stop_before_second_poke(calls: list):
  """A progress callback that stops the episode as its second poke is about
  to execute, and the list of how many plans were made before each execution."""
  executions = []

  def progress(stage, fraction, message):
    if stage == "execute":
      executions.append(len(calls))
      if len(executions) == 2:
        raise _Stop

  return progress, executions


def _leaves_equal(a, b) -> bool:
  return all(np.array_equal(np.asarray(x), np.asarray(y))
             for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_the_controller_plans_aims_and_rehearses_with_its_belief_alone(monkeypatch):
  belief = TABLE_I["box1"]
  # A world nothing like the belief: friction, mass and the tool contact's stiffness.
  world = World(scaled_object(belief, mu_d=2.5, mass=1.8), tool_solref=(0.01, 0.5))
  seen = {"plan": [], "motion": [], "rehearse": [], "twin": []}

  def spy(module, name, key, arg):
    plain = getattr(module, name)

    def wrapped(*args, **kwargs):
      seen[key].append(args[arg])
      return plain(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)

  spy(replanner, "plan_pokes", "plan", 0)
  spy(episode, "poke_motion", "motion", 1)
  spy(episode, "rehearse_and_correct", "rehearse", 1)
  plain_twin = episode.twin_of

  def twin_of(sim, scene=None):
    twin = plain_twin(sim, scene)
    seen["twin"].append((sim, twin))
    return twin

  monkeypatch.setattr(episode, "twin_of", twin_of)

  def progress(stage, fraction, message):
    if stage == "execute":
      raise _Stop

  with pytest.raises(_Stop):
    run_episode(world, _START, _GOAL, EpisodeConfig(poke_budget=1), belief=belief,
                progress=progress)
  for key in ("plan", "motion", "rehearse"):
    assert seen[key], key
    assert all(_leaves_equal(obj, belief) for obj in seen[key]), key
  (sim, twin), = seen["twin"]
  # MuJoCo runs the world; the twin is the controller's scene: its belief,
  # with the tool contact it believes (MuJoCo's default 0.02 s, critically damped).
  assert sim.model.body_mass[sim.object_body] == pytest.approx(float(world.obj.mass), rel=1e-6)
  assert sim.model.geom_friction[sim.object_geom, 0] == pytest.approx(float(world.obj.mu_d))
  assert twin.model.body_mass[twin.object_body] == pytest.approx(float(belief.mass), rel=1e-6)
  assert twin.model.geom_friction[twin.object_geom, 0] == pytest.approx(float(belief.mu_d))
  assert twin.world.tool_solref == (0.02, 1.0) and sim.world.tool_solref == (0.01, 0.5)


def test_a_belief_must_be_an_object_of_the_worlds_shape_class():
  world = World(TABLE_I["box1"])
  with pytest.raises(ValueError, match="belief is a cylinder but the world's object is a box"):
    check_belief(world, TABLE_I["cylinder"])
  with pytest.raises(ValueError, match="belief must be a PlanarObject"):
    check_belief(world, "box1")
  with pytest.raises(ValueError, match="non-finite or non-positive"):
    check_belief(world, TABLE_I["box2"].replace(mu_d=np.float32(np.nan)))
  with pytest.raises(ValueError, match="belief is a cylinder"):
    run_episode(world, _START, _GOAL, belief=TABLE_I["cylinder"])
  with pytest.raises(ValueError, match="config must be an EpisodeConfig"):
    run_episode(world, _START, _GOAL, {"poke_budget": 1})
  with pytest.raises(ValueError, match="world must be a World or a PlanarObject"):
    run_episode("box1", _START, _GOAL)


@pytest.mark.parametrize("fields, match", [
  (dict(mu_d=(math.nan, 1.3)), "Mismatch.mu_d must be two finite scales"),
  (dict(mu_d=(-0.5, 1.3)), "Mismatch.mu_d must be two finite scales"),
  (dict(mass=(1.2, 0.8)), "Mismatch.mass must be two finite scales 0 < low <= high"),
  (dict(mass=(1.0,)), "Mismatch.mass must be"),
  (dict(mu_d="wide"), "Mismatch.mu_d must be"),
  (dict(tool_time_constant=(0.5, math.inf)), "Mismatch.tool_time_constant must be two finite"),
  (dict(com_offset=-0.01), "Mismatch.com_offset must be a radius 0 <= r <= 0.05 m"),
  (dict(com_offset=math.nan), "Mismatch.com_offset must be a radius"),
  (dict(com_offset=(0.0, 0.01)), "Mismatch.com_offset must be a radius"),
  (dict(support=()), "Mismatch.support must be a non-empty list of"),
  (dict(support=("corners", "tripod")), "Mismatch.support must be a non-empty list of"),
])
def test_a_mismatch_range_that_is_not_a_range_is_refused(fields, match):
  with pytest.raises(ValueError, match=match):
    Mismatch(**fields)


def test_a_world_the_scene_cannot_build_is_refused():
  for bad in ((0.0, 1.0), (0.02, -1.0), (math.nan, 1.0), (0.02,)):
    with pytest.raises(ValueError, match="World.tool_solref must be None or"):
      World(TABLE_I["box1"], tool_solref=bad)
  with pytest.raises(ValueError, match="World.obj must be a PlanarObject"):
    World("box1")
  with pytest.raises(ValueError, match="the mass scale must be a finite number > 0"):
    scaled_object(TABLE_I["box1"], mass=0.0)
  for spread in (math.nan, -0.5, 0.0):
    with pytest.raises(ValueError, match="the support spread must be a finite number > 0"):
      with_support_spread(TABLE_I["box1"], spread)


def test_worlds_are_drawn_reproducibly_within_their_ranges():
  belief = TABLE_I["box3"]
  mismatch = Mismatch(mu_d=(0.7, 1.3), mass=(0.85, 1.15))
  draws = [draw_world(belief, mismatch, np.random.default_rng([0, e])) for e in range(50)]
  again = draw_world(belief, mismatch, np.random.default_rng([0, 7]))
  assert _leaves_equal(again.obj, draws[7].obj)
  mu = np.array([float(w.obj.mu_d) for w in draws]) / float(belief.mu_d)
  mass = np.array([float(w.obj.mass) for w in draws]) / float(belief.mass)
  inertia = np.array([float(w.obj.inertia) for w in draws]) / float(belief.inertia)
  assert np.all((0.7 <= mu) & (mu <= 1.3)) and np.all((0.85 <= mass) & (mass <= 1.15))
  np.testing.assert_allclose(inertia, mass, rtol=1e-6)  # the same shape, denser or lighter
  assert mu.min() < 0.8 and mu.max() > 1.2  # the range is used, not a point of it
  assert _leaves_equal(draw_world(belief, NO_MISMATCH, np.random.default_rng(0)).obj, belief)
  assert draw_world(belief, NO_MISMATCH, np.random.default_rng(0)).tool_solref is None


def test_the_tool_contact_is_drawn_after_mu_d_and_mass():
  belief = TABLE_I["box1"]
  fixed_tool = Mismatch(tool_time_constant=(1.0, 1.0), com_offset=0.0, support=("corners",))
  worlds = [draw_world(belief, m, np.random.default_rng([3, e])) for e in range(40)
            for m in (Mismatch(com_offset=0.0, support=("corners",)), fixed_tool)]
  # The tool's draw comes last: mu_d and mass are those of a fixed tool.
  for with_tool, without in zip(worlds[::2], worlds[1::2]):
    assert _leaves_equal(with_tool.obj, without.obj) and without.tool_solref is None
  times = np.array([w.tool_solref[0] for w in worlds[::2]])
  assert np.all((0.01 <= times) & (times <= 0.03)) and times.min() < 0.013 and times.max() > 0.027
  assert all(w.tool_solref[1] == 1.0 for w in worlds[::2])
  assert "tool contact time constant" in describe(worlds[0], belief)


@pytest.mark.parametrize("name", ["box2", "cylinder", "prism"])
def test_a_world_with_its_com_elsewhere_keeps_shape_mass_and_balance(name):
  belief = TABLE_I[name]
  offset = np.array([0.006, -0.004])
  world = with_com_offset(belief, offset)
  np.testing.assert_allclose(world.geometric_centre, -offset, atol=1e-7)
  # The same outline, seen from the new CoM.
  np.testing.assert_allclose(world.contour, np.asarray(belief.contour) - offset, atol=1e-7)
  for field in ("mass", "inertia", "mu_d", "mu_s", "com_height", "size"):
    np.testing.assert_array_equal(getattr(world, field), getattr(belief, field))
  # The support carries the weight with no moment about the new CoM.
  moment = np.asarray(world.support_weights) @ np.asarray(world.support_points)
  np.testing.assert_allclose(moment, 0.0, atol=1e-7)
  assert abs(float(np.sum(world.support_weights)) - 1.0) < 1e-6
  assert not np.allclose(world.support_weights, belief.support_weights) or name == "cylinder"


def test_the_com_offset_is_drawn_last_within_its_disc():
  belief = TABLE_I["box1"]
  worlds = [draw_world(belief, m, np.random.default_rng([5, e])) for e in range(200)
            for m in (Mismatch(com_offset=0.01), Mismatch(com_offset=0.0))]
  shifts = np.array([np.asarray(w.obj.com_offset) for w in worlds[::2]])
  radius = np.hypot(*shifts.T)
  assert np.all(radius <= 0.01 + 1e-9) and radius.max() > 0.009
  # Uniform over the disc: half of the draws within r / sqrt(2).
  assert 0.4 < np.mean(radius < 0.01 / math.sqrt(2)) < 0.6
  for shifted, plain in zip(worlds[::2], worlds[1::2]):
    assert float(shifted.obj.mu_d) == float(plain.obj.mu_d)
    assert shifted.tool_solref == plain.tool_solref
  assert "mm from the belief's" in describe(worlds[0], belief)


@pytest.mark.parametrize("layout", ["six_feet", "grid25"])
def test_mujoco_carries_a_box_on_feet_with_the_models_load_shares(layout):
  """At rest, C MuJoCo's normal force on each foot is the share balanced_weights gives."""
  obj = on_support(with_com_offset(TABLE_I["box3"], (0.01, -0.006)), layout)
  assert len(obj.support_points) == len(SUPPORT_LAYOUTS[layout])
  sim = EpisodeSim(World(obj), np.array([0.55, 0.0, 0.3]), EpisodeConfig(),
                   np.random.default_rng(0))
  m, d = sim.model, sim.data
  for _ in range(800):
    mujoco.mj_step(m, d)
  force, wrench = {}, np.zeros(6)
  for i in range(d.ncon):
    con = d.contact[i]
    if sim.table_geom in (con.geom1, con.geom2):
      mujoco.mj_contactForce(m, d, i, wrench)
      force[m.geom(con.geom1 + con.geom2 - sim.table_geom).name] = wrench[0]
  feet = np.array([force.pop(f"object_foot{i}") for i in range(len(obj.support_points))])
  assert "object" not in force  # the table touches the feet alone
  weight = float(obj.mass) * 9.81
  np.testing.assert_allclose(feet / weight, obj.support_weights, atol=2e-4)
  np.testing.assert_allclose(sim._table_force(), [0.0, 0.0, weight], atol=1e-6 * weight)


def test_support_layouts_are_drawn_for_boxes_only():
  draws = [draw_world(TABLE_I[name], Mismatch(), np.random.default_rng([2, e]))
           for e in range(30) for name in ("box1", "cylinder")]
  counts = [len(w.obj.support_points) for w in draws[::2]]
  assert set(counts) == {4, 6, 25}
  assert all(len(w.obj.support_points) == len(TABLE_I["cylinder"].support_points)
             for w in draws[1::2])
  with pytest.raises(ValueError, match="support layouts are for boxes"):
    on_support(TABLE_I["prism"], "six_feet")
  check_belief(draws[0], TABLE_I["box1"])  # another support is no other shape class


def test_the_camera_sees_the_shape_where_the_world_has_its_com_elsewhere():
  """MuJoCo's own geom position is the point the camera reports."""
  belief = TABLE_I["box1"]
  world = World(with_com_offset(belief, (0.008, 0.005)))
  start = np.array([0.5, -0.05, 0.7])
  config = EpisodeConfig()
  sim = EpisodeSim(world, start, config, np.random.default_rng(0), known=belief)
  np.testing.assert_allclose(sim.object_pose(), start, atol=1e-9)
  centre = sim.data.geom_xpos[sim.object_geom][:2]
  np.testing.assert_allclose(centre, start[:2], atol=1e-9)
  com = sim.data.xpos[sim.object_body][:2]
  assert abs(np.hypot(*(com - start[:2])) - math.hypot(0.008, 0.005)) < 1e-9
  # With perfect knowledge the seen point is the world's CoM.
  known = EpisodeSim(world, start, config, np.random.default_rng(0))
  np.testing.assert_allclose(known.data.xpos[known.object_body][:2], start[:2], atol=1e-9)


def test_online_identification_moves_the_belief_toward_the_world(monkeypatch):
  belief = TABLE_I["box1"]
  world = World(scaled_object(belief, mu_d=1.3))
  calls = _spy_plans(monkeypatch)
  progress, executions = _stop_before_second_poke(calls)
  config = EpisodeConfig(poke_budget=2,
                         estimates=EstimateConfig(identify=True, update_belief=True))
  settled = _spy_calibrations(monkeypatch)
  with pytest.raises(_Stop):
    run_episode(world, (0.45, -0.1, 0.0), (0.65, 0.05, 0.6), config, belief=belief,
                progress=progress)
  (first,) = settled
  planned_with = [float(obj.mu_d) for obj, _, _ in calls]
  true, prior = float(world.obj.mu_d), float(belief.mu_d)
  # One poke takes most of the prior's error away (30%: a MuJoCo slide, its
  # tactile impulse and the camera's noise; the support's spread, free too,
  # trades with mu_d until a second poke), within two standard errors.
  assert abs(first.mu_d - true) < 0.6 * abs(prior - true), first.mu_d
  # One poke takes off well over a third of the prior's sd (log units).
  prior_sd = twin_calibration.PRIOR_SD
  assert 0 < first.mu_d_se < 0.6 * prior_sd[0] * true
  assert abs(first.mu_d - true) < 2 * first.mu_d_se
  # The mass is the world's (the belief's here) within 10% after one poke:
  # the twin's tactile impulse tells it apart from mu_d, 30% off in this world.
  # Its sd shrinks less: the CoM, free too, trades with it in the impulse.
  assert first.mass == pytest.approx(float(world.obj.mass), rel=0.1)
  assert 0 < first.mass_se < 0.8 * prior_sd[1] * float(world.obj.mass)
  assert 0.005 < first.tool_time_constant < 0.06
  # The first poke was planned with the prior, the second with the estimate.
  assert executions[0] >= 1 and len(planned_with) > executions[0]
  assert all(mu == pytest.approx(prior) for mu in planned_with[:executions[0]])
  assert all(mu == pytest.approx(first.mu_d) for mu in planned_with[executions[0]:])


def test_online_identification_finds_a_support_nearer_the_middle_and_plans_its_com(monkeypatch):
  """A box on a flat bottom (25 points) with its CoM 8 mm off: after one poke
  the belief stands on a support drawn in, and the next plan starts from and
  aims at the poses of the belief's CoM (test_twin_calibration checks where
  the twin puts it)."""
  belief = TABLE_I["box1"]
  shift = np.array([0.0, 0.008])
  world = World(on_support(with_com_offset(belief, shift), "grid25"))
  calls = _spy_plans(monkeypatch)
  traces = []  # (restarts, the planner's traces) of each call
  spied = replanner.plan_pokes

  def counted(*args, **kwargs):
    before = planning.trace_count()
    out = spied(*args, **kwargs)
    traces.append((kwargs.get("restarts"), planning.trace_count() - before))
    return out

  monkeypatch.setattr(replanner, "plan_pokes", counted)
  progress, executions = _stop_before_second_poke(calls)
  records = []
  plain_record = episode.PokeRecord
  monkeypatch.setattr(episode, "PokeRecord",
                      lambda *a, **k: records.append(k) or plain_record(*a, **k))
  settled = _spy_calibrations(monkeypatch)
  goal = np.array([0.62, 0.08, 0.6])
  with pytest.raises(_Stop):
    run_episode(world, (0.48, -0.06, 0.0), goal, EpisodeConfig(poke_budget=2),
                belief=belief, progress=progress)
  (first,), (one,) = records, settled
  # Corners carry a box at spread 1; a 5 x 5 grid at about 0.6 (the planar
  # model's best fit on Table I's boxes is 0.55-0.6).
  assert 0.45 < one.support_spread < 0.9, one.support_spread
  estimated = np.asarray(one.com_shift)
  assert np.any(estimated != 0)
  # The second plan: the belief's object, from and to its CoM's poses. Its
  # support is the prior's slide table's (the planner reads none of it), so
  # the planner compiles nothing more for the belief's points.
  obj, start, aimed_at = calls[executions[0]]
  assert obj.support == belief.support
  assert traces[executions[0]] == (traces[0][0], 0)
  np.testing.assert_allclose(np.asarray(obj.com_offset) - np.asarray(belief.com_offset),
                             estimated, atol=1e-6)
  np.testing.assert_allclose(aimed_at, to_belief_frame(goal, estimated), atol=1e-9)
  np.testing.assert_allclose(start, to_belief_frame(first["observed_pose"], estimated),
                             atol=1e-9)


def test_the_cameras_spin_is_the_twins_where_the_twin_is_the_world(monkeypatch):
  """Perfect knowledge, identifying: the first poke's early spin per unit
  impulse from the world's noisy 30 Hz frames (C MuJoCo) and from the twin's
  turn read at the same frame times agree within their sd, and a CoM shift
  moves the twin's spin less than a free body's 1 / I (the tool's push sticks)."""
  evidence = []
  plain = twin_calibration.OnlineCalibration.settle

  def settle(self, *args, **kwargs):
    out = plain(self, *args, **kwargs)
    evidence.extend(self.evidence[len(evidence):])
    return out

  monkeypatch.setattr(twin_calibration.OnlineCalibration, "settle", settle)
  progress, _ = _stop_before_second_poke(_spy_plans(monkeypatch))
  config = EpisodeConfig(poke_budget=2,
                         estimates=EstimateConfig(identify=True, update_belief=False))
  with pytest.raises(_Stop):
    run_episode(TABLE_I["box3"], (0.5, -0.05, 0.0), (0.62, 0.03, 0.5), config, progress=progress)
  (first,) = evidence
  spin, sd = first.world[5], first.sd[5]
  assert math.isfinite(sd) and abs(spin) > 3 * sd, (spin, sd)
  assert abs(spin - first.twin[5]) < 2 * sd, (spin, first.twin[5], sd)
  lever = float(np.linalg.norm(first.jacobian[5, 4:6]))  # [rad/s/(N s) per m]
  assert 0.1 / float(TABLE_I["box3"].inertia) < lever < 1.0 / float(TABLE_I["box3"].inertia)
