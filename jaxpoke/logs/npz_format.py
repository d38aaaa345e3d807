"""The .npz form of a poke log: every column, the traces and `meta` in one file."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from jaxpoke.logs.poke_log import PokeLog
from jaxpoke.logs.schema import (FLOAT_FIELDS, FORMAT_NAME, FORMAT_VERSION, TRACES, log_error,
                                 meta_to_json, parse_meta)
from jaxpoke.logs.trace import Trace


def npz_bytes(log: PokeLog) -> bytes:
  arrays = {
    "format": np.array(f"{FORMAT_NAME} {FORMAT_VERSION}"),
    "meta_json": np.array(meta_to_json(log.meta)),
    "object_id": log.object_id,
    **{name: getattr(log, name) for name in FLOAT_FIELDS},
  }
  if log.timestamp is not None:
    arrays["timestamp"] = log.timestamp
  for name in TRACES:
    trace = getattr(log, name)
    if trace is not None:
      arrays[f"{name}_samples"] = trace.samples
      arrays[f"{name}_lengths"] = trace.lengths
  buffer = io.BytesIO()
  np.savez_compressed(buffer, **arrays)
  return buffer.getvalue()


def read_npz(path: Path) -> PokeLog:
  # allow_pickle=False: a log file must never be able to run code.
  with np.load(path, allow_pickle=False) as data:
    contents = {key: data[key] for key in data.files}
  fmt = str(contents.get("format", ""))
  if fmt != f"{FORMAT_NAME} {FORMAT_VERSION}":
    raise log_error(
      "format",
      [],
      f"{path}: not a {FORMAT_NAME} version {FORMAT_VERSION} file (format entry is {fmt!r})",
    )
  for key in ("object_id", *FLOAT_FIELDS):
    if key not in contents:
      raise log_error(key, [], f"{path}: missing column '{key}'")
  traces = {}
  for name in TRACES:
    if f"{name}_samples" in contents:
      if f"{name}_lengths" not in contents:
        raise log_error(name, [], f"{path}: '{name}_samples' without '{name}_lengths'")
      traces[name] = Trace(contents[f"{name}_samples"], contents[f"{name}_lengths"])
  return PokeLog(
    object_id=contents["object_id"],
    **{name: contents[name] for name in FLOAT_FIELDS},
    timestamp=contents.get("timestamp"),
    meta=parse_meta(str(contents.get("meta_json", "{}")), path),
    **traces,
  )
