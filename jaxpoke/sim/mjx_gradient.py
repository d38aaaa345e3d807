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

mujoco-mjx 4.1 guards that sqrt itself but rewrote the line search: its
step length's tangent is NaN as a box comes to rest (step 97 of the slide in
tests/test_mjx_refine.py; jax_debug_nans points into `_linesearch`'s
bracketing loop, whose piecewise quadratic divides by tangential forces
that vanish at rest).

The workaround, `safe_solver_sqrt()`, does two things while a function is
traced:
- the solver module's `jp` is a view of jax.numpy whose sqrt has the same
  value everywhere (0 at 0, NaN below) but derivative 0 where x <= 0 (the
  double `where` of JAX's FAQ);
- its `_linesearch` runs on values only and its step length alpha enters the
  tangents as a constant: d(qacc + alpha s) = d qacc + alpha d s, dropping
  s d alpha, which vanishes as the Newton solver converges (s -> 0).
Forward values are bit-identical (tests/test_mjx_refine.py checks both over
160 steps of a slide to rest), and the Jacobian of the two-poke rollout
against C MuJoCo's slope is the same with mujoco-mjx 3.17 and 4.1 (0.133
relative error; 0.133 on 3.17 before the held step too), so every MJX
rollout of jaxpoke traces under it. The real fix is upstream. Both versions
share a caveat: held at rest for hundreds of steps, tangents grow about 1.2x
a step (from 1e-4 at rest to 1e8 within 100 steps on 3.17 and 4.1 alike), so
rollouts stop once the object rests (mjx_refine's check_every).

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
from mujoco.mjx._src import support as _support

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


_ORIGINAL_LINESEARCH = _solver._linesearch


def _tangent_of(x: jax.Array) -> jax.Array:
  """Exactly 0 in value, x's tangent in derivative."""
  return x - jax.lax.stop_gradient(x)


def _linesearch_with_held_step(m, d, ctx):
  """MJX's line search, its step length a constant in the tangents.

  The step comes out of a bracketing search over a piecewise quadratic
  whose pieces divide by tangential forces that vanish at rest; its
  tangent is where MJX 4.1's NaN arises. Newton's step d(alpha * search)
  = alpha d(search) + search d(alpha) loses only the second term, which
  vanishes as the solver converges (search -> 0), so the derivative of the
  converged qacc is unchanged. Values are MJX's bit for bit.
  """
  held = _ORIGINAL_LINESEARCH(m, jax.lax.stop_gradient(d), jax.lax.stop_gradient(ctx))
  search = jax.lax.stop_gradient(ctx.search)
  step = held.qacc - jax.lax.stop_gradient(ctx.qacc)  # improved * alpha * search
  norm2 = jnp.dot(search, search)
  alpha = jnp.where(norm2 > 0, jnp.dot(step, search) / jnp.where(norm2 > 0, norm2, 1.0), 0.0)
  mv = _support.mul_m(m, d, ctx.search)
  jv = d._impl.efc_J @ ctx.search
  return ctx.replace(
    qacc=held.qacc + _tangent_of(ctx.qacc + alpha * ctx.search),
    Ma=held.Ma + _tangent_of(ctx.Ma + alpha * mv),
    Jaref=held.Jaref + _tangent_of(ctx.Jaref + alpha * jv),
  )


@contextlib.contextmanager
def safe_solver_sqrt():
  """Functions traced inside see the solver's sqrt as `safe_sqrt` and its line
  search's step as a constant in the tangents.

  Only tracing matters, and jax.jit may retrace later (new shapes): wrap
  the function that jit traces with `traced_safely` rather than calling
  it inside this context. Nested use is fine.
  """
  with _LOCK:
    previous = _solver.jp, _solver._linesearch
    _solver.jp, _solver._linesearch = _NumpyWithSafeSqrt(), _linesearch_with_held_step
    try:
      yield
    finally:
      _solver.jp, _solver._linesearch = previous


def traced_safely(fn):
  """`fn` traced under `safe_solver_sqrt`: wrap it before `jax.jit`."""

  @functools.wraps(fn)
  def wrapped(*args, **kwargs):
    with safe_solver_sqrt():
      return fn(*args, **kwargs)

  return wrapped
