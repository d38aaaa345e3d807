"""The controller's per-poke estimates: the impact window, the slide gain, the restitution.

Each poke's tactile trace and camera poses update an `ImpactEstimates` state
(`init_estimates`, then `with_contact_window`, `with_restitution`,
`with_slide_gain`); the next poke's impulse is planned with `slide_gain`,
`contact_loss` and `ImpactEstimates.restitution`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from jaxpoke.objects import GRAVITY
from jaxpoke.sim.config import EstimateConfig

# [s] tool-object contact ticks further apart than this are separate touches:
# the impact is the first run, and only it is the tactile impulse. After a
# poke of a few mm the tool can stay against the object, or touch it again,
# for seconds; over the whole span the "impulse" reads several times the
# planned one for no momentum change (a push against static friction).
CONTACT_RUN_GAP = 0.1
# [s] the longest impact: the first run is cut this long after its first
# tick (every other poke of the accuracy table touched for 14-39 ms). On a cut
# poke the 100 Hz tactile samples overlapping the cut still count whole, so up
# to 10 ms of the push's force is read past it.
IMPACT_WINDOW = 0.06
# [s] prior of the tool-object contact window (EstimateConfig.contact_loss):
# Box 1's windows in the episode scene were 30-40 ms.
CONTACT_TIME_PRIOR = 0.03
# Relative scatter of one poke's slide gain in MuJoCo (Box 1: 0.035 in log),
# and of the prior across objects (0.83-0.90): the online estimate's weights.
SLIDE_GAIN_SCATTER = 0.035
SLIDE_GAIN_PRIOR_SCATTER = 0.04
MIN_TOOL_SPEED = 0.05  # [m/s] slower measured tool speeds give no e_r sample


def contact_runs(times, gap: float = CONTACT_RUN_GAP) -> list[tuple[float, float]]:
  """Contact ticks `times` [s] (ascending) grouped into touches: (first, last)
  [s] of each run whose consecutive ticks are at most `gap` [s] apart."""
  runs: list[list[float]] = []
  for t in times:
    if runs and t - runs[-1][1] <= gap:
      runs[-1][1] = t
    else:
      runs.append([t, t])
  return [(a, b) for a, b in runs]


def impact_window(times, gap: float = CONTACT_RUN_GAP, longest: float = IMPACT_WINDOW):
  """The impact's contact window in a poke's contact ticks `times` [s] (not empty):
  (t0, t1, held, later). [t0, t1] is the first touch (contact_runs with `gap`),
  cut `longest` [s] after t0; held [s]: that touch's full length; later: the
  touches after it, (first, last) [s] each."""
  if not len(times):
    raise ValueError("impact_window needs the contact ticks of a poke that touched, got none")
  (t0, end), *later = contact_runs(times, gap)
  return t0, min(end, t0 + longest), end - t0, later


def slide_gain_observation(
  travel: float, planned_travel: float, tactile: float, planned_impulse: float, camera: float
) -> tuple[float, float]:
  """One poke's slide gain and its weight (EstimateConfig.slide_gain).

  travel [m]: observed displacement; planned_travel [m]: the model's for
  planned_impulse [N s]; tactile [N s]: the impulse the tool delivered;
  camera [m]: the noise of the observed displacement. The displacement goes as
  the impulse squared, so the gain is (travel / planned) / (tactile / planned)^2;
  its weight is the inverse of its log variance (SLIDE_GAIN_SCATTER and the
  camera's noise over the planned travel), clipped to [0.5, 1.5] against
  outliers (an object that hit the arm)."""
  values = (travel, planned_travel, tactile, planned_impulse, camera)
  if not all(math.isfinite(v) for v in values) or travel < 0 or camera < 0:
    raise ValueError(f"travel and camera must be finite and >= 0, the others finite, got {values}")
  if not (planned_travel > 0 and tactile > 0 and planned_impulse > 0):
    raise ValueError(
      f"planned_travel, tactile and planned_impulse must be > 0, got "
      f"{planned_travel}, {tactile}, {planned_impulse}"
    )
  ratio = (travel / planned_travel) / (tactile / planned_impulse) ** 2
  weight = 1.0 / (SLIDE_GAIN_SCATTER**2 + (camera / planned_travel) ** 2)
  return float(np.clip(ratio, 0.5, 1.5)), float(weight)


def slide_gain_estimate(observations) -> float:
  """Weighted mean of (gain, weight) pairs, the prior among them."""
  pairs = np.asarray(observations, float)
  if pairs.ndim != 2 or pairs.shape[1] != 2 or len(pairs) == 0:
    raise ValueError(f"observations must be one or more (gain, weight) pairs, got {observations!r}")
  gains, weights = pairs.T
  if not (np.all(np.isfinite(pairs)) and np.all(gains > 0) and np.all(weights > 0)):
    raise ValueError(f"gains and weights must be finite and > 0, got {observations!r}")
  return float(gains @ weights / weights.sum())


def restitution_eq33(object_speed, tool_speed, object_mass, lam) -> float:
  """Eq. (33): e_r = (m + lambda) / lambda * v_obj / V^- - 1."""
  return (object_mass + lam) / lam * object_speed / tool_speed - 1.0


def restitution_rigid(obj, point, impulse, normal, lam, tool_normal_speed) -> float:
  """e_r from a measured impulse (2,) [N s] at point (2,) [m] (body frame, outward normal):
  the contact's normal velocity change (object's K J plus the tool's J / lambda)
  over the tool's normal speed [m/s], minus 1 (eq. 33 for a poke through the CoM)."""
  inward = -np.asarray(normal, float) / np.linalg.norm(normal)
  j = np.asarray(impulse, float)
  r = np.asarray(point, float)
  r_perp = np.array([-r[1], r[0]])
  dv = j / float(obj.mass) + r_perp * float(r_perp @ j) / float(obj.inertia) + j / lam
  return float(dv @ inward) / max(float(tool_normal_speed), 1e-9) - 1.0


class ImpactEstimates(NamedTuple):
  """Running estimates, updated after each poke that touched.

  restitution: the e_r the next poke is planned with; restitution_samples:
  each poke's e_r (eq. 33, clipped to [0, 1]); slide_gains: (gain, weight) of
  each observation, the prior first (empty: no slide gain); contact_centroids
  [s]: half of each tactile contact window."""

  restitution: float
  restitution_samples: tuple = ()
  slide_gains: tuple = ()
  contact_centroids: tuple = ()


def init_estimates(config: EstimateConfig) -> ImpactEstimates:
  """The priors of `config`."""
  gains = ()
  if config.slide_gain is not None:
    gains = ((float(config.slide_gain), SLIDE_GAIN_PRIOR_SCATTER**-2),)
  return ImpactEstimates(restitution=float(config.restitution), slide_gains=gains)


def slide_gain(state: ImpactEstimates) -> float:
  """The slide gain the next impulse is scaled with (1: none)."""
  return slide_gain_estimate(state.slide_gains) if state.slide_gains else 1.0


def contact_loss(state: ImpactEstimates, config: EstimateConfig, obj) -> float:
  """[N s] the table's friction impulse during the contact, added to the next
  impulse (EstimateConfig.contact_loss; 0 when off)."""
  if not config.contact_loss:
    return 0.0
  friction_force = float(obj.mass) * float(obj.mu_d) * GRAVITY  # [N] while sliding
  return friction_force * float(np.mean([CONTACT_TIME_PRIOR / 2, *state.contact_centroids]))


def with_contact_window(state: ImpactEstimates, duration: float) -> ImpactEstimates:
  """`state` with one more tactile contact window [s]."""
  return state._replace(contact_centroids=(*state.contact_centroids, duration / 2))


def with_restitution(state: ImpactEstimates, sample: float,
                     config: EstimateConfig) -> ImpactEstimates:
  """`state` with one more e_r sample; the estimate is their running mean with
  the prior as one pseudo-observation (EstimateConfig.restitution_update)."""
  samples = (*state.restitution_samples, float(np.clip(sample, 0.0, 1.0)))
  restitution = state.restitution
  if config.restitution_update:
    restitution = float(np.mean([config.restitution, *samples]))
  return state._replace(restitution=restitution, restitution_samples=samples)


def with_slide_gain(state: ImpactEstimates, observation) -> ImpactEstimates:
  """`state` with one more (gain, weight) observation (slide_gain_observation)."""
  return state._replace(slide_gains=(*state.slide_gains, observation))
