"""`jaxpoke demo`: one poking episode in MuJoCo, the project's main job (part of the CLI)."""

from __future__ import annotations

import json
import math

from jaxpoke import cli_args
from jaxpoke.cli_args import output_folder, parse_floats, parse_object
from jaxpoke.cli_progress import Status, log
from jaxpoke.cli_status import STATUSES, InputError
from jaxpoke.demo import (DEFAULT_GOAL, DEFAULT_START, DEFAULT_WORLD_MASS_SCALE,
                          DEFAULT_WORLD_MU_SCALE, run_demo, video_backend_error)

# What a stage's first message adds: the wait it starts is compilation, once a
# machine (later processes load the stored programs).
_FIRST_TIME = {
  "plan": " (a first run compiles the planners, about a minute on a CPU; later runs load them)",
  "motion": " (the first motion compiles the IK)",
}

LEGEND = """\
  J: impulse (x, y) [N s], planned and tactile, in the object's frame before the poke (x along
    its length); predicted, observed: the plan's and the camera's rest pose (x [m], y [m], th [rad])
  to goal, miss: the real (MuJoCo) rest pose from the goal and from the plan's rest pose [mm / rad]
  rehearsed: rehearsals in the controller's copy of the scene x the impulse scale they chose"""
LEGEND_MU = ("\n  mu_d, mass: the controller's estimates of the table's friction and the object's "
             "mass [kg] after the poke +- their std. errors")


def add_parser(sub) -> None:
  p = sub.add_parser(
    "demo", help="plan pokes and execute them with a simulated Panda in MuJoCo",
    description="One closed-loop episode: by default MuJoCo's world differs from what the "
    "controller believes (mu_d and mass scaled); the controller identifies mu_d online and "
    "reports it, while its slide gain adapts the impulses to what it observes.")
  p.add_argument("--object", default="box1",
                 help="the controller's belief: preset (box1..box4, cylinder, prism) or JSON file")
  p.add_argument("--start", default=None, help="x,y,theta [m, m, rad]; default 0.45,-0.1,0")
  p.add_argument("--goal", default=None, help="x,y,theta [m, m, rad]; default 0.6,0.1,0.8")
  p.add_argument("--seed", type=cli_args.seed, default=0, help="sensor-noise seed (>= 0)")
  p.add_argument(
    "--open-loop",
    action="store_true",
    help="execute the first plan without replanning from the camera",
  )
  p.add_argument("--pokes", type=cli_args.pokes, default=4, help="poke budget (>= 1)")
  p.add_argument("--perfect-knowledge", action="store_true",
                 help="MuJoCo simulates the belief's own object (no identification)")
  p.add_argument("--world-mu-scale", type=cli_args.scale, default=None,
                 help=f"the world's mu_d over the belief's (> 0; default {DEFAULT_WORLD_MU_SCALE})")
  p.add_argument("--world-mass-scale", type=cli_args.scale, default=None,
                 help="the world's mass (and inertia) over the belief's (> 0; default "
                 f"{DEFAULT_WORLD_MASS_SCALE})")
  p.add_argument("--out", default="out/demo",
                 help="output folder (footprints.png, poke_log.csv + sidecars, frames.npz); "
                 "those files are replaced")
  p.add_argument("--video", action="store_true",
                 help="save 30 Hz frames to frames.npz (needs an OpenGL backend, e.g. "
                 "MUJOCO_GL=egl)")
  p.add_argument("--json", action="store_true", help="print the result as JSON")
  p.set_defaults(run=run)


def _status_reporter(status: Status):
  seen = set()

  def progress(stage: str, fraction: float, message: str) -> None:
    extra = "" if stage in seen else _FIRST_TIME.get(stage, "")
    seen.add(stage)
    status.update(f"{message}{extra}", fraction, key=stage)

  return progress


def _vec(values, width: int, digits: int) -> str:
  return ",".join(f"{v:{width}.{digits}f}" for v in values)


def _print_table(args, result) -> None:
  identified = not result.perfect_knowledge
  head = (f"{'poke':>4}  {'planned J':>15}  {'measured J':>15}  {'predicted x,y,th':>20}  "
          f"{'observed x,y,th':>20}  {'to goal':>14}  {'miss':>14}  {'rehearsed':>10}")
  if identified:
    head += f"  {'mu_d':>14}  {'mass':>14}"
  print(head)
  for row in result.rows:
    line = (f"{row['poke']:>4}  {_vec(row['impulse'], 7, 4)}  "
            f"{_vec(row['impulse_measured'], 7, 4)}  {_vec(row['predicted'], 6, 3)}  "
            f"{_vec(row['observed'], 6, 3)}  "
            f"{row['to_goal_m'] * 1e3:6.1f} /{row['to_goal_rad']:6.3f}  "
            f"{row['miss_m'] * 1e3:6.1f} /{row['miss_rad']:6.3f}  "
            f"{row['rehearsals']:>4}x {row['rehearsal_gain']:5.3f}")
    if identified:
      for name in ("mu_d", "mass"):
        value, se = row.get(name), row.get(f"{name}_se")
        text = ("(no contact)" if value is None
                else f"{value:.3f}" + ("" if se is None else f" +- {se:.3f}"))
        line += f"  {text:>14}"
    print(line)
  print(LEGEND + (LEGEND_MU if identified else ""))


def _limits_line(result) -> str:
  v = dict(result.violations)
  relaxed = v.pop("relaxed", 0)
  exceeded = {k: n for k, n in v.items() if n}
  ticks = int(round(result.sim_time * 1000))
  text = ("limits: none exceeded (joint position, velocity, torque; robot-table and arm-object "
          "contacts)" if not exceeded else
          "limits EXCEEDED (ticks or steps): " + ", ".join(f"{k} {n}" for k, n in exceeded.items()))
  if relaxed:
    # Not a limit exceeded: the QP kept the torques feasible by softening rows.
    text += (f"; the QP tracker relaxed its torque-rate or collision rows on {relaxed} of "
             f"{ticks} ticks to stay feasible")
  return text


def run(args) -> int:
  start = parse_floats(args.start, 3, "start") if args.start else list(DEFAULT_START)
  goal = parse_floats(args.goal, 3, "goal") if args.goal else list(DEFAULT_GOAL)
  parse_object(args.object)
  scales_given = args.world_mu_scale is not None or args.world_mass_scale is not None
  if args.perfect_knowledge and scales_given:
    raise InputError("--perfect-knowledge runs in the belief's own world: drop "
                     "--world-mu-scale / --world-mass-scale, or drop --perfect-knowledge")
  mu_scale = DEFAULT_WORLD_MU_SCALE if args.world_mu_scale is None else args.world_mu_scale
  mass_scale = (DEFAULT_WORLD_MASS_SCALE if args.world_mass_scale is None
                else args.world_mass_scale)
  output_folder(args.out, "--out")
  if args.video:
    # Checked before the episode, not after minutes of it.
    why = video_backend_error()
    if why:
      raise InputError(f"--video needs an OpenGL backend (set MUJOCO_GL=egl or osmesa), and "
                       f"none works here: {why}")
  mode = "open loop" if args.open_loop else "closed loop"
  if not args.json:
    print(f"{args.object}, {mode}, {args.pokes}-poke budget: start "
          f"({', '.join(f'{v:g}' for v in start)}) -> goal ({', '.join(f'{v:g}' for v in goal)})")
  with Status(enabled=not args.quiet) as status:
    try:
      result = run_demo(
        object=args.object,
        start=start,
        goal=goal,
        seed=args.seed,
        closed_loop=not args.open_loop,
        out_dir=args.out,
        progress=_status_reporter(status),
        video=args.video,
        poke_budget=args.pokes,
        perfect_knowledge=args.perfect_knowledge,
        world_mu_scale=mu_scale,
        world_mass_scale=mass_scale,
      )
    except ValueError as e:
      raise InputError(str(e)) from None
  translation, rotation = result.final_error
  state = "ok" if result.success else "not_within_tolerance"
  tol_t, tol_r = result.tolerance
  if args.json:
    finite = lambda v: v if math.isfinite(v) else None
    print(
      json.dumps(
        dict(
          status=state,
          object=args.object,
          start=start,
          goal=goal,
          closed_loop=not args.open_loop,
          poke_budget=args.pokes,
          perfect_knowledge=result.perfect_knowledge,
          world=result.world or None,
          mu_d_true=result.mu_d_true,
          mu_d_prior=result.mu_d_prior,
          mu_d_final=finite(result.mu_d_final),
          mass_true=result.mass_true,
          mass_prior=result.mass_prior,
          mass_final=finite(result.mass_final),
          tool_time_constant_final=finite(result.tool_time_constant_final),
          pokes=result.rows,
          final_error_m=float(translation),
          final_error_rad=float(rotation),
          tolerance=[tol_t, tol_r],
          success=bool(result.success),
          wall_time_s=result.wall_time,
          sim_time_s=result.sim_time,
          plot=result.plot_path,
          log=result.log_path,
          video=result.video,
          violations=result.violations,
          notes=result.notes,
        ),
        indent=2,
        default=float,
      )
    )
    return STATUSES[state]
  if result.world:
    print(f"world: {result.world}; the controller identifies mu_d, mass, its tool contact, the "
          "support and the CoM online and plans with them")
  else:
    print("perfect knowledge: MuJoCo simulates the controller's own object")
  _print_table(args, result)
  verdict = "within" if result.success else "NOT within"
  print(f"final: {translation * 1e3:.1f} mm, {rotation:.3f} rad from the goal ({verdict} the "
        f"tolerance of {tol_t * 1e3:g} mm / {tol_r:g} rad)")
  if not result.perfect_knowledge:
    last = result.rows[-1] if result.rows else {}
    for name, unit in (("mu_d", ""), ("mass", " kg")):
      final, se = getattr(result, f"{name}_final"), last.get(f"{name}_se")
      true, prior = getattr(result, f"{name}_true"), getattr(result, f"{name}_prior")
      print(f"{name}: identified {final:.3f}" + (f" +- {se:.3f}" if se else "") + f"{unit}, "
            f"the world's {true:.3f}{unit} ({100 * (final / true - 1):+.1f}%), the belief's "
            f"prior {prior:.3f}{unit}")
    if math.isfinite(result.tool_time_constant_final):
      from jaxpoke.sim.world import DEFAULT_TOOL_TIME_CONSTANT  # the scene: loaded by the demo
      print(f"tool contact: identified time constant {result.tool_time_constant_final * 1e3:.1f} "
            f"ms, the belief's prior {DEFAULT_TOOL_TIME_CONSTANT * 1e3:g} ms (the contact's "
            "softness, which sets e_r)")
    if math.isfinite(result.support_spread_final):
      print(f"support: identified spread {result.support_spread_final:.2f} of the belief's "
            "support points about the centre (1: as believed)")
    if math.isfinite(result.com_shift_final[0]):
      found, true = (1e3 * math.hypot(*v) for v in (result.com_shift_final, result.com_shift_true))
      print(f"CoM: identified {found:.1f} mm from the camera's point, the world's {true:.1f} mm")
  episode = result.episode
  if episode is not None:
    # Where the wall time went: the 1 kHz loop against the work between pokes
    # (the first demo in a process also compiles the planner there).
    loop = episode.loop_wall_time
    planning = float(sum(episode.plan_times))
    motion = float(sum(p.motion_time for p in episode.pokes))
    print(
      f"time: wall {result.wall_time:.1f} s for {result.sim_time:.1f} s simulated; control loop "
      f"{loop:.1f} s ({result.sim_time / max(loop, 1e-9):.1f}x real time), planning "
      f"{planning:.1f} s, IK, trajectories and rehearsals {motion:.1f} s"
    )
  print(_limits_line(result))
  print(f"figure: {result.plot_path}")
  if result.log_path:
    print(f"poke log: {result.log_path}")
  if args.video:
    print(f"video: {result.video}")
  for note in result.notes:
    print(f"note: {note}")
  log.debug(f"demo rows: {result.rows}")
  return STATUSES[state]
