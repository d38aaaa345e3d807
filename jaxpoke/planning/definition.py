"""What a poke-planning problem is: `Problem`, its defaults, and `make_problem`.

`make_problem` checks every input on the host and builds the `Problem` pytree
that the cost of `jaxpoke.planning.problem` and the solvers read;
`random_problems` draws test starts and goals.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke.friction import MODELS, SlideTable, slide_table_for
from jaxpoke.impact import delivered_impulse
from jaxpoke.impulse_space import ImpulseSpace
from jaxpoke.objects import PlanarObject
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


def _host_pose(name: str, value):
  """A (3,) pose, checked where it is concrete; a traced one (inside the
  caller's jit or vmap) is checked for its shape only and stays traced."""
  if isinstance(value, jax.core.Tracer):
    if value.shape != (3,):
      raise ValueError(f"{name} must be a pose (x, y, theta) of shape (3,), got shape "
                       f"{value.shape}")
    return value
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
    start, goal: (3,) [m, m, rad] world poses, concrete or traced by the
      caller's jit or vmap (then their finiteness is not checked). With
      validate=False they may carry leading batch dimensions (plan_batch
      validates them itself).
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
    max_impulse = (impulse_space.peak() * (1 + float(impulse_space.restitution)) * lam * m
                   / (m + lam))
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
  # Poses traced by the caller's jit or vmap stay traced.
  pose = lambda x: x.astype(dtype) if isinstance(x, jax.core.Tracer) else f(x)  # noqa: E731
  return Problem(
      obj=obj, start=pose(start), goal=pose(goal), weights=f(w), max_impulse=f(max_impulse),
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
