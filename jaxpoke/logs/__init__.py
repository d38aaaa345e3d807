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

from jaxpoke.logs.derived import (RowFlags, concatenate, flag_rows, relative_displacement,
                                  wrap_angle_np)
from jaxpoke.logs.files import load_log, save_log
from jaxpoke.logs.poke_log import PokeLog, validate
from jaxpoke.logs.schema import (CSV_COLUMNS, DEFAULT_RANGES, FORCE_TRACE_CHANNELS, FORMAT_NAME,
                                 FORMAT_VERSION, POSE_TRACK_CHANNELS, LogError, PlausibleRanges,
                                 meta_to_json)
from jaxpoke.logs.trace import Trace

__all__ = [
  "CSV_COLUMNS", "DEFAULT_RANGES", "FORCE_TRACE_CHANNELS", "FORMAT_NAME", "FORMAT_VERSION",
  "LogError", "POSE_TRACK_CHANNELS", "PlausibleRanges", "PokeLog", "RowFlags", "Trace",
  "concatenate", "flag_rows", "load_log", "meta_to_json", "relative_displacement", "save_log",
  "validate", "wrap_angle_np",
]
