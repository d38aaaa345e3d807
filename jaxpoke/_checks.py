"""Host-side input checks that cost nothing under jit.

Inside jit, vmap or grad the inputs are tracers and cannot be inspected, so
the checks pass them through; called eagerly, a public function refuses NaN
or infinite input instead of returning NaN.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def require_finite(name: str, value: jax.Array, allowed: str = "") -> None:
  """Raises ValueError if a concrete `value` holds NaN or inf."""
  if isinstance(value, jax.core.Tracer):
    return
  finite = jnp.isfinite(value)
  if not bool(jnp.all(finite)):
    bad = int(jnp.size(finite) - jnp.sum(finite))
    raise ValueError(f"{name} must be finite: {bad} of {jnp.size(finite)} values are NaN or "
                     f"infinite{'; ' + allowed if allowed else ''}")
