"""Which rows of a poke log a fit uses, and why the others are left out.

Each row gets one reason, the first that applies, or '' when it is fitted:

- "non_finite": a value the fit needs is missing (the start pose, the
  contact point, the end position, or both the impulse and the tool
  velocity). An end orientation alone may be missing: that row is fitted on
  its position.
- "no_contact": a measured (tactile) impulse too small to move the object:
  |impulse| / m below `MissedRule.min_speed`.
- "missed": the object moved far less than its logged impulse or tool speed
  moves it at any friction inside the bounds. Friction decelerates the CoM
  by at most mu_d g, so a CoM leaving at speed v travels at least
  v^2 / (2 g mu_max) (less v t_c for a contact that lasts); a row whose
  displacement is below `ratio` times that shortest slide was not hit as
  logged (the tool grazed or missed). A row that moved no more than the
  vision noise (position_tolerance and angle_tolerance) is missed too. The
  threshold scales with the poke: a fast hit that moved 6 mm is missed, a
  slow one that moved 6 mm may not be.
- "outlier": set by the fit (residual beyond outlier_k robust scales).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import numpy as np

from jaxpoke.identification.bounds import Bounds
from jaxpoke.identification.closed_form import IdentificationError
from jaxpoke.impact import delivered_impulse
from jaxpoke.logs import PokeLog, wrap_angle_np
from jaxpoke.objects import GRAVITY

REASONS = ("non_finite", "no_contact", "missed", "outlier")


@dataclasses.dataclass(frozen=True)
class MissedRule:
  """When a row counts as a missed poke (see the module docstring).

  ratio: missed below this share of the shortest plausible slide.
  position_tolerance: [m] missed when it moved at most this far ...
  angle_tolerance: [rad] ... and turned at most this much (vision noise).
  min_speed: [m/s] a measured impulse below min_speed * m is no contact.
  """

  ratio: float = 0.25
  position_tolerance: float = 1e-3
  angle_tolerance: float = 5e-3
  min_speed: float = 0.01

  def __post_init__(self):
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise IdentificationError(f"flag_options {f.name} must be a finite number >= 0, got {v!r}")
    if self.ratio >= 1:
      raise IdentificationError(
        f"flag_options ratio must be below 1 (a share of the shortest plausible slide), got "
        f"{self.ratio!r}"
      )

  @classmethod
  def from_options(cls, options: Mapping | None) -> "MissedRule":
    options = dict(options or {})
    allowed = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
      raise IdentificationError(f"flag_options has unknown keys {unknown}; allowed: {allowed}")
    return cls(**options)


@dataclasses.dataclass(frozen=True, eq=False)
class RowReasons:
  """Per-row flags of one log (numpy, (N,)).

  reason: (N,) str, '' for rows the fit may use, else one of REASONS.
  shortest_slide: (N,) [m] the least a hit as logged moves the CoM (NaN where unknown).
  angle_observed: (N,) bool, the end orientation was logged.
  """

  reason: np.ndarray
  shortest_slide: np.ndarray
  angle_observed: np.ndarray

  @property
  def usable(self) -> np.ndarray:
    return self.reason == ""

  def rows(self, name: str) -> np.ndarray:
    return self.reason == name

  def describe(self) -> str:
    lines = [f"{int(self.usable.sum())} of {len(self.reason)} rows usable"]
    for name in REASONS:
      rows = np.flatnonzero(self.rows(name))
      if rows.size:
        shown = ", ".join(str(r) for r in rows[:8]) + (" ..." if rows.size > 8 else "")
        lines.append(f"{name}: rows {shown}")
    return "\n".join(lines)


def launch_speed(mass: float, log: PokeLog, e_r_low: float) -> np.ndarray:
  """(N,) [m/s] the least CoM speed a row's logged hit gives: |impulse| / m where measured,
  else eq. (15) with restitution e_r_low; NaN where neither was logged."""
  impulse = np.linalg.norm(log.impulse, axis=1)
  tool = np.linalg.norm(log.tool_velocity, axis=1)
  with np.errstate(invalid="ignore"):
    from_tool = delivered_impulse(tool, mass, log.directional_mass, e_r_low)
    from_tool = np.where(log.directional_mass > 0, from_tool, np.nan)
  return np.where(np.isfinite(impulse), impulse, from_tool) / mass


def flag_log(
  mass: float,
  log: PokeLog,
  rule: MissedRule,
  bounds: Bounds,
  e_r_low: float,
  contact_delay: np.ndarray,
) -> RowReasons:
  """Reasons per row of one object's log (see the module docstring).

  mass: [kg]; e_r_low: the least restitution a tool-velocity row can have
  (the bound when e_r is fitted, the given value otherwise);
  contact_delay: (N,) [s].
  """
  has_impulse = np.isfinite(log.impulse).all(axis=1)
  has_velocity = np.isfinite(log.tool_velocity).all(axis=1) & (log.directional_mass > 0)
  non_finite = (
    ~np.isfinite(log.pose_before).all(axis=1)
    | ~np.isfinite(log.contact_point).all(axis=1)
    | ~np.isfinite(log.pose_after[:, :2]).all(axis=1)
    | ~(has_impulse | has_velocity)
  )
  speed = launch_speed(mass, log, e_r_low)
  no_contact = has_impulse & (speed < rule.min_speed)
  mu_max = bounds.mu_d[1]
  shortest = np.maximum(speed**2 / (2 * GRAVITY * mu_max) - speed * contact_delay, 0.0)
  moved = np.linalg.norm(log.pose_after[:, :2] - log.pose_before[:, :2], axis=1)
  angle_observed = np.isfinite(log.pose_after[:, 2])
  turned = np.where(
    angle_observed, np.abs(wrap_angle_np(log.pose_after[:, 2] - log.pose_before[:, 2])), 0.0
  )
  with np.errstate(invalid="ignore"):
    still = (moved <= rule.position_tolerance) & (turned <= rule.angle_tolerance)
    short = moved < rule.ratio * shortest
  reason = np.full(len(log), "", dtype=object)
  reason[still | short] = "missed"
  reason[no_contact] = "no_contact"
  reason[non_finite] = "non_finite"
  return RowReasons(
    reason=reason.astype(str),
    shortest_slide=np.where(non_finite, np.nan, shortest),
    angle_observed=angle_observed,
  )
