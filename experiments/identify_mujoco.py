"""Identification against C MuJoCo: mu_d and the support spread over support layouts, and e_r.

Part 1 (issue 4, validation). Boxes of Table I's sizes and masses with random
mu_d, slid in C MuJoCo (elliptic cone, `jaxpoke.synthetic.synthetic_logs`
engine="mujoco": each poke a 2 ms force at the poke point), on several
support layouts: the box geom's own 4 corners, and spherical feet at other
points (`synthetic.support_mjcf`): 4 feet inside the corners, 3 feet, 4 feet
at the edge midpoints, 6 feet, and 4 feet under an off-centre CoM. Each log
has 10 pokes, 2 mm / 0.01 rad pose noise, 10% corrupted and 10% missed rows.
The guess of every object knows its mass, inertia, CoM and the layout's
pattern, at the nominal spread SPREAD_GUESS; the fit (`identify_batch`,
fit=("mu_d", "support")) finds mu_d and the spread s (truth: the feet's
spread over SPREAD_GUESS). Reported: median and p90 relative errors per
layout and overall, and the same logs without noise (model mismatch alone).

Part 2 (e_r). The Panda of `jaxpoke.sim.episode` strikes a Table I box in C
MuJoCo at 1 kHz (`experiments/fig6_restitution.py`'s strike through the CoM
along the box's x axis, here arriving decelerating as `run_episode` plans
it; 6 start poses, 0.35 and 0.55 m/s). Each strike is a log row: tool
velocity before contact (encoders), directional mass, tactile impulse and
force trace (100 Hz), rest poses (camera). The scene's e_r is eq. (33) with
the tool's impulse measured in MuJoCo (the object's momentum change minus
the table's friction impulse over the contact; equal to the integrated tool
force), what an instantaneous impact would leave; also reported: the
literal momentum-at-contact-end e_r and the rest-pose e_r (what eq. 15 and
a straight slide need to reach the true rest pose). Estimates: eq. (33) on
the tactile impulse, and `jaxpoke.identify` on each strike's row with the
impulse withheld (tool velocity only, mu_d known, fit e_r), with the
contact delay from its force trace and without; per box, a fit of mu_d
and e_r with every other impulse withheld.

Run time (seed 0, this 2-core CPU shared with other jobs, load average
5-7): 270 s in all; part 1's 960 MuJoCo pokes (noisy and clean logs)
110 s (36 s on a quieter CPU), each batched fit ~10 s of compilation and
0.2 s of run; part 2's 22 strike attempts 120 s (3-5 s a strike when quiet).

  python experiments/identify_mujoco.py --out experiments/results
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from provenance import provenance

# Support patterns in units of the footprint's half extents (L/2, W/2),
# about the geometric centre; "corners" is the box geom itself.
PATTERNS = {
  "corners": np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]], float),
  "feet4": np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]], float),
  "feet3": np.array([[1, 0], [-1, 1], [-1, -1]], float),
  "diamond": np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], float),
  "feet6": np.array([[1, -1], [1, 1], [0, 1], [-1, 1], [-1, -1], [0, -1]], float),
  "com_offset": np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]], float),
}
LAYOUTS = tuple(PATTERNS)
SPREAD_RANGE = (0.5, 0.95)  # true spread of the feet, of the half extents
SPREAD_GUESS = 0.75  # the guess's spread (the corners' truth is 1)
MU_RANGE = (0.2, 0.5)
# CoM offset of the "com_offset" layout, up to this share of the half extents.
COM_OFFSET_SHARE = 0.3
NOISE = dict(noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.1, missed_frac=0.1)
CLEAN = dict(noise_xy=0.0, noise_theta=0.0, corrupt_frac=0.0, missed_frac=0.0)
# The targets: median relative error over objects from 10 pokes.
TARGETS = {"mu_d": 0.02, "support": 0.05, "e_r": 0.05}


def make_objects(layout: str, n: int, rng: np.random.Generator):
  """n (truth, guess, true spread parameter) triples of one layout."""
  from jaxpoke import TABLE_I, box

  out = []
  for _ in range(n):
    base = TABLE_I[f"box{rng.integers(1, 5)}"]
    size = np.asarray(base.size, float)
    half = size[:2] / 2
    mu = rng.uniform(*MU_RANGE)
    spread = 1.0 if layout == "corners" else rng.uniform(*SPREAD_RANGE)
    share = COM_OFFSET_SHARE if layout == "com_offset" else 0.0
    offset = rng.uniform(-share, share, 2) * half
    pattern = PATTERNS[layout] * half
    common = dict(mass=float(base.mass), size=size, com_offset=offset)
    truth = box(mu_d=mu, support=pattern * spread - offset, **common)
    guess = box(mu_d=0.3, support=pattern * SPREAD_GUESS - offset, **common)
    out.append((truth, guess, spread / SPREAD_GUESS))
  return out


def make_logs(layout: str, objects, n_pokes: int, seed: int, noise: dict, timestep: float):
  """One MuJoCo-made log per object (engine="mujoco"; corners: the box geom, else feet)."""
  from jaxpoke.synthetic import synthetic_logs

  contacts = "shape" if layout == "corners" else "support"
  return [
    synthetic_logs(
      [truth],
      n_pokes,
      seed + i,
      engine="mujoco",
      mujoco_contacts=contacts,
      mujoco_timestep=timestep,
      object_ids=[f"{layout}{i}"],
      **noise,
    )[0]
    for i, (truth, _, _) in enumerate(objects)
  ]


def mujoco_load_shares(truth, timestep: float, twist, duration: float = 0.03) -> np.ndarray:
  """(P,) normal-load shares of the feet in MuJoCo, averaged over the first `duration` of a slide.

  The coupled model shares the load as an elastic bed would
  (`objects.balanced_weights`, shifted by load transfer); MuJoCo does so at
  rest, but while the object moves it shares the load of redundant contacts
  by its own rule (the diagnostic for the support errors of the diamond and
  6-feet layouts).
  """
  import mujoco

  from jaxpoke.sim.free_object import FreeObjectSim
  from jaxpoke.synthetic import support_mjcf

  sim = FreeObjectSim(support_mjcf(truth, timestep))
  sim.place((0.0, 0.0, 0.0))
  m, d = sim.model, sim.data
  d.qvel[[0, 1, 5]] = twist  # at theta = 0 the body and world axes agree
  feet = {m.geom(f"foot{i}").id: i for i in range(len(np.asarray(truth.support_points)))}
  load, wrench = np.zeros(len(feet)), np.zeros(6)
  for _ in range(int(round(duration / timestep))):
    mujoco.mj_step(m, d)
    for c in range(d.ncon):
      mujoco.mj_contactForce(m, d, c, wrench)
      foot = feet.get(d.contact[c].geom1, feet.get(d.contact[c].geom2))
      if foot is not None:
        load[foot] += wrench[0]
  return load / load.sum()


def _errors(estimate, truth) -> dict:
  """Median, p90 of |relative error| and the signed mean (bias)."""
  rel = np.asarray(estimate, float) / np.asarray(truth, float) - 1
  return {
    "median": float(np.median(np.abs(rel))),
    "p90": float(np.percentile(np.abs(rel), 90)),
    "bias": float(np.mean(rel)),
    "n": int(rel.size),
  }


def fit_layouts(items: dict, contact_delay: float | None) -> dict:
  """identify_batch over every layout, one call per support-point count (one structure each).

  items: layout -> (objects, logs); returns layout -> (batched Identification, the
  layout's slice of it, timing dict of its call).
  """
  from jaxpoke.identify import identify_batch

  groups: dict = {}
  for layout in items:
    groups.setdefault(len(PATTERNS[layout]), []).append(layout)
  out = {}
  for layouts in groups.values():
    guesses = [g for lay in layouts for _, g, _ in items[lay][0]]
    logs = [lg for lay in layouts for lg in items[lay][1]]
    result, timing = identify_batch(
      guesses, logs, fit=("mu_d", "support"), contact_delay=contact_delay, return_timing=True
    )
    start = 0
    for lay in layouts:
      n = len(items[lay][0])
      out[lay] = (result, slice(start, start + n), timing)
      start += n
  return out


def part1(args) -> dict:
  """MuJoCo-made logs over the support layouts; errors per layout and overall."""
  from jaxpoke.sim.free_object import IMPULSE_DURATION

  rng = np.random.default_rng(args.seed)
  objects, logs, clean, loads = {}, {}, {}, {}
  t = time.perf_counter()
  for k, layout in enumerate(args.layouts):
    objects[layout] = make_objects(layout, args.objects_per_layout, rng)
    seed = args.seed + 1000 * (k + 1)
    logs[layout] = make_logs(layout, objects[layout], args.pokes, seed, NOISE, args.timestep)
    clean[layout] = make_logs(layout, objects[layout], args.pokes, seed, CLEAN, args.timestep)
    if layout != "corners":  # the box geom has no feet
      truth = objects[layout][0][0]
      loads[layout] = {"model_at_rest": np.asarray(truth.support_weights).tolist()} | {
        name: mujoco_load_shares(truth, args.timestep, twist).tolist()
        for name, twist in (
          ("mujoco_spin_6rad_s", (0.0, 0.0, 6.0)),
          ("mujoco_slide_1m_s_x", (1.0, 0.0, 0.0)),
        )
      }
  make_s = time.perf_counter() - t
  print(
    f"part 1: {sum(len(v) for v in objects.values())} objects x {args.pokes} pokes made in "
    f"C MuJoCo (dt {args.timestep:g} s, twice: noisy and clean) in {make_s:.0f} s"
  )
  # The pokes are forces held IMPULSE_DURATION: their centroid is half of it late.
  settings = {"delay": IMPULSE_DURATION / 2, "impulsive": None}
  fits = {}
  for name, delay in settings.items():
    for which, source in (("noisy", logs), ("clean", clean)):
      items = {lay: (objects[lay], source[lay]) for lay in args.layouts}
      fits[name, which] = fit_layouts(items, delay)
  report = {}
  for name in settings:
    report[name] = {}
    for which in ("noisy", "clean"):
      per_layout = {}
      all_mu, all_s, all_mu_true, all_s_true = [], [], [], []
      for lay in args.layouts:
        result, rows_of, timing = fits[name, which][lay]
        mu_true = np.array([float(tr.mu_d) for tr, _, _ in objects[lay]])
        s_true = np.array([sp for _, _, sp in objects[lay]])
        mu_hat, s_hat = result.mu_d[rows_of], result.support_spread[rows_of]
        per_layout[lay] = {
          "mu_d": _errors(mu_hat, mu_true),
          "support": _errors(s_hat, s_true),
          "converged": float(np.mean(result.converged[rows_of])),
          "mu_d_rel_err": (mu_hat / mu_true - 1).tolist(),
          "support_rel_err": (s_hat / s_true - 1).tolist(),
          "compile_s": timing["compile_s"],
          "run_s": timing["run_s"],
        }
        all_mu += [mu_hat]
        all_s += [s_hat]
        all_mu_true += [mu_true]
        all_s_true += [s_true]
      cat = np.concatenate
      report[name][which] = {
        "layouts": per_layout,
        "overall": {
          "mu_d": _errors(cat(all_mu), cat(all_mu_true)),
          "support": _errors(cat(all_s), cat(all_s_true)),
        },
      }
  report["settings"] = {
    "delay": f"contact_delay = {IMPULSE_DURATION / 2} s (the 2 ms force's centroid)",
    "impulsive": "contact_delay None (paper's impulse)",
  }
  report["load_shares_first_object"] = loads
  report["log_making_s"] = make_s
  return report


# --------------------------------------------------------------------------
# Part 2: robot-scene pokes and e_r.


def robot_poke(obj, pose, speed: float, seed: int, decelerate: bool = True) -> dict:
  """One Panda strike of `obj` resting at `pose` (x, y, theta), through its CoM along its +x axis.

  The motion of `fig6_restitution.one_poke` (QP tracker, Ruckig, the tool at
  the centre of the -x face, eq. (15) speed for `speed` at a nominal lambda
  of 2 kg); with `decelerate`, the tool reaches the impact decelerating at
  the episode's IMPACT_DECELERATION x mu_d g, as `run_episode` plans it, so
  that it falls behind the sliding object. Runs until the object rests.

  Returns a dict: the log row (pose_before / pose_after observed by the
  camera, contact_point, impulse and force_trace from the 100 Hz tactile
  sensor, tool_velocity (encoders, J dq before contact) and
  directional_mass, body frame at the observed start) and the scene's truth
  (object velocity right after the last contact, contact time, true poses).
  """
  from jaxpoke.control import Reference, tracking_planning_limits
  from jaxpoke.robot import (
    Q_HOME,
    JointState,
    directional_mass,
    impulse_from_speed,
    plan_poke_motion,
    tool_pose,
    translational_jacobian,
  )
  from jaxpoke.robot.model import TOOL_TIP_RADIUS
  from jaxpoke.objects import GRAVITY
  from jaxpoke.sim.config import EpisodeConfig
  from jaxpoke.sim.episode_sim import TOOL_EXEMPT, EpisodeSim
  from jaxpoke.sim.poke_motion import IMPACT_DECELERATION, default_poke_height
  from jaxpoke.sim.scene import DT

  pose = np.asarray(pose, float)
  mass = float(obj.mass)
  sim = EpisodeSim(obj, pose, EpisodeConfig(), np.random.default_rng(seed))
  observed_before, _ = sim.observe(Q_HOME)
  c, s = np.cos(pose[2]), np.sin(pose[2])
  u = np.array([c, s, 0.0])
  back = float(np.asarray(obj.size)[0]) / 2 + TOOL_TIP_RADIUS
  target = np.array([pose[0] - back * c, pose[1] - back * s, default_poke_height(obj)])
  impulse = impulse_from_speed(speed, mass, 2.0, 0.0)
  deceleration = IMPACT_DECELERATION * float(obj.mu_d) * GRAVITY if decelerate else 0.0
  motion = plan_poke_motion(
    JointState(Q_HOME),
    tool_pose(Q_HOME).position[:2],
    target,
    u,
    impulse,
    mass,
    0.0,
    0.31,
    limits=tracking_planning_limits(),
    impact_deceleration=deceleration,
  )
  traj = motion.trajectory
  labels = [seg.label for seg in motion.segments]
  # Per tick: time, object twist, tool force and table force on the object (world).
  before, ticks = None, []
  for k in range(len(traj.t)):
    if not sim.contact_times:
      before = sim.robot_state()
    exempt = TOOL_EXEMPT if labels[traj.segment[k]] in ("poke", "brake") else frozenset()
    sim.tick(Reference(traj.q[k], traj.dq[k], traj.ddq[k]), exempt)
    tool_force = sim.tactile.contact_force(sim.data)[:2]
    ticks.append((sim.data.time, sim.object_twist(), tool_force, sim._table_force()[:2]))
  if not sim.contact_times:
    raise ValueError(f"the tool never touched the object (speed {speed} m/s)")
  t_end = sim.data.time
  if sim.contact_times[-1] >= t_end - 0.5 * DT:
    raise ValueError("the tool still touched the object when its motion ended (a push)")
  observed_after, _ = sim.observe(traj.q[-1])
  if sim.contact_times[-1] > t_end:
    raise ValueError("the tool touched the object again while holding still")
  t0, t1 = sim.contact_times[0], sim.contact_times[-1]
  q, dq = before
  tool_world = (translational_jacobian(q) @ dq)[:2]
  lam = directional_mass(q, u)
  window = [k for k, tick in enumerate(ticks) if t0 - 0.5 * DT <= tick[0] <= t1 + 0.5 * DT]
  after = ticks[window[-1] + 1][1]  # the first tick without contact
  # The two sides of Newton's law over the contact window (first to last touch):
  # the object's momentum change minus the table's friction impulse, and the
  # tool's force integrated at 1 kHz, both the tool's impulse.
  # The table's friction in the step to `after` counts too (after is the end of that step).
  table_impulse = sum(ticks[k][3] for k in window + [window[-1] + 1]) * DT
  tool_impulse_force = sum(ticks[k][2] for k in window) * DT
  # Body frame of the observed start pose, as a log has it.
  cb, sb = np.cos(observed_before[2]), np.sin(observed_before[2])
  to_body = lambda v: np.array([cb * v[0] + sb * v[1], -sb * v[0] + cb * v[1]])
  trace = sim.tactile.trace(t0 - 2 * DT, t1 + DT)
  force_body = np.column_stack([trace[:, 0] - t0, [to_body(f[1:3]) for f in trace]])
  return dict(
    pose_before=observed_before,
    pose_after=observed_after,
    true_after=sim.object_pose(),
    contact_point=np.array([-float(np.asarray(obj.size)[0]) / 2, 0.0]),
    impulse=to_body(sim.tactile.impulse(t0 - 2 * DT, t1 + DT)[:2]),
    force_trace=force_body,
    tool_velocity=to_body(tool_world),
    directional_mass=float(lam),
    object_velocity_after=to_body(after[:2]),
    spin_after=float(after[2]),
    table_impulse=to_body(table_impulse),
    tool_impulse_from_force=to_body(tool_impulse_force),
    contact_time=float(t1 - t0 + DT),
    contact_ticks=len(window),
    tool_speed=float(tool_world @ u[:2]),
  )


def strike_delay(force_trace: np.ndarray, period: float) -> float:
  """[s] Contact onset -> centroid of the force, from a tactile trace (t, fx, fy).

  The trace's time origin is the contact onset (a robot has it from the
  1 kHz joint-torque jump); each sample is the mean force over the `period`
  before its stamp (`sim.sensors.TactileSensor`), so its impulse sits at the
  window's middle, or, for the window that holds the onset, at the middle of
  the part after it.
  """
  t, force = force_trace[:, 0], np.hypot(force_trace[:, 1], force_trace[:, 2])
  centre = np.where(t - period < 0, np.maximum(t, 0) / 2, t - period / 2)
  return float(np.sum(centre * force) / np.sum(force))


# Start poses of the strikes (x [m], y [m], theta [rad]) and speeds [m/s]:
# different arm configurations (directional masses 5-10 kg) and impacts.
STRIKE_POSES = (
  (0.55, 0.0, 0.0),
  (0.5, -0.05, 0.2),
  (0.52, 0.06, -0.2),
  (0.58, 0.03, 0.1),
  (0.5, 0.04, -0.1),
  (0.54, -0.06, 0.25),
)
STRIKE_SPEEDS = (0.35, 0.55)


def robot_rows(obj, n: int, seed: int) -> tuple[list, list]:
  """n strikes of obj (poses and speeds in turn); (rows, notes on the infeasible ones)."""
  rows, notes = [], []
  for k in range(n):
    pose, speed = STRIKE_POSES[k % len(STRIKE_POSES)], STRIKE_SPEEDS[k % len(STRIKE_SPEEDS)]
    try:
      row = robot_poke(obj, pose, speed, seed + k)
    except ValueError as error:
      notes.append(f"pose {pose}, {speed} m/s: {str(error)[:160]}")
      continue
    rows.append(dict(row, speed=speed, pose=np.asarray(pose, float)))
  return rows, notes


def robot_log(name: str, rows: list, withhold=None):
  """The strikes as a PokeLog; `withhold` (N,) bool drops those rows' impulses (no force sensor)."""
  from jaxpoke.logs import PokeLog

  get = lambda key: np.array([r[key] for r in rows], float)
  impulse = get("impulse")
  if withhold is not None:
    impulse[np.asarray(withhold)] = np.nan
  return PokeLog.from_arrays(
    object_id=[name] * len(rows),
    pose_before=get("pose_before"),
    contact_point=get("contact_point"),
    pose_after=get("pose_after"),
    impulse=impulse,
    tool_velocity=get("tool_velocity"),
    directional_mass=get("directional_mass"),
    timestamp=np.arange(len(rows), dtype=float),
    force_trace=[r["force_trace"] for r in rows],
    meta={"source": "experiments/identify_mujoco.py robot_poke (jaxpoke.sim.episode scene)"},
  )


def _identify_e_r(obj, log, fit, delay) -> dict:
  from jaxpoke.identify import identify

  try:
    r = identify(obj, log, fit=fit, contact_delay=delay)
  except ValueError as error:
    return {"error": str(error)[:200]}
  return {
    "e_r": float(r.e_r),
    "e_r_se": float(r.e_r_se),
    "mu_d": float(r.mu_d),
    "converged": bool(r.converged),
  }


def part2(args) -> dict:
  """Robot-scene strikes of Table I boxes; e_r identified against the scene's own.

  Per strike: the scene's e_r (eq. 33 with the tool's impulse from the
  object's momentum change and the table's friction impulse, MuJoCo state),
  the literal momentum-at-contact-end e_r, the rest-pose e_r (what eq. 15
  and a slide need to reach the true rest pose), eq. (33) on the tactile
  impulse, and `identify` on the strike's row with its impulse withheld
  (tool velocity and directional mass only, mu_d known, fit e_r), with and
  without the contact delay of its force trace. Per box: `identify` on the
  box's strikes with every other impulse withheld, fitting mu_d and e_r.
  """
  from jaxpoke import TABLE_I
  from jaxpoke.identify import closed_form_estimates, restitution_closed_form
  from jaxpoke.sim.sensors import TACTILE_RATE

  strikes, boxes = [], {}
  t = time.perf_counter()
  for b, name in enumerate(args.robot_boxes):
    obj = TABLE_I[name]
    m, mu = float(obj.mass), float(obj.mu_d)
    t_box = time.perf_counter()
    rows, notes = robot_rows(obj, args.robot_pokes, args.seed + 100 * b)
    boxes[name] = {"n_strikes": len(rows), "strike_s": time.perf_counter() - t_box, "notes": notes}
    if not rows:
      continue
    delays = np.array([strike_delay(r["force_trace"], 1 / TACTILE_RATE) for r in rows])
    eq33 = closed_form_estimates(obj, robot_log(name, rows))["e_r"]
    for i, r in enumerate(rows):
      lam, tool, after = r["directional_mass"], r["tool_speed"], r["object_velocity_after"][0]
      # The tool's impulse along the strike: what an instantaneous impact leaves.
      tool_impulse = m * after - r["table_impulse"][0]
      travel = float(np.hypot(*(r["true_after"][:2] - r["pose"][:2])))
      one = robot_log(name, [r], [True])
      strike = {
        "box": name,
        "speed": r["speed"],
        "pose": r["pose"].tolist(),
        "tool_speed": tool,
        "directional_mass": lam,
        "contact_time": r["contact_time"],
        "contact_delay": float(delays[i]),
        "table_over_tool_impulse": -r["table_impulse"][0] / tool_impulse,
        "table_impulse_over_mu_m_g_T": -r["table_impulse"][0] / (mu * m * 9.81 * r["contact_time"]),
        "tool_impulse_by_force_rel_diff": r["tool_impulse_from_force"][0] / tool_impulse - 1,
        "e_r_true": float(restitution_closed_form(tool_impulse / m, tool, m, lam)),
        "e_r_after_contact": float(restitution_closed_form(after, tool, m, lam)),
        "e_r_rest_pose": float(
          restitution_closed_form(np.sqrt(2 * 9.81 * mu * travel), tool, m, lam)
        ),
        "e_r_eq33_tactile": float(eq33[i]),
        "e_r_identify": _identify_e_r(obj, one, ("e_r",), delays[i]).get("e_r", np.nan),
        "e_r_identify_impulsive": _identify_e_r(obj, one, ("e_r",), None).get("e_r", np.nan),
      }
      strikes.append(strike)
    truth = [s_["e_r_true"] for s_ in strikes if s_["box"] == name]
    mixed = robot_log(name, rows, np.arange(len(rows)) % 2 == 1)
    boxes[name]["mixed_fit"] = _identify_e_r(obj, mixed, ("mu_d", "e_r"), delays)
    boxes[name]["e_r_true_mean"] = float(np.mean(truth))
    if "e_r" in boxes[name]["mixed_fit"]:
      boxes[name]["mixed_fit"]["rel_err_vs_mean"] = (
        boxes[name]["mixed_fit"]["e_r"] / np.mean(truth) - 1
      )
    mine = [s_ for s_ in strikes if s_["box"] == name]
    print(f"part 2: {name}: {len(rows)} strikes in {boxes[name]['strike_s']:.0f} s")
    for s_ in mine:
      print(
        f"   V {s_['tool_speed']:.2f} m/s lambda {s_['directional_mass']:.1f} kg contact "
        f"{1e3 * s_['contact_time']:.0f} ms (delay {1e3 * s_['contact_delay']:.1f} ms, table "
        f"{100 * s_['table_over_tool_impulse']:.0f}% of the impulse) | e_r scene "
        f"{s_['e_r_true']:.3f}, at contact end {s_['e_r_after_contact']:.3f}, rest-pose "
        f"{s_['e_r_rest_pose']:.3f} | eq. 33 tactile {s_['e_r_eq33_tactile']:.3f}, identify "
        f"{s_['e_r_identify']:.3f} (impulsive {s_['e_r_identify_impulsive']:.3f})"
      )
    f = boxes[name]["mixed_fit"]
    print(
      f"   mixed fit (mu_d, e_r): {f.get('e_r', float('nan')):.3f} against the mean "
      f"{np.mean(truth):.3f}; mu_d {f.get('mu_d', float('nan')):.3f} (true {mu})"
    )
  summary = {}
  get = lambda key: np.array([s_[key] for s_ in strikes], float)
  if strikes:
    truth = get("e_r_true")
    for key in (
      "e_r_eq33_tactile",
      "e_r_identify",
      "e_r_identify_impulsive",
      "e_r_rest_pose",
      "e_r_after_contact",
    ):
      summary[key] = _errors(get(key), truth) | {
        "one_plus_e_r": _errors(1 + get(key), 1 + truth),
        "abs_median": float(np.median(np.abs(get(key) - truth))),
      }
    summary["e_r_identify_vs_rest_pose_e_r"] = _errors(
      get("e_r_identify_impulsive"), get("e_r_rest_pose")
    )
  print(
    "part 2, over strikes: relative error of e_r against the scene's "
    "(median / p90 / bias [%]; in 1 + e_r: median [%])"
  )
  for key, e in summary.items():
    extra = f"; 1 + e_r {100 * e['one_plus_e_r']['median']:.1f}" if "one_plus_e_r" in e else ""
    print(
      f"   {key:32} {100 * e['median']:.1f} / {100 * e['p90']:.1f} / {100 * e['bias']:+.1f}{extra}"
    )
  return {"strikes": strikes, "boxes": boxes, "summary": summary, "run_s": time.perf_counter() - t}


# --------------------------------------------------------------------------
# Report.


def _print_part1(report: dict) -> None:
  for name in ("delay", "impulsive"):
    print(f"\npart 1, {report['settings'][name]}; noisy logs (clean logs in brackets)")
    print(
      "layout     |  n | mu_d median / p90 / bias [%]  [clean] | support median / p90 / bias [%]"
      "  [clean]"
    )
    noisy, clean = report[name]["noisy"], report[name]["clean"]
    for lay in list(noisy["layouts"]) + ["overall"]:
      a = noisy["overall"] if lay == "overall" else noisy["layouts"][lay]
      c = clean["overall"] if lay == "overall" else clean["layouts"][lay]
      f = lambda e, k: (
        f"{100 * e[k]['median']:.2f} / {100 * e[k]['p90']:.2f} / {100 * e[k]['bias']:+.2f}"
      )
      print(
        f"{lay:10} | {a['mu_d']['n']:2} | {f(a, 'mu_d'):18} [{100 * c['mu_d']['median']:.2f}] | "
        f"{f(a, 'support'):20} [{100 * c['support']['median']:.2f}]"
      )
  print(
    "\nnormal-load shares of the feet (first object of each layout): model at rest | "
    "MuJoCo spinning at 6 rad/s | MuJoCo sliding at 1 m/s along x"
  )
  for lay, shares in report["load_shares_first_object"].items():
    print(f"{lay:10} | " + " | ".join(" ".join(f"{w:.2f}" for w in v) for v in shares.values()))


def _plot(report: dict, path: str) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  part1 = report["part1"]["delay"]["noisy"]["layouts"]
  layouts = list(part1)
  fig, axes = plt.subplots(1, 3, figsize=(14, 4))
  for ax, key, target, title in (
    (axes[0], "mu_d_rel_err", TARGETS["mu_d"], "mu_d"),
    (axes[1], "support_rel_err", TARGETS["support"], "support spread"),
  ):
    for i, lay in enumerate(layouts):
      err = 100 * np.asarray(part1[lay][key])
      ax.plot(np.full(err.size, i) + np.linspace(-0.2, 0.2, err.size), err, "o", ms=4, alpha=0.7)
      ax.plot([i - 0.3, i + 0.3], [np.median(np.abs(err))] * 2, "k-", lw=2)
    ax.axhspan(
      -100 * target, 100 * target, color="g", alpha=0.1, label=f"target +-{100 * target:g}%"
    )
    ax.set_xticks(range(len(layouts)), layouts, rotation=30)
    ax.set_ylabel(f"{title} relative error [%]")
    ax.set_title(f"{title}: MuJoCo logs, 10 pokes (bar: median |err|)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
  ax = axes[2]
  strikes = report.get("part2", {}).get("strikes", [])
  if strikes:
    truth = np.array([s_["e_r_true"] for s_ in strikes])
    for key, marker, label in (
      ("e_r_eq33_tactile", "o", "eq. 33, tactile impulse"),
      ("e_r_identify", "^", "identify (tool velocity, mu_d known, contact delay)"),
      ("e_r_identify_impulsive", "v", "identify, impulsive model"),
      ("e_r_rest_pose", "D", "rest-pose e_r (eq. 15 + slide)"),
      ("e_r_after_contact", "x", "momentum at contact end"),
    ):
      ax.plot(truth, [s_[key] for s_ in strikes], marker, ms=5, alpha=0.8, label=label)
    lim = [min(-0.3, truth.min()), max(0.7, truth.max())]
    ax.plot(lim, lim, "k-", lw=0.8)
    ax.fill_between(lim, np.array(lim) * 0.95, np.array(lim) * 1.05, color="g", alpha=0.15)
    ax.set_xlabel("scene e_r (eq. 33, tool impulse from MuJoCo momentum)")
    ax.set_ylabel("estimate")
    ax.set_title("robot scene: e_r per strike")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
  fig.tight_layout()
  fig.savefig(path, dpi=120)


def main():
  parser = argparse.ArgumentParser(
    description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
  )
  parser.add_argument("--out", default="experiments/results")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--layouts", nargs="+", default=list(LAYOUTS), choices=LAYOUTS)
  parser.add_argument("--objects-per-layout", type=int, default=8)
  parser.add_argument("--pokes", type=int, default=10)
  parser.add_argument(
    "--timestep",
    type=float,
    default=1e-4,
    help="MuJoCo timestep [s] (physics notes: <= 1e-4 for ground truth)",
  )
  parser.add_argument("--robot-boxes", nargs="*", default=["box1", "box2", "box3", "box4"])
  parser.add_argument("--robot-pokes", type=int, default=6, help="strikes per box")
  args = parser.parse_args()

  import jax

  t0 = time.perf_counter()
  report = {
    "provenance": provenance(),
    "args": vars(args),
    "machine": {"cores": os.cpu_count(), "jax": jax.__version__, "backend": jax.default_backend()},
    "targets": TARGETS,
    "noise": NOISE,
  }
  report["part1"] = part1(args)
  _print_part1(report["part1"])
  if args.robot_boxes:
    report["part2"] = part2(args)
  report["run_s"] = time.perf_counter() - t0
  os.makedirs(args.out, exist_ok=True)
  with open(os.path.join(args.out, "identify_mujoco.json"), "w") as f:
    json.dump(report, f, indent=1)
  _plot(report, os.path.join(args.out, "identify_mujoco.png"))
  print(f"\ntotal {report['run_s']:.0f} s; wrote {args.out}/identify_mujoco.json and .png")


if __name__ == "__main__":
  main()
