"""jaxpoke's cache directory, and JAX's persistent compilation cache inside it.

A fit's XLA compilation costs seconds, and a command-line call compiles
the same programs every time. `enable_compilation_cache()` points JAX's
persistent cache at `cache_dir() / "jax"` so that a second call loads them:

- the cache root is $JAXPOKE_CACHE_DIR if set, else the platform's user
  cache directory ($XDG_CACHE_HOME or ~/.cache on Linux, ~/Library/Caches on
  macOS, %LOCALAPPDATA% on Windows) / "jaxpoke";
- a JAX cache the user configured already (the `jax_compilation_cache_dir`
  option or $JAX_COMPILATION_CACHE_DIR) is left as it is.

`read_arrays` / `write_arrays` keep computed tables (slide tables, IK
tables) under the same root: written atomically, so parallel processes never
read half a file, and skipped where the root is read-only; `keep_newest`
bounds a folder of them to its most recently used files. Everything under
the root is safe to delete.
"""

from __future__ import annotations

import os
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np

# Every compilation is kept, however short (JAX's own default skips those
# under 1 s): a fit or a plan compiles dozens of small programs, and it is
# their sum that a second command-line call pays. A second `jaxpoke identify`
# fit of the demo's log took 4.6 s with 0 here against 7.6 s with 0.5 (the
# fit alone, import excluded; a 2-core VM shared with other jobs, back to back).
MIN_COMPILE_TIME_S = 0.0


def cache_dir() -> Path:
  """jaxpoke's cache root (not created here)."""
  own = os.environ.get("JAXPOKE_CACHE_DIR")
  if own:
    return Path(own).expanduser()
  if sys.platform == "darwin":
    base = Path.home() / "Library" / "Caches"
  elif os.name == "nt":
    base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
  else:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
  return base / "jaxpoke"


def enable_compilation_cache() -> Path | None:
  """Turns on JAX's persistent compilation cache under `cache_dir()`.

  Returns the directory JAX caches in: the user's own where one is
  configured (untouched), else cache_dir() / "jax"; None where the directory
  cannot be created (the cache stays off and nothing else changes).
  """
  import jax

  configured = jax.config.jax_compilation_cache_dir or os.environ.get(
    "JAX_COMPILATION_CACHE_DIR"
  )
  if configured:
    return Path(configured)
  path = cache_dir() / "jax"
  try:
    path.mkdir(parents=True, exist_ok=True)
  except OSError:
    return None
  jax.config.update("jax_compilation_cache_dir", str(path))
  jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
  return path


def read_arrays(path: Path) -> dict[str, np.ndarray] | None:
  """The arrays of an .npz written by `write_arrays`; None if absent or unreadable."""
  try:
    with np.load(path) as stored:
      return {name: stored[name] for name in stored.files}
  except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
    return None  # absent, cut short or from another layout: the caller recomputes it


def write_arrays(path: Path, arrays: dict[str, np.ndarray]) -> bool:
  """Writes an .npz atomically; False (and nothing written) where it cannot."""
  partial = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
  try:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(partial, **arrays)
    os.replace(partial, path)
    return True
  except OSError:
    partial.unlink(missing_ok=True)
    return False


def keep_newest(folder: Path, pattern: str, count: int) -> int:
  """Deletes all but the `count` most recently used files matching `pattern`
  in `folder` (used: written, or marked by `mark_used`); returns how many went."""
  try:
    files = sorted(folder.glob(pattern), key=lambda p: p.stat().st_mtime, reverse=True)
  except OSError:  # a file deleted by another process while listing: next time
    return 0
  gone = 0
  for path in files[count:]:
    try:
      path.unlink()
      gone += 1
    except OSError:
      pass
  return gone


def mark_used(path: Path) -> None:
  """Marks a stored file as just used, for `keep_newest` (where the root is writable)."""
  try:
    os.utime(path)
  except OSError:
    pass


# What jaxpoke writes under the root (`jax` only where it holds JAX's cache).
OWN_FOLDERS = ("programs", "slide_tables", "radial", "jax")


def cache_usage(root: Path | None = None) -> dict[str, dict[str, int]]:
  """Files and bytes in each of jaxpoke's folders under the root."""
  root = cache_dir() if root is None else root
  usage = {}
  for name in OWN_FOLDERS:
    files = [p for p in (root / name).rglob("*") if p.is_file()] if (root / name).is_dir() else []
    usage[name] = dict(files=len(files), bytes=sum(p.stat().st_size for p in files))
  return usage


def clear_cache(root: Path | None = None) -> dict[str, dict[str, int]]:
  """Deletes jaxpoke's folders under the root (nothing else there); returns the
  `cache_usage` they had."""
  root = cache_dir() if root is None else root
  usage = cache_usage(root)
  for name in OWN_FOLDERS:
    shutil.rmtree(root / name, ignore_errors=True)
  return usage
