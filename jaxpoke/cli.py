"""The `jaxpoke` command. The only module that prints for people.

Each subcommand's `run(args)` returns an exit status (`jaxpoke.cli_status`)
and raises `CliError` for a refusal; `jaxpoke.cli_run.execute` turns
refusals, Ctrl-C and file-system errors into one line on stderr (and a JSON
status with --json).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import jax.numpy as jnp
import numpy as np

import jaxpoke
from jaxpoke import cli_cache, cli_demo, cli_identify, cli_plan
from jaxpoke.cli_args import join_negative_vectors, parse_floats, parse_object
from jaxpoke.cli_run import add_common, execute
from jaxpoke.cli_status import BAD_INPUT, EPILOG, OK, STATUSES
from jaxpoke.friction import slide
from jaxpoke.sweep import cli as sweep_cli


def cmd_slide(args) -> int:
  obj = parse_object(args.object)
  twist = parse_floats(args.twist, 3, "twist")
  start = time.perf_counter()
  rest = np.asarray(slide(obj, jnp.asarray(twist), args.model)).tolist()
  elapsed = time.perf_counter() - start
  finite = all(math.isfinite(v) for v in rest)
  status = "ok" if finite else "non_finite"
  result = dict(status=status, object=args.object, model=args.model, twist=twist,
                rest_pose=dict(dx=rest[0], dy=rest[1], dtheta=rest[2]) if finite else None,
                units=dict(twist="m/s, m/s, rad/s (body frame)",
                           rest_pose="m, m, rad (start body frame)"),
                seconds=elapsed)
  if not finite:
    result["message"] = (f"the {args.model} model gave a non-finite rest pose {rest} for this "
                         "twist; is it in m/s and rad/s?")
  if args.json:
    print(json.dumps(result, indent=2))
    return STATUSES[status]
  print(f"{args.object}, {args.model} model, twist (vx, vy, omega) = "
        f"({twist[0]:g} m/s, {twist[1]:g} m/s, {twist[2]:g} rad/s)")
  if not finite:
    print(f"  {result['message']}")
    return STATUSES[status]
  print(f"  rest pose: dx = {rest[0] * 1e3:8.2f} mm   dy = {rest[1] * 1e3:8.2f} mm   "
        f"dtheta = {rest[2]:+.4f} rad   ({elapsed * 1e3:.0f} ms incl. compile)")
  return OK


def build_parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog="jaxpoke", epilog=EPILOG,
      description="Minimal-impact pokes to place objects on planar surfaces.")
  parser.add_argument("--version", action="version", version=f"jaxpoke {jaxpoke.__version__}")
  sub = parser.add_subparsers(dest="command", metavar="COMMAND")

  p = sub.add_parser("slide", help="rest pose of an object after a post-impact twist")
  p.add_argument("--object", default="box1",
                 help="preset (box1..box4, cylinder, prism) or a JSON object file")
  p.add_argument("--twist", required=True,
                 help="vx,vy,omega [m/s, m/s, rad/s], body frame (e.g. --twist -1,0,3)")
  p.add_argument("--model", default="coupled", choices=("energy", "coupled", "fast"))
  p.add_argument("--json", action="store_true", help="print JSON")
  p.set_defaults(run=cmd_slide)

  cli_plan.add_parser(sub)
  cli_identify.add_parser(sub)
  cli_demo.add_parser(sub)
  sweep_cli.add_parser(sub)
  cli_cache.add_parser(sub)
  for subparser in sub.choices.values():
    add_common(subparser)
  return parser


def main(argv: list[str] | None = None) -> int:
  argv = join_negative_vectors(list(sys.argv[1:] if argv is None else argv))
  parser = build_parser()
  args = parser.parse_args(argv)
  if not getattr(args, "run", None):
    parser.print_help(sys.stderr)
    return BAD_INPUT
  return execute(args)


if __name__ == "__main__":
  sys.exit(main())
