"""A poking episode in C MuJoCo at 1 kHz: plan -> IK/Ruckig -> QP tracker -> torques -> impact.

Per poke, `run_episode`:

1. observes the object at rest (camera frames averaged; a second look near
   the tolerance's edge), and stops once it is within the tolerance;
2. plans from the observed pose (closed loop) or takes the next poke of the
   first plan (open loop): `Replanner.plan`;
3. makes the poke an arm motion (`poke_motion`: IK and Ruckig, the tool's
   speed from eq. (15) and the current e_r), replanning with new keys and
   narrower regions where the arm cannot make it, scaling the impulse down
   only where all replans fail;
4. rehearses it in the scene's copy and corrects it (`rehearse_and_correct`);
5. executes it at 1 kHz (`execute_motion`: QPTracker -> tau -> mj_step) and
   waits for the object to rest;
6. measures the impact (`measure_impact`) and updates the controller's
   estimates: e_r, the slide gain, the contact window and, when asked, the
   belief (mu_d, mass, tool contact, support spread, CoM), from the twin's
   replay of every poke so far, before the next plan (`twin_calibration`).

The stages live in their own modules: scene, episode_sim, config,
observation, replanner, poke_motion, rehearsal, execution, estimates, records.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import jax
import numpy as np

from jaxpoke.contour import contour_point
from jaxpoke.control import tracking_planning_limits
from jaxpoke.logs import LogError
from jaxpoke.sim.config import EpisodeConfig
from jaxpoke.sim.episode_sim import EpisodeSim
from jaxpoke.sim.estimates import (contact_loss, init_estimates, slide_gain,
                                   slide_gain_observation, with_contact_window,
                                   with_restitution, with_slide_gain)
from jaxpoke.sim.execution import (ABORT_HOLD, execute_motion, measure_impact,
                                   restitution_sample)
from jaxpoke.sim.observation import near_tolerance_edge, pooled_pose, pose_error
from jaxpoke.sim.poke_motion import (IMPULSE_RETRIES, default_poke_height, poke_motion,
                                     predicted_pose, rotation)
from jaxpoke.sim.records import EpisodeResult, PokeRecord, poke_log
from jaxpoke.sim.twin_calibration import (PRIOR_SD, TOOL_TIME_CONSTANT, Belief,
                                          OnlineCalibration, replay_start, to_belief_frame,
                                          to_seen_frame)
from jaxpoke.sim.rehearsal import ExecutedPoke, rehearse_and_correct, twin_of
from jaxpoke.sim.replanner import Replanner, first_poke, planner_options
from jaxpoke.sim.world import World, as_world, check_belief

INFEASIBLE_ATTEMPTS = 2  # closed loop: extra planning rounds when a poke is infeasible


def run_episode(
  world,
  start,
  goal,
  config: EpisodeConfig | None = None,
  *,
  belief=None,
  seed: int = 0,
  object_id: str = "object",
  progress: Callable | None = None,
  frame_hook: Callable | None = None,
) -> EpisodeResult:
  """Runs one poking episode in MuJoCo; see the module docstring.

  world: the World MuJoCo simulates (or a PlanarObject, with panda.xml's
    tool contact); start, goal: (3,) [m, m, rad] world poses of the CoM.
  config: EpisodeConfig (None: the defaults).
  belief: the PlanarObject the controller plans, aims and rehearses with: its
    prior, identified and updated after each poke unless EstimateConfig's
    identify or update_belief says otherwise. None: the world's own object
    and scene, perfect knowledge. The controller reads nothing else of the
    world: its camera, tactile sensor and joints.
  progress(stage: str, fraction: float, message: str): optional callback,
    stage in {"setup", "observe", "plan", "motion", "execute", "done"}, fraction of the
    poke budget done in [0, 1].
  frame_hook(sim: EpisodeSim): called at every camera frame (rendering).
  Raises ValueError for bad input; an infeasible poke is skipped and noted.
  """
  wall0 = time.perf_counter()
  config = EpisodeConfig() if config is None else config
  if not isinstance(config, EpisodeConfig):
    raise ValueError(f"config must be an EpisodeConfig, got {type(config).__name__}")
  world = as_world(world)
  perfect = belief is None
  if not perfect:
    check_belief(world, belief)
  prior = world.obj if perfect else belief
  obj = prior  # the controller's belief, updated online
  # The scene it believes: the object and the tool contact's time constant
  # (with perfect knowledge, the world's where the world sets one).
  tool = TOOL_TIME_CONSTANT
  if perfect and world.tool_solref is not None:
    tool = float(world.tool_solref[0])
  prior_scene = scene = Belief(prior, tool, structure=config.estimates.identify_structure)
  start = np.asarray(start, float)
  goal = np.asarray(goal, float)
  if (
    start.shape != (3,)
    or goal.shape != (3,)
    or not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal)))
  ):
    raise ValueError(f"start and goal must be finite (3,) poses, got {start}, {goal}")
  report = progress if progress is not None else (lambda *a: None)
  rng = np.random.default_rng(seed)
  sim = EpisodeSim(world, start, config, rng, known=obj)
  sim.frame_hook = frame_hook
  notes: list[str] = []
  height = config.poke_height or default_poke_height(obj)
  diagonal = 2 * sim.geometry.bound + 0.04
  limits = tracking_planning_limits()
  key = jax.random.key(config.planner.key_seed)
  tol_t, tol_r = config.tolerance
  camera = config.camera
  # [m], [rad] std of an observed displacement and turn: two rest observations
  # of rest_frames each.
  displacement_noise = float(camera.noise[0]) * math.sqrt(2.0 / camera.rest_frames)
  turn_noise = float(camera.noise[1]) * math.sqrt(2.0 / camera.rest_frames)
  report("setup", 0.0, "the robot's impulse space and the planner's options")
  identify = (not perfect) if config.estimates.identify is None else config.estimates.identify
  update_belief = identify if config.estimates.update_belief is None else (
    identify and config.estimates.update_belief)
  planning = config
  if not update_belief:
    # The belief's uncertainty is what these plan against: without one, the
    # planner and its compiled program are the plain ones.
    planning = dataclasses.replace(config, planner=dataclasses.replace(
      config.planner, approach=None, uncertainty_aim=None))
  replanner = Replanner(obj, goal, planning, planner_options(obj, planning), notes)
  max_impulse = replanner.max_impulse
  estimate = None  # the latest calibration, as a dict
  online = None
  if identify:
    # The belief's twin replays what the arm did: its misses measure the scene.
    online = OnlineCalibration(
      prior_scene, lambda b: twin_of(sim, World(b.obj, b.tool_solref)))
    if update_belief and replanner.options["model"] == "fast":
      # The prior's table serves every mu_d (read through sigma): no rebuild per update.
      replanner.use_table(obj)

  report("observe", 0.0, "observing the object")
  q_now, _ = sim.robot_state()
  observed, _ = sim.observe(q_now)
  initial_observed = observed.copy()
  observed_frames = int(camera.rest_frames)  # the camera frames `observed` averages
  estimates = init_estimates(config.estimates)

  def motion_for(p, j, pose_ref, scales, loss, gain):
    return poke_motion(sim, obj, p, j, pose_ref, height, diagonal, estimates.restitution,
                       limits, scales=scales, loss=loss, gain=gain)

  def second_look(first, err, first_frames, n):
    frames = int(camera.confirm_frames)
    again, _ = sim.observe(sim.robot_state()[0], frames=frames)
    total = first_frames + frames
    both = pooled_pose(first, first_frames, again, frames)
    err_both = pose_error(both, goal, config.symmetry)
    inside = err_both[0] <= tol_t and err_both[1] <= tol_r
    notes.append(
      f"poke {n}: a second look ({frames} frames) at a pose "
      f"{err[0] * 1e3:.1f} mm / {err[1]:.3f} rad from the goal: {err_both[0] * 1e3:.1f} mm / "
      f"{err_both[1]:.3f} rad, " + ("inside the tolerance" if inside else "poking again")
    )
    return both, err_both, total

  plans, plan_times, records = [], [], []
  twin = None  # the scene's copy for rehearsals (RehearsalConfig.count), made once

  def settle_belief(rounds: int = 2):
    """Calibrates the belief from the latest poke (if one waits) and every
    poke before it; from then on the planner, the impulses and the twin use
    it where update_belief."""
    nonlocal estimate, scene, obj, twin
    settled = online.settle(rounds, update_belief) if online is not None else None
    if settled is None:
      return
    index, calibration = settled
    if online.left_out and online.left_out[-1][0] == index:
      notes.append(
        f"poke {index + 1}: left out of the calibration: the twin leaves it "
        f"{online.left_out[-1][1]:.1f} sd off (rms) at the best estimate"
      )
    estimate = dict(calibration._asdict(), n_pokes=calibration.pokes)
    records[index] = dataclasses.replace(
      records[index], mu_d_estimate=calibration.mu_d, mu_d_se=calibration.mu_d_se,
      mass_estimate=calibration.mass, mass_se=calibration.mass_se,
      tool_time_constant_estimate=calibration.tool_time_constant,
      support_spread_estimate=calibration.support_spread,
      com_shift_estimate=calibration.com_shift, slide_size_sd=calibration.size_sd)
    if update_belief:
      scene = online.belief
      obj = scene.obj
      replanner.obj = obj
      replanner.goal = to_belief_frame(goal, scene.com_shift)
      twin = None  # rebuilt from the new belief at its next use

  def belief_size_sd() -> float:
    """sd (log units) of the next slide's size that the belief leaves: NaN
    where the belief is not identified online; before the first poke the
    prior's mu_d's (a slide's size goes as 1 / mu_d)."""
    if online is None or not update_belief:
      return math.nan
    calibration = online.calibration
    if calibration is None or not math.isfinite(calibration.size_sd):
      return PRIOR_SD[0]
    return calibration.size_sd

  first_plan = None
  first_plan_shift = scene.com_shift  # the belief CoM's shift the first plan's poses are of
  # A poke the robot cannot make after its replans costs an attempt, not a
  # poke of the budget: the next attempt plans again with new keys.
  attempts = config.poke_budget + (INFEASIBLE_ATTEMPTS if config.closed_loop else 0)
  for i in range(attempts):
    if len(records) >= config.poke_budget:
      break
    replanner.restore_space(len(records))
    fraction = len(records) / config.poke_budget
    n = len(records) + 1  # the poke being planned

    # 1. Observe: stop at the goal.
    if config.closed_loop:
      err = pose_error(observed, goal, config.symmetry)
      if err[0] <= tol_t and err[1] <= tol_r and camera.confirm_frames is not None and (
        near_tolerance_edge(err, config.tolerance, camera.noise, observed_frames)
      ):
        observed, err, observed_frames = second_look(observed, err, observed_frames, n)
      if err[0] <= tol_t and err[1] <= tol_r:
        break

    # 2. Plan, in the belief's CoM poses (the camera's point where the
    # belief's CoM has not moved from the prior's), with the belief the
    # pokes so far calibrate.
    settle_belief()
    replanner.size_sd = belief_size_sd()
    shift = scene.com_shift
    start_b = to_belief_frame(observed, shift)
    report("plan", fraction, f"planning poke {n}")
    t_plan = time.perf_counter()
    if config.closed_loop or first_plan is None:
      if plans:
        replanner.count_recompiles_from_now()
      p = replanner.plan(start_b, replanner.regions[0][0], max_impulse,
                         jax.random.fold_in(key, i), len(records))
      plans.append(p)
      plan_times.append(time.perf_counter() - t_plan)
      if first_plan is None:
        first_plan = p
    if config.closed_loop:
      p, j, pose_ref = plans[-1], 0, start_b
      for attempt in range(config.planner.replans):
        if first_poke(p) is not None:
          break
        # No poke found from here: other CEM samples (new keys) often find one.
        p = replanner.plan(start_b, replanner.regions[0][0], max_impulse,
                           jax.random.fold_in(key, 500 + 1000 * attempt + i), len(records))
        plans.append(p)
        plan_times.append(time.perf_counter() - t_plan)
      first = first_poke(p)  # a plan may lead with zero impulses (poses unchanged)
      j = first or 0
      if first is None:
        # The model puts the object at the goal already: no poke to execute
        # (a zero impulse would still drive the tool at 0.1 m/s into it).
        notes.append(
          f"poke {n}: the plan has no poke (k = 0: at the goal for the "
          "model, or nothing feasible in the region)"
        )
        break
    else:
      p, j = first_plan, i
      if j >= int(p.k):
        break
      pose_ref = to_belief_frame(to_seen_frame(p.poses[j], first_plan_shift), shift)

    # 3. A motion the arm can make: at the planned impulse first (a scaled-down
    # poke leaves the object short of the plan, so replanning comes first).
    report("motion", fraction, f"IK and Ruckig for poke {n}")
    t_motion = time.perf_counter()
    loss = contact_loss(estimates, config.estimates, obj)
    gain_used = slide_gain(estimates)
    gain = 1.0 / math.sqrt(gain_used)
    aimed = replanner.aim(p, j, len(records))
    motion, scale, reasons = motion_for(p, j, pose_ref, (aimed,), loss, gain)
    candidates, first_j, first_aimed = [p], j, aimed
    failed = (p, j)
    for attempt in range(config.planner.replans if config.closed_loop else 0):
      if motion is not None:
        break
      replanner.exclude(*failed, pose_ref)
      t_plan = time.perf_counter()
      # The first replan keeps the region (a new key), later ones narrow it.
      workspace, factor = replanner.regions[min(attempt, len(replanner.regions) - 1)]
      p = replanner.plan(start_b, workspace, factor * max_impulse,
                         jax.random.fold_in(key, 1000 * (attempt + 1) + i), len(records))
      plans.append(p)
      candidates.append(p)
      plan_times.append(time.perf_counter() - t_plan)
      jp = first_poke(p)
      if jp is None:
        continue
      failed = (p, jp)
      aimed = replanner.aim(p, jp, len(records))
      motion, scale, more = motion_for(p, jp, pose_ref, (aimed,), loss, gain)
      reasons += more
      if motion is not None:
        j = jp
    if motion is None:  # last resort: the first plan's poke, scaled down
      p, j, aimed = candidates[0], first_j, first_aimed
      motion, scale, more = motion_for(
        p, j, pose_ref, tuple(aimed * r for r in IMPULSE_RETRIES[1:]), loss, gain
      )
      reasons += more
    if motion is None:
      replanner.exclude(*failed, pose_ref)  # the next attempt plans without it too
    if len(candidates) > 1 and motion is not None and scale == aimed:
      notes.append(f"poke {n}: feasible after {len(candidates) - 1} replan(s)")

    # 4. Rehearse and correct.
    if motion is not None:
      predicted = predicted_pose(obj, p, j, pose_ref, scale)
      executed = ExecutedPoke(motion, np.asarray(p.points[j], float),
                              scale * np.asarray(p.impulses[j], float), float(p.u[j]), 1.0, ())
      if config.rehearsal.count > 0:
        if twin is None:
          # The controller's scene: its belief, with the tool contact it believes.
          twin = twin_of(sim, None if perfect else World(obj, scene.tool_solref))

        def plan_motion(candidate):
          better, _, more = motion_for(candidate, j, pose_ref, (1.0,), loss, gain)
          return better, more

        executed = rehearse_and_correct(
          twin, obj, p, j, pose_ref, scale, predicted, motion, config, plan_motion, notes, n
        )
        motion = executed.motion
    motion_time = time.perf_counter() - t_motion
    if motion is None:
      notes.append(f"poke {n} infeasible for the robot: {reasons[-1][:200]}")
      if config.closed_loop:
        continue
      break
    if scale != aimed:
      notes.append(f"poke {n}: impulse scaled by {scale / aimed:.2g} to be feasible")
    if aimed != 1.0:
      notes.append(f"poke {n}: aimed at {aimed * aimed:.2g} of its planned travel")
    point_body = np.asarray(p.points[j], float)
    impulse_body = scale * np.asarray(p.impulses[j], float)
    # What the arm was sent to do: the plan's poke, or the rehearsals' correction of it.
    command_point, command_impulse = executed.point, executed.impulse
    direction = rotation(float(pose_ref[2])) @ command_impulse / max(
      np.linalg.norm(command_impulse), 1e-12
    )
    # The tool moves along launch -> poke (not along the impulse, impact_model "rigid").
    tool_direction = motion.waypoints["poke"][:2] - motion.waypoints["launch"][:2]
    tool_direction = tool_direction / max(np.linalg.norm(tool_direction), 1e-12)
    normal_body = np.asarray(contour_point(obj, executed.u, 0.01)[1], float)
    lam = float(motion.solution.directional_mass)
    e_r_used = estimates.restitution  # the estimate this poke's tool speed was planned with

    # 5. Execute and wait for rest.
    report("execute", fraction, f"executing poke {n}")
    pose_before_obs = observed.copy()
    execution = execute_motion(sim, motion)
    if execution.abort:
      notes.append(f"poke {n} aborted: {execution.abort}; planned again")
      q_stop, _ = sim.robot_state()
      sim.hold(q_stop, ABORT_HOLD)
      observed, _ = sim.observe(sim.robot_state()[0])
      observed_frames = int(camera.rest_frames)
      continue
    # Before the budget's last poke, which nothing corrects, a longer look.
    last_next = config.closed_loop and config.poke_budget - n == 1
    frames = camera.final_rest_frames if last_next and camera.final_rest_frames else None
    observed, t_rest = sim.observe(motion.trajectory.q[-1], frames=frames)
    observed_frames = int(frames or camera.rest_frames)
    true_pose = sim.object_pose()

    # 6. Measure the impact; update the estimates.
    # The momentum change is MuJoCo's truth, kept for evaluation only.
    impact = measure_impact(sim, motion, execution, tool_direction, float(world.obj.mass), n)
    notes.extend(impact.notes)
    if impact.contact:
      estimates = with_contact_window(estimates, impact.duration)
      sample = restitution_sample(obj, config.impact_model, impact, command_point, normal_body,
                                  lam, pose_ref, direction, tool_direction)
      if sample is not None:
        estimates = with_restitution(estimates, sample, config.estimates)
    else:
      notes.append(f"poke {n}: the tool never touched the object")
    rot_before = rotation(float(pose_before_obs[2]))
    to_body = lambda v: rot_before.T @ v
    force = sim.tactile.trace(execution.t_start, sim.data.time)
    force_body = (
      np.column_stack([force[:, 0], force[:, 1:3] @ rot_before]) if len(force) else np.zeros((0, 3))
    )
    track = sim.camera.track(execution.t_start + motion.impact_time - 0.1, sim.data.time)
    err_true = pose_error(true_pose, goal, config.symmetry)
    contact_delay = impact.t_impact - (execution.t_start + motion.impact_time)
    planned_travel = float(np.linalg.norm(predicted[:2] - np.asarray(pose_ref, float)[:2]))
    tactile = float(np.linalg.norm(impact.impulse))
    # A belief that takes the identified mu_d explains the travel instead.
    if (
      config.closed_loop and config.estimates.slide_gain_update and estimates.slide_gains
      and not update_belief and impact.contact and planned_travel > 0 and tactile > 0
    ):
      # This poke's gain: observed over planned travel, for the impulse the
      # tool delivered (travel ~ J^2). The camera's noise weighs short pokes less.
      estimates = with_slide_gain(
        estimates,
        slide_gain_observation(
          float(np.linalg.norm(observed[:2] - pose_before_obs[:2])),
          planned_travel,
          tactile,
          float(np.linalg.norm(impulse_body)),
          displacement_noise,
        ),
      )
    if online is not None and impact.contact:
      # Calibrated before the next plan (settle_belief): none after the last.
      online.add(len(records), motion, pose_before_obs, observed.copy(), impact.impulse,
                 impact.tool_speed, impact.duration, displacement_noise, turn_noise,
                 replay_start(motion, execution, impact.t_impact), track, impact.t_impact,
                 float(camera.noise[1]))
    records.append(
      PokeRecord(
        index=len(records),
        planned_point=point_body,
        planned_impulse=impulse_body,
        reconstructed_impulse=to_body(impact.impulse),
        momentum_change=to_body(impact.momentum_change),
        table_impulse=to_body(impact.table_impulse),
        predicted_pose=to_seen_frame(predicted, shift),
        observed_pose=observed.copy(),
        true_pose=true_pose,
        pose_before=pose_before_obs,
        error=err_true,
        tool_speed=float(motion.solution.speed),
        measured_tool_speed=impact.tool_speed,
        directional_mass=lam,
        restitution_used=e_r_used,
        restitution_estimate=estimates.restitution,
        impact_error=execution.impact_error,
        plan_time=plan_times[-1] if config.closed_loop or i == 0 else 0.0,
        motion_time=motion_time,
        impulse_scale=scale,
        contact=impact.contact,
        t_start=execution.t_start,
        t_impact=impact.t_impact,
        t_rest=t_rest,
        force_trace=force_body,
        pose_track=track,
        contact_duration=impact.duration,
        contact_loss=loss,
        contact_segment=impact.segment,
        slide_gain=gain_used if config.estimates.slide_gain is not None else math.nan,
        rehearsal_gain=executed.gain,
        rehearsed_travel=executed.rehearsed_travel,
        rehearsal_miss=executed.rehearsal_miss,
        contact_delay=contact_delay if impact.contact else math.nan,
      )
    )

  # The last poke's evidence for the report: one replay per parameter, no
  # relinearising (nothing is planned with it).
  settle_belief(rounds=0)
  final_pose = sim.object_pose()
  final_error = pose_error(final_pose, goal, config.symmetry)
  success = bool(final_error[0] <= tol_t and final_error[1] <= tol_r)
  recompiled = replanner.recompiles()
  if recompiled > 0:
    notes.append(f"replanning recompiled the planner ({recompiled} traces)")
  report(
    "done",
    1.0,
    f"{len(records)} poke(s), final error {final_error[0] * 1e3:.1f} mm, {final_error[1]:.3f} rad",
  )
  log = None
  if records:
    try:
      log = poke_log(records, object_id, prior, config, estimates.restitution, estimate,
                     perfect)
    except LogError as error:
      notes.append(f"poke log rejected: {error}")
  timings = np.array(sim.timings, float) if sim.timings else np.zeros((0, 3))
  return EpisodeResult(
    pokes=records,
    plans=plans,
    start=start,
    goal=goal,
    initial_observed=initial_observed,
    final_pose=final_pose,
    final_error=final_error,
    success=success,
    violations=sim.violations,
    qp_timings=timings,
    sim_time=float(sim.data.time),
    wall_time=time.perf_counter() - wall0,
    loop_wall_time=sim.loop_wall,
    plan_times=plan_times,
    log=log,
    identification=estimate,
    notes=notes,
    perfect_knowledge=perfect,
    belief=obj,
  )
