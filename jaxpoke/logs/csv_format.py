"""The .csv form of a poke log: one row per poke, traces in sidecar CSVs.

The main file starts with `# key = value` comments (format, `meta` as JSON, and
each sidecar's name and SHA-256), then a header row of `CSV_COLUMNS` names.
A sidecar holds one row per trace sample, keyed by the `poke` column.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxpoke.logs.poke_log import PokeLog
from jaxpoke.logs.schema import (CSV_COLUMNS, CSV_PAIRS, CSV_REQUIRED, FLOAT_FIELDS, FORMAT_NAME,
                                 FORMAT_VERSION, MAX_ROWS_SHOWN, TRACES, log_error, meta_to_json,
                                 parse_meta, rows_text)
from jaxpoke.logs.trace import Trace


def _format_float(value: float) -> str:
  # repr is the shortest string that parses back to the same float: exact round trips.
  return "" if math.isnan(value) else repr(float(value))


def _parse_float(text: str, column: str, row: int, line: int) -> float:
  text = text.strip()
  if text == "":
    return math.nan
  try:
    return float(text)
  except ValueError:
    raise log_error(
      column,
      [row],
      f"column '{column}', row {row} (file line {line}): "
      f"{text!r} is not a number (leave empty for a missing value)",
    ) from None


def _header_lines(meta_json: str, sidecars: Mapping[str, tuple[str, str]]) -> list[str]:
  lines = [
    f"# format = {FORMAT_NAME} {FORMAT_VERSION}",
    "# One row per poke. Units: m, rad, s, N s, m/s, kg. Poses (x, y, theta) are in the",
    "# world frame; contact, impulse and tool velocity in the object's body frame at the",
    "# pose before (origin at the CoM, x along its length). Empty cell = missing value.",
    f"# meta = {meta_json}",
  ]
  for name, (file_name, digest) in sidecars.items():
    lines.append(f"# {name} = {file_name} sha256={digest}")
  return lines


def csv_bytes(log: PokeLog, sidecars: Mapping[str, tuple[str, str]]) -> bytes:
  columns = [c for c in CSV_COLUMNS if c[0] != "timestamp_s" or log.timestamp is not None]
  out = io.StringIO()
  for line in _header_lines(meta_to_json(log.meta), sidecars):
    out.write(line + "\n")
  writer = csv.writer(out, lineterminator="\n")
  writer.writerow([name for name, _, _ in columns])
  for row in range(len(log)):
    cells = []
    for name, field, component in columns:
      if field is None:
        cells.append(str(row))
      elif field == "object_id":
        cells.append(str(log.object_id[row]))
      else:
        values = getattr(log, field)[row]
        cells.append(_format_float(values if component is None else values[component]))
    writer.writerow(cells)
  return out.getvalue().encode("utf-8")


def trace_csv_bytes(trace: Trace, channels: Sequence[str]) -> bytes:
  out = io.StringIO()
  writer = csv.writer(out, lineterminator="\n")
  writer.writerow(["poke", *channels])
  for row in range(len(trace)):
    for sample in trace.row(row).tolist():
      writer.writerow([str(row), *(_format_float(v) for v in sample)])
  return out.getvalue().encode("utf-8")


def _split_header(text: str) -> tuple[dict[str, str], str, int]:
  """Leading '# key = value' comments, the rest of the text, and its first line number."""
  settings = {}
  lines = text.split("\n")  # not splitlines: it also splits at \x1c, \u2028, ... inside fields
  first = 0
  while first < len(lines) and lines[first].startswith("#"):
    key, sep, value = lines[first][1:].partition("=")
    if sep:
      settings[key.strip()] = value.strip()
    first += 1
  return settings, "\n".join(lines[first:]), first + 1


def _read_table(text: str, first_line: int, path: Path, allowed: Sequence[str]):
  """Header and rows of a CSV body; unknown or duplicated columns are errors."""
  try:
    rows = list(csv.reader(io.StringIO(text, newline="")))
  except csv.Error as exc:
    raise log_error("row", [], f"{path}: not a readable CSV file ({exc})") from None
  if not rows:
    raise log_error("header", [], f"{path}: no header row; expected columns {', '.join(allowed)}")
  header = [name.strip() for name in rows[0]]
  unknown = [name for name in header if name not in allowed]
  if unknown:
    # Refusing unknown columns keeps typos and unit suffixes (x_before_mm) from being dropped.
    raise log_error(
      unknown[0],
      [],
      f"{path}: unknown column(s) {', '.join(map(repr, unknown))}; "
      f"allowed columns are {', '.join(allowed)}",
    )
  duplicated = sorted({name for name in header if header.count(name) > 1})
  if duplicated:
    raise log_error(duplicated[0], [], f"{path}: column(s) {', '.join(duplicated)} appear twice")
  body = rows[1:]
  for i, cells in enumerate(body):
    if len(cells) != len(header):
      raise log_error(
        "row",
        [i],
        f"{path}, row {i} (file line {first_line + 1 + i}): "
        f"{len(cells)} cells for {len(header)} columns",
      )
  return header, body


def _parse_pokes(column: list[str], path: Path, first_line: int) -> list[int]:
  pokes = []
  for i, text in enumerate(column):
    try:
      pokes.append(int(text))
    except ValueError:
      raise log_error(
        "poke",
        [i],
        f"{path}: column 'poke', row {i} (file line {first_line + 1 + i}): "
        f"{text!r} is not an integer poke index",
      ) from None
  return pokes


def read_csv(path: Path) -> PokeLog:
  # Bytes, not read_text: universal newlines would rewrite a '\r' inside a quoted object_id.
  settings, body, first_line = _split_header(path.read_bytes().decode("utf-8-sig"))
  fmt = settings.get("format", f"{FORMAT_NAME} {FORMAT_VERSION}")  # hand-written files may omit it
  if fmt != f"{FORMAT_NAME} {FORMAT_VERSION}":
    raise log_error("format", [], f"{path}: unsupported format {fmt!r}")
  allowed = [name for name, _, _ in CSV_COLUMNS]
  header, rows = _read_table(body, first_line, path, allowed)
  for name in CSV_REQUIRED:
    if name not in header:
      raise log_error(
        name,
        [],
        f"{path}: missing column '{name}'; required columns are {', '.join(CSV_REQUIRED)}",
      )
  for pair in CSV_PAIRS:
    present = [name in header for name in pair]
    if any(present) and not all(present):
      missing = pair[present.index(False)]
      raise log_error(
        missing,
        [],
        f"{path}: missing column '{missing}' (it goes with '{pair[present.index(True)]}')",
      )
  cells = {name: [r[i] for r in rows] for i, name in enumerate(header)}
  num_rows = len(rows)

  arrays = {
    name: np.full((num_rows, *trailing), np.nan) for name, (trailing, _) in FLOAT_FIELDS.items()
  }
  timestamp = np.full(num_rows, np.nan) if "timestamp_s" in header else None
  for name, field, component in CSV_COLUMNS:
    if name not in cells or field in (None, "object_id"):
      continue
    values = [_parse_float(text, name, i, first_line + 1 + i) for i, text in enumerate(cells[name])]
    target = timestamp if field == "timestamp" else arrays[field]
    if component is None:
      target[:] = values
    else:
      target[:, component] = values

  pokes = (
    _parse_pokes(cells["poke"], path, first_line) if "poke" in cells else list(range(num_rows))
  )
  repeated = (
    sorted({p for p in pokes if pokes.count(p) > 1}) if len(set(pokes)) < len(pokes) else []
  )
  if repeated:
    rows_repeated = [i for i, p in enumerate(pokes) if p in repeated]
    raise log_error(
      "poke",
      rows_repeated,
      f"{path}: column 'poke', {rows_text(rows_repeated)}: "
      f"poke indices must be unique (repeated: {repeated[:MAX_ROWS_SHOWN]})",
    )

  traces = {}
  for name, channels in TRACES.items():
    if name in settings:
      traces[name] = _read_trace_csv(path, name, settings[name], channels, pokes)
  return PokeLog(
    object_id=np.array(cells["object_id"], dtype=str) if num_rows else np.zeros(0, dtype=str),
    timestamp=timestamp,
    meta=parse_meta(settings.get("meta", "{}"), path),
    **arrays,
    **traces,
  )


def _read_trace_csv(
  path: Path, name: str, setting: str, channels: Sequence[str], pokes: Sequence[int]
) -> Trace:
  file_name, _, digest_part = setting.partition(" sha256=")
  sidecar = path.with_name(file_name.strip())
  if not sidecar.exists():
    raise log_error(name, [], f"{path}: sidecar {sidecar} named in the header does not exist")
  content = sidecar.read_bytes()
  digest = digest_part.strip()
  if digest and hashlib.sha256(content).hexdigest() != digest:
    raise log_error(
      name,
      [],
      f"{sidecar}: contents do not match the SHA-256 recorded in {path} "
      "(edited, or from an interrupted save?)",
    )
  _, body, first_line = _split_header(content.decode("utf-8-sig"))
  header, rows = _read_table(body, first_line, sidecar, ["poke", *channels])
  missing = [c for c in ("poke", *channels) if c not in header]
  if missing:
    raise log_error(name, [], f"{sidecar}: missing column(s) {', '.join(missing)}")
  row_of_poke = {poke: row for row, poke in enumerate(pokes)}
  samples: list[list[list[float]]] = [[] for _ in pokes]
  poke_column = _parse_pokes([r[header.index("poke")] for r in rows], sidecar, first_line)
  for i, (poke, cells) in enumerate(zip(poke_column, rows)):
    if poke not in row_of_poke:
      raise log_error(name, [i], f"{sidecar}, line {first_line + 1 + i}: poke {poke} is not in {path}")
    samples[row_of_poke[poke]].append(
      [_parse_float(cells[header.index(c)], c, i, first_line + 1 + i) for c in channels]
    )
  return Trace.from_rows(
    [np.array(s, dtype=np.float64).reshape(-1, len(channels)) for s in samples], len(channels)
  )
