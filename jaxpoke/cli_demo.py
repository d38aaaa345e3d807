"""`jaxpoke demo`: one poking episode in MuJoCo, the project's main job (part of the CLI)."""

from __future__ import annotations

import json
import sys
import time

from jaxpoke.cli_args import parse_floats
from jaxpoke.demo import DEFAULT_GOAL, DEFAULT_START, run_demo


def add_parser(sub) -> None:
  p = sub.add_parser("demo", help="plan pokes and execute them with a simulated Panda in MuJoCo")
  p.add_argument("--object", default="box1", help="preset (box1..box4, cylinder, prism) or JSON")
  p.add_argument("--start", default=None, help="x,y,theta [m, m, rad]; default 0.45,-0.1,0")
  p.add_argument("--goal", default=None, help="x,y,theta [m, m, rad]; default 0.6,0.1,0.8")
  p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
  p.add_argument(
    "--open-loop",
    action="store_true",
    help="execute the first plan without replanning from the camera",
  )
  p.add_argument("--pokes", type=int, default=4, help="poke budget")
  p.add_argument("--out", default="out/demo", help="output folder (PNG, poke log, frames)")
  p.add_argument("--video", action="store_true", help="render frames (needs a GL backend)")
  p.add_argument("--json", action="store_true", help="print the result as JSON")
  p.set_defaults(run=run)


class _Progress:
  """One status line on a terminal, plain lines elsewhere (logs, CI)."""

  def __init__(self, stream=sys.stderr):
    self.stream = stream
    self.tty = stream.isatty()
    self.start = time.perf_counter()
    self.last_stage = None

  def __call__(self, stage: str, fraction: float, message: str) -> None:
    elapsed = time.perf_counter() - self.start
    bar = "#" * int(20 * fraction) + "." * (20 - int(20 * fraction))
    line = f"[{bar}] {100 * fraction:3.0f}% {elapsed:6.1f} s  {stage:8s} {message}"
    if self.tty:
      self.stream.write("\r" + line[:110].ljust(110))
      if stage == "done":
        self.stream.write("\n")
    elif stage != self.last_stage or stage == "done":
      self.stream.write(line + "\n")
    self.stream.flush()
    self.last_stage = stage


def run(args) -> int:
  start = parse_floats(args.start, 3, "start") if args.start else list(DEFAULT_START)
  goal = parse_floats(args.goal, 3, "goal") if args.goal else list(DEFAULT_GOAL)
  try:
    result = run_demo(
      object=args.object,
      start=start,
      goal=goal,
      seed=args.seed,
      closed_loop=not args.open_loop,
      out_dir=args.out,
      progress=_Progress(),
      video=args.video,
      poke_budget=args.pokes,
    )
  except ValueError as e:
    raise SystemExit(f"error: {e}")
  translation, rotation = result.final_error
  if args.json:
    print(
      json.dumps(
        dict(
          object=args.object,
          start=start,
          goal=goal,
          closed_loop=not args.open_loop,
          pokes=result.rows,
          final_error_m=float(translation),
          final_error_rad=float(rotation),
          success=bool(result.success),
          wall_time_s=result.wall_time,
          sim_time_s=result.sim_time,
          plot=result.plot_path,
          log=result.log_path,
          video=result.video,
          video_note=result.video_note,
          violations=result.violations,
          notes=result.notes,
        ),
        indent=2,
        default=float,
      )
    )
    return 0
  mode = "open loop" if args.open_loop else "closed loop"
  print(
    f"\n{args.object}, {mode}: start ({', '.join(f'{v:g}' for v in start)}) -> goal "
    f"({', '.join(f'{v:g}' for v in goal)})"
  )
  # rehearsed: rehearsals in the scene's copy, and the impulse scale they chose.
  print(
    f"{'poke':>4} {'planned impulse [N s]':>22} {'measured [N s]':>18} "
    f"{'predicted x,y,th':>24} {'observed x,y,th':>24} {'error mm / rad':>16} "
    f"{'rehearsed':>10}"
  )
  for row in result.rows:
    imp, meas = row["impulse"], row["impulse_measured"]
    pred, obs = row["predicted"], row["observed"]
    print(
      f"{row['poke']:>4} {imp[0]:10.4f},{imp[1]:10.4f} {meas[0]:8.4f},{meas[1]:8.4f} "
      f"{pred[0]:7.3f},{pred[1]:7.3f},{pred[2]:7.3f} {obs[0]:7.3f},{obs[1]:7.3f},{obs[2]:7.3f}"
      f" {row['error_m'] * 1e3:8.1f} / {row['error_rad']:.3f}"
      f" {row['rehearsals']:>3}x {row['rehearsal_gain']:5.3f}"
    )
  verdict = "within tolerance" if result.success else "NOT within tolerance"
  print(
    f"final error {translation * 1e3:.1f} mm, {rotation:.3f} rad ({verdict}); "
    f"wall {result.wall_time:.1f} s for {result.sim_time:.1f} s simulated"
  )
  episode = result.episode
  if episode is not None:
    # Where the wall time went: the 1 kHz loop against the work between pokes
    # (the first demo in a fresh process also compiles the planner there).
    loop = episode.loop_wall_time
    planning = float(sum(episode.plan_times))
    motion = float(sum(p.motion_time for p in episode.pokes))
    print(
      f"control loop {loop:.1f} s ({result.sim_time / max(loop, 1e-9):.1f}x real time), "
      f"planning {planning:.1f} s, IK, trajectories and rehearsals {motion:.1f} s"
    )
  limits = {k: v for k, v in result.violations.items() if v}
  print("limit violations: " + (", ".join(f"{k} {v}" for k, v in limits.items()) or "none"))
  print(f"figure: {result.plot_path}")
  if result.log_path:
    print(f"poke log: {result.log_path}")
  if args.video:
    print(f"video: {result.video or result.video_note}")
  for note in result.notes:
    print(f"note: {note}")
  return 0
