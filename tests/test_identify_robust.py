"""Identification on logs as users have them: missed hits, implausible fits, batches, missing angles.

References: the shortest slide's closed form v^2 / (2 g mu_max); C MuJoCo straight
hits (`synthetic.straight_hit_logs`) with known mu_d and e_r; the same log fitted
through `identify` and `identify_batch`; the contour's entry points by hand.
"""

import inspect
import math

import numpy as np
import pytest
from scipy.stats import t as student_t

from jaxpoke import GRAVITY, TABLE_I
from jaxpoke.identification.flags import MissedRule, flag_log
from jaxpoke.identify import (Bounds, DEFAULT_BOUNDS, IdentificationError, identify,
                              identify_batch, straight_hit_log)
from jaxpoke.logs import PokeLog, concatenate
from jaxpoke.synthetic import straight_hit_logs, synthetic_log

# The targets for 70%-missed logs.
MU_D_TOLERANCE = 0.05
GOOD_ROWS_REJECTED = 0.05
# Estimates of one log through identify and identify_batch (float32 rounding).
AGREEMENT = 1e-5
SE_AGREEMENT = 1e-3  # their errors: float32 sums over differently padded rows
NOISE = dict(noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.1, missed_frac=0.1)
E_R = 0.3


def test_missed_threshold_scales_with_the_poke():
  """A row is missed below ratio x v^2 / (2 g mu_max): 6 mm after a fast hit, kept after a slow one."""
  mass, rule = 0.3, MissedRule()
  speeds = np.array([1.5, 0.3, 1.5, 0.005])  # CoM speed from the measured impulse [m/s]
  moved = np.array([0.006, 0.006, 0.2, 0.1])
  log = PokeLog.from_arrays(
    object_id=["a"] * 4, pose_before=np.zeros((4, 3)), contact_point=np.tile([-0.1, 0.0], (4, 1)),
    pose_after=np.column_stack([moved, np.zeros(4), np.full(4, np.nan)]),
    impulse=np.column_stack([speeds * mass, np.zeros(4)]),
  )
  flags = flag_log(mass, log, rule, DEFAULT_BOUNDS, 0.0, np.zeros(4))
  shortest = speeds**2 / (2 * GRAVITY * DEFAULT_BOUNDS.mu_d[1])
  np.testing.assert_allclose(flags.shortest_slide, shortest, rtol=1e-12)
  assert rule.ratio * shortest[0] > 0.006 > rule.ratio * shortest[1]
  assert flags.reason.tolist() == ["missed", "", "", "no_contact"]
  assert not flags.angle_observed.any()


@pytest.fixture(scope="module")
def straight_hits():
  """Three boxes, 20 MuJoCo straight hits each, 70% of them missed (moved 0 to 6 mm)."""
  mus = (0.3, 0.45, 0.25)
  truths = [TABLE_I[f"box{k}"].replace(mu_d=np.float32(mu)) for k, mu in zip((1, 2, 3), mus)]
  logs = straight_hit_logs(truths, 20, 0, missed_frac=0.7, e_r=E_R,
                           object_ids=["box1", "box2", "box3"])
  guesses = {f"box{k}": TABLE_I[f"box{k}"].replace(mu_d=np.float32(0.6)) for k in (1, 2, 3)}
  return logs, guesses, np.array(mus)


def _missed_truth(log):
  missed = np.zeros(len(log), bool)
  missed[list(log.meta["synthetic"]["missed_rows"])] = True
  return missed


def test_seventy_percent_missed_hits_are_rejected(straight_hits):
  logs, guesses, mus = straight_hits
  table = identify_batch(guesses, concatenate(logs, meta={}), fit=("mu_d",), e_r=E_R,
                         contact_delay=1e-3)
  good_rejected = good = 0
  for (name, result), log, mu in zip(table.items(), logs, mus):
    missed = _missed_truth(log)
    assert missed.mean() == pytest.approx(0.7)
    flags = np.array(result.row_flags)
    assert np.all(flags[missed] != ""), (name, flags)
    good_rejected += np.sum(flags[~missed] != "")
    good += np.sum(~missed)
    assert result.valid, result.reason
    assert abs(result.mu_d / mu - 1) < MU_D_TOLERANCE, (name, result.mu_d, mu)
  assert good_rejected / good <= GOOD_ROWS_REJECTED
  # The fixed 1 mm rule keeps most of these missed hits in.
  old = flag_log(0.2, logs[0], MissedRule(ratio=0.0), DEFAULT_BOUNDS, 0.0, np.zeros(20))
  assert np.sum(old.usable & _missed_truth(logs[0])) >= 5


def test_tool_speeds_alone_report_the_combination(straight_hits):
  logs, guesses, mus = straight_hits
  table = identify_batch(guesses, logs, fit=("mu_d", "e_r"), contact_delay=1e-3)
  for (name, result), mu in zip(table.items(), mus):
    combo = result.combination
    assert combo is not None and combo.ties == ("mu_d", "e_r")
    assert abs(combo.value / ((1 + E_R) ** 2 / mu) - 1) < MU_D_TOLERANCE
    assert math.isnan(result.mu_d) and math.isnan(result.e_r) and result.valid
    assert "measured impulse" in combo.separate_with and combo.name in result.message


def test_a_fit_on_a_bound_is_invalid():
  """mu_d = 2.5 lies outside the default bounds: the fit ends on 1.5 and says so."""
  log = synthetic_log(TABLE_I["box1"].replace(mu_d=np.float32(2.5)), 10, 3, speed_range=(1.5, 2.5),
                      **NOISE)
  result = identify(TABLE_I["box1"], log, fit=("mu_d",))
  assert not result.valid and "mu_d = 1.5 (its upper bound)" in result.reason
  assert result.mu_d == pytest.approx(1.5, rel=1e-2)
  wider = identify(TABLE_I["box1"], log, fit=("mu_d",), bounds=Bounds(mu_d=(0.01, 4.0)))
  assert wider.valid, wider.reason
  assert abs(wider.mu_d / 2.5 - 1) < MU_D_TOLERANCE


def test_a_log_mostly_rejected_is_invalid():
  # An outlier threshold of 1 robust scale rejects most rows of any log.
  log = synthetic_log(TABLE_I["box1"], 10, 4, noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.0)
  result = identify(TABLE_I["box1"], log, fit=("mu_d",), outlier_k=1.0)
  n_out = int(result.outlier.sum())
  assert n_out > 5 and not result.valid
  assert f"{n_out} of the 10 rows that moved were rejected as outliers" in result.reason


def test_batch_reports_a_bad_log_and_agrees_with_identify():
  good = synthetic_log(TABLE_I["box1"].replace(mu_d=np.float32(0.37)), 12, 6, **NOISE)
  stuck = PokeLog.from_arrays(object_id=["stuck"] * 4, pose_before=np.zeros((4, 3)),
                              contact_point=np.tile([-0.1, 0.0], (4, 1)),
                              pose_after=np.zeros((4, 3)), impulse=np.tile([0.2, 0.0], (4, 1)))
  batch = identify_batch([TABLE_I["box1"]] * 2, [good, stuck], fit=("mu_d", "support"))
  assert not batch.valid[1] and "no usable rows" in batch.reason[1]
  assert math.isnan(batch.mu_d[1]) and batch.valid[0]
  single = identify(TABLE_I["box1"], good, fit=("mu_d", "support"))
  for name in ("mu_d", "support_spread"):
    np.testing.assert_allclose(getattr(batch[0], name), getattr(single, name), rtol=AGREEMENT)
  for name in ("mu_d_se", "support_spread_se"):
    np.testing.assert_allclose(getattr(batch[0], name), getattr(single, name), rtol=SE_AGREEMENT)
  assert batch[0].row_flags == single.row_flags
  shared = ("model", "fit", "e_r", "pose_noise", "model_error", "loss", "iterations", "outlier_k",
            "jacobian", "step", "span", "flag_options", "bounds", "contact_delay")
  a, b = inspect.signature(identify).parameters, inspect.signature(identify_batch).parameters
  assert {k: a[k].default for k in shared} == {k: b[k].default for k in shared}


def test_object_table_fits_one_log_of_many_objects():
  a = synthetic_log(TABLE_I["box1"].replace(mu_d=np.float32(0.3)), 8, 7, object_ids=["a"], **NOISE)
  b = synthetic_log(TABLE_I["box1"].replace(mu_d=np.float32(0.45)), 8, 8, object_ids=["b"],
                    **NOISE)
  c = synthetic_log(TABLE_I["box1"], 8, 9, object_ids=["c"], **NOISE)
  log = concatenate([a, b, c], meta={})
  table = {"a": TABLE_I["box1"], "b": TABLE_I["box1"], "cylinder": TABLE_I["cylinder"]}
  out = identify_batch(table, log, fit=("mu_d",))
  assert list(out) == ["a", "b", "c", "cylinder"]
  assert out["a"].object_id == "a" and abs(out["a"].mu_d / 0.3 - 1) < 0.05
  assert abs(out["b"].mu_d / 0.45 - 1) < 0.05 and len(out["b"].row_flags) == 8
  assert not out["c"].valid and "no guess for object 'c'" in out["c"].reason
  assert not out["cylinder"].valid and "no rows" in out["cylinder"].reason


def test_unobserved_end_angles_fit_on_positions():
  truth = TABLE_I["box1"].replace(mu_d=np.float32(0.35))
  log = synthetic_log(truth, 12, 11, noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.0)
  after = np.array(log.pose_after)
  after[::2, 2] = np.nan
  partial = PokeLog.from_arrays(object_id=log.object_id, pose_before=log.pose_before,
                                contact_point=log.contact_point, pose_after=after,
                                impulse=log.impulse)
  result = identify(TABLE_I["box1"], partial, fit=("mu_d",))
  assert result.valid and set(result.row_flags) == {""}
  assert np.all(np.isnan(result.residuals[::2, 2])) and np.all(np.isfinite(result.residuals[:, :2]))
  assert abs(result.mu_d / 0.35 - 1) < MU_D_TOLERANCE


def test_interval_is_student_t():
  log = synthetic_log(TABLE_I["box1"].replace(mu_d=np.float32(0.4)), 8, 12, **NOISE)
  r = identify(TABLE_I["box1"], log, fit=("mu_d",))
  low, high = r.interval("mu_d", 0.9)
  q = student_t.ppf(0.95, r.dof)
  np.testing.assert_allclose([low, high], r.mu_d * np.exp(np.array([-1, 1]) * q * r.mu_d_se / r.mu_d))
  assert r.dof == r.n_used - 1
  with pytest.raises(IdentificationError, match="interval takes"):
    r.interval("friction")


def test_straight_hit_entry_points():
  box = TABLE_I["box1"]
  half = np.asarray(box.size)[:2] / 2
  start = np.zeros((3, 2))
  log = straight_hit_log(box, "b", start, start + [0.3, 0.0], [1.0, 1.0, 1.0], [3.0, 3.0, 3.0],
                         [1.0, 0.0], start_angle=[0.0, np.pi / 2, 0.0],
                         lateral_offset=[0.0, 0.0, 0.01])
  # Along +x through the CoM: the -x face's centre. Heading 90 degrees: the hit runs along
  # the body's -y axis and enters at the +y face. Offset 1 cm to the left: (-L/2, 0.01).
  np.testing.assert_allclose(log.contact_point, [[-half[0], 0.0], [0.0, half[1]], [-half[0], 0.01]],
                             atol=1e-9)
  np.testing.assert_allclose(log.tool_velocity, [[1.0, 0.0], [0.0, -1.0], [1.0, 0.0]], atol=1e-12)
  assert np.all(np.isnan(log.pose_after[:, 2]))
  with pytest.raises(IdentificationError, match="misses the object's contour"):
    straight_hit_log(box, "b", start[:1], start[:1], [1.0], [3.0], [1.0, 0.0], lateral_offset=[1.0])
  with pytest.raises(IdentificationError, match="tool_speed must be finite and > 0"):
    straight_hit_log(box, "b", start[:1], start[:1], [0.0], [3.0], [1.0, 0.0])


def test_bad_options_say_what_is_allowed():
  log = synthetic_log(TABLE_I["box1"], 4, 10, corrupt_frac=0.0)
  for kwargs, text in ((dict(flag_options={"tolerance": 1}), "unknown keys"),
                       (dict(flag_options={"ratio": 2.0}), "below 1"),
                       (dict(model_error=(-1, 0)), "model_error must be two finite numbers >= 0"),
                       (dict(iterations=(4, 0)), "refit >= 1")):
    with pytest.raises(IdentificationError, match=text):
      identify(TABLE_I["box1"], log, **kwargs)
  with pytest.raises(IdentificationError, match="bounds.mu_d must be finite"):
    Bounds(mu_d=(0.5, 0.1))


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
  from jaxpoke import cache

  monkeypatch.setenv("JAXPOKE_CACHE_DIR", str(tmp_path / "root"))
  assert cache.cache_dir() == tmp_path / "root"
  monkeypatch.delenv("JAXPOKE_CACHE_DIR")
  monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
  if not (cache.sys.platform == "darwin" or cache.os.name == "nt"):
    assert cache.cache_dir() == tmp_path / "xdg" / "jaxpoke"
