"""What the `jaxpoke` command tells people while it works: logging and a live status line.

stdout holds results (tables, --json); everything else goes to stderr
through the "jaxpoke" logger: --quiet keeps warnings and errors only,
--verbose adds debug lines (timings, cache folders, devices).

`Status` is the status line. A thread redraws it twice a second with a
spinner and the elapsed time, so that a stage that compiles for a minute
still shows life; where stderr is not a terminal (logs, CI) it writes a
plain line when the stage changes and a "still ..." line every
`heartbeat` seconds, never carriage returns.
"""

from __future__ import annotations

import logging
import sys
import threading
import time

log = logging.getLogger("jaxpoke")

_SPINNER = "|/-\\"
_WIDTH = 100  # characters of the status line on a terminal


def setup_logging(quiet: bool = False, verbose: bool = False, stream=None) -> None:
  """Routes the "jaxpoke" logger to stderr at WARNING (quiet), INFO or DEBUG (verbose)."""
  level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
  handler = logging.StreamHandler(sys.stderr if stream is None else stream)
  handler.setFormatter(logging.Formatter(
    "%(levelname)s %(name)s: %(message)s" if verbose else "%(message)s"))
  log.handlers[:] = [handler]
  log.setLevel(level)
  log.propagate = False


def _clock(seconds: float) -> str:
  minutes, s = divmod(int(seconds), 60)
  return f"{minutes}:{s:02d}" if minutes < 60 else f"{minutes // 60}:{minutes % 60:02d}:{s:02d}"


class Status:
  """A live status line on stderr (see the module docstring); a context manager.

  enabled: False draws nothing (--quiet); the calls still work."""

  def __init__(self, enabled: bool = True, stream=None, heartbeat: float = 20.0,
               interval: float = 0.5):
    self.stream = sys.stderr if stream is None else stream
    self.enabled = enabled
    self.tty = enabled and getattr(self.stream, "isatty", lambda: False)()
    self.heartbeat = heartbeat
    self.interval = interval
    self.begin = time.perf_counter()
    self.message, self.fraction, self.key = "starting", None, None
    self._printed_at = self.begin
    self._lock = threading.Lock()
    self._stop = threading.Event()
    self._thread = None
    self._tick = 0

  def elapsed(self) -> float:
    return time.perf_counter() - self.begin

  def __enter__(self) -> "Status":
    if self.enabled:
      self._thread = threading.Thread(target=self._run, name="jaxpoke-status", daemon=True)
      self._thread.start()
    return self

  def __exit__(self, *exc) -> None:
    self.close()

  def close(self) -> None:
    """Stops the redraws and clears the line (a terminal) for what follows."""
    self._stop.set()
    if self._thread is not None:
      self._thread.join()
      self._thread = None
    if self.tty:
      with self._lock:
        self.stream.write("\r" + " " * _WIDTH + "\r")
        self.stream.flush()

  def update(self, message: str, fraction: float | None = None, key=None) -> None:
    """Shows `message` (and `fraction` of the work as a bar). Off a terminal a line is
    written when `key` (default: the message) changes or the work is done, else by
    the heartbeat."""
    key = message if key is None else key
    with self._lock:
      changed = key != self.key
      self.message, self.fraction, self.key = message, fraction, key
      if not self.enabled:
        return
      if self.tty:
        self._draw()
      elif changed or (fraction is not None and fraction >= 1):
        self._line("")

  def note(self, text: str) -> None:
    """A line of its own above the status line (a terminal) or among the others."""
    with self._lock:
      if self.tty:
        self.stream.write("\r" + " " * _WIDTH + "\r")
      self.stream.write(text + "\n")
      if self.tty:
        self._draw()
      self.stream.flush()

  def _bar(self) -> str:
    if self.fraction is None:
      return ""
    filled = int(round(20 * min(max(self.fraction, 0.0), 1.0)))
    return f"[{'#' * filled}{'.' * (20 - filled)}] {100 * self.fraction:3.0f}% "

  def _draw(self) -> None:
    spin = _SPINNER[self._tick % len(_SPINNER)]
    line = f"{spin} {_clock(self.elapsed()):>7} {self._bar()}{self.message}"
    self.stream.write("\r" + line[:_WIDTH].ljust(_WIDTH))
    self.stream.flush()

  def _line(self, suffix: str) -> None:
    self.stream.write(f"[{_clock(self.elapsed()):>7}] {self._bar()}{self.message}{suffix}\n")
    self.stream.flush()
    self._printed_at = time.perf_counter()

  def _run(self) -> None:
    while not self._stop.wait(self.interval):
      with self._lock:
        self._tick += 1
        if self.tty:
          self._draw()
        elif time.perf_counter() - self._printed_at >= self.heartbeat:
          self._line(" (still working)")
