"""Tests for jaxpoke.logs: round trips, validation messages, flags, helpers."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxpoke.logs import (
  CSV_COLUMNS,
  LogError,
  PlausibleRanges,
  PokeLog,
  Trace,
  concatenate,
  flag_rows,
  load_log,
  relative_displacement,
  save_log,
  validate,
)

DATA = Path(__file__).parent / "data"
_TOLERANCE = 1e-12  # hand-computed displacements, a few float operations


def valid_columns(**overrides):
  """Columns of a 4-poke log on two objects; every row is valid."""
  columns = dict(
    object_id=["box1", "box1", "box2", "box1"],
    pose_before=[[0.0, 0.0, 0.0], [0.10, 0.0, 0.5], [0.3, 0.2, -1.0], [0.10, 0.0, 0.5]],
    contact_point=[[-0.1, 0.0], [-0.1, 0.02], [0.0, -0.05], [-0.1, 0.0]],
    impulse=[[0.5, 0.0], [np.nan, np.nan], [0.0, 0.3], [0.2, 0.01]],
    tool_velocity=[[np.nan, np.nan], [0.4, 0.0], [0.0, 0.2], [np.nan, np.nan]],
    directional_mass=[np.nan, 3.5, 3.5, 3.4],
    pose_after=[[0.05, 0.0, 0.1], [0.10, 0.0, 0.5], [0.3, 0.25, -0.9], [0.12, 0.01, 0.52]],
    timestamp=[0.0, 1.0, 0.5, 2.0],
    meta={"robot": "panda", "notes": "table A, felt", "vision_hz": 30},
  )
  columns.update(overrides)
  return columns


def traces_for(num_rows):
  force = [np.array([[0.0, 1.0, 0.0], [0.001, 25.0, -0.5], [0.002, 3.0, 0.25]])] + [None] * (
    num_rows - 1
  )
  track = [
    np.array([[0.0, 0.0, 0.0, 0.0], [1 / 30, 0.02, 0.0, 0.05]]),
    None,
    np.array([[0.0, 0.3, 0.2, -1.0]]),
  ] + [None] * (num_rows - 3)
  return dict(force_trace=force, pose_track=track)


def make_log(**overrides):
  return PokeLog.from_arrays(**valid_columns(**overrides))


# --- round trips ------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
@pytest.mark.parametrize("with_traces", [False, True])
def test_round_trip(tmp_path, suffix, with_traces):
  extra = traces_for(4) if with_traces else {}
  log = make_log(**extra)
  path = save_log(log, tmp_path / f"pokes{suffix}")
  back = load_log(path)
  assert back.equals(log)
  assert dict(back.meta) == {"robot": "panda", "notes": "table A, felt", "vision_hz": 30}
  assert (back.force_trace is not None) == with_traces
  if with_traces:
    np.testing.assert_array_equal(back.force_trace.row(0), extra["force_trace"][0])
    assert back.pose_track.lengths.tolist() == [2, 0, 1, 0]


def test_round_trip_without_timestamps_keeps_none(tmp_path):
  log = make_log(timestamp=None)
  for suffix in (".csv", ".npz"):
    back = load_log(save_log(log, tmp_path / f"pokes{suffix}"))
    assert back.timestamp is None and back.equals(log)


def test_csv_header_names_units_and_sidecars(tmp_path):
  save_log(make_log(**traces_for(4)), tmp_path / "pokes.csv")
  text = (tmp_path / "pokes.csv").read_text()
  header = next(line for line in text.splitlines() if not line.startswith("#"))
  assert header.split(",") == [name for name, _, _ in CSV_COLUMNS]
  assert "# force_trace = pokes.force_trace.csv sha256=" in text
  assert "# pose_track = pokes.pose_track.csv sha256=" in text
  assert (tmp_path / "pokes.force_trace.csv").read_text().splitlines()[0] == "poke,t_s,fx_N,fy_N"


def test_hand_written_csv_loads():
  """A user's file: no comments, columns in their own order, impulse only, CRLF."""
  log = load_log(DATA / "hand_written.csv")
  assert len(log) == 3 and log.object_id.tolist() == ["mug", "mug", "box 2, red"]
  assert log.timestamp is None and log.force_trace is None
  np.testing.assert_array_equal(log.impulse[:, 0], [0.4, 0.35, 0.5])
  assert np.isnan(log.tool_velocity).all() and np.isnan(log.directional_mass).all()
  np.testing.assert_array_equal(log.pose_after[1], [0.2, 0.1, 0.0])
  assert dict(log.meta) == {}


def test_unknown_suffix_is_refused(tmp_path):
  with pytest.raises(LogError, match=r"unknown log file type '\.json'.*\.csv or \.npz"):
    save_log(make_log(), tmp_path / "pokes.json")
  with pytest.raises(LogError, match="unknown log file type"):
    load_log(tmp_path / "pokes.parquet")


# --- never lose data -------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_save_refuses_to_overwrite(tmp_path, suffix):
  path = tmp_path / f"pokes{suffix}"
  path.write_bytes(b"precious")
  with pytest.raises(FileExistsError, match="refusing to overwrite.*overwrite=True"):
    save_log(make_log(), path)
  assert path.read_bytes() == b"precious"
  save_log(make_log(), path, overwrite=True)
  assert load_log(path).equals(make_log())
  assert sorted(os.listdir(tmp_path)) == [path.name]  # no temporary files left behind


def test_save_refuses_to_overwrite_a_sidecar(tmp_path):
  sidecar = tmp_path / "pokes.force_trace.csv"
  sidecar.write_text("someone else's trace")
  with pytest.raises(FileExistsError, match="pokes.force_trace.csv"):
    save_log(make_log(**traces_for(4)), tmp_path / "pokes.csv")
  assert sidecar.read_text() == "someone else's trace"
  assert not (tmp_path / "pokes.csv").exists()


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_save_into_a_missing_folder_names_it(tmp_path, suffix):
  path = tmp_path / "no_such_folder" / f"pokes{suffix}"
  with pytest.raises(LogError, match="no_such_folder does not exist; create it first") as info:
    save_log(make_log(), path)
  assert str(path) in str(info.value) and ".tmp" not in str(info.value)
  assert info.value.column == "path" and not path.parent.exists()
  (tmp_path / "a_file").write_text("")
  with pytest.raises(LogError, match="is not a folder"):
    save_log(make_log(), tmp_path / "a_file" / f"pokes{suffix}")


def test_edited_sidecar_is_detected(tmp_path):
  save_log(make_log(**traces_for(4)), tmp_path / "pokes.csv")
  sidecar = tmp_path / "pokes.pose_track.csv"
  sidecar.write_text(sidecar.read_text().replace("0.02", "0.03"))
  with pytest.raises(LogError, match="do not match the SHA-256") as info:
    load_log(tmp_path / "pokes.csv")
  assert info.value.column == "pose_track"


def test_save_validates_first(tmp_path):
  bad = PokeLog(**valid_columns(directional_mass=[np.nan, -1.0, 3.5, 3.4]))
  with pytest.raises(LogError, match="directional_mass"):
    save_log(bad, tmp_path / "pokes.npz")
  assert not (tmp_path / "pokes.npz").exists()


# --- validation ------------------------------------------------------------

nan2 = [np.nan, np.nan]

# (overrides, column, rows, fragment of the message)
VALUE_ERRORS = [
  (
    dict(pose_before=[[0, 0, 0], [np.nan, 0, 0.5], [0.3, 0.2, -1], [0.1, 0, 0.5]]),
    "pose_before",
    (1,),
    r"column 'pose_before', row 1: value required",
  ),
  (
    dict(contact_point=[[-0.1, 0], [-0.1, 0.02], [np.nan, -0.05], [-0.1, 0]]),
    "contact_point",
    (2,),
    r"column 'contact_point', row 2: value required",
  ),
  (
    dict(impulse=[[0.5, np.nan], nan2, [0, 0.3], [0.2, 0.01]]),
    "impulse",
    (0,),
    r"row 0: give both components \[N s\] or leave both missing",
  ),
  (
    dict(impulse=[nan2, nan2, [0, 0.3], [0.2, 0.01]]),
    "impulse/tool_velocity",
    (0,),
    r"row 0: each row needs an impulse \[N s\] or a tool_velocity",
  ),
  (
    dict(directional_mass=[np.nan, np.nan, 3.5, 3.4]),
    "directional_mass",
    (1,),
    r"row 1: required \[kg\] where tool_velocity is given",
  ),
  (
    dict(directional_mass=[0.0, -2.0, 3.5, 3.4]),
    "directional_mass",
    (0, 1),
    r"rows 0, 1: must be > 0 kg .*got 0\.0, -2\.0",
  ),
  (
    dict(directional_mass=[np.nan, 3500.0, 3.5, 3.4]),
    "directional_mass",
    (1,),
    r"look like grams",
  ),
  (
    dict(impulse=[[0.0, 0.0], nan2, [0, 0.3], [0.0, 0.0]]),
    "impulse",
    (0, 3),
    r"rows 0, 3: impulse must not be the zero vector",
  ),
  (
    dict(tool_velocity=[nan2, [0.0, 0.0], [0, 0.2], nan2]),
    "tool_velocity",
    (1,),
    r"row 1: tool_velocity must not be the zero vector",
  ),
  (
    dict(tool_velocity=[nan2, [400.0, 0.0], [0, 0.2], nan2]),
    "tool_velocity",
    (1,),
    r"look like mm/s",
  ),
  (
    dict(timestamp=[0.0, 3.0, 0.5, 2.0]),
    "timestamp",
    (3,),
    r"row 3: must be strictly later than the previous row of the same object",
  ),
  (
    dict(timestamp=[0.0, 1.0, 0.5, 1.0]),
    "timestamp",
    (3,),
    r"row 3: .*duplicated",
  ),
  (
    dict(timestamp=[0.0, np.nan, 0.5, 2.0]),
    "timestamp",
    (1,),
    r"row 1: value required \[s\]",
  ),
  (
    dict(pose_before=[[0, 0, 0], [0.1, 0, 28.6], [0.3, 0.2, -57.3], [0.1, 0, 0.5]]),
    "pose_before",
    (1, 2),
    r"rows 1, 2: \|theta\| must be <= 12.57 rad; .*degrees",
  ),
  (
    dict(pose_after=[[50.0, 0, 0.1], [0.1, 0, 0.5], [0.3, 0.25, -0.9], [0.12, 0.01, 0.52]]),
    "pose_after",
    (0,),
    r"row 0: \|x\| and \|y\| must be <= 10 m; .*millimetres",
  ),
  (
    dict(contact_point=[[-100.0, 0], [-0.1, 0.02], [0, -0.05], [-0.1, 0]]),
    "contact_point",
    (0,),
    r"row 0: must be within 2 m of the CoM .*millimetres .*got 100\.0",
  ),
  (
    dict(impulse=[[np.inf, 0.0], nan2, [0, 0.3], [0.2, 0.01]]),
    "impulse",
    (0,),
    r"row 0: infinite values are not allowed",
  ),
  (
    dict(object_id=["box1", "", "box2", "box1"]),
    "object_id",
    (1,),
    r"row 1: object_id must be a non-empty string",
  ),
  (
    dict(object_id=["box1", "box1", "box\n2", "box1"]),
    "object_id",
    (2,),
    r"row 2: object_id must not contain control characters",
  ),
  (
    dict(force_trace=[np.array([[0.0, 1, 0], [0.0, 2, 0]]), None, None, None]),
    "force_trace",
    (0,),
    r"row 0: sample times .* strictly increasing",
  ),
  (
    dict(pose_track=[None, None, np.array([[0.0, 300.0, 200.0, -1.0]]), None]),
    "pose_track",
    (2,),
    r"row 2: \|x\| and \|y\| must be <= 10 m",
  ),
]


@pytest.mark.parametrize("overrides, column, rows, message", VALUE_ERRORS)
def test_value_errors_name_column_rows_and_rule(overrides, column, rows, message):
  with pytest.raises(LogError, match=message) as info:
    make_log(**overrides)
  assert info.value.column == column
  assert info.value.rows == rows


def test_errors_are_reported_together():
  with pytest.raises(LogError) as info:
    make_log(
      directional_mass=[np.nan, -1.0, 3.5, 3.4],
      contact_point=[[-100.0, 0], [-0.1, 0.02], [0, -0.05], [-0.1, 0]],
    )
  assert {column for column, _, _ in info.value.problems} == {"directional_mass", "contact_point"}
  assert len(str(info.value).splitlines()) == 2


def test_timestamps_are_ordered_per_object_only():
  # Row 2 (box2) is earlier than row 1 (box1): allowed, they are different objects.
  assert make_log(timestamp=[0.0, 1.0, 0.5, 2.0]).timestamp[2] == 0.5


def test_small_angles_in_degrees_can_be_loosened_or_tightened():
  columns = valid_columns(
    pose_after=[[0.05, 0, 0.1], [0.1, 0, 0.5], [0.3, 0.25, 5.0], [0.12, 0.01, 0.52]]
  )
  assert len(PokeLog.from_arrays(**columns)) == 4  # 5 rad passes the default 4 pi
  with pytest.raises(LogError, match=r"row 2: \|theta\| must be <= 3.142 rad"):
    PokeLog.from_arrays(**columns, ranges=PlausibleRanges(max_abs_angle=math.pi))


def test_wrong_shape():
  with pytest.raises(
    LogError,
    match=r"'pose_before': expected shape \('N', 3\) = \(4, 3\) "
    r"\[m, m, rad\], got \(4, 2\)",
  ):
    make_log(pose_before=np.zeros((4, 2)))
  with pytest.raises(LogError, match=r"'directional_mass': expected shape \('N',\) = \(4,\)"):
    make_log(directional_mass=3.5)


def test_empty_log():
  empty = dict(
    pose_before=np.zeros((0, 3)),
    contact_point=np.zeros((0, 2)),
    pose_after=np.zeros((0, 3)),
    timestamp=None,
  )
  with pytest.raises(LogError, match="empty log: a poke log needs at least one poke"):
    make_log(object_id=[], **empty)


def write_csv(path, header, rows):
  path.write_text("\n".join([",".join(header), *(",".join(r) for r in rows)]) + "\n")
  return path


HAND_HEADER = [
  "object_id",
  "x_before_m",
  "y_before_m",
  "theta_before_rad",
  "contact_x_m",
  "contact_y_m",
  "impulse_x_Ns",
  "impulse_y_Ns",
  "x_after_m",
  "y_after_m",
  "theta_after_rad",
]
HAND_ROW = ["mug", "0", "0", "0", "-0.05", "0", "0.4", "0", "0.1", "0", "0.05"]


def test_csv_missing_column(tmp_path):
  header, row = HAND_HEADER[:-1], HAND_ROW[:-1]
  with pytest.raises(LogError, match="missing column 'theta_after_rad'; required columns are"):
    load_log(write_csv(tmp_path / "p.csv", header, [row]))


def test_csv_missing_half_of_a_pair(tmp_path):
  header = [h for h in HAND_HEADER if h != "impulse_y_Ns"]
  row = [c for h, c in zip(HAND_HEADER, HAND_ROW) if h != "impulse_y_Ns"]
  with pytest.raises(LogError, match="missing column 'impulse_y_Ns' .*goes with 'impulse_x_Ns'"):
    load_log(write_csv(tmp_path / "p.csv", header, [row]))


def test_csv_unknown_column_is_not_dropped(tmp_path):
  header = [h.replace("x_before_m", "x_before_mm") for h in HAND_HEADER]
  with pytest.raises(LogError, match="unknown column.*'x_before_mm'.*allowed columns are"):
    load_log(write_csv(tmp_path / "p.csv", header, [HAND_ROW]))


def test_csv_bad_number_names_row_and_line(tmp_path):
  rows = [HAND_ROW, [c.replace("0.4", "0,4") if i == 6 else c for i, c in enumerate(HAND_ROW)]]
  with pytest.raises(LogError, match=r"row 1 \(file line 3\): 12 cells for 11 columns"):
    load_log(write_csv(tmp_path / "p.csv", HAND_HEADER, rows))
  rows = [HAND_ROW, ["mug", "0", "0", "0", "-0.05", "0", "abc", "0", "0.1", "0", "0.05"]]
  with pytest.raises(
    LogError, match=r"'impulse_x_Ns', row 1 \(file line 3\): 'abc' is not a number"
  ):
    load_log(write_csv(tmp_path / "p.csv", HAND_HEADER, rows))


def test_csv_millimetres_are_caught_on_load(tmp_path):
  row = ["mug", "250", "100", "0", "-50", "0", "0.4", "0", "260", "100", "0.05"]
  with pytest.raises(LogError) as info:
    load_log(write_csv(tmp_path / "p.csv", HAND_HEADER, [row]))
  assert {c for c, _, _ in info.value.problems} == {"pose_before", "pose_after", "contact_point"}
  assert "millimetres" in str(info.value)


def test_empty_csv(tmp_path):
  with pytest.raises(LogError, match="empty log"):
    load_log(write_csv(tmp_path / "p.csv", HAND_HEADER, []))


# --- flags -----------------------------------------------------------------


def test_missed_pokes_are_flagged_not_dropped():
  log = make_log(
    pose_after=[[0.05, 0, 0.1], [0.1004, -0.0003, 0.502], [np.nan] * 3, [0.12, 0.01, 0.52]]
  )
  assert len(log) == 4  # loading keeps every row
  flags = flag_rows(log)
  assert flags.missed.tolist() == [False, True, False, False]
  assert flags.non_finite.tolist() == [False, False, True, False]
  assert flags.usable.tolist() == [True, False, False, True]
  assert flags.reasons() == ("", "missed", "non_finite", "")
  assert flags.describe().splitlines() == [
    "2 of 4 rows usable",
    "missed: row 1",
    "non_finite: row 2",
  ]
  assert log.select(flags.usable).object_id.tolist() == ["box1", "box1"]


def test_missed_threshold_follows_the_noise_level():
  log = make_log(
    pose_after=[[0.05, 0, 0.1], [0.1004, -0.0003, 0.502], [0.3, 0.25, -0.9], [0.12, 0.01, 0.52]]
  )
  assert not flag_rows(log, position_tolerance=1e-4).missed[1]  # 0.5 mm moved
  assert not flag_rows(log, angle_tolerance=1e-3).missed[1]  # 2 mrad turned
  assert flag_rows(log, position_tolerance=1e-3, angle_tolerance=5e-3).missed[1]


def test_missed_uses_the_wrapped_angle():
  log = make_log(
    pose_before=[[0, 0, math.pi - 1e-4], [0.1, 0, 0.5], [0.3, 0.2, -1], [0.1, 0, 0.5]],
    pose_after=[[0, 0, -math.pi + 1e-4], [0.2, 0, 0.5], [0.3, 0.25, -0.9], [0.12, 0.01, 0.52]],
  )
  assert flag_rows(log).missed.tolist() == [True, False, False, False]


def test_unvalidated_log_non_finite_covers_inputs():
  columns = valid_columns(impulse=[nan2, nan2, [0, 0.3], [0.2, 0.01]])
  del columns["meta"]
  flags = flag_rows(PokeLog(**columns))  # row 0 has neither impulse nor velocity
  assert flags.non_finite.tolist() == [True, False, False, False]


# --- immutability ----------------------------------------------------------


def test_nothing_is_modified_in_place():
  pose_before = np.array(valid_columns()["pose_before"])
  meta = {"robot": "panda", "gains": [1, 2]}
  log = make_log(pose_before=pose_before, meta=meta, **traces_for(4))
  assert pose_before.flags.writeable  # the caller's array is untouched ...
  pose_before[0, 0] = 9.0
  assert log.pose_before[0, 0] == 0.0  # ... and not shared
  for array in (
    log.pose_before,
    log.impulse,
    log.object_id,
    log.timestamp,
    log.force_trace.samples,
    log.pose_track.lengths,
  ):
    assert not array.flags.writeable
    with pytest.raises(ValueError):
      array[0] = 0
  with pytest.raises(TypeError):
    log.meta["robot"] = "ur5"
  assert log.meta["gains"] == (1, 2)
  meta["robot"] = "ur5"
  assert log.meta["robot"] == "panda"
  with pytest.raises(AttributeError):
    log.impulse = np.zeros((4, 2))
  before = log.pose_after.copy()
  relative_displacement(log), flag_rows(log), log.select(flag_rows(log).usable), log.by_object()
  np.testing.assert_array_equal(log.pose_after, before)
  assert not flag_rows(log).missed.flags.writeable


# --- helpers ---------------------------------------------------------------


def test_relative_displacement_hand_computed():
  log = make_log(
    pose_before=[[1.0, 2.0, math.pi / 2], [0, 0, 3.0], [0, 0, 0], [0.5, 0.5, -math.pi / 4]],
    pose_after=[[1.0, 3.0, math.pi / 2 + 0.1], [0, 0, -3.0], [0, 0, -math.pi], [1.5, 0.5, 0]],
    timestamp=None,
  )
  expected = [
    [1.0, 0.0, 0.1],  # moved +y in the world = +x of a body turned by pi/2
    [0.0, 0.0, 2 * math.pi - 6.0],  # 3 -> -3 rad is +0.283 rad, not -6
    [0.0, 0.0, math.pi],  # -pi wraps to +pi: the interval is (-pi, pi]
    [math.sqrt(0.5), math.sqrt(0.5), math.pi / 4],
  ]
  np.testing.assert_allclose(relative_displacement(log), expected, atol=_TOLERANCE)


def test_select_subset_by_object_len():
  log = make_log(**traces_for(4))
  assert len(log) == 4
  picked = log.subset([3, 0])
  assert picked.object_id.tolist() == ["box1", "box1"]
  np.testing.assert_array_equal(picked.timestamp, [2.0, 0.0])
  assert picked.force_trace.lengths.tolist() == [0, 3]
  groups = log.by_object()
  assert list(groups) == ["box1", "box2"]
  assert [len(g) for g in groups.values()] == [3, 1]
  assert groups["box2"].pose_track.row(0).tolist() == [[0.0, 0.3, 0.2, -1.0]]
  assert log.select(np.array([False, True, False, False])).equals(log.subset([1]))
  with pytest.raises(TypeError, match="boolean mask"):
    log.select([0, 1, 0, 0])
  with pytest.raises(TypeError, match="use select"):
    log.subset(np.ones(4, dtype=bool))


def test_concatenate():
  log = make_log()
  with_traces = make_log(**traces_for(4), timestamp=[10.0, 11.0, 12.0, 13.0])
  joined = concatenate([log, with_traces])
  assert len(joined) == 8
  assert joined.force_trace.lengths.tolist() == [0, 0, 0, 0, 3, 0, 0, 0]
  assert joined.subset(np.arange(4, 8)).equals(with_traces)
  by_object = joined.by_object()
  assert (
    concatenate([by_object["box1"], by_object["box2"]])
    .by_object()["box2"]
    .equals(by_object["box2"])
  )


def test_concatenate_refuses_ambiguity():
  log = make_log()
  with pytest.raises(LogError, match="different meta; pass meta="):
    concatenate([log, make_log(meta={"robot": "ur5"}, timestamp=[5.0, 6.0, 7.0, 8.0])])
  assert len(concatenate([log, make_log(meta={}, timestamp=[5.0, 6.0, 7.0, 8.0])], meta={})) == 8
  with pytest.raises(LogError, match="timestamps must be in all logs or in none"):
    concatenate([log, make_log(timestamp=None)])
  with pytest.raises(LogError, match="strictly later"):
    concatenate([log, log])  # the same pokes twice: duplicated timestamps


def test_trace_from_rows_checks_channels():
  with pytest.raises(LogError, match=r"row 1: trace samples must have shape \(T, 3\)"):
    Trace.from_rows([None, np.zeros((2, 4))], 3)


# --- property: random valid logs round-trip exactly -----------------------

_finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def random_logs(draw):
  num_rows = draw(st.integers(1, 6))
  ids = draw(
    st.lists(
      st.text(
        st.characters(codec="utf-8", categories=["L", "N", "P", "S", "Zs"]),
        min_size=1,
        max_size=6,
      ),
      min_size=1,
      max_size=3,
    )
  )
  object_id = [draw(st.sampled_from(ids)) for _ in range(num_rows)]

  def floats(shape, bound):
    return np.array(
      draw(
        st.lists(
          st.floats(-bound, bound, **_finite),
          min_size=int(np.prod(shape)),
          max_size=int(np.prod(shape)),
        )
      )
    ).reshape(shape)

  def nonzero_pairs(bound):
    return floats((num_rows, 2), bound) + np.array([bound * 1.5, 0.0])  # never the zero vector

  kinds = draw(
    st.lists(st.sampled_from(["impulse", "velocity", "both"]), min_size=num_rows, max_size=num_rows)
  )
  kinds = np.array(kinds)
  impulse = np.where((kinds == "velocity")[:, None], np.nan, nonzero_pairs(2.0))
  tool_velocity = np.where((kinds == "impulse")[:, None], np.nan, nonzero_pairs(1.0))
  mass = np.array(
    draw(st.lists(st.floats(0.1, 20.0, **_finite), min_size=num_rows, max_size=num_rows))
  )
  mass = np.where(kinds == "impulse", np.nan, mass)
  pose_after = floats((num_rows, 3), 3.0)
  pose_after[draw(st.lists(st.integers(0, num_rows - 1), max_size=1)), :] = np.nan  # a lost outcome

  def traces(num_channels, bound):
    rows = []
    for _ in range(num_rows):
      length = draw(st.integers(0, 4))
      times = np.cumsum(
        np.array(draw(st.lists(st.floats(1e-3, 1.0, **_finite), min_size=length, max_size=length)))
      )
      rows.append(np.column_stack([times, floats((length, num_channels - 1), bound)]))
    return rows

  with_traces = draw(st.booleans())
  json_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(**_finite),
    st.text(max_size=8),
  )
  return PokeLog.from_arrays(
    object_id=object_id,
    pose_before=floats((num_rows, 3), 3.0),
    contact_point=floats((num_rows, 2), 1.4),
    impulse=impulse,
    tool_velocity=tool_velocity,
    directional_mass=mass,
    pose_after=pose_after,
    timestamp=np.cumsum(np.arange(1, num_rows + 1) * 0.37) if draw(st.booleans()) else None,
    force_trace=traces(3, 50.0) if with_traces else None,
    pose_track=traces(4, 3.0) if with_traces else None,
    meta=draw(
      st.dictionaries(
        st.text(max_size=6),
        st.one_of(json_values, st.lists(json_values, max_size=3)),
        max_size=3,
      )
    ),
  )


@settings(
  max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(log=random_logs(), suffix=st.sampled_from([".csv", ".npz"]))
def test_property_round_trip_is_exact(tmp_path, log, suffix):
  path = tmp_path / f"random{suffix}"
  save_log(log, path, overwrite=True)
  back = load_log(path)
  assert back.equals(log)
  assert validate(back) is back
