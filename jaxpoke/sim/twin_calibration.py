"""The belief's mu_d, mass and tool contact from what its twin got wrong.

After each poke the twin (the belief's copy of the scene) replays the motion
the arm executed, from the pose the camera saw before it, and compares three
outcomes with the world's, the first two over the tool's measured speed just
before contact (squared for the size), so that a faster hit is not read as
a lighter or slipperier object:

- the tactile impulse, which for one tool motion grows with the object's
  mass (the arm's directional mass, 4-12 kg, dwarfs the object's);
- the slide's size (travel and turn), which shrinks with mu_d;
- the tactile contact's duration, which grows with the tool contact's time
  constant (its softness, which also sets how hard the tool hits: in this
  scene e_r follows it, not the contact's damping).

Three more replays, each with one parameter 10% up, measure how the twin's
outcomes move (`poke_evidence`); `calibrate` solves for the (log mu_d, log
mass, log time constant) that explain every poke so far, each poke
linearised about the twin it was replayed in, with a Gaussian prior about
the prior belief. The twin simulates what the planar models leave out (the
tool pressing the object into the table for 30 ms, the object's hops while
it does), so the estimates are the scene's own parameters, not a planar
model's stand-ins.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np

from jaxpoke.objects import PlanarObject
from jaxpoke.robot.dynamics import translational_jacobian
from jaxpoke.sim.estimates import IMPACT_WINDOW, impact_window
from jaxpoke.sim.rehearsal import rehearse
from jaxpoke.sim.world import DEFAULT_TOOL_DAMPING_RATIO as TOOL_DAMPING_RATIO
from jaxpoke.sim.world import DEFAULT_TOOL_TIME_CONSTANT as TOOL_TIME_CONSTANT

# Prior standard deviations in log units: mu_d within ~x1.35, mass within
# ~15%, the tool contact's time constant within ~x1.5.
PRIOR_SD = (0.3, 0.15, 0.4)
# A repeated poke's travel scatters by ~1.7% (the arm's tracking, the
# impact's timing); its tactile impulse and contact duration by about as much.
REPEAT_SCATTER = 0.02
MIN_SIZE = 0.003  # [m] a slide smaller than this measures nothing
FD_STEP = 0.1  # [log units] of the replays that measure the twin's sensitivities
# [log units] the estimate moves at most this far from the belief the latest
# poke was replayed at, per calibration: the twin is far from linear over a
# factor 2 of its tool contact's time constant.
MAX_STEP = 0.25
IMPULSE_WINDOW_PAD = 2  # ticks before the window the tactile sum starts, as measure_impact
NUM_PARAMETERS = 3  # log mu_d, log mass, log tool time constant


class Belief(NamedTuple):
  """What the controller holds of the scene: the object and its tool
  contact's time constant [s] (critically damped)."""

  obj: PlanarObject
  tool_time_constant: float = TOOL_TIME_CONSTANT

  @property
  def tool_solref(self) -> tuple:
    return (float(self.tool_time_constant), TOOL_DAMPING_RATIO)

  def log_parameters(self) -> np.ndarray:
    return np.log([float(self.obj.mu_d), float(self.obj.mass), float(self.tool_time_constant)])


class PokeEvidence(NamedTuple):
  """One poke, seen by the world and by the belief's twin (log units).

  world, twin: (3,) outcomes (`outcome`), measured and replayed; at: (3,)
  the twin's log parameters; jacobian: (3, 3) of the twin's outcomes in
  `at`, by replays at FD_STEP; sd: (3,) of the world's outcomes about the
  twin's (a repeated poke's scatter, the camera's noise, the contact's 1 ms
  ticks), inf where the world's outcome measures nothing (a push held past
  the impact window has no duration); poke: the arguments that replay it
  (`relinearised`)."""

  world: np.ndarray
  twin: np.ndarray
  at: np.ndarray
  jacobian: np.ndarray
  sd: np.ndarray
  poke: tuple = ()


class Calibration(NamedTuple):
  """The estimate: mu_d, mass [kg], the tool contact's time constant [s],
  their standard errors, pokes used."""

  mu_d: float
  mu_d_se: float
  mass: float
  mass_se: float
  tool_time_constant: float
  tool_time_constant_se: float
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


class Replay(NamedTuple):
  """A poke's outcome in the twin: rest pose (3,); tactile impulse (2,) [N s]
  world; the tool's speed [m/s] along its run-up just before contact; the
  contact window's duration [s]; whether the tool touched."""

  rest: np.ndarray
  impulse: np.ndarray
  tool_speed: float
  duration: float
  touched: bool


def replay(twin, motion, pose) -> Replay:
  """Plays the executed motion in the twin from pose (3,)."""
  before: list = []
  rest, touched = rehearse(twin, motion, pose, before_contact=before)
  if not touched:
    return Replay(rest, np.zeros(2), math.nan, math.nan, False)
  t0, t1, _, _ = impact_window(twin.contact_times)
  dt = twin.model.opt.timestep
  impulse = twin.tactile.impulse(t0 - IMPULSE_WINDOW_PAD * dt, t1 + dt)[:2]
  speed = math.nan
  if before:
    speed = float((translational_jacobian(before[0]) @ before[1])[:2] @ tool_direction(motion))
  return Replay(rest, impulse, speed, t1 - t0 + dt, True)


def outcome(obj: PlanarObject, start, rest, impulse, tool_speed: float,
            duration: float) -> np.ndarray | None:
  """(3,) (log |J| / V, log size / V^2, log duration) of a poke, V the tool's
  measured speed (an arm that hits 1% faster delivers 1% more impulse and
  slides 2% further, whatever the object); None where the impulse or the
  slide measures nothing; the duration NaN where it does not (a push held
  to the end of the impact window)."""
  gyration = math.sqrt(float(obj.inertia) / float(obj.mass))
  size, j = slide_size(start, rest, gyration), float(np.linalg.norm(impulse))
  if not (j > 0 and size > MIN_SIZE and math.isfinite(tool_speed) and tool_speed > 0):
    return None
  log_v = math.log(tool_speed)
  held = not (math.isfinite(duration) and 0 < duration < IMPACT_WINDOW)
  return np.array([math.log(j) - log_v, math.log(size) - 2 * log_v,
                   math.nan if held else math.log(duration)])


def poke_evidence(make_twin, belief: Belief, motion, start, world_rest, world_impulse,
                  world_tool_speed: float, world_duration: float,
                  pose_noise: float) -> PokeEvidence | None:
  """What one poke says of the world; None where it measures nothing.

  make_twin(belief): a twin EpisodeSim of the scene believed; belief: the
  Belief the controller holds now; motion: the executed PokeMotion; start
  (3,): the observed pose before the poke; world_rest (3,), world_impulse
  (2,) [N s], world_tool_speed [m/s], world_duration [s]: the camera's rest
  pose, the tactile impulse, the tool's speed before contact (joints) and the
  tactile contact's duration; pose_noise [m]: std of an observed
  displacement. Costs four replays: at the belief and with each parameter
  FD_STEP up."""
  world = outcome(belief.obj, start, world_rest, world_impulse, world_tool_speed, world_duration)
  if world is None:
    return None
  at = belief.log_parameters()
  outcomes = []
  for k in range(NUM_PARAMETERS + 1):
    x = at + FD_STEP * (np.arange(NUM_PARAMETERS) == k - 1)
    r = replay(make_twin(moved(belief, x)), motion, start)
    y = (outcome(belief.obj, start, r.rest, r.impulse, r.tool_speed, r.duration)
         if r.touched else None)
    if y is None:
      return None
    outcomes.append(y)
  jacobian = np.column_stack([(outcomes[k + 1] - outcomes[0]) / FD_STEP
                              for k in range(NUM_PARAMETERS)])
  size = math.exp(world[1]) * world_tool_speed**2
  tick = 1e-3 / math.exp(world[2]) if math.isfinite(world[2]) else math.inf
  sd = np.array([REPEAT_SCATTER, math.hypot(REPEAT_SCATTER, pose_noise / size),
                 math.hypot(REPEAT_SCATTER, tick)])
  # The twin's contact may be held too: then neither duration counts.
  usable = np.isfinite(world) & np.isfinite(outcomes[0]) & np.all(np.isfinite(jacobian), 1)
  sd = np.where(usable, sd, math.inf)
  clean = lambda a: np.where(np.isfinite(a), a, 0.0)
  return PokeEvidence(clean(world), clean(outcomes[0]), at, clean(jacobian), sd,
                      (motion, start, world_rest, world_impulse, world_tool_speed,
                       world_duration, pose_noise))


def moved(belief: Belief, x) -> Belief:
  """belief at log parameters x (3,): mu_d = exp(x[0]), mass = exp(x[1]) with
  the inertia scaled alike (the object's shape kept), the tool contact's
  time constant exp(x[2])."""
  dtype = jnp.asarray(belief.obj.mass).dtype
  mass = math.exp(float(x[1]))
  ratio = mass / float(belief.obj.mass)
  obj = belief.obj.replace(mu_d=jnp.asarray(math.exp(float(x[0])), dtype),
                           mass=jnp.asarray(mass, dtype),
                           inertia=jnp.asarray(float(belief.obj.inertia) * ratio, dtype))
  return Belief(obj, math.exp(float(x[2])))


def calibrate(prior: Belief, evidence: Sequence[PokeEvidence],
              prior_sd: tuple = PRIOR_SD) -> Calibration:
  """The world's parameters: least squares over every poke's evidence, each
  linearised about the twin it was replayed in, and the prior belief."""
  if not (len(prior_sd) == NUM_PARAMETERS
          and all(math.isfinite(s) and s > 0 for s in prior_sd)):
    raise ValueError(f"prior_sd must be {NUM_PARAMETERS} finite numbers > 0 (log units), "
                     f"got {prior_sd!r}")
  x0 = prior.log_parameters()
  rows, rhs = [np.diag(1 / np.asarray(prior_sd, float))], [np.zeros(NUM_PARAMETERS)]
  for e in evidence:
    # world = twin + jacobian (x - at): whitened rows in dx = x - x0.
    rows.append(e.jacobian / e.sd[:, None])
    rhs.append((e.world - e.twin + e.jacobian @ (e.at - x0)) / e.sd)
  a, b = np.concatenate(rows), np.concatenate(rhs)
  dx, *_ = np.linalg.lstsq(a, b, rcond=None)
  cov = np.linalg.inv(a.T @ a)
  measured = int(np.count_nonzero(np.any(a[NUM_PARAMETERS:] != 0, 1)))
  if measured > NUM_PARAMETERS:
    # The pokes' own scatter widens the errors where it exceeds their sds.
    residual = a[NUM_PARAMETERS:] @ dx - b[NUM_PARAMETERS:]
    cov *= max(float(np.sum(residual**2)) / (measured - NUM_PARAMETERS), 1.0)
  se = np.sqrt(np.diag(cov))
  mu, mass, tool = np.exp(x0 + dx)
  return Calibration(float(mu), float(mu * se[0]), float(mass), float(mass * se[1]),
                     float(tool), float(tool * se[2]), len(evidence))


def relinearised(make_twin, prior: Belief, evidence: Sequence[PokeEvidence],
                 rounds: int = 2, tolerance: float = FD_STEP, prior_sd: tuple = PRIOR_SD,
                 max_step: float = MAX_STEP) -> tuple[Calibration, list]:
  """calibrate within a trust region, then replay at the estimate every poke
  replayed more than `tolerance` (log units) from it, and calibrate again;
  `rounds` times at most. A far linearisation biases the estimate toward
  where it was made (by about the outcomes' curvature times the distance
  squared), and a step beyond the region where the twin is linear can land
  anywhere: each calibration moves at most `max_step` per parameter from
  where the latest replays were made."""
  evidence = list(evidence)
  if not evidence:
    return calibrate(prior, evidence, prior_sd), evidence
  centre = evidence[-1].at

  def bounded(calibration):
    x = calibrated_belief(prior, calibration).log_parameters()
    x = centre + np.clip(x - centre, -max_step, max_step)
    scale = np.exp(x) / np.array([calibration.mu_d, calibration.mass,
                                  calibration.tool_time_constant])
    return calibration._replace(
      mu_d=float(np.exp(x[0])), mu_d_se=calibration.mu_d_se * scale[0],
      mass=float(np.exp(x[1])), mass_se=calibration.mass_se * scale[1],
      tool_time_constant=float(np.exp(x[2])),
      tool_time_constant_se=calibration.tool_time_constant_se * scale[2])

  calibration = bounded(calibrate(prior, evidence, prior_sd))
  for _ in range(rounds):
    here = calibrated_belief(prior, calibration)
    x = here.log_parameters()
    stale = [i for i, e in enumerate(evidence) if np.max(np.abs(x - e.at)) > tolerance]
    if not stale:
      break
    for i in stale:
      again = poke_evidence(make_twin, here, *evidence[i].poke)
      if again is not None:
        evidence[i] = again
    centre = x
    calibration = bounded(calibrate(prior, evidence, prior_sd))
  return calibration, evidence


def calibrated_belief(prior: Belief, calibration: Calibration) -> Belief:
  """The prior with the calibrated mu_d, mass (the inertia scaled with it) and tool contact."""
  return moved(prior, np.log([calibration.mu_d, calibration.mass,
                              calibration.tool_time_constant]))
