"""`PokeLog`, one row per poke, and `validate`, the rules a usable log meets.

The type and its rules share a module: `PokeLog.from_arrays` validates, and
`validate` reads a `PokeLog`.
"""

from __future__ import annotations

import dataclasses
import json
import unicodedata
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from jaxpoke.logs.schema import (DEFAULT_RANGES, FLOAT_FIELDS, TRACES, LogError, PlausibleRanges,
                                 freeze_json, frozen_copy, log_error, meta_to_json, rows_text)
from jaxpoke.logs.trace import Trace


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
    set_field("object_id", frozen_copy(np.asarray(self.object_id, dtype=str)))
    for name in FLOAT_FIELDS:
      set_field(name, frozen_copy(np.asarray(getattr(self, name), dtype=np.float64)))
    if self.timestamp is not None:
      set_field("timestamp", frozen_copy(np.asarray(self.timestamp, dtype=np.float64)))
    # The JSON round trip both deep-copies meta and makes it exactly what a file will hold.
    try:
      meta = json.loads(meta_to_json(self.meta))
    except (TypeError, ValueError) as exc:
      raise log_error("meta", [], f"meta must be JSON-serialisable: {exc}") from None
    set_field("meta", freeze_json(meta))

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
      trailing, _ = FLOAT_FIELDS[name]
      if value is None:
        value = np.full((num_rows, *trailing), np.nan)
      try:
        arrays[name] = np.asarray(value, dtype=np.float64)
      except (TypeError, ValueError) as exc:
        raise log_error(name, [], f"column '{name}': not numbers ({exc})") from None
    traces = {}
    for name, value in (("force_trace", force_trace), ("pose_track", pose_track)):
      if value is not None and not isinstance(value, Trace):
        value = Trace.from_rows(value, len(TRACES[name]))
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

    fields = ("object_id", *FLOAT_FIELDS, "timestamp", "force_trace", "pose_track")
    return all(same(getattr(self, f), getattr(other, f)) for f in fields) and (
      meta_to_json(self.meta) == meta_to_json(other.meta)
    )


# ---------------------------------------------------------------------------
# Validation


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
      text = f"column '{column}', {rows_text(rows)}: {rule}{got}"
      self.items.append((column, tuple(int(r) for r in rows), text))

  def raise_if_any(self):
    if self.items:
      raise LogError(self.items)


def _check_shapes(log: PokeLog) -> int:
  if log.object_id.ndim != 1:
    raise log_error(
      "object_id", [], f"column 'object_id': expected shape (N,), got {log.object_id.shape}"
    )
  num_rows = len(log.object_id)
  if num_rows == 0:
    raise log_error("object_id", [], "empty log: a poke log needs at least one poke (row)")
  for name, (trailing, units) in FLOAT_FIELDS.items():
    shape = getattr(log, name).shape
    if shape != (num_rows, *trailing):
      raise log_error(
        name,
        [],
        f"column '{name}': expected shape {('N', *trailing)} = "
        f"{(num_rows, *trailing)} {units}, got {shape}",
      )
  if log.timestamp is not None and log.timestamp.shape != (num_rows,):
    raise log_error(
      "timestamp",
      [],
      f"column 'timestamp': expected shape (N,) = ({num_rows},) [s], got {log.timestamp.shape}",
    )
  for name, channels in TRACES.items():
    trace = getattr(log, name)
    if trace is None:
      continue
    expected = (num_rows, "T", len(channels))
    if trace.samples.ndim != 3 or (trace.samples.shape[0], trace.samples.shape[2]) != (
      num_rows,
      len(channels),
    ):
      raise log_error(
        name,
        [],
        f"column '{name}': samples must have shape {expected} with channels "
        f"{channels}, got {trace.samples.shape}",
      )
    if trace.lengths.shape != (num_rows,):
      raise log_error(
        name,
        [],
        f"column '{name}': lengths must have shape ({num_rows},), got {trace.lengths.shape}",
      )
    bad = (trace.lengths < 0) | (trace.lengths > trace.samples.shape[1])
    if bad.any():
      rows = np.flatnonzero(bad)
      raise log_error(
        name,
        rows,
        f"column '{name}', {rows_text(rows)}: length must be in "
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

  float_columns = {name: getattr(log, name) for name in FLOAT_FIELDS}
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

  for name in TRACES:
    trace = getattr(log, name)
    if trace is not None:
      _check_trace(problems, name, trace, ranges)
  problems.raise_if_any()
  return log
