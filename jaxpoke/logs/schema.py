"""The poke-log schema: file format, columns and units, unit heuristics, errors.

What the other modules of `jaxpoke.logs` share: the column tables, `LogError`
and its message helpers, `PlausibleRanges`, read-only array copies, and the
JSON form of `meta`.
"""

from __future__ import annotations

import dataclasses
import json
import math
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
CSV_REQUIRED = (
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
CSV_PAIRS = (
  ("impulse_x_Ns", "impulse_y_Ns"),
  ("tool_velocity_x_mps", "tool_velocity_y_mps"),
)

# Float columns: name -> (trailing shape, units) for shape errors.
FLOAT_FIELDS = {
  "pose_before": ((3,), "[m, m, rad]"),
  "contact_point": ((2,), "[m]"),
  "impulse": ((2,), "[N s]"),
  "tool_velocity": ((2,), "[m/s]"),
  "directional_mass": ((), "[kg]"),
  "pose_after": ((3,), "[m, m, rad]"),
}
TRACES = {"force_trace": FORCE_TRACE_CHANNELS, "pose_track": POSE_TRACK_CHANNELS}

MAX_ROWS_SHOWN = 8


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


def log_error(column: str, rows: Sequence[int], text: str) -> LogError:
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


def frozen_copy(array: np.ndarray) -> np.ndarray:
  array = np.array(array, copy=True)  # a copy, so freezing never touches the caller's array
  array.setflags(write=False)
  return array


def freeze_json(value: Any) -> Any:
  if isinstance(value, dict):
    return MappingProxyType({key: freeze_json(item) for key, item in value.items()})
  if isinstance(value, list):
    return tuple(freeze_json(item) for item in value)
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


def rows_text(rows: np.ndarray) -> str:
  rows = [int(r) for r in rows]
  shown = ", ".join(str(r) for r in rows[:MAX_ROWS_SHOWN])
  more = f" and {len(rows) - MAX_ROWS_SHOWN} more" if len(rows) > MAX_ROWS_SHOWN else ""
  return f"{'row' if len(rows) == 1 else 'rows'} {shown}{more}"


def parse_meta(text: str, path: Path) -> Any:
  try:
    return json.loads(text)
  except ValueError as exc:
    raise log_error("meta", [], f"{path}: meta is not valid JSON ({exc})") from None
