"""`jaxpoke sweep CONFIG [--out DIR]`: the command, and its progress bar.

jaxpoke/cli.py wires it with `add_parser(subparsers)`; the parser's default
`run` is `run(args)`, which returns the exit status (jaxpoke.cli_status)
and raises `InputError` for a refusal. This module is the only part of the
sweep that prints: the progress and notes to stderr, the summary (or
--json) to stdout.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import jax

from jaxpoke.cli_args import input_file, join_negative_vectors
from jaxpoke.cli_progress import Status, log
from jaxpoke.cli_run import add_common, execute
from jaxpoke.cli_status import OK, InputError, Interrupted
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
  """The sweep's line on a `Status`: "compiling" until the first chunk, then a bar with
  the rate and ETA; call it with a ChunkDone."""

  def __init__(self, status: Status):
    self.status = status

  def __call__(self, report) -> None:
    frac = report.done / max(report.total, 1)
    run_s = max(report.seconds - report.compile_seconds, 1e-9)
    eta = run_s / report.done * (report.total - report.done)
    self.status.update(f"{report.done}/{report.total} chunks  {report.rate:,.0f} cases/s  "
                       f"compile {report.compile_seconds:.1f} s  ETA {_duration(eta)}", frac,
                       key="chunks")


def _committed(out: str) -> int:
  return len(glob.glob(os.path.join(out, "data", "chunk-*.parquet")))


def run(args) -> int:
  """Runs the `sweep` subcommand; returns the exit status."""
  try:
    process_index, process_count = init_distributed()
  except (ValueError, RuntimeError) as e:
    raise InputError(str(e)) from None
  input_file(args.config, "sweep config")
  try:
    cfg = load_config(args.config)
  except ConfigError as e:
    raise InputError(str(e)) from None
  out = args.out
  if out is None:
    stem = os.path.splitext(os.path.basename(args.config))[0]
    out = os.path.join(os.path.dirname(os.path.abspath(args.config)), f"sweep_{stem}")
  if os.path.exists(out) and not os.path.isdir(out):
    raise InputError(f"--out {out} is a file; give a folder")
  devices = jax.local_devices()
  if args.devices is not None:
    if not 1 <= args.devices <= len(devices):
      raise InputError(f"--devices must be in 1..{len(devices)} (the local devices), got "
                       f"{args.devices}")
    devices = devices[:args.devices]
  log.info(f"sweep {args.config}: task {cfg.task}, model {cfg.model}, {cfg.num_cases:,} cases "
           f"in {cfg.num_chunks:,} chunks of {cfg.chunk_size:,}, {len(devices)} "
           f"{devices[0].platform} device(s), process {process_index}/{process_count} -> {out}")
  before = _committed(out)
  with Status(enabled=not (args.no_progress or args.quiet)) as status:
    status.update("verifying the chunks on disk, compiling the sweep step" if before
                  else "compiling the sweep step")
    try:
      result = run_sweep(cfg, out, devices=devices, max_chunks=args.max_chunks,
                         max_rows=args.max_rows, progress=ProgressBar(status),
                         process_index=process_index, process_count=process_count,
                         overwrite=args.overwrite)
    except KeyboardInterrupt:
      status.close()
      now = _committed(out)
      raise Interrupted(
        f"{now - before} chunk(s) committed in this run, {now} of "
        f"{cfg.num_chunks} on disk in {out}; the chunk in flight was discarded. Run the same "
        "command again to resume") from None
    except ValueError as e:
      raise InputError(str(e)) from None
  if args.json:
    print(json.dumps(result.__dict__, indent=1))
    return OK
  state = "complete" if result.complete else f"{result.remaining} chunk(s) to go (run again)"
  print(f"{out}: wrote {len(result.written)} chunk(s), {result.rows_written:,} rows "
        f"({result.cases_per_second:,.0f} cases/s, compile {result.compile_seconds:.1f} s); "
        f"{result.skipped} already on disk; {len(result.damaged)} damaged rebuilt; {state}")
  return OK


def main(argv=None) -> int:
  """`python -m jaxpoke.sweep.cli CONFIG ...`, the same as `jaxpoke sweep CONFIG ...`."""
  parser = argparse.ArgumentParser(prog="jaxpoke")
  sub = parser.add_subparsers(dest="command")
  add_common(add_parser(sub))
  argv = join_negative_vectors(["sweep"] + list(sys.argv[1:] if argv is None else argv))
  return execute(parser.parse_args(argv))


if __name__ == "__main__":
  sys.exit(main())
