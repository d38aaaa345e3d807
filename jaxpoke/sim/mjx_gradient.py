"""Finite derivatives through MJX steps: why they are NaN, and the workaround.

Where the NaN comes from (mujoco-mjx 3.17, found by differentiating one
stage of `mjx.step` at a time; the tangents of kinematics, collision,
make_constraint, velocity, actuation and smooth acceleration are finite,
those of `solver.solve` are not):

  mujoco/mjx/_src/solver.py, `_LSPoint.create` (the Newton line search,
  elliptic cones):  `tsqr = uu + alpha * (2 * uv + alpha * vv)`,
  `t = jp.sqrt(tsqr)`.

A contact whose distance exceeds its margin is kept in MJX's fixed-size
arrays with its Jacobian rows multiplied by 0 (constraint.py,
`_instantiate_contact`: `j * active`), so its cone vector u, and with it
tsqr, is exactly 0. sqrt'(0) = inf, and inf times the zero tangent is NaN;
it reaches qacc through the line search's step length. A box sliding on
its 4 corner contacts lifts off the table for a step or two right after a
poke (friction acts h/2 below the CoM and pitches it), so every rollout
longer than a step or two hits such a contact. The solver's other sqrt
calls are harmless: `jp.sqrt(m.opt.impratio)` is of a positive constant,
`dmag = 2 * jp.sqrt(rows_0 * rows_2)` only feeds comparisons, and
`math.norm` already guards x = 0.

mujoco-mjx 4.1 guards that sqrt itself but rewrote the line search and the
cone's force: tangents are NaN again as a box comes to rest (the solver
stage; tangential forces t -> 0 and terms such as force / t and n / t reach
inf times a zero mask). Not worked around yet: pyproject.toml keeps
mujoco and mujoco-mjx below 4.1.

The workaround, `safe_solver_sqrt()`: while a function is traced, the
solver module's `jp` is a view of jax.numpy whose sqrt has the same value
everywhere (0 at 0, NaN below) but derivative 0 where x <= 0 (the double
`where` of JAX's FAQ). Forward values are bit-identical (tests/test_mjx.py
checks it), so every MJX rollout of jaxpoke traces under it. The real fix
is the same one line in `_LSPoint.create`, upstream.

What the finite derivative is worth (experiments/bench_mjx_gradient.py,
Box 1, 2 ms, d rest pose / d (u, magnitude, angle) of one poke): MuJoCo's
rest pose is a smooth trend plus jumps of ~0.1-0.3 mm and ~1-4 mrad every
~1e-3 rad of angle (C MuJoCo at 2 ms and at 0.1 ms alike), so tight finite
differences are noise (150% off the trend). The forward-mode derivative
through MJX follows the trend: 13-36% (median 27%) from C MuJoCo's
least-squares slope over +-15 mrad, about as close as the analytic coupled
model's derivative (10-24%, median 20%) and 16% from it. It serves
Gauss-Newton steps (`mjx_refine.mjx_gauss_newton`), not more.
"""

from __future__ import annotations

import contextlib
import functools
import threading

import jax
import jax.numpy as jnp
from mujoco.mjx._src import solver as _solver

_LOCK = threading.RLock()


def safe_sqrt(x: jax.Array) -> jax.Array:
  """jnp.sqrt(x) with derivative 0 where x <= 0 instead of inf (or NaN)."""
  positive = x > 0
  root = jnp.sqrt(jnp.where(positive, x, 1.0))
  return jnp.where(positive, root, jax.lax.stop_gradient(jnp.sqrt(x)))


class _NumpyWithSafeSqrt:
  """jax.numpy, except sqrt; what `mujoco.mjx._src.solver` sees as `jp`."""

  sqrt = staticmethod(safe_sqrt)

  def __getattr__(self, name):
    return getattr(jnp, name)


@contextlib.contextmanager
def safe_solver_sqrt():
  """Functions traced inside see the solver's sqrt as `safe_sqrt`.

  Only tracing matters, and jax.jit may retrace later (new shapes): wrap
  the function that jit traces with `traced_safely` rather than calling
  it inside this context. Nested use is fine.
  """
  with _LOCK:
    previous = _solver.jp
    _solver.jp = _NumpyWithSafeSqrt()
    try:
      yield
    finally:
      _solver.jp = previous


def traced_safely(fn):
  """`fn` traced under `safe_solver_sqrt`: wrap it before `jax.jit`."""

  @functools.wraps(fn)
  def wrapped(*args, **kwargs):
    with safe_solver_sqrt():
      return fn(*args, **kwargs)

  return wrapped
