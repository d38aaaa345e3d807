"""The belief's scene from what its twin got wrong.

After each poke the twin (the belief's copy of the scene) replays the motion
the arm executed, from the pose the camera saw before it, and compares five
outcomes with the world's, the first two over the tool's measured speed just
before contact (squared for the size), so that a faster hit is not read as
a lighter or slipperier object:

- the tactile impulse, which for one tool motion grows with the object's
  mass (the arm's directional mass, 4-12 kg, dwarfs the object's);
- the slide's size (travel and turn), which shrinks with mu_d;
- the tactile contact's duration, which grows with the tool contact's time
  constant (its softness, which also sets how hard the tool hits: in this
  scene e_r follows it, not the contact's damping);
- the slide's rotation share, atan2(gyration * turn, travel), which a CoM off
  the poke's line and a support nearer the middle (less turning friction) raise;
- the travel's heading in the start's body frame, which a CoM off the line
  deflects;
- the slide's early spin per unit impulse, from the camera's frames in the
  first SPIN_WINDOW after contact: a free body spins at (r - c) x J / I, so
  the spin reads the CoM's offset across the impulse directly, where the rest
  pose confounds it with the support's turning friction.

The belief's parameters are log mu_d, log mass, log tool time constant, log
support spread (the support points drawn in about the geometric centre:
feet or a flat bottom carry a box nearer its middle than its corners) and
the CoM's shift [m] from the point the camera reports (body axes). One
replay per parameter, each moved a step, measures how the twin's outcomes
move (`poke_evidence`); `calibrate` solves for the parameters that explain
every poke so far, each poke linearised about the twin it was replayed in,
with a Gaussian prior about the prior belief. The twin simulates what the
planar models leave out (the tool pressing the object into the table for
30 ms, the object's hops while it does), so the estimates are the scene's
own parameters, not a planar model's stand-ins.

Poses: the camera reports the point the prior takes for the CoM (the "seen"
frame); a belief whose CoM has moved plans and rehearses poses of its own
CoM (`to_belief_frame`), and every outcome is compared in the seen frame.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np

from jaxpoke.objects import PlanarObject
from jaxpoke.robot.dynamics import translational_jacobian
from jaxpoke.sim.estimates import IMPACT_WINDOW, impact_window
from jaxpoke.sim.rehearsal import COAST_AFTER, rehearse, run_up_start
from jaxpoke.sim.scene import DT
from jaxpoke.sim.poke_motion import rotation
from jaxpoke.sim.world import DEFAULT_TOOL_DAMPING_RATIO as TOOL_DAMPING_RATIO
from jaxpoke.sim.world import DEFAULT_TOOL_TIME_CONSTANT as TOOL_TIME_CONSTANT
from jaxpoke.sim.world import with_com_offset, with_support_spread

PARAMETERS = ("log_mu_d", "log_mass", "log_tool_time_constant", "log_support_spread",
              "com_shift_x", "com_shift_y")
NUM_PARAMETERS = len(PARAMETERS)
# Prior standard deviations (log units; metres for the CoM): mu_d within
# ~x1.35, mass within ~15%, the tool contact's time constant within ~x1.5,
# the support's spread within ~x1.35, the CoM within ~6 mm per axis.
PRIOR_SD = (0.3, 0.15, 0.4, 0.3, 0.006, 0.006)
# A repeated poke's travel scatters by ~1.7% (the arm's tracking, the
# impact's timing); its tactile impulse and contact duration by about as much.
REPEAT_SCATTER = 0.02
# [rad] a repeated poke's rotation share and heading scatter (the same
# sources, read as angles).
REPEAT_ANGLE_SCATTER = 0.02
MIN_SIZE = 0.003  # [m] a slide smaller than this measures nothing
# The replays' steps that measure the twin's sensitivities. The spread's
# steps inward (a support nearer the middle than the corners is the usual
# mismatch: 0.55-0.75 for feet and flat bottoms on Table I's boxes). The
# CoM's are 8 mm: a replay's outcomes scatter by about a repeated poke's
# (the push's hops), which over a 3 mm step made the CoM's columns noise
# (Box 3: a heading column of -0.04, 11.5 and -23.7 rad/m at +3, -3 and
# +1.5 mm), and steps of 5-12 mm agree.
FD_STEPS = np.array([0.1, 0.1, 0.1, -0.1, 0.008, 0.008])
FD_STEP = 0.1  # [log units] the log parameters' step, as FD_STEPS
# The estimate moves at most this far from the belief the latest poke was
# replayed at, per calibration: the twin is far from linear over a factor 2
# of its tool contact's time constant.
MAX_STEPS = np.array([0.25, 0.25, 0.25, 0.25, 0.005, 0.005])
# A poke replayed farther than this from the estimate is replayed again.
RELINEARISE = np.array([FD_STEP] * 4 + [0.003, 0.003])
SPREAD_RANGE = (0.4, 1.5)  # the spreads a twin is built with
# [sd] a poke whose outcomes the calibration leaves this far from the twin's
# (root mean square over those that measure, at the estimate it settles
# on) is one the twin cannot play (seed 1, Box 2: a spin of +6.1 where the
# twin's was -5.7, 37 sd): it is left out, or it drags the estimate along.
OUTLIER_RMS = 5.0
# [share of the half footprint] the farthest a twin's CoM moves from the seen
# point: inside the support at the smallest spread, so the twin stands.
MAX_COM_SHIFT = 0.3
IMPULSE_WINDOW_PAD = 2  # ticks before the window the tactile sum starts, as measure_impact
# [ticks] a replay starts the arm in its measured state this long before it
# touched (execute_motion keeps the states of 60 ticks either side of the
# planned impact).
REPLAY_LEAD = 50
NUM_OUTCOMES = 6  # log |J| / V, log size / V^2, log duration, rotation share, heading, spin
# [s] after first contact: the camera frames whose turn measures the early
# spin (6 frames at 30 Hz; the twin's turn is read at the same times, so
# the slope's bias from the spin's decay is the twin's too).
SPIN_WINDOW = 0.2
# [m] a repeated poke's contact point scatters by about this much across the
# impulse (the arm's tracking).
REPEAT_LEVER = 0.001
# The parameters whose replays cannot move the contact's duration measurably:
# a spread or CoM step shifts it by well under one 1 ms tick (a duration of
# 30 ticks), so its difference is 0 or a whole tick (log 31/30 over 8 mm:
# 4 /m, either sign), quantisation and not a sensitivity.
DURATION_BLIND = np.array([False, False, False, True, True, True])


class Belief(NamedTuple):
  """What the controller holds of the scene: the object and its tool
  contact's time constant [s] (critically damped).

  support_spread, com_shift (2,) [m]: how obj's support and CoM sit against
  `base`'s (the prior object, the camera's reference: None means obj); a
  belief with structure=False keeps base's support and CoM and identifies
  mu_d, mass and the tool contact alone."""

  obj: PlanarObject
  tool_time_constant: float = TOOL_TIME_CONSTANT
  support_spread: float = 1.0
  com_shift: tuple = (0.0, 0.0)
  base: PlanarObject | None = None
  structure: bool = True

  @property
  def tool_solref(self) -> tuple:
    return (float(self.tool_time_constant), TOOL_DAMPING_RATIO)

  @property
  def prior_object(self) -> PlanarObject:
    return self.obj if self.base is None else self.base

  def log_parameters(self) -> np.ndarray:
    """(NUM_PARAMETERS,) the belief in PARAMETERS' units."""
    return np.array([math.log(float(self.obj.mu_d)), math.log(float(self.obj.mass)),
                     math.log(float(self.tool_time_constant)),
                     math.log(float(self.support_spread)),
                     float(self.com_shift[0]), float(self.com_shift[1])])

  def free(self) -> np.ndarray:
    """(NUM_PARAMETERS,) bool: the parameters identified. The spread is a box's
    (a cylinder's rim and a prism's corners are MuJoCo's own contacts); the
    CoM shift needs a support the object can be rebuilt about."""
    base = self.prior_object
    spread = self.structure and base.shape == "box"
    shift = self.structure and base.support in ("corners", "uniform", "rim")
    return np.array([True, True, True, spread, shift, shift])


class PokeEvidence(NamedTuple):
  """One poke, seen by the world and by the belief's twin.

  world, twin: (NUM_OUTCOMES,) outcomes (`outcome`'s, then the spin per
  unit impulse [rad/s/(N s)]), measured and replayed, headings relative to
  the twin's; at: (NUM_PARAMETERS,) the twin's
  parameters; jacobian: (NUM_OUTCOMES, NUM_PARAMETERS) of the twin's
  outcomes in `at`, by replays at FD_STEPS (0 for a parameter not
  identified); sd: (NUM_OUTCOMES,) of the world's outcomes about the twin's
  (a repeated poke's scatter, the camera's noise, the contact's 1 ms ticks),
  inf where the world's outcome measures nothing (a push held past the impact
  window has no duration); poke: the arguments that replay it
  (`relinearised`)."""

  world: np.ndarray
  twin: np.ndarray
  at: np.ndarray
  jacobian: np.ndarray
  sd: np.ndarray
  poke: tuple = ()


class Calibration(NamedTuple):
  """The estimate: mu_d, mass [kg], the tool contact's time constant [s],
  the support's spread and the CoM's shift (2,) [m] from the seen point,
  their standard errors (NaN for what is not identified), pokes used, and
  size_sd: the sd (log units) of a poke's slide size at a given tool speed
  that the estimate's errors leave (`slide_size_sd`; NaN without a poke)."""

  mu_d: float
  mu_d_se: float
  mass: float
  mass_se: float
  tool_time_constant: float
  tool_time_constant_se: float
  pokes: int
  support_spread: float = 1.0
  support_spread_se: float = math.nan
  com_shift: tuple = (0.0, 0.0)
  com_shift_se: tuple = (math.nan, math.nan)
  size_sd: float = math.nan

  def parameters(self) -> np.ndarray:
    """(NUM_PARAMETERS,) the estimate in PARAMETERS' units."""
    return np.array([math.log(self.mu_d), math.log(self.mass),
                     math.log(self.tool_time_constant), math.log(self.support_spread),
                     float(self.com_shift[0]), float(self.com_shift[1])])


def _calibration(x, se, pokes: int, size_sd: float = math.nan) -> Calibration:
  """A Calibration from parameters x and their standard errors se (PARAMETERS' units)."""
  mu, mass, tool, spread = np.exp(x[:4])
  return Calibration(float(mu), float(mu * se[0]), float(mass), float(mass * se[1]),
                     float(tool), float(tool * se[2]), int(pokes), float(spread),
                     float(spread * se[3]), (float(x[4]), float(x[5])),
                     (float(se[4]), float(se[5])), float(size_sd))


def slide_size_sd(evidence: PokeEvidence, covariance, free) -> float:
  """sd (log units) of a slide's size at a given tool speed that parameters
  with `covariance` (over the `free` ones) leave: the poke's sensitivities
  (the outcome `log size / V^2`'s row of its jacobian) through the
  covariance. The latest poke's sensitivities stand for the next one's: a
  Coulomb slide's size goes as 1 / mu_d wherever it is poked."""
  g = np.asarray(evidence.jacobian, float)[1, free]
  return float(math.sqrt(max(float(g @ np.asarray(covariance, float) @ g), 0.0)))


def to_belief_frame(pose, shift) -> np.ndarray:
  """The pose (3,) of a CoM shifted by `shift` (2,) [m, body axes] from the
  point whose pose is `pose`."""
  pose = np.array(pose, float)
  pose[:2] += rotation(pose[2]) @ np.asarray(shift, float)
  return pose


def to_seen_frame(pose, shift) -> np.ndarray:
  """The inverse of to_belief_frame."""
  pose = np.array(pose, float)
  pose[:2] -= rotation(pose[2]) @ np.asarray(shift, float)
  return pose


def slide_size(start, rest, gyration: float) -> float:
  """[m] sqrt(travel^2 + (gyration * turn)^2) from start (3,) to rest (3,)."""
  start, rest = np.asarray(start, float), np.asarray(rest, float)
  return float(math.hypot(np.linalg.norm(rest[:2] - start[:2]),
                          gyration * wrap(rest[2] - start[2])))


def wrap(angle: float) -> float:
  return (float(angle) + math.pi) % (2 * math.pi) - math.pi


def tool_direction(motion) -> np.ndarray:
  """(2,) world unit vector of the tool's run-up (launch -> poke), as the episode measures."""
  d = motion.waypoints["poke"][:2] - motion.waypoints["launch"][:2]
  return d / max(float(np.linalg.norm(d)), 1e-12)


class Replay(NamedTuple):
  """A poke's outcome in the twin: rest pose (3,); tactile impulse (2,) [N s]
  world; the tool's speed [m/s] along its run-up just before contact; the
  contact window's duration [s]; whether the tool touched; turn: (2, T)
  [s, rad] every step's time since first contact and turn since the start
  (None: not logged)."""

  rest: np.ndarray
  impulse: np.ndarray
  tool_speed: float
  duration: float
  touched: bool
  turn: np.ndarray | None = None


def spin_frames(track, t_contact: float, start_angle: float) -> tuple[np.ndarray, np.ndarray]:
  """(times [s] since t_contact, turns [rad] since start_angle) of the
  camera frames (T, 4) [s, m, m, rad] taken in (t_contact, t_contact +
  SPIN_WINDOW], the angle unwrapped along the slide."""
  track = np.asarray(track, float).reshape(-1, 4)
  times = track[:, 0] - float(t_contact)
  keep = (times > 0) & (times <= SPIN_WINDOW + 1e-9)
  turns = np.array([wrap(a - float(start_angle)) for a in track[keep, 3]])
  return times[keep], np.unwrap(turns) if len(turns) else turns


def spin_rate(times, turns) -> float:
  """[rad/s] the least-squares slope through the start (t = 0, no turn)
  of turns [rad] at times [s]; NaN without a frame."""
  times, turns = np.asarray(times, float), np.asarray(turns, float)
  norm = float(times @ times)
  return float(times @ turns) / norm if norm > 0 else math.nan


def replay(twin, motion, pose, robot_start: tuple | None = None) -> Replay:
  """Plays the executed motion in the twin from pose (3,), from robot_start
  (`rehearse`'s: a measured state of the arm on its run-up; None: at rest at
  the launch), the arm held still once the tool has left the object."""
  before: list = []
  twin.turn_log = []
  rest, touched = rehearse(twin, motion, pose, before_contact=before, coast_after=COAST_AFTER,
                           robot_start=robot_start)
  if not touched:
    return Replay(rest, np.zeros(2), math.nan, math.nan, False)
  t0, t1, _, _ = impact_window(twin.contact_times)
  dt = twin.model.opt.timestep
  impulse = twin.tactile.impulse(t0 - IMPULSE_WINDOW_PAD * dt, t1 + dt)[:2]
  speed = math.nan
  if before:
    speed = float((translational_jacobian(before[0]) @ before[1])[:2] @ tool_direction(motion))
  log = np.asarray(twin.turn_log, float).reshape(-1, 2).T
  turn = np.stack([log[0] - t0, np.unwrap(log[1]) - float(pose[2])])
  return Replay(rest, impulse, speed, t1 - t0 + dt, True, turn)


def twin_spin(r: Replay, times) -> float:
  """[rad/s] spin_rate of the twin's turn read at the world's frame times
  [s] since contact (the same frames, so the same fit's bias); NaN where
  the replay logged no turn."""
  if r.turn is None or not len(times):
    return math.nan
  return spin_rate(times, np.interp(times, r.turn[0], r.turn[1]))


def replay_start(motion, execution, t_contact: float) -> tuple | None:
  """(trajectory index, q (7,), dq (7,), the tracker's last ddq and tau): the
  arm's measured state and the controller's last command REPLAY_LEAD
  ticks before it touched the object (or before the planned impact, if
  earlier), where a replay can start it instead of at the launch (the run-up
  is most of a replay's ticks); None where execution kept no such state."""
  k = int(round(motion.impact_time / DT))
  if math.isfinite(t_contact):
    k = min(k, int(round((t_contact - execution.t_start) / DT)))
  k -= REPLAY_LEAD
  if k not in execution.states or k < run_up_start(motion):
    return None
  q, dq = execution.states[k][:2]
  last = execution.commands.get(k, ())
  return (k, np.array(q, float), np.array(dq, float), *last)


def outcome(obj: PlanarObject, start, rest, impulse, tool_speed: float,
            duration: float) -> np.ndarray | None:
  """(NUM_OUTCOMES - 1,) (log |J| / V, log size / V^2, log duration, rotation
  share [rad], heading [rad]) of a poke from start (3,) to rest (3,), V the
  tool's measured speed (an arm that hits 1% faster delivers 1% more impulse
  and slides 2% further, whatever the object); the rotation share is
  atan2(gyration * turn, travel), the heading the travel's direction in the
  start's body frame. None where the impulse or the slide measures nothing;
  the duration NaN where it does not (a push held to the end of the impact
  window)."""
  gyration = math.sqrt(float(obj.inertia) / float(obj.mass))
  start, rest = np.asarray(start, float), np.asarray(rest, float)
  travel = rotation(start[2]).T @ (rest[:2] - start[:2])
  turn = wrap(rest[2] - start[2])
  distance = float(np.linalg.norm(travel))
  size, j = math.hypot(distance, gyration * turn), float(np.linalg.norm(impulse))
  if not (j > 0 and size > MIN_SIZE and math.isfinite(tool_speed) and tool_speed > 0):
    return None
  log_v = math.log(tool_speed)
  held = not (math.isfinite(duration) and 0 < duration < IMPACT_WINDOW)
  return np.array([math.log(j) - log_v, math.log(size) - 2 * log_v,
                   math.nan if held else math.log(duration),
                   math.atan2(gyration * turn, distance),
                   math.atan2(travel[1], travel[0])])


def poke_evidence(make_twin, belief: Belief, motion, start, world_rest, world_impulse,
                  world_tool_speed: float, world_duration: float,
                  pose_noise: float, turn_noise: float = 0.0,
                  robot_start: tuple | None = None, world_track=None,
                  t_contact: float = math.nan, frame_turn_noise: float = 0.0
                  ) -> PokeEvidence | None:
  """What one poke says of the world; None where it measures nothing.

  make_twin(belief): a twin EpisodeSim of the scene believed; belief: the
  Belief the controller holds now; motion: the executed PokeMotion; start
  (3,): the observed pose before the poke (seen frame); world_rest (3,),
  world_impulse (2,) [N s], world_tool_speed [m/s], world_duration [s]: the
  camera's rest pose, the tactile impulse, the tool's speed before contact
  (joints) and the tactile contact's duration; pose_noise [m], turn_noise
  [rad]: std of an observed displacement and turn; robot_start: where each
  replay starts the arm (`replay`); world_track (T, 4) [s, m, m, rad]: the
  camera's frames of the slide, t_contact [s] the tool's first contact and
  frame_turn_noise [rad] one frame's angle noise (None, NaN: the spin
  measures nothing). Costs one replay at the belief and one per identified
  parameter, moved by its FD_STEPS."""
  reference = belief.prior_object  # one gyration for every replay's outcomes
  world = outcome(reference, start, world_rest, world_impulse, world_tool_speed, world_duration)
  if world is None:
    return None
  times = turns = np.zeros(0)
  if world_track is not None and math.isfinite(t_contact):
    times, turns = spin_frames(world_track, t_contact, float(np.asarray(start)[2]))
  j_world = float(np.linalg.norm(world_impulse))
  world = np.append(world, spin_rate(times, turns) / j_world)  # NaN without a frame
  free = belief.free()
  at = belief.log_parameters()
  outcomes, columns = [], []
  for k in [None] + list(np.flatnonzero(free)):
    x = at.copy()
    if k is not None:
      x[k] += FD_STEPS[k]
    twin_belief = moved(belief, x)
    shift = twin_belief.com_shift
    r = replay(make_twin(twin_belief), motion, to_belief_frame(start, shift), robot_start)
    y = (outcome(reference, start, to_seen_frame(r.rest, shift), r.impulse, r.tool_speed,
                 r.duration) if r.touched else None)
    if y is None:
      return None
    y = np.append(y, twin_spin(r, times) / float(np.linalg.norm(r.impulse)))
    if k is not None:
      columns.append((k, twin_belief.log_parameters()[k] - at[k]))
    outcomes.append(y)
  # Headings relative to the twin's at the belief: no wrap across +-pi.
  heading = outcomes[0][4]
  world[4] = wrap(world[4] - heading)
  for y in outcomes:
    y[4] = wrap(y[4] - heading)
  jacobian = np.zeros((NUM_OUTCOMES, NUM_PARAMETERS))
  for (k, step), y in zip(columns, outcomes[1:]):
    if step != 0:  # a step clipped to nothing at a range's end measures nothing
      jacobian[:, k] = (y - outcomes[0]) / step
  jacobian[2, DURATION_BLIND] = 0.0
  size = math.exp(world[1]) * world_tool_speed**2
  gyration = math.sqrt(float(reference.inertia) / float(reference.mass))
  distance = size * math.cos(world[3])
  tick = 1e-3 / math.exp(world[2]) if math.isfinite(world[2]) else math.inf
  sd = np.array([
    REPEAT_SCATTER,
    math.hypot(REPEAT_SCATTER, pose_noise / size),
    math.hypot(REPEAT_SCATTER, tick),
    math.hypot(REPEAT_ANGLE_SCATTER, math.hypot(pose_noise, gyration * turn_noise) / size),
    math.hypot(REPEAT_ANGLE_SCATTER, pose_noise / distance) if distance > MIN_SIZE else math.inf,
    # The frames' noise through the slope; the contact point's scatter moves
    # the spin as a CoM shift across the impulse would (a free body's 1 / I
    # where the CoM is not identified; the tool's push sticks, which weakens it).
    math.hypot(frame_turn_noise / math.sqrt(max(float(times @ times), 1e-30)) / j_world,
               REPEAT_LEVER * (float(np.linalg.norm(jacobian[5, 4:6])) if free[4]
                               else 1.0 / float(reference.inertia)),
               REPEAT_SCATTER * world[5])
    if len(times) else math.inf,
  ])
  # The twin's contact may be held too: then neither duration counts.
  usable = np.isfinite(world) & np.isfinite(outcomes[0]) & np.all(np.isfinite(jacobian), 1)
  sd = np.where(usable, sd, math.inf)
  clean = lambda a: np.where(np.isfinite(a), a, 0.0)
  return PokeEvidence(clean(world), clean(outcomes[0]), at, clean(jacobian), sd,
                      (motion, start, world_rest, world_impulse, world_tool_speed,
                       world_duration, pose_noise, turn_noise, robot_start, world_track,
                       t_contact, frame_turn_noise))


def _bounded(base: PlanarObject, x) -> np.ndarray:
  """x with the spread and the CoM shift inside the ranges a twin is built with."""
  x = np.array(x, float)
  x[3] = np.clip(x[3], *np.log(SPREAD_RANGE))
  half = MAX_COM_SHIFT * np.asarray(base.size, float)[:2] / 2
  x[4:6] = np.clip(x[4:6], -half, half)
  return x


def moved(belief: Belief, x) -> Belief:
  """belief at parameters x (NUM_PARAMETERS,): mu_d = exp(x[0]), mass =
  exp(x[1]) with the inertia scaled alike (the object's shape kept), the tool
  contact's time constant exp(x[2]), the base object's CoM shifted by x[4:6]
  and its support spread by exp(x[3]) (kept within SPREAD_RANGE and
  MAX_COM_SHIFT); the parameters not identified stay the belief's."""
  base = belief.prior_object
  x = np.where(belief.free(), np.asarray(x, float), belief.log_parameters())
  x = _bounded(base, x)
  spread, shift = math.exp(float(x[3])), (float(x[4]), float(x[5]))
  obj = base
  if any(shift):
    obj = with_com_offset(obj, np.asarray(base.com_offset, float) + shift)
  obj = with_support_spread(obj, spread)
  dtype = jnp.asarray(base.mass).dtype
  mass = math.exp(float(x[1]))
  ratio = mass / float(base.mass)
  obj = obj.replace(mu_d=jnp.asarray(math.exp(float(x[0])), dtype),
                    mass=jnp.asarray(mass, dtype),
                    inertia=jnp.asarray(float(base.inertia) * ratio, dtype))
  return Belief(obj, math.exp(float(x[2])), spread, shift, base, belief.structure)


def calibrate(prior: Belief, evidence: Sequence[PokeEvidence],
              prior_sd: tuple = PRIOR_SD) -> Calibration:
  """The world's parameters: least squares over every poke's evidence, each
  linearised about the twin it was replayed in, and the prior belief."""
  if not (len(prior_sd) == NUM_PARAMETERS
          and all(math.isfinite(s) and s > 0 for s in prior_sd)):
    raise ValueError(f"prior_sd must be {NUM_PARAMETERS} finite numbers > 0 ({PARAMETERS}; "
                     f"log units, metres for the CoM), got {prior_sd!r}")
  free = prior.free()
  n = int(free.sum())
  x0 = prior.log_parameters()
  rows = [np.diag(1 / np.asarray(prior_sd, float)[free])]
  rhs = [np.zeros(n)]
  for e in evidence:
    # world = twin + jacobian (x - at): whitened rows in dx = x - x0.
    jacobian = e.jacobian[:, free]
    rows.append(jacobian / e.sd[:, None])
    rhs.append((e.world - e.twin + jacobian @ (e.at - x0)[free]) / e.sd)
  a, b = np.concatenate(rows), np.concatenate(rhs)
  dx, *_ = np.linalg.lstsq(a, b, rcond=None)
  cov = np.linalg.inv(a.T @ a)
  measured = int(np.count_nonzero(np.any(a[n:] != 0, 1)))
  if measured > n:
    # The pokes' own scatter widens the errors where it exceeds their sds.
    residual = a[n:] @ dx - b[n:]
    cov *= max(float(np.sum(residual**2)) / (measured - n), 1.0)
  x, se = x0.copy(), np.full(NUM_PARAMETERS, math.nan)
  x[free] += dx
  se[free] = np.sqrt(np.diag(cov))
  size_sd = slide_size_sd(evidence[-1], cov, free) if evidence else math.nan
  return _calibration(_bounded(prior.prior_object, x), se, len(evidence), size_sd)


def relinearised(make_twin, prior: Belief, evidence: Sequence[PokeEvidence],
                 rounds: int = 2, tolerance=RELINEARISE, prior_sd: tuple = PRIOR_SD,
                 max_step=MAX_STEPS) -> tuple[Calibration, list]:
  """calibrate within a trust region, then replay at the estimate every poke
  replayed more than `tolerance` (per parameter, PARAMETERS' units) from it,
  and calibrate again; `rounds` times at most. A far linearisation biases
  the estimate toward where it was made (by about the outcomes' curvature
  times the distance squared), and a step beyond the region where the twin
  is linear can land anywhere: each calibration moves at most `max_step`
  per parameter from where the latest replays were made."""
  evidence = list(evidence)
  if not evidence:
    return calibrate(prior, evidence, prior_sd), evidence
  centre = evidence[-1].at

  def bounded(calibration):
    x = centre + np.clip(calibration.parameters() - centre, -max_step, max_step)
    return _calibration(x, _standard_errors(calibration), calibration.pokes,
                        calibration.size_sd)

  calibration = bounded(calibrate(prior, evidence, prior_sd))
  for _ in range(rounds):
    here = calibrated_belief(prior, calibration)
    x = here.log_parameters()
    stale = [i for i, e in enumerate(evidence) if np.any(np.abs(x - e.at) > tolerance)]
    if not stale:
      break
    for i in stale:
      again = poke_evidence(make_twin, here, *evidence[i].poke)
      if again is not None:
        evidence[i] = again
    centre = x
    calibration = bounded(calibrate(prior, evidence, prior_sd))
  return calibration, evidence


def residual_rms(evidence: PokeEvidence, calibration: Calibration, free) -> float:
  """[sd] root mean square of a poke's whitened residuals at the
  calibration's parameters, linearised about its replay; NaN where no
  outcome measures."""
  dx = (calibration.parameters() - evidence.at)[free]
  predicted = evidence.twin + evidence.jacobian[:, free] @ dx
  usable = np.isfinite(evidence.sd)
  if not usable.any():
    return math.nan
  r = (evidence.world - predicted)[usable] / evidence.sd[usable]
  return float(math.sqrt(np.mean(r**2)))


def _standard_errors(calibration: Calibration) -> np.ndarray:
  """(NUM_PARAMETERS,) the calibration's standard errors in PARAMETERS' units."""
  c = calibration
  return np.array([c.mu_d_se / c.mu_d, c.mass_se / c.mass,
                   c.tool_time_constant_se / c.tool_time_constant,
                   c.support_spread_se / c.support_spread, *c.com_shift_se])


def calibrated_belief(prior: Belief, calibration: Calibration) -> Belief:
  """The prior moved to the calibration's estimate."""
  return moved(prior, calibration.parameters())


class OnlineCalibration:
  """An episode's belief, calibrated from its pokes when the controller next
  needs it: `add` keeps a poke's measurements, `settle` replays it in the
  belief's twin and calibrates over every poke so far. A poke after which
  nothing is planned (the goal reached, the budget spent) costs its replays
  only if the episode asks for a final estimate.

  prior: the Belief the episode starts with; make_twin(belief): a twin
  EpisodeSim of the scene believed."""

  def __init__(self, prior: Belief, make_twin):
    self.prior, self.belief, self.make_twin = prior, prior, make_twin
    self.evidence: list = []
    self.pending: tuple | None = None  # (tag, poke_evidence's arguments after the belief)
    self.calibration: Calibration | None = None
    self.left_out: list = []  # (tag, residual rms [sd]) of the pokes no estimate explains

  def add(self, tag, *poke) -> None:
    """Keeps one poke (poke_evidence's arguments after make_twin and the
    belief), tagged (the episode's record index), for the next `settle`."""
    if self.pending is not None:
      raise RuntimeError("settle the previous poke before adding another")
    self.pending = (tag, poke)

  def settle(self, rounds: int = 2, update: bool = True):
    """(tag, Calibration) of the pending poke with every poke so far, the
    belief moved to it where `update`; None when no poke is pending."""
    if self.pending is None:
      return None
    tag, poke = self.pending
    self.pending = None
    found = poke_evidence(self.make_twin, self.belief, *poke)
    before = list(self.evidence)
    if found is not None:
      self.evidence.append(found)
    self.calibration, self.evidence = relinearised(self.make_twin, self.prior, self.evidence,
                                                   rounds=rounds)
    if found is not None:
      rms = residual_rms(self.evidence[-1], self.calibration, self.prior.free())
      if rms > OUTLIER_RMS:
        self.left_out.append((tag, rms))
        self.calibration, self.evidence = relinearised(self.make_twin, self.prior, before,
                                                       rounds=rounds)
    if update:
      self.belief = calibrated_belief(self.prior, self.calibration)
    return tag, self.calibration
