"""Settings of one poking episode, in groups: camera, planner, last poke, rehearsal, estimates.

Every field has one line here; why each default is what it is, with the
measurements behind it, is in docs/episode.md.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxpoke.planning.problem import check_last_poke_margin, check_last_poke_travel

# MuJoCo's restitution of the tool tip against a Table I box in the episode
# scene (experiments/fig6_restitution.py): the prior of the online e_r estimate.
DEFAULT_RESTITUTION = 0.11
# Prior of the slide gain: a poke's rest displacement over the planner model's
# displacement for its tactile impulse (0.83-0.90 over the six Table I objects).
SLIDE_GAIN_PRIOR = 0.88
MAX_REHEARSALS = 10  # each rehearsal plays the poke in the twin (~1 s of wall time)
IMPULSE_SPACE_MARGIN = 0.85  # share of the impulse space's tool speeds the planner may use
LAST_POKE_MARGIN = (0.75, 0.85)  # (cone share, speed share) kept for the budget's last poke
LAST_POKE_ROOM = (1.5, 0.8, 1.0)  # (tool speed [m/s], cone fraction, space margin) of its replan
# [kg] the arm's directional mass that replan converts impulses to tool
# speeds with: the Panda's least at its poking configurations (4.3-12.9 kg
# over the mismatch table's 470 pokes), where planner.planning_mass (2 kg)
# asks a heavy box's last poke for ~20% more tool speed than the arm needs.
LAST_POKE_DIRECTIONAL_MASS = 4.0
PLAN_RESTARTS = 8  # independent searches of a plan that missed, the best kept
APPROACH_TRAVEL = 0.02  # [m] least travel of the last poke after an approach


@dataclasses.dataclass(frozen=True)
class CameraConfig:
  """The overhead camera and how the episode looks at a resting object."""

  rest_frames: int = 96  # frames averaged for one observation (30 Hz)
  final_rest_frames: int | None = None  # frames before the budget's last poke (None: rest_frames)
  confirm_frames: int | None = 96  # frames of a second look near the tolerance's edge (None: off)
  latency: float = 0.05  # [s] from exposure to delivery
  noise: tuple = (0.002, 0.01)  # ([m], [rad]) per frame, Gaussian


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
  """How each poke is planned (jaxpoke.planning.plan) and replanned when the arm cannot make it."""

  method: str = "hybrid"  # planning method (jaxpoke.planning.METHODS)
  model: str = "fast"  # slide model the planner uses
  budget: tuple | None = None  # ((option, value), ...) solver budget (None: EPISODE_BUDGET)
  restarts: int = PLAN_RESTARTS  # searches of a plan, the best kept
  restart_missed_only: bool = True  # restart only plans that miss by half a tolerance
  key_seed: int = 0  # PRNG seed of the planner's keys
  weights: tuple | None = None  # (1/m, 1/rad, 1/poke) cost weights (None: from the tolerance)
  pokes_left: bool = True  # each call plans with the pokes left in the budget
  replans: int = 3  # extra calls when a plan's first poke is infeasible for the arm
  exclude_infeasible: bool = True  # pokes the arm could not make leave the impulse space
  workspace: tuple | None = None  # (r_min [m], r_max [m], half_angle [rad]); None: default
  cone_fraction: float = 0.6  # impulse angles within this fraction of atan(mu_s)
  tool_speed: float = 1.0  # [m/s] the tool speed that sets the impulse bound (eq. 15)
  planning_mass: float = 2.0  # [kg] the robot's directional mass in that bound
  impulse_space: bool = True  # plan within the robot's impulse space at the poke height
  impulse_space_margin: float = IMPULSE_SPACE_MARGIN  # share of its speeds used
  execution_spread: tuple | None = None  # (translation, rotation) miss priced on the last poke
  reserve_correction: bool = False  # keep a plan with one poke fewer when it reaches
  undershoot: float = 1.0  # share of the travel aimed for by a poke that completes its plan
  # That poke aimed this many sds of the belief's slide size short (online
  # identification only; None: off).
  uncertainty_aim: float | None = None
  # [m] With two or more pokes left and a belief identified online, a plan
  # that completes with a poke the belief cannot place within the tolerance
  # is planned again with one more poke, of at least this travel (None: off).
  approach: float | None = APPROACH_TRAVEL


@dataclasses.dataclass(frozen=True)
class LastPokeConfig:
  """The budget's last poke, which nothing corrects: room kept for it and given to it."""

  fallback: tuple | None = LAST_POKE_ROOM  # (speed, cone, margin) of its replan when it misses
  margin: tuple | None = LAST_POKE_MARGIN  # (cone, speed) shares kept for it while pokes remain
  travel: float | None = None  # [m] its least travel in plans with pokes before it
  # [kg] lambda of the fallback's impulse space (None: planner.planning_mass)
  directional_mass: float | None = LAST_POKE_DIRECTIONAL_MASS


@dataclasses.dataclass(frozen=True)
class RehearsalConfig:
  """Rehearsing each poke in a copy of the scene (jaxpoke.sim.rehearsal) before executing it."""

  count: int = 8  # rehearsals per poke, at most MAX_REHEARSALS (0: off)
  correction: str = "pose"  # "pose" (Newton step on the rest pose) or "travel" (impulse scale)


@dataclasses.dataclass(frozen=True)
class EstimateConfig:
  """Per-poke estimates the controller updates from its own measurements."""

  restitution: float = DEFAULT_RESTITUTION  # prior e_r
  restitution_update: bool = True  # update e_r from each tactile impulse (eq. 33)
  slide_gain: float | None = SLIDE_GAIN_PRIOR  # prior slide gain (None: impulses not scaled)
  slide_gain_update: bool = True  # re-estimate the gain after each poke
  contact_loss: bool = False  # add mu_d m g t_bar to each impulse (exclusive with slide_gain)
  # Identify mu_d and mass after each poke (through the twin) and report them;
  # None: when the episode runs with a belief, off with perfect knowledge.
  identify: bool | None = None
  # With identify, plan, aim and rehearse with the estimate from the next poke
  # on; None: as identify.
  update_belief: bool | None = None
  # With identify, the support's spread (boxes) and the CoM's place too.
  identify_structure: bool = True


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
  """Settings of one episode; the groups are CameraConfig, PlannerConfig, LastPokeConfig,
  RehearsalConfig and EstimateConfig."""

  closed_loop: bool = True  # replan from each observed rest pose (else the first plan's pokes)
  poke_budget: int = 4  # most pokes executed
  max_pokes: int = 4  # K of every planning call
  tolerance: tuple = (0.005, 0.02)  # ([m], [rad]) success on the observed pose
  symmetry: int = 1  # orientation symmetry passed to the planner (1: none)
  poke_height: float | None = None  # [m] tool-tip height (None: default_poke_height)
  impact_model: str = "rigid"  # tool velocity from the rigid impact, or "point" (eq. 15)
  record_timings: bool = True  # keep every QP tick's timings
  camera: CameraConfig = CameraConfig()
  planner: PlannerConfig = PlannerConfig()
  last_poke: LastPokeConfig = LastPokeConfig()
  rehearsal: RehearsalConfig = RehearsalConfig()
  estimates: EstimateConfig = EstimateConfig()

  def to_dict(self) -> dict:
    """Nested plain dict (JSON-ready), the inverse of `from_dict`."""
    return _plain(dataclasses.asdict(self))

  @classmethod
  def from_dict(cls, fields: dict) -> "EpisodeConfig":
    """An EpisodeConfig from a (partial) nested dict, e.g. {"camera": {"rest_frames": 24}}.

    Raises ValueError naming an unknown field or group."""
    if not isinstance(fields, dict):
      raise ValueError(f"an episode config must be a dict of fields, got {fields!r}")
    known = {f.name for f in dataclasses.fields(cls)}
    values = {}
    for name, value in fields.items():
      if name not in known:
        raise ValueError(f"unknown EpisodeConfig field {name!r}; allowed: {sorted(known)}")
      group = _GROUPS.get(name)
      if group is None:
        values[name] = tuple(value) if isinstance(value, list) else value
        continue
      if not isinstance(value, dict):
        raise ValueError(f"EpisodeConfig.{name} must be a dict of {group.__name__} fields")
      allowed = {f.name for f in dataclasses.fields(group)}
      unknown = set(value) - allowed
      if unknown:
        raise ValueError(
          f"unknown {group.__name__} field(s) {sorted(unknown)}; allowed: {sorted(allowed)}"
        )
      values[name] = group(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
    return cls(**values)


_GROUPS = {
  "camera": CameraConfig,
  "planner": PlannerConfig,
  "last_poke": LastPokeConfig,
  "rehearsal": RehearsalConfig,
  "estimates": EstimateConfig,
}


def _plain(value):
  if isinstance(value, dict):
    return {k: _plain(v) for k, v in value.items()}
  if isinstance(value, (list, tuple)):
    return [_plain(v) for v in value]
  return value


def check_positive_int(value, name: str, what: str) -> None:
  """Raises ValueError unless value is an integer >= 1 (not a bool)."""
  if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
    raise ValueError(f"{name} must be an integer >= 1 ({what}), got {value!r}")


def check_optional_number(value, name: str, what: str, low: float, high: float,
                          low_open: bool = True, unit: str = "") -> None:
  """None, or a finite number in (low, high] ([low, high] unless low_open)."""
  if value is None:
    return
  number = isinstance(value, (int, float)) and not isinstance(value, bool)
  above = number and (value > low if low_open else value >= low)
  if not (number and math.isfinite(value) and above and value <= high):
    bracket = "(" if low_open else "["
    raise ValueError(f"{name} must be None or {what} in {bracket}{low:g}, {high:g}]{unit}, "
                     f"got {value!r}")


def check_frames(frames, name: str) -> None:
  """Raises ValueError unless frames is a count of camera frames >= 1."""
  check_positive_int(frames, name, "camera frames")


def check_config(config: EpisodeConfig) -> None:
  """Raises ValueError naming the first field of `config` that is out of its range."""
  planner, last, rehearsal, estimates = (
    config.planner, config.last_poke, config.rehearsal, config.estimates
  )
  check_positive_int(planner.restarts, "planner.restarts", "searches a plan")
  if planner.impulse_space and not 0 < float(planner.impulse_space_margin) <= 1:
    raise ValueError(
      f"planner.impulse_space_margin must be in (0, 1], got {planner.impulse_space_margin}"
    )
  if not 0 < float(planner.undershoot) <= 1:
    raise ValueError(
      f"planner.undershoot must be a fraction of the planned travel in (0, 1], got "
      f"{planner.undershoot!r}"
    )
  check_optional_number(planner.uncertainty_aim, "planner.uncertainty_aim", "a number of sds",
                        0.0, 3.0, low_open=False)
  check_optional_number(planner.approach, "planner.approach", "the last poke's least travel",
                        0.0, 0.2, unit=" m")
  count = rehearsal.count
  if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_REHEARSALS:
    raise ValueError(
      f"rehearsal.count must be an integer in [0, {MAX_REHEARSALS}], got {count!r}"
    )
  room = last.fallback
  if room is not None:
    try:
      speed, cone_fraction, margin = (float(v) for v in room)
      good = planner.tool_speed <= speed < math.inf and (
        planner.cone_fraction <= cone_fraction <= 1
      ) and planner.impulse_space_margin <= margin <= 1
    except (TypeError, ValueError):
      good = False
    if not good:
      raise ValueError(
        "last_poke.fallback must be None or (tool speed [m/s] >= planner.tool_speed, cone "
        "fraction in [planner.cone_fraction, 1], impulse-space margin in "
        f"[planner.impulse_space_margin, 1]), got {room!r}"
      )
  check_optional_number(last.directional_mass, "last_poke.directional_mass",
                        "the arm's directional mass of the last poke's room plan",
                        float(planner.planning_mass), 50.0, low_open=False, unit=" kg")
  check_last_poke_margin(last.margin)
  check_last_poke_travel(last.travel)
  for name in ("margin", "travel"):
    if getattr(last, name) is not None and not planner.pokes_left:
      raise ValueError(
        f"last_poke.{name} needs planner.pokes_left=True: it belongs to the budget's last poke"
      )
  for name in ("rest_frames", "final_rest_frames", "confirm_frames"):
    frames = getattr(config.camera, name)
    if frames is not None or name == "rest_frames":
      check_frames(frames, f"camera.{name}")
  for name in ("restart_missed_only", "exclude_infeasible"):
    if not isinstance(getattr(planner, name), (bool, np.bool_)):
      raise ValueError(f"planner.{name} must be True or False, got {getattr(planner, name)!r}")
  for name in ("identify", "update_belief"):
    value = getattr(estimates, name)
    if value is not None and not isinstance(value, (bool, np.bool_)):
      raise ValueError(f"estimates.{name} must be None, True or False, got {value!r}")
  if not isinstance(estimates.identify_structure, (bool, np.bool_)):
    raise ValueError("estimates.identify_structure must be True or False, got "
                     f"{estimates.identify_structure!r}")
  if rehearsal.correction not in ("pose", "travel"):
    raise ValueError(
      f"rehearsal.correction must be 'pose' or 'travel', got {rehearsal.correction!r}"
    )
  if estimates.slide_gain is not None:
    gain = estimates.slide_gain
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not 0 < gain <= 2:
      raise ValueError(f"estimates.slide_gain must be None or a number in (0, 2], got {gain!r}")
    if estimates.contact_loss:
      raise ValueError(
        "estimates.slide_gain and estimates.contact_loss both correct the impulse for the "
        "contact's duration; set slide_gain=None to use contact_loss"
      )
  if planner.weights is None:
    tol_t, tol_r = (float(v) for v in config.tolerance)
    if not (tol_t > 0 and tol_r > 0):
      raise ValueError(f"tolerance must be two numbers > 0 ([m], [rad]), got {config.tolerance}")
