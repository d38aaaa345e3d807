"""The episode's planning calls: options, restarts, the last poke's margin and room, exclusions.

`planner_options` turns an EpisodeConfig into jaxpoke.planning.plan's keyword
arguments. `Replanner.plan` is one planning call of the closed loop: the pokes
left in the budget, restarts where one search misses, the last poke's margin
kept while pokes remain and dropped where no plan keeps it, and the last poke
replanned with more room where its plan misses. `Replanner.exclude` takes a
poke the arm could not make out of the impulse space until a poke is executed.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from jaxpoke.friction import slide_table_for
from jaxpoke.planning import default_max_impulse, trace_count
from jaxpoke.planning import plan as plan_pokes
from jaxpoke.robot.workspace_map import cached_impulse_space
from jaxpoke.sim.config import EpisodeConfig, check_config
from jaxpoke.sim.poke_motion import default_poke_height, space_without_poke
from jaxpoke.workspace import AnnulusSector

# The planner's impulse space is not eroded: the episode replans when a poke
# is infeasible (docs/episode.md).
IMPULSE_SPACE_ERODE = None
# [m] constraint violation a room plan may keep (0.1 mm outside W, or 0.1% of
# the space's peak tool speed beyond it): its poke sits on the widened bounds.
ROOM_VIOLATION_SLACK = 1e-4
# sd (log units) of a poke's travel along its path about the plan's, where
# the controller knows the world: the arm's execution and the camera
# (experiments/results/accuracy_table_closed_mismatch.json, perfect row,
# pokes of 20 mm or more: 0.038-0.050 by poke). PlannerConfig.uncertainty_aim
# adds it to the belief's.
EXECUTION_SIZE_SD = 0.045
# The hybrid planner's budget in episodes (PlannerConfig.budget).
EPISODE_BUDGET = (
  ("num_samples", 512),
  ("num_elites", 24),
  ("iterations", 12),
  ("num_polished", 8),
  ("polish_steps", 20),
)
# Where the Panda pokes a Table I object well with the tool at 0.04-0.1 m: the
# ring sector (r_min [m], r_max [m], half_angle [rad]) around the base facing
# +x that PlannerConfig.workspace may name. At r = 0.65 m it spans |y| < 0.28 m.
POKING_REGION = (0.33, 0.65, 0.45)
# When the first poke of a plan is infeasible for the robot, the episode
# replans with these (r_min, r_max, half_angle, max-impulse factor) in turn,
# each with a new PRNG key (same planner shapes: no recompilation), before it
# falls back to scaling the impulse down or skipping it.
REPLAN_SCHEDULE = (
  (0.33, 0.65, 0.45, 1.0),
  (0.35, 0.62, 0.38, 1.0),
  (0.36, 0.60, 0.32, 0.75),
  (0.38, 0.58, 0.28, 0.6),
)


def poking_workspace(r_min: float, r_max: float, half_angle: float) -> AnnulusSector:
  """The planner's workspace (jaxpoke.workspace.AnnulusSector) around a Panda base at 0."""
  return AnnulusSector(r_min=float(r_min), r_max=float(r_max), half_angle=float(half_angle))


def planner_options(obj, config: EpisodeConfig) -> dict:
  """The keyword arguments of jaxpoke.planning.plan an episode plans with (but key).

  Raises ValueError naming a field of `config` that is out of its range."""
  check_config(config)
  planner = config.planner
  height = config.poke_height or default_poke_height(obj)
  space = None
  if planner.impulse_space:
    space = cached_impulse_space(
      float(config.estimates.restitution),
      float(planner.planning_mass),
      int(round(1000 * height)),
      IMPULSE_SPACE_ERODE,
    )
    margin = float(planner.impulse_space_margin)
    space = dataclasses.replace(space, values=margin * np.asarray(space.values))
  budget = dict(planner.budget) if planner.budget is not None else None
  weights = planner.weights
  if weights is None:
    # Rotation weighed as the tolerance weighs it.
    tol_t, tol_r = (float(v) for v in config.tolerance)
    weights = (1.0, tol_t / tol_r, 1e-3)
  if budget is None and planner.method == "hybrid":
    budget = dict(EPISODE_BUDGET)
  last = config.last_poke
  return dict(
    max_pokes=config.max_pokes,
    method=planner.method,
    model=planner.model,
    symmetry=config.symmetry,
    max_impulse=float(
      default_max_impulse(
        obj, planner.tool_speed, planner.planning_mass, config.estimates.restitution
      )
    ),
    cone_fraction=planner.cone_fraction,
    workspace="default" if planner.workspace is None else poking_workspace(*planner.workspace),
    impulse_space=space,
    budget=budget,
    restarts=int(planner.restarts),
    weights=tuple(float(w) for w in weights),
    execution_spread=(
      tuple(float(v) for v in planner.execution_spread)
      if config.closed_loop and planner.execution_spread is not None
      else None
    ),
    last_poke_margin=(
      last.margin if config.closed_loop and last.margin is not None else None
    ),
    last_poke_travel=(
      float(last.travel) if config.closed_loop and last.travel is not None else None
    ),
  )


def first_poke(p):
  """Index of the plan's first poke with an impulse, or None."""
  return first_poke_after(p, -1)


def first_poke_after(p, j):
  """Index of the plan's first poke with an impulse after poke j, or None."""
  for i in range(j + 1, int(p.k)):
    if np.linalg.norm(p.impulses[i]) >= 1e-6:
      return i
  return None


class Replanner:
  """The planning calls of one episode, from the poses the camera observes.

  obj: the object the planner models; goal (3,); options: planner_options'
  (max_impulse and workspace are taken per call); notes: the episode's,
  appended to where a plan used the last poke's room.
  regions: (workspace, max-impulse factor) of each replan in turn.
  """

  def __init__(self, obj, goal, config: EpisodeConfig, options: dict, notes: list):
    self.obj, self.goal, self.config, self.notes = obj, goal, config, notes
    self.options = dict(options)
    self.table_obj = None  # whose slide table options["model"] is (`use_table`)
    self.max_impulse = self.options.pop("max_impulse")
    self.options.pop("workspace")  # per call: replans may narrow the region
    self.full_space = self.options.get("impulse_space")
    if config.closed_loop and config.planner.approach is not None:
      # An approach replan prices the belief's spread on its last poke and
      # sets its least travel: zeros otherwise keep one compiled planner.
      if self.options.get("execution_spread") is None:
        self.options["execution_spread"] = (0.0, 0.0)
      if self.options.get("last_poke_travel") is None:
        self.options["last_poke_travel"] = 0.0
    self.excluded_at = 0  # pokes executed when the exclusions began
    # sd (log units) of a slide's size that the belief leaves, NaN where it
    # has none (perfect knowledge, a fixed belief): the episode sets it.
    self.size_sd = math.nan
    self.traces_before = None  # planner traces before the first replan
    self.restart_traces = 0  # traces of the restarts' program (compiled at its first use)
    workspace = config.planner.workspace
    if workspace is None:
      # The impulse space knows the region; replans lower the impulse bound
      # (a slower poke launches from nearer, where the arm reaches).
      self.regions = [("default", row[3]) for row in REPLAN_SCHEDULE]
    else:
      self.regions = [(poking_workspace(*workspace), 1.0)]
      self.regions += [(poking_workspace(*row[:3]), row[3]) for row in REPLAN_SCHEDULE[1:]]

  @property
  def planning_obj(self):
    """The object the planner is handed: `obj`, with the support of the
    object whose slide table it plans with (`use_table`). The table stands
    for the support, so the planner reads none of it; a belief's support of
    another kind would only compile the planner again."""
    table = self.table_obj
    if table is None:
      return self.obj
    return self.obj.replace(support=table.support, support_points=table.support_points,
                            support_weights=table.support_weights)

  def use_table(self, obj) -> None:
    """Plans with `obj`'s slide table from now on, whatever the belief's support."""
    self.options["model"] = slide_table_for(obj)
    self.table_obj = obj

  def miss(self, p) -> float:
    """The plan's predicted miss in tolerances (1: at the tolerance's edge)."""
    tol_t, tol_r = self.config.tolerance
    return max(float(p.translation_error) / tol_t, float(p.rotation_error) / tol_r)

  @property
  def spread_sd(self) -> float:
    """sd (log units) of a poke's travel about the plan's: the belief's
    (size_sd) and the execution's (EXECUTION_SIZE_SD); NaN without a belief's."""
    return math.hypot(float(self.size_sd), EXECUTION_SIZE_SD)

  def aim(self, p, j, pokes_done: int) -> float:
    """The impulse scale of poke j when it completes its plan and the budget
    still holds a poke to finish the approach: the square root (a slide's
    size goes as J^2) of the travel share PlannerConfig.undershoot, or of
    exp(-uncertainty_aim * spread_sd) where that is shorter. 1 otherwise.
    Short of the goal, a poke in the same direction can finish; beyond it,
    the arm would have to poke from the other side."""
    config, planner = self.config, self.config.planner
    share = float(planner.undershoot)
    if planner.uncertainty_aim is not None and math.isfinite(self.size_sd):
      share = min(share, math.exp(-float(planner.uncertainty_aim) * self.spread_sd))
    if not (config.closed_loop and share < 1):
      return 1.0
    completes = first_poke_after(p, j) is None
    if completes and config.poke_budget - pokes_done >= 2:
      return math.sqrt(share)
    return 1.0

  def spread_in_tolerances(self, p) -> float:
    """How far (in tolerances) the belief's uncertainty spreads the rest pose
    of plan p's last poke: spread_sd times its travel, and times its turn."""
    k = int(p.k)
    step = np.asarray(p.poses[k], float) - np.asarray(p.poses[k - 1], float)
    tol_t, tol_r = self.config.tolerance
    return self.spread_sd * max(float(np.linalg.norm(step[:2])) / tol_t,
                    abs(math.remainder(float(step[2]), 2 * math.pi)) / tol_r)

  def needs_approach(self, p, left: int) -> bool:
    """Whether plan p completes with a poke the belief cannot place within
    the tolerance while a poke is left after it (PlannerConfig.approach)."""
    config = self.config
    return (config.planner.approach is not None and config.closed_loop
            and math.isfinite(self.size_sd) and int(p.k) < left and int(p.k) >= 1
            and self.miss(p) <= 0.5 and self.spread_in_tolerances(p) > 1.0)

  def restore_space(self, pokes_done: int) -> None:
    """Brings excluded pokes back once a poke has been executed."""
    if pokes_done != self.excluded_at:
      self.options["impulse_space"], self.excluded_at = self.full_space, pokes_done

  def exclude(self, plan, index, pose) -> None:
    """Takes poke `index` of `plan` at `pose` out of the impulse space
    (PlannerConfig.exclude_infeasible): otherwise the replans find the same
    poke again (new keys, same optimum)."""
    space = self.options.get("impulse_space")
    if space is None or not self.config.planner.exclude_infeasible:
      return
    self.options["impulse_space"] = space_without_poke(self.obj, space, plan, index, pose)

  def count_recompiles_from_now(self) -> None:
    """Planner traces from here on are recompiles (the first replan's)."""
    if self.traces_before is None:
      self.traces_before = trace_count()

  def recompiles(self) -> int:
    """Planner traces since count_recompiles_from_now, the restarts' first compile aside."""
    if self.traces_before is None:
      return 0
    return trace_count() - self.traces_before - self.restart_traces

  def plan(self, pose, workspace, bound: float, plan_key, pokes_done: int):
    """One planning call from `pose` (3,) in `workspace` with the impulse bound [N s]."""
    config, options = self.config, self.options
    # A closed loop plans with the pokes it has left: a 3-poke plan with one
    # poke left would execute a first poke that leads nowhere near the goal.
    left = config.poke_budget - pokes_done if config.closed_loop else config.poke_budget
    if not config.planner.pokes_left:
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

    def call(pokes, impulse_bound=bound, exactly=False, overrides=None):
      pokes = int(np.clip(pokes, 1, config.max_pokes))

      def search(restarts):
        return jax.tree.map(
          np.asarray,
          plan_pokes(
            self.planning_obj,
            pose,
            self.goal,
            key=plan_key,
            max_impulse=impulse_bound,
            workspace=workspace,
            pokes_left=pokes,
            min_pokes=pokes if exactly else None,
            **{**options, "execution_spread": spread, **staging, **(overrides or {}),
               "restarts": restarts},
          ),
        )

      restarts = options["restarts"]
      if restarts == 1 or not config.planner.restart_missed_only:
        return search(restarts)
      p = search(1)
      if self.miss(p) > 0.5 or float(p.violation) > 0:
        # The restarts' program compiles at its first use, often a replan:
        # those traces are not replanning recompiles.
        before = trace_count()
        p = search(restarts)
        if self.traces_before is not None:
          self.restart_traces += trace_count() - before
      return p

    if config.planner.reserve_correction and config.closed_loop and left >= 2:
      fewer = call(left - 1)
      if bool(fewer.reachable):
        return fewer
    p = call(left)
    if left >= 2 and no_margin and (self.miss(p) > 0.5 or float(p.violation) > 0):
      # No plan keeps the margin and reaches the goal: the best without it.
      staging.update(no_margin)
      p_free = call(left)
      # Feasible first, then nearer.
      if (float(p_free.violation) > 0, self.miss(p_free)) < (float(p.violation) > 0, self.miss(p)):
        p = p_free
    if self.needs_approach(p, left):
      # One more poke, the approach's last, corrects what the belief cannot place:
      # at least `approach` long, and no longer than it needs (its miss grows with it).
      sd = self.spread_sd
      p_approach = call(int(p.k) + 1, exactly=True, overrides=dict(
        last_poke_travel=float(config.planner.approach), execution_spread=(sd, sd)))
      if self.miss(p_approach) <= 0.5 and float(p_approach.violation) <= 0:
        self.notes.append(
          f"poke {pokes_done + 1}: planned with an approach ({int(p_approach.k)} pokes, the last "
          f"at least {1e3 * float(config.planner.approach):.0f} mm): the belief places the "
          f"{int(p.k)}-poke plan's last poke to {self.spread_in_tolerances(p):.2g} tolerances"
        )
        p = p_approach
    fallback = config.last_poke.fallback
    budget_left = config.poke_budget - pokes_done
    if fallback is not None and config.closed_loop and budget_left == 1 and self.miss(p) > 0.5:
      # More room for the last poke only where the goal needs it: longer pokes
      # miss by more, and nothing is left to correct them. The rehearsals
      # check the wider cone in the scene's copy.
      speed, cone_fraction, margin = (float(v) for v in fallback)
      room = {"cone_fraction": cone_fraction}
      space = options.get("impulse_space")
      if space is not None:
        lam = config.last_poke.directional_mass
        room["impulse_space"] = dataclasses.replace(
          space,
          values=np.asarray(space.values) * margin / float(config.planner.impulse_space_margin),
          directional_mass=space.directional_mass if lam is None else float(lam),
        )
      staging.update(room)
      p_room = call(left, bound * speed / float(config.planner.tool_speed))
      # A room plan's poke sits on the widened bounds, often a few um past them
      # (ROOM_VIOLATION_SLACK): the arm's own check (IK, Ruckig) judges it next.
      if self.miss(p_room) < self.miss(p) and float(p_room.violation) <= ROOM_VIOLATION_SLACK:
        self.notes.append(
          f"poke {pokes_done + 1}: planned with the last poke's room ({speed:g} m/s, "
          f"{cone_fraction:g} of the cone, {margin:g} of the impulse space; without it the plan "
          f"ended {self.miss(p):.2g} tolerances off)"
        )
        p = p_room
    return p
