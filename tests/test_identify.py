"""Friction identification: closed forms, batch and single robust fits, online updates.

Synthetic logs from the coupled model (engine="model"): 2 mm / 0.01 rad pose
noise, 10% of the rows corrupted and 10% missed. The compiled fits are few and
shared through module fixtures (each compile of a coupled fit takes ~20 s).
"""

import math

import jax
import numpy as np
import pytest

from jaxpoke import TABLE_I, GRAVITY, delivered_impulse, slide
from jaxpoke.identify import (IdentificationError, closed_form_estimates, identify,
                              identify_batch, mu_d_closed_form, online_identifier,
                              poke_from_log, restitution_closed_form, slip_onset_time,
                              static_friction_from_force)
from jaxpoke.logs import PokeLog
from jaxpoke.synthetic import synthetic_log, synthetic_logs

# Validation targets (the issue's).
MU_D_TOLERANCE = 0.02  # median relative error over objects, 10 pokes
SUPPORT_TOLERANCE = 0.05
E_R_TOLERANCE = 0.05
# Fraction of fits whose truth lies within 2 SE (95% nominal, some slack for
# 50 fits and the robust refit).
MIN_COVERAGE = 0.8
CLOSED_FORM_TOLERANCE = 1e-6
PURE_SLIDE_TOLERANCE = 5e-3  # coupled pure slide vs eq. (32)
ONLINE_UPDATE_BUDGET_S = 0.02

NOISE = dict(noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.1, missed_frac=0.1)
N_OBJECTS, N_POKES = 50, 10


def _truths(n, seed):
  """Box 1 with random mu_d and support spread (the identification targets)."""
  base = TABLE_I["box1"]
  rng = np.random.default_rng(seed)
  mu = rng.uniform(0.2, 0.5, n)
  spread = rng.uniform(0.8, 1.1, n)
  objs = [base.replace(mu_d=np.float32(m), support_points=base.support_points * np.float32(s))
          for m, s in zip(mu, spread)]
  return objs, mu, spread


@pytest.fixture(scope="module")
def batch_fit():
  objs, mu, spread = _truths(N_OBJECTS, 0)
  logs = synthetic_logs(objs, N_POKES, 1, **NOISE)
  result = identify_batch([TABLE_I["box1"]] * N_OBJECTS, logs, fit=("mu_d", "support"))
  return result, logs, mu, spread


def test_batch_recovers_mu_d_and_support(batch_fit):
  result, _, mu, spread = batch_fit
  assert np.median(np.abs(result.mu_d / mu - 1)) < MU_D_TOLERANCE
  assert np.median(np.abs(result.support_spread / spread - 1)) < SUPPORT_TOLERANCE
  assert np.all(np.isnan(result.e_r))


def test_standard_errors_are_calibrated(batch_fit):
  result, _, mu, spread = batch_fit
  assert np.all(np.isfinite(result.mu_d_se)) and np.all(result.mu_d_se > 0)
  cover_mu = np.mean(np.abs(result.mu_d - mu) < 2 * result.mu_d_se)
  cover_s = np.mean(np.abs(result.support_spread - spread) < 2 * result.support_spread_se)
  assert cover_mu >= MIN_COVERAGE, cover_mu
  assert cover_s >= MIN_COVERAGE, cover_s


def test_outliers_and_missed_rows_reported(batch_fit):
  result, logs, _, _ = batch_fit
  hits = total = false = 0
  for i, log in enumerate(logs):
    truth = log.meta["synthetic"]
    corrupted = np.zeros(N_POKES, bool)
    corrupted[list(truth["corrupted_rows"])] = True
    missed = np.zeros(N_POKES, bool)
    missed[list(truth["missed_rows"])] = True
    np.testing.assert_array_equal(result.missed[i], missed)
    assert not np.any(result.outlier[i] & result.missed[i])  # missed rows never fitted
    hits += np.sum(result.outlier[i] & corrupted)
    total += corrupted.sum()
    false += np.sum(result.outlier[i] & ~corrupted)
    assert result.n_used[i] == N_POKES - missed.sum() - result.outlier[i].sum()
  assert hits / total >= 0.9
  assert false / (len(logs) * N_POKES) < 0.02
  assert result.residuals.shape == (N_OBJECTS, N_POKES, 3)
  assert len(result.message) == N_OBJECTS and "outliers" in result.message[0]


def test_restitution_from_velocity_logs():
  # Tool velocities identify only (1 + e_r)^2 / mu_d; 30% of the rows carry
  # a force-sensed impulse and pin mu_d.
  n = 16
  objs, mu, spread = _truths(n, 2)
  e_true = np.random.default_rng(3).uniform(0.3, 0.8, n)
  logs = synthetic_logs(objs, N_POKES, 4, mode="velocity", e_r=e_true, impulse_frac=0.3,
                        directional_mass=(2.0, 5.0), **NOISE)
  result = identify_batch([TABLE_I["box1"]] * n, logs, fit=("mu_d", "support", "e_r"))
  assert np.median(np.abs(result.e_r / e_true - 1)) < E_R_TOLERANCE
  assert np.median(np.abs(result.mu_d / mu - 1)) < MU_D_TOLERANCE
  # A log whose impulse rows all end up outliers cannot separate mu_d and e_r: invalid, said so.
  assert np.all(np.isfinite(result.e_r_se[result.valid])) and result.valid.mean() >= 0.8
  assert all("do not pin" in r for r, v in zip(result.reason, result.valid) if not v)


def test_single_identify_matches_truth_and_flags():
  objs, mu, spread = _truths(1, 5)
  log = synthetic_log(objs[0], 12, 6, **NOISE)
  result = identify(TABLE_I["box1"], log, fit=("mu_d", "support", "e_r"))
  assert abs(result.mu_d / mu[0] - 1) < 3 * MU_D_TOLERANCE
  assert abs(result.support_spread / spread[0] - 1) < 3 * SUPPORT_TOLERANCE
  assert math.isnan(result.e_r)  # impulse log: e_r never enters
  assert "e_r not identifiable" in result.message
  corrupted = list(log.meta["synthetic"]["corrupted_rows"])
  assert np.all(result.outlier[corrupted])
  assert np.flatnonzero(result.missed).tolist() == list(log.meta["synthetic"]["missed_rows"])
  assert result.residuals.shape == (12, 3)
  assert result.converged
  np.testing.assert_allclose(float(result.obj.mu_d), result.mu_d, rtol=1e-5)
  np.testing.assert_allclose(np.asarray(result.obj.support_points),
                             result.support_spread * np.asarray(TABLE_I["box1"].support_points),
                             rtol=1e-5)


def test_online_identifier_converges_and_is_cheap():
  objs, mu, spread = _truths(1, 7)
  log = synthetic_log(objs[0], 12, 8, noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.0)
  online = online_identifier(TABLE_I["box1"], fit=("mu_d", "support"), capacity=16, steps=2)
  state = online.init()
  state = online.update(state, poke_from_log(log, 0))  # compiles
  jax.block_until_ready(state)
  times = []
  import time
  for i in range(1, len(log)):
    t = time.perf_counter()
    state = jax.block_until_ready(online.update(state, poke_from_log(log, i)))
    times.append(time.perf_counter() - t)
  est = online.estimate(state)
  assert est["n_pokes"] == 12
  assert abs(est["mu_d"] / mu[0] - 1) < 3 * MU_D_TOLERANCE
  assert abs(est["support_spread"] / spread[0] - 1) < 3 * SUPPORT_TOLERANCE
  assert np.median(times) < ONLINE_UPDATE_BUDGET_S, times


# ---------------------------------------------------------------------------
# Closed forms.


def test_eq32_exact_and_on_a_pure_slide():
  mu, v = 0.31, np.array([0.5, 0.9, 1.3])
  np.testing.assert_allclose(mu_d_closed_form(v, v * v / (2 * GRAVITY * mu)), mu,
                             rtol=CLOSED_FORM_TOLERANCE)
  assert np.isnan(mu_d_closed_form(1.0, 0.0))
  obj = TABLE_I["box2"]
  rest = np.asarray(slide(obj, np.array([[0.8, 0.0, 0.0]]), "coupled"))[0]
  assert abs(mu_d_closed_form(0.8, np.hypot(*rest[:2])) / float(obj.mu_d) - 1) < PURE_SLIDE_TOLERANCE


def test_eq33_exact():
  m, lam, e, tool = 0.21, np.array([2.0, 3.5, 6.0]), 0.6, np.array([0.4, 0.7, 1.0])
  speed = delivered_impulse(tool, m, lam, e) / m
  np.testing.assert_allclose(restitution_closed_form(speed, tool, m, lam), e,
                             rtol=CLOSED_FORM_TOLERANCE)


def test_closed_form_estimates_on_log():
  log = synthetic_log(TABLE_I["box1"], 8, 9, noise_xy=0.0, noise_theta=0.0, corrupt_frac=0.0)
  est = closed_form_estimates(TABLE_I["box1"], log)
  # Eq. (32) ignores spin: biased but the right magnitude.
  assert 0.5 < est["mu_d_median"] / float(TABLE_I["box1"].mu_d) < 1.2


def test_static_friction_at_slip_onset():
  m, mu_s = 0.9, 0.45
  t = np.linspace(0, 1, 201)
  force = np.minimum(10 * t, mu_s * m * GRAVITY)  # ramp to breakaway, then holds
  force = np.where(t > 0.5, 0.8 * mu_s * m * GRAVITY, force)  # kinetic after onset
  trace = np.stack([t, force * 0.6, force * 0.8], 1)
  track = np.stack([t, np.where(t > 0.5, t - 0.5, 0.0), 0 * t, 0 * t], 1)
  onset = slip_onset_time(track)
  assert abs(static_friction_from_force(trace, m, onset) - mu_s) < 1e-9
  assert abs(static_friction_from_force(trace, m) - mu_s) < 1e-9


# ---------------------------------------------------------------------------
# Error paths (all raise before anything is compiled).


@pytest.fixture(scope="module")
def small_log():
  return synthetic_log(TABLE_I["box1"], 4, 10, corrupt_frac=0.0, noise_xy=0.0, noise_theta=0.0)


def test_empty_log(small_log):
  with pytest.raises(IdentificationError, match="empty"):
    identify(TABLE_I["box1"], small_log.subset(np.array([], int)))


def test_no_usable_rows(small_log):
  stuck = PokeLog.from_arrays(object_id=small_log.object_id, pose_before=small_log.pose_before,
                              contact_point=small_log.contact_point,
                              pose_after=small_log.pose_before, impulse=small_log.impulse)
  with pytest.raises(IdentificationError, match="no usable rows"):
    identify(TABLE_I["box1"], stuck)


def test_fewer_pokes_than_parameters(small_log):
  with pytest.raises(IdentificationError, match="2 usable pokes for 4 parameters"):
    identify(TABLE_I["box1"], small_log.subset(np.array([0, 1])),
             fit=("mu_d", "support", "com_offset"))


def test_nan_guess(small_log):
  with pytest.raises(IdentificationError, match="non-finite"):
    identify(TABLE_I["box1"].replace(mu_d=np.float32(np.nan)), small_log)
  with pytest.raises(IdentificationError, match="non-finite"):
    identify_batch([TABLE_I["box1"].replace(mu_d=np.float32(np.nan))], [small_log])


def test_velocity_only_confounds_mu_and_restitution():
  # Tool velocities alone identify (1 + e_r)^2 / mu_d (scaling law): reported, not refused.
  log = synthetic_log(TABLE_I["box1"], 6, 11, mode="velocity", corrupt_frac=0.0)
  result = identify(TABLE_I["box1"], log, fit=("mu_d", "e_r"))
  truth = (1 + 0.5) ** 2 / float(TABLE_I["box1"].mu_d)
  assert result.combination.name == "(1 + e_r)^2 / mu_d"
  assert abs(result.combination.value / truth - 1) < 3 * MU_D_TOLERANCE
  assert math.isnan(result.mu_d) and math.isnan(result.e_r)
  with pytest.raises(IdentificationError, match="pass e_r="):
    identify(TABLE_I["box1"], log, fit=("mu_d",))


def test_bad_options(small_log):
  for kwargs, text in ((dict(model="fast"), "coupled"), (dict(loss="l1"), "loss"),
                       (dict(fit=("friction",)), "fit must name"), (dict(solver="adam"), "solver"),
                       (dict(jacobian="numeric"), "jacobian")):
    with pytest.raises(IdentificationError, match=text):
      identify(TABLE_I["box1"], small_log, **kwargs)


def test_multi_object_log_and_mismatched_batch(small_log):
  other = synthetic_log(TABLE_I["box1"], 4, 12, corrupt_frac=0.0, object_ids=["other"])
  from jaxpoke.logs import concatenate
  both = concatenate([small_log, other], meta={})
  with pytest.raises(IdentificationError, match="holds 2 objects"):
    identify(TABLE_I["box1"], both)
  with pytest.raises(IdentificationError, match="one log per object"):
    identify_batch([TABLE_I["box1"]] * 2, [small_log])
  with pytest.raises(IdentificationError, match="one structure"):
    identify_batch([TABLE_I["box1"], TABLE_I["cylinder"]], [small_log, small_log])


def test_synthetic_log_options():
  with pytest.raises(ValueError, match="mode"):
    synthetic_log(TABLE_I["box1"], 3, 0, mode="force")
  with pytest.raises(ValueError, match="engine"):
    synthetic_log(TABLE_I["box1"], 3, 0, engine="drake")
  log = synthetic_log(TABLE_I["box1"], 10, 0, mode="velocity", impulse_frac=0.3)
  assert np.isfinite(log.tool_velocity).all() and np.isfinite(log.impulse).all(1).sum() == 3
