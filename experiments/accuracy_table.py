"""Accuracy of poking episodes in MuJoCo, open and closed loop, per Table I object.

    python experiments/accuracy_table.py --modes closed --episodes 20 --out experiments/results
    python experiments/accuracy_table.py --workers 14 ...   # episodes in parallel

Writes <out>/accuracy_table_closed.json with --modes closed (accuracy_table_open.json
with --modes open, accuracy_table.json with both, the default); a --tag goes before
the .json.

Episode e of an object draws, from the seed (seed, e), a start and a goal
pose (0.15-0.25 m apart, rotation within +-0.8 rad) inside the Panda's poking
region, runs jaxpoke.sim.run_episode, and records the true final error, the pokes
used, planning time and limit violations. Reported beside the paper's
0.05 m / 0.2 rad and the closed-loop target 5 mm / 0.02 rad.

Starts are drawn at x 0.45-0.55 m, y -0.15-0.05 m; goals 0.35-0.7 m from the
base. The Panda pokes only some directions at each table point (the impulse
space, jaxpoke.robot.workspace_map.impulse_space: never towards its base beyond
0.45 m, hardly straight outward near it), so many such goals cannot be reached
by any poke sequence it can make. With --reachable (the default) a problem is
kept only when the episode's own planner, knowing the impulse space, plans it
within 1 mm / 0.01 rad from the true start; the JSON records how many draws
that took per object ("draws").
"""

import argparse
import dataclasses
import json
import os
import sys
import time
import zlib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # provenance

PAPER = (0.05, 0.2)
TARGET = (0.005, 0.02)


def draw_problem(rng):
  start = np.array([rng.uniform(0.45, 0.55), rng.uniform(-0.15, 0.05), rng.uniform(-0.3, 0.3)])
  for _ in range(100):
    d, a = rng.uniform(0.15, 0.25), rng.uniform(-0.6, 1.2)
    goal = np.array(
      [start[0] + d * np.cos(a), start[1] + d * np.sin(a), start[2] + rng.uniform(-0.8, 0.8)]
    )
    if 0.35 <= np.hypot(goal[0], goal[1]) <= 0.7:
      return start, goal
  return start, goal


def draw_reachable_problem(rng, obj, config, tries: int = 50):
  """(start, goal, draws) of the first drawn problem the episode's planner reaches."""
  import jax

  from jaxpoke.planning import plan
  from jaxpoke.sim.replanner import planner_options

  # Drawn without the closed loop's execution spread, last-poke margin, least
  # travel and restarts, so runs that differ only in them face the same
  # problems (those of the tables before any existed).
  options = planner_options(
    obj,
    dataclasses.replace(
      config,
      planner=dataclasses.replace(config.planner, execution_spread=None, restarts=1),
      last_poke=dataclasses.replace(config.last_poke, margin=None, travel=None),
    ),
  )
  for n in range(1, tries + 1):
    start, goal = draw_problem(rng)
    if bool(plan(obj, start, goal, key=jax.random.key(n), **options).reachable):
      return start, goal, n
  return start, goal, tries


def summarise(rows):
  t = np.array([r["error_m"] for r in rows])
  a = np.array([r["error_rad"] for r in rows])
  return dict(
    n=len(rows),
    translation_median=float(np.median(t)),
    translation_p90=float(np.percentile(t, 90)),
    rotation_median=float(np.median(a)),
    rotation_p90=float(np.percentile(a, 90)),
    pokes_mean=float(np.mean([r["pokes"] for r in rows])),
    plan_time_median=float(np.median([r["plan_time"] for r in rows])),
    success_target=float(np.mean((t <= TARGET[0]) & (a <= TARGET[1]))),
    success_paper=float(np.mean((t <= PAPER[0]) & (a <= PAPER[1]))),
    violations=int(sum(r["violations"] for r in rows)),
    draws_per_problem=float(np.mean([r.get("draws", 1) for r in rows])),
    real_time_factor_median=float(np.median([r["real_time_factor"] for r in rows])),
    qp_tick_p50_us_median=float(np.median([r["qp_tick_us"]["p50"] for r in rows])),
    qp_tick_p99_us_median=float(np.median([r["qp_tick_us"]["p99"] for r in rows])),
    velocity_violation_ticks=int(sum(r["velocity_ticks"] for r in rows)),
    **_identified_errors(rows),
  )


def _identified_errors(rows) -> dict:
  """Median |mu_d error|, |mass error|, |tool time constant error| (relative)
  and the CoM's error [mm] after the first, second and third poke, where identified."""
  out = {}
  for name in ("mu_d_error", "mass_error", "tool_time_constant_error", "com_shift_error_mm"):
    for k in range(3):
      values = [r[name][k] for r in rows if len(r.get(name, ())) > k and np.isfinite(r[name][k])]
      if values:
        out[f"{name}_after_{k + 1}_median"] = float(np.median(values))
        out[f"{name}_after_{k + 1}_n"] = len(values)
  return out


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--episodes", type=int, default=20)
  parser.add_argument("--out", default="experiments/results")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument(
    "--objects", nargs="+", default=["box1", "box2", "box3", "box4", "cylinder", "prism"]
  )
  parser.add_argument("--modes", nargs="+", default=["closed", "open"])
  parser.add_argument(
    "--time-budget", type=float, default=None, help="stop starting episodes after this many seconds"
  )
  parser.add_argument(
    "--impact-model",
    default="rigid",
    choices=["point", "rigid"],
    help="tool velocity from eq. (15) along the impulse, or from the "
    "object's inverse mass at the poke point (EpisodeConfig)",
  )
  parser.add_argument(
    "--tag", default="",
    help="writes accuracy_table_<mode><tag>.json for one mode, accuracy_table<tag>.json for both",
  )
  parser.add_argument(
    "--reachable",
    action=argparse.BooleanOptionalAction,
    default=True,
    help="keep only problems the planner reaches under the robot's impulse space",
  )
  parser.add_argument(
    "--workers",
    type=int,
    default=1,
    help="episodes run in this many processes at once (each single-threaded)",
  )
  parser.add_argument(
    "--config",
    default="{}",
    help="JSON of EpisodeConfig fields, groups nested (EpisodeConfig.from_dict), e.g. "
    "'{\"poke_budget\": 6, \"camera\": {\"rest_frames\": 24}}'",
  )
  parser.add_argument(
    "--draw-config",
    default=None,
    help="JSON of the EpisodeConfig fields the problems are drawn with (default: --config's); "
    "'{}' keeps the default problems when --config changes the planner",
  )
  parser.add_argument(
    "--mismatch",
    default=None,
    help="JSON of jaxpoke.sim.world.Mismatch fields ('{}': mu_d x U(0.7, 1.3), mass x "
    "U(0.85, 1.15), tool contact time constant x U(0.5, 1.5), the CoM up to 10 mm from the "
    "belief's, a box on its corners, 6 feet or a 5 x 5 grid): episode e's world is drawn around the Table I object from seed "
    "(seed, e, 1, crc32(object)), the same world for every --knowledge row; default: the "
    "Table I object itself",
  )
  parser.add_argument(
    "--knowledge",
    nargs="+",
    default=["perfect"],
    choices=["perfect", "prior", "online"],
    help="what the controller knows of the world: perfect (its belief is the world's object), "
    "prior (the Table I object, fixed; the slide gain adapts), online (the Table I object, "
    "mu_d, mass, tool contact, support spread and CoM identified before each poke and "
    "used); prior and online need --mismatch",
  )
  parser.add_argument(
    "--only",
    default=None,
    help="run only these episodes, 'OBJECT:EPISODE,...' (e.g. 'box3:12,box4:19'): "
    "problem e is the same as in the whole table",
  )
  args = parser.parse_args()
  def config_fields(text, flag):
    try:
      fields = json.loads(text)
    except json.JSONDecodeError as error:
      parser.error(f"{flag} must be a JSON object of EpisodeConfig fields: {error}")
    if not isinstance(fields, dict):
      parser.error(f"{flag} must be a JSON object of EpisodeConfig fields, got {text!r}")
    from jaxpoke.sim import EpisodeConfig

    try:
      EpisodeConfig.from_dict(fields)
    except (TypeError, ValueError) as error:
      parser.error(f"{flag}: {error}")
    return fields

  mismatch = None
  if args.mismatch is not None:
    from jaxpoke.sim.world import Mismatch

    try:
      mismatch = json.loads(args.mismatch)
      Mismatch(**mismatch)
    except (json.JSONDecodeError, TypeError, ValueError) as error:
      parser.error(f"--mismatch must be a JSON object of Mismatch fields: {error}")
    if not args.tag:
      args.tag = "_mismatch"
  elif set(args.knowledge) - {"perfect"}:
    parser.error("--knowledge prior/online needs --mismatch (a world that differs from the belief)")
  extra = config_fields(args.config, "--config")
  draw_extra = (
    extra if args.draw_config is None else config_fields(args.draw_config, "--draw-config")
  )

  t0 = time.perf_counter()
  # Episode by episode, so that a partial table covers every object and row alike.
  jobs = [(name, mode, e, knowledge) for e in range(args.episodes) for name in args.objects
          for mode in args.modes for knowledge in args.knowledge]
  if args.only:
    if not args.tag:
      parser.error("--only needs a --tag: a subset must not overwrite the whole table's JSON")
    try:
      wanted = {(o, int(e)) for o, e in (item.split(":") for item in args.only.split(","))}
    except ValueError:
      parser.error(f"--only must be 'OBJECT:EPISODE,...', got {args.only!r}")
    unknown = wanted - {(name, e) for name, _, e, _ in jobs}
    if unknown:
      parser.error(f"--only names episodes outside --objects / --episodes: {sorted(unknown)}")
    jobs = [job for job in jobs if (job[0], job[2]) in wanted]
  key_of = lambda job: "/".join(job[:2]) + (f"/{job[3]}" if mismatch is not None else "")
  raw = {key_of(job): [] for job in jobs}
  table = {}

  def collect(key, row):
    raw[key].append(row)
    raw[key].sort(key=lambda r: r["episode"])
    _write(args, table, raw, partial=True)
    print(
      f"{key:16s} episode {row['episode']:2d}: {row['error_m'] * 1e3:6.1f} mm "
      f"{row['error_rad']:.3f} rad, {row['pokes']} pokes, {row['wall']:.0f} s",
      flush=True,
    )

  settings = (args.seed, args.impact_model, args.reachable, extra, draw_extra, mismatch)
  if args.workers <= 1:
    for job in jobs:
      if args.time_budget and time.perf_counter() - t0 > args.time_budget:
        break
      collect(key_of(job), run_one(job, settings))
  else:
    import concurrent.futures as futures
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with futures.ProcessPoolExecutor(
      args.workers, mp_context=context, initializer=_single_threaded
    ) as pool:
      pending = {pool.submit(run_one, job, settings): job for job in jobs}
      for done in futures.as_completed(pending):
        job = pending[done]
        collect(key_of(job), done.result())
  for key, rows in raw.items():
    if not rows:
      continue
    table[key] = summarise(rows)
    s = table[key]
    print(
      f"{key:16s} n={s['n']:2d}  trans {s['translation_median'] * 1e3:6.1f}/"
      f"{s['translation_p90'] * 1e3:6.1f} mm  rot {s['rotation_median']:.3f}/"
      f"{s['rotation_p90']:.3f} rad  pokes {s['pokes_mean']:.1f}  "
      f"ok(5mm,0.02) {s['success_target']:.0%} ok(paper) {s['success_paper']:.0%}  "
      f"viol {s['violations']}",
      flush=True,
    )
  _write(args, table, {k: v for k, v in raw.items() if v}, partial=False)


def _single_threaded():
  # Parallel episodes: one core each (XLA's CPU thread pool would oversubscribe).
  os.environ["JAX_PLATFORMS"] = "cpu"
  os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
  ).strip()
  for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[name] = "1"


def run_one(job, settings) -> dict:
  """One episode: (object, mode, episode index, knowledge) -> its row. Problem
  e of an object is drawn from seed (seed, e), its world (with a mismatch)
  from (seed, e, 1, crc32(object)): the same in every mode and row and for any number of
  workers."""
  from jaxpoke import TABLE_I
  from jaxpoke.sim import EpisodeConfig, run_episode
  from jaxpoke.sim.world import DEFAULT_TOOL_TIME_CONSTANT, Mismatch, World, draw_world

  name, mode, e, knowledge = job
  seed, impact_model, reachable, extra, draw_extra, mismatch = settings
  rng = np.random.default_rng([seed, e])
  fields = {"closed_loop": mode == "closed", "impact_model": impact_model, **extra}
  # The episode identifies a belief online by default; the prior row keeps it fixed.
  online = knowledge == "online"
  fields["estimates"] = {**fields.get("estimates", {}), "identify": online,
                         "update_belief": online}
  config = EpisodeConfig.from_dict(fields)
  prior = TABLE_I[name]
  world = World(prior)
  if mismatch is not None:
    world = draw_world(prior, Mismatch(**mismatch),
                       np.random.default_rng([seed, e, 1, zlib.crc32(name.encode())]))
  belief = None if knowledge == "perfect" else prior
  draws = 1
  if reachable:
    drawn_with = EpisodeConfig.from_dict(
      {"closed_loop": mode == "closed", "impact_model": impact_model, **draw_extra}
    )
    start, goal, draws = draw_reachable_problem(rng, TABLE_I[name], drawn_with)
  else:
    start, goal = draw_problem(rng)
  res = run_episode(world, start, goal, config, belief=belief, seed=seed + e)
  v = res.violations
  true_mu = float(world.obj.mu_d)
  true_mass = float(world.obj.mass)
  identified = [float(r.mu_d_estimate) for r in res.pokes]
  masses = [float(r.mass_estimate) for r in res.pokes]
  tools = [float(r.tool_time_constant_estimate) for r in res.pokes]
  shift = np.asarray(world.obj.com_offset, float) - np.asarray(prior.com_offset, float)
  true_tool = (float(world.tool_solref[0]) if world.tool_solref is not None
               else DEFAULT_TOOL_TIME_CONSTANT)
  return dict(
    episode=e,
    knowledge="perfect knowledge" if res.perfect_knowledge else knowledge,
    world_mu_d_scale=true_mu / float(prior.mu_d),
    world_mass_scale=float(world.obj.mass) / float(prior.mass),
    world_com_offset_mm=1e3 * float(np.hypot(*(np.asarray(world.obj.com_offset)
                                                 - np.asarray(prior.com_offset)))),
    world_support_points=len(world.obj.support_points),
    mu_d_identified=identified,
    mu_d_se=[float(r.mu_d_se) for r in res.pokes],
    mu_d_error=[abs(m / true_mu - 1) for m in identified],
    mass_identified=masses,
    mass_se=[float(r.mass_se) for r in res.pokes],
    slide_size_sd=[float(r.slide_size_sd) for r in res.pokes],
    mass_error=[abs(m / true_mass - 1) for m in masses],
    world_tool_time_constant=true_tool,
    tool_time_constant_identified=tools,
    tool_time_constant_error=[abs(t / true_tool - 1) for t in tools],
    support_spread_identified=[float(r.support_spread_estimate) for r in res.pokes],
    com_shift_identified_mm=[[1e3 * float(c) for c in r.com_shift_estimate] for r in res.pokes],
    com_shift_error_mm=[1e3 * float(np.hypot(*(np.asarray(r.com_shift_estimate, float) - shift)))
                        for r in res.pokes],
    start=start.tolist(),
    goal=goal.tolist(),
    draws=draws,
    error_m=float(res.final_error[0]),
    error_rad=float(res.final_error[1]),
    pokes=len(res.pokes),
    plan_time=float(np.sum(res.plan_times)),
    violations=v.position + v.torque + v.velocity,
    velocity_ticks=v.velocity,
    notes=res.notes,
    wall=res.wall_time,
    sim=res.sim_time,
    real_time_factor=res.real_time_factor,
    # The control loop alone (physics, sensors, QP tracker), without planning
    # and motion generation between pokes.
    loop_wall=res.loop_wall_time,
    motion_time=float(sum(r.motion_time for r in res.pokes)),
    qp_tick_us=_tick_percentiles(res.qp_timings),
    violation_ticks=dataclasses.asdict(v),
    per_poke=[
      dict(
        planned_impulse=float(np.linalg.norm(r.planned_impulse)),
        reconstructed_impulse=float(np.linalg.norm(r.reconstructed_impulse)),
        momentum_change=float(np.linalg.norm(r.momentum_change)),
        travel_m=float(np.linalg.norm(r.true_pose[:2] - r.pose_before[:2])),
        predicted_minus_true_m=float(np.linalg.norm(r.predicted_pose[:2] - r.true_pose[:2])),
        predicted_minus_true_rad=float(
          abs(np.angle(np.exp(1j * (r.predicted_pose[2] - r.true_pose[2]))))
        ),
        turn_rad=float(abs(r.true_pose[2] - r.pose_before[2])),
        # Signed errors need the poses: before (observed), predicted, true.
        pose_before=[float(v) for v in r.pose_before],
        predicted_pose=[float(v) for v in r.predicted_pose],
        true_pose=[float(v) for v in r.true_pose],
        tool_speed=float(r.tool_speed),
        measured_tool_speed=float(r.measured_tool_speed),
        restitution_used=float(r.restitution_used),
        impulse_scale=float(r.impulse_scale),
        directional_mass=float(r.directional_mass),
        planned_point=[float(v) for v in r.planned_point],
        planned_impulse_body=[float(v) for v in r.planned_impulse],
        contact_duration_s=float(r.contact_duration),
        contact_loss=float(r.contact_loss),
        contact_segment=r.contact_segment,
        slide_gain=float(r.slide_gain),
        rehearsal_gain=float(r.rehearsal_gain),
        rehearsed_travel_m=[float(v) for v in r.rehearsed_travel],
        rehearsal_miss=[float(v) for v in r.rehearsal_miss],
        contact_delay_s=float(r.contact_delay),
        error_m=float(r.error[0]),
        error_rad=float(r.error[1]),
      )
      for r in res.pokes
    ],
  )


def _tick_percentiles(timings) -> dict:
  """QP tick (model + build + solve) p50 / p99 [us] of one episode."""
  ticks = np.asarray(timings, float).sum(axis=1) * 1e6 if len(timings) else np.zeros(1)
  return dict(p50=float(np.percentile(ticks, 50)), p99=float(np.percentile(ticks, 99)))


def output_name(modes, tag: str = "") -> str:
  """accuracy_table_closed.json and accuracy_table_open.json are the two tables a run of
  one mode writes; a run of both writes them in one file."""
  modes = list(dict.fromkeys(modes))
  return f"accuracy_table{'_' + modes[0] if len(modes) == 1 else ''}{tag}.json"


def mismatch_figure(path: str) -> str:
  """A PNG beside a mismatch table's JSON: per object and knowledge row, the
  share within 5 mm / 0.02 rad; and the identified mu_d's and mass's error
  after each poke (online row). Returns the PNG's path."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  with open(path) as f:
    d = json.load(f)
  rows = {}
  for key, episodes in d["episodes"].items():
    name, _, knowledge = key.split("/")
    rows.setdefault(knowledge, {})[name] = episodes
  objects = sorted({name for by in rows.values() for name in by})
  fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.6))
  width = 0.8 / max(len(rows), 1)
  for k, (knowledge, by) in enumerate(rows.items()):
    share = [np.mean([r["error_m"] <= TARGET[0] and r["error_rad"] <= TARGET[1]
                      for r in by.get(o, [])]) if by.get(o) else np.nan for o in objects]
    total = [r for o in objects for r in by.get(o, [])]
    hit = sum(r["error_m"] <= TARGET[0] and r["error_rad"] <= TARGET[1] for r in total)
    left.bar(np.arange(len(objects)) + (k - (len(rows) - 1) / 2) * width, share, width,
             label=f"{knowledge}: {hit} / {len(total)}")
  left.axhline(0.85, color="k", lw=0.8, ls="--", label="target 85%")
  left.set_xticks(np.arange(len(objects)), objects)
  left.set_ylim(0, 1.05)
  left.set_ylabel("within 5 mm / 0.02 rad")
  left.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=4, fontsize=8)
  left.set_title("closed loop, world drawn per episode")
  online = [r for by in rows.values() for episodes in by.values() for r in episodes
            if r.get("mu_d_error") and any(v is not None for v in r["mu_d_error"])]
  parts_of = (("mu_d_error", -0.25, "tab:blue"), ("mass_error", 0.0, "tab:orange"),
              ("tool_time_constant_error", 0.25, "tab:green"))
  for name, offset, colour in parts_of:
    after = [[100 * r[name][k] for r in online if len(r.get(name, ())) > k
              and r[name][k] is not None and np.isfinite(r[name][k])] for k in range(3)]
    keep = [k for k in range(3) if after[k]]
    if keep:
      parts = right.boxplot([after[k] for k in keep], positions=[k + 1 + offset for k in keep],
                            widths=0.2, showfliers=False, patch_artist=True)
      for box in parts["boxes"]:
        box.set_facecolor(colour)
      label = name.replace("_error", "").replace("tool_time_constant", "tool contact")
      right.plot([], [], color=colour, lw=6, label=label)
  right.set_xticks([1, 2, 3], ["1", "2", "3"])
  right.set_xlabel("pokes identified from")
  right.set_ylabel("|identified / world - 1| [%]")
  right.legend(fontsize=8)
  right.set_title("online identification")
  fig.tight_layout()
  png = os.path.splitext(path)[0] + ".png"
  fig.savefig(png, dpi=110)
  plt.close(fig)
  return png


def _write(args, table, raw, partial: bool):
  from provenance import describe, provenance

  os.makedirs(args.out, exist_ok=True)
  path = os.path.join(args.out, output_name(args.modes, args.tag))
  with open(path, "w") as f:
    json.dump(
      dict(
        provenance=provenance(),
        settings=vars(args),
        machine=describe(),
        partial=partial,
        paper=PAPER,
        target=TARGET,
        table=table,
        episodes=raw,
      ),
      f,
      indent=2,
    )
  if args.mismatch is not None and not partial:
    mismatch_figure(path)


if __name__ == "__main__":
  main()
