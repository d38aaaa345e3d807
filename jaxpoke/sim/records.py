"""What an episode leaves behind: a record per poke, the episode's result, its poke log."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from jaxpoke.logs import PokeLog
from jaxpoke.sim.episode_sim import Violations


@dataclasses.dataclass
class PokeRecord:
  """One executed poke (world frame unless said; body frame at pose_before).

  planned_point (2,) body [m]; planned_impulse (2,) body [N s];
  reconstructed_impulse (2,) body [N s] from the 100 Hz tactile trace;
  momentum_change (2,) body [N s] m dv of the object over the contact window (truth);
  table_impulse (2,) body [N s] the table's friction on the object over that window
    (truth; the tool's impulse is momentum_change - table_impulse);
  predicted_pose (3,): the planner's rest pose; observed_pose (3,): camera;
  true_pose (3,): MuJoCo; pose_before (3,) observed; error: (translation [m],
  rotation [rad]) of the true pose from the goal after this poke;
  tool_speed [m/s] planned V^-; measured_tool_speed [m/s] along u just before contact;
  directional_mass [kg]; restitution_used: the e_r the tool speed was planned
  with; restitution_estimate: e_r after this poke;
  impact_error [m] |tool tip - planned| at the planned impact time;
  plan_time [s] planning call; motion_time [s] IK + Ruckig; impulse_scale: 1
  unless scaled to be feasible or aimed short (undershoot);
  contact: whether the tool touched the object; contact_duration [s] of the
  tactile contact window; contact_loss [N s] added to the planned impulse for
  the table's friction during the contact (EstimateConfig.contact_loss);
  contact_segment: the motion segment of the first contact ("strike" or
  "brake" as planned; "poke" or earlier: the tool met the object before the strike).
  slide_gain: the estimate the impulse was scaled with (EstimateConfig.slide_gain;
  NaN when off); contact_delay [s]: first contact minus the planned impact time.
  rehearsal_gain: the impulse scale the rehearsals chose (RehearsalConfig.count;
  1: none or off); rehearsed_travel [m]: each rehearsal's travel in the twin;
  rehearsal_miss: the executed (nearest) rehearsal's rest pose from the
  planner's (translation [m], rotation [rad]; () without rehearsals): what the
  twin left of the miss, against `error`'s share that it could not see.
  mu_d_estimate, mu_d_se, mass_estimate [kg], mass_se: the identified mu_d
  and mass after this poke and their standard errors (EstimateConfig.identify;
  NaN when off or without contact); tool_time_constant_estimate [s]: the
  identified tool contact's time constant; support_spread_estimate and
  com_shift_estimate (2,) [m]: the identified support spread and the CoM's
  shift from the camera's point (EstimateConfig.identify_structure);
  slide_size_sd: the sd (log units) of a slide's size that this estimate
  leaves (twin_calibration.slide_size_sd).
  """

  index: int
  planned_point: np.ndarray
  planned_impulse: np.ndarray
  reconstructed_impulse: np.ndarray
  momentum_change: np.ndarray
  table_impulse: np.ndarray
  predicted_pose: np.ndarray
  observed_pose: np.ndarray
  true_pose: np.ndarray
  pose_before: np.ndarray
  error: np.ndarray
  tool_speed: float
  measured_tool_speed: float
  directional_mass: float
  restitution_used: float
  restitution_estimate: float
  impact_error: float
  plan_time: float
  motion_time: float
  impulse_scale: float
  contact: bool
  t_start: float
  t_impact: float
  t_rest: float
  force_trace: np.ndarray = dataclasses.field(repr=False, default=None)
  pose_track: np.ndarray = dataclasses.field(repr=False, default=None)
  contact_duration: float = math.nan
  contact_loss: float = 0.0
  contact_segment: str = ""
  slide_gain: float = math.nan
  contact_delay: float = math.nan
  rehearsal_gain: float = 1.0
  rehearsed_travel: tuple = ()
  rehearsal_miss: tuple = ()
  mu_d_estimate: float = math.nan
  mu_d_se: float = math.nan
  mass_estimate: float = math.nan
  mass_se: float = math.nan
  tool_time_constant_estimate: float = math.nan
  support_spread_estimate: float = math.nan
  com_shift_estimate: tuple = (math.nan, math.nan)
  slide_size_sd: float = math.nan

  def row(self) -> dict:
    """A flat dict for tables (JSON-ready floats)."""
    f = lambda a: [float(v) for v in np.asarray(a).ravel()]
    return dict(
      poke=self.index,
      point=f(self.planned_point),
      impulse=f(self.planned_impulse),
      impulse_measured=f(self.reconstructed_impulse),
      predicted=f(self.predicted_pose),
      observed=f(self.observed_pose),
      true=f(self.true_pose),
      error_m=float(self.error[0]),
      error_rad=float(self.error[1]),
      tool_speed=self.tool_speed,
      e_r=self.restitution_estimate,
      impact_error_m=self.impact_error,
      contact=self.contact,
      rehearsals=len(self.rehearsed_travel),
      rehearsal_gain=float(self.rehearsal_gain),
    )


@dataclasses.dataclass
class EpisodeResult:
  """pokes: list[PokeRecord]; plans: the Plan of every planning call (poses of
  the belief's CoM as it was then: the camera's point until a calibration
  moves it);
  start/goal (3,); initial_observed (3,); final_pose (3,) MuJoCo; final_error
  (translation [m], rotation [rad]) of the true final pose; success: within
  tolerance; violations: Violations; qp_timings: (T, 3) [s] (model, build,
  solve) per tick; sim_time [s]; wall_time [s] (all); loop_wall_time [s]
  (the 1 kHz loop only, no planning or IK); plan_times [s]; log: PokeLog;
  identification: last online estimate (or None); notes: list[str];
  perfect_knowledge: the controller planned with the world's own object;
  belief: the object it believed in at the end (its prior updated online)."""

  pokes: list
  plans: list
  start: np.ndarray
  goal: np.ndarray
  initial_observed: np.ndarray
  final_pose: np.ndarray
  final_error: np.ndarray
  success: bool
  violations: Violations
  qp_timings: np.ndarray
  sim_time: float
  wall_time: float
  loop_wall_time: float
  plan_times: list
  log: object
  identification: dict | None
  notes: list
  perfect_knowledge: bool = True
  belief: object = None

  @property
  def real_time_factor(self) -> float:
    """Simulated time / wall time of the whole episode (> 1: faster than real time)."""
    return self.sim_time / max(self.wall_time, 1e-9)


def poke_log(records, object_id: str, obj, config, e_r: float, estimate,
             perfect_knowledge: bool = True) -> PokeLog:
  """The episode's poke log (jaxpoke.logs.PokeLog): one row per executed poke,
  the tactile impulse where the tool touched, the observed poses; meta holds
  the controller's prior object, the settings, the planner's impulses and rest
  poses and the online mu_d and mass estimates after each poke.
  Raises jaxpoke.logs.LogError (a ValueError) where a row is implausible."""
  n = len(records)
  tool_velocity = np.array(
    [
      (r.measured_tool_speed if np.isfinite(r.measured_tool_speed) else r.tool_speed)
      * r.planned_impulse
      / max(np.linalg.norm(r.planned_impulse), 1e-12)
      for r in records
    ]
  )
  meta = dict(
    source="jaxpoke.sim.episode",
    engine=f"mujoco {mujoco.__version__}",
    object=obj.to_dict(),
    closed_loop=config.closed_loop,
    tolerance=list(config.tolerance),
    restitution_estimate=e_r,
    identification=estimate,
    knowledge="perfect knowledge" if perfect_knowledge else "belief",
    mu_d_estimate=[[r.mu_d_estimate, r.mu_d_se] for r in records],
    mass_estimate=[[r.mass_estimate, r.mass_se] for r in records],
    tool_time_constant_estimate=[r.tool_time_constant_estimate for r in records],
    support_spread_estimate=[r.support_spread_estimate for r in records],
    com_shift_estimate=[list(r.com_shift_estimate) for r in records],
    impulse_source="tool-tip contact force, 100 Hz boxcar samples, integrated",
    planned_impulse=[r.planned_impulse.tolist() for r in records],
    predicted_pose=[r.predicted_pose.tolist() for r in records],
  )
  return PokeLog.from_arrays(
    object_id=[object_id] * n,
    pose_before=np.array([r.pose_before for r in records]),
    contact_point=np.array([r.planned_point for r in records]),
    pose_after=np.array([r.observed_pose for r in records]),
    # No contact: no impulse measured; the row keeps the tool velocity.
    impulse=np.array(
      [r.reconstructed_impulse if r.contact else np.full(2, np.nan) for r in records]
    ),
    tool_velocity=tool_velocity,
    directional_mass=np.array([r.directional_mass for r in records]),
    timestamp=np.array([r.t_impact for r in records]),
    force_trace=[r.force_trace for r in records],
    pose_track=[r.pose_track for r in records],
    meta=json_ready(meta),
  )


def json_ready(value):
  """value with numpy scalars and arrays as Python ones, non-finite floats as None."""
  if isinstance(value, dict):
    return {str(k): json_ready(v) for k, v in value.items()}
  if isinstance(value, (list, tuple)):
    return [json_ready(v) for v in value]
  if isinstance(value, np.ndarray):
    return json_ready(value.tolist())
  if isinstance(value, (np.floating, float)):
    return float(value) if math.isfinite(float(value)) else None
  if isinstance(value, (np.integer,)):
    return int(value)
  return value
