"""Identification from logs made by C MuJoCo (the issue's validation, in small).

experiments/identify_mujoco.py runs the full study: 48 objects over 6 support
layouts, 10 pokes each, 2 mm / 0.01 rad pose noise, 10% corrupted and 10%
missed rows, fitted with the 2 ms pushes' contact delay. On the layouts
tested here it measured (seed 0, 8 objects each; median / p90):
mu_d 0.97 / 1.47% on the box's corners, 0.99 / 2.48% on 3 feet; support
spread 1.74 / 3.13% and 1.55 / 3.19%. Here 6 objects, 8 pokes each, keep
the test under a minute (measured: mu_d within 1.3%, spread within 3.5%).
"""

import numpy as np
import pytest

from jaxpoke import box
from jaxpoke.identify import identify_batch
from jaxpoke.sim.free_object import IMPULSE_DURATION, FreeObjectSim
from jaxpoke.synthetic import support_mjcf, synthetic_logs

# The targets (median over objects), and per-object bounds about 2x
# the study's p90s (8 pokes here, not 10).
MU_D_TOLERANCE = 0.02
SUPPORT_TOLERANCE = 0.05
MU_D_WORST = 0.05
SUPPORT_WORST = 0.1
# mu_d median error from 10 ms pushes with the contact delay (measured 0.6%).
DELAY_TOLERANCE = 0.015
# MuJoCo's static load shares on feet against objects.balanced_weights.
LOAD_SHARE_TOLERANCE = 1e-3

NOISE = dict(noise_xy=0.002, noise_theta=0.01, corrupt_frac=0.1, missed_frac=0.1)
TIMESTEP = 2e-4  # [s] (1e-4 in the study; rest poses move by ~0.4 mm between them)
N_POKES = 8
SPREAD_GUESS = 0.75
BOX = dict(mass=0.32, size=(0.240, 0.145, 0.100))  # Table I box 2


def _feet(pattern, spread):
  half = np.array(BOX["size"][:2]) / 2
  return np.asarray(pattern, float) * half * spread


CORNERS = [[1, -1], [1, 1], [-1, 1], [-1, -1]]
TRIPOD = [[1, 0], [-1, 1], [-1, -1]]


@pytest.fixture(scope="module")
def fits():
  """Box 2 on its corners (the box geom) and on 3 feet, mu_d and spreads of the study's ranges."""
  cases = [  # (contacts, pattern, true spread, mu_d)
    ("shape", CORNERS, 1.0, 0.25),
    ("shape", CORNERS, 1.0, 0.45),
    ("shape", CORNERS, 1.0, 0.35),
    ("support", TRIPOD, 0.6, 0.3),
    ("support", TRIPOD, 0.9, 0.4),
    ("support", TRIPOD, 0.75, 0.22),
  ]
  results = {}
  for contacts in ("shape", "support"):
    rows = [c for c in cases if c[0] == contacts]
    truths = [box(mu_d=mu, support=_feet(p, s), **BOX) for _, p, s, mu in rows]
    guesses = [box(mu_d=0.3, support=_feet(p, SPREAD_GUESS), **BOX) for _, p, _, _ in rows]
    logs = [
      synthetic_logs(
        [t],
        N_POKES,
        10 + i,
        engine="mujoco",
        mujoco_contacts=contacts,
        mujoco_timestep=TIMESTEP,
        **NOISE,
      )[0]
      for i, t in enumerate(truths)
    ]
    result = identify_batch(
      guesses, logs, fit=("mu_d", "support"), contact_delay=IMPULSE_DURATION / 2
    )
    mu = np.array([r[3] for r in rows])
    spread = np.array([r[2] for r in rows]) / SPREAD_GUESS
    results[contacts] = (result, mu, spread)
  return results


def test_mu_d_and_support_from_mujoco_logs(fits):
  mu_err = np.concatenate([np.abs(r.mu_d / mu - 1) for r, mu, _ in fits.values()])
  s_err = np.concatenate([np.abs(r.support_spread / s - 1) for r, _, s in fits.values()])
  assert np.median(mu_err) < MU_D_TOLERANCE, mu_err
  assert np.median(s_err) < SUPPORT_TOLERANCE, s_err
  assert np.all(mu_err < MU_D_WORST), mu_err
  assert np.all(s_err < SUPPORT_WORST), s_err


def test_corrupted_and_missed_rows_flagged(fits):
  result, _, _ = fits["shape"]
  assert np.all(result.missed.sum(1) == round(0.1 * N_POKES))
  assert np.all(result.outlier.sum(1) >= 1)  # the glitched row at least
  assert np.all(result.converged)


def test_feet_carry_the_balanced_load_at_rest():
  """support_mjcf: MuJoCo's static normal loads on the feet are objects.balanced_weights."""
  import mujoco

  obj = box(
    support=_feet(TRIPOD + [[0.2, 0.9]], 0.8) - [0.03, 0.01], com_offset=(0.03, 0.01), **BOX
  )
  sim = FreeObjectSim(support_mjcf(obj, TIMESTEP))
  sim.place((0.1, -0.2, 0.4), settle_time=0.2)
  m, d = sim.model, sim.data
  load, wrench = np.zeros(len(np.asarray(obj.support_points))), np.zeros(6)
  for c in range(d.ncon):
    mujoco.mj_contactForce(m, d, c, wrench)
    geom = d.contact[c].geom1 if d.contact[c].geom2 == m.geom("table").id else d.contact[c].geom2
    load[int(m.geom(geom).name.removeprefix("foot"))] += wrench[0]
  np.testing.assert_allclose(load / load.sum(), obj.support_weights, atol=LOAD_SHARE_TOLERANCE)
  np.testing.assert_allclose(load.sum(), BOX["mass"] * 9.81, rtol=1e-3)


def test_contact_delay_removes_the_long_push_bias():
  """10 ms pushes in MuJoCo (clean logs): friction acts while the force builds the impulse.

  Measured (seed below): mu_d errors -0.4 / -0.6 / -2.1% with contact_delay = 5 ms
  (half the push), +3.1 / +1.3 / +4.8% with the impulsive model.
  """
  duration = 0.01
  mus = np.array([0.25, 0.35, 0.45])
  truths = [box(mu_d=mu, **BOX) for mu in mus]
  logs = [
    synthetic_logs(
      [t],
      N_POKES,
      20 + i,
      engine="mujoco",
      mujoco_timestep=TIMESTEP,
      mujoco_impulse_duration=duration,
      noise_xy=0.0,
      noise_theta=0.0,
      corrupt_frac=0.0,
    )[0]
    for i, t in enumerate(truths)
  ]
  guesses = [t.replace(mu_d=np.float32(0.3)) for t in truths]
  err = {}
  for name, delay in (("delay", duration / 2), ("impulsive", None)):
    result = identify_batch(guesses, logs, fit=("mu_d",), contact_delay=delay)
    err[name] = np.median(np.abs(result.mu_d / mus - 1))
  assert err["delay"] < DELAY_TOLERANCE, err
  assert err["impulsive"] > 2 * err["delay"], err
