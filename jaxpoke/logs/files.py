"""`load_log` and `save_log`: a poke log on disk, as .csv (with sidecars) or .npz.

Saving validates first and writes each file atomically; the formats
themselves are in `csv_format` and `npz_format`.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from jaxpoke.logs.csv_format import csv_bytes, read_csv, trace_csv_bytes
from jaxpoke.logs.npz_format import npz_bytes, read_npz
from jaxpoke.logs.poke_log import PokeLog, validate
from jaxpoke.logs.schema import DEFAULT_RANGES, TRACES, PlausibleRanges, log_error


def _suffix(path: Path) -> str:
  suffix = path.suffix.lower()
  if suffix not in (".csv", ".npz"):
    raise log_error("path", [], f"unknown log file type '{path.suffix}' ({path}); use .csv or .npz")
  return suffix


def load_log(path: str | os.PathLike, ranges: PlausibleRanges = DEFAULT_RANGES) -> PokeLog:
  """Read and validate a poke log; the format follows the suffix (.csv or .npz)."""
  path = Path(path)
  reader = {".csv": read_csv, ".npz": read_npz}[_suffix(path)]
  return validate(reader(path), ranges)


def save_log(
  log: PokeLog,
  path: str | os.PathLike,
  *,
  overwrite: bool = False,
  ranges: PlausibleRanges = DEFAULT_RANGES,
) -> Path:
  """Validate `log` and write it to `path` (.csv or .npz); return the path.

  Refuses (FileExistsError) to replace an existing file, CSV sidecars
  included, unless overwrite=True, and (LogError) a path whose folder does
  not exist: it is not created, so that a mistyped folder is reported, not
  made. Each file is written to a temporary file
  in the same folder and moved into place with os.replace, so a crash never
  leaves a half-written log; for CSV the sidecars go first and the main file
  last, and the main file records each sidecar's SHA-256. A sidecar the new
  log does not need is left in place, unreferenced, rather than deleted.
  """
  path = Path(path)
  suffix = _suffix(path)
  if not path.parent.is_dir():
    # Checked here: the atomic write would fail on its hidden temporary file instead.
    what = "is not a folder" if path.parent.exists() else "does not exist"
    raise log_error(
      "path", [], f"cannot save the poke log {path}: its folder {path.parent} {what}; create it "
      f"first (e.g. Path({str(path.parent)!r}).mkdir(parents=True))"
    )
  validate(log, ranges)
  if suffix == ".npz":
    files = {path: npz_bytes(log)}
  else:
    files = {}
    sidecars = {}
    for name, channels in TRACES.items():
      trace = getattr(log, name)
      if trace is not None:
        sidecar = path.with_name(f"{path.stem}.{name}.csv")
        content = trace_csv_bytes(trace, channels)
        files[sidecar] = content
        sidecars[name] = (sidecar.name, hashlib.sha256(content).hexdigest())
    files[path] = csv_bytes(log, sidecars)  # last: the main file commits the save
  if not overwrite:
    existing = [str(p) for p in files if p.exists()]
    if existing:
      raise FileExistsError(
        f"refusing to overwrite existing file(s) {', '.join(existing)}; "
        "pass overwrite=True to replace them"
      )
  for target, content in files.items():
    _write_atomic(target, content, overwrite)
  return path


def _write_atomic(path: Path, content: bytes, overwrite: bool):
  # delete=False: the file must outlive the handle to be moved into place; `finally` cleans up.
  with tempfile.NamedTemporaryFile(
    dir=path.parent, prefix=f".{path.name}.", suffix=".tmp", delete=False
  ) as handle:
    handle.write(content)
    handle.flush()
    os.fsync(handle.fileno())
  try:
    if overwrite:
      os.replace(handle.name, path)
    else:
      # link() fails if the target appeared since the check: no race can clobber it.
      try:
        os.link(handle.name, path)
      except FileExistsError:
        raise FileExistsError(
          f"refusing to overwrite existing file {path}; pass overwrite=True"
        ) from None
      except OSError:  # file systems without hard links
        if path.exists():
          raise FileExistsError(
            f"refusing to overwrite existing file {path}; pass overwrite=True"
          ) from None
        os.replace(handle.name, path)
  finally:
    if os.path.exists(handle.name):
      os.unlink(handle.name)
