"""The `jaxpoke` command. The only module that prints for people."""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax.numpy as jnp
import numpy as np

from jaxpoke import cli_demo, cli_identify, cli_plan
from jaxpoke.cli_args import parse_floats, parse_object
from jaxpoke.friction import slide
from jaxpoke.sweep import cli as sweep_cli


def cmd_slide(args) -> int:
  obj = parse_object(args.object)
  twist = parse_floats(args.twist, 3, "twist")
  if not all(np.isfinite(twist)):
    raise SystemExit("error: --twist must be finite")
  start = time.perf_counter()
  rest = np.asarray(slide(obj, jnp.asarray(twist), args.model)).tolist()
  elapsed = time.perf_counter() - start
  result = dict(object=args.object, model=args.model, twist=twist,
                rest_pose=dict(dx=rest[0], dy=rest[1], dtheta=rest[2]),
                units=dict(twist="m/s, m/s, rad/s (body frame)",
                           rest_pose="m, m, rad (start body frame)"),
                seconds=elapsed)
  if args.json:
    print(json.dumps(result, indent=2))
  else:
    print(f"{args.object}, {args.model} model, twist (vx, vy, omega) = "
          f"({twist[0]:g} m/s, {twist[1]:g} m/s, {twist[2]:g} rad/s)")
    print(f"  rest pose: dx = {rest[0] * 1e3:8.2f} mm   dy = {rest[1] * 1e3:8.2f} mm   "
          f"dtheta = {rest[2]:+.4f} rad   ({elapsed * 1e3:.0f} ms incl. compile)")
  return 0


def build_parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog="jaxpoke",
      description="Minimal-impact pokes to place objects on planar surfaces.")
  sub = parser.add_subparsers(dest="command", metavar="COMMAND")

  p = sub.add_parser("slide", help="rest pose of an object after a post-impact twist")
  p.add_argument("--object", default="box1",
                 help="preset (box1..box4, cylinder, prism) or a JSON object file")
  p.add_argument("--twist", required=True, help="vx,vy,omega [m/s, m/s, rad/s], body frame")
  p.add_argument("--model", default="coupled", choices=("energy", "coupled", "fast"))
  p.add_argument("--json", action="store_true", help="print JSON")
  p.set_defaults(run=cmd_slide)

  cli_plan.add_parser(sub)
  cli_identify.add_parser(sub)
  cli_demo.add_parser(sub)
  sweep_cli.add_parser(sub)
  return parser


def main(argv: list[str] | None = None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  if not getattr(args, "run", None):
    parser.print_help()
    return 0
  return args.run(args)


if __name__ == "__main__":
  sys.exit(main())
