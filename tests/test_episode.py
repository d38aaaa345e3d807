"""One short closed-loop episode in MuJoCo: impulse reconstruction, log, limits."""

import math

import jax.numpy as jnp
import pytest
import numpy as np

from jaxpoke import TABLE_I
from jaxpoke.logs import load_log, save_log
from jaxpoke.sim import replanner
from jaxpoke.sim.config import (SLIDE_GAIN_PRIOR, CameraConfig, EpisodeConfig, EstimateConfig,
                                LastPokeConfig, PlannerConfig, RehearsalConfig)
from jaxpoke.sim.episode import run_episode
from jaxpoke.sim.replanner import planner_options

# Reconstructed (tactile) impulse against the tool's impulse on the object,
# m dv minus the table's friction impulse over the contact window [relative].
_IMPULSE_TOLERANCE = 0.10
# Measured tool speed just before contact against the planned one [relative].
_SPEED_TOLERANCE = 0.05
# Checks of the settings alone need no impulse space (it takes seconds to load).
_NO_SPACE = PlannerConfig(impulse_space=False)


def test_short_closed_loop_episode(tmp_path):
  obj = TABLE_I["box1"]
  stages = []
  result = run_episode(
    obj,
    (0.5, -0.05, 0.0),
    (0.62, -0.02, 0.0),
    # A margin of 0.85 (the default) plans this poke at 0.88 m/s, and the arm
    # then overruns its velocity limits after the impact (an open problem,
    # see experiments/results/accuracy_table.json); 0.7 keeps it within them.
    # The default 24 camera frames: with 4 the observed pose was 2 mm off,
    # and the tool met the object 8 ms late, 7% below its speed.
    EpisodeConfig(poke_budget=1, planner=PlannerConfig(impulse_space_margin=0.7)),
    seed=0,
    progress=lambda stage, fraction, message: stages.append(stage),
  )
  assert stages[0] == "setup" and stages[1] == "observe" and stages[-1] == "done"
  assert len(result.pokes) == 1, result.notes
  rec = result.pokes[0]
  assert rec.contact
  # The tool meets the object in the strike or at the planned impact, not
  # before it, at the planned speed (the tracker keeps up with the reference).
  assert rec.contact_segment in ("strike", "brake"), rec.contact_segment
  assert abs(rec.measured_tool_speed - rec.tool_speed) <= _SPEED_TOLERANCE * rec.tool_speed
  # The first poke is scaled by the prior slide gain, with no additive loss.
  assert rec.slide_gain == SLIDE_GAIN_PRIOR and rec.contact_loss == 0.0
  assert abs(rec.contact_delay) < 0.02
  # Rehearsed in the scene's copy (EpisodeConfig.rehearsals), the poke travels
  # as far as the plan predicts (Box 1: an IQR of 18% of the travel without, 6.5% with).
  assert 1 <= len(rec.rehearsed_travel) <= EpisodeConfig().rehearsal.count
  travel = np.linalg.norm(rec.true_pose[:2] - rec.pose_before[:2])
  planned = np.linalg.norm(rec.predicted_pose[:2] - rec.pose_before[:2])
  assert abs(travel / planned - 1) < 0.05, (travel, planned, rec.rehearsed_travel)
  assert 0.005 < rec.contact_duration < 0.1
  tool_impulse = rec.momentum_change - rec.table_impulse
  rel = np.linalg.norm(rec.reconstructed_impulse - tool_impulse) / np.linalg.norm(tool_impulse)
  assert rel <= _IMPULSE_TOLERANCE, (rec.reconstructed_impulse, tool_impulse)
  v = result.violations
  assert v.position == 0 and v.torque == 0
  # Transit waypoints above the object and a reference that stays in the joint
  # range: no velocity-limit ticks and nothing but the tool tip touches the object.
  assert v.velocity == 0 and v.arm_object == 0, v
  assert result.qp_timings.shape[1] == 3 and len(result.qp_timings) > 1000
  assert result.log is not None
  path = save_log(result.log, tmp_path / "episode.csv")
  loaded = load_log(path)
  assert len(loaded) == 1 and loaded.force_trace is not None and loaded.pose_track is not None


@pytest.mark.parametrize("frames", [24, 96], ids=["24_frames", "96_frames_within_slack"])
def test_last_poke_gets_room_where_its_plan_misses(frames, monkeypatch):
  # One poke 0.2 m to the left and ahead: Box 1's plan at the 1 m/s bound
  # ends 129 mm short; with the room (1.5 m/s, 0.8 of the cone, all of the
  # impulse space) 91 mm, so the arm pokes faster than the other plans may.
  # From the 96-frame look the plans end 96 and 62 mm off, the room's 5 um
  # past its bounds (ROOM_VIOLATION_SLACK): it was turned down for that.
  obj = TABLE_I["box1"]
  start = np.array([0.5, -0.12, 0.0])
  goal = start + np.array([0.2 * np.cos(1.0), 0.2 * np.sin(1.0), 0.0])
  config = EpisodeConfig(poke_budget=1, rehearsal=RehearsalConfig(count=0),
                         camera=CameraConfig(rest_frames=frames))
  masses = []  # the directional mass [kg] of each planning call's impulse space
  plain = replanner.plan_pokes
  monkeypatch.setattr(replanner, "plan_pokes", lambda *a, **k: masses.append(
    float(k["impulse_space"].directional_mass)) or plain(*a, **k))
  result = run_episode(obj, start, goal, config, seed=0)
  assert any("planned with the last poke's room" in n for n in result.notes), result.notes
  # The room plan converts impulses to tool speeds with the arm's least
  # directional mass; the others with planner.planning_mass.
  assert config.last_poke.directional_mass in masses
  assert masses[0] == config.planner.planning_mass
  assert len(result.pokes) == 1
  rec = result.pokes[0]
  if frames == 24:
    assert rec.tool_speed > config.planner.tool_speed  # beyond the bound of the other plans
  # Nearer than the plan without the room (129 and 96 mm): 91 and 62 mm.
  assert np.linalg.norm(rec.predicted_pose[:2] - goal[:2]) < (0.11 if frames == 24 else 0.07)
  v = result.violations
  assert v.position == 0 and v.torque == 0


def test_tool_velocity_for_impulse_rigid_impact():
  from jaxpoke.impact import tool_velocity_for_impulse
  from jaxpoke.sim.estimates import restitution_rigid

  obj = TABLE_I["box1"]
  m, izz, e = float(obj.mass), float(obj.inertia), 0.1
  normal = np.array([-1.0, 0.0])  # poking the -x face towards +x
  velocity = lambda r, j, lam=np.inf: np.asarray(  # noqa: E731
    tool_velocity_for_impulse(obj, jnp.asarray(r), jnp.asarray(normal), jnp.asarray(j), e, lam)
  )
  # Through the CoM and along the normal: eq. (15)'s point mass, V = J / (m (1 + e)).
  v = velocity([-0.1, 0.0], [0.2, 0.0])
  np.testing.assert_allclose(v, [0.2 / (m * (1 + e)), 0.0], rtol=1e-6)
  # With the robot's lambda it is eq. (15) itself: V = J (m + lambda) / (m lambda (1 + e)).
  v = velocity([-0.1, 0.0], [0.2, 0.0], 3.5)
  np.testing.assert_allclose(v[0], 0.2 * (m + 3.5) / (m * 3.5 * (1 + e)), rtol=1e-6)
  # Off centre: the contact point also turns, so the tool must move sideways
  # with it (tangential velocity r_perp (r_perp . J) / I_zz, no restitution).
  r, j = np.array([-0.1, 0.05]), np.array([0.2, 0.0])
  v = velocity(r, j)
  expected_t = -0.1 * -0.01 / izz  # r_perp = (-0.05, -0.1); r_perp . J = -0.01
  np.testing.assert_allclose(v[1], expected_t, rtol=1e-5)
  # The restitution estimate inverts it (lambda -> infinity).
  e_hat = restitution_rigid(obj, r, j, normal, 1e12, v[0])
  np.testing.assert_allclose(e_hat, e, rtol=1e-5)


def test_tool_solref_out_of_range_is_refused():
  import pytest

  from jaxpoke.sim.scene import episode_mjcf

  obj = TABLE_I["box1"]
  for bad in ((0.001, 1.0), (0.005, 0.0), (float("nan"), 1.0), (0.005,)):
    with pytest.raises(ValueError, match="tool_solref must be"):
      episode_mjcf(obj, tool_solref=bad)
  assert 'solref="0.005 1"' in episode_mjcf(obj, tool_solref=(0.005, 1.0))


def test_the_planner_weighs_rotation_as_the_episode_tolerance_does():
  import pytest

  from jaxpoke.planning import plan

  box = TABLE_I["box1"]
  options = planner_options(box, EpisodeConfig(tolerance=(0.005, 0.02)))
  assert options["weights"] == pytest.approx((1.0, 0.25, 1e-3))
  weighted = EpisodeConfig(planner=PlannerConfig(weights=(1.0, 0.1, 0.0)))
  assert planner_options(box, weighted)["weights"] == (1.0, 0.1, 0.0)
  with pytest.raises(ValueError, match="tolerance"):
    planner_options(box, EpisodeConfig(tolerance=(0.005, 0.0)))
  # The planner takes them: a heavier rotation weight costs the same plan more.
  start, goal = np.array([0.5, 0.0, 0.0]), np.array([0.6, 0.05, 0.4])
  light = plan(box, start, goal, **{**options, "weights": (1.0, 0.1, 1e-3)})
  heavy = plan(box, start, goal, **{**options, "weights": (1.0, 10.0, 1e-3)})
  assert float(heavy.rotation_error) <= float(light.rotation_error) + 1e-3


def test_an_undershot_poke_stops_on_the_planned_path_at_the_squared_scale():
  # The undershoot option relies on rate-independent friction: scaling a
  # poke's impulse by s scales its rest displacement (travel and turn) by s^2.
  from jaxpoke.rollout import poke

  obj = TABLE_I["box1"]
  pose = jnp.array([0.5, 0.0, 0.0])
  point, impulse = jnp.array([-0.08, -0.0995]), jnp.array([0.01, 0.06])
  full = np.asarray(poke(obj, pose, point, impulse, "coupled")) - np.asarray(pose)
  for s in (0.95, 0.9, 0.8):
    short = np.asarray(poke(obj, pose, point, s * impulse, "coupled")) - np.asarray(pose)
    np.testing.assert_allclose(short, s**2 * full, rtol=0.01, atol=1e-5)


def test_undershoot_outside_zero_to_one_is_refused():
  import pytest


  box = TABLE_I["box1"]
  for bad in (0.0, -0.5, 1.2, float("nan")):
    with pytest.raises(ValueError, match="planner.undershoot must be"):
      planner_options(box, EpisodeConfig(planner=PlannerConfig(undershoot=bad,
                                                               impulse_space=False)))
  assert planner_options(box, EpisodeConfig(planner=PlannerConfig(undershoot=0.85,
                                                                   impulse_space=False)))


def test_a_completing_poke_is_aimed_short_by_the_beliefs_uncertainty():
  from types import SimpleNamespace

  from jaxpoke.sim.replanner import EXECUTION_SIZE_SD, Replanner

  box = TABLE_I["box1"]
  completes = SimpleNamespace(k=2, impulses=np.array([[0.1, 0.0], [0.0, 0.0]]))
  continues = SimpleNamespace(k=2, impulses=np.array([[0.1, 0.0], [0.05, 0.0]]))

  def replanner(**planner):
    config = EpisodeConfig(planner=PlannerConfig(impulse_space=False, **planner))
    return Replanner(box, np.zeros(3), config, planner_options(box, config), [])

  aiming = replanner(uncertainty_aim=1.5)
  aiming.size_sd = 0.1
  sd = math.hypot(0.1, EXECUTION_SIZE_SD)
  # Travel goes as J^2: the impulse is the square root of the travel's share.
  assert aiming.aim(completes, 0, 0) == pytest.approx(math.exp(-1.5 * sd / 2))
  assert aiming.aim(continues, 0, 0) == 1.0  # the plan's next poke follows
  assert aiming.aim(completes, 0, 3) == 1.0  # the budget's last poke: nothing finishes
  aiming.size_sd = math.nan
  assert aiming.aim(completes, 0, 0) == 1.0  # no belief's uncertainty (perfect)
  # A fixed undershoot that is shorter wins; off, nothing is aimed short.
  both = replanner(uncertainty_aim=1.0, undershoot=0.5)
  both.size_sd = 0.01
  assert both.aim(completes, 0, 0) == pytest.approx(math.sqrt(0.5))
  off = replanner()
  off.size_sd = 0.1
  assert off.aim(completes, 0, 0) == 1.0


def test_an_approach_is_asked_for_where_the_belief_cannot_place_the_last_poke():
  from types import SimpleNamespace

  from jaxpoke.sim.replanner import EXECUTION_SIZE_SD, Replanner

  box = TABLE_I["box1"]
  config = EpisodeConfig(planner=PlannerConfig(impulse_space=False, approach=0.02))
  r = Replanner(box, np.zeros(3), config, planner_options(box, config), [])
  # One poke of 100 mm, turning 0.1 rad, that reaches the goal.
  long = SimpleNamespace(k=1, poses=np.array([[0.5, 0.0, 0.0], [0.6, 0.0, 0.1]]),
                         translation_error=0.0, rotation_error=0.0, violation=0.0)
  assert not r.needs_approach(long, 2)  # no belief's uncertainty: perfect knowledge
  r.size_sd = 0.05
  sd = math.hypot(0.05, EXECUTION_SIZE_SD)
  assert r.spread_in_tolerances(long) == pytest.approx(sd * max(0.1 / 0.005, 0.1 / 0.02))
  assert r.needs_approach(long, 2)
  assert not r.needs_approach(long, 1)  # no poke left after it
  short = SimpleNamespace(**{**vars(long), "poses": np.array([[0.5, 0, 0], [0.53, 0, 0.01]])})
  assert not r.needs_approach(short, 2)  # 30 mm: placed within 2.0 mm
  missed = SimpleNamespace(**{**vars(long), "translation_error": 0.004})
  assert not r.needs_approach(missed, 2)  # a plan that misses keeps the usual recourse
  # The approach's planner is the one compiled for every call: zero spread and least travel;
  # planner_options itself (the CLI's, the benchmarks') plans without them.
  assert r.options["execution_spread"] == (0.0, 0.0) and r.options["last_poke_travel"] == 0.0
  options = planner_options(box, config)
  assert options["execution_spread"] is None and options["last_poke_travel"] is None


def test_first_poke_after_skips_zero_impulses():
  from types import SimpleNamespace

  from jaxpoke.sim.replanner import first_poke, first_poke_after

  plan = SimpleNamespace(k=4, impulses=np.array([[0, 0], [0.1, 0], [0, 0], [0, 0.2]], float))
  assert first_poke(plan) == 1
  assert first_poke_after(plan, 1) == 3
  assert first_poke_after(plan, 3) is None


def test_padded_contour_distances_match_distance_to_contour():
  from jaxpoke.contour import distance_to_contour
  from jaxpoke.sim.poke_motion import contour_distances

  rng = np.random.default_rng(0)
  for name in ("box1", "cylinder", "prism"):
    obj = TABLE_I[name]
    for n in (1, 63, 64, 65, 200):
      body = rng.uniform(-0.15, 0.15, (n, 2))
      np.testing.assert_allclose(
        contour_distances(obj, body), np.asarray(distance_to_contour(obj, body)), atol=1e-7
      )


def test_slide_gain_observation_inverts_the_square_law():
  from jaxpoke.sim.estimates import slide_gain_estimate, slide_gain_observation

  # An object that slides 0.87 of the model's travel for the tool's impulse,
  # which was 10% above the planned one: travel = 0.87 planned (1.1)^2.
  gain, weight_long = slide_gain_observation(0.87 * 0.08 * 1.1**2, 0.08, 0.11, 0.1, 1e-3)
  assert gain == pytest.approx(0.87, rel=1e-9)
  # A 1 cm poke says less against 1 mm of camera noise than an 8 cm one.
  _, weight_short = slide_gain_observation(0.0087, 0.01, 0.1, 0.1, 1e-3)
  assert weight_short < weight_long / 3
  # An object that hit something is an outlier, not a gain of 3.
  assert slide_gain_observation(0.3, 0.1, 0.1, 0.1, 1e-3)[0] == 1.5
  prior = (0.88, 0.04**-2)
  estimate = slide_gain_estimate([prior, (0.80, weight_long)])
  assert 0.80 < estimate < 0.84  # the long poke outweighs the prior (0.035 against 0.04)
  assert slide_gain_estimate([prior]) == 0.88
  with pytest.raises(ValueError, match="must be > 0"):
    slide_gain_observation(0.01, 0.0, 0.1, 0.1, 1e-3)


def test_last_poke_room_and_margin_are_checked():
  from jaxpoke.planning import make_problem

  box = TABLE_I["box1"]
  # Room must not be less than the plans already have (speed, cone, impulse space).
  for bad in ((0.9, 0.8, 1.0), (1.5, 0.5, 1.0), (1.5, 1.2, 1.0), (1.5, 0.8, 0.7), (1.5, 0.8),
              "wide", (1.5, float("nan"), 1.0)):
    with pytest.raises(ValueError, match="last_poke.fallback must be None or"):
      planner_options(box, EpisodeConfig(last_poke=LastPokeConfig(fallback=bad), planner=_NO_SPACE))
  last = LastPokeConfig(fallback=(1.5, 0.8, 1.0), margin=(0.75, 0.85))
  options = planner_options(box, EpisodeConfig(last_poke=last, planner=_NO_SPACE))
  assert options["last_poke_margin"] == (0.75, 0.85)
  # An open loop replans nothing: no margin to keep.
  open_loop = EpisodeConfig(closed_loop=False, last_poke=LastPokeConfig(margin=(0.75, 0.85)),
                            planner=_NO_SPACE)
  assert planner_options(box, open_loop)["last_poke_margin"] is None
  with pytest.raises(ValueError, match="last_poke_margin must be None or two numbers"):
    make_problem(box, np.zeros(3), np.ones(3), last_poke_margin=(0.75, 0.0))
  # Refused before the episode starts, too.
  for bad in ((0.75, 0.0), (1.5, 0.8), "tight"):
    with pytest.raises(ValueError, match="last_poke_margin must be None or two numbers"):
      planner_options(box, EpisodeConfig(last_poke=LastPokeConfig(margin=bad), planner=_NO_SPACE))
  with pytest.raises(ValueError, match="needs planner.pokes_left"):
    planner_options(box, EpisodeConfig(last_poke=LastPokeConfig(margin=(0.75, 0.85)),
                                       planner=PlannerConfig(pokes_left=False,
                                                             impulse_space=False)))
  with pytest.raises(ValueError, match="last_poke.fallback must be None or"):
    planner_options(box, EpisodeConfig(last_poke=LastPokeConfig(fallback=(float("inf"), 0.8, 1.0)),
                                       planner=_NO_SPACE))
  # The room plan's directional mass: no lighter than the other plans'.
  for bad in (1.0, float("nan"), -4.0, 100.0, "4"):
    with pytest.raises(ValueError, match=r"last_poke.directional_mass must be None or .* \[2, 50\] kg"):
      planner_options(box, EpisodeConfig(last_poke=LastPokeConfig(directional_mass=bad),
                                         planner=_NO_SPACE))


def test_camera_frames_are_checked():

  box = TABLE_I["box1"]
  for name in ("rest_frames", "final_rest_frames", "confirm_frames"):
    for bad in (0, -3, 2.5, True, "24"):
      with pytest.raises(ValueError, match=f"{name} must be an integer >= 1"):
        planner_options(box, EpisodeConfig(camera=CameraConfig(**{name: bad}),
                                           planner=_NO_SPACE))
  assert planner_options(box, EpisodeConfig(camera=CameraConfig(final_rest_frames=np.int64(60)),
                                            planner=_NO_SPACE))


def test_the_least_last_poke_travel_is_checked_and_passed_to_the_planner():

  box = TABLE_I["box1"]
  for bad in (-0.01, float("nan"), float("inf"), "2 cm", (0.02,), True):
    with pytest.raises(ValueError, match="last_poke_travel must be None or one finite number"):
      planner_options(box, EpisodeConfig(last_poke=LastPokeConfig(travel=bad), planner=_NO_SPACE))
  with pytest.raises(ValueError, match="last_poke.travel needs planner.pokes_left"):
    planner_options(box, EpisodeConfig(last_poke=LastPokeConfig(margin=None, travel=0.02),
                                       planner=PlannerConfig(pokes_left=False,
                                                             impulse_space=False)))
  travel = EpisodeConfig(last_poke=LastPokeConfig(travel=0.02), planner=_NO_SPACE)
  assert planner_options(box, travel)["last_poke_travel"] == 0.02
  # An open loop replans nothing: no poke to keep room for.
  open_loop = EpisodeConfig(closed_loop=False, last_poke=LastPokeConfig(travel=0.02),
                            planner=_NO_SPACE)
  assert planner_options(box, open_loop)["last_poke_travel"] is None


def test_a_second_look_is_taken_within_two_standard_errors_of_the_edge():
  from jaxpoke.sim.observation import near_tolerance_edge, pooled_pose

  tol, noise = (0.005, 0.02), (0.002, 0.01)
  # 24 frames: standard errors 0.41 mm and 0.0020 rad, so the band is 0.82 mm / 0.0041 rad.
  sigma_t, sigma_r = 0.002 / np.sqrt(24), 0.01 / np.sqrt(24)
  assert not near_tolerance_edge((0.005 - 2.1 * sigma_t, 0.02 - 2.1 * sigma_r), tol, noise, 24)
  assert near_tolerance_edge((0.005 - 1.9 * sigma_t, 0.0), tol, noise, 24)
  assert near_tolerance_edge((0.0, 0.02 - 1.9 * sigma_r), tol, noise, 24)
  assert near_tolerance_edge((0.006, 0.0), tol, noise, 24)  # beyond it, too
  # 96 frames halve the band.
  assert not near_tolerance_edge((0.005 - 1.9 * sigma_t, 0.0), tol, noise, 96)
  # Pooling weighs each look by its frames; the angle across the wrap.
  first, second = np.array([0.5, 0.1, np.pi - 0.01]), np.array([0.6, 0.2, -np.pi + 0.03])
  pooled = pooled_pose(first, 24, second, 72)
  np.testing.assert_allclose(pooled, [0.575, 0.175, np.pi + 0.02], atol=1e-12)
  # It is the mean of the frames both looks averaged (equal frames: the midpoint).
  frames = np.random.default_rng(0).normal([0.5, 0.1, 0.3], 0.01, (120, 3))
  np.testing.assert_allclose(pooled_pose(frames[:24].mean(0), 24, frames[24:].mean(0), 96),
                             frames.mean(0), atol=1e-12)


class _Planning(Exception):
  """Raised from the progress callback when the loop starts planning a poke."""


def _stops_or_plans(offset: float, seed: int, confirm_frames):
  """A one-poke episode whose goal is `offset` [m] from where the object rests:
  ("stopped", notes) if the loop stops on what it sees, else ("planning", None)."""
  def progress(stage, fraction, message):
    if stage == "plan":
      raise _Planning

  start = np.array([0.55, 0.0, 0.0])
  # 24 frames a first look (a band of 0.8 mm): the seeds below were chosen for it.
  config = EpisodeConfig(poke_budget=1,
                         camera=CameraConfig(rest_frames=24, confirm_frames=confirm_frames))
  try:
    result = run_episode(TABLE_I["box1"], start, start + np.array([offset, 0.0, 0.0]), config,
                         seed=seed, progress=progress)
  except _Planning:
    return "planning", None
  return "stopped", result.notes


def test_a_second_look_near_the_edge_decides_whether_to_poke():
  # 4.7 mm off: the first look (4.8 mm) is within 2 standard errors of the
  # edge; both looks together see 4.6 mm, inside, and the loop stops.
  outcome, notes = _stops_or_plans(0.0047, seed=1, confirm_frames=96)
  assert outcome == "stopped" and any("second look (96 frames)" in n and
                                      n.endswith("inside the tolerance") for n in notes), notes
  # 5.2 mm off: one look happens to see it inside and the loop would stop
  # outside the tolerance; the second look sees it outside and pokes.
  assert _stops_or_plans(0.0052, seed=8, confirm_frames=None) == ("stopped", [])
  assert _stops_or_plans(0.0052, seed=8, confirm_frames=96) == ("planning", None)


def test_slide_gain_is_checked_and_excludes_contact_loss():

  box = TABLE_I["box1"]
  for bad in (0.0, -0.5, 3.0, float("nan"), "0.9", True):
    with pytest.raises(ValueError, match="estimates.slide_gain must be"):
      planner_options(box, EpisodeConfig(estimates=EstimateConfig(slide_gain=bad),
                                         planner=_NO_SPACE))
  with pytest.raises(ValueError, match="estimates.slide_gain and estimates.contact_loss"):
    planner_options(box, EpisodeConfig(estimates=EstimateConfig(contact_loss=True),
                                       planner=_NO_SPACE))
  loss_only = EpisodeConfig(estimates=EstimateConfig(slide_gain=None, contact_loss=True),
                            planner=_NO_SPACE)
  assert planner_options(box, loss_only)


@pytest.mark.parametrize("guard_distance", [None, 0.0])
def test_a_slow_run_up_keeps_its_clearance_beyond_the_guard_distance(monkeypatch, guard_distance):
  from jaxpoke.sim import poke_motion as episode
  from jaxpoke.contour import contour_point
  from jaxpoke.robot import JointState, plan_poke_motion
  from jaxpoke.robot.model import Q_HOME, TOOL_TIP_RADIUS

  if guard_distance is not None:
    monkeypatch.setattr(episode, "APPROACH_GUARD_DISTANCE", guard_distance)
  obj = TABLE_I["box1"]
  pose = np.array([0.55, 0.0, 0.0])
  point, normal = (np.asarray(v, float) for v in contour_point(obj, 0.6, 0.01))
  angle = np.radians(30.0)  # the run-up against the inward normal
  inward = -normal
  side = np.array([-inward[1], inward[0]])
  direction = np.cos(angle) * inward + np.sin(angle) * side
  target = np.array([*(pose[:2] + point + TOOL_TIP_RADIUS * normal), 0.1])
  speed = 0.05  # [m/s] a last poke's few millimetres
  e_r, mass = 0.1, float(obj.mass)
  motion = plan_poke_motion(
    JointState(Q_HOME), (0.4, 0.0), target, (*direction, 0.0), speed * (1 + e_r) * mass, mass,
    e_r, 0.2, transit_height=float(obj.size[2]) + episode.TRANSIT_CLEARANCE,
  )
  assert motion.solution.speed == pytest.approx(speed, rel=0.5)
  # On the straight run-up s before the impact the tip sphere is s cos(angle)
  # from the face: the nearest sample is at the guard, in distance or in time.
  guard = max(episode.APPROACH_GUARD_DISTANCE, motion.solution.speed * episode.APPROACH_GUARD)
  expected = guard * np.cos(angle)
  assert episode.approach_clearance(obj, pose, motion) == pytest.approx(expected, abs=3e-4)
  assert (expected >= episode.APPROACH_CLEARANCE) == (guard_distance is None)


@pytest.mark.parametrize("args, match", [
  (dict(err=(np.nan, 0.0)), "err must be two finite numbers"),
  (dict(err=(0.001,)), "err must be two finite numbers"),
  (dict(tolerance=(0.005, -0.02)), "tolerance must be two finite numbers"),
  (dict(camera_noise=(np.inf, 0.01)), "camera_noise must be two finite numbers"),
  (dict(frames=0), "frames must be an integer >= 1"),
  (dict(frames=24.0), "frames must be an integer >= 1"),
  (dict(sigmas=-1.0), "sigmas must be a finite number >= 0"),
])
def test_near_tolerance_edge_refuses_bad_input(args, match):
  from jaxpoke.sim.observation import near_tolerance_edge

  call = dict(err=(0.001, 0.0), tolerance=(0.005, 0.02), camera_noise=(0.002, 0.01), frames=24)
  call.update(args)
  with pytest.raises(ValueError, match=match):
    near_tolerance_edge(**call)


@pytest.mark.parametrize("args, match", [
  (dict(second=[0.0, np.nan, 0.0]), "second must be a finite"),
  (dict(first=np.zeros(2)), "first must be a finite"),
  (dict(first_frames=0), "first_frames must be an integer"),
  (dict(second_frames=2.5), "second_frames must be an integer"),
])
def test_pooled_pose_refuses_bad_input(args, match):
  from jaxpoke.sim.observation import pooled_pose

  call = dict(first=np.zeros(3), first_frames=24, second=np.zeros(3), second_frames=24)
  call.update(args)
  with pytest.raises(ValueError, match=match):
    pooled_pose(**call)


def _first_plan_searches(monkeypatch, start, goal, seed, config):
  """(restarts, miss in tolerances, cost) of each search run_episode makes for its first poke."""
  from jaxpoke.sim import replanner

  calls = []
  plain = replanner.plan_pokes
  tol_t, tol_r = config.tolerance

  def recorded(*args, **kwargs):
    p = plain(*args, **kwargs)
    miss = max(float(p.translation_error) / tol_t, float(p.rotation_error) / tol_r)
    calls.append((kwargs["restarts"], miss if float(p.violation) <= 0 else np.inf, float(p.cost)))
    return p

  def progress(stage, fraction, message):
    if stage == "motion":  # the first poke is planned
      raise _Planning

  monkeypatch.setattr(replanner, "plan_pokes", recorded)
  with pytest.raises(_Planning):
    run_episode(TABLE_I["box1"], start, goal, config, seed=seed, progress=progress)
  return calls


def test_a_plan_that_misses_is_searched_again_with_restarts(monkeypatch):
  # Accuracy-table Box 1 episode 14: the first search of the first plan (the
  # last poke's margin kept) ends 15 mm off.
  start, goal = np.array([0.5055, -0.1179, 0.2086]), np.array([0.642, 0.001, 0.319])
  calls = _first_plan_searches(monkeypatch, start, goal, 14, EpisodeConfig())
  (restarts, miss, cost), (again, miss_again, cost_again) = calls[:2]
  assert restarts == 1 and miss > 0.5
  # Searched again at once with the restarts, the first being the same search.
  assert again == EpisodeConfig().planner.restarts and cost_again <= cost * (1 + 1e-6)
  assert miss_again < miss


@pytest.mark.parametrize("missed_only", [True, False])
def test_a_plan_that_reaches_is_not_searched_again(monkeypatch, missed_only):
  # The short episode's poke: one search reaches it.
  config = EpisodeConfig(planner=PlannerConfig(restart_missed_only=missed_only))
  calls = _first_plan_searches(monkeypatch, (0.5, -0.05, 0.0), (0.62, -0.02, 0.0), 0, config)
  if missed_only:
    assert [c[0] for c in calls] == [1] and calls[0][1] <= 0.5
  else:  # every search restarts
    assert calls and all(c[0] == config.planner.restarts for c in calls)


def test_plan_restarts_are_checked():

  box = TABLE_I["box1"]
  for bad in (0, -2, 2.5, "8", True):
    with pytest.raises(ValueError, match="planner.restarts must be an integer >= 1"):
      planner_options(box, EpisodeConfig(planner=PlannerConfig(restarts=bad, impulse_space=False)))
  with pytest.raises(ValueError, match="planner.restart_missed_only must be True or False"):
    planner_options(box, EpisodeConfig(planner=PlannerConfig(restart_missed_only="yes",
                                                             impulse_space=False)))
  one = EpisodeConfig(planner=PlannerConfig(restarts=1, impulse_space=False))
  assert planner_options(box, one)["restarts"] == 1


def test_contact_runs_split_the_impact_from_later_touches():
  """The tactile impulse integrates the impact's touch only: ticks within the
  gap stay one run (a bounce inside the impact), a touch seconds later is apart."""
  from jaxpoke.sim.estimates import CONTACT_RUN_GAP, contact_runs

  dt = 1e-3
  impact = [1.0 + k * dt for k in range(35)]
  bounce = [impact[-1] + 0.05 + k * dt for k in range(3)]  # 50 ms later, within the gap
  later = [4.2 + k * dt for k in range(4)]  # the tool back against the resting object
  runs = contact_runs(impact + bounce + later, CONTACT_RUN_GAP)
  assert runs == [(impact[0], bounce[-1]), (later[0], later[-1])]
  assert contact_runs(impact, CONTACT_RUN_GAP) == [(impact[0], impact[-1])]
  assert contact_runs([], CONTACT_RUN_GAP) == []
  assert contact_runs([2.0], CONTACT_RUN_GAP) == [(2.0, 2.0)]
  # A gap of exactly `gap` joins; a hair more splits.
  assert len(contact_runs([0.0, 0.1], 0.1)) == 1 and len(contact_runs([0.0, 0.1001], 0.1)) == 2


def test_impact_window_cuts_a_push_and_drops_later_touches():
  from jaxpoke.sim.estimates import IMPACT_WINDOW, impact_window

  dt = 1e-3
  impact = [1.0 + k * dt for k in range(35)]
  assert impact_window(impact) == (impact[0], impact[-1], impact[-1] - impact[0], [])
  # The tool stays against the object for 1.5 s, then touches it again at 4.2 s.
  push = [1.0 + k * dt for k in range(1500)]
  later = [4.2, 4.201]
  t0, t1, held, touches = impact_window(push + later)
  assert t0 == 1.0 and t1 == pytest.approx(1.0 + IMPACT_WINDOW) and held == pytest.approx(1.499)
  assert touches == [(4.2, 4.201)]
  with pytest.raises(ValueError, match="impact_window needs the contact ticks"):
    impact_window([])
