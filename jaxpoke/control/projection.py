"""Exact solutions of the tracking QP without OSQP, when at most one matrix row binds.

The tracking QP (jaxpoke.control.qp) is a projection:

    minimise 0.5 |x - x_des|^2  s.t.  lo <= x <= hi (box),  lower <= G x <= upper (rows),

with x: (7,), G: (R, 7) the torque, torque-rate and collision rows. Its
optimum is unique, and the optimum of any relaxation that happens to satisfy
the dropped constraints is it. Two relaxations are solved exactly here:

- the box alone: x = clip(x_des, lo, hi) (the problem is separable);
- the box and one row g^T x = b, b the bound that clip(x_des) breaks: by the
  KKT conditions x(lam) = clip(x_des + lam g, lo, hi), and
  phi(lam) = g^T x(lam) is non-decreasing and piecewise linear with its kinks
  where a coordinate reaches lo or hi, so lam follows from phi's values at
  those 14 kinks by linear interpolation.

A candidate is accepted only if it meets every row (and its own row's bound)
to `FEASIBILITY_TOL`: then it satisfies the QP's KKT conditions and is the
optimum. If some broken row cannot be met anywhere in the box (its range
over the box, phi's range, misses b by more than `INFEASIBLE_MARGIN`), the QP
is certified infeasible.
Otherwise the answer is "unknown" and the caller asks OSQP.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# [row units: N m, rad/s^2] Rounding of G x (|G x| < 1e3, float64) is ~1e-13;
# anything below this counts as meeting a bound exactly.
FEASIBILITY_TOL = 1e-9
# [row units] A row is certified unreachable only if it misses by more than
# OSQP's tolerances (eps 1e-4), so that OSQP would not have called it solved.
INFEASIBLE_MARGIN = 1e-3

OPTIMAL, INFEASIBLE, UNKNOWN = "optimal", "infeasible", "unknown"


class Projection(NamedTuple):
  """status: OPTIMAL, INFEASIBLE or UNKNOWN; x: (7,) the optimum (OPTIMAL only,
  else None); method: "box" or "one_row" (how the optimum was found, else "");
  unreachable: indices of the rows that cannot be met in the box (INFEASIBLE only)."""

  status: str
  x: np.ndarray | None
  method: str
  unreachable: np.ndarray | None = None


def project(x_des, lo, hi, rows, lower, upper) -> Projection:
  """The exact optimum of min |x - x_des|^2 s.t. lo <= x <= hi, lower <= rows x <= upper.

  x_des, lo, hi: (7,) with lo <= hi; rows: (R, 7); lower, upper: (R,)
  (+-inf for rows not enforced). See the module docstring for when it decides.
  """
  x = np.minimum(np.maximum(x_des, lo), hi)
  g_x = rows.dot(x)  # ndarray.dot: ~1 us faster than @ for (R, 7) @ (7,)
  below, above = lower - g_x, g_x - upper
  broken = np.maximum(below, above) > FEASIBILITY_TOL
  if not np.count_nonzero(broken):  # count_nonzero: the cheapest test on a small array
    return Projection(OPTIMAL, x, "box")
  broken = np.nonzero(broken)[0]
  return _one_row(x_des, lo, hi, rows, lower, upper, broken, below[broken] > 0.0)


def _one_row(x_des, lo, hi, rows, lower, upper, broken, below) -> Projection:
  """project's second relaxation, for every broken row at once (k of them).

  below: (k,) whether each broken row is below its lower bound (else above its upper).
  Written for few numpy calls (each costs ~2 us here, whatever its size).
  """
  g = rows[broken]  # (k, 7)
  target = np.where(below, lower[broken], upper[broken])
  # g's range over the box (phi's range below, cheaper): a target beyond it cannot be met.
  at_lo, at_hi = g * lo, g * hi
  reach_lo = np.minimum(at_lo, at_hi).sum(1)
  reach_hi = np.maximum(at_lo, at_hi).sum(1)
  miss = np.maximum(reach_lo - target, target - reach_hi)
  if miss.max() > INFEASIBLE_MARGIN:
    return Projection(INFEASIBLE, None, "", broken[miss > INFEASIBLE_MARGIN])
  # Kinks of phi for each broken row: lam where x_des_j + lam g_j hits lo_j or
  # hi_j. Zero entries of g get harmless extra kinks (phi is linear across them).
  to_ends = np.concatenate((lo, hi)).reshape(2, -1) - x_des  # (2, 7); np.stack is slower
  kinks = (to_ends[None] / np.where(g == 0.0, 1.0, g)[:, None, :]).reshape(len(g), -1)
  kinks.sort(axis=1)
  at_kinks = x_des + kinks[:, :, None] * g[:, None, :]  # (k, 14, 7)
  np.minimum(np.maximum(at_kinks, lo, out=at_kinks), hi, out=at_kinks)
  # phi is non-decreasing; the running max removes rounding wiggles so that
  # the kinks below the target are a prefix.
  phi = np.maximum.accumulate(np.matmul(at_kinks, g[:, :, None])[:, :, 0], axis=1)
  k = np.arange(len(g))
  upper_kink = np.minimum((phi < target[:, None]).sum(1), kinks.shape[1] - 1)
  lower_kink = np.maximum(upper_kink - 1, 0)
  phi_lo, kink_lo = phi[k, lower_kink], kinks[k, lower_kink]
  # Linear between the two kinks; where phi is flat there x(lam) is the same for any lam.
  share = (target - phi_lo) / np.maximum(phi[k, upper_kink] - phi_lo, 1e-200)
  lam = kink_lo + np.minimum(np.maximum(share, 0.0), 1.0) * (kinks[k, upper_kink] - kink_lo)
  candidates = np.minimum(np.maximum(x_des + lam[:, None] * g, lo), hi)  # (k, 7)
  g_c = candidates.dot(rows.T)  # (k, R)
  miss = np.maximum(lower - g_c, g_c - upper).max(1)  # worst row of each candidate
  on_bound = np.abs(g_c[k, broken] - target)
  good = np.nonzero(np.maximum(miss, on_bound) <= FEASIBILITY_TOL)[0]
  if len(good):
    return Projection(OPTIMAL, candidates[good[0]], "one_row")
  return Projection(UNKNOWN, None, "")
