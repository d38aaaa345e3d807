"""Poke logs: the schema users record pokes in, CSV/NPZ I/O, validation, flags.

A poke log holds one row per poke (N rows). Users log pokes on their robot or
in simulation and later identify the object's friction from them: a friction
model predicts `relative_displacement(log)` from the contact point and the
impulse (or from the tool velocity and directional mass through eq. 15).

Frames and units (SI throughout, angles in radians, counter-clockwise):

- world frame: the table frame of the vision system; poses are (x, y, theta).
- body frame: origin at the object's centre of mass (CoM), x along its length,
  taken at `pose_before` (the object is at rest before each poke).

Columns of `PokeLog` (N = number of pokes):

- `object_id`        (N,) str, non-empty: which object was poked.
- `pose_before`      (N, 3) [m, m, rad], world: rest pose before the poke.
- `contact_point`    (N, 2) [m], body frame: where the tool touched.
- `impulse`          (N, 2) [N s], body frame: measured impulse (force sensor).
- `tool_velocity`    (N, 2) [m/s], body frame: robot tool velocity just before
  impact (V^- of eq. 15).
- `directional_mass` (N,) [kg]: lambda of eq. 15, the robot's effective mass
  along the impact direction; required where `tool_velocity` is given.
- `pose_after`       (N, 3) [m, m, rad], world: rest pose after the poke.
  NaN means the outcome was not observed (e.g. the tracker lost the object);
  such rows load but `flag_rows` marks them `non_finite`.
- `timestamp`        (N,) [s] or None: when each poke was made; strictly
  increasing over each object's rows.
- `force_trace`      `Trace` or None, channels (t [s], fx [N], fy [N]),
  body frame like `impulse`.
- `pose_track`       `Trace` or None, channels (t [s], x [m], y [m],
  theta [rad]), world frame, the vision track (about 30 Hz) during the slide.
- `meta`             free-form JSON-compatible mapping (robot, notes, ...).

A row gives `impulse`, `tool_velocity` (with `directional_mass`), or both;
missing values are NaN (empty cells in CSV).

Files: `.npz` holds everything. `.csv` holds one row per poke, with `meta` as
JSON in a `# meta = ...` header comment; the traces go in sidecar CSVs
(`<stem>.force_trace.csv`, `<stem>.pose_track.csv`) keyed by the `poke`
column and named, with their SHA-256, in the main file's header so that a
stale or half-written sidecar is never read. `CSV_COLUMNS` lists the columns.

`PokeLog(...)` does not validate (internal use); `PokeLog.from_arrays`,
`load_log`, `save_log` and `concatenate` do, and raise `LogError` naming the
column, the rows (0-based, in file order) and what is allowed. Arrays in a log
are read-only copies, so nothing a log holds changes after construction.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import tempfile
import unicodedata
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

FORMAT_NAME = "jaxpoke-poke-log"
FORMAT_VERSION = 1

FORCE_TRACE_CHANNELS = ("t_s", "fx_N", "fy_N")
POSE_TRACK_CHANNELS = ("t_s", "x_m", "y_m", "theta_rad")

# (csv column, PokeLog field, component or None for a 1-D field)
CSV_COLUMNS = (
  ("poke", None, None),
  ("object_id", "object_id", None),
  ("timestamp_s", "timestamp", None),
  ("x_before_m", "pose_before", 0),
  ("y_before_m", "pose_before", 1),
  ("theta_before_rad", "pose_before", 2),
  ("contact_x_m", "contact_point", 0),
  ("contact_y_m", "contact_point", 1),
  ("impulse_x_Ns", "impulse", 0),
  ("impulse_y_Ns", "impulse", 1),
  ("tool_velocity_x_mps", "tool_velocity", 0),
  ("tool_velocity_y_mps", "tool_velocity", 1),
  ("directional_mass_kg", "directional_mass", None),
  ("x_after_m", "pose_after", 0),
  ("y_after_m", "pose_after", 1),
  ("theta_after_rad", "pose_after", 2),
)
_CSV_REQUIRED = (
  "object_id",
  "x_before_m",
  "y_before_m",
  "theta_before_rad",
  "contact_x_m",
  "contact_y_m",
  "x_after_m",
  "y_after_m",
  "theta_after_rad",
)
# Columns that only make sense together: one without the other is an error.
_CSV_PAIRS = (
  ("impulse_x_Ns", "impulse_y_Ns"),
  ("tool_velocity_x_mps", "tool_velocity_y_mps"),
)

# Float columns: name -> (trailing shape, units) for shape errors.
_FLOAT_FIELDS = {
  "pose_before": ((3,), "[m, m, rad]"),
  "contact_point": ((2,), "[m]"),
  "impulse": ((2,), "[N s]"),
  "tool_velocity": ((2,), "[m/s]"),
  "directional_mass": ((), "[kg]"),
  "pose_after": ((3,), "[m, m, rad]"),
}
_TRACES = {"force_trace": FORCE_TRACE_CHANNELS, "pose_track": POSE_TRACK_CHANNELS}

_MAX_ROWS_SHOWN = 8


class LogError(ValueError):
  """A poke log that cannot be used as it is.

  `problems` holds one (column, rows, message) per problem found; the
  exception message joins them, one per line.
  """

  def __init__(self, problems: Sequence[tuple[str, Sequence[int], str]]):
    self.problems = tuple((column, tuple(rows), text) for column, rows, text in problems)
    super().__init__("\n".join(text for _, _, text in self.problems))

  @property
  def column(self) -> str:
    return self.problems[0][0]

  @property
  def rows(self) -> tuple[int, ...]:
    return self.problems[0][1]


def _error(column: str, rows: Sequence[int], text: str) -> LogError:
  return LogError([(column, rows, text)])


@dataclasses.dataclass(frozen=True)
class PlausibleRanges:
  """Heuristics that catch unit mistakes; a value outside is an error.

  Defaults are far outside tabletop poking yet far inside the wrong unit:
  a 20 cm box logged in millimetres has contact points of ~100 (mm), a pose
  angle in degrees is usually well above 4 pi (~12.6). Small angles logged in
  degrees (below 4 pi) cannot be told apart from radians and pass.
  """

  max_abs_angle: float = 4.0 * math.pi  # [rad] |theta| of poses and tracks
  max_abs_position: float = 10.0  # [m] |x|, |y| of poses and tracks
  max_contact_distance: float = 2.0  # [m] |contact_point| from the CoM
  max_tool_speed: float = 10.0  # [m/s] a Panda tops out near 2 m/s; mm/s is 1000x
  max_directional_mass: float = 1000.0  # [kg] arms are ~1-20 kg; grams are 1000x


DEFAULT_RANGES = PlausibleRanges()


def _frozen(array: np.ndarray) -> np.ndarray:
  array = np.array(array, copy=True)  # a copy, so freezing never touches the caller's array
  array.setflags(write=False)
  return array


def _freeze_json(value: Any) -> Any:
  if isinstance(value, dict):
    return MappingProxyType({key: _freeze_json(item) for key, item in value.items()})
  if isinstance(value, list):
    return tuple(_freeze_json(item) for item in value)
  return value


def _thaw_json(value: Any) -> Any:
  if isinstance(value, Mapping):
    return {key: _thaw_json(item) for key, item in value.items()}
  if isinstance(value, (tuple, list)):
    return [_thaw_json(item) for item in value]
  return value


def meta_to_json(meta: Mapping[str, Any]) -> str:
  """`meta` as one line of JSON (as stored in both file formats)."""
  return json.dumps(_thaw_json(meta), sort_keys=True)


@dataclasses.dataclass(frozen=True, eq=False)
class Trace:
  """Per-poke time series stored padded: row i is `samples[i, :lengths[i]]`.

  samples: (N, T, C) float, NaN past each row's length; T is the longest row.
  lengths: (N,) int, 0 where a poke has no trace.
  Channel 0 is time [s], strictly increasing within a row.
  """

  samples: np.ndarray
  lengths: np.ndarray

  def __post_init__(self):
    object.__setattr__(self, "samples", _frozen(np.asarray(self.samples, dtype=np.float64)))
    object.__setattr__(self, "lengths", _frozen(np.asarray(self.lengths, dtype=np.int64)))

  @classmethod
  def from_rows(cls, rows: Sequence[np.ndarray | None], num_channels: int) -> Trace:
    """Pad per-poke arrays of shape (T_i, num_channels) (None: no trace) into a Trace."""
    rows = [np.zeros((0, num_channels)) if row is None else np.asarray(row, float) for row in rows]
    for i, row in enumerate(rows):
      if row.ndim != 2 or row.shape[1] != num_channels:
        raise _error(
          "trace",
          [i],
          f"row {i}: trace samples must have shape (T, {num_channels}), got {row.shape}",
        )
    lengths = np.array([len(row) for row in rows], dtype=np.int64)
    samples = np.full((len(rows), int(lengths.max(initial=0)), num_channels), np.nan)
    for i, row in enumerate(rows):
      samples[i, : len(row)] = row
    return cls(samples, lengths)

  @classmethod
  def empty(cls, num_rows: int, num_channels: int) -> Trace:
    """A trace with `num_rows` rows and no samples."""
    return cls(np.zeros((num_rows, 0, num_channels)), np.zeros(num_rows, dtype=np.int64))

  def __len__(self) -> int:
    return len(self.lengths)

  def row(self, i: int) -> np.ndarray:
    """Samples of poke i: (lengths[i], C), read-only."""
    return self.samples[i, : self.lengths[i]]

  def take(self, indices: np.ndarray) -> Trace:
    """Rows `indices` (ints), padding trimmed to the longest kept row."""
    lengths = self.lengths[indices]
    return Trace(self.samples[indices, : int(lengths.max(initial=0))], lengths)

  def equals(self, other: Trace) -> bool:
    """Same lengths and samples (NaN equals NaN; padding ignored)."""
    return (
      self.samples.shape[2:] == other.samples.shape[2:]
      and np.array_equal(self.lengths, other.lengths)
      and all(np.array_equal(self.row(i), other.row(i), equal_nan=True) for i in range(len(self)))
    )


def _concatenate_traces(traces: Sequence[Trace | None], sizes: Sequence[int], num_channels: int):
  if all(trace is None for trace in traces):
    return None
  # A log without traces joins as rows of length 0, which means "no trace".
  traces = [
    Trace.empty(size, num_channels) if trace is None else trace
    for trace, size in zip(traces, sizes)
  ]
  longest = max(trace.samples.shape[1] for trace in traces)
  padded = [
    np.pad(
      trace.samples,
      ((0, 0), (0, longest - trace.samples.shape[1]), (0, 0)),
      constant_values=np.nan,
    )
    for trace in traces
  ]
  return Trace(np.concatenate(padded), np.concatenate([trace.lengths for trace in traces]))


@dataclasses.dataclass(frozen=True, eq=False)
class PokeLog:
  """One row per poke; see the module docstring for columns, frames and units.

  object_id: (N,) str
  pose_before: (N, 3) [m, m, rad], world
  contact_point: (N, 2) [m], body frame at pose_before
  impulse: (N, 2) [N s], body frame, NaN where not measured
  tool_velocity: (N, 2) [m/s], body frame, NaN where not measured
  directional_mass: (N,) [kg], NaN where unknown
  pose_after: (N, 3) [m, m, rad], world, NaN where not observed
  timestamp: (N,) [s] or None
  force_trace: Trace (t [s], fx [N], fy [N]) or None
  pose_track: Trace (t [s], x [m], y [m], theta [rad]) or None
  meta: read-only JSON-compatible mapping

  The constructor copies and freezes the arrays but does not validate; use
  `PokeLog.from_arrays` for data from outside.
  """

  object_id: np.ndarray
  pose_before: np.ndarray
  contact_point: np.ndarray
  impulse: np.ndarray
  tool_velocity: np.ndarray
  directional_mass: np.ndarray
  pose_after: np.ndarray
  timestamp: np.ndarray | None = None
  force_trace: Trace | None = None
  pose_track: Trace | None = None
  meta: Mapping[str, Any] = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    set_field = lambda name, value: object.__setattr__(self, name, value)
    set_field("object_id", _frozen(np.asarray(self.object_id, dtype=str)))
    for name in _FLOAT_FIELDS:
      set_field(name, _frozen(np.asarray(getattr(self, name), dtype=np.float64)))
    if self.timestamp is not None:
      set_field("timestamp", _frozen(np.asarray(self.timestamp, dtype=np.float64)))
    # The JSON round trip both deep-copies meta and makes it exactly what a file will hold.
    try:
      meta = json.loads(meta_to_json(self.meta))
    except (TypeError, ValueError) as exc:
      raise _error("meta", [], f"meta must be JSON-serialisable: {exc}") from None
    set_field("meta", _freeze_json(meta))

  @classmethod
  def from_arrays(
    cls,
    *,
    object_id: Sequence[str] | np.ndarray,
    pose_before: np.ndarray,
    contact_point: np.ndarray,
    pose_after: np.ndarray,
    impulse: np.ndarray | None = None,
    tool_velocity: np.ndarray | None = None,
    directional_mass: np.ndarray | None = None,
    timestamp: np.ndarray | None = None,
    force_trace: Trace | Sequence[np.ndarray | None] | None = None,
    pose_track: Trace | Sequence[np.ndarray | None] | None = None,
    meta: Mapping[str, Any] | None = None,
    ranges: PlausibleRanges = DEFAULT_RANGES,
  ) -> PokeLog:
    """A validated log; omitted impulse/tool_velocity/directional_mass are all NaN.

    Traces may be given as a `Trace` or as a list of per-poke arrays
    (T_i, C) (None for a poke without a trace). Raises `LogError`.
    """
    num_rows = len(object_id) if hasattr(object_id, "__len__") else 0
    columns = {
      "pose_before": pose_before,
      "contact_point": contact_point,
      "pose_after": pose_after,
      "impulse": impulse,
      "tool_velocity": tool_velocity,
      "directional_mass": directional_mass,
    }
    arrays = {}
    for name, value in columns.items():
      trailing, _ = _FLOAT_FIELDS[name]
      if value is None:
        value = np.full((num_rows, *trailing), np.nan)
      try:
        arrays[name] = np.asarray(value, dtype=np.float64)
      except (TypeError, ValueError) as exc:
        raise _error(name, [], f"column '{name}': not numbers ({exc})") from None
    traces = {}
    for name, value in (("force_trace", force_trace), ("pose_track", pose_track)):
      if value is not None and not isinstance(value, Trace):
        value = Trace.from_rows(value, len(_TRACES[name]))
      traces[name] = value
    log = cls(
      object_id=np.asarray(object_id, dtype=str),
      timestamp=timestamp,
      meta={} if meta is None else meta,
      **arrays,
      **traces,
    )
    return validate(log, ranges)

  def __len__(self) -> int:
    return len(self.object_id)

  def subset(self, indices: Sequence[int] | np.ndarray) -> PokeLog:
    """Rows `indices` (integers, in the order given). Not re-validated."""
    indices = np.asarray(indices)
    if indices.dtype == bool:
      raise TypeError("subset takes integer indices; use select(mask) for a boolean mask")
    if indices.size == 0:
      indices = indices.astype(np.int64)
    if indices.ndim != 1 or not np.issubdtype(indices.dtype, np.integer):
      raise TypeError(f"subset takes a 1-D array of integers, got {indices.dtype} {indices.shape}")
    return PokeLog(
      object_id=self.object_id[indices],
      pose_before=self.pose_before[indices],
      contact_point=self.contact_point[indices],
      impulse=self.impulse[indices],
      tool_velocity=self.tool_velocity[indices],
      directional_mass=self.directional_mass[indices],
      pose_after=self.pose_after[indices],
      timestamp=None if self.timestamp is None else self.timestamp[indices],
      force_trace=None if self.force_trace is None else self.force_trace.take(indices),
      pose_track=None if self.pose_track is None else self.pose_track.take(indices),
      meta=self.meta,
    )

  def select(self, mask: Sequence[bool] | np.ndarray) -> PokeLog:
    """Rows where `mask` (N,) bool is True, in order. Not re-validated."""
    mask = np.asarray(mask)
    if mask.dtype != bool or mask.shape != (len(self),):
      raise TypeError(
        f"select takes a boolean mask of shape ({len(self)},), "
        f"got {mask.dtype} {mask.shape}; use subset(indices) for integer indices"
      )
    return self.subset(np.flatnonzero(mask))

  def by_object(self) -> dict[str, PokeLog]:
    """object_id -> that object's rows, objects in order of first appearance."""
    ids = dict.fromkeys(self.object_id.tolist())
    return {object_id: self.select(self.object_id == object_id) for object_id in ids}

  def equals(self, other: PokeLog) -> bool:
    """Exactly the same content (NaN equals NaN; trace padding ignored)."""

    def same(a, b):
      if a is None or b is None:
        return a is None and b is None
      if isinstance(a, Trace):
        return isinstance(b, Trace) and a.equals(b)
      return a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")

    fields = ("object_id", *_FLOAT_FIELDS, "timestamp", "force_trace", "pose_track")
    return all(same(getattr(self, f), getattr(other, f)) for f in fields) and (
      meta_to_json(self.meta) == meta_to_json(other.meta)
    )


# ---------------------------------------------------------------------------
# Validation


def _rows_text(rows: np.ndarray) -> str:
  rows = [int(r) for r in rows]
  shown = ", ".join(str(r) for r in rows[:_MAX_ROWS_SHOWN])
  more = f" and {len(rows) - _MAX_ROWS_SHOWN} more" if len(rows) > _MAX_ROWS_SHOWN else ""
  return f"{'row' if len(rows) == 1 else 'rows'} {shown}{more}"


def _values_text(values: np.ndarray) -> str:
  values = np.asarray(values)
  shown = ", ".join(repr(v) for v in values[:3].tolist())
  return f"got {shown}{', ...' if len(values) > 3 else ''}"


class _Problems:
  """Collects value problems so that one error reports all of them."""

  def __init__(self):
    self.items: list[tuple[str, tuple[int, ...], str]] = []

  def check(self, column: str, bad: np.ndarray, rule: str, values: np.ndarray | None = None):
    """Record rows where `bad` (N,) is True; `rule` says what is allowed."""
    rows = np.flatnonzero(bad)
    if rows.size:
      got = "" if values is None else f" ({_values_text(np.asarray(values)[rows])})"
      text = f"column '{column}', {_rows_text(rows)}: {rule}{got}"
      self.items.append((column, tuple(int(r) for r in rows), text))

  def raise_if_any(self):
    if self.items:
      raise LogError(self.items)


def _check_shapes(log: PokeLog) -> int:
  if log.object_id.ndim != 1:
    raise _error(
      "object_id", [], f"column 'object_id': expected shape (N,), got {log.object_id.shape}"
    )
  num_rows = len(log.object_id)
  if num_rows == 0:
    raise _error("object_id", [], "empty log: a poke log needs at least one poke (row)")
  for name, (trailing, units) in _FLOAT_FIELDS.items():
    shape = getattr(log, name).shape
    if shape != (num_rows, *trailing):
      raise _error(
        name,
        [],
        f"column '{name}': expected shape {('N', *trailing)} = "
        f"{(num_rows, *trailing)} {units}, got {shape}",
      )
  if log.timestamp is not None and log.timestamp.shape != (num_rows,):
    raise _error(
      "timestamp",
      [],
      f"column 'timestamp': expected shape (N,) = ({num_rows},) [s], got {log.timestamp.shape}",
    )
  for name, channels in _TRACES.items():
    trace = getattr(log, name)
    if trace is None:
      continue
    expected = (num_rows, "T", len(channels))
    if trace.samples.ndim != 3 or (trace.samples.shape[0], trace.samples.shape[2]) != (
      num_rows,
      len(channels),
    ):
      raise _error(
        name,
        [],
        f"column '{name}': samples must have shape {expected} with channels "
        f"{channels}, got {trace.samples.shape}",
      )
    if trace.lengths.shape != (num_rows,):
      raise _error(
        name,
        [],
        f"column '{name}': lengths must have shape ({num_rows},), got {trace.lengths.shape}",
      )
    bad = (trace.lengths < 0) | (trace.lengths > trace.samples.shape[1])
    if bad.any():
      rows = np.flatnonzero(bad)
      raise _error(
        name,
        rows,
        f"column '{name}', {_rows_text(rows)}: length must be in "
        f"[0, {trace.samples.shape[1]}] ({_values_text(trace.lengths[rows])})",
      )
  return num_rows


def _check_pair_rows(problems: _Problems, name: str, values: np.ndarray, units: str) -> np.ndarray:
  """Rows where both components are given; half-given rows are problems."""
  finite = np.isfinite(values)
  problems.check(
    name,
    finite.any(axis=1) & ~finite.all(axis=1),
    f"give both components {units} or leave both missing (NaN/empty)",
  )
  return finite.all(axis=1)


def _check_trace(problems: _Problems, name: str, trace: Trace, ranges: PlausibleRanges):
  steps = np.arange(trace.samples.shape[1])
  in_row = steps[None, :] < trace.lengths[:, None]  # (N, T)
  samples = trace.samples
  problems.check(
    name,
    (~np.isfinite(samples) & in_row[..., None]).any(axis=(1, 2)),
    "samples must be finite within the row's length",
  )
  dt = np.diff(samples[..., 0], axis=1)
  both_in_row = in_row[:, 1:]
  problems.check(
    name,
    ((dt <= 0) & both_in_row).any(axis=1),
    "sample times (channel 0, [s]) must be strictly increasing",
  )
  if name == "pose_track":
    abs_theta = np.where(in_row, np.abs(samples[..., 3]), 0.0)
    problems.check(
      name,
      abs_theta.max(axis=1, initial=0) > ranges.max_abs_angle,
      f"|theta| must be <= {ranges.max_abs_angle:.4g} rad; larger values look like degrees",
    )
    abs_xy = np.where(in_row[..., None], np.abs(samples[..., 1:3]), 0.0)
    problems.check(
      name,
      abs_xy.max(axis=(1, 2), initial=0) > ranges.max_abs_position,
      f"|x| and |y| must be <= {ranges.max_abs_position:.4g} m; "
      "larger values look like millimetres",
    )


def validate(log: PokeLog, ranges: PlausibleRanges = DEFAULT_RANGES) -> PokeLog:
  """Return `log` unchanged if it is a usable poke log, else raise `LogError`.

  Rules (rows are 0-based; value problems are all reported at once):
  - at least one row; every column has its documented shape;
  - no infinities anywhere; NaN only marks a missing value;
  - object_id non-empty; pose_before and contact_point finite;
  - pose_after may be NaN (outcome not observed; flagged by `flag_rows`);
  - impulse and tool_velocity: both components or neither; each row gives at
    least one of them; neither may be the zero vector;
  - directional_mass required where tool_velocity is given, and > 0 where given;
  - timestamp (if present) finite and strictly increasing over each object's rows;
  - traces finite within each row's length, with strictly increasing time;
  - unit heuristics of `ranges` (degrees, millimetres, mm/s, grams).
  """
  num_rows = _check_shapes(log)
  problems = _Problems()
  problems.check("object_id", log.object_id == "", "object_id must be a non-empty string")
  # Control characters (newlines, tabs, NUL) break CSV rows and numpy strings; no name needs them.
  with_control = {
    i for i in set(log.object_id.tolist()) if any(unicodedata.category(c) == "Cc" for c in i)
  }
  problems.check(
    "object_id",
    np.isin(log.object_id, list(with_control)),
    "object_id must not contain control characters (newline, tab, ...)",
  )

  float_columns = {name: getattr(log, name) for name in _FLOAT_FIELDS}
  if log.timestamp is not None:
    float_columns["timestamp"] = log.timestamp
  for name, values in float_columns.items():
    values_2d = values.reshape(num_rows, -1)
    problems.check(
      name,
      np.isinf(values_2d).any(axis=1),
      "infinite values are not allowed (use NaN/empty for a missing value)",
    )
  for name in ("pose_before", "contact_point"):
    problems.check(
      name,
      np.isnan(getattr(log, name)).any(axis=1),
      "value required (NaN/empty not allowed)",
    )

  has_impulse = _check_pair_rows(problems, "impulse", log.impulse, "[N s]")
  has_velocity = _check_pair_rows(problems, "tool_velocity", log.tool_velocity, "[m/s]")
  problems.check(
    "impulse/tool_velocity",
    ~has_impulse & ~has_velocity,
    "each row needs an impulse [N s] or a tool_velocity [m/s] (or both)",
  )
  problems.check(
    "impulse",
    has_impulse & np.all(log.impulse == 0, axis=1),
    "impulse must not be the zero vector (no poke was applied; sensor not recording?)",
  )
  problems.check(
    "tool_velocity",
    has_velocity & np.all(log.tool_velocity == 0, axis=1),
    "tool_velocity must not be the zero vector (no poke was applied)",
  )
  # Non-finite rows are reported above; zeros here keep them from being reported twice.
  speed = np.linalg.norm(np.where(np.isfinite(log.tool_velocity), log.tool_velocity, 0.0), axis=1)
  problems.check(
    "tool_velocity",
    speed > ranges.max_tool_speed,
    f"speed must be <= {ranges.max_tool_speed:.4g} m/s; larger values look like mm/s",
    speed,
  )

  mass = log.directional_mass
  problems.check(
    "directional_mass",
    has_velocity & np.isnan(mass),
    "required [kg] where tool_velocity is given (eq. 15 lambda)",
  )
  problems.check("directional_mass", mass <= 0, "must be > 0 kg (or NaN/empty when unknown)", mass)
  problems.check(
    "directional_mass",
    mass > ranges.max_directional_mass,
    f"must be <= {ranges.max_directional_mass:.4g} kg; larger values look like grams",
    mass,
  )

  for name in ("pose_before", "pose_after"):
    pose = getattr(log, name)
    problems.check(
      name,
      np.abs(pose[:, 2]) > ranges.max_abs_angle,
      f"|theta| must be <= {ranges.max_abs_angle:.4g} rad; larger values look like degrees",
      pose[:, 2],
    )
    abs_xy = np.abs(pose[:, :2]).max(axis=1)
    problems.check(
      name,
      abs_xy > ranges.max_abs_position,
      f"|x| and |y| must be <= {ranges.max_abs_position:.4g} m; "
      "larger values look like millimetres",
      abs_xy,
    )
  distance = np.linalg.norm(
    np.where(np.isfinite(log.contact_point), log.contact_point, 0.0), axis=1
  )
  problems.check(
    "contact_point",
    distance > ranges.max_contact_distance,
    f"must be within {ranges.max_contact_distance:.4g} m of the CoM (body frame); "
    "larger values look like millimetres",
    distance,
  )

  if log.timestamp is not None:
    problems.check(
      "timestamp", np.isnan(log.timestamp), "value required [s] when the column is present"
    )
    out_of_order = np.zeros(num_rows, dtype=bool)
    for object_id in dict.fromkeys(log.object_id.tolist()):
      rows = np.flatnonzero(log.object_id == object_id)
      # Compare each row with the previous row of the same object.
      out_of_order[rows[1:]] |= log.timestamp[rows[1:]] <= log.timestamp[rows[:-1]]
    problems.check(
      "timestamp",
      out_of_order,
      "must be strictly later than the previous row of the same object_id "
      "(rows out of order or duplicated?)",
      log.timestamp,
    )

  for name in _TRACES:
    trace = getattr(log, name)
    if trace is not None:
      _check_trace(problems, name, trace, ranges)
  problems.raise_if_any()
  return log


# ---------------------------------------------------------------------------
# Derived quantities and flags


def wrap_angle_np(angle: np.ndarray) -> np.ndarray:
  """Angle [rad] wrapped to (-pi, pi], in float64 numpy.

  The numpy twin of `jaxpoke.rollout.wrap_angle` (JAX, [-pi, pi)): a log's
  half turn reads +pi, and logs stay free of JAX.
  """
  return np.pi - np.mod(np.pi - np.asarray(angle, dtype=np.float64), 2.0 * np.pi)


def relative_displacement(log: PokeLog) -> np.ndarray:
  """Rest pose after relative to the pose before, in the body frame before: (N, 3).

  Columns: dx [m], dy [m] along the object's axes at pose_before, and
  dtheta [rad] wrapped to (-pi, pi]. This is what friction models predict.
  NaN where pose_after is NaN.
  """
  theta = log.pose_before[:, 2]
  delta = log.pose_after[:, :2] - log.pose_before[:, :2]
  cos, sin = np.cos(theta), np.sin(theta)
  # R(theta)^T applied to the world displacement.
  dx = cos * delta[:, 0] + sin * delta[:, 1]
  dy = -sin * delta[:, 0] + cos * delta[:, 1]
  dtheta = wrap_angle_np(log.pose_after[:, 2] - theta)
  return np.stack([dx, dy, dtheta], axis=1)


@dataclasses.dataclass(frozen=True, eq=False)
class RowFlags:
  """Per-row flags from `flag_rows`, each (N,) bool, read-only.

  missed: the object did not move (within the tolerances).
  non_finite: a value the fit needs is missing or not finite.
  """

  missed: np.ndarray
  non_finite: np.ndarray

  def __post_init__(self):
    object.__setattr__(self, "missed", _frozen(np.asarray(self.missed, dtype=bool)))
    object.__setattr__(self, "non_finite", _frozen(np.asarray(self.non_finite, dtype=bool)))

  @property
  def usable(self) -> np.ndarray:
    """(N,) bool: rows fit for identification (neither missed nor non-finite)."""
    return ~(self.missed | self.non_finite)

  def reasons(self) -> tuple[str, ...]:
    """Per row: '' if usable, else the flag names joined by ', '."""
    return tuple(
      ", ".join(name for name, flag in (("missed", m), ("non_finite", f)) if flag)
      for m, f in zip(self.missed.tolist(), self.non_finite.tolist())
    )

  def describe(self) -> str:
    """One line per flag with the rows it marks, for reports."""
    lines = [f"{int(self.usable.sum())} of {len(self.usable)} rows usable"]
    for name in ("missed", "non_finite"):
      rows = np.flatnonzero(getattr(self, name))
      if rows.size:
        lines.append(f"{name}: {_rows_text(rows)}")
    return "\n".join(lines)


def flag_rows(
  log: PokeLog, *, position_tolerance: float = 1e-3, angle_tolerance: float = 5e-3
) -> RowFlags:
  """Flag missed and corrupted pokes; nothing is dropped, the caller decides.

  position_tolerance [m], angle_tolerance [rad]: a poke is `missed` when the
  rest pose moved at most this far (world distance and |wrapped dtheta|);
  set them just above the vision noise. Use `log.select(flags.usable)` for
  the rows to fit; missed pokes still say the impulse was below the
  breakaway level, so they are reported rather than discarded.
  """
  has_impulse = np.isfinite(log.impulse).all(axis=1)
  has_velocity = np.isfinite(log.tool_velocity).all(axis=1) & (log.directional_mass > 0)
  non_finite = (
    ~np.isfinite(log.pose_before).all(axis=1)
    | ~np.isfinite(log.contact_point).all(axis=1)
    | ~np.isfinite(log.pose_after).all(axis=1)
    | ~(has_impulse | has_velocity)
  )
  moved = np.linalg.norm(log.pose_after[:, :2] - log.pose_before[:, :2], axis=1)
  turned = np.abs(wrap_angle_np(log.pose_after[:, 2] - log.pose_before[:, 2]))
  with np.errstate(invalid="ignore"):
    missed = ~non_finite & (moved <= position_tolerance) & (turned <= angle_tolerance)
  return RowFlags(missed=missed, non_finite=non_finite)


def concatenate(
  logs: Sequence[PokeLog],
  *,
  meta: Mapping[str, Any] | None = None,
  ranges: PlausibleRanges = DEFAULT_RANGES,
) -> PokeLog:
  """Rows of `logs` one after the other, validated.

  meta: the result's meta; if None, all logs must have the same meta.
  Timestamps must be in all logs or in none; a log without a trace
  contributes rows without samples.
  """
  logs = list(logs)
  if not logs:
    raise _error("object_id", [], "concatenate needs at least one log")
  if meta is None:
    metas = {meta_to_json(log.meta) for log in logs}
    if len(metas) > 1:
      raise _error("meta", [], "the logs have different meta; pass meta= for the result")
    meta = logs[0].meta
  with_timestamp = [log.timestamp is not None for log in logs]
  if any(with_timestamp) and not all(with_timestamp):
    raise _error(
      "timestamp",
      [],
      "some logs have timestamps and some do not; timestamps must be in all logs or in none",
    )
  sizes = [len(log) for log in logs]
  joined = PokeLog(
    object_id=np.concatenate([log.object_id for log in logs]),
    **{name: np.concatenate([getattr(log, name) for log in logs]) for name in _FLOAT_FIELDS},
    timestamp=np.concatenate([log.timestamp for log in logs]) if all(with_timestamp) else None,
    force_trace=_concatenate_traces(
      [log.force_trace for log in logs], sizes, len(FORCE_TRACE_CHANNELS)
    ),
    pose_track=_concatenate_traces(
      [log.pose_track for log in logs], sizes, len(POSE_TRACK_CHANNELS)
    ),
    meta=meta,
  )
  return validate(joined, ranges)


# ---------------------------------------------------------------------------
# Files


def _suffix(path: Path) -> str:
  suffix = path.suffix.lower()
  if suffix not in (".csv", ".npz"):
    raise _error("path", [], f"unknown log file type '{path.suffix}' ({path}); use .csv or .npz")
  return suffix


def load_log(path: str | os.PathLike, ranges: PlausibleRanges = DEFAULT_RANGES) -> PokeLog:
  """Read and validate a poke log; the format follows the suffix (.csv or .npz)."""
  path = Path(path)
  reader = {".csv": _read_csv, ".npz": _read_npz}[_suffix(path)]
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
  included, unless overwrite=True. Each file is written to a temporary file
  in the same folder and moved into place with os.replace, so a crash never
  leaves a half-written log; for CSV the sidecars go first and the main file
  last, and the main file records each sidecar's SHA-256. A sidecar the new
  log does not need is left in place, unreferenced, rather than deleted.
  """
  path = Path(path)
  suffix = _suffix(path)
  validate(log, ranges)
  if suffix == ".npz":
    files = {path: _npz_bytes(log)}
  else:
    files = {}
    sidecars = {}
    for name, channels in _TRACES.items():
      trace = getattr(log, name)
      if trace is not None:
        sidecar = path.with_name(f"{path.stem}.{name}.csv")
        content = _trace_csv_bytes(trace, channels)
        files[sidecar] = content
        sidecars[name] = (sidecar.name, hashlib.sha256(content).hexdigest())
    files[path] = _csv_bytes(log, sidecars)  # last: the main file commits the save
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


def _parse_meta(text: str, path: Path) -> Any:
  try:
    return json.loads(text)
  except ValueError as exc:
    raise _error("meta", [], f"{path}: meta is not valid JSON ({exc})") from None


# --- NPZ


def _npz_bytes(log: PokeLog) -> bytes:
  arrays = {
    "format": np.array(f"{FORMAT_NAME} {FORMAT_VERSION}"),
    "meta_json": np.array(meta_to_json(log.meta)),
    "object_id": log.object_id,
    **{name: getattr(log, name) for name in _FLOAT_FIELDS},
  }
  if log.timestamp is not None:
    arrays["timestamp"] = log.timestamp
  for name in _TRACES:
    trace = getattr(log, name)
    if trace is not None:
      arrays[f"{name}_samples"] = trace.samples
      arrays[f"{name}_lengths"] = trace.lengths
  buffer = io.BytesIO()
  np.savez_compressed(buffer, **arrays)
  return buffer.getvalue()


def _read_npz(path: Path) -> PokeLog:
  # allow_pickle=False: a log file must never be able to run code.
  with np.load(path, allow_pickle=False) as data:
    contents = {key: data[key] for key in data.files}
  fmt = str(contents.get("format", ""))
  if fmt != f"{FORMAT_NAME} {FORMAT_VERSION}":
    raise _error(
      "format",
      [],
      f"{path}: not a {FORMAT_NAME} version {FORMAT_VERSION} file (format entry is {fmt!r})",
    )
  for key in ("object_id", *_FLOAT_FIELDS):
    if key not in contents:
      raise _error(key, [], f"{path}: missing column '{key}'")
  traces = {}
  for name in _TRACES:
    if f"{name}_samples" in contents:
      if f"{name}_lengths" not in contents:
        raise _error(name, [], f"{path}: '{name}_samples' without '{name}_lengths'")
      traces[name] = Trace(contents[f"{name}_samples"], contents[f"{name}_lengths"])
  return PokeLog(
    object_id=contents["object_id"],
    **{name: contents[name] for name in _FLOAT_FIELDS},
    timestamp=contents.get("timestamp"),
    meta=_parse_meta(str(contents.get("meta_json", "{}")), path),
    **traces,
  )


# --- CSV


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
    raise _error(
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


def _csv_bytes(log: PokeLog, sidecars: Mapping[str, tuple[str, str]]) -> bytes:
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


def _trace_csv_bytes(trace: Trace, channels: Sequence[str]) -> bytes:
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
    raise _error("row", [], f"{path}: not a readable CSV file ({exc})") from None
  if not rows:
    raise _error("header", [], f"{path}: no header row; expected columns {', '.join(allowed)}")
  header = [name.strip() for name in rows[0]]
  unknown = [name for name in header if name not in allowed]
  if unknown:
    # Refusing unknown columns keeps typos and unit suffixes (x_before_mm) from being dropped.
    raise _error(
      unknown[0],
      [],
      f"{path}: unknown column(s) {', '.join(map(repr, unknown))}; "
      f"allowed columns are {', '.join(allowed)}",
    )
  duplicated = sorted({name for name in header if header.count(name) > 1})
  if duplicated:
    raise _error(duplicated[0], [], f"{path}: column(s) {', '.join(duplicated)} appear twice")
  body = rows[1:]
  for i, cells in enumerate(body):
    if len(cells) != len(header):
      raise _error(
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
      raise _error(
        "poke",
        [i],
        f"{path}: column 'poke', row {i} (file line {first_line + 1 + i}): "
        f"{text!r} is not an integer poke index",
      ) from None
  return pokes


def _read_csv(path: Path) -> PokeLog:
  # Bytes, not read_text: universal newlines would rewrite a '\r' inside a quoted object_id.
  settings, body, first_line = _split_header(path.read_bytes().decode("utf-8-sig"))
  fmt = settings.get("format", f"{FORMAT_NAME} {FORMAT_VERSION}")  # hand-written files may omit it
  if fmt != f"{FORMAT_NAME} {FORMAT_VERSION}":
    raise _error("format", [], f"{path}: unsupported format {fmt!r}")
  allowed = [name for name, _, _ in CSV_COLUMNS]
  header, rows = _read_table(body, first_line, path, allowed)
  for name in _CSV_REQUIRED:
    if name not in header:
      raise _error(
        name,
        [],
        f"{path}: missing column '{name}'; required columns are {', '.join(_CSV_REQUIRED)}",
      )
  for pair in _CSV_PAIRS:
    present = [name in header for name in pair]
    if any(present) and not all(present):
      missing = pair[present.index(False)]
      raise _error(
        missing,
        [],
        f"{path}: missing column '{missing}' (it goes with '{pair[present.index(True)]}')",
      )
  cells = {name: [r[i] for r in rows] for i, name in enumerate(header)}
  num_rows = len(rows)

  arrays = {
    name: np.full((num_rows, *trailing), np.nan) for name, (trailing, _) in _FLOAT_FIELDS.items()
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
    raise _error(
      "poke",
      rows_repeated,
      f"{path}: column 'poke', {_rows_text(rows_repeated)}: "
      f"poke indices must be unique (repeated: {repeated[:_MAX_ROWS_SHOWN]})",
    )

  traces = {}
  for name, channels in _TRACES.items():
    if name in settings:
      traces[name] = _read_trace_csv(path, name, settings[name], channels, pokes)
  return PokeLog(
    object_id=np.array(cells["object_id"], dtype=str) if num_rows else np.zeros(0, dtype=str),
    timestamp=timestamp,
    meta=_parse_meta(settings.get("meta", "{}"), path),
    **arrays,
    **traces,
  )


def _read_trace_csv(
  path: Path, name: str, setting: str, channels: Sequence[str], pokes: Sequence[int]
) -> Trace:
  file_name, _, digest_part = setting.partition(" sha256=")
  sidecar = path.with_name(file_name.strip())
  if not sidecar.exists():
    raise _error(name, [], f"{path}: sidecar {sidecar} named in the header does not exist")
  content = sidecar.read_bytes()
  digest = digest_part.strip()
  if digest and hashlib.sha256(content).hexdigest() != digest:
    raise _error(
      name,
      [],
      f"{sidecar}: contents do not match the SHA-256 recorded in {path} "
      "(edited, or from an interrupted save?)",
    )
  _, body, first_line = _split_header(content.decode("utf-8-sig"))
  header, rows = _read_table(body, first_line, sidecar, ["poke", *channels])
  missing = [c for c in ("poke", *channels) if c not in header]
  if missing:
    raise _error(name, [], f"{sidecar}: missing column(s) {', '.join(missing)}")
  row_of_poke = {poke: row for row, poke in enumerate(pokes)}
  samples: list[list[list[float]]] = [[] for _ in pokes]
  poke_column = _parse_pokes([r[header.index("poke")] for r in rows], sidecar, first_line)
  for i, (poke, cells) in enumerate(zip(poke_column, rows)):
    if poke not in row_of_poke:
      raise _error(name, [i], f"{sidecar}, line {first_line + 1 + i}: poke {poke} is not in {path}")
    samples[row_of_poke[poke]].append(
      [_parse_float(cells[header.index(c)], c, i, first_line + 1 + i) for c in channels]
    )
  return Trace.from_rows(
    [np.array(s, dtype=np.float64).reshape(-1, len(channels)) for s in samples], len(channels)
  )
