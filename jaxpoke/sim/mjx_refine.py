"""CEM refinement of a poke plan whose cost is an MJX rollout (issue 7, use (c)).

The analytic planner (`jaxpoke.planning.plan`) optimises a model of the
slide; this module re-optimises its plan against MJX physics:

- `make_poke_rollout(mj_model)`: pokes executed in MJX as
  `free_object.simulate_pokes` executes them in C MuJoCo: a constant
  horizontal force impulse / duration at the body point, its direction fixed
  in the world when the poke starts, the torque about the CoM recomputed
  every step from the current yaw; then the object slides until every
  candidate rests (checked every `check_every` steps) before the next poke.
- `mjx_refiner(mj_model, ...)`: CEM around a `Plan` in the planner's bounded
  variables (u, s, a) of `jaxpoke.planning.problem` (contour parameter,
  magnitude / max_impulse, angle / cone), with the planner's own cost
  (`cost_terms`, `weighted_cost`: goal error, workspace penalty) evaluated
  on the MJX poses. The number of pokes k stays the plan's. The best
  candidate so far (the plan itself at first) is candidate 0 of every
  iteration, so the result is never worse in MJX.
- `mjx_gauss_newton(mj_model, ...)`: the same refinement by damped
  Gauss-Newton steps on MJX's own Jacobian (forward mode through the
  rollout) with a batched line search: use (d) of the issue.
- `simulate_pokes_c(xml, ...)`: the same pokes in C MuJoCo on a given XML,
  the reference the tests compare the rollout with.

The scene is `mjx_scene.free_object_mjcf(obj, timestep)` (object body 1,
qpos[0:7]). What limits the refinement, measured on Box 1:

- MJX against C MuJoCo at the same timestep: 0.05 mm / 5e-4 rad for two
  pokes (tests/test_mjx_refine.py). Compare with C's default solver
  (free_object.object_mjcf(obj, dt)): C at the MJX XML's 8 line-search
  steps is not converged and jumps by mm under 1e-6 input changes; MJX's
  line search is converged there (its poses equal those at 20 / 20).
- The rest pose is a smooth trend plus jumps of ~0.1-0.3 mm and ~1-4 mrad
  per ~1e-3 rad of impulse angle (the corner contacts hop after the poke),
  in C MuJoCo at 2 ms and at 0.1 ms alike; MJX in float32 adds up to ~2 mm /
  0.015 rad under 1e-5 relative input noise for some pokes. CEM is robust
  to such noise, but the best sample profits from it (winner's curse).
- The timestep: a free slide in C MuJoCo (converged) at 2 ms ends a median
  1.6-1.8 mm / 0.007-0.010 rad from the same slide at 1e-4 s (p95 5 mm /
  0.06 rad), 0.7-1.0 mm / 0.003 rad at 1 ms. Against ground truth at 1e-4
  s, a plan refined at 2 ms inherits that bias.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxpoke.contour import contour_point, impulse_from_angle
from jaxpoke.planning.plan import Plan
from jaxpoke.planning.problem import (
  Problem,
  cost_terms,
  from_bounded,
  rotation_error,
  simulate,
  weighted_cost,
)
from jaxpoke.rollout import body_points_to_world
from jaxpoke.sim import free_object
from jaxpoke.sim.mjx_gradient import traced_safely
from jaxpoke.sim.mjx_rollout import _wrap, quat_yaw

OBJECT_BODY = 1  # the free object's body in free_object.object_mjcf
MAX_SLIDE_TIME = 2.0  # [s] longest slide after a poke (Box 1 at max_impulse: ~0.5 s)
CHECK_EVERY = 10  # steps between rest checks (20 ms at 2 ms)
# Initial CEM spread in physical units: along the contour [m], of the
# magnitude (fraction of the plan's own), of the angle [rad]. The fast
# model's error after one poke is ~1-3 mm and ~0.01 rad over 0.1-0.3 m
# slides: a ~1% change of magnitude, ~0.01 rad of direction.
DEFAULT_STD = (0.004, 0.02, 0.02)
MIN_STD_FRACTION = 0.05  # the spread never shrinks below this part of DEFAULT_STD


class PokeRollout(NamedTuple):
  """MJX poke sequences of N candidates.

  poses: (N, K + 1, 3) [m, m, rad] world poses: the settled start, then the
    pose after each poke (constant after poke k), theta unwrapped.
  rested: (N,) bool, every poke's slide ended at rest (not at the time cap).
  steps: () int, physics steps simulated per candidate.
  """

  poses: jax.Array
  rested: jax.Array
  steps: jax.Array


def make_poke_rollout(
  mj_model: mujoco.MjModel,
  impulse_duration: float = free_object.IMPULSE_DURATION,
  max_slide_time: float = MAX_SLIDE_TIME,
  check_every: int = CHECK_EVERY,
  settle_time: float = free_object.SETTLE_TIME,
) -> Callable:
  """Poke sequences in MJX on a free-object scene (not jitted; see `mjx_refiner`).

  Returns:
    rollout(model: mjx.Model, pose0 (3,), points (N, K, 2) [m] body frame,
    impulses (N, K, 2) [N s] body frame, k () int) -> PokeRollout. Pokes
    j >= k are skipped; a zero impulse is a poke that leaves the object at
    rest. k is a traced value: unbatched, skipped pokes cost nothing.
  """
  dt = float(mj_model.opt.timestep)
  force_steps = max(1, int(round(impulse_duration / dt)))
  settle_steps = max(1, int(round(settle_time / dt)))
  max_chunks = max(1, math.ceil(max_slide_time / (check_every * dt)))
  data0 = mjx.make_data(mj_model)
  body = OBJECT_BODY

  def step(model, d, theta):
    d = mjx.step(model, d)
    return d, theta + _wrap(quat_yaw(d.qpos[3:7]) - theta)

  def pose(d, theta):
    return jnp.stack([d.qpos[..., 0], d.qpos[..., 1], theta], -1)

  def settle(model, pose0):
    half = pose0[2] / 2
    qpos = data0.qpos.at[:3].set(jnp.stack([pose0[0], pose0[1], model.body_pos[body, 2]]))
    qpos = qpos.at[3:7].set(jnp.stack([jnp.cos(half), 0.0 * half, 0.0 * half, jnp.sin(half)]))
    d = data0.replace(qpos=qpos)

    def body_fn(carry, _):
      return step(model, *carry), None

    (d, theta), _ = jax.lax.scan(body_fn, (d, pose0[2]), None, length=settle_steps)
    return d.replace(qvel=jnp.zeros_like(d.qvel)), theta

  def push(model, d, theta, point, impulse):
    # One candidate: the force is fixed in the world at the poke's start.
    c, s = jnp.cos(theta), jnp.sin(theta)
    force = jnp.stack([c * impulse[0] - s * impulse[1], s * impulse[0] + c * impulse[1]]) / (
      force_steps * dt
    )

    def body_fn(carry, _):
      d, th = carry
      c, s = jnp.cos(th), jnp.sin(th)
      rx, ry = c * point[0] - s * point[1], s * point[0] + c * point[1]
      wrench = jnp.stack([force[0], force[1], 0.0, 0.0, 0.0, rx * force[1] - ry * force[0]])
      d = d.replace(xfrc_applied=d.xfrc_applied.at[body].set(wrench))
      return step(model, d, th), None

    (d, theta), _ = jax.lax.scan(body_fn, (d, theta), None, length=force_steps)
    return d.replace(xfrc_applied=jnp.zeros_like(d.xfrc_applied)), theta

  def moving(d):
    v = d.qvel
    return (v[..., 0] ** 2 + v[..., 1] ** 2 >= free_object.REST_SPEED**2) | (
      jnp.abs(v[..., 5]) >= free_object.REST_SPIN
    )

  def slide(model, d, theta):
    # All candidates together until the last one rests: a while loop, so
    # short pokes do not pay for the longest possible slide.
    def chunk(d, theta):
      def body_fn(carry, _):
        return step(model, *carry), None

      return jax.lax.scan(body_fn, (d, theta), None, length=check_every)[0]

    chunks = jax.vmap(chunk)

    def cond(state):
      i, d, _ = state
      return (i < max_chunks) & jnp.any(moving(d))

    def body_fn(state):
      i, d, theta = state
      d, theta = chunks(d, theta)
      return i + 1, d, theta

    i, d, theta = jax.lax.while_loop(cond, body_fn, (jnp.array(0), d, theta))
    return d, theta, i * check_every, ~moving(d)

  def rollout(model, pose0, points, impulses, k) -> PokeRollout:
    pose0 = jnp.asarray(pose0, data0.qpos.dtype)
    n, K = points.shape[:2]
    d0, theta0 = settle(model, pose0)
    start = pose(d0, theta0)
    d = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), d0)
    theta = jnp.broadcast_to(theta0, (n,))
    pushes = jax.vmap(push, in_axes=(None, 0, 0, 0, 0))

    def poke_j(carry, inputs):
      j, point, impulse = inputs

      def active(carry):
        d, theta, rested, steps = carry
        d, theta = pushes(model, d, theta, point, impulse)
        d, theta, slide_steps, calm = slide(model, d, theta)
        return d, theta, rested & calm, steps + force_steps + slide_steps

      carry = jax.lax.cond(j < k, active, lambda c: c, carry)
      return carry, pose(carry[0], carry[1])

    carry0 = (d, theta, jnp.ones(n, bool), jnp.array(settle_steps))
    (_, _, rested, steps), poses = jax.lax.scan(
      poke_j, carry0, (jnp.arange(K), jnp.moveaxis(points, 1, 0), jnp.moveaxis(impulses, 1, 0))
    )
    poses = jnp.concatenate([jnp.broadcast_to(start, (n, 1, 3)), jnp.moveaxis(poses, 0, 1)], 1)
    return PokeRollout(poses, rested, steps)

  return rollout


# --------------------------------------------------------------------------
# The refinement.


class Refinement(NamedTuple):
  """What `refine` returns.

  plan: the refined `Plan`; poses, errors, cost and reachable are MJX's.
  initial: the input plan's MJX rollout as a `Plan` (same fields).
  best_cost: (iterations,) best weighted cost after each iteration.
  rested: () bool, the refined plan's slides all ended at rest.
  physics_steps: () int, physics steps simulated per candidate in all.
  """

  plan: Plan
  initial: Plan
  best_cost: jax.Array
  rested: jax.Array
  physics_steps: jax.Array


class MjxRefiner(NamedTuple):
  """`mjx_refiner`'s (or `mjx_gauss_newton`'s) pure, jitted functions.

  evaluate(model, problem, x (N, K, 3), k) -> (cost (N,), PokeRollout):
    bounded candidates (u, s, a) rolled out in MJX, with the planner's cost.
  refine(model, problem, plan, key) -> Refinement.
  """

  evaluate: Callable
  refine: Callable


def _usable_perimeter(obj, corner_margin) -> jax.Array:
  """[m] length of the contour that u in [0, 1) runs over (as contour_point)."""
  if obj.shape == "cylinder":
    return 2 * jnp.pi * obj.radius
  edge = jnp.roll(obj.contour, -1, axis=0) - obj.contour
  return jnp.sum(jnp.maximum(jnp.linalg.norm(edge, axis=-1) - 2 * corner_margin, 0.0))


def _mjx_cost(problem: Problem, pokes, mask, poses):
  """The planner's (weighted cost, Terms) of candidates whose poses MJX gave.

  The analytic `simulate` supplies every other field of its Rollout; the
  fields that depend on the poses are moved onto MJX's.
  """
  sim = simulate(problem, pokes, mask)
  fields = dict(poses=poses, world_points=body_points_to_world(poses[..., :-1, :], sim.points))
  if "world_directions" in sim._fields:
    # A world direction is the pose's heading plus a body-frame angle.
    fields["world_directions"] = sim.world_directions - sim.poses[..., :-1, 2] + poses[..., :-1, 2]
  terms = cost_terms(problem, sim._replace(**fields), mask)
  return weighted_cost(problem, terms), terms


def plan_to_bounded(problem: Problem, plan: Plan) -> jax.Array:
  """(K, 3) bounded variables (u, s, a) of `plan` (zero beyond k)."""
  return jnp.stack([plan.u, plan.magnitude / problem.max_impulse, plan.alpha / problem.cone], -1)


def _mask(problem: Problem, k, dtype) -> jax.Array:
  return (jnp.arange(problem.max_pokes) < k).astype(dtype)


def _candidates(problem: Problem, x, k):
  """Bounded x (..., K, 3) -> body-frame points, impulses (..., K, 2) and the mask (K,)."""
  mask = _mask(problem, k, x.dtype)
  pokes = from_bounded(problem, x)
  points, normals = contour_point(problem.obj, pokes.u, problem.corner_margin)
  impulses = impulse_from_angle(normals, pokes.magnitude * mask, pokes.alpha)
  return points, impulses, mask


def _spread(problem: Problem, x0, k, std) -> jax.Array:
  """(K, 3) `std` (point [m], magnitude fraction, angle [rad]) in (u, s, a) units."""
  perimeter = _usable_perimeter(problem.obj, problem.corner_margin)
  spread = jnp.stack(
    [
      jnp.full_like(x0[:, 0], std[0] / perimeter),
      std[1] * jnp.maximum(x0[:, 1], 1e-3),  # relative to the poke's own magnitude
      jnp.full_like(x0[:, 0], std[2] / problem.cone),
    ],
    -1,
  )
  return spread * _mask(problem, k, x0.dtype)[:, None]


def _as_plan(problem: Problem, tolerance, x, k, poses, cost, terms) -> Plan:
  """A `Plan` of bounded x (K, 3) whose poses (K + 1, 3) and cost MJX gave."""
  points, impulses, mask = _candidates(problem, x, k)
  pokes = from_bounded(problem, x)
  reachable = (
    (terms.translation <= tolerance[0]) & (terms.rotation <= tolerance[1]) & (terms.violation <= 0)
  )
  return Plan(
    k=k,
    points=points * mask[:, None],
    impulses=impulses,
    u=pokes.u * mask,
    alpha=pokes.alpha * mask,
    magnitude=pokes.magnitude * mask,
    poses=poses,
    world_points=body_points_to_world(poses[:-1], points) * mask[:, None],
    cost=cost,
    translation_error=terms.translation,
    rotation_error=terms.rotation,
    violation=terms.violation,
    reachable=reachable,
    tolerance=tolerance,
  )


def _refinement(problem, plan, x0, first, best, history, rested, steps) -> Refinement:
  """`Refinement` from (x, poses, cost) of the input plan (`first`) and of the best."""
  k, mask = plan.k, _mask(problem, plan.k, x0.dtype)

  def one(x, poses, cost):
    _, terms = _mjx_cost(problem, from_bounded(problem, x[None]), mask, poses[None])
    # Terms left at their scalar defaults (no execution spread) have no batch axis.
    terms = jax.tree_util.tree_map(lambda a: a[0] if jnp.ndim(a) else a, terms)
    return _as_plan(problem, plan.tolerance, x, k, poses, cost, terms)

  return Refinement(one(*best), one(*first), history, rested, steps)


def _evaluator(rollout):
  def evaluate(model, problem: Problem, x, k):
    points, impulses, mask = _candidates(problem, x, k)
    out = rollout(model, problem.start, points, impulses, k)
    cost, _ = _mjx_cost(problem, from_bounded(problem, x), mask, out.poses)
    return jnp.where(jnp.isfinite(cost), cost, jnp.inf), out

  return evaluate


def mjx_refiner(
  mj_model: mujoco.MjModel,
  num_samples: int = 32,
  num_elites: int = 6,
  iterations: int = 3,
  std=DEFAULT_STD,
  min_std_fraction: float = MIN_STD_FRACTION,
  **rollout_options,
) -> MjxRefiner:
  """A CEM refiner of plans on the free-object scene `mj_model`.

  Args:
    mj_model: `mujoco.MjModel(mjx_scene.free_object_mjcf(obj, timestep))`.
    num_samples: N candidates per iteration, the current best included.
    num_elites: candidates the next mean and spread are taken from.
    iterations: CEM iterations (each is k sequential MJX poke rollouts).
    std: (point [m] along the contour, magnitude [fraction of the plan's],
      angle [rad]) initial spread.
    min_std_fraction: floor of the spread, as a fraction of `std`.
    **rollout_options: impulse_duration, max_slide_time, check_every,
      settle_time of `make_poke_rollout`.

  Returns:
    `MjxRefiner`; compiled once per problem structure (K, model, shapes).
  """
  if not 0 < num_elites <= num_samples - 1:
    raise ValueError(f"need 0 < num_elites < num_samples, got {num_elites}, {num_samples}")
  evaluate = _evaluator(make_poke_rollout(mj_model, **rollout_options))
  std = tuple(float(v) for v in std)

  def refine(model, problem: Problem, plan: Plan, key) -> Refinement:
    k = plan.k
    x0 = plan_to_bounded(problem, plan).astype(jnp.float32)
    mask = _mask(problem, k, x0.dtype)[:, None]
    std0 = _spread(problem, x0, k, std)
    lo, hi = jnp.array([-jnp.inf, 0.0, -1.0]), jnp.array([jnp.inf, 1.0, 1.0])

    def iteration(state, key):
      mean, spread, best_x, best_cost, best_poses, best_rested, steps = state
      noise = jax.random.normal(key, (num_samples - 1, *x0.shape), x0.dtype)
      # u stays unwrapped here (from_bounded takes it mod 1), so elite means
      # never average across the wrap.
      x = jnp.clip(mean + spread * noise * mask, lo, hi)
      x = jnp.concatenate([best_x[None], x])
      cost, out = evaluate(model, problem, x, k)
      order = jnp.argsort(cost)
      elites = x[order[:num_elites]]
      spread = jnp.maximum(jnp.std(elites, 0), min_std_fraction * std0)
      i = order[0]
      better = cost[i] < best_cost
      state = (
        jnp.mean(elites, 0),
        spread * mask,
        jnp.where(better, x[i], best_x),
        jnp.where(better, cost[i], best_cost),
        jnp.where(better, out.poses[i], best_poses),
        jnp.where(better, out.rested[i], best_rested),
        steps + out.steps,
      )
      return state, (jnp.minimum(cost[i], best_cost), cost[0], out.poses[0])

    K = problem.max_pokes
    state0 = (
      x0,
      std0,
      x0,
      jnp.array(jnp.inf),
      jnp.zeros((K + 1, 3)),
      jnp.array(False),
      jnp.array(0, jnp.int32),
    )
    state, (history, first_cost, first_poses) = jax.lax.scan(
      iteration, state0, jax.random.split(key, iterations)
    )
    _, _, best_x, best_cost, best_poses, rested, steps = state
    # Iteration 0's candidate 0 is the input plan itself.
    first = (x0, first_poses[0], first_cost[0])
    return _refinement(
      problem, plan, x0, first, (best_x, best_poses, best_cost), history, rested, steps
    )

  return MjxRefiner(jax.jit(traced_safely(evaluate)), jax.jit(traced_safely(refine)))


def mjx_gauss_newton(
  mj_model: mujoco.MjModel,
  iterations: int = 3,
  step_lengths=(1.0, 0.5, 0.25),
  damping: float = 1e-2,
  scale=DEFAULT_STD,
  **rollout_options,
) -> MjxRefiner:
  """A Gauss-Newton refiner on MJX's own Jacobian (issue 7, use (d)).

  Each iteration: the final pose and its Jacobian with respect to every
  active poke's (u, s, a) by forward mode through the MJX rollout (under
  `safe_solver_sqrt`), a damped least-norm step on the goal residual
  (w1 dx, w1 dy, w2 dtheta) in `scale` units, then one batched MJX rollout
  of the step at each of `step_lengths`; the candidate of least weighted
  cost (workspace penalty included) is kept, or the current plan if none
  is better. The Jacobian follows the rest pose's smooth trend (MuJoCo's
  small jumps have no derivative; experiments/bench_mjx_gradient.py), so
  the step is good to the jump size and the line search guards the rest.

  Args:
    iterations: Gauss-Newton steps (each costs two sequential rollouts).
    step_lengths: fractions of the step tried per iteration.
    damping: Levenberg damping, relative to the mean of diag(J J^T).
    scale: (point [m], magnitude fraction, angle [rad]) variable units.

  Returns:
    `MjxRefiner`; refine's key is unused.
  """
  rollout = make_poke_rollout(mj_model, **rollout_options)
  evaluate = _evaluator(rollout)
  scale = tuple(float(v) for v in scale)
  lengths = jnp.asarray(step_lengths, jnp.float32)
  lo, hi = jnp.array([-jnp.inf, 0.0, -1.0]), jnp.array([jnp.inf, 1.0, 1.0])

  def refine(model, problem: Problem, plan: Plan, key=None) -> Refinement:
    del key
    k = plan.k
    x0 = plan_to_bounded(problem, plan).astype(jnp.float32)
    units = _spread(problem, x0, k, scale)
    w = problem.weights
    weight = jnp.stack([w[0], w[0], w[1]])

    def final_pose(y, x):
      points, impulses, _ = _candidates(problem, (x + y * units)[None], k)
      out = rollout(model, problem.start, points, impulses, k)
      return out.poses[0, -1], (out.poses[0], out.steps)

    def iteration(state, _):
      x, best_cost, best_poses, rested, steps = state
      jac, (poses, jac_steps) = jax.jacfwd(final_pose, has_aux=True)(jnp.zeros_like(x), x)
      final = poses[-1]
      residual = weight * jnp.concatenate(
        [problem.goal[:2] - final[:2], rotation_error(problem, final[2])[None]]
      )
      # d residual / d y = -weight * d final / d y (rotation_error's slope is -1).
      J = -weight[:, None] * jac.reshape(3, -1)
      gram = J @ J.T
      gram = gram + damping * jnp.trace(gram) / 3 * jnp.eye(3) + 1e-30 * jnp.eye(3)
      dy = -(J.T @ jnp.linalg.solve(gram, residual)).reshape(x.shape)
      x_try = jnp.clip(x[None] + lengths[:, None, None] * dy[None] * units[None], lo, hi)
      cost, out = evaluate(model, problem, x_try, k)
      i = jnp.argmin(cost)
      better = cost[i] < best_cost
      state = (
        jnp.where(better, x_try[i], x),
        jnp.where(better, cost[i], best_cost),
        jnp.where(better, out.poses[i], best_poses),
        jnp.where(better, out.rested[i], rested),
        steps + jac_steps + out.steps,
      )
      return state, (jnp.minimum(cost[i], best_cost), poses)

    cost0, out0 = evaluate(model, problem, x0[None], k)
    state0 = (x0, cost0[0], out0.poses[0], out0.rested[0], out0.steps)
    state, (history, _) = jax.lax.scan(iteration, state0, None, length=iterations)
    best_x, best_cost, best_poses, rested, steps = state
    first = (x0, out0.poses[0], cost0[0])
    return _refinement(
      problem, plan, x0, first, (best_x, best_poses, best_cost), history, rested, steps
    )

  return MjxRefiner(jax.jit(traced_safely(evaluate)), jax.jit(traced_safely(refine)))


# --------------------------------------------------------------------------
# The C MuJoCo reference on the same XML.


def simulate_pokes_c(
  xml: str,
  pose0,
  points,
  impulses,
  impulse_duration: float = free_object.IMPULSE_DURATION,
  max_time: float = free_object.MAX_TIME,
) -> np.ndarray:
  """`free_object.simulate_pokes` on a given scene XML: (K + 1, 3) world poses.

  For C MuJoCo on exactly the XML (timestep, solver) that MJX runs, e.g.
  `mjx_scene.free_object_mjcf(obj)`.
  """
  sim = free_object.FreeObjectSim(xml)
  poses = [sim.place(np.asarray(pose0, dtype=float))]
  for point, impulse in zip(
    np.asarray(points, float).reshape(-1, 2), np.asarray(impulses, float).reshape(-1, 2)
  ):
    if np.any(impulse != 0):
      free_object._apply_poke(sim, point, impulse, impulse_duration)
      sim.run_to_rest(max_time)
    poses.append(sim.pose())
  return np.asarray(poses)


def execute_plan_c(xml: str, plan: Plan, pose0=None, **options) -> np.ndarray:
  """`simulate_pokes_c` of a plan's first k pokes: (k + 1, 3) world poses.

  pose0: (3,) start pose; default plan.poses[0] (MJX's settled start for a
  refined plan, the problem's start for a planned one).
  """
  k = int(plan.k)
  pose0 = np.asarray(plan.poses[0]) if pose0 is None else np.asarray(pose0)
  return simulate_pokes_c(
    xml, pose0, np.asarray(plan.points)[:k], np.asarray(plan.impulses)[:k], **options
  )
