"""Quantities derived from a log, per-row flags, and joining logs.

`relative_displacement` is what friction models predict; `flag_rows` marks the
rows an identification should skip; `concatenate` joins logs row-wise.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from jaxpoke.logs.poke_log import PokeLog, validate
from jaxpoke.logs.schema import (DEFAULT_RANGES, FLOAT_FIELDS, FORCE_TRACE_CHANNELS,
                                 POSE_TRACK_CHANNELS, PlausibleRanges, frozen_copy, log_error,
                                 meta_to_json, rows_text)
from jaxpoke.logs.trace import concatenate_traces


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
    object.__setattr__(self, "missed", frozen_copy(np.asarray(self.missed, dtype=bool)))
    object.__setattr__(self, "non_finite", frozen_copy(np.asarray(self.non_finite, dtype=bool)))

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
        lines.append(f"{name}: {rows_text(rows)}")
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
    raise log_error("object_id", [], "concatenate needs at least one log")
  if meta is None:
    metas = {meta_to_json(log.meta) for log in logs}
    if len(metas) > 1:
      raise log_error("meta", [], "the logs have different meta; pass meta= for the result")
    meta = logs[0].meta
  with_timestamp = [log.timestamp is not None for log in logs]
  if any(with_timestamp) and not all(with_timestamp):
    raise log_error(
      "timestamp",
      [],
      "some logs have timestamps and some do not; timestamps must be in all logs or in none",
    )
  sizes = [len(log) for log in logs]
  joined = PokeLog(
    object_id=np.concatenate([log.object_id for log in logs]),
    **{name: np.concatenate([getattr(log, name) for log in logs]) for name in FLOAT_FIELDS},
    timestamp=np.concatenate([log.timestamp for log in logs]) if all(with_timestamp) else None,
    force_trace=concatenate_traces(
      [log.force_trace for log in logs], sizes, len(FORCE_TRACE_CHANNELS)
    ),
    pose_track=concatenate_traces(
      [log.pose_track for log in logs], sizes, len(POSE_TRACK_CHANNELS)
    ),
    meta=meta,
  )
  return validate(joined, ranges)
