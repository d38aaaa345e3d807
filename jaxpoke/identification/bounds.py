"""Physical bounds of the fitted parameters, and what they mean in theta.

A fit stays inside the bounds (the LM step is projected onto them); a fit
that ends on one is not a result (`api` marks it invalid): the log then
says only that the truth lies at or beyond the bound, or that the model
does not explain the log.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxpoke.identification.closed_form import IdentificationError

# theta within this of a bound (log units for mu_d, s, 1 + e_r; metres for the
# CoM) counts as ending on it.
AT_BOUND = 1e-3


@dataclasses.dataclass(frozen=True)
class Bounds:
  """Plausible ranges of the fitted parameters (low, high), all configurable.

  mu_d: () table friction; the default (0.01, 1.5) spans ice to rubber on wood.
  support: () support spread s (1 = the guess's layout).
  e_r: () restitution of the tool-object impact.
  com_offset: [m] largest |dx| and |dy| of the CoM shift.
  """

  mu_d: tuple[float, float] = (0.01, 1.5)
  support: tuple[float, float] = (0.25, 4.0)
  e_r: tuple[float, float] = (0.0, 1.0)
  com_offset: float = 0.1

  def __post_init__(self):
    for name, low_min in (("mu_d", 0.0), ("support", 0.0), ("e_r", -1.0)):
      low, high = getattr(self, name)
      if not (math.isfinite(low) and math.isfinite(high) and low_min < low < high):
        raise IdentificationError(
          f"bounds.{name} must be finite (low, high) with {low_min} < low < high, got "
          f"{getattr(self, name)!r}"
        )
    if not (math.isfinite(self.com_offset) and self.com_offset > 0):
      raise IdentificationError(
        f"bounds.com_offset must be a finite distance > 0 [m], got {self.com_offset!r}"
      )

  def theta(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(lower, upper), each (5,), in theta = (log mu_d, log s, log(1 + e_r), dx, dy)."""
    lower = (
      math.log(self.mu_d[0]),
      math.log(self.support[0]),
      math.log1p(self.e_r[0]),
      -self.com_offset,
      -self.com_offset,
    )
    upper = (
      math.log(self.mu_d[1]),
      math.log(self.support[1]),
      math.log1p(self.e_r[1]),
      self.com_offset,
      self.com_offset,
    )
    return lower, upper


DEFAULT_BOUNDS = Bounds()


def at_bound(theta: np.ndarray, free: np.ndarray, bounds: Bounds) -> list[str]:
  """Names of the free parameters of theta (5,) that end on a bound, e.g. 'mu_d = 1.5 (upper)'."""
  lower, upper = (np.asarray(b) for b in bounds.theta())
  names = ("mu_d", "support", "e_r", "com_offset x", "com_offset y")
  value = lambda j, t: (
    float(np.exp(t)) if j < 2 else float(np.expm1(t)) if j == 2 else float(t)
  )
  out = []
  for j, name in enumerate(names):
    if not free[j]:
      continue
    if theta[j] <= lower[j] + AT_BOUND:
      out.append(f"{name} = {value(j, lower[j]):.4g} (its lower bound)")
    elif theta[j] >= upper[j] - AT_BOUND:
      out.append(f"{name} = {value(j, upper[j]):.4g} (its upper bound)")
  return out
