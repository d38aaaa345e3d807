"""`jaxpoke sweep CONFIG [--out DIR]`: the command, and its progress bar.

jaxpoke/cli.py wires it with `add_parser(subparsers)`; the parser's default
`run` is `run(args)`. This module is the only
part of the sweep that prints (to stderr, so that stdout stays for --json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax

from jaxpoke.sweep.config import ConfigError, load_config
from jaxpoke.sweep.runner import init_distributed, run_sweep


def add_parser(subparsers) -> argparse.ArgumentParser:
  """Adds the `sweep` subcommand to an argparse subparsers object."""
  p = subparsers.add_parser(
      "sweep", help="sharded, resumable parameter sweeps",
      description="Run (or resume) the sweep a TOML config describes; one Parquet file per "
                  "chunk under OUT/data. See `python -c 'import jaxpoke.sweep; "
                  "help(jaxpoke.sweep)'` for the config format and the multi-host recipe.")
  p.add_argument("config", metavar="CONFIG", help="TOML sweep config")
  p.add_argument("--out", default=None,
                 help="output directory (default: sweep_<config name> beside the config)")
  p.add_argument("--devices", type=int, default=None,
                 help="use the first N local devices (default: all)")
  p.add_argument("--max-chunks", type=int, default=None,
                 help="stop after N chunks (resume by running again)")
  p.add_argument("--max-rows", type=int, default=None,
                 help="stop before exceeding N rows in this run")
  p.add_argument("--overwrite", action="store_true",
                 help="replace a different sweep found in --out")
  p.add_argument("--no-progress", action="store_true", help="no progress bar")
  p.add_argument("--json", action="store_true", help="print the final status as JSON")
  p.set_defaults(run=run)
  return p


def _duration(seconds: float) -> str:
  seconds = int(round(seconds))
  h, rest = divmod(seconds, 3600)
  m, s = divmod(rest, 60)
  return f"{h}:{m:02d}:{s:02d}"


class ProgressBar:
  """A one-line bar with rate and ETA on a stream; call it with a ChunkDone."""

  def __init__(self, stream=None, width: int = 30):
    self.stream = sys.stderr if stream is None else stream
    self.width = width
    self.begin = time.perf_counter()

  def __call__(self, report) -> None:
    frac = report.done / max(report.total, 1)
    filled = int(round(self.width * frac))
    run_s = max(report.seconds - report.compile_seconds, 1e-9)
    eta = run_s / report.done * (report.total - report.done)
    line = (f"\r[{'#' * filled}{'.' * (self.width - filled)}] {report.done}/{report.total} "
            f"chunks {100 * frac:5.1f}%  {report.rate:,.0f} cases/s  "
            f"compile {report.compile_seconds:.1f} s  ETA {_duration(eta)}")
    self.stream.write(line)
    if report.done == report.total:
      self.stream.write("\n")
    self.stream.flush()


def run(args) -> int:
  """Runs the `sweep` subcommand; returns the exit status."""
  try:
    process_index, process_count = init_distributed()
  except (ValueError, RuntimeError) as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  try:
    cfg = load_config(args.config)
  except ConfigError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  out = args.out
  if out is None:
    stem = os.path.splitext(os.path.basename(args.config))[0]
    out = os.path.join(os.path.dirname(os.path.abspath(args.config)), f"sweep_{stem}")
  devices = jax.local_devices()
  if args.devices is not None:
    if not 1 <= args.devices <= len(devices):
      print(f"error: --devices must be in 1..{len(devices)}, got {args.devices}", file=sys.stderr)
      return 2
    devices = devices[:args.devices]
  if not args.no_progress:
    print(f"sweep {args.config}: task {cfg.task}, model {cfg.model}, {cfg.num_cases:,} cases "
          f"in {cfg.num_chunks:,} chunks of {cfg.chunk_size:,}, {len(devices)} "
          f"{devices[0].platform} device(s), process {process_index}/{process_count} -> {out}",
          file=sys.stderr)
  try:
    status = run_sweep(cfg, out, devices=devices, max_chunks=args.max_chunks,
                       max_rows=args.max_rows,
                       progress=None if args.no_progress else ProgressBar(),
                       process_index=process_index, process_count=process_count,
                       overwrite=args.overwrite)
  except ValueError as e:
    print(f"error: {e}", file=sys.stderr)
    return 2
  if args.json:
    print(json.dumps(status.__dict__, indent=1))
  elif not args.no_progress:
    state = "complete" if status.complete else f"{status.remaining} chunk(s) to go"
    print(f"wrote {len(status.written)} chunk(s), {status.rows_written:,} rows "
          f"({status.cases_per_second:,.0f} cases/s, compile {status.compile_seconds:.1f} s); "
          f"skipped {status.skipped} on disk; {state}", file=sys.stderr)
  return 0


def main(argv=None) -> int:
  """`python -m jaxpoke.sweep.cli CONFIG ...`, the same as `jaxpoke sweep CONFIG ...`."""
  parser = argparse.ArgumentParser(prog="jaxpoke")
  sub = parser.add_subparsers(dest="command")
  add_parser(sub)
  args = parser.parse_args(["sweep"] + list(sys.argv[1:] if argv is None else argv))
  return args.run(args)


if __name__ == "__main__":
  sys.exit(main())
