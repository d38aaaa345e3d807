"""Batched MJX rollouts: free slides and robot strikes (jit, vmap over envs, lax.scan over time).

- `make_free_slide(mj_model, ...)`: the MJX counterpart of
  `free_object.simulate_twist` on a free-object scene (one object, qpos[0:7]).
- `make_strike(scene, num_steps, ...)`: the Panda of models/scene_mjx.xml
  follows a joint reference under computed torque,
  tau = M(q) (ddq_ref + Kp e + Kd de) + qfrc_bias, clipped to the motor
  ranges; its tool tip strikes the box, which slides to rest. Returns the rest
  pose, the impulse the tip delivered (contact force integrated over time),
  the box twist right after the contact ended and, optionally, traces.
- References: `resample_motion` (a planned `PokeMotion` at 1 kHz resampled to
  the MJX step, a window around the impact) and `strike_reference` (a pure
  JAX straight-line strike at a chosen speed and poke-point offset, for
  gradients and refinement).

The controller needs M(q) and the bias at the current state, so a step is
MJX's `step` split open: fwd_position, fwd_velocity, control, fwd_actuation,
fwd_acceleration, solve, implicit (for implicitfast; euler otherwise).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxpoke.sim.mjx_gradient import traced_safely
from jaxpoke.sim.mjx_scene import BOX_QPOS, BOX_QVEL, ROBOT_DOF, MjxScene

# Computed-torque gains: natural frequency 25 rad/s, critically damped. The
# 2 ms step keeps Kd dt = 0.1 well inside the explicit-PD stability limit.
KP = 625.0  # [1/s^2]
KD = 50.0  # [1/s]


def _wrap(angle):
  return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


def quat_yaw(quat):
  """Yaw [rad] of a (w, x, y, z) quaternion (..., 4)."""
  w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
  return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _to_body(pose, world):
  """Planar vector(s) `world` (..., 2) or pose difference into the frame of `pose`."""
  c, s = jnp.cos(pose[..., 2]), jnp.sin(pose[..., 2])
  return jnp.stack([c * world[..., 0] + s * world[..., 1],
                    -s * world[..., 0] + c * world[..., 1]], -1)


def relative_pose(start, end):
  """`end` (..., 3) in the body frame of `start` (..., 3), both world poses."""
  return jnp.concatenate([_to_body(start, end[..., :2] - start[..., :2]),
                          (end[..., 2] - start[..., 2])[..., None]], -1)


# --------------------------------------------------------------------------
# Free slide.


def make_free_slide(mj_model: mujoco.MjModel, slide_time: float = 1.2,
                    settle_time: float = 0.02):
  """A jitted batched free slide in MJX on a free-object scene (object qpos[0:7]).

  As `free_object.simulate_twist`: place at (0, 0, 0) at rest, settle for
  settle_time, zero the velocity, start with the twist, run slide_time.

  Returns:
    slide(mjx_model, twists (B, 3) [m/s, m/s, rad/s] body frame) ->
    (B, 3) [m, m, rad] rest poses relative to the settled start.
  """
  dt = float(mj_model.opt.timestep)
  settle_steps = max(1, int(round(settle_time / dt)))
  slide_steps = int(round(slide_time / dt))
  data0 = mjx.make_data(mj_model)
  com_height = float(mj_model.body_pos[1][2])

  def run(model, d, steps, theta):
    def body(carry, _):
      d, theta = carry
      d = mjx.step(model, d)
      theta = theta + _wrap(quat_yaw(d.qpos[3:7]) - theta)
      return (d, theta), None
    (d, theta), _ = jax.lax.scan(body, (d, theta), None, length=steps)
    return d, theta

  def one(model, twist):
    d = data0.replace(qpos=data0.qpos.at[:3].set(jnp.array([0.0, 0.0, com_height]))
                      .at[3:7].set(jnp.array([1.0, 0.0, 0.0, 0.0])))
    d, theta = run(model, d, settle_steps, jnp.zeros(()))
    start = jnp.array([d.qpos[0], d.qpos[1], theta])
    c, s = jnp.cos(theta), jnp.sin(theta)
    qvel = jnp.zeros_like(d.qvel).at[0].set(c * twist[0] - s * twist[1]).at[1].set(
        s * twist[0] + c * twist[1]).at[5].set(twist[2])
    d, theta = run(model, d.replace(qvel=qvel), slide_steps, theta)
    return relative_pose(start, jnp.array([d.qpos[0], d.qpos[1], theta]))

  return jax.jit(traced_safely(jax.vmap(one, in_axes=(None, 0))))


# --------------------------------------------------------------------------
# Joint references.


class Reference(NamedTuple):
  """Joint reference sampled at the MJX step: q, dq, ddq: (..., T, 7) [rad, rad/s, rad/s^2]."""

  q: jax.Array
  dq: jax.Array
  ddq: jax.Array


def resample_motion(motion, dt: float, before: float = 0.3, after: float = 1.2) -> Reference:
  """A `PokeMotion` (1 kHz) resampled to `dt` on [impact - before, impact + after].

  Linear interpolation of q, dq, ddq; past the trajectory's end the last
  sample is held (the brake ends at rest). Returns (T, 7) arrays, T =
  round((before + after) / dt); sample 0 is the robot's start state.
  """
  traj = motion.trajectory
  t = motion.impact_time - before + dt * np.arange(int(round((before + after) / dt)))
  t = np.clip(t, traj.t[0], traj.t[-1])
  interp = lambda x: np.stack([np.interp(t, traj.t, x[:, j]) for j in range(x.shape[1])], -1)
  return Reference(*(jnp.asarray(interp(x)) for x in (traj.q, traj.dq, traj.ddq)))


def strike_reference(q_impact, dq_impact, speed_scale, dq_offset, dt: float,
                     before: float = 0.1, after: float = 1.2, brake_time: float = 0.1
                     ) -> Reference:
  """A straight joint-space strike through q_impact + dq_offset (pure JAX, differentiable).

  Constant joint velocity v = speed_scale * dq_impact until the nominal
  impact at t = 0, then a linear brake to rest over brake_time. dq_offset
  (7,) [rad] shifts the line, e.g. J^+ (offset along the box face) to move
  the poke point. The tool speed at impact is speed_scale times the one
  dq_impact was made for.

  Args:
    q_impact, dq_impact: (7,) [rad, rad/s] poke configuration and velocity
      (IKSolution.q, IKSolution.joint_velocity).
    speed_scale: () scale of dq_impact.
    dq_offset: (7,) [rad].
    dt: [s] the MJX step; before, after: [s] window around the impact.

  Returns:
    `Reference` of (T, 7) arrays, T = round((before + after) / dt).
  """
  t = dt * jnp.arange(int(round((before + after) / dt))) - before
  v = speed_scale * jnp.asarray(dq_impact)
  q0 = jnp.asarray(q_impact) + jnp.asarray(dq_offset)
  tb = jnp.clip(t, 0.0, brake_time)[:, None]
  tm = jnp.minimum(t, 0.0)[:, None]
  q = q0 + v * (tm + tb - tb**2 / (2 * brake_time))
  dq = jnp.where(t[:, None] < 0, v, v * (1 - tb / brake_time))
  ddq = jnp.where((t[:, None] >= 0) & (t[:, None] < brake_time), -v / brake_time, 0.0 * v)
  return Reference(q, dq, ddq)


# --------------------------------------------------------------------------
# Strike.


class StrikeResult(NamedTuple):
  """Outputs of `make_strike`'s rollout, leading axis B.

  rest_pose: (B, 3) [m, m, rad] world box pose at the end (theta unwrapped
    from the start pose's yaw).
  impulse: (B, 2) [N s] world, horizontal impulse of the tip on the box
    (contact force integrated over every step).
  post_twist: (B, 3) [m/s, m/s, rad/s] box twist (world vx, vy, omega) at the
    first step after the tip contact ended; post_pose: (B, 3) the box pose then.
  impulse_to_post: (B, 2) [N s] `impulse` integrated only up to that step.
  table_impulse: (B, 3) [N s] world impulse of the table on the box from the
    step the tip contact began to that step: friction (x, y) and normal (z).
    Horizontal momentum balances, mass * post_twist[:2] = impulse_to_post +
    table_impulse[:2] (box at rest before); the tip's impulse exceeds m v by
    the table's friction, 15-22% for the test strike (tests/test_mjx.py).
  tip_impulse_z: (B,) [N s] vertical impulse of the tip on the box (its
    friction along the face; > 0 lifts the box, < 0 presses it down).
  contact_steps: (B,) int, steps with tip-box contact force.
  tool_speed: (B,) [m/s] horizontal tip speed at the step the contact began.
  traces: None, or dict of (B, T // trace_every, ...) arrays: "box" (x, y,
    theta), "tip" tip-site position (3), "force" (3) world tip force on the box,
    "tau" (7) applied torques.
  """

  rest_pose: jax.Array
  impulse: jax.Array
  post_twist: jax.Array
  post_pose: jax.Array
  contact_steps: jax.Array
  tool_speed: jax.Array
  traces: dict | None
  impulse_to_post: jax.Array
  table_impulse: jax.Array
  tip_impulse_z: jax.Array


def _tip_force(scene: MjxScene, d: mjx.Data) -> jax.Array:
  """(3,) world force of the tool tip on the box in `d` (after the solve)."""
  return _pair_force(d, scene.tip_geom, scene.box_geom)


def _pair_force(d: mjx.Data, by_geom: int, on_geom: int) -> jax.Array:
  """(3,) world contact force of geom `by_geom` on geom `on_geom` in `d` (after the solve).

  Elliptic cones: efc_force holds (normal, tangent, tangent) at each
  contact's efc_address, in the contact frame whose first row is the normal
  from geom 0 to geom 1, and the force acts on geom 1 along it. MJX keeps
  these in Data._impl (mjx has no public contact-force helper in 3.17).
  """
  contact = d._impl.contact
  force_local = d._impl.efc_force[contact.efc_address[:, None] + jnp.arange(3)[None]]
  world = jnp.einsum("ci,cij->cj", force_local, contact.frame)
  world = world * (contact.efc_address >= 0)[:, None]
  g0, g1 = contact.geom[:, 0], contact.geom[:, 1]
  sign = jnp.where((g0 == by_geom) & (g1 == on_geom), 1.0,
                   jnp.where((g1 == by_geom) & (g0 == on_geom), -1.0, 0.0))
  return jnp.sum(sign[:, None] * world, 0)


def make_strike(scene: MjxScene, num_steps: int, kp: float = KP, kd: float = KD,
                trace_every: int | None = None):
  """A jitted batched strike rollout.

  Returns:
    strike(model, in_axes, qpos0 (B, 14), qvel0 (B, 13), reference (B, T, 7)
    fields) -> StrikeResult; model/in_axes from `mjx_scene.batch_model` (or
    the scene's own mjx_model with in_axes None). T must equal num_steps.
    Compiled once per in_axes structure and batch size.
  """
  m_c = scene.mj_model
  data0 = mjx.make_data(m_c)
  lo, hi = (jnp.asarray(m_c.actuator_ctrlrange[:, i]) for i in (0, 1))
  tip_site = m_c.site("tool_tip").id
  dt = float(m_c.opt.timestep)
  implicit = m_c.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST

  def step(model, d, ref):
    q_ref, dq_ref, ddq_ref = ref
    d = mjx.fwd_position(model, d)
    d = mjx.fwd_velocity(model, d)
    mass = mjx.full_m(model, d)[:ROBOT_DOF, :ROBOT_DOF]
    e = q_ref - d.qpos[:ROBOT_DOF]
    de = dq_ref - d.qvel[:ROBOT_DOF]
    tau = mass @ (ddq_ref + kp * e + kd * de) + d.qfrc_bias[:ROBOT_DOF]
    d = d.replace(ctrl=jnp.clip(tau, lo, hi))
    d = mjx.fwd_actuation(model, d)
    d = mjx.fwd_acceleration(model, d)
    d = mjx.solve(model, d)
    force = _tip_force(scene, d)
    table = _pair_force(d, scene.table_geom, scene.box_geom)
    d = mjx.implicit(model, d) if implicit else mjx.euler(model, d)
    return d, force, table

  def one(model, qpos0, qvel0, ref: Reference):
    d = data0.replace(qpos=qpos0, qvel=qvel0)
    theta0 = quat_yaw(qpos0[BOX_QPOS][3:7])
    zero2, zero3 = jnp.zeros(2), jnp.zeros(3)
    carry0 = dict(d=d, theta=theta0, impulse=zero2, touching=jnp.array(False),
                  touched=jnp.array(False), recorded=jnp.array(False), post_twist=zero3,
                  post_pose=zero3, contact_steps=jnp.array(0), tool_speed=jnp.zeros(()),
                  tip_prev=jnp.zeros(3), first=jnp.array(True), impulse_to_post=zero2,
                  table_impulse=zero3, tip_impulse_z=jnp.zeros(()))

    def body(c, ref_k):
      d, force, table = step(model, c["d"], ref_k)
      # site_xpos is from this step's fwd_position: the tip before the step.
      tip_now = d.site_xpos[tip_site]
      # Before the first step, the tip's previous position is this one (speed 0).
      # Seeding it from mjx.kinematics before the scan costs minutes: XLA:CPU
      # fuses that lone tip position's quaternion chain into one kernel (20 MB
      # of LLVM IR), and its register allocation made the compile 6.7 minutes
      # instead of 23 s.
      tip_prev = jnp.where(c["first"], tip_now, c["tip_prev"])
      theta = c["theta"] + _wrap(quat_yaw(d.qpos[BOX_QPOS][3:7]) - c["theta"])
      # Squared norms and a floored sqrt: norms of zero vectors have NaN derivatives.
      touching = jnp.sum(force**2) > 1e-18
      begins = touching & ~c["touched"]
      tip_speed = jnp.sqrt(jnp.sum((tip_now - tip_prev)[:2]**2) + 1e-20) / dt
      ends = c["touched"] & ~touching & ~c["recorded"]
      window = c["touched"] | touching
      box = d.qpos[BOX_QPOS]
      twist = jnp.array([d.qvel[BOX_QVEL][0], d.qvel[BOX_QVEL][1], d.qvel[BOX_QVEL][5]])
      pose = jnp.array([box[0], box[1], theta])
      new = dict(
          d=d, theta=theta, impulse=c["impulse"] + dt * force[:2], touching=touching,
          touched=c["touched"] | touching, recorded=c["recorded"] | ends,
          post_twist=jnp.where(ends, twist, c["post_twist"]),
          post_pose=jnp.where(ends, pose, c["post_pose"]),
          contact_steps=c["contact_steps"] + touching.astype(jnp.int32),
          tool_speed=jnp.where(begins, tip_speed, c["tool_speed"]),
          tip_prev=tip_now, first=jnp.array(False),
          # From the contact's first step to the step whose velocity post_twist reads.
          impulse_to_post=c["impulse_to_post"] + dt * force[:2] * ~c["recorded"],
          table_impulse=c["table_impulse"] + dt * table * (window & ~c["recorded"]),
          tip_impulse_z=c["tip_impulse_z"] + dt * force[2])
      out = None
      if trace_every:
        out = dict(box=pose, tip=tip_now, force=force, tau=d.ctrl)
      return new, out

    carry, trace = jax.lax.scan(body, carry0, ref, length=num_steps)
    if trace_every:
      trace = jax.tree_util.tree_map(lambda x: x[trace_every - 1::trace_every], trace)
    box = carry["d"].qpos[BOX_QPOS]
    return StrikeResult(jnp.array([box[0], box[1], carry["theta"]]), carry["impulse"],
                        carry["post_twist"], carry["post_pose"], carry["contact_steps"],
                        carry["tool_speed"], trace, carry["impulse_to_post"],
                        carry["table_impulse"], carry["tip_impulse_z"])

  @functools.partial(jax.jit, static_argnums=1)
  @traced_safely  # finite derivatives through the solver (mjx_gradient)
  def strike(model, in_axes, qpos0, qvel0, reference: Reference) -> StrikeResult:
    return jax.vmap(one, in_axes=(in_axes.tree, 0, 0, 0))(model, qpos0, qvel0, reference)

  def call(model, in_axes, qpos0, qvel0, reference):
    return strike(model, _Hashable(in_axes), qpos0, qvel0, reference)

  return call


class _Hashable:
  """An in_axes pytree (of None / 0 leaves) as a static jit argument."""

  def __init__(self, tree):
    self.tree = tree
    self.key = tuple(jax.tree_util.tree_leaves(tree, is_leaf=lambda x: x is None))

  def __hash__(self):
    return hash(self.key)

  def __eq__(self, other):
    return isinstance(other, _Hashable) and self.key == other.key
