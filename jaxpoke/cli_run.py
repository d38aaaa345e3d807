"""Running one parsed `jaxpoke` subcommand: the options every subcommand has, and how
refusals, Ctrl-C and file-system errors end (`jaxpoke.cli_status`)."""

from __future__ import annotations

import argparse
import json
import os
import sys

from jaxpoke.cache import enable_compilation_cache
from jaxpoke.cli_progress import log, setup_logging
from jaxpoke.cli_status import EPILOG, STATUSES, STDOUT_CLOSED, CliError


def add_common(p: argparse.ArgumentParser) -> None:
  """--quiet / --verbose and the exit-status note, on every subcommand."""
  p.epilog = EPILOG
  loud = p.add_mutually_exclusive_group()
  loud.add_argument("-q", "--quiet", action="store_true",
                    help="no progress or notes on stderr: results, warnings and errors only")
  loud.add_argument("-v", "--verbose", action="store_true",
                    help="debug lines on stderr (timings, cache folders, devices)")


def file_error(error: OSError) -> str:
  """One line for a file-system error: what failed, on which path."""
  where = " -> ".join(str(p) for p in (error.filename, error.filename2) if p)
  what = error.strerror or str(error)
  return f"{what}: {where}" if where else what


def refuse(args, status: str, message: str) -> int:
  """Reports a refusal: one line on stderr, and the JSON status with --json."""
  label = "interrupted" if status == "interrupted" else "error"
  log.error(f"jaxpoke {args.command}: {label}: {message}")
  if getattr(args, "json", False):
    print(json.dumps(dict(status=status, exit_code=STATUSES[status], message=message), indent=2))
  return STATUSES[status]


def execute(args) -> int:
  """Runs `args.run(args)` and returns its exit status, a refusal's included."""
  setup_logging(args.quiet, args.verbose)
  # Compiled programs persist across runs under the cache root, unless the
  # user pointed JAX's cache elsewhere.
  log.debug(f"JAX compilation cache: {enable_compilation_cache()}")
  try:
    status = args.run(args)
    # A buffered stdout (no PYTHONUNBUFFERED) meets a reader that has gone
    # only when it is flushed: here, not in Python's flush at exit.
    sys.stdout.flush()
    return status
  except CliError as e:
    return refuse(args, e.status, e.message)
  except KeyboardInterrupt:
    return refuse(args, "interrupted", "Ctrl-C before it finished")
  except BrokenPipeError:
    # The reader closed stdout early (`jaxpoke ... | head`): nothing left to
    # say, and Python's flush at exit must not raise again.
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return STDOUT_CLOSED
  except OSError as e:
    # A file-system error the upfront checks could not foresee (a disk that
    # fills up, a folder removed meanwhile).
    log.debug("file-system error", exc_info=True)
    return refuse(args, "bad_input", file_error(e))
