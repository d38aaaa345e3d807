"""The belief's mu_d and mass from what its twin got wrong.

After each poke the twin (the belief's copy of the scene) replays the motion
the arm executed, from the pose the camera saw before it, and compares two
outcomes with the world's, each over the tool's measured speed: the tactile
impulse, which for one tool motion grows with the object's mass, and the
slide's size (travel and turn), which shrinks with mu_d. Two more replays, at mu_d and at mass 10% up, measure how
the twin's outcomes move with each (`poke_evidence`); `calibrate` solves
for the (log mu_d, log mass) that explain every poke so far, each poke
linearised about the twin it was replayed in, with a Gaussian prior about
the prior belief.

The twin simulates what the planar models leave out (the tool pressing the
object into the table for 30 ms, the object's hops while it does), so the
estimates are the scene's own parameters, not a planar model's stand-ins.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np

from jaxpoke.objects import PlanarObject
from jaxpoke.robot.dynamics import translational_jacobian
from jaxpoke.sim.estimates import impact_window
from jaxpoke.sim.rehearsal import rehearse

# Prior standard deviations in log units: mu_d within ~x1.35, mass within ~15%.
PRIOR_SD = (0.3, 0.15)
# A repeated poke's travel scatters by ~1.7% (the arm's tracking, the
# impact's timing); its tactile impulse by about as much.
REPEAT_SCATTER = 0.02
MIN_SIZE = 0.003  # [m] a slide smaller than this measures nothing
FD_STEP = 0.1  # [log units] of the replays that measure the twin's sensitivities
IMPULSE_WINDOW_PAD = 2  # ticks before the window the tactile sum starts, as measure_impact


class PokeEvidence(NamedTuple):
  """One poke, seen by the world and by the belief's twin (log units).

  world, twin: (2,) (log |J| [log N s], log slide size [log m]) measured and
  replayed; at: (2,) the twin's (log mu_d, log mass); jacobian: (2, 2) of
  the twin's outcome in `at`, by replays at FD_STEP; sd: (2,) of the world's
  outcome about the twin's (a repeated poke's scatter, the camera's noise);
  poke: the arguments that replay it (`relinearised`)."""

  world: np.ndarray
  twin: np.ndarray
  at: np.ndarray
  jacobian: np.ndarray
  sd: np.ndarray
  poke: tuple = ()


class Calibration(NamedTuple):
  """The pooled estimate: mu_d, mass [kg], their standard errors, pokes used."""

  mu_d: float
  mu_d_se: float
  mass: float
  mass_se: float
  pokes: int


def slide_size(start, rest, gyration: float) -> float:
  """[m] sqrt(travel^2 + (gyration * turn)^2) from start (3,) to rest (3,)."""
  start, rest = np.asarray(start, float), np.asarray(rest, float)
  turn = (rest[2] - start[2] + math.pi) % (2 * math.pi) - math.pi
  return float(math.hypot(np.linalg.norm(rest[:2] - start[:2]), gyration * turn))


def tool_direction(motion) -> np.ndarray:
  """(2,) world unit vector of the tool's run-up (launch -> poke), as the episode measures."""
  d = motion.waypoints["poke"][:2] - motion.waypoints["launch"][:2]
  return d / max(float(np.linalg.norm(d)), 1e-12)


def replay(twin, motion, pose) -> tuple[np.ndarray, np.ndarray, float, bool]:
  """Plays the executed motion in the twin from pose (3,): (rest pose (3,),
  tactile impulse (2,) [N s] world, the tool's speed [m/s] along its run-up
  just before contact, whether the tool touched)."""
  before: list = []
  rest, touched = rehearse(twin, motion, pose, before_contact=before)
  if not touched:
    return rest, np.zeros(2), math.nan, False
  t0, t1, _, _ = impact_window(twin.contact_times)
  dt = twin.model.opt.timestep
  impulse = twin.tactile.impulse(t0 - IMPULSE_WINDOW_PAD * dt, t1 + dt)[:2]
  speed = math.nan
  if before:
    speed = float((translational_jacobian(before[0]) @ before[1])[:2] @ tool_direction(motion))
  return rest, impulse, speed, True


def outcome(belief: PlanarObject, start, rest, impulse, tool_speed: float) -> np.ndarray | None:
  """(2,) (log |J| / V, log size / V^2) of a poke, V the tool's measured speed
  (an arm that hits 1% faster delivers 1% more impulse and slides 2% further,
  whatever the object); None where it measures nothing."""
  gyration = math.sqrt(float(belief.inertia) / float(belief.mass))
  size, j = slide_size(start, rest, gyration), float(np.linalg.norm(impulse))
  if not (j > 0 and size > MIN_SIZE and math.isfinite(tool_speed) and tool_speed > 0):
    return None
  log_v = math.log(tool_speed)
  return np.array([math.log(j) - log_v, math.log(size) - 2 * log_v])


def poke_evidence(make_twin, belief: PlanarObject, motion, start, world_rest, world_impulse,
                  world_tool_speed: float, pose_noise: float) -> PokeEvidence | None:
  """What one poke says of the world's mu_d and mass; None where it measures nothing.

  make_twin(obj): a twin EpisodeSim of the scene with obj; belief: the
  object the controller holds now; motion: the executed PokeMotion; start
  (3,): the observed pose before the poke; world_rest (3,), world_impulse
  (2,) [N s], world_tool_speed [m/s]: the camera's rest pose, the tactile
  impulse and the tool's speed before contact (joints); pose_noise [m]:
  std of an observed displacement. Costs three replays: at the belief, and
  at mu_d and at mass FD_STEP above it."""
  world = outcome(belief, start, world_rest, world_impulse, world_tool_speed)
  if world is None:
    return None
  at = np.log([float(belief.mu_d), float(belief.mass)])
  outcomes = []
  for k in range(3):
    x = at + FD_STEP * (np.arange(2) == k - 1)
    rest, impulse, speed, touched = replay(make_twin(with_log_parameters(belief, x)), motion,
                                           start)
    y = outcome(belief, start, rest, impulse, speed) if touched else None
    if y is None:
      return None
    outcomes.append(y)
  jacobian = np.column_stack([(outcomes[1] - outcomes[0]) / FD_STEP,
                              (outcomes[2] - outcomes[0]) / FD_STEP])
  size = math.exp(world[1])
  sd = np.array([REPEAT_SCATTER, math.hypot(REPEAT_SCATTER, pose_noise / size)])
  return PokeEvidence(world, outcomes[0], at, jacobian, sd,
                      (motion, start, world_rest, world_impulse, world_tool_speed, pose_noise))


def relinearised(make_twin, prior: PlanarObject, evidence: Sequence[PokeEvidence],
                 rounds: int = 2) -> tuple[Calibration, list]:
  """calibrate, then replay at the estimate every poke replayed more than
  FD_STEP from it (a linearisation that far off biases the estimate toward
  where it was made), and calibrate again; `rounds` times at most."""
  evidence = list(evidence)
  calibration = calibrate(prior, evidence)
  for _ in range(rounds):
    x = np.log([calibration.mu_d, calibration.mass])
    stale = [i for i, e in enumerate(evidence) if np.max(np.abs(x - e.at)) > FD_STEP]
    if not stale:
      break
    here = with_log_parameters(prior, x)
    for i in stale:
      again = poke_evidence(make_twin, here, *evidence[i].poke)
      if again is not None:
        evidence[i] = again
    calibration = calibrate(prior, evidence)
  return calibration, evidence


def with_log_parameters(prior: PlanarObject, x) -> PlanarObject:
  """prior with mu_d = exp(x[0]) and mass = exp(x[1]) (the inertia scaled with the mass)."""
  dtype = jnp.asarray(prior.mass).dtype
  mass = math.exp(float(x[1]))
  return prior.replace(mu_d=jnp.asarray(math.exp(float(x[0])), dtype),
                       mass=jnp.asarray(mass, dtype),
                       inertia=jnp.asarray(float(prior.inertia) * mass / float(prior.mass), dtype))


def calibrate(prior: PlanarObject, evidence: Sequence[PokeEvidence],
              prior_sd: tuple = PRIOR_SD) -> Calibration:
  """The world's mu_d and mass: least squares over every poke's evidence,
  each linearised about the twin it was replayed in, and the prior."""
  if not (len(prior_sd) == 2 and all(math.isfinite(s) and s > 0 for s in prior_sd)):
    raise ValueError(f"prior_sd must be two finite numbers > 0 (log units), got {prior_sd!r}")
  x0 = np.log([float(prior.mu_d), float(prior.mass)])
  rows, rhs = [np.diag(1 / np.asarray(prior_sd, float))], [np.zeros(2)]
  for e in evidence:
    # world = twin + jacobian (x - at): whitened rows in dx = x - x0.
    rows.append(e.jacobian / e.sd[:, None])
    rhs.append((e.world - e.twin + e.jacobian @ (e.at - x0)) / e.sd)
  a, b = np.concatenate(rows), np.concatenate(rhs)
  dx, *_ = np.linalg.lstsq(a, b, rcond=None)
  cov = np.linalg.inv(a.T @ a)
  if len(evidence) >= 2:
    # The pokes' own scatter widens the errors where it exceeds their sds.
    chi2 = float(np.sum((a[2:] @ dx - b[2:]) ** 2)) / max(2 * len(evidence) - 2, 1)
    cov *= max(chi2, 1.0)
  se = np.sqrt(np.diag(cov))
  mu, mass = np.exp(x0 + dx)
  return Calibration(float(mu), float(mu * se[0]), float(mass), float(mass * se[1]), len(evidence))


def calibrated_object(prior: PlanarObject, calibration: Calibration) -> PlanarObject:
  """The prior with the calibrated mu_d and mass (the inertia scaled with the mass)."""
  return with_log_parameters(prior, np.log([calibration.mu_d, calibration.mass]))
