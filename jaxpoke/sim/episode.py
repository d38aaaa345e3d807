"""A poking episode in C MuJoCo at 1 kHz: plan -> IK/Ruckig -> QP tracker -> torques -> impact.

The scene is models/panda.xml (torque motors, the poking tool), the table
plane z = 0 and the object generated from a `PlanarObject` (`episode_mjcf`):
box geom, cylinder geom or the prism's extruded mesh; elliptic cones; the
object-table contact and friction mu_d as in jaxpoke.sim.free_object; the
tool tip against the object with friction mu_s (MuJoCo takes the larger of
the two geoms' coefficients).

Per poke (`run_episode`):

1. observe the object at rest (camera frames averaged, sensors.PoseCamera);
2. plan from the observed pose (closed loop) or take the next poke of the
   first plan (open loop), `jaxpoke.planning.plan` with fixed shapes;
3. the poke point in the world, moved out by the tip radius along the
   contour normal; the tool speed from eq. (15) with the directional mass and
   the current e_r estimate (inside plan_poke_motion); Ruckig segments at
   limits the tracker can follow (control.tracking_planning_limits); the
   retract and avoid waypoints TRANSIT_CLEARANCE above the object (the moves
   between them then cannot sweep the tool through it); the tool reaches the
   poke state already decelerating (IMPACT_DECELERATION x mu_d g, within the
   joint limits) and brakes on from there, so it falls behind the sliding
   object instead of catching it up and pushing it;
4. 1 kHz: QPTracker -> tau -> mj_step; the tactile sensor records the tool
   force; the object slides under MuJoCo's friction until it rests;
5. the impulse reconstructed from the force trace updates e_r (eq. 33) and,
   when available, the online identifier.

`EpisodeResult.log` is a jaxpoke.logs.PokeLog (force_trace, pose_track).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Callable, NamedTuple

import mujoco
import numpy as np

from jaxpoke.control import Obstacle
from jaxpoke.robot.model import PANDA_XML, Q_HOME, TOOL_TIP_RADIUS
from jaxpoke.sim.free_object import SOLIMP, SOLREF

DT = 1e-3  # [s] physics and control period
# MuJoCo's restitution of the tool tip against a Table I box with this scene
# (experiments/fig6_restitution.py); the prior of the online e_r estimate.
DEFAULT_RESTITUTION = 0.11


def _vec(values) -> str:
  return " ".join(f"{float(v):.9g}" for v in values)


def object_body_mjcf(obj, pose=(0.55, 0.0, 0.0), name: str = "object") -> tuple[str, str]:
  """(asset, body) MJCF snippets of a PlanarObject as a free body at `pose` (x, y, theta)."""
  mass, izz, mu = float(obj.mass), float(obj.inertia), float(obj.mu_d)
  length, width, height = (float(v) for v in np.asarray(obj.size))
  offset = np.asarray(obj.com_offset, float)
  com_height = float(obj.com_height)
  centre = (-offset[0], -offset[1], height / 2 - com_height)
  contact = (
    f'friction="{mu:.9g} 0 0" condim="3" solref="{_vec(SOLREF)}" '
    f'solimp="{_vec(SOLIMP)}" rgba="0.8 0.6 0.3 1"'
  )
  asset = ""
  if obj.shape == "box":
    geom = (
      f'<geom name="{name}" type="box" size="{_vec((length / 2, width / 2, height / 2))}"'
      f' pos="{_vec(centre)}" {contact}/>'
    )
    ixx, iyy = mass * (width**2 + height**2) / 12, mass * (length**2 + height**2) / 12
  elif obj.shape == "cylinder":
    radius = float(obj.radius)
    geom = (
      f'<geom name="{name}" type="cylinder" size="{_vec((radius, height / 2))}" '
      f'pos="{_vec(centre)}" {contact}/>'
    )
    ixx = iyy = mass * (3 * radius**2 + height**2) / 12
  elif obj.shape == "prism":
    contour = np.asarray(obj.contour, float)
    bottom = np.concatenate([contour, np.full((len(contour), 1), -com_height)], 1)
    top = bottom + np.array([0.0, 0.0, height])
    asset = f'<mesh name="{name}_mesh" vertex="{_vec(np.concatenate([bottom, top]).ravel())}"/>'
    geom = f'<geom name="{name}" type="mesh" mesh="{name}_mesh" {contact}/>'
    ixx = iyy = izz / 2 + mass * height**2 / 12
  else:
    raise ValueError(f"unknown shape {obj.shape!r}; allowed: box, cylinder, prism")
  x, y, theta = (float(v) for v in pose)
  quat = (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))
  body = (
    f'<body name="{name}" pos="{x:.9g} {y:.9g} {com_height + 1e-4:.9g}" '
    f'quat="{_vec(quat)}">\n      <freejoint name="{name}_free"/>\n'
    f'      <inertial pos="0 0 0" mass="{mass:.9g}" diaginertia="{_vec((ixx, iyy, izz))}"/>'
    f"\n      {geom}\n    </body>"
  )
  return asset, body


def episode_mjcf(obj, pose=(0.55, 0.0, 0.0), timestep: float = DT, tool_solref=None) -> str:
  """The episode scene as one MJCF string: panda.xml + table + the object at `pose`.

  The tool tip's friction is set to obj.mu_s (tool-object friction, eq. 26).
  tool_solref: (time constant [s], damping ratio) of the tool tip's contacts
  with SOLIMP (None: panda.xml's, MuJoCo's default 0.02 s, which MuJoCo
  averages with the object's SOLREF to a 12.5 ms time constant).
  """
  text = PANDA_XML.read_text()
  asset, body = object_body_mjcf(obj, pose)
  mu_s = float(obj.mu_s)
  tip = 'friction="0.1 0.005 0.0001"'
  if tip not in text:
    raise ValueError("panda.xml changed: tool_tip_col friction attribute not found")
  contact = f'friction="{mu_s:.9g} 0.005 0.0001"'
  if tool_solref is not None:
    solref = np.asarray(tool_solref, float)
    if solref.shape != (2,) or not np.all(np.isfinite(solref)) or solref[0] < 2 * timestep or (
      solref[1] <= 0
    ):
      raise ValueError(
        f"tool_solref must be (time constant >= 2 timesteps = {2 * timestep:g} s, "
        f"damping ratio > 0), got {tool_solref!r}"
      )
    contact += f' solref="{_vec(solref)}" solimp="{_vec(SOLIMP)}"'
  text = text.replace(tip, contact, 1)
  head = '<compiler angle="radian" autolimits="true"/>'
  option = (
    f'{head}\n  <option timestep="{timestep:.9g}" cone="elliptic" '
    'integrator="implicitfast"/>\n  <visual><global offwidth="640" offheight="480"/>'
    "</visual>"
  )
  if asset:
    option += f"\n  <asset>{asset}</asset>"
  text = text.replace(head, option, 1)
  world = (
    f'  <light pos="0.5 0 2.0" dir="0 0 -1" directional="true"/>\n'
    f'    <geom name="table" type="plane" size="2 2 0.05" rgba="0.75 0.6 0.45 1" '
    f'friction="{float(obj.mu_d):.9g} 0 0" condim="3" solref="{_vec(SOLREF)}" '
    f'solimp="{_vec(SOLIMP)}"/>\n    {body}\n  </worldbody>'
  )
  return text.replace("</worldbody>", world, 1)


# --------------------------------------------------------------------------
# The episode.

POKE_WINDOW_SEGMENTS = ("poke", "strike", "brake")  # tool tip and rod may touch the object here
TOOL_EXEMPT = frozenset({"tool_tip", "tool_rod"})
REST_SPEED = 2e-3  # [m/s] object speed below which it counts as resting
REST_SPIN = 1e-2  # [rad/s]
REST_HOLD = 0.05  # [s] resting this long before the camera is read
MAX_SLIDE_TIME = 4.0  # [s] give up waiting for rest after this
IMPULSE_RETRIES = (1.0, 0.8, 0.6, 0.4)  # impulse scales tried when a poke is infeasible
INFEASIBLE_ATTEMPTS = 2  # closed loop: extra planning rounds when a poke is infeasible
# [m] a poke whose tool is this far behind its reference when the poke
# segment begins is aborted (the QP's collision avoidance held it back above
# the object: in one Box 1 episode 80 mm, and it then struck the object from
# above and pinned it); the robot holds ABORT_HOLD [s] and the loop replans.
TRACKING_ABORT = 0.01
# [rad] outside the poke window a motion is stopped the same way when a joint
# is this far from its reference (the tracker stays within ~0.01 rad; a
# held-back arm that catches up later does so at its velocity limits).
TRANSIT_ABORT = 0.1
ABORT_HOLD = 0.3
# [s] tool-object contact ticks further apart than this are separate touches:
# the impact is the first run, and only it is the tactile impulse. After a
# poke of a few mm the tool can stay against the object, or touch it again,
# for seconds (5 of the 385 pokes of session 12's table, 1-5.5 mm of travel):
# over the whole span the "impulse" read 2-30 times the planned one, for no
# momentum change (a push against static friction).
CONTACT_RUN_GAP = 0.1
# [s] the longest impact: the first run is cut this long after its first
# tick (every other poke of that table touched for 14-39 ms). On a cut poke
# the 100 Hz tactile samples overlapping the cut still count whole, so up to
# 10 ms of the push's force is read past it.
IMPACT_WINDOW = 0.06
GRAVITY = 9.81  # [m/s^2]
# Tool deceleration at impact, in units of the object's mu_d g: the tool must
# fall behind the sliding object at once or it catches up and pushes it.
IMPACT_DECELERATION = 2.5
# [s] the deceleration at the impact changes the tool speed by 5% in 5 ms
# (speed / STRIKE_SPEED_TIME): slow pokes at the full IMPACT_DECELERATION
# met an object 2-3 mm early at 1.5 times the planned speed.
STRIKE_SPEED_TIME = 0.1
# [s] prior of the tool-object contact window (EpisodeConfig.contact_loss):
# Box 1's windows in the episode scene were 30-40 ms.
CONTACT_TIME_PRIOR = 0.03
# Prior of EpisodeConfig.slide_gain: the rest displacement of a poke over the
# model's displacement for its tactile impulse. In the 240-episode table
# (jaxpoke 0.x, session 6) it was 0.83-0.90 for all six objects (median per
# object; 0.88 for Box 1 with 3.5% scatter, whatever the poke's size), while
# the additive contact loss left short pokes 20-35% long and long ones 10% short.
SLIDE_GAIN_PRIOR = 0.88
MAX_REHEARSALS = 10  # EpisodeConfig.rehearsals: each one plays the poke in the twin (~1 s)
# Rehearsals stop once the impulse scale they ask for is within this of 1
# ("travel"), or once the rehearsed rest pose is within this of the planned
# one ([m], [rad]; "pose": a repeated poke scatters by about 1.5% of its travel).
REHEARSAL_SETTLED = 0.01
REHEARSAL_TOLERANCE = (0.001, 0.004)
REHEARSAL_STEP_FRACTIONS = (1.0, 0.5, 0.25)
# Relative scatter of one poke's slide gain in MuJoCo (Box 1: 0.035 in log),
# and of the prior across objects (0.83-0.90): the online estimate's weights.
SLIDE_GAIN_SCATTER = 0.035
SLIDE_GAIN_PRIOR_SCATTER = 0.04
# [m] the retract and avoid waypoints are this far above the object's top.
TRANSIT_CLEARANCE = 0.05
# The planner's impulse space: its tool speeds scaled by IMPULSE_SPACE_MARGIN
# (samples 2 cm and 10 degrees apart, the prior e_r, and no retract or avoid
# waypoints, which depend on where the tool is), not eroded: the episode
# replans when a poke is infeasible, and on 48 random Box 1 problems the
# planner reached 83% without erosion, 50% eroded along the direction and
# 35% eroded everywhere (with 86%, 93% and 97% of sampled pokes feasible).
IMPULSE_SPACE_ERODE = None
# EpisodeConfig.impulse_space_margin's default. At 0.85 the fastest pokes
# (0.88 m/s for Box 1 in the short test episode) can overrun joint velocity
# and position limits after the impact; 0.7 avoided that there, but over 10
# Box 1 episodes it needed more pokes and ended further from the goals.
IMPULSE_SPACE_MARGIN = 0.85
# Before APPROACH_GUARD [s] ahead of the planned impact, and farther than
# APPROACH_GUARD_DISTANCE [m] from where the tip meets the object, the tool tip
# keeps APPROACH_CLEARANCE [m] from the object (`approach_clearance`). The
# distance is for slow pokes: at 0.02-0.08 m/s the last 20 ms are 0.4-1.6 mm
# of a straight run-up, which meets the surface at an angle and so passed
# 0.4-1.2 mm from it: last pokes of 3 accuracy-table episodes were refused
# for that (2 of them then missed).
APPROACH_GUARD = 0.02
APPROACH_GUARD_DISTANCE = 0.005
APPROACH_CLEARANCE = 0.002
TOOL_ROD_RADIUS = 0.01  # [m] models/panda.xml tool_rod_col
ROD_SAMPLES = (0.025, 0.06, 0.1, 0.14)  # [m] behind the tip along the tool axis
# The closed loop's last poke of the budget (EpisodeConfig.last_poke_margin,
# last_poke_fallback): plans with pokes to come keep it within 0.75 of the
# cone and 0.85 of the impulse space's speed; planned itself, it may use up
# to 1.5 m/s, 0.8 of the cone and all of the impulse space where the goal
# needs it. On the 120 closed-loop problems of experiments/accuracy_table.py:
# 98 reached 5 mm / 0.02 rad against 88 without (89 with 1.3 m/s alone).
LAST_POKE_MARGIN = (0.75, 0.85)
LAST_POKE_ROOM = (1.5, 0.8, 1.0)
# [m] constraint violation a room plan may keep (0.1 mm outside W, or 0.1% of
# the space's peak tool speed beyond it): a plan ending 62 mm off instead of
# 96 mm was turned down for 5 um.
ROOM_VIOLATION_SLACK = 1e-4
# A pose observed inside the tolerance by less than this many standard
# errors of the camera's average gets a second look (EpisodeConfig.confirm_frames).
CONFIRM_SIGMAS = 2.0
# EpisodeConfig.plan_restarts' default. From the 120 accuracy-table starts a
# single search (EPISODE_BUDGET, 73 ms) planned within half the tolerance
# for 72% of the goals, the best of 8 for 93% (0.36 s), one search and 8
# where it missed for 94% (a mean 0.20 s; experiments/bench_restarts.py):
# where the impulse space leaves little room, which basin CEM falls into
# depends on the key.
# Restarting only the plans that miss, the closed loop reached 111 of the 120
# episodes against 105 (8 won, 2 lost; accuracy_table_closed_s11.json).
PLAN_RESTARTS = 8
# The hybrid planner's budget in episodes (EpisodeConfig.plan_budget).
EPISODE_BUDGET = (
  ("num_samples", 512),
  ("num_elites", 24),
  ("iterations", 12),
  ("num_polished", 8),
  ("polish_steps", 20),
)

# Where the Panda pokes a Table I object well with the tool at 0.04-0.1 m: the
# poke points of the plan are kept in the ring sector (r_min [m], r_max [m],
# half_angle [rad]) around the base facing +x. The planner's default
# AnnulusSector (0.30-0.75 m, 81 deg) knows nothing of the poke direction or
# of the launch point up to 0.18 m behind the poke point, and in 5 closed-loop
# Box 1 episodes 3 had poke points the robot could not reach (x ~ 0.70-0.73 m)
# or launch points at y = -0.32 m. At r = 0.65 m this sector spans |y| < 0.28 m.
POKING_REGION = (0.33, 0.65, 0.45)
# When the first poke of a plan is infeasible for the robot, the episode
# replans with these (r_min, r_max, half_angle, max-impulse factor) in turn,
# each with a new PRNG key (same planner shapes: no recompilation), before it
# falls back to scaling the impulse down (IMPULSE_RETRIES) or skipping it.
REPLAN_SCHEDULE = (
  (0.33, 0.65, 0.45, 1.0),
  (0.35, 0.62, 0.38, 1.0),
  (0.36, 0.60, 0.32, 0.75),
  (0.38, 0.58, 0.28, 0.6),
)


def poking_workspace(r_min: float, r_max: float, half_angle: float):
  """The planner's workspace (jaxpoke.workspace.AnnulusSector) around a Panda base at 0."""
  from jaxpoke.workspace import AnnulusSector

  return AnnulusSector(r_min=float(r_min), r_max=float(r_max), half_angle=float(half_angle))


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
  """Settings of one episode.

  closed_loop: replan from each observed rest pose (else execute the first
    plan's pokes at its predicted poses, no feedback).
  poke_budget: most pokes executed; max_pokes: K of every planning call.
  tolerance: ([m], [rad]) success on the observed pose (closed loop stops there).
  symmetry: orientation symmetry passed to the planner (1: none).
  restitution: prior e_r; updated per poke from the reconstructed impulse (eq. 33).
  identify: feed each poke to jaxpoke.identify.online_identifier (estimates
    are logged; planning keeps the nominal object).
  poke_height: tool-tip height [m] (None: `default_poke_height`).
  tool_speed: [m/s] tool speed that sets the planner's impulse bound (eq. 15
    with lambda = planning_mass and the prior e_r); planning_mass [kg].
  cone_fraction: impulse angles within this fraction of atan(mu_s): MuJoCo's
    soft tool contact slips before the cone's edge (the planner's default 0.95
    lost most of the tangential impulse).
  workspace: (r_min [m], r_max [m], half_angle [rad]) of the poke points'
    region (`poking_workspace`, e.g. `POKING_REGION`); None: the planner's
    default AnnulusSector (0.30-0.75 m, 81 deg), enough with the impulse space,
    which knows where and along which directions the arm pokes.
  impact_model: "rigid" (the tool velocity from the object's inverse mass at
    the poke point, jaxpoke.impact.tool_velocity_for_impulse, the same model
    the planner's impulse space checks) or "point" (the tool along the
    impulse at eq. (15)'s speed, the paper's: off the CoM line the object
    meets the tool with a lighter effective mass, and in 3 Box 1 episodes
    it took 35-70% of the planned momentum).
  impulse_space: plan with the robot's impulse space at the poke height
    (jaxpoke.robot.workspace_map.impulse_space: the largest tool speed along
    each direction at each table point, launch point reachable), its speeds
    scaled by impulse_space_margin; else only the region and the tool-speed bound.
  replans: extra planning calls when a plan's first poke is infeasible for
    the robot at the planned impulse (closed loop): new keys, narrower
    regions and lower impulse bounds from REPLAN_SCHEDULE; only when all
    fail is the impulse scaled down or the poke skipped.
  exclude_infeasible: each poke the arm could not make (its world point and
    tool direction) leaves the planner's impulse space (ImpulseSpace.without)
    until a poke is executed, so the replans look elsewhere; without it they
    found the same poke again (the cylinder's last pokes: 3 x 3 replans with
    launch points within 5 mm of each other, all out of reach).
  rest_frames: camera frames averaged for one observation (96: 3.2 s at
    30 Hz, a standard error of 0.2 mm / 0.001 rad; at 24 the observed pose
    missed by a median 0.75 mm / 0.002 rad, experiments/twin_vs_real.py).
    The rehearsals start from the observed pose; from the true pose the twin
    lands on the real rest pose to 2 um, from a 24-frame observation a
    median 1.0 mm / 0.006 rad off (4.4 mm / 0.019 rad on a 159 mm poke): 1 mm
    of start pose moved a 158 mm Box 1 poke's rest by 13 mm. With 96 the
    real miss follows the twin's (correlation 0.92 over 390 pokes of the
    accuracy table), so what is left of it is the rehearsals' to close.
  final_rest_frames: frames averaged for the observation before the budget's
    last poke, in a closed loop (None: rest_frames): that poke's miss is the
    episode's, and 1 mm of start pose moves a long poke's rest by 13 mm.
    With 24 frames a look, 90 here rescued 2 of 17 closed-loop misses of the
    accuracy table (accuracy_table_closed_final_frames90_failures.json); every
    look now averages 96, so it is off.
  confirm_frames: frames of a second look, in a closed loop with pokes left,
    when the observed pose is inside the tolerance by less than
    CONFIRM_SIGMAS standard errors of the camera's average (0.8 mm / 0.004
    rad at 24 frames, 0.4 mm / 0.002 rad at 96): the loop stops only if the
    average of both looks is inside too, and pokes again from it otherwise.
    None: off (the loop stops on the first look). On the accuracy table (24
    frames a look) it rescued the 2 episodes that had stopped on a pose seen
    inside whose true rotation was 0.021-0.022 rad, and every other episode
    that took it ended as before (15 rerun).
  camera_latency [s], camera_noise ([m], [rad]).
  plan_method, plan_model, key_seed: passed to jaxpoke.planning.plan.
  plan_budget: ((option, value), ...) solver budget for plan_method (None:
    the planner's default, tuned for latency; the impulse space leaves a
    small feasible set, which 24 x 3 CEM samples mostly miss: on 64 random
    Box 1 problems 23% were planned reachable against 80% with EPISODE_BUDGET).
  plan_restarts: independent searches of a plan, the best kept
    (jaxpoke.planning.plan's restarts; PLAN_RESTARTS).
  restart_missed_only: the restarts only where one search's plan misses the
    goal by more than half the tolerance or violates a constraint (their
    first search is that one, so they are never costlier); False: every plan.
  record_timings: keep every QP tick's timings.
  slide_gain: prior of the rest displacement of a poke over the planner
    model's displacement for the tool's (tactile) impulse, about 0.83-0.90
    in MuJoCo (SLIDE_GAIN_PRIOR): the tool's impulse is spread over a 30 ms
    pulse while the object already moves and the table brakes it. Each
    poke's impulse is scaled by 1 / sqrt(gain), since the rest displacement
    grows as the impulse squared; None: not scaled. In a closed loop with
    slide_gain_update, the gain is re-estimated after each poke from the
    observed displacement and the tactile impulse (weighted by how far the
    poke went against the camera's noise, the prior as one observation).
    It replaces contact_loss (both on is refused): on Box 1's 73 closed-loop
    pokes the additive loss left the displacement's log with a slope of
    -0.22 on the impulse's log (short pokes 20-35% long), the gain with none.
  slide_gain_update: see slide_gain.
  rehearsals: before each poke, play its run-up, impact and brake up to this
    many times in a copy of the scene with the object at the observed pose
    (jaxpoke.sim.rehearsal), correcting the poke after each, and execute
    the rehearsed poke that landed nearest the plan's rest pose (a
    correction is never sent unrehearsed: unverified, the last of two went
    5-15 mm off on long pokes); 0: off. In MuJoCo the copy is the world's
    own model, so this is model-predictive aiming with a perfect twin. On
    the same 20 Box 1 problems, closed loop, 80-85% of episodes reached 5 mm
    / 0.02 rad with 4 (Box 4: 50-65% in three runs), 75% with 2 unverified
    ones (Box 4: 50%), 45% without; a rehearsal costs about 0.3-0.5 s of
    wall time, a corrected motion 0.3-1 s more. 8 (the default, at most
    MAX_REHEARSALS): with 96 camera frames, 4 left 91% of the pokes that
    used them all unconverged in the twin (median 1.5 mm, p90 6.8 mm); 8
    leave a median 1.0 mm, p90 4.7 mm, and the accuracy table reached 105
    of 120 against 100 with 4 (accuracy_table_closed_s10.json).
  rehearsal_correction: "travel" scales the impulse by sqrt(planned /
    rehearsed travel) (60% on those problems with 2 rehearsals; the miss
    along the path fell from an IQR of 18% of the travel to 3%, across it
    stayed 7-8%); "pose" (IQR 6.5% along, 2.3% across) takes a Newton step
    on the rehearsed rest pose (x, y, theta) in the poke's contour
    parameter, angle and magnitude (jaxpoke.sim.rehearsal.corrected_command:
    weighted by the tolerance, bounded by the cone and the poke's edge),
    from the nearest rehearsal so far, with the planner's coupled model's
    Jacobian updated by Broyden's rule after each rehearsed step and half
    the step after each one that missed further, so the rehearsals also
    correct the poke's miss across its path and its turn.
  contact_loss: add mu_d m g t_bar to each poke's impulse, t_bar the running
    mean of half the tactile contact windows (prior CONTACT_TIME_PRIOR / 2 as
    one pseudo-observation). The planner's impulse is the object's momentum
    right after an instantaneous impact; MuJoCo's tool contact lasts 10-40 ms
    while the table's friction acts. A tool impulse J spread over a pulse
    whose force centroid is t_bar after the first contact slides the object
    J^2 / (2 m^2 mu g) - t_bar J / m, as far as an instantaneous J - mu m g t_bar
    to first order (t_bar about half the window for a symmetric pulse).
  tool_solref: the tool tip's contact solref (`episode_mjcf`): the scene's
    stiffness, not the controller's; None keeps panda.xml's.
  restitution_update: update e_r from each poke's tactile impulse (else the
    prior `restitution` throughout).
  plan_pokes_left: each planning call allows only the pokes left in the
    budget (jaxpoke.planning.plan's pokes_left), else max_pokes.
  plan_weights: the planner's (translation [1/m], rotation [1/rad], pokes
    [1/poke]) weights; None: rotation weighed as the tolerance weighs it
    (1, tol_t / tol_r, 1e-3). The planner's default (1, 0.1, 1e-3) values
    0.01 rad like 1 mm, so at a 5 mm / 0.02 rad tolerance it traded 2.5 times
    too much rotation for translation.
  execution_spread: (translation, rotation) error of an executed poke as a
    fraction of its travel and turn, priced on each plan's last poke
    (jaxpoke.planning make_problem's execution_spread) in a closed loop with
    two or more pokes left: feedback corrects every poke but the last, so
    the planner prefers big early pokes and a short last one. (0.1, 0.1) is
    what Box 1's closed-loop pokes missed by (0.094 of travel + 1.4 mm, 0.097
    of turn + 0.006 rad over 148 pokes). Off (None) by default: on the same
    20 Box 1 problems it reached 5 mm / 0.02 rad in 25% of episodes against
    45% without. The plans it chose deferred their big poke rather than
    shrinking the last one, and misses scatter with the delivered impulse
    (+-10% at the planned tool speed) more than with a poke's length.
  reserve_correction: in a closed loop with two or more pokes left, plan
    first with one poke fewer and keep that plan when it reaches the goal
    (Plan.reachable): the last poke is then left to correct the others'
    misses instead of being a long poke whose miss nothing corrects.
  undershoot: fraction of the planned travel aimed for when the poke about to
    be executed completes its plan while a poke is still left after it. A
    poke's miss is mostly along its own path (std 16% of travel against 7%
    across it on Box 1) and friction that does not depend on speed makes
    the rest pose self-similar in the impulse (travel and turn grow as J^2),
    so the impulse is scaled by sqrt(undershoot): the object most likely
    stops short, where a poke in the same direction can finish, rather than
    beyond, where the arm would have to poke from the other side. 1: off.
  last_poke_fallback: (tool speed [m/s], cone fraction, impulse-space
    margin) for the last poke of the budget, in a closed loop: when the plan
    for it ends more than half a tolerance off, it is planned again with
    this much room and the nearer plan is kept (the rehearsals then check
    the wider cone in the scene's copy). None: off.
  last_poke_margin: (cone share, speed share) that a closed loop's plans
    keep on the budget's last poke while two or more pokes are left
    (jaxpoke.planning make_problem's last_poke_margin; a plan with a poke to
    spare keeps none); that poke, replanned from where the others really
    stopped, then has the room to absorb their miss. A plan that cannot
    keep it is planned again without. None: off. With LAST_POKE_MARGIN and
    LAST_POKE_ROOM, 98 of the 120 closed-loop problems of the accuracy
    table reached 5 mm / 0.02 rad, against 88 without either.
  last_poke_travel: [m] the least travel of the same poke in those plans
    (make_problem's last_poke_travel): the pokes before it stop short of the
    goal by at least this much, so that their overshoot (up to 15 mm on the
    accuracy table) is still ahead of it; a last poke cannot pull the object
    back. Kept with the margin, dropped with it. None: off: at 0.02 m (with
    24 frames a look and the second look) the accuracy table reached 99 of
    120 against 98, 12 episodes won and 11 lost (accuracy_table_closed_travel20.json):
    the plans it changes re-roll episodes as much as they mend them; on top
    of the restarts, 105 against 111, 4 won and 10 lost
    (accuracy_table_closed_s11_travel20.json).
  """

  closed_loop: bool = True
  poke_budget: int = 4
  max_pokes: int = 4
  tolerance: tuple = (0.005, 0.02)
  symmetry: int = 1
  restitution: float = DEFAULT_RESTITUTION
  identify: bool = False
  poke_height: float | None = None
  rest_frames: int = 96
  camera_latency: float = 0.05
  camera_noise: tuple = (0.002, 0.01)
  cone_fraction: float = 0.6
  tool_speed: float = 1.0
  planning_mass: float = 2.0
  workspace: tuple | None = None
  impact_model: str = "rigid"
  impulse_space: bool = True
  impulse_space_margin: float = IMPULSE_SPACE_MARGIN
  replans: int = 3
  plan_method: str = "hybrid"
  plan_model: str = "fast"
  plan_budget: tuple | None = None
  plan_restarts: int = PLAN_RESTARTS
  restart_missed_only: bool = True
  key_seed: int = 0
  record_timings: bool = True
  rehearsals: int = 8
  exclude_infeasible: bool = True
  rehearsal_correction: str = "pose"
  slide_gain: float | None = SLIDE_GAIN_PRIOR
  slide_gain_update: bool = True
  contact_loss: bool = False
  tool_solref: tuple | None = None
  restitution_update: bool = True
  plan_pokes_left: bool = True
  plan_weights: tuple | None = None
  execution_spread: tuple | None = None
  reserve_correction: bool = False
  undershoot: float = 1.0
  last_poke_fallback: tuple | None = LAST_POKE_ROOM
  last_poke_margin: tuple | None = LAST_POKE_MARGIN
  last_poke_travel: float | None = None
  final_rest_frames: int | None = None
  confirm_frames: int | None = 96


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
  the table's friction during the contact (EpisodeConfig.contact_loss);
  contact_segment: the motion segment of the first contact ("strike" or
  "brake" as planned; "poke" or earlier: the tool met the object before the strike).
  slide_gain: the estimate the impulse was scaled with (EpisodeConfig.slide_gain;
  NaN when off); contact_delay [s]: first contact minus the planned impact time.
  rehearsal_gain: the impulse scale the rehearsals chose (EpisodeConfig.rehearsals;
  1: none or off); rehearsed_travel [m]: each rehearsal's travel in the twin;
  rehearsal_miss: the executed (nearest) rehearsal's rest pose from the
  planner's (translation [m], rotation [rad]; () without rehearsals): what the
  twin left of the miss, against `error`'s share that it could not see.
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
class Violations:
  """Ticks at which a Franka limit was exceeded in MuJoCo (must all be 0).

  position: q outside [Q_MIN, Q_MAX]; velocity: |dq| > DQ_MAX; torque:
  commanded |tau| beyond the actuator range (clip active); relaxed: QP ticks
  whose torque-rate or collision rows had to be relaxed; robot_table:
  steps with a robot-table contact; arm_object: steps with a contact between
  the object and any robot geom but the tool tip.
  """

  position: int = 0
  velocity: int = 0
  torque: int = 0
  relaxed: int = 0
  robot_table: int = 0
  arm_object: int = 0

  def total(self) -> int:
    return self.position + self.velocity + self.torque


@dataclasses.dataclass
class EpisodeResult:
  """pokes: list[PokeRecord]; plans: the Plan of every planning call;
  start/goal (3,); initial_observed (3,); final_pose (3,) MuJoCo; final_error
  (translation [m], rotation [rad]) of the true final pose; success: within
  tolerance; violations: Violations; qp_timings: (T, 3) [s] (model, build,
  solve) per tick; sim_time [s]; wall_time [s] (all); loop_wall_time [s]
  (the 1 kHz loop only, no planning or IK); plan_times [s]; log: PokeLog;
  identification: last online estimate (or None); notes: list[str]."""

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

  @property
  def real_time_factor(self) -> float:
    """Simulated time / wall time of the whole episode (> 1: faster than real time)."""
    return self.sim_time / max(self.wall_time, 1e-9)


def pose_error(pose, goal, symmetry: int = 1) -> np.ndarray:
  """(translation [m], rotation [rad]) of a pose from the goal (rotation modulo 2 pi / symmetry)."""
  period = 2 * math.pi / symmetry
  d = (float(goal[2]) - float(pose[2]) + period / 2) % period - period / 2
  return np.array([math.hypot(pose[0] - goal[0], pose[1] - goal[1]), abs(d)])


def near_tolerance_edge(err, tolerance, camera_noise, frames: int,
                        sigmas: float = CONFIRM_SIGMAS) -> bool:
  """Whether a pose error (translation [m], rotation [rad]) observed as the
  average of `frames` camera frames (noise per frame (m, rad)) is within
  `sigmas` standard errors of the tolerance's edge, or beyond it.
  Raises ValueError for NaN or negative errors, tolerances or noise, frames < 1."""
  _check_frames(frames, "frames")
  err = _non_negative_pair(err, "err")
  tolerance = _non_negative_pair(tolerance, "tolerance")
  sigma = _non_negative_pair(camera_noise, "camera_noise") / math.sqrt(frames)
  if not (math.isfinite(sigmas) and sigmas >= 0):
    raise ValueError(f"sigmas must be a finite number >= 0, got {sigmas!r}")
  return bool(np.any(err > tolerance - sigmas * sigma))


def _non_negative_pair(value, name: str) -> np.ndarray:
  pair = np.asarray(value, float)
  if pair.shape != (2,) or not np.all(np.isfinite(pair)) or np.any(pair < 0):
    raise ValueError(f"{name} must be two finite numbers >= 0 ([m], [rad]), got {value!r}")
  return pair


def _check_frames(frames, name: str) -> None:
  _check_positive_int(frames, name, "camera frames")


def _check_positive_int(value, name: str, what: str) -> None:
  if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
    raise ValueError(f"{name} must be an integer >= 1 ({what}), got {value!r}")


def pooled_pose(first, first_frames: int, second, second_frames: int) -> np.ndarray:
  """The average of two camera averages of a resting pose, weighted by their
  frames (the angle on the circle about the first).
  Raises ValueError for poses that are not finite (3,) or frames < 1."""
  _check_frames(first_frames, "first_frames")
  _check_frames(second_frames, "second_frames")
  first, second = np.asarray(first, float), np.asarray(second, float)
  for name, pose in (("first", first), ("second", second)):
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
      raise ValueError(f"{name} must be a finite (3,) pose [m, m, rad], got {pose!r}")
  turn = (second[2] - first[2] + math.pi) % (2 * math.pi) - math.pi
  weight = second_frames / (first_frames + second_frames)
  return first + weight * np.array([*(second[:2] - first[:2]), turn])


def _rot(theta: float) -> np.ndarray:
  c, s = math.cos(theta), math.sin(theta)
  return np.array([[c, -s], [s, c]])


class EpisodeSim:
  """MuJoCo model + data, the tracker, the sensors and the bookkeeping of one episode."""

  def __init__(self, obj, start, config: EpisodeConfig, rng: np.random.Generator, q0=Q_HOME):
    from jaxpoke.control import QPTracker, object_geometry
    from jaxpoke.robot.model import load_panda
    from jaxpoke.sim.sensors import PoseCamera, TactileSensor

    self.obj, self.config = obj, config
    self.model = mujoco.MjModel.from_xml_string(
      episode_mjcf(obj, start, tool_solref=config.tool_solref)
    )
    self.data = mujoco.MjData(self.model)
    m = self.model
    self.object_body = m.body("object").id
    self.object_qpos = int(m.jnt_qposadr[m.joint("object_free").id])
    self.object_qvel = int(m.jnt_dofadr[m.joint("object_free").id])
    self.tool_geom = m.geom("tool_tip_col").id
    self.table_geom = m.geom("table").id
    self.object_geom = m.geom("object").id
    self.robot_bodies = set(range(1, self.object_body))
    self.q_min, self.q_max = m.jnt_range[:7, 0].copy(), m.jnt_range[:7, 1].copy()
    from jaxpoke.robot.model import DQ_MAX, TAU_MAX

    self.dq_max, self.tau_max = DQ_MAX, TAU_MAX
    # Per-tick checks on 7-vectors: np.any and set lookups cost more than the
    # physics step here (profiled with the QP tracker's benchmark).
    self._q_low, self._q_high = self.q_min - 1e-9, self.q_max + 1e-9
    self._robot_geom = np.isin(m.geom_bodyid, list(self.robot_bodies))
    self.data.qpos[:7] = q0
    mujoco.mj_forward(m, self.data)
    self.tracker = QPTracker(load_panda())
    self.tracker.reset(q0)
    self.geometry = object_geometry(obj)
    self.camera = PoseCamera(rng, latency=config.camera_latency, noise=config.camera_noise)
    self.tactile = TactileSensor(m, self.tool_geom, self.object_body)
    self.violations = Violations()
    self.timings: list = []
    self.theta = float(start[2])
    self.obstacle_pose = np.asarray(start, float)
    self.loop_wall = 0.0
    self.reset_contacts()
    self._wrench = np.zeros(6)
    self.frame_hook: Callable | None = None

  def reset_contacts(self) -> None:
    """Forgets the tool's contacts (before a poke): contact_times [s], every
    tick the tool touched the object; table_ticks: (t [s], impulse (3,) [N s])
    of the table on the object in each tick while the tool touched it and
    2.5 ticks after (table_impulse sums a window of them)."""
    self.contact_times: list = []
    self.table_ticks: list = []

  def table_impulse(self, t0: float, t1: float) -> np.ndarray:
    """(3,) [N s] world impulse of the table on the object over the contact
    window [t0, t1] [s] (impact_window's) and 2.5 ticks after it."""
    total = np.zeros(3)
    for t, impulse in self.table_ticks:
      if t0 <= t < t1 + 2.5 * DT:
        total += impulse
    return total

  # -- state -------------------------------------------------------------
  def object_pose(self) -> np.ndarray:
    from jaxpoke.sim.sensors import planar_pose

    pose = planar_pose(self.data, self.object_qpos, self.theta)
    self.theta = float(pose[2])
    return pose

  def object_twist(self) -> np.ndarray:
    v = self.data.qvel[self.object_qvel : self.object_qvel + 6]
    return np.array([v[0], v[1], v[5]])

  def object_resting(self) -> bool:
    v = self.object_twist()
    return math.hypot(v[0], v[1]) < REST_SPEED and abs(v[2]) < REST_SPIN

  def robot_state(self):
    return self.data.qpos[:7].copy(), self.data.qvel[:7].copy()

  # -- one tick ----------------------------------------------------------
  def tick(self, reference, exempt: frozenset = frozenset()):
    d, m = self.data, self.model
    start = time.perf_counter()
    q, dq = d.qpos[:7], d.qvel[:7]
    cmd = self.tracker.command(
      q, dq, reference, Obstacle(self.geometry, self.obstacle_pose, exempt)
    )
    d.ctrl[:7] = cmd.tau
    if self.config.record_timings:
      self.timings.append(cmd.timings)
    v = self.violations
    v.torque += int(cmd.clipped)
    v.relaxed += int(bool(cmd.relaxed))
    mujoco.mj_step(m, d)
    q, dq = d.qpos[:7], d.qvel[:7]
    v.position += bool(np.count_nonzero((q < self._q_low) | (q > self._q_high)))
    v.velocity += bool(np.count_nonzero(np.abs(dq) > self.dq_max))
    table, arm, tool = False, False, False
    geoms = d.contact.geom
    robot_contacts = d.ncon and np.count_nonzero(self._robot_geom[geoms])
    for g1, g2 in geoms.tolist() if robot_contacts else ():
      b1, b2 = m.geom_bodyid[g1], m.geom_bodyid[g2]
      robot1, robot2 = b1 in self.robot_bodies, b2 in self.robot_bodies
      if not (robot1 or robot2):
        continue
      other_geom = g2 if robot1 else g1
      robot_geom = g1 if robot1 else g2
      if other_geom == self.table_geom:
        table = True
      elif m.geom_bodyid[other_geom] == self.object_body:
        if robot_geom == self.tool_geom:
          tool = True
        else:
          arm = True
    v.robot_table += int(table)
    v.arm_object += int(arm)
    if tool:
      self.contact_times.append(d.time)
    if self.contact_times and d.time - self.contact_times[-1] < 2.5 * DT:
      self.table_ticks.append((d.time, self._table_force() * m.opt.timestep))
    self.tactile.step(d, m.opt.timestep)
    true_pose = self.object_pose()
    n_frames = len(self.camera.frames)
    self.camera.step(d.time, true_pose)
    latest = self.camera.latest(d.time)
    if latest is not None:
      self.obstacle_pose = latest.pose
    self.loop_wall += time.perf_counter() - start
    if self.frame_hook is not None and len(self.camera.frames) > n_frames:
      self.frame_hook(self)

  def _table_force(self) -> np.ndarray:
    """(3,) [N] world force of the table on the object now."""
    d, m = self.data, self.model
    total = np.zeros(3)
    for i in range(d.ncon):
      con = d.contact[i]
      if {con.geom1, con.geom2} != {self.table_geom, self.object_geom}:
        continue
      mujoco.mj_contactForce(m, d, i, self._wrench)
      force = con.frame.reshape(3, 3).T @ self._wrench[:3]
      total += force if con.geom2 == self.object_geom else -force
    return total

  def hold(self, q, duration: float):
    from jaxpoke.control import Reference

    ref = Reference(np.asarray(q, float), np.zeros(7), np.zeros(7))
    for _ in range(int(round(duration / self.model.opt.timestep))):
      self.tick(ref)

  def observe(self, q_hold, max_wait: float = MAX_SLIDE_TIME, frames: int | None = None):
    """Holds the robot at q_hold until the object rests, then averages camera frames
    (`frames`, default EpisodeConfig.rest_frames).

    Returns (observed pose (3,), time the object came to rest [s])."""
    from jaxpoke.sim.sensors import average_pose
    from jaxpoke.control import Reference

    ref = Reference(np.asarray(q_hold, float), np.zeros(7), np.zeros(7))
    dt = self.model.opt.timestep
    calm, t0 = 0.0, self.data.time
    while calm < REST_HOLD and self.data.time - t0 < max_wait:
      self.tick(ref)
      calm = calm + dt if self.object_resting() else 0.0
    t_rest = self.data.time
    count = int(frames or self.config.rest_frames)
    while True:
      delivered = self.camera.delivered(self.data.time, since=t_rest)
      if len(delivered) >= count:
        return average_pose(delivered[:count]), t_rest
      self.tick(ref)


def default_poke_height(obj) -> float:
  """Tool-tip height [m]: 2 cm under the object's top, at most 0.1 m.

  Low pokes bring link 6 within millimetres of the table while the tool is
  horizontal (IK solutions at 0.056 m clear it by 11 mm, and the joint-space
  launch segment dips below it); the Panda also reaches more poke directions
  higher up (20/24 test pokes at 0.1 m against 15/24 at 0.056 m).
  """
  height = float(np.asarray(obj.size)[2])
  return float(np.clip(height - 0.02, 0.04, 0.1))


def _poke_geometry(obj, p, j, pose_ref, e_r, impact_model, loss=0.0, gain=1.0,
                   directional_mass=math.inf):
  """Where and how the tool meets poke j of plan p at pose_ref: (world poke
  point (2,) [m], world normal (2,), world tool direction (2,), magnitude
  [N s] of the equivalent point-mass impulse) (see _poke_motion).

  directional_mass: the robot's lambda [kg] in the rigid impact's tool
  direction (inf for the motion, which adds it in eq. (15); the impulse
  space's own lambda where the planner's lookup is wanted)."""
  import jax.numpy as jnp

  from jaxpoke.contour import contour_point
  from jaxpoke.impact import tool_velocity_for_impulse

  point_body = np.asarray(p.points[j], float)
  impulse_body = np.asarray(p.impulses[j], float)
  magnitude = float(np.linalg.norm(impulse_body))
  if magnitude > 0 and (loss > 0 or gain != 1.0):
    impulse_body = impulse_body * (gain * magnitude + loss) / magnitude
    magnitude = gain * magnitude + loss
  _, normal_body = contour_point(obj, float(p.u[j]), 0.01)
  rot = _rot(float(pose_ref[2]))
  world_point = pose_ref[:2] + rot @ point_body
  normal = rot @ np.asarray(normal_body, float)
  direction = rot @ impulse_body / max(magnitude, 1e-12)
  if impact_model == "rigid":
    # Tool direction from the rigid-body impact; eq. (15) (inside
    # plan_poke_motion: V = magnitude (1/m + 1/lambda) / (1 + e_r)) then gives
    # the speed from this equivalent point-mass impulse.
    # The object's inverse mass only (lambda = inf): eq. (15) in
    # plan_poke_motion adds the robot's 1 / lambda to the speed.
    velocity = np.asarray(
      tool_velocity_for_impulse(
        obj, jnp.asarray(point_body), jnp.asarray(normal_body), jnp.asarray(impulse_body), e_r,
        directional_mass,
      ),
      float,
    )
    speed = float(np.linalg.norm(velocity))
    direction = rot @ velocity / max(speed, 1e-12)
    magnitude = speed * (1.0 + e_r) * float(obj.mass)
  return world_point, normal, direction, magnitude


def space_without_poke(obj, space, p, j, pose_ref):
  """The impulse space without poke j of plan p at pose_ref (ImpulseSpace.without),
  looked up where the planner looks it up: its world point, along the tool
  velocity of the space's own impact model (e_r, lambda; jaxpoke.planning.problem)."""
  xy, _, direction, _ = _poke_geometry(
    obj, p, j, np.asarray(pose_ref, float), float(space.restitution), "rigid",
    directional_mass=float(space.directional_mass),
  )
  return space.without(xy, math.atan2(direction[1], direction[0]))


def _poke_motion(
  sim, obj, p, j, pose_ref, height, diagonal, e_r, limits, scales=IMPULSE_RETRIES, loss=0.0,
  gain=1.0,
):
  """IK + Ruckig for poke j of plan p at pose_ref; (motion or None, impulse scale, reasons).

  scales: impulse scales tried in turn while the impulse is what fails.
  loss [N s]: added to the impulse's magnitude (friction during the contact);
  gain: multiplies it first (1 / sqrt(slide gain))."""
  from jaxpoke.control.collision import object_distances
  from jaxpoke.robot import JointState, plan_poke_motion, tool_pose

  world_point, normal, direction, magnitude = _poke_geometry(
    obj, p, j, pose_ref, e_r, sim.config.impact_model, loss, gain
  )
  q_now, _ = sim.robot_state()
  tool_xy = tool_pose(q_now).position[:2]
  # The tool leaves the object decelerating faster than friction stops it,
  # but slowly enough that meeting the object a few ms early or late hardly
  # changes the speed (STRIKE_SPEED_TIME).
  # Without eq. (15)'s 1 / lambda term: at most the planned speed.
  tool_speed = magnitude / ((1.0 + e_r) * float(obj.mass))
  deceleration = min(
    IMPACT_DECELERATION * float(obj.mu_d) * GRAVITY, tool_speed / STRIKE_SPEED_TIME
  )
  transit = float(np.asarray(obj.size)[2]) + TRANSIT_CLEARANCE
  geometry, pose_now = sim.geometry, np.asarray(pose_ref, float)
  obstacle = lambda centres, radii: object_distances(geometry, pose_now, centres, radii)[0]
  reasons = []
  for z in (height, min(height + 0.015, float(np.asarray(obj.size)[2]) - 0.012)):
    target = np.array([*(world_point + TOOL_TIP_RADIUS * normal), z])
    for scale in scales:
      # The retract and avoid waypoints pass above the object (transit
      # height), so a shorter offset still clears it.
      for diag in (diagonal, 0.7 * diagonal, 0.4 * diagonal):
        try:
          motion = plan_poke_motion(
            JointState(q_now, np.zeros(7)),
            tool_xy,
            target,
            np.array([*direction, 0.0]),
            scale * magnitude,
            float(obj.mass),
            e_r,
            diag,
            limits=limits,
            impact_deceleration=deceleration,
            transit_height=transit,
            obstacle=obstacle,
          )
          clearance = approach_clearance(obj, pose_ref, motion)
          if clearance < APPROACH_CLEARANCE:
            raise ValueError(
              f"avoid: the approach passes {clearance * 1e3:.1f} mm from the object "
              f"before the impact (needs {APPROACH_CLEARANCE * 1e3:.0f} mm)"
            )
          return motion, scale, reasons
        except ValueError as error:
          reasons.append(str(error))
          if "retract" not in str(error) and "avoid" not in str(error):
            break  # a smaller transition only helps unreachable waypoints
      if "impulse infeasible" not in reasons[-1] and "trajectory" not in reasons[-1]:
        break  # unreachable: a smaller impulse does not help
  return None, 1.0, reasons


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


def approach_clearance(obj, pose, motion) -> float:
  """Smallest gap [m] between the tool tip and the object (at `pose`) before the impact.

  Over the samples of motion.trajectory up to APPROACH_GUARD before the
  planned impact and farther than APPROACH_GUARD_DISTANCE from the planned tip
  position at impact (motion.waypoints["poke"]), with the tip low enough to
  touch the object's sides: the joint-space segments between waypoints do not
  move the tip along straight lines, and a tilted approach near a corner can
  meet the object early (then the object is pushed, not poked). The run-up
  itself nears the surface as s cos(angle to its normal) at s from the impact.
  Negative: the path goes through it.
  """
  from jaxpoke.robot.kinematics import tool_kinematics

  traj = motion.trajectory
  before = traj.t <= motion.impact_time - APPROACH_GUARD
  # The lift starts where the last poke left the tool, often millimetres from
  # the object, and moves it straight up: not an approach.
  labels = [segment.label for segment in motion.segments]
  if "lift" in labels:
    before &= traj.segment != labels.index("lift")
  if not before.any():
    return math.inf
  tip, axis = tool_kinematics(traj.q[before])[:2]
  far = np.linalg.norm(tip - np.asarray(motion.waypoints["poke"], float), axis=1)
  far = far > APPROACH_GUARD_DISTANCE
  if not far.any():
    return math.inf
  tip, axis = tip[far], axis[far]
  # The tip sphere and points of the rod behind it (both horizontal at impact).
  spheres = [(tip, TOOL_TIP_RADIUS)] + [(tip - d * axis, TOOL_ROD_RADIUS) for d in ROD_SAMPLES]
  top = float(np.asarray(obj.size)[2])
  rot = _rot(float(pose[2]))
  gap = math.inf
  for centre, radius in spheres:
    low = centre[:, 2] < top + radius
    if low.any():
      body = (centre[low, :2] - np.asarray(pose[:2], float)) @ rot  # world -> body (rows)
      gap = min(gap, float(np.min(_contour_distances(obj, body)) - radius))
  return gap


@functools.cache
def _jitted_distance_to_contour():
  import jax

  from jaxpoke.contour import distance_to_contour

  return jax.jit(distance_to_contour)


def _contour_distances(obj, body: np.ndarray) -> np.ndarray:
  """distance_to_contour of body points (n, 2), padded to a power of two.

  Eager jnp operations compile once per input shape and every trajectory has
  its own number of samples: unpadded, an episode spent 24 of its 42 s of
  wall time in 300 XLA compilations."""
  n = len(body)
  size = max(64, 1 << max(n - 1, 0).bit_length())
  padded = np.concatenate([body, np.repeat(body[-1:], size - n, axis=0)])
  return np.asarray(_jitted_distance_to_contour()(obj, padded))[:n]


def slide_gain_observation(
  travel: float, planned_travel: float, tactile: float, planned_impulse: float, camera: float
) -> tuple[float, float]:
  """One poke's slide gain and its weight (EpisodeConfig.slide_gain).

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


def _restitution_eq33(object_speed, tool_speed, object_mass, lam) -> float:
  """Eq. (33): e_r = (m + lambda) / lambda * v_obj / V^- - 1."""
  return (object_mass + lam) / lam * object_speed / tool_speed - 1.0


def _restitution_rigid(obj, point, impulse, normal, lam, tool_normal_speed) -> float:
  """e_r from a measured impulse (2,) [N s] at point (2,) [m] (body frame, outward normal):
  the contact's normal velocity change (object's K J plus the tool's J / lambda)
  over the tool's normal speed [m/s], minus 1 (eq. 33 for a poke through the CoM)."""
  inward = -np.asarray(normal, float) / np.linalg.norm(normal)
  j = np.asarray(impulse, float)
  r = np.asarray(point, float)
  r_perp = np.array([-r[1], r[0]])
  dv = j / float(obj.mass) + r_perp * float(r_perp @ j) / float(obj.inertia) + j / lam
  return float(dv @ inward) / max(float(tool_normal_speed), 1e-9) - 1.0


def _predicted_pose(obj, p, j, pose_ref, scale: float) -> np.ndarray:
  """The planner model's rest pose (3,) after poke j of plan p at pose_ref, its impulse scaled."""
  if scale == 1.0:
    return np.asarray(p.poses[j + 1], float)
  # The plan's rest pose is for the unscaled impulse.
  import jax.numpy as jnp

  from jaxpoke.rollout import poke

  impulse = scale * np.asarray(p.impulses[j], float)
  return np.asarray(
    poke(obj, jnp.asarray(pose_ref), jnp.asarray(p.points[j], float), jnp.asarray(impulse)), float
  )


class _Executed(NamedTuple):
  """What the arm executes for a poke: its motion, the body-frame point (2,) [m],
  impulse (2,) [N s] and contour parameter it was planned with (the plan's, or
  the rehearsals' correction), the impulse scale the rehearsals chose, each
  rehearsal's travel [m] and the kept rehearsal's miss from the target
  (translation [m], rotation [rad]; () without rehearsals)."""

  motion: Any
  point: np.ndarray
  impulse: np.ndarray
  u: float
  gain: float
  rehearsed_travel: tuple
  rehearsal_miss: tuple = ()


def _rehearse_poke(twin, obj, p, j, pose_ref, scale, target, motion, config, plan_motion, notes, n):
  """Rehearses poke j of plan p (EpisodeConfig.rehearsals) and corrects it.

  target: the planner model's rest pose for the poke; plan_motion(candidate
  plan) -> (motion or None, reasons) plans a corrected poke as the episode
  does. Every command executed has been rehearsed: the one whose rehearsed
  rest pose came nearest the target (a correction that is not rehearsed
  again can land further off than the poke it corrects). Returns the
  _Executed poke; notes gets what could not be corrected."""
  from jaxpoke.sim.rehearsal import (
    PokeCommand,
    broyden_update,
    command_step,
    corrected_command,
    pose_difference,
    rehearse,
    rehearsed_scale,
    rest_pose_jacobian,
  )

  cone = float(config.cone_fraction) * math.atan(float(obj.mu_s))
  if config.last_poke_fallback is not None and abs(float(p.alpha[j])) > cone:
    # A last poke planned with more room (EpisodeConfig.last_poke_fallback)
    # is corrected within that room's cone.
    cone = float(config.last_poke_fallback[1]) * math.atan(float(obj.mu_s))
  tol_t, tol_r = config.tolerance
  planned = PokeCommand(float(p.u[j]), float(p.alpha[j]), scale * float(p.magnitude[j]))
  current = planned
  point, impulse = np.asarray(p.points[j], float), scale * np.asarray(p.impulses[j], float)
  u = float(p.u[j])
  travel = []
  best = None  # (miss, command, motion, point, impulse, u, rest pose) of the nearest rehearsal
  jacobian = None
  trust = 1.0  # fraction of the Newton step taken: halved after each step that missed further
  for r in range(config.rehearsals):
    rest, touched = rehearse(twin, motion, pose_ref)
    if not np.all(np.isfinite(rest)):
      notes.append(f"poke {n}: a rehearsal ended with a non-finite pose; kept the nearest")
      break
    travel.append(float(np.linalg.norm(rest[:2] - np.asarray(pose_ref)[:2])))
    if not touched:
      if best is None:
        break  # the plan's own poke: nothing better to execute
      notes.append(f"poke {n}: a rehearsed correction missed the object; kept the nearest")
      break
    miss = pose_error(rest, target)
    score = (miss[0] / tol_t) ** 2 + (miss[1] / tol_r) ** 2
    if config.rehearsal_correction == "pose" and best is not None:
      # The secant from the nearest rehearsal to this one, for the next step.
      jacobian = broyden_update(
        jacobian, command_step(best[1], current), pose_difference(rest, best[6])
      )
    if best is None or score < best[0]:
      best = (score, current, motion, point, impulse, u, rest)
    else:
      trust *= 0.5
    if r == config.rehearsals - 1:
      break  # a further correction would go out unrehearsed
    base, base_rest = best[1], best[6]
    if config.rehearsal_correction == "travel":
      factor = rehearsed_scale(pose_ref, target, base_rest)
      if abs(factor - 1.0) < REHEARSAL_SETTLED:
        break
      proposal = base._replace(magnitude=base.magnitude * factor)
    else:
      nearest = pose_error(base_rest, target)
      if nearest[0] < REHEARSAL_TOLERANCE[0] and nearest[1] < REHEARSAL_TOLERANCE[1]:
        break
      if jacobian is None:
        jacobian = rest_pose_jacobian(obj, pose_ref, base)
      proposal = corrected_command(
        obj, pose_ref, base, target, base_rest, cone, jacobian=jacobian,
        weights=(1 / tol_t, 1 / tol_t, 1 / tol_r),
      )
    # A correction the arm cannot make (joint range, speed) is tried again at
    # half and a quarter of its step before it is given up.
    for fraction in REHEARSAL_STEP_FRACTIONS:
      step = base.toward(proposal, trust * fraction)
      candidate = _with_command(obj, p, j, step)
      better, reasons = plan_motion(candidate)
      if better is not None:
        break
    if better is None:
      notes.append(f"poke {n}: the rehearsed correction is infeasible ({reasons[-1][:120]}); "
                   "kept the nearest rehearsed poke")
      break
    if fraction < 1.0:
      notes.append(f"poke {n}: {fraction:g} of the rehearsed correction was feasible")
    motion, current = better, step
    point, impulse, u = candidate.points[j], candidate.impulses[j], float(candidate.u[j])
  miss = ()
  if best is not None:
    _, current, motion, point, impulse, u, rest = best
    miss = tuple(float(v) for v in pose_error(rest, target))
  return _Executed(motion, point, impulse, u, current.magnitude / planned.magnitude, tuple(travel),
                   miss)


def _with_command(obj, p, j, command):
  """Plan p's arrays with poke j replaced by a rehearsal's PokeCommand (what
  `_poke_motion` reads: points, impulses, u)."""
  from types import SimpleNamespace

  point, impulse = command.point_and_impulse(obj)
  points, impulses, u = (np.array(a, float, copy=True) for a in (p.points, p.impulses, p.u))
  points[j], impulses[j], u[j] = point, impulse, command.u
  return SimpleNamespace(points=points, impulses=impulses, u=u)


def _first_poke(p):
  """Index of the plan's first poke with an impulse, or None."""
  return _first_poke_after(p, -1)


def _first_poke_after(p, j):
  """Index of the plan's first poke with an impulse after poke j, or None."""
  for i in range(j + 1, int(p.k)):
    if np.linalg.norm(p.impulses[i]) >= 1e-6:
      return i
  return None


def planner_options(obj, config: EpisodeConfig) -> dict:
  """The keyword arguments of jaxpoke.planning.plan an episode plans with (but key)."""
  from jaxpoke.planning import default_max_impulse

  height = config.poke_height or default_poke_height(obj)
  _check_positive_int(config.plan_restarts, "plan_restarts", "searches a plan")
  space = None
  if config.impulse_space:
    from jaxpoke.robot.workspace_map import cached_impulse_space

    if not 0 < float(config.impulse_space_margin) <= 1:
      raise ValueError(f"impulse_space_margin must be in (0, 1], got {config.impulse_space_margin}")

    space = cached_impulse_space(
      float(config.restitution),
      float(config.planning_mass),
      int(round(1000 * height)),
      IMPULSE_SPACE_ERODE,
    )
    margin = float(config.impulse_space_margin)
    space = dataclasses.replace(space, values=margin * np.asarray(space.values))
  undershoot = float(config.undershoot)
  if not 0 < undershoot <= 1:
    raise ValueError(
      f"undershoot must be a fraction of the planned travel in (0, 1], got {config.undershoot!r}"
    )
  if isinstance(config.rehearsals, bool) or not isinstance(config.rehearsals, int) or not (
    0 <= config.rehearsals <= MAX_REHEARSALS
  ):
    raise ValueError(
      f"rehearsals must be an integer in [0, {MAX_REHEARSALS}], got {config.rehearsals!r}"
    )
  room = config.last_poke_fallback
  if room is not None:
    try:
      speed, cone_fraction, margin = (float(v) for v in room)
      good = config.tool_speed <= speed < math.inf and (
        config.cone_fraction <= cone_fraction <= 1
      ) and config.impulse_space_margin <= margin <= 1
    except (TypeError, ValueError):
      good = False
    if not good:
      raise ValueError(
        "last_poke_fallback must be None or (tool speed [m/s] >= tool_speed, cone fraction in "
        "[cone_fraction, 1], impulse-space margin in [impulse_space_margin, 1]), got "
        f"{room!r}"
      )
  from jaxpoke.planning.problem import check_last_poke_margin, check_last_poke_travel

  check_last_poke_margin(config.last_poke_margin)
  check_last_poke_travel(config.last_poke_travel)
  for name in ("last_poke_margin", "last_poke_travel"):
    if getattr(config, name) is not None and not config.plan_pokes_left:
      raise ValueError(
        f"{name} needs plan_pokes_left=True: it belongs to the budget's last poke"
      )
  for name in ("rest_frames", "final_rest_frames", "confirm_frames"):
    count = getattr(config, name)
    if count is not None or name == "rest_frames":
      _check_frames(count, name)
  for name in ("restart_missed_only", "exclude_infeasible"):
    if not isinstance(getattr(config, name), (bool, np.bool_)):
      raise ValueError(f"{name} must be True or False, got {getattr(config, name)!r}")
  if config.rehearsal_correction not in ("pose", "travel"):
    raise ValueError(
      f"rehearsal_correction must be 'pose' or 'travel', got {config.rehearsal_correction!r}"
    )
  if config.slide_gain is not None:
    gain = config.slide_gain
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not 0 < gain <= 2:
      raise ValueError(f"slide_gain must be None or a number in (0, 2], got {gain!r}")
    if config.contact_loss:
      raise ValueError(
        "slide_gain and contact_loss both correct the impulse for the contact's "
        "duration; set slide_gain=None to use contact_loss"
      )
  budget = dict(config.plan_budget) if config.plan_budget is not None else None
  weights = config.plan_weights
  if weights is None:
    tol_t, tol_r = (float(v) for v in config.tolerance)
    if not (tol_t > 0 and tol_r > 0):
      raise ValueError(f"tolerance must be two numbers > 0 ([m], [rad]), got {config.tolerance}")
    weights = (1.0, tol_t / tol_r, 1e-3)
  if budget is None and config.plan_method == "hybrid":
    budget = dict(EPISODE_BUDGET)
  return dict(
    max_pokes=config.max_pokes,
    method=config.plan_method,
    model=config.plan_model,
    symmetry=config.symmetry,
    max_impulse=float(
      default_max_impulse(obj, config.tool_speed, config.planning_mass, config.restitution)
    ),
    cone_fraction=config.cone_fraction,
    workspace="default" if config.workspace is None else poking_workspace(*config.workspace),
    impulse_space=space,
    budget=budget,
    restarts=int(config.plan_restarts),
    weights=tuple(float(w) for w in weights),
    execution_spread=(
      tuple(float(v) for v in config.execution_spread)
      if config.closed_loop and config.execution_spread is not None
      else None
    ),
    last_poke_margin=(
      config.last_poke_margin if config.closed_loop and config.last_poke_margin is not None
      else None
    ),
    last_poke_travel=(
      float(config.last_poke_travel)
      if config.closed_loop and config.last_poke_travel is not None
      else None
    ),
  )


def run_episode(
  obj,
  start,
  goal,
  config: EpisodeConfig = EpisodeConfig(),
  *,
  seed: int = 0,
  object_id: str = "object",
  progress: Callable | None = None,
  frame_hook: Callable | None = None,
) -> EpisodeResult:
  """Runs one poking episode in MuJoCo; see the module docstring.

  obj: PlanarObject; start, goal: (3,) [m, m, rad] world poses of the CoM.
  progress(stage: str, fraction: float, message: str): optional callback,
    stage in {"setup", "observe", "plan", "motion", "execute", "done"}, fraction of the
    poke budget done in [0, 1].
  frame_hook(sim: EpisodeSim): called at every camera frame (rendering).
  Raises ValueError for bad input; an infeasible poke is skipped and noted.
  """
  import jax

  from jaxpoke.contour import contour_point
  from jaxpoke.control import Reference, tracking_planning_limits
  from jaxpoke.planning import plan as plan_pokes
  from jaxpoke.planning import trace_count
  from jaxpoke.robot.dynamics import tool_pose, translational_jacobian

  wall0 = time.perf_counter()
  start = np.asarray(start, float)
  goal = np.asarray(goal, float)
  if (
    start.shape != (3,)
    or goal.shape != (3,)
    or not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal)))
  ):
    raise ValueError(f"start and goal must be finite (3,) poses, got {start}, {goal}")
  report = progress if progress is not None else (lambda *a: None)
  rng = np.random.default_rng(seed)
  sim = EpisodeSim(obj, start, config, rng)
  sim.frame_hook = frame_hook
  notes: list[str] = []
  mass = float(obj.mass)
  height = config.poke_height or default_poke_height(obj)
  diagonal = 2 * sim.geometry.bound + 0.04
  limits = tracking_planning_limits()
  key = jax.random.key(config.key_seed)
  tol_t, tol_r = config.tolerance
  report("setup", 0.0, "the robot's impulse space and the planner's options")
  options = planner_options(obj, config)
  max_impulse = options.pop("max_impulse")

  identifier, id_state, estimate = None, None, None
  if config.identify:
    try:
      from jaxpoke.identify import online_identifier

      identifier = online_identifier(obj, fit=("mu_d", "support"))
      id_state = identifier.init()
    except Exception as error:  # the identifier is another team's work in progress
      notes.append(f"online identification unavailable: {error!r}")

  report("observe", 0.0, "observing the object")
  q_now, _ = sim.robot_state()
  observed, _ = sim.observe(q_now)
  initial_observed = observed.copy()
  observed_frames = int(config.rest_frames)  # the camera frames `observed` averages
  e_r_estimates: list[float] = []
  e_r = float(config.restitution)
  contact_centroids: list[float] = []  # [s] half of each tactile contact window
  friction_force = mass * float(obj.mu_d) * GRAVITY  # [N] table friction while sliding

  # (gain, weight) of each poke's slide-gain observation, the prior first.
  slide_gains = []
  if config.slide_gain is not None:
    slide_gains.append((float(config.slide_gain), SLIDE_GAIN_PRIOR_SCATTER**-2))

  def slide_gain() -> float:
    return slide_gain_estimate(slide_gains) if slide_gains else 1.0

  def contact_loss() -> float:
    if not config.contact_loss:
      return 0.0
    return friction_force * float(np.mean([CONTACT_TIME_PRIOR / 2] + contact_centroids))

  if config.workspace is None:
    # The impulse space knows the region; replans lower the impulse bound
    # (a slower poke launches from nearer, where the arm reaches).
    regions = [("default", row[3]) for row in REPLAN_SCHEDULE]
  else:
    regions = [(poking_workspace(*config.workspace), 1.0)]
    regions += [(poking_workspace(*row[:3]), row[3]) for row in REPLAN_SCHEDULE[1:]]

  options.pop("workspace")  # per call: replans may narrow the region

  def plan_call(pose, workspace, bound, plan_key):
    # A closed loop plans with the pokes it has left: a 3-poke plan with one
    # poke left would execute a first poke that leads nowhere near the goal.
    left = config.poke_budget - len(records) if config.closed_loop else config.poke_budget
    if not config.plan_pokes_left:
      left = config.max_pokes
    spread = options["execution_spread"]
    if spread is not None and left <= 1:
      # One poke left: nothing to trade; zeros keep the compiled planner.
      spread = (0.0, 0.0)

    # The last poke itself uses all the room (same compiled planner).
    no_margin = {
      name: free
      for name, free in (("last_poke_margin", (1.0, 1.0)), ("last_poke_travel", 0.0))
      if options[name] is not None
    }
    staging = dict(no_margin) if left <= 1 else {}

    def call(pokes, impulse_bound=bound):
      def search(restarts):
        return jax.tree.map(
          np.asarray,
          plan_pokes(
            obj,
            pose,
            goal,
            key=plan_key,
            max_impulse=impulse_bound,
            workspace=workspace,
            pokes_left=int(np.clip(pokes, 1, config.max_pokes)),
            **{**options, "execution_spread": spread, **staging, "restarts": restarts},
          ),
        )

      restarts = options["restarts"]
      if restarts == 1 or not config.restart_missed_only:
        return search(restarts)
      p = search(1)
      if plan_miss(p) > 0.5 or float(p.violation) > 0:
        # The restarts' program compiles at its first use, often a replan:
        # those traces are not the replanning recompiles noted below.
        before = trace_count()
        p = search(restarts)
        if traces_before is not None:  # counted from the first replan on
          restart_traces[0] += trace_count() - before
      return p

    if config.reserve_correction and config.closed_loop and left >= 2:
      fewer = call(left - 1)
      if bool(fewer.reachable):
        return fewer
    p = call(left)
    if left >= 2 and no_margin and (plan_miss(p) > 0.5 or float(p.violation) > 0):
      # No plan keeps the margin and reaches the goal: the best without it.
      staging.update(no_margin)
      p_free = call(left)
      # Feasible first, then nearer.
      if (float(p_free.violation) > 0, plan_miss(p_free)) < (float(p.violation) > 0, plan_miss(p)):
        p = p_free
    fallback = config.last_poke_fallback
    budget_left = config.poke_budget - len(records)
    if fallback is not None and config.closed_loop and budget_left == 1 and plan_miss(p) > 0.5:
      # More room for the last poke only where the goal needs it: faster
      # plans from the start (every poke up to 1.3 m/s) ended further off on
      # Box 1 and Box 2 (longer pokes miss by more, and nothing is left to
      # correct). The rehearsals check the wider cone in the scene's copy.
      speed, cone_fraction, margin = (float(v) for v in fallback)
      room = {"cone_fraction": cone_fraction}
      space = options.get("impulse_space")
      if space is not None:
        room["impulse_space"] = dataclasses.replace(
          space, values=np.asarray(space.values) * margin / float(config.impulse_space_margin)
        )
      staging.update(room)
      p_room = call(left, bound * speed / float(config.tool_speed))
      # A room plan's poke sits on the widened bounds, often a few um past them
      # (ROOM_VIOLATION_SLACK): the arm's own check (IK, Ruckig) judges it next.
      if plan_miss(p_room) < plan_miss(p) and float(p_room.violation) <= ROOM_VIOLATION_SLACK:
        notes.append(
          f"poke {len(records) + 1}: planned with the last poke's room ({speed:g} m/s, "
          f"{cone_fraction:g} of the cone, {margin:g} of the impulse space; without it the plan "
          f"ended {plan_miss(p):.2g} tolerances off)"
        )
        p = p_room
    return p

  def plan_miss(p) -> float:
    # The plan's predicted miss in tolerances (1: at the tolerance's edge).
    return max(float(p.translation_error) / tol_t, float(p.rotation_error) / tol_r)

  def aim(p, j) -> float:
    # The impulse scale of poke j: undershoot when it completes its plan and
    # the budget still holds a poke to finish the approach.
    if not (config.closed_loop and config.undershoot < 1):
      return 1.0
    completes = _first_poke_after(p, j) is None
    if completes and config.poke_budget - len(records) >= 2:
      return math.sqrt(float(config.undershoot))
    return 1.0

  # Pokes the arm could not make leave the impulse space until a poke is
  # executed (EpisodeConfig.exclude_infeasible): otherwise the replans find
  # the same poke again (new keys, same optimum).
  full_space = options.get("impulse_space")
  excluded_at = 0  # len(records) when the exclusions began

  def exclude(plan, index, pose):
    space = options.get("impulse_space")
    if space is None or not config.exclude_infeasible:
      return
    options["impulse_space"] = space_without_poke(obj, space, plan, index, pose)

  def second_look(first, err, first_frames):
    frames = int(config.confirm_frames)
    again, _ = sim.observe(sim.robot_state()[0], frames=frames)
    total = first_frames + frames
    both = pooled_pose(first, first_frames, again, frames)
    err_both = pose_error(both, goal, config.symmetry)
    inside = err_both[0] <= tol_t and err_both[1] <= tol_r
    notes.append(
      f"poke {len(records) + 1}: a second look ({frames} frames) at a pose "
      f"{err[0] * 1e3:.1f} mm / {err[1]:.3f} rad from the goal: {err_both[0] * 1e3:.1f} mm / "
      f"{err_both[1]:.3f} rad, " + ("inside the tolerance" if inside else "poking again")
    )
    return both, err_both, total

  plans, plan_times, records = [], [], []
  twin = None  # the scene's copy for rehearsals (EpisodeConfig.rehearsals), made once
  first_plan = None
  traces_before = None
  restart_traces = [0]  # traces of the restarts' program (compiled at its first use)
  # A poke the robot cannot make after its replans costs an attempt, not a
  # poke of the budget: the next attempt plans again with new keys.
  attempts = config.poke_budget + (INFEASIBLE_ATTEMPTS if config.closed_loop else 0)
  for i in range(attempts):
    if len(records) >= config.poke_budget:
      break
    if len(records) != excluded_at:
      options["impulse_space"], excluded_at = full_space, len(records)
    fraction = len(records) / config.poke_budget
    n = len(records) + 1  # the poke being planned
    if config.closed_loop:
      err = pose_error(observed, goal, config.symmetry)
      if err[0] <= tol_t and err[1] <= tol_r and config.confirm_frames is not None and (
        near_tolerance_edge(err, config.tolerance, config.camera_noise, observed_frames)
      ):
        observed, err, observed_frames = second_look(observed, err, observed_frames)
      if err[0] <= tol_t and err[1] <= tol_r:
        break
    report("plan", fraction, f"planning poke {n}")
    t_plan = time.perf_counter()
    if config.closed_loop or first_plan is None:
      if traces_before is None and plans:
        traces_before = trace_count()
      p = plan_call(observed, regions[0][0], max_impulse, jax.random.fold_in(key, i))
      plans.append(p)
      plan_times.append(time.perf_counter() - t_plan)
      if first_plan is None:
        first_plan = p
    if config.closed_loop:
      p, j, pose_ref = plans[-1], 0, observed
      for attempt in range(config.replans):
        if _first_poke(p) is not None:
          break
        # No poke found from here: other CEM samples (new keys) often find one.
        p = plan_call(
          observed, regions[0][0], max_impulse, jax.random.fold_in(key, 500 + 1000 * attempt + i)
        )
        plans.append(p)
        plan_times.append(time.perf_counter() - t_plan)
      first = _first_poke(p)  # a plan may lead with zero impulses (poses unchanged)
      j = first or 0
      if first is None:
        # The model puts the object at the goal already: no poke to execute
        # (a zero impulse would still drive the tool at 0.1 m/s into it).
        notes.append(
          f"poke {n}: the plan has no poke (k = 0: at the goal for the "
          "model, or nothing feasible in the region)"
        )
        break
    else:
      p, j = first_plan, i
      if j >= int(p.k):
        break
      pose_ref = np.asarray(p.poses[j], float)
    report("motion", fraction, f"IK and Ruckig for poke {n}")
    t_motion = time.perf_counter()
    # At the planned impulse first: a scaled-down poke leaves the object short
    # of the plan, so replanning (new key, narrower region, lower bound) comes
    # before scaling.
    loss = contact_loss()
    gain_used = slide_gain()
    gain = 1.0 / math.sqrt(gain_used)
    aimed = aim(p, j)
    motion, scale, reasons = _poke_motion(
      sim, obj, p, j, pose_ref, height, diagonal, e_r, limits, scales=(aimed,), loss=loss, gain=gain
    )
    candidates, first_j, first_aimed = [p], j, aimed
    failed = (p, j)
    for attempt in range(config.replans if config.closed_loop else 0):
      if motion is not None:
        break
      exclude(*failed, pose_ref)
      t_plan = time.perf_counter()
      # The first replan keeps the region (a new key), later ones narrow it.
      workspace, factor = regions[min(attempt, len(regions) - 1)]
      p = plan_call(
        observed, workspace, factor * max_impulse, jax.random.fold_in(key, 1000 * (attempt + 1) + i)
      )
      plans.append(p)
      candidates.append(p)
      plan_times.append(time.perf_counter() - t_plan)
      jp = _first_poke(p)
      if jp is None:
        continue
      failed = (p, jp)
      aimed = aim(p, jp)
      motion, scale, more = _poke_motion(
        sim, obj, p, jp, pose_ref, height, diagonal, e_r, limits, scales=(aimed,), loss=loss,
        gain=gain,
      )
      reasons += more
      if motion is not None:
        j = jp
    if motion is None:  # last resort: the first plan's poke, scaled down
      p, j, aimed = candidates[0], first_j, first_aimed
      motion, scale, more = _poke_motion(
        sim,
        obj,
        p,
        j,
        pose_ref,
        height,
        diagonal,
        e_r,
        limits,
        scales=tuple(aimed * r for r in IMPULSE_RETRIES[1:]),
        loss=loss,
        gain=gain,
      )
      reasons += more
    if motion is None:
      exclude(*failed, pose_ref)  # the next attempt plans without it too
    if len(candidates) > 1 and motion is not None and scale == aimed:
      notes.append(f"poke {n}: feasible after {len(candidates) - 1} replan(s)")
    if motion is not None:
      predicted = _predicted_pose(obj, p, j, pose_ref, scale)
      executed = _Executed(motion, np.asarray(p.points[j], float),
                           scale * np.asarray(p.impulses[j], float), float(p.u[j]), 1.0, ())
      if config.rehearsals > 0:
        from jaxpoke.sim.rehearsal import twin_of

        if twin is None:
          twin = twin_of(sim)

        def plan_motion(candidate):
          better, _, more = _poke_motion(
            sim, obj, candidate, j, pose_ref, height, diagonal, e_r, limits, scales=(1.0,),
            loss=loss, gain=gain,
          )
          return better, more

        executed = _rehearse_poke(
          twin, obj, p, j, pose_ref, scale, predicted, motion, config, plan_motion, notes, n
        )
        motion = executed.motion
    motion_time = time.perf_counter() - t_motion
    if motion is None:
      notes.append(f"poke {n} infeasible for the robot: {reasons[-1][:200]}")
      if config.closed_loop:
        continue
      break
    if scale != aimed:
      notes.append(f"poke {n}: impulse scaled by {scale / aimed:.2g} to be feasible")
    if aimed != 1.0:
      notes.append(f"poke {n}: aimed at {config.undershoot:g} of its planned travel")
    point_body = np.asarray(p.points[j], float)
    impulse_body = scale * np.asarray(p.impulses[j], float)
    # What the arm was sent to do: the plan's poke, or the rehearsals' correction of it.
    command_point, command_impulse = executed.point, executed.impulse
    direction = _rot(float(pose_ref[2])) @ command_impulse / max(
      np.linalg.norm(command_impulse), 1e-12
    )
    # The tool moves along launch -> poke (not along the impulse, impact_model "rigid").
    tool_direction = motion.waypoints["poke"][:2] - motion.waypoints["launch"][:2]
    tool_direction = tool_direction / max(np.linalg.norm(tool_direction), 1e-12)
    normal_body = np.asarray(contour_point(obj, executed.u, 0.01)[1], float)
    lam = float(motion.solution.directional_mass)
    e_r_used = e_r  # the estimate this poke's tool speed was planned with

    report("execute", fraction, f"executing poke {n}")
    traj = motion.trajectory
    labels = [s.label for s in motion.segments]
    exempt_mask = np.array([labels[k] in POKE_WINDOW_SEGMENTS for k in traj.segment])
    t_start = sim.data.time
    sim.reset_contacts()
    k_impact = int(round(motion.impact_time / DT))
    impact_error = math.nan
    buffer = {}  # tick -> (q, dq, object velocity) around the impact
    pose_before_obs = observed.copy()
    lag, abort = 0.0, ""
    for k in range(len(traj.t)):
      ref = Reference(traj.q[k], traj.dq[k], traj.ddq[k])
      if exempt_mask[k] and (k == 0 or not exempt_mask[k - 1]):
        # Entering the poke: a tool far behind its reference (collision
        # avoidance held it back) would catch up at any speed and hit the
        # object from above; stop and plan again instead.
        tip = tool_pose(traj.q[k]).position
        lag = float(np.linalg.norm(sim.data.site("tool_tip").xpos - tip))
        if lag > TRACKING_ABORT:
          abort = f"the tool was {lag * 1e3:.0f} mm behind its reference when the poke began"
          break
      elif not exempt_mask[k]:
        joint_lag = float(np.max(np.abs(sim.data.qpos[:7] - traj.q[k])))
        if joint_lag > TRANSIT_ABORT:
          abort = (
            f"a joint was {joint_lag:.2f} rad from its reference in the "
            f"{labels[traj.segment[k]]} segment"
          )
          break
      if abs(k - k_impact) < 60 or sim.contact_times:
        q, dq = sim.robot_state()
        buffer[k] = (
          q,
          dq,
          sim.data.qvel[sim.object_qvel : sim.object_qvel + 2].copy(),
          sim.data.time,
        )
      sim.tick(ref, TOOL_EXEMPT if exempt_mask[k] else frozenset())
      if k + 1 == k_impact:  # state after this tick is at the planned impact time
        impact_error = float(
          np.linalg.norm(sim.data.site("tool_tip").xpos - motion.waypoints["poke"])
        )
    if abort:
      notes.append(f"poke {n} aborted: {abort}; planned again")
      q_stop, _ = sim.robot_state()
      sim.hold(q_stop, ABORT_HOLD)
      observed, _ = sim.observe(sim.robot_state()[0])
      observed_frames = int(config.rest_frames)
      continue
    # Before the budget's last poke, which nothing corrects, a longer look.
    last_next = config.closed_loop and config.poke_budget - n == 1
    frames = config.final_rest_frames if last_next and config.final_rest_frames else None
    observed, t_rest = sim.observe(traj.q[-1], frames=frames)
    observed_frames = int(frames or config.rest_frames)
    true_pose = sim.object_pose()

    # Tactile reconstruction of the impulse over the contact window.
    contact = bool(sim.contact_times)
    recon_world = np.zeros(2)
    momentum_world = np.zeros(2)
    friction_world = np.zeros(2)
    tool_speed_measured = math.nan
    t_impact = t_start + motion.impact_time
    duration, segment = math.nan, ""
    if contact:
      t0, t1, held, later = impact_window(sim.contact_times)
      if held > IMPACT_WINDOW:
        notes.append(
          f"poke {n}: the tool stayed against the object for {held:.2f} s (a push); "
          f"the tactile impulse is its first {IMPACT_WINDOW * 1e3:.0f} ms"
        )
      if later:
        notes.append(
          f"poke {n}: the tool touched the object again {later[0][0] - t0 - held:.2f} s after "
          f"the first touch ended ({len(later)} more touch(es)); the tactile impulse is the "
          "first touch's alone"
        )
      t_impact = t0
      duration = t1 - t0 + DT
      contact_centroids.append(duration / 2)
      k0 = min(max(int(round((t0 - t_start) / DT)) - 1, 0), len(traj.t) - 1)
      segment = labels[traj.segment[k0]]
      recon_world = sim.tactile.impulse(t0 - 2 * DT, t1 + DT)[:2]
      ticks = sorted(buffer)
      before = [k for k in ticks if buffer[k][3] < t0 - 0.5 * DT]
      after = [k for k in ticks if buffer[k][3] > t1 + 0.5 * DT]
      if before:
        qb, dqb, vb, _ = buffer[before[-1]]
        tool_v = translational_jacobian(qb) @ dqb
        tool_speed_measured = float(tool_v[:2] @ tool_direction)
      else:
        vb = np.zeros(2)
      va = buffer[after[0]][2] if after else sim.data.qvel[sim.object_qvel : sim.object_qvel + 2]
      momentum_world = mass * (np.asarray(va) - np.asarray(vb))
      friction_world = sim.table_impulse(t0, t1)[:2]
      object_speed = float(recon_world @ direction) / mass
      if tool_speed_measured and tool_speed_measured > 0.05:
        if config.impact_model == "rigid":
          e_hat = _restitution_rigid(
            obj,
            command_point,
            _rot(float(pose_ref[2])).T @ recon_world,
            normal_body,
            lam,
            tool_speed_measured * tool_direction @ (-_rot(float(pose_ref[2])) @ normal_body),
          )
        else:
          e_hat = _restitution_eq33(object_speed, tool_speed_measured, mass, lam)
        e_r_estimates.append(float(np.clip(e_hat, 0.0, 1.0)))
        if config.restitution_update:
          # Running mean with the prior as one pseudo-observation.
          e_r = float(np.mean([config.restitution] + e_r_estimates))
    else:
      notes.append(f"poke {n}: the tool never touched the object")
    rot_before = _rot(float(pose_before_obs[2]))
    to_body = lambda v: rot_before.T @ v
    force = sim.tactile.trace(t_start, sim.data.time)
    force_body = (
      np.column_stack([force[:, 0], force[:, 1:3] @ rot_before]) if len(force) else np.zeros((0, 3))
    )
    track = sim.camera.track(t_start + motion.impact_time - 0.1, sim.data.time)
    err_true = pose_error(true_pose, goal, config.symmetry)
    contact_delay = t_impact - (t_start + motion.impact_time)
    planned_travel = float(np.linalg.norm(predicted[:2] - np.asarray(pose_ref, float)[:2]))
    tactile = float(np.linalg.norm(recon_world))
    if (
      config.closed_loop and config.slide_gain_update and slide_gains and contact
      and planned_travel > 0 and tactile > 0
    ):
      # This poke's gain: observed over planned travel, for the impulse the
      # tool delivered (travel ~ J^2). The camera's noise weighs short pokes less.
      slide_gains.append(
        slide_gain_observation(
          float(np.linalg.norm(observed[:2] - pose_before_obs[:2])),
          planned_travel,
          tactile,
          float(np.linalg.norm(impulse_body)),
          float(config.camera_noise[0]) * math.sqrt(2.0 / config.rest_frames),
        )
      )
    records.append(
      PokeRecord(
        index=len(records),
        planned_point=point_body,
        planned_impulse=impulse_body,
        reconstructed_impulse=to_body(recon_world),
        momentum_change=to_body(momentum_world),
        table_impulse=to_body(friction_world),
        predicted_pose=predicted,
        observed_pose=observed.copy(),
        true_pose=true_pose,
        pose_before=pose_before_obs,
        error=err_true,
        tool_speed=float(motion.solution.speed),
        measured_tool_speed=tool_speed_measured,
        directional_mass=lam,
        restitution_used=e_r_used,
        restitution_estimate=e_r,
        impact_error=impact_error,
        plan_time=plan_times[-1] if config.closed_loop or i == 0 else 0.0,
        motion_time=motion_time,
        impulse_scale=scale,
        contact=contact,
        t_start=t_start,
        t_impact=t_impact,
        t_rest=t_rest,
        force_trace=force_body,
        pose_track=track,
        contact_duration=duration,
        contact_loss=loss,
        contact_segment=segment,
        slide_gain=gain_used if config.slide_gain is not None else math.nan,
        rehearsal_gain=executed.gain,
        rehearsed_travel=executed.rehearsed_travel,
        rehearsal_miss=executed.rehearsal_miss,
        contact_delay=contact_delay if contact else math.nan,
      )
    )
    if identifier is not None and contact:
      try:
        from jaxpoke.identification.online import Poke

        disp = np.array(
          [*(rot_before.T @ (observed[:2] - pose_before_obs[:2])), observed[2] - pose_before_obs[2]]
        )
        tool_v_body = to_body(tool_speed_measured * tool_direction)
        id_state = identifier.update(
          id_state,
          Poke(
            point=command_point,
            impulse=to_body(recon_world),
            tool_velocity=tool_v_body,
            directional_mass=np.asarray(lam),
            displacement=disp,
          ),
        )
        estimate = {
          k: (v.tolist() if isinstance(v, np.ndarray) else v)
          for k, v in identifier.estimate(id_state).items()
        }
      except Exception as error:
        notes.append(f"online identification failed: {error!r}")
        identifier = None

  final_pose = sim.object_pose()
  final_error = pose_error(final_pose, goal, config.symmetry)
  success = bool(final_error[0] <= tol_t and final_error[1] <= tol_r)
  if traces_before is not None:
    recompiled = trace_count() - traces_before - restart_traces[0]
    if recompiled > 0:
      notes.append(f"replanning recompiled the planner ({recompiled} traces)")
  report(
    "done",
    1.0,
    f"{len(records)} poke(s), final error {final_error[0] * 1e3:.1f} mm, {final_error[1]:.3f} rad",
  )
  log = None
  if records:
    try:
      log = _poke_log(records, object_id, obj, config, e_r, estimate)
    except ValueError as error:  # logs.LogError
      notes.append(f"poke log rejected: {error}")
  timings = np.array(sim.timings, float) if sim.timings else np.zeros((0, 3))
  return EpisodeResult(
    pokes=records,
    plans=plans,
    start=start,
    goal=goal,
    initial_observed=initial_observed,
    final_pose=final_pose,
    final_error=final_error,
    success=success,
    violations=sim.violations,
    qp_timings=timings,
    sim_time=float(sim.data.time),
    wall_time=time.perf_counter() - wall0,
    loop_wall_time=sim.loop_wall,
    plan_times=plan_times,
    log=log,
    identification=estimate,
    notes=notes,
  )


def _poke_log(records, object_id, obj, config, e_r, estimate):
  from jaxpoke.logs import PokeLog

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
    meta=_json_ready(meta),
  )


def _json_ready(value):
  if isinstance(value, dict):
    return {str(k): _json_ready(v) for k, v in value.items()}
  if isinstance(value, (list, tuple)):
    return [_json_ready(v) for v in value]
  if isinstance(value, np.ndarray):
    return _json_ready(value.tolist())
  if isinstance(value, (np.floating, float)):
    return float(value) if math.isfinite(float(value)) else None
  if isinstance(value, (np.integer,)):
    return int(value)
  return value
