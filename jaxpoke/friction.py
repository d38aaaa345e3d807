"""Friction models: where an object comes to rest after a post-impact twist.

Every model maps a body-frame twist (vx, vy, omega) to the rest pose
(dx, dy, dtheta) relative to the start, in the start's body frame.

- `"energy"`: the paper's decoupled closed forms, eq. (3) and (6); sliding
  travels v |v| / (2 g mu_d) along v, spinning turns I w |w| / (2 C_f).
- `"coupled"`: Coulomb friction at every support point, sliding and spinning
  coupled (Farkas et al. 2003), integrated until rest.
- `"fast"`: the coupled model through its scaling law, rest pose =
  rho^2 G(direction), with G tabulated once per shape (`SlideTable`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import pathlib
from typing import Union

import jax
import jax.numpy as jnp
import numpy as np

from jaxpoke._checks import require_finite
from jaxpoke.cache import cache_dir, keep_newest, mark_used, read_arrays, write_arrays
from jaxpoke.objects import GRAVITY, PlanarObject, check_object

# Coupled integrator, run in logarithmic time: each step advances a fixed
# fraction of the estimated time left, so slow and fast pokes cost the same
# and the s^2 scaling law holds exactly. Defaults from the convergence study
# in tests/test_friction.py (rest pose within 1e-4 of a 10x finer run).
LOG_TIME_STEP = 0.2
LOG_TIME_SPAN = 12.0
# [rad] Largest turn of the body in one step; slides that turn more than
# (steps x this) in all end on the decoupled tail estimate.
MAX_TURN_PER_STEP = 0.4
# Smoothing of |v_i| at a support point, relative to the object's speed
# scale: keeps the force direction defined where a point sticks.
STICK_SMOOTHING = 1e-3


def _safe_norm(x: jax.Array, axis: int = -1) -> jax.Array:
  """|x| with a zero (not NaN) gradient at x = 0."""
  x = jnp.moveaxis(x, axis, -1)
  # Term by term, not jnp.sum: XLA ends a fusion at a reduce, which made the
  # energy model three passes over the batch instead of one (3.4x on a CPU).
  sq = sum(x[..., i] * x[..., i] for i in range(x.shape[-1]))
  positive = sq > 0
  return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def _rectangle_distance_integral(x0, x1, y0, y1):
  """Integral of |r| over the rectangle [x0, x1] x [y0, y1] (origin anywhere)."""

  def corner(x, y):
    # Integral of |r| over [0, |x|] x [0, |y|], signed like the quadrant.
    a = jnp.maximum(jnp.abs(x), 1e-12)
    b = jnp.maximum(jnp.abs(y), 1e-12)
    d = jnp.sqrt(a * a + b * b)
    q = (2 * a * b * d + a**3 * jnp.log((b + d) / a) + b**3 * jnp.log((a + d) / b)) / 6
    return jnp.sign(x) * jnp.sign(y) * q

  return corner(x1, y1) - corner(x0, y1) - corner(x1, y0) + corner(x0, y0)


def friction_arm(obj: PlanarObject) -> jax.Array:
  """Load-weighted mean distance of the support from the CoM [m].

  The spinning friction torque of eq. (5) is C_f = mu_d m g * friction_arm.
  Closed forms for a uniform rectangle (any CoM offset) and a uniform disk
  (centred CoM); a weighted sum over the support points otherwise.
  """
  points_arm = jnp.sum(obj.support_weights * _safe_norm(obj.support_points))
  if obj.support == "uniform" and obj.shape == "box":
    half = obj.size[:2] / 2
    centre = obj.geometric_centre
    lo, hi = centre - half, centre + half
    area = obj.size[0] * obj.size[1]
    return _rectangle_distance_integral(lo[0], hi[0], lo[1], hi[1]) / area
  if obj.support == "uniform" and obj.shape == "cylinder":
    centred = jnp.all(obj.com_offset == 0)
    return jnp.where(centred, 2 * obj.radius / 3, points_arm)
  return points_arm


def spin_torque(obj: PlanarObject) -> jax.Array:
  """C_f of eq. (5) [N m]: the friction torque resisting a pure spin."""
  return obj.mu_d * obj.mass * GRAVITY * friction_arm(obj)


def gyration_radius(obj: PlanarObject) -> jax.Array:
  """sqrt(I / m) [m]: turns omega into a speed with the same kinetic energy."""
  return jnp.sqrt(obj.inertia / obj.mass)


# --------------------------------------------------------------------------
# Energy model (the paper's).


def slide_energy(obj: PlanarObject, twist: jax.Array) -> jax.Array:
  """Decoupled rest pose, eq. (3) and (6), with the energy argument's v |v|.

  Args:
    obj: the object.
    twist: (..., 3) [m/s, m/s, rad/s] post-impact body-frame twist.

  Returns:
    (..., 3) [m, m, rad] rest pose relative to the start, body frame.
  """
  vx, vy, omega = twist[..., 0], twist[..., 1], twist[..., 2]
  # Per component, not v * |v|[..., None]: XLA will not fuse a square root
  # into a broadcast consumer, and that cost a second pass over the batch.
  gain = _safe_norm(twist[..., :2]) / (2 * GRAVITY * obj.mu_d)
  turn = obj.inertia * omega * jnp.abs(omega) / (2 * spin_torque(obj))
  return jnp.stack([vx * gain, vy * gain, turn], -1)


# --------------------------------------------------------------------------
# Coupled model: Coulomb friction at the support points.


def _support_forces(obj: PlanarObject, state: jax.Array):
  """Rates and the remaining-time estimate of a batch of sliding states.

  state: (6 or more, B) = (x, y, theta, vx, vy, omega, ...): the pose in the
  start body frame and the velocity in the current body frame, where the
  support points are constant. The batch is the last axis so that the P
  support points vectorise across twists. Returns (rates (6, B), time_left (B,)).

  Load transfer: friction acts at the table, com_height below the CoM, so a
  decelerating object presses its leading edge harder. Balancing that moment
  with the least change of the loads, in proportion to each point's share,
  gives w_i (1 + r_i . A) with (sum_i w_i r_i r_i^T) A = -h a / g, a the
  friction deceleration: linear in A, so the sums below are taken once with
  the moments r_x, r_y as extra weights.
  """
  theta, vx, vy, omega = state[2], state[3], state[4], state[5]
  points = obj.support_points
  rx, ry = points[:, 0:1], points[:, 1:2]  # (P, 1)
  ux = vx - omega * ry  # (P, B) support point velocities
  uy = vy + omega * rx
  k2 = obj.inertia / obj.mass
  scale2 = vx * vx + vy * vy + k2 * omega * omega
  # Relative smoothing: homogeneous in the twist, so the s^2 law stays exact.
  eps2 = (STICK_SMOOTHING**2) * scale2 + 1e-30
  speed2 = ux * ux + uy * uy + eps2
  load = obj.support_weights[:, None] * jax.lax.rsqrt(speed2)
  mu_g = obj.mu_d * GRAVITY
  spin_arm = rx * uy - ry * ux

  def sums(weight):
    return (jnp.sum(weight * ux, 0), jnp.sum(weight * uy, 0), jnp.sum(weight * spin_arm, 0),
            jnp.sum(weight * speed2, 0))

  base = sums(load)
  by_x, by_y = sums(load * rx), sums(load * ry)
  # Deceleration without transfer, and the load tilt A that it causes.
  w = obj.support_weights
  sxx, syy = jnp.sum(w * points[:, 0]**2), jnp.sum(w * points[:, 1]**2)
  sxy = jnp.sum(w * points[:, 0] * points[:, 1])
  # a = -mu g (base x, base y), so A = mu h S^-1 (base x, base y); S is 2 x 2
  # (a LAPACK solve in the loop costs 20x the whole step on a CPU).
  gain = obj.load_transfer * obj.com_height * obj.mu_d / (sxx * syy - sxy * sxy + 1e-18)
  tilt = (gain * (syy * base[0] - sxy * base[1]), gain * (sxx * base[1] - sxy * base[0]))
  # Keep every load non-negative (a tilt that large would tip the object).
  lift = jnp.max(-(rx * tilt[0] + ry * tilt[1]), axis=0)
  tilt = (tilt[0] / jnp.maximum(1.0, lift), tilt[1] / jnp.maximum(1.0, lift))
  fx, fy, torque, dissipation = (b + tilt[0] * x + tilt[1] * y
                                 for b, x, y in zip(base, by_x, by_y))
  ax, ay = -mu_g * fx, -mu_g * fy
  alpha = -mu_g * torque / k2
  # Kinetic energy over dissipated power: exact time left for a constant
  # deceleration, and a scale for the logarithmic time otherwise.
  time_left = scale2 / (mu_g * dissipation)
  c, s = jnp.cos(theta), jnp.sin(theta)
  # The body frame turns at omega: d v_body / dt = a - omega x v_body.
  rates = jnp.stack([c * vx - s * vy, s * vx + c * vy, omega,
                     ax + omega * vy, ay - omega * vx, alpha])
  return rates, time_left


def _log_time_rates(obj: PlanarObject, state: jax.Array, step: float) -> jax.Array:
  """d state / d tau for state (7, B) = (x, y, theta, vx, vy, omega, t)."""
  rates, time_left = _support_forces(obj, state)
  # A step may not turn the body by more than MAX_TURN_PER_STEP: the body
  # frame's rotation (the Coriolis term) makes long spinning slides stiff.
  turn = step * time_left * jnp.abs(state[5]) / MAX_TURN_PER_STEP
  dt_dtau = time_left * jax.lax.rsqrt(1.0 + turn * turn)
  return jnp.concatenate([dt_dtau * rates, dt_dtau[None]])


def _integrate(obj, twist, step, span, keep_path):
  """RK4 in logarithmic time from twist (B, 3); final state or the path."""
  state = jnp.concatenate([jnp.zeros_like(twist), twist, jnp.zeros_like(twist[:, :1])],
                          -1).T  # (7, B)
  f = functools.partial(_log_time_rates, obj, step=step)

  def rk4(y, _):
    k1 = f(y)
    k2 = f(y + 0.5 * step * k1)
    k3 = f(y + 0.5 * step * k2)
    k4 = f(y + step * k3)
    y = y + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y, (y if keep_path else None)

  steps = int(round(span / step))
  final, path = jax.lax.scan(rk4, state, None, length=steps)
  return final, path


def _slide_coupled_batch(obj, twist, step, span):
  """twist: (B, 3) -> rest poses (B, 3)."""
  state, _ = _integrate(obj, twist, step, span, keep_path=False)
  state = state.T
  # What is left after `span` (speed down by e^-span) slides as if decoupled.
  theta = state[:, 2]
  c, s = jnp.cos(theta), jnp.sin(theta)
  tail = slide_energy(obj, state[:, 3:6])  # tiny; decoupled is close enough
  return state[:, :3] + jnp.stack(
      [c * tail[:, 0] - s * tail[:, 1], s * tail[:, 0] + c * tail[:, 1], tail[:, 2]], -1)


def slide_trajectory(obj: PlanarObject, twist: jax.Array, step: float = LOG_TIME_STEP,
                     span: float = LOG_TIME_SPAN):
  """The coupled slide over time, for analysis and plots.

  Args:
    obj: the object.
    twist: (3,) [m/s, m/s, rad/s] body-frame twist (not zero).

  Returns:
    time: (S + 1,) [s]; pose: (S + 1, 3) [m, m, rad] in the start body frame;
    velocity: (S + 1, 3) the twist in the current body frame.
  """
  twist = jnp.asarray(twist, obj.mass.dtype).reshape(1, 3)
  start = jnp.concatenate([jnp.zeros_like(twist), twist, jnp.zeros_like(twist[:, :1])], -1)
  _, path = _integrate(obj, twist, step, span, keep_path=True)
  path = jnp.concatenate([start[None], jnp.moveaxis(path, 1, 2)], 0)[:, 0]  # (S + 1, 7)
  return path[:, 6], path[:, :3], path[:, 3:6]


def slide_coupled(obj: PlanarObject, twist: jax.Array, step: float = LOG_TIME_STEP,
                  span: float = LOG_TIME_SPAN) -> jax.Array:
  """Rest pose under Coulomb friction at every support point (coupled).

  Each support point i at r_i (load share w_i) moves at v + omega x r_i and
  feels -mu_d m g w_i times its unit velocity. The motion is integrated with
  RK4 in logarithmic time (`step` per step, until the speed has dropped by
  e^-span). Differentiable with respect to the twist and every object leaf.

  Args:
    obj: the object.
    twist: (..., 3) [m/s, m/s, rad/s] post-impact body-frame twist.
    step, span: logarithmic-time step and span (static).

  Returns:
    (..., 3) [m, m, rad] rest pose relative to the start, body frame.
  """
  batch = functools.partial(_slide_coupled_batch, obj, step=step, span=span)
  return _map_twists(batch, twist)


def _chunk_size() -> int | None:
  # On a CPU a chunk's working set must stay in cache (measured: 1.4e5
  # slides/s at 2048 twists, 1.9e4 at 1e5); a GPU wants the whole batch.
  return 2048 if jax.default_backend() == "cpu" else None


def _in_chunks(batch, flat):
  """batch over (B, 3) rows, in cache-sized chunks one after another."""
  chunk = _chunk_size()
  n = flat.shape[0]
  if chunk is None or n <= chunk:
    return batch(flat)
  padded = jnp.concatenate([flat, jnp.broadcast_to(flat[:1], ((-n) % chunk, 3))])
  out = jax.lax.map(batch, padded.reshape(-1, chunk, 3))
  return out.reshape(-1, 3)[:n]


def _map_twists(batch, twist):
  """Applies a batched (B, 3) model over leading dims, zero twists resting in place."""
  twist = jnp.asarray(twist)
  moving = jnp.any(twist != 0, axis=-1, keepdims=True)
  # Double `where`: the model never sees a zero twist, so its gradient there
  # is the exact zero of a quadratic and never 0 * inf.
  safe = jnp.where(moving, twist, jnp.array([1.0, 0.0, 0.0], twist.dtype))
  rest = _in_chunks(batch, safe.reshape(-1, 3)).reshape(twist.shape)
  return jnp.where(moving, rest, 0.0)


# --------------------------------------------------------------------------
# Fast coupled model: the scaling law with a tabulated direction function.


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SlideTable:
  """Coupled rest poses tabulated over twist direction and slide length.

  Write rho = sqrt(|v|^2 + k^2 omega^2) (k the gyration radius), the
  direction d = (vx, vy, k omega) / rho = (cos b cos p, cos b sin p, sin b)
  and the dimensionless slide length sigma = rho^2 / (mu_d g k). Coulomb
  friction alone would make the rest pose rho^2 G(d) (the scaling law of the
  physics notes), but the body frame turns while it slides, which adds
  sigma: the rest pose is rho^2 / (mu_d g) (Gx, Gy, Gtheta / k)(d, sigma).
  G is integrated on a regular (b, p, log sigma) grid, refined in (b, p) by
  Catmull-Rom interpolation (periodic in p and reflected over the poles) and
  read back trilinearly, clamped at the ends of log sigma (below the
  smallest sigma G is the scaling law's).

  Attributes:
    values: (n_lat, n_lon, n_sigma, 3) dimensionless G, as integrated.
    cells: (n_b, n_p, n_sigma - 1, 24) float16 by default: G at the 8
      corners (sigma, b, p) x 3 outputs of each cell of the refined grid, so
      that a lookup is one contiguous 48-byte gather (the bicubic cells this
      replaced read 384 bytes, and the GPU is bound by what lookups read).
    gyration: () [m] the k the table was built with.
    log_sigma: (2,) first and last log sigma of the grid.
  """

  values: jax.Array
  cells: jax.Array
  gyration: jax.Array
  log_sigma: jax.Array


def build_slide_table(obj: PlanarObject, n_lat: int = 33, n_lon: int = 64,
                      n_sigma: int = 20, sigma_range: tuple[float, float] = (0.05, 500.0),
                      step: float = LOG_TIME_STEP, span: float = LOG_TIME_SPAN,
                      refine: int = 2, cell_dtype=jnp.float16) -> SlideTable:
  """Tabulates the coupled model for `obj`'s shape and support.

  The table depends on the support points and weights, on I / m and on the
  load transfer (com_height, load_transfer). mu_d enters through sigma and,
  weakly, through the load transfer's gain (load_transfer * h * mu_d): the
  table is exact at obj.mu_d; read at another mu_d its load transfer is that
  of obj.mu_d (with load_transfer = 0 one table is exact for every mu_d).
  Cost: n_lat * n_lon * n_sigma coupled slides (42k by default).

  refine: the cells' (b, p) grid is this much finer than the integrated one,
    by interpolation (no more slides), so that reading it trilinearly keeps
    the bicubic reading's accuracy (pinned in tests/test_friction.py).
  cell_dtype: of the cells. float16 holds G (|G| <= 0.5) to 2.5e-4 and halves
    the bytes a lookup reads; differentiating through the table itself (a
    traced obj) wants the object's dtype, since float16 cotangents summed
    over a batch overflow.
  """
  if n_lon % 2:
    raise ValueError("n_lon must be even (pole reflection pairs opposite meridians)")
  dtype = obj.mass.dtype
  concrete = not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(obj))
  if concrete:
    check_object(obj)  # a NaN or negative mass would tabulate NaN throughout
  # The grid on the host: as eager jnp ops it compiled a program per op (~1 s).
  k = (np.sqrt(np.asarray(obj.inertia) / np.asarray(obj.mass)).astype(dtype) if concrete
       else gyration_radius(obj))
  lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat)
  lon = -np.pi + 2 * np.pi * np.arange(n_lon) / n_lon
  b, p = np.meshgrid(lat, lon, indexing="ij")
  directions = np.stack([np.cos(b) * np.cos(p), np.cos(b) * np.sin(p), np.sin(b)],
                        -1).reshape(-1, 3).astype(dtype)
  log_sigma = np.linspace(np.log(sigma_range[0]), np.log(sigma_range[1]), n_sigma).astype(dtype)
  values, cells = _tabulate(obj, k, directions, log_sigma, (n_lat, n_lon, n_sigma), refine,
                            jnp.dtype(cell_dtype), step, span)
  return SlideTable(values=values, cells=cells, gyration=jnp.asarray(k),
                    log_sigma=jnp.asarray(log_sigma[[0, -1]]))


@functools.partial(jax.jit, static_argnums=(4, 5, 6, 7, 8))
def _tabulate(obj, k, directions, log_sigma, shape, refine: int, cell_dtype, step, span):
  """G on the (b, p, log sigma) grid, values (n_lat, n_lon, n_sigma, 3), and its cells.

  Every level is slid at obj's own mu_d, at the twist size its sigma needs
  (rho^2 = sigma mu_d g k): Coulomb friction scales a slide's length with
  rho^2 and its time with rho, so this is the slide at sigma, and the load
  transfer is obj.mu_d's by construction. All levels are one batch of
  coupled slides in one compiled program (a program per level ran ~5x slower)."""
  rho2 = jnp.exp(log_sigma) * obj.mu_d * GRAVITY * k  # (n_sigma,)
  one = jnp.ones_like(k)
  unit = directions * jnp.stack([one, one, 1 / k])  # rho = 1
  twists = unit[None] * jnp.sqrt(rho2)[:, None, None]  # (n_sigma, n_lat n_lon, 3)
  rest = slide_coupled(obj, twists.reshape(-1, 3), step, span).reshape(twists.shape)
  g = rest * (obj.mu_d * GRAVITY / rho2)[:, None, None] * jnp.stack([one, one, k])
  values = jnp.moveaxis(g, 0, 1).reshape(shape + (3,))
  return values, _corner_cells(_refine(values, refine)).astype(cell_dtype)


# Catmull-Rom weights as polynomials: w_i(t) = sum_a _CATMULL_ROM[i, a] t^a.
_CATMULL_ROM = np.array([[0.0, -0.5, 1.0, -0.5], [1.0, 0.0, -2.5, 1.5],
                         [0.0, 0.5, 2.0, -1.5], [0.0, 0.0, -0.5, 0.5]])


def _cell_stencil(n_lat: int, n_lon: int):
  """Row and column indices of each cell's 4 x 4 stencil, poles reflected.

  Past a pole, latitude index -i lies on the opposite meridian.
  Returns rows (n_lat - 1, 1, 4, 1) and cols (n_lat - 1, n_lon, 4, 4).
  """
  offsets = np.arange(-1, 3)
  rows = np.arange(n_lat - 1)[:, None] + offsets
  over = (rows < 0) | (rows > n_lat - 1)
  rows = np.where(rows < 0, -rows, np.where(rows > n_lat - 1, 2 * (n_lat - 1) - rows, rows))
  cols = (np.arange(n_lon)[None, :, None, None] + offsets[None, None, None, :] +
          np.where(over, n_lon // 2, 0)[:, None, :, None]) % n_lon
  return rows[:, None, :, None], cols


def _refine(values: jax.Array, refine: int) -> jax.Array:
  """The Catmull-Rom surface of G on a `refine` times finer (b, p) grid.

  Returns (refine (n_lat - 1) + 1, refine n_lon, n_sigma, 3); every
  refine-th point is an integrated sample (Catmull-Rom interpolates).
  """
  n_lat, n_lon, n_sigma, _ = values.shape
  rows, cols = _cell_stencil(n_lat, n_lon)
  patch = values[rows, cols]  # (n_lat - 1, n_lon, 4, 4, n_sigma, 3)
  t = np.arange(refine + 1) / refine
  w = jnp.asarray(np.stack([t**0, t, t**2, t**3], -1) @ _CATMULL_ROM.T, values.dtype)
  fine = jnp.einsum("ua,vb,xyabsc->xuyvsc", w[:-1], w[:-1], patch)
  fine = fine.reshape(refine * (n_lat - 1), refine * n_lon, n_sigma, 3)
  # The last latitude, t = 1 in the last row of cells: the north pole.
  pole = jnp.einsum("a,vb,yabsc->yvsc", w[-1], w[:-1], patch[-1])
  return jnp.concatenate([fine, pole.reshape(1, refine * n_lon, n_sigma, 3)])


def _corner_cells(grid: jax.Array) -> jax.Array:
  """(n_b, n_p, n_sigma - 1, 24): each cell's 8 corners, (sigma, b, p, output) flat."""
  lat_pair = jnp.stack([grid[:-1], grid[1:]], 2)  # (n_b, n_p, 2, n_sigma, 3)
  lon_pair = jnp.stack([lat_pair, jnp.roll(lat_pair, -1, axis=1)], 3)  # periodic in p
  corners = jnp.stack([lon_pair[..., :-1, :], lon_pair[..., 1:, :]], 2)
  corners = jnp.moveaxis(corners, 5, 2)  # (n_b, n_p, n_sigma - 1, 2, 2, 2, 3)
  return corners.reshape(corners.shape[:3] + (24,))


def _table_coordinates(obj: PlanarObject, twist: jax.Array, k: jax.Array):
  """Where twists read a SlideTable: (moving, rho^2 (1 at rest), b, p, log sigma)."""
  vx, vy, spin = twist[..., 0], twist[..., 1], k * twist[..., 2]
  plane2 = vx * vx + vy * vy
  rho2 = plane2 + spin * spin
  moving, sliding = rho2 > 0, plane2 > 0
  rho2_safe = jnp.where(moving, rho2, 1.0)
  plane = jnp.sqrt(jnp.where(sliding, plane2, 1.0))
  # A pure spin lies on a pole, atan2(spin, 0); only the zero twist reads
  # atan2(0, 1), whose gradient is finite.
  lat = jnp.arctan2(jnp.where(moving, spin, 0.0),
                    jnp.where(sliding, plane, jnp.where(moving, 0.0, 1.0)))
  # Longitude of a pure spin is arbitrary; pick 0 where the plane part vanishes.
  lon = jnp.arctan2(jnp.where(sliding, vy, 0.0), jnp.where(sliding, vx, 1.0))
  log_sigma = jnp.log(rho2_safe / (obj.mu_d * GRAVITY * k))
  return moving, rho2_safe, lat, lon, log_sigma


def _grid_cell(x: jax.Array, start, width, n_cells: int):
  """Cell (int32, clamped to the grid) of x on a regular grid and x's fraction in it."""
  f = (x - start) / width
  cell = jnp.clip(jnp.floor(f), 0, n_cells - 1)
  return cell.astype(jnp.int32), f - cell


def _read_cells(cells, lat, lon, log_sigma, lo, hi):
  """G trilinear between a cell's 8 corners: one contiguous 24-value gather."""
  n_b, n_p, n_s, _ = cells.shape
  i, ti = _grid_cell(lat, -jnp.pi / 2, jnp.pi / n_b, n_b)
  # p = pi is column n_p, the last cell's far (periodic) edge.
  j, tj = _grid_cell(lon, -jnp.pi, 2 * jnp.pi / n_p, n_p)
  s, ts = _grid_cell(jnp.clip(log_sigma, lo, hi), lo, (hi - lo) / n_s, n_s)
  corners = cells.reshape(-1, 24)[(i * n_p + j) * n_s + s]
  # Weights times corners, each corner read once (1.2x faster on a CPU than
  # nested lerps: the gathered values stay float16 until used).
  weights = itertools.product((1 - ts, ts), (1 - ti, ti), (1 - tj, tj))
  return sum((ws * wi * wj)[..., None] * corners[..., 3 * n:3 * n + 3].astype(lat.dtype)
             for n, (ws, wi, wj) in enumerate(weights))


def slide_fast(obj: PlanarObject, twist: jax.Array, table: SlideTable) -> jax.Array:
  """Coupled rest pose read from a `SlideTable`.

  Args:
    obj: the object; only mu_d is read (the table holds the shape).
    twist: (..., 3) [m/s, m/s, rad/s] body-frame twist.
    table: from `build_slide_table(obj)`.

  Returns:
    (..., 3) [m, m, rad] rest pose relative to the start, body frame.
  """
  twist = jnp.asarray(twist)
  k = table.gyration
  moving, rho2, lat, lon, log_sigma = _table_coordinates(obj, twist, k)
  g = _read_cells(table.cells, lat, lon, log_sigma, table.log_sigma[0], table.log_sigma[1])
  scale = rho2 / (obj.mu_d * GRAVITY)
  rest = jnp.stack([scale * g[..., 0], scale * g[..., 1], scale * g[..., 2] / k], -1)
  return jnp.where(moving[..., None], rest, 0.0)


# --------------------------------------------------------------------------
# One entry point.

Model = Union[str, SlideTable]
MODELS = ("energy", "coupled", "fast")

_TABLES: dict = {}


def slide_table_for(obj: PlanarObject) -> SlideTable:
  """A cached `SlideTable` for a concrete object: built on first use, then kept in
  memory and on disk (`slide_table_dir()`) for the next process (building one
  costs 42k coupled slides, seconds on a CPU)."""
  check_object(obj)  # a NaN or negative parameter would tabulate (and store) garbage
  key = (obj.shape, obj.support) + tuple(
      np.asarray(x).tobytes() for x in (obj.support_points, obj.support_weights,
                                        obj.inertia, obj.mass, obj.com_height,
                                        obj.load_transfer, obj.mu_d))
  if key not in _TABLES:
    path = slide_table_dir() / f"slide_table_{_table_file_key(key)}.npz"
    stored = read_arrays(path)
    if stored is not None and set(stored) == set(_TABLE_FIELDS):
      _TABLES[key] = SlideTable(**{f: jnp.asarray(stored[f]) for f in _TABLE_FIELDS})
      mark_used(path)
    else:
      _TABLES[key] = build_slide_table(obj)
      if write_arrays(path, {f: np.asarray(getattr(_TABLES[key], f)) for f in _TABLE_FIELDS}):
        keep_newest(path.parent, "slide_table_*.npz", MAX_STORED_TABLES)
  return _TABLES[key]


_TABLE_FIELDS = ("values", "cells", "gyration", "log_sigma")
# Tables kept on disk, the most recently used (8 MB each): a sweep over
# objects would otherwise store one per object drawn.
MAX_STORED_TABLES = 64


def slide_table_dir():
  """Where `slide_table_for` keeps its tables: `jaxpoke.cache.cache_dir()` /
  "slide_tables" (about 8 MB each, the MAX_STORED_TABLES most recently used). Safe to delete."""
  return cache_dir() / "slide_tables"


def _table_file_key(key: tuple) -> str:
  """The object's key, this module's source (the model and the table's defaults),
  jax's version and the backend: a table is reused only where it would be rebuilt
  bit for bit."""
  digest = hashlib.sha256(repr(key).encode())
  digest.update(pathlib.Path(__file__).read_bytes())
  digest.update(f"{jax.__version__} {jax.default_backend()}".encode())
  return digest.hexdigest()[:24]


_slide_energy_jit = jax.jit(slide_energy)
_slide_coupled_jit = jax.jit(slide_coupled, static_argnames=("step", "span"))
_slide_fast_jit = jax.jit(slide_fast)


def slide(obj: PlanarObject, twist: jax.Array, model: Model = "coupled") -> jax.Array:
  """Rest pose after a post-impact twist.

  Args:
    obj: the object.
    twist: (..., 3) [m/s, m/s, rad/s] post-impact body-frame twist.
    model: "energy" (the paper's decoupled closed forms), "coupled" (Coulomb
      friction at the support points, integrated), "fast" (the coupled model
      tabulated; for a concrete object the table is built once and cached,
      under a trace pass a `SlideTable` instead) or a `SlideTable`.

  Returns:
    (..., 3) [m, m, rad] rest pose (dx, dy, dtheta) relative to the start, in
    the start's body frame.
  """
  twist = jnp.asarray(twist, obj.mass.dtype)
  if twist.shape[-1:] != (3,):
    raise ValueError(f"twist must have shape (..., 3) = (vx, vy, omega), got {twist.shape}")
  require_finite("twist", twist, "a twist is (vx, vy, omega) in m/s, m/s, rad/s")
  concrete = not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(obj))
  if concrete and np.ndim(obj.mass) == 0:
    check_object(obj)  # a NaN or negative parameter is refused, not slid
  # Jitted entry points: called eagerly (scripts, tests), each model compiles
  # once per shape instead of re-tracing its scan on every call.
  if isinstance(model, SlideTable):
    return _slide_fast_jit(obj, twist, model)
  if model == "energy":
    return _slide_energy_jit(obj, twist)
  if model == "coupled":
    return _slide_coupled_jit(obj, twist)
  if model == "fast":
    if isinstance(obj.mass, jax.core.Tracer):
      # Full precision cells: gradients reach obj through the table.
      return slide_fast(obj, twist, build_slide_table(obj, cell_dtype=obj.mass.dtype))
    return _slide_fast_jit(obj, twist, slide_table_for(obj))
  raise ValueError(f"model must be one of {MODELS} or a SlideTable, got {model!r}")
