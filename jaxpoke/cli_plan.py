"""`jaxpoke plan`: the fewest pokes to a goal pose (part of the CLI)."""

from __future__ import annotations

import json
import time

import jax
import numpy as np

from jaxpoke import cli_args
from jaxpoke.cli_args import output_file, parse_floats, parse_object
from jaxpoke.cli_progress import Status, log
from jaxpoke.cli_status import STATUSES, InputError
from jaxpoke.planning import plan, plot_plan

# [m] A summed constraint violation below this is float32 round-off of a
# plan that ends on a constraint's edge (the solver converges onto it from
# either side), not a violation: a micrometre is a thousandth of the
# workspace margin. Plan.reachable counts any violation > 0.
VIOLATION_ROUNDOFF = 1e-6


def add_parser(sub) -> None:
  p = sub.add_parser("plan", help="plan the fewest pokes that slide an object to a goal pose")
  p.add_argument("--object", default="box1", help="preset or JSON object file")
  p.add_argument("--start", default="0.45,-0.1,0", help="x,y,theta [m, m, rad] world")
  p.add_argument("--goal", required=True, help="x,y,theta [m, m, rad] world")
  p.add_argument("--max-pokes", type=cli_args.pokes, default=4, help="most pokes (>= 1)")
  p.add_argument("--method", default="hybrid", choices=("hybrid", "cem", "gradient", "random"))
  p.add_argument("--model", default="fast", choices=("fast", "coupled", "energy"))
  p.add_argument("--seed", type=cli_args.seed, default=0, help="planner seed (>= 0)")
  p.add_argument("--json", action="store_true", help="print JSON")
  p.add_argument("--plot", default=None, help="write a PNG of the planned footprints")
  p.add_argument(
      "--robot", action="store_true",
      help="plan as `jaxpoke demo` does: within the Panda's impulse space at the poke height "
      "(where and along which directions it pokes how hard), the episode's cone fraction "
      "and solver budget, with its restarts (EpisodeConfig.planner.restarts) on every plan (the "
      "episode restarts only a plan whose first search misses)")
  p.set_defaults(run=run)


def verdict(result) -> tuple[bool, str]:
  """(reachable, message): the plan's, with round-off violations (VIOLATION_ROUNDOFF) met."""
  violation = float(result.violation)
  t, r = float(result.translation_error), float(result.rotation_error)
  tol_t, tol_r = (float(v) for v in np.asarray(result.tolerance))
  if bool(result.reachable) or not (0 < violation <= VIOLATION_ROUNDOFF
                                    and t <= tol_t and r <= tol_r):
    return bool(result.reachable), result.message
  return True, (f"goal reached within {tol_t * 1e3:g} mm / {tol_r:g} rad: {int(result.k)} "
                f"poke(s) end {t * 1e3:.2f} mm and {r:.4f} rad from the goal; every constraint "
                f"met to {violation * 1e9:.0f} nm (round-off)")


def run(args) -> int:
  obj = parse_object(args.object)
  start = parse_floats(args.start, 3, "start")
  goal = parse_floats(args.goal, 3, "goal")
  if args.plot:
    output_file(args.plot, "--plot")
  key = jax.random.PRNGKey(args.seed)
  options = dict(max_pokes=args.max_pokes, method=args.method, model=args.model)
  began = time.perf_counter()
  with Status(enabled=not args.quiet) as status:
    try:
      if args.robot:
        # MuJoCo, Pinocchio and the controller load only for --robot.
        from jaxpoke.sim.config import EpisodeConfig, PlannerConfig
        from jaxpoke.sim.replanner import planner_options

        status.update("the Panda's impulse space (IK tables: minutes once, then cached)")
        planner = PlannerConfig(method=args.method, model=args.model, execution_spread=None)
        options = planner_options(obj, EpisodeConfig(max_pokes=args.max_pokes, planner=planner))
      status.update("planning (a first plan in a process traces and compiles the planner)")
      result = plan(obj, np.array(start), np.array(goal), key=key, **options)
      jax.block_until_ready(result.cost)
    except ValueError as e:
      raise InputError(str(e)) from None
    first = time.perf_counter() - began
    # A second call of the same shapes is what a replanning loop pays.
    status.update("timing a second plan")
    began = time.perf_counter()
    jax.block_until_ready(plan(obj, np.array(start), np.array(goal), key=key, **options).cost)
    solve = time.perf_counter() - began
  log.debug(f"first plan {first:.2f} s (with tracing and compilation), second {solve:.4f} s")
  k = int(result.k)
  reachable, message = verdict(result)
  state = "ok" if reachable else "unreachable"
  out = dict(
      status=state, object=args.object, start=start, goal=goal, method=args.method,
      model=args.model, robot=bool(args.robot),
      k=k, points=np.asarray(result.points)[:k].tolist(),
      impulses=np.asarray(result.impulses)[:k].tolist(),
      poses=np.asarray(result.poses)[:k + 1].tolist(),
      cost=float(result.cost), translation_error=float(result.translation_error),
      rotation_error=float(result.rotation_error), violation_m=float(result.violation),
      reachable=reachable, message=message, solve_seconds=solve, first_call_seconds=first,
      units=dict(points="m, body frame", impulses="N s, body frame",
                 poses="m, m, rad world, before each poke and at rest",
                 violation_m="m, summed over the pokes"))
  if args.plot:
    plot_plan(obj, result, np.array(goal), args.plot)
    out["plot"] = args.plot
  if args.json:
    print(json.dumps(out, indent=2))
    return STATUSES[state]
  print(f"{args.object}: {k} poke{'s' if k != 1 else ''} from ({start[0]:g}, {start[1]:g}, "
        f"{start[2]:g}) to ({goal[0]:g}, {goal[1]:g}, {goal[2]:g}), {args.method} / {args.model}")
  print(f"  {'poke':>4} {'point x,y [mm]':>18} {'impulse x,y [N s]':>20} {'rest x,y [mm]':>18} "
        f"{'theta [rad]':>11}")
  for i in range(k):
    p, j, r = out["points"][i], out["impulses"][i], out["poses"][i + 1]
    print(f"  {i + 1:>4} {p[0] * 1e3:8.1f},{p[1] * 1e3:8.1f} {j[0]:9.4f},{j[1]:9.4f}  "
          f"{r[0] * 1e3:8.1f},{r[1] * 1e3:8.1f} {r[2]:11.4f}")
  print(f"  {'REACHABLE' if reachable else 'NOT REACHABLE'}: {message}")
  print(f"  solve {solve * 1e3:.1f} ms (first call with compilation {first:.1f} s)")
  if args.plot:
    print(f"  figure: {args.plot}")
  return STATUSES[state]
