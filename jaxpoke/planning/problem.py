"""The poke-planning problem of Sec. IV, eq. (21)-(30): variables, cost, constraints.

Decision variables, per poke j < K (a prefix of k <= K pokes is active, the
others are zero impulses):

- u_j in [0, 1): contour parameter; the poke point is
  `contour_point(obj, u_j, corner_margin)` in the body frame.
- magnitude_j in [0, max_impulse] [N s].
- alpha_j in (-cone, cone) [rad] from the inward normal, cone < atan(mu_s)
  (eq. 26).

Solvers see them in one of two encodings of shape (..., K, 3):

- bounded `x = (u, s, a)`: u in [0, 1), s = magnitude / max_impulse in
  [0, 1], a = alpha / cone in [-1, 1] (CEM samples here, with clipping and
  u taken modulo 1);
- unbounded `z`: u = z0 mod 1, s = sigmoid(z1), a = tanh(z2) (gradient
  solvers optimise here, so every z is feasible).

Cost (eq. 30): w1 |goal_xy - c_final| + w2 |wrap(theta_goal - theta_final)|
+ w3 k, plus `penalty` [1/m] times the constraint violations: every active
poke point (in the world, at the pose before that poke) inside the workspace
W by `workspace_margin`, and optionally every rest pose's CoM inside the
table bounds. The goal may lie outside W.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke.contour import contour_point, impulse_from_angle
from jaxpoke.friction import MODELS, SlideTable, slide, slide_table_for
from jaxpoke.impact import delivered_impulse, impulse_to_twist, tool_velocity_for_impulse
from jaxpoke.impulse_space import ImpulseSpace
from jaxpoke.objects import PlanarObject
from jaxpoke.rollout import body_points_to_world, body_to_world, body_vectors_to_world
from jaxpoke.workspace import AnnulusSector, GridWorkspace

# Impulse space (eq. 28) until the robot module supplies the real one: the
# Panda's Cartesian speed limit is 1.7 m/s; planning for 1.5 m/s leaves the
# tracker room. The paper measured a directional mass lambda of about 3.5 kg
# (Sec. VI-B). Restitution 0 is the conservative end: the delivered impulse
# of eq. (15) grows with e_r, so every planned impulse stays deliverable.
DEFAULT_TOOL_SPEED = 1.5  # [m/s]
DEFAULT_DIRECTIONAL_MASS = 3.5  # [kg]
DEFAULT_RESTITUTION = 0.0
# Plan inside the friction cone by this fraction of atan(mu_s): a poke at
# the cone's edge slips under the smallest error in mu_s or in the angle.
DEFAULT_CONE_FRACTION = 0.95
DEFAULT_CORNER_MARGIN = 0.01  # [m] poke points keep this far from corners
DEFAULT_WORKSPACE_MARGIN = 0.005  # [m] poke points this far inside W
# [1/m] constraint violation weight: 1 cm outside W costs as much as 1 m of
# translation error, so no feasible plan ever loses to an infeasible one.
DEFAULT_PENALTY = 100.0
IMPULSE_VIOLATION_SCALE = 0.1  # [m] per peak tool speed of excess tool speed
# [m] per rad by which the last poke's angle leaves its narrower cone
# (Problem.last_poke_margin): 0.1 rad beyond it counts as 1 cm outside W.
MARGIN_VIOLATION_SCALE = 0.1
# [m, rad] |.| is smoothed as sqrt(x^2 + eps^2) - eps in gradient solvers;
# eps far below the accuracy targets (1 mm, 0.01 rad).
SMOOTHING = 1e-5
# Goal tolerance for `reachable` [m], [rad]: the planner's accuracy targets.
DEFAULT_TOLERANCE = (1e-3, 1e-2)
_BIG = 1e6  # stands for an absent table bound (finite, so gradients stay 0)


class Weights(NamedTuple):
  """Cost weights of eq. (30).

  Defaults: 1 mm of translation error costs as much as 0.01 rad of rotation
  error (the accuracy targets) and as one extra poke (w3 = 1e-3): a plan
  takes another poke only when that removes more than 1 mm-equivalent of
  error, so reachable goals are met with the fewest pokes that meet them.
  """

  translation: float = 1.0  # w1 [1/m]
  rotation: float = 0.1  # w2 [1/rad]
  pokes: float = 1e-3  # w3 [1/poke]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
  """One planning problem; every numeric field is a leaf (vmap over problems).

  Attributes:
    obj: the object.
    start: (3,) [m, m, rad] world start pose.
    goal: (3,) [m, m, rad] world goal pose.
    weights: (3,) (w1 [1/m], w2 [1/rad], w3 [1/poke]).
    max_impulse: () [N s] upper bound of each impulse magnitude.
    cone: () [rad] bound of |alpha|, below atan(mu_s).
    corner_margin: () [m] poke points keep this far from polygon corners.
    symmetry: () order n of the orientation symmetry: the rotation error is
      taken modulo 2 pi / n (1: none, 2: a box's goal modulo pi).
    workspace: the workspace W of the poke points (`AnnulusSector`,
      `GridWorkspace`), or None for no constraint.
    workspace_margin: () [m] poke points are kept this far inside W.
    table_bounds: (4,) [m] (x_min, y_min, x_max, y_max) for every rest pose's
      CoM, or None.
    penalty: () [1/m] weight of constraint violations.
    table: the `SlideTable` when model is "fast", else None.
    impulse_space: the robot's `ImpulseSpace` (each poke's impulse needs a
      tool velocity, jaxpoke.impact.tool_velocity_for_impulse, within the
      largest tool speed at that point along that world direction: eq. 16
      and 28), or None (only max_impulse).
    execution_spread: (2,) (translation, rotation) error of an executed poke
      as a fraction of its travel and turn, or None. A closed loop corrects
      every poke's error but the last one's, so with it set the cost adds
      w1 s_t |travel| + w2 s_r |turn| of the plan's last poke: among plans
      that reach the goal it prefers big early pokes and a short last one.
    last_poke_margin: (2,) (cone share, speed share) in (0, 1], or None. A
      plan that uses every poke of its budget keeps its last poke's |alpha|
      within that share of the cone and its tool speed within that share of
      the impulse space's (a violation like the other constraints'; without
      an impulse space only the cone share acts). A closed loop plans with
      it while pokes are still to come, so that the budget's last poke,
      replanned from where the others really stopped, has room to turn and
      speed up; a plan with a poke to spare keeps no margin.
    last_poke_travel: () [m] >= 0, or None: the least travel of the budget's
      last poke in a plan that uses every poke (a violation of 1 m per metre
      short, like a poke point outside W). The other pokes then stop short
      of the goal by at least this much, so that an overshoot of theirs up
      to it is still ahead of the last poke, which cannot pull the object
      back (0 keeps the compiled planner and adds nothing).
    last_poke_index: () int32, the budget's last poke (pokes_left - 1; `plan`
      sets it), or None without a margin or least travel.
    max_pokes: K, static.
    model: "energy", "coupled" or "fast", static.
  """

  obj: PlanarObject
  start: jax.Array
  goal: jax.Array
  weights: jax.Array
  max_impulse: jax.Array
  cone: jax.Array
  corner_margin: jax.Array
  symmetry: jax.Array
  workspace: Any
  workspace_margin: jax.Array
  table_bounds: Any
  penalty: jax.Array
  table: Any
  impulse_space: Any = None
  execution_spread: Any = None
  last_poke_margin: Any = None
  last_poke_travel: Any = None
  last_poke_index: Any = None
  max_pokes: int = dataclasses.field(default=4, metadata=dict(static=True))
  model: str = dataclasses.field(default="fast", metadata=dict(static=True))

  def replace(self, **changes) -> "Problem":
    return dataclasses.replace(self, **changes)


def default_max_impulse(obj: PlanarObject, tool_speed: float = DEFAULT_TOOL_SPEED,
                        directional_mass: float = DEFAULT_DIRECTIONAL_MASS,
                        restitution: float = DEFAULT_RESTITUTION) -> jax.Array:
  """Largest impulse [N s] a tool at `tool_speed` delivers, eq. (15).

  0.297 N s for Box 1 (0.21 kg) at the defaults: a 1.41 m/s, 0.34 m slide.
  """
  return delivered_impulse(jnp.asarray(tool_speed, obj.mass.dtype), obj.mass,
                           jnp.asarray(directional_mass, obj.mass.dtype),
                           jnp.asarray(restitution, obj.mass.dtype))


def _default_max_impulse_host(obj: PlanarObject) -> float:
  m, lam = float(obj.mass), DEFAULT_DIRECTIONAL_MASS
  return DEFAULT_TOOL_SPEED * (1 + DEFAULT_RESTITUTION) * lam * m / (m + lam)


def _host_pose(name: str, value) -> np.ndarray:
  v = np.asarray(value, dtype=float)
  if v.shape != (3,):
    raise ValueError(f"{name} must be a pose (x, y, theta) of shape (3,), got shape {v.shape}")
  if not np.all(np.isfinite(v)):
    raise ValueError(f"{name} must be finite, got {v.tolist()}")
  return v


def _leaves_as(tree, dtype):
  # numpy leaves: jit takes them without a device round trip per leaf
  # (host-side make_problem is part of every plan's latency).
  return jax.tree.map(lambda x: np.asarray(x, dtype), tree)


@functools.lru_cache(maxsize=4)
def _default_workspace(dtype: np.dtype) -> AnnulusSector:
  # Once: building AnnulusSector() dispatches device ops, half of
  # make_problem's time per plan on a CPU (and a round trip on a GPU).
  return _leaves_as(AnnulusSector(), dtype)


def make_problem(obj: PlanarObject, start, goal, max_pokes: int = 4, model="fast",
                 weights=Weights(), workspace: Any = "default", table_bounds=None,
                 symmetry: int = 1, max_impulse=None,
                 cone_fraction: float = DEFAULT_CONE_FRACTION,
                 corner_margin: float = DEFAULT_CORNER_MARGIN,
                 workspace_margin: float = DEFAULT_WORKSPACE_MARGIN,
                 penalty: float = DEFAULT_PENALTY, validate: bool = True,
                 impulse_space: ImpulseSpace | None = None,
                 execution_spread=None, last_poke_margin=None,
                 last_poke_travel=None) -> Problem:
  """Builds a `Problem`, validating the input on the host.

  Args:
    obj: the object (concrete; "fast" builds or reuses its `SlideTable`).
    start, goal: (3,) [m, m, rad] world poses. With validate=False they may
      carry leading batch dimensions (plan_batch validates them itself).
    max_pokes: K >= 1.
    model: "energy", "coupled", "fast" or a `SlideTable` (= "fast" with it).
    weights: `Weights` or (w1, w2, w3), all >= 0.
    workspace: "default" (`AnnulusSector()`), an `AnnulusSector`, a
      `GridWorkspace`, or None (no workspace constraint).
    table_bounds: None or (x_min, y_min, x_max, y_max) [m] for the rest poses.
    symmetry: orientation symmetry order n >= 1 (2 for a box's goal mod pi).
    max_impulse: [N s]; default `default_max_impulse(obj)`.
    cone_fraction: in (0, 1]: |alpha| < cone_fraction * atan(mu_s).
    corner_margin, workspace_margin: [m] >= 0.
    penalty: [1/m] > 0, weight of constraint violations.
    impulse_space: None or the robot's `ImpulseSpace`
      (jaxpoke.robot.workspace_map.impulse_space): each poke's tool velocity
      within the tool speed the robot reaches at that point along that
      direction; max_impulse (default: what the space's peak speed delivers
      through the CoM, eq. 15) still bounds every magnitude.
    execution_spread: None or (s_t, s_r), each in [0, 1): the relative error
      of an executed poke's travel and turn; the cost prices the last poke's
      (`Problem.execution_spread`). About (0.1, 0.1) for the simulated Panda
      (experiments/results/accuracy_table_box1_closed.json, per poke).
    last_poke_margin: None or (cone share, speed share), each in (0, 1]
      (`Problem.last_poke_margin`; (1, 1) keeps the compiled planner of a
      margin and adds none). It applies to poke max_pokes (`plan`: pokes_left).
    last_poke_travel: None or [m] >= 0 (`Problem.last_poke_travel`), the
      same poke's least travel.

  Raises:
    ValueError: naming the bad argument and what is allowed.
  """
  if not isinstance(obj, PlanarObject):
    raise ValueError(f"obj must be a PlanarObject, got {type(obj).__name__}")
  dtype = obj.mass.dtype
  if validate:
    start = _host_pose("start", start)
    goal = _host_pose("goal", goal)
  if isinstance(max_pokes, bool) or not isinstance(max_pokes, (int, np.integer)) or max_pokes < 1:
    raise ValueError(f"max_pokes must be an integer >= 1, got {max_pokes!r}")
  table = None
  if isinstance(model, SlideTable):
    table, model = model, "fast"
  elif model not in MODELS:
    raise ValueError(f"model must be one of {MODELS} or a SlideTable, got {model!r}")
  elif model == "fast":
    table = slide_table_for(obj)
  w = np.asarray(tuple(weights), dtype=float)
  if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0):
    raise ValueError(f"weights must be three finite numbers >= 0 (translation [1/m], "
                     f"rotation [1/rad], pokes [1/poke]), got {tuple(weights)!r}")
  if w[0] == 0 and w[1] == 0:
    raise ValueError("weights: translation and rotation weights cannot both be 0")
  if isinstance(workspace, str):
    if workspace != "default":
      raise ValueError(f"workspace must be 'default', an AnnulusSector, a GridWorkspace or "
                       f"None, got {workspace!r}")
    workspace = _default_workspace(np.dtype(dtype))
  elif workspace is not None and not isinstance(workspace, (AnnulusSector, GridWorkspace)):
    raise ValueError(f"workspace must be an AnnulusSector, a GridWorkspace or None, got "
                     f"{type(workspace).__name__}")
  if table_bounds is not None:
    tb = np.asarray(table_bounds, dtype=float)
    if tb.shape != (4,) or not np.all(np.isfinite(tb)) or tb[0] >= tb[2] or tb[1] >= tb[3]:
      raise ValueError(f"table_bounds must be (x_min, y_min, x_max, y_max) with min < max, "
                       f"got {table_bounds!r}")
    table_bounds = np.asarray(tb, dtype)
  if isinstance(symmetry, bool) or not isinstance(symmetry, (int, np.integer)) or symmetry < 1:
    raise ValueError(f"symmetry must be an integer >= 1 (1: none, 2: modulo pi), got {symmetry!r}")
  if impulse_space is not None and not isinstance(impulse_space, ImpulseSpace):
    raise ValueError(f"impulse_space must be an ImpulseSpace or None, got "
                     f"{type(impulse_space).__name__}")
  if max_impulse is None and impulse_space is not None:
    if not impulse_space.peak() > 0:
      raise ValueError("impulse_space is zero everywhere: the robot cannot poke anywhere")
    m, lam = float(obj.mass), float(impulse_space.directional_mass)
    max_impulse = impulse_space.peak() * (1 + float(impulse_space.restitution)) * lam * m / (m + lam)
  if max_impulse is None:
    max_impulse = _default_max_impulse_host(obj)
  elif not (math.isfinite(float(max_impulse)) and float(max_impulse) > 0):
    raise ValueError(f"max_impulse must be a finite number > 0 [N s], got {max_impulse!r}")
  if not 0 < cone_fraction <= 1:
    raise ValueError(f"cone_fraction must be in (0, 1], got {cone_fraction!r}")
  for name, value in (("corner_margin", corner_margin), ("workspace_margin", workspace_margin)):
    if not (math.isfinite(value) and value >= 0):
      raise ValueError(f"{name} must be a finite number >= 0 [m], got {value!r}")
  if not (math.isfinite(penalty) and penalty > 0):
    raise ValueError(f"penalty must be a finite number > 0 [1/m], got {penalty!r}")
  if execution_spread is not None:
    spread = np.asarray(execution_spread, dtype=float)
    if spread.shape != (2,) or not np.all(np.isfinite(spread)) or np.any(spread < 0) or np.any(
        spread >= 1):
      raise ValueError(f"execution_spread must be None or two numbers in [0, 1) (translation, "
                       f"rotation), got {execution_spread!r}")
  check_last_poke_margin(last_poke_margin)
  check_last_poke_travel(last_poke_travel)
  dtype = np.dtype(dtype)
  f = lambda x: np.asarray(x, dtype)  # noqa: E731
  return Problem(
      obj=obj, start=f(start), goal=f(goal), weights=f(w), max_impulse=f(max_impulse),
      cone=f(cone_fraction * np.arctan(float(obj.mu_s))), corner_margin=f(corner_margin),
      symmetry=f(symmetry), workspace=None if workspace is None else _leaves_as(workspace, dtype),
      workspace_margin=f(workspace_margin), table_bounds=table_bounds, penalty=f(penalty),
      table=table, max_pokes=int(max_pokes), model=model,
      impulse_space=None if impulse_space is None else _leaves_as(impulse_space, dtype),
      execution_spread=None if execution_spread is None else f(execution_spread),
      last_poke_margin=None if last_poke_margin is None else f(last_poke_margin),
      last_poke_travel=None if last_poke_travel is None else f(last_poke_travel),
      last_poke_index=(None if last_poke_margin is None and last_poke_travel is None
                       else np.int32(max_pokes - 1)))


def check_last_poke_margin(margin) -> None:
  """Raises ValueError unless margin is None or (cone share, speed share) in (0, 1]."""
  if margin is None:
    return
  try:
    values = np.asarray(margin, dtype=float)
  except (TypeError, ValueError):
    values = np.full(1, np.nan)  # not numbers: refused below
  if values.shape != (2,) or not np.all(np.isfinite(values)) or np.any(values <= 0) or np.any(
      values > 1):
    raise ValueError(f"last_poke_margin must be None or two numbers in (0, 1] (cone share, "
                     f"speed share), got {margin!r}")


def check_last_poke_travel(travel) -> None:
  """Raises ValueError unless travel is None or one finite number of metres >= 0."""
  if travel is None:
    return
  if isinstance(travel, bool) or not isinstance(travel, (int, float, np.floating, np.integer)) or (
      not math.isfinite(float(travel)) or float(travel) < 0):
    raise ValueError(f"last_poke_travel must be None or one finite number of metres >= 0, "
                     f"got {travel!r}")


# --------------------------------------------------------------------------
# Encodings of the decision variables.


class Pokes(NamedTuple):
  """Physical decision variables, each (..., K)."""

  u: jax.Array  # contour parameter in [0, 1)
  magnitude: jax.Array  # [N s]
  alpha: jax.Array  # [rad] from the inward normal


def from_bounded(problem: Problem, x: jax.Array) -> Pokes:
  """x: (..., K, 3) = (u, s, a) -> Pokes; clips s to [0, 1] and a to [-1, 1]."""
  return Pokes(jnp.mod(x[..., 0], 1.0),
               problem.max_impulse * jnp.clip(x[..., 1], 0.0, 1.0),
               problem.cone * jnp.clip(x[..., 2], -1.0, 1.0))


def unbounded_to_bounded(z: jax.Array) -> jax.Array:
  """z (..., K, 3) -> x: u = z0 mod 1, s = sigmoid(z1), a = tanh(z2)."""
  return jnp.stack([jnp.mod(z[..., 0], 1.0), jax.nn.sigmoid(z[..., 1]), jnp.tanh(z[..., 2])], -1)


def bounded_to_unbounded(x: jax.Array, saturation: float = 6.0) -> jax.Array:
  """The inverse of `unbounded_to_bounded`, with z1 and z2 clipped to +-saturation."""
  t = math.tanh(saturation)
  s = jnp.clip(x[..., 1], 1 - t, t)  # sigmoid(6) ~ 1 - 2.5e-3
  a = jnp.clip(x[..., 2], -t, t)
  z1 = jnp.clip(jnp.log(s) - jnp.log1p(-s), -saturation, saturation)
  return jnp.stack([jnp.mod(x[..., 0], 1.0), z1, jnp.arctanh(a)], -1)


def sample_bounded(key: jax.Array, shape: tuple, dtype=jnp.float32) -> jax.Array:
  """Uniform samples (*shape, 3) of the bounded box [0,1) x [0,1] x [-1,1]."""
  lo = jnp.array([0.0, 0.0, -1.0], dtype)
  hi = jnp.array([1.0, 1.0, 1.0], dtype)
  return jax.random.uniform(key, tuple(shape) + (3,), dtype, lo, hi)


def poke_masks(max_pokes: int, dtype=jnp.float32) -> jax.Array:
  """(K, K): row i is the mask of a plan of k = i + 1 pokes."""
  i = jnp.arange(max_pokes)
  return (i[None, :] <= i[:, None]).astype(dtype)


# --------------------------------------------------------------------------
# Rollout, cost terms and residuals.


class Rollout(NamedTuple):
  """A candidate's physics, leading dims as the candidate's."""

  points: jax.Array  # (..., K, 2) [m] body frame, zero where inactive
  impulses: jax.Array  # (..., K, 2) [N s] body frame, zero where inactive
  poses: jax.Array  # (..., K + 1, 3) world poses before each poke and at rest
  world_points: jax.Array  # (..., K, 2) [m] poke points in the world
  normals: jax.Array  # (..., K, 2) outward unit contour normals, body frame


class Terms(NamedTuple):
  """Cost terms, each (...,)."""

  translation: jax.Array  # [m] |goal_xy - c_final|
  rotation: jax.Array  # [rad] |wrap(theta_goal - theta_final)| under the symmetry
  pokes: jax.Array  # k
  violation: jax.Array  # [m] summed constraint violations
  # The last active poke's |travel| [m] and |turn| [rad]; 0 unless the
  # problem has an execution_spread.
  last_travel: jax.Array = 0.0
  last_turn: jax.Array = 0.0


def chain_poses(start: jax.Array, deltas: jax.Array) -> jax.Array:
  """World poses (..., K + 1, 3) from a start (..., 3) and K body-frame rest
  displacements (..., K, 3), one per poke: `rollout` with the slides given."""
  poses = [jnp.broadcast_to(start, jnp.broadcast_shapes(start.shape[:-1], deltas.shape[:-2])
                            + (3,))]
  for j in range(deltas.shape[-2]):
    poses.append(body_to_world(poses[-1], deltas[..., j, :]))
  return jnp.stack(poses, -2)


def simulate(problem: Problem, pokes: Pokes, mask: jax.Array) -> Rollout:
  """Runs the model on candidates; `mask` (..., K) switches pokes off."""
  obj = problem.obj
  points, normals = contour_point(obj, pokes.u, problem.corner_margin)
  impulses = impulse_from_angle(normals, pokes.magnitude * mask, pokes.alpha)
  model = problem.table if problem.model == "fast" else problem.model
  # Every poke starts from rest, so its slide does not depend on the pose:
  # the K slides run as one batch (not `rollout`'s scan of K model calls,
  # each a round of kernel launches on a GPU) and only the SE(2) chain is
  # sequential.
  poses = chain_poses(problem.start, slide(obj, impulse_to_twist(obj, points, impulses), model))
  world = body_points_to_world(poses[..., :-1, :], points)
  return Rollout(points * mask[..., None], impulses, poses, world, normals)


def rotation_error(problem: Problem, theta: jax.Array) -> jax.Array:
  """Signed goal-minus-final angle wrapped to (-pi/n, pi/n] under the symmetry."""
  period = 2 * jnp.pi / problem.symmetry
  d = problem.goal[2] - theta
  return jnp.mod(d + period / 2, period) - period / 2


def violations(problem: Problem, sim: Rollout, mask: jax.Array) -> jax.Array:
  """(..., K) [m] constraint violation of each poke (0 when satisfied)."""
  v = jnp.zeros(sim.points.shape[:-1], sim.poses.dtype)
  if problem.workspace is not None:
    sd = problem.workspace.signed_distance(sim.world_points)
    v = v + mask * jax.nn.relu(sd + problem.workspace_margin)
  if problem.table_bounds is not None:
    rest = sim.poses[..., 1:, :2]
    lo, hi = problem.table_bounds[:2], problem.table_bounds[2:]
    v = v + mask * jnp.sum(jax.nn.relu(lo - rest) + jax.nn.relu(rest - hi), -1)
  if problem.impulse_space is not None:
    v = v + mask * tool_speed_excess(problem, sim, mask)
  if problem.last_poke_margin is not None:
    # Relative slack: a share of 1 must add nothing at the cone's edge (atan2 round-off).
    bound = problem.last_poke_margin[0] * problem.cone * (1 + 1e-5)
    v = v + MARGIN_VIOLATION_SCALE * margin_poke(problem, mask) * jax.nn.relu(
        jnp.abs(impulse_angle(sim)) - bound)
  if problem.last_poke_travel is not None:
    travel = _norm(sim.poses[..., 1:, :2] - sim.poses[..., :-1, :2], 0.0)
    v = v + margin_poke(problem, mask) * jax.nn.relu(problem.last_poke_travel - travel)
  return v


def margin_poke(problem: Problem, mask: jax.Array) -> jax.Array:
  """(..., K) one at the budget's last poke (`Problem.last_poke_index`) where active.

  Only a plan that uses its whole budget has it active: a plan with a poke
  to spare leaves that poke to correct the others and keeps no margin."""
  index = jnp.arange(mask.shape[-1]) == problem.last_poke_index
  return mask * index.astype(mask.dtype)


def last_poke(mask: jax.Array) -> jax.Array:
  """(..., K) one at the last active poke of prefix masks (`poke_masks`), else zero."""
  following = jnp.concatenate([mask[..., 1:], jnp.zeros_like(mask[..., :1])], -1)
  return mask - following


def impulse_angle(sim: Rollout) -> jax.Array:
  """(..., K) [rad] each impulse's angle from the inward normal (0 where it is zero)."""
  inward = -sim.normals
  along = jnp.sum(inward * sim.impulses, -1)
  across = inward[..., 0] * sim.impulses[..., 1] - inward[..., 1] * sim.impulses[..., 0]
  # atan2 has no gradient at a zero impulse (an inactive poke): a dummy there.
  moving = along * along + across * across > 0  # not (along, across) != 0: underflow
  return jnp.where(moving, jnp.arctan2(jnp.where(moving, across, 0.0),
                                       jnp.where(moving, along, 1.0)), 0.0)


def tool_velocity(problem: Problem, sim: Rollout) -> jax.Array:
  """(..., K, 2) [m/s] world tool velocity each poke needs (rigid impact, the space's e_r, lambda)."""
  space = problem.impulse_space
  body = tool_velocity_for_impulse(problem.obj, sim.points, sim.normals, sim.impulses,
                                   space.restitution, space.directional_mass)
  return body_vectors_to_world(sim.poses[..., :-1, :], body)


def tool_speed_excess(problem: Problem, sim: Rollout, mask: jax.Array | None = None) -> jax.Array:
  """(..., K) [m] how far each poke's tool speed exceeds the space's, as a violation.

  A tool speed 10% of the space's peak beyond it counts as a poke point 1 cm
  outside W (IMPULSE_VIOLATION_SCALE). With a `last_poke_margin` (and the
  masks), the budget's last poke's limit is its speed share of the space's."""
  space = problem.impulse_space
  velocity = tool_velocity(problem, sim)
  speed = _norm(velocity, 0.0)
  moving = speed > 0
  # atan2 has no gradient at a zero velocity (an inactive poke): a dummy there.
  angle = jnp.arctan2(jnp.where(moving, velocity[..., 1], 0.0),
                      jnp.where(moving, velocity[..., 0], 1.0))
  limit = space.max_speed(sim.world_points, angle)
  if problem.last_poke_margin is not None and mask is not None:
    limit = limit * (1 - (1 - problem.last_poke_margin[1]) * margin_poke(problem, mask))
  peak = jnp.max(space.values)
  return IMPULSE_VIOLATION_SCALE * jax.nn.relu(speed - limit) / peak


def last_poke_step(poses: jax.Array, mask: jax.Array) -> jax.Array:
  """World step (..., 3) of the last active poke: poses (..., K + 1, 3), masks (..., K).

  Masks are prefixes (`poke_masks`), so the last active poke is where the
  mask drops from 1 to 0; no active poke gives zeros."""
  steps = poses[..., 1:, :] - poses[..., :-1, :]
  return jnp.sum(steps * last_poke(mask)[..., None], -2)


def _norm(v: jax.Array, smoothing: float) -> jax.Array:
  """|v| over the last axis; sqrt(|v|^2 + eps^2) - eps with smoothing > 0, else with
  a finite gradient (0) at v = 0."""
  squared = jnp.sum(v * v, -1)
  if smoothing > 0:
    return jnp.sqrt(squared + smoothing * smoothing) - smoothing
  positive = squared > 0
  return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def cost_terms(problem: Problem, sim: Rollout, mask: jax.Array, smoothing: float = 0.0) -> Terms:
  """Cost terms; `smoothing` > 0 replaces |.| by sqrt(x^2 + eps^2) - eps."""
  final = sim.poses[..., -1, :]
  dxy = problem.goal[:2] - final[..., :2]
  dtheta = rotation_error(problem, final[..., 2])
  if smoothing > 0:
    eps2 = smoothing * smoothing
    translation = jnp.sqrt(jnp.sum(dxy * dxy, -1) + eps2) - smoothing
    rotation = jnp.sqrt(dtheta * dtheta + eps2) - smoothing
  else:
    translation = jnp.linalg.norm(dxy, axis=-1)
    rotation = jnp.abs(dtheta)
  k = jnp.sum(mask, -1) * jnp.ones_like(translation)
  terms = Terms(translation, rotation, k, jnp.sum(violations(problem, sim, mask), -1))
  if problem.execution_spread is None:  # static: no extra work for open-loop plans
    return terms
  step = last_poke_step(sim.poses, mask)
  return terms._replace(last_travel=_norm(step[..., :2], smoothing),
                        last_turn=_norm(step[..., 2:], smoothing))


def weighted_cost(problem: Problem, terms: Terms) -> jax.Array:
  w = problem.weights
  cost = (w[0] * terms.translation + w[1] * terms.rotation + w[2] * terms.pokes
          + problem.penalty * terms.violation)
  if problem.execution_spread is None:
    return cost
  s = problem.execution_spread
  return cost + w[0] * s[0] * terms.last_travel + w[1] * s[1] * terms.last_turn


def goal_rows(problem: Problem) -> int:
  """How many leading rows of `residuals` price the goal: 3, or 6 with an execution_spread."""
  return 3 if problem.execution_spread is None else 6


def goal_residuals(problem: Problem, poses: jax.Array, mask: jax.Array) -> jax.Array:
  """(w1 dx, w1 dy, w2 dtheta) of the final pose, and with an execution_spread
  (w1 s_t, w1 s_t, w2 s_r) times the last poke's world step: (goal_rows,)."""
  final = poses[-1]
  w = problem.weights
  goal = jnp.concatenate([w[0] * (problem.goal[:2] - final[:2]),
                          w[1] * rotation_error(problem, final[2])[None]])
  if problem.execution_spread is None:
    return goal
  s = problem.execution_spread
  scale = jnp.stack([w[0] * s[0], w[0] * s[0], w[1] * s[1]])
  return jnp.concatenate([goal, scale * last_poke_step(poses, mask)])


def evaluate(problem: Problem, x: jax.Array, mask: jax.Array, smoothing: float = 0.0):
  """Bounded candidates x (..., K, 3), masks (..., K) -> (cost (...,), Terms)."""
  sim = simulate(problem, from_bounded(problem, x), mask)
  terms = cost_terms(problem, sim, mask, smoothing)
  return weighted_cost(problem, terms), terms


def residuals(problem: Problem, z: jax.Array, mask: jax.Array) -> jax.Array:
  """Least-squares residuals (goal_rows + K,) of one unbounded candidate z (K, 3).

  (`goal_residuals`, penalty * violation_j): the sum of squares is a smooth
  stand-in for the weighted cost (whose k term is constant here).
  """
  sim = simulate(problem, from_bounded(problem, unbounded_to_bounded(z)), mask)
  return jnp.concatenate([goal_residuals(problem, sim.poses, mask),
                          problem.penalty * violations(problem, sim, mask)])


# --------------------------------------------------------------------------
# What every solver returns, and the choice of k.


class SolverResult(NamedTuple):
  """The best plan a solver found: one candidate per k, and the chosen one.

  Attributes:
    x: (K, 3) bounded variables of the chosen plan (pokes >= k unused).
    k: () int32 number of active pokes of the chosen plan, 1..K.
    cost: () weighted cost of the chosen plan.
    x_per_k: (K, K, 3) the best candidate for each k = 1..K.
    cost_per_k: (K,) their weighted costs.
  """

  x: jax.Array
  k: jax.Array
  cost: jax.Array
  x_per_k: jax.Array
  cost_per_k: jax.Array


def best_per_k(problem: Problem, x: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Candidates x (K, M, K, 3), row i with k = i + 1 -> (K, K, 3), (K,) exact best."""
  masks = poke_masks(problem.max_pokes, x.dtype)[:, None, :]
  cost, _ = evaluate(problem, x, masks)
  cost = jnp.where(jnp.isfinite(cost), cost, jnp.inf)
  index = jnp.argmin(cost, axis=1)
  rows = jnp.arange(problem.max_pokes)
  return x[rows, index], cost[rows, index]


def choose_k(x_per_k: jax.Array, cost_per_k: jax.Array) -> SolverResult:
  """Keeps the k of least weighted cost (ties: fewer pokes)."""
  i = jnp.argmin(cost_per_k)
  return SolverResult(x_per_k[i], (i + 1).astype(jnp.int32), cost_per_k[i], x_per_k, cost_per_k)


def random_problems(seed: int, n: int, obj: PlanarObject | None = None,
                    max_distance: float = 0.6, max_turn: float = 1.5,
                    workspace: Any = None, margin: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
  """Random test problems (host, numpy): starts, goals (n, 3) [m, m, rad].

  Starts have the whole footprint of `obj` (default: the CoM alone) at least
  `margin` [m] inside `workspace` (default `AnnulusSector()`), any heading,
  so that every side of the object can be poked. Goals are within
  `max_distance` [m] (uniform in the disk) and `max_turn` [rad] (uniform) of
  the start, with the CoM inside the workspace: every goal is reachable
  in principle, given enough pokes.
  """
  workspace = AnnulusSector() if workspace is None else workspace
  contour = np.zeros((1, 2)) if obj is None else np.asarray(obj.contour)
  rng = np.random.default_rng(seed)
  starts, goals = [], []
  while len(starts) < n:
    m = 4 * n
    s = np.stack([rng.uniform(0.0, 0.8, m), rng.uniform(-0.8, 0.8, m),
                  rng.uniform(-np.pi, np.pi, m)], -1)
    r = max_distance * np.sqrt(rng.uniform(0, 1, m))
    phi = rng.uniform(-np.pi, np.pi, m)
    g = s + np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(-max_turn, max_turn, m)], -1)
    c, si = np.cos(s[:, 2:3]), np.sin(s[:, 2:3])
    footprint = s[:, None, :2] + np.stack([c * contour[:, 0] - si * contour[:, 1],
                                           si * contour[:, 0] + c * contour[:, 1]], -1)
    inside = np.asarray(workspace.signed_distance(jnp.asarray(footprint))).max(1) < -margin
    ok = inside & np.asarray(workspace.contains(jnp.asarray(g[:, :2])))
    starts += list(s[ok])
    goals += list(g[ok])
  return np.asarray(starts[:n]), np.asarray(goals[:n])
