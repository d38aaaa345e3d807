"""Exit codes of the `jaxpoke` command, and the errors that carry them.

Every subcommand ends with one of:

- 0 `OK`: it ran and the result is what was asked;
- 3 `NOT_ACHIEVED`: it ran, but the result is not what was asked (a goal
  not reachable or not within tolerance, a fit that did not converge or is
  not valid, a non-finite result);
- 2 `BAD_INPUT`: it refused the input (arguments, files, configs, paths it
  cannot read or write), before or instead of running;
- 130 `INTERRUPTED`: Ctrl-C (128 + SIGINT, as shells report it);
- 141 `STDOUT_CLOSED`: the reader of stdout closed it early (`| head`),
  quietly (128 + SIGPIPE, as shells report it).

1 is left to Python: an uncaught exception, which is a bug in jaxpoke.
With --json, stdout holds one JSON object whose "status" is one of
`STATUSES`, whatever the outcome.
"""

from __future__ import annotations

OK = 0
BAD_INPUT = 2
NOT_ACHIEVED = 3
INTERRUPTED = 130
STDOUT_CLOSED = 141

# The "status" of --json output -> the exit code it goes with.
STATUSES = {
  "ok": OK,
  "unreachable": NOT_ACHIEVED,  # plan: no plan reaches the goal within the tolerance
  "not_within_tolerance": NOT_ACHIEVED,  # demo: the episode ended off the goal
  "not_converged": NOT_ACHIEVED,  # identify: the fit is not a result
  "non_finite": NOT_ACHIEVED,  # a NaN or infinite result
  "bad_input": BAD_INPUT,
  "interrupted": INTERRUPTED,
}

EPILOG = (
  "exit status: 0 success; 3 it ran but the result is not what was asked (unreachable, not "
  "within tolerance, not converged, non-finite); 2 bad input (arguments, files, paths); "
  "130 interrupted; 141 stdout closed early (a pipe). With --json, stdout is one JSON "
  "object whose \"status\" is one of: "
  + ", ".join(STATUSES) + "."
)


class CliError(Exception):
  """A refusal the command reports as one line and an exit code (no traceback)."""

  status = "bad_input"

  def __init__(self, message: str):
    super().__init__(message)
    self.message = message

  @property
  def code(self) -> int:
    return STATUSES[self.status]


class InputError(CliError):
  """Bad input: what is wrong, where (option, path or field) and what is allowed."""


class Interrupted(CliError):
  """Ctrl-C, with what was kept and how to go on."""

  status = "interrupted"
