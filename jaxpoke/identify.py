"""Friction identification from logged pokes: closed forms, batch fits, online updates.

Three layers, cheapest first:

- The paper's closed forms (numpy, host side): eq. (32) mu_d from the initial
  speed and the distance travelled, eq. (33) e_r from the object's speed after
  and the tool's speed before impact, and the table's static friction from the
  force at slip onset, mu_s = |f| / (m g).
- `identify(obj_guess, log, ...)`: a robust Levenberg-Marquardt fit of the rest
  poses predicted by the coupled friction model to the logged ones, over
  theta = (log mu_d, log s, log(1 + e_r), com_offset). s is the "support
  spread": support_points -> s * support_points about the CoM (s = 1 the
  nominal layout), which sets C_f = mu_d m g s friction_arm. Huber or Cauchy
  loss on residuals scaled by the pose noise, outliers flagged
  (|r| > k robust scales) and dropped for a refit, standard errors from the
  Gauss-Newton (Fisher) information scaled by the residual variance, or
  from the per-row (sandwich) estimate where that is larger; intervals with
  Student-t quantiles (`Identification.interval`). Every parameter stays
  inside physical `Bounds`; a fit that ends on one, rejects most of the
  rows that moved, or does not converge comes back `valid=False` with the
  reason. `identify_batch` fits many objects in one jit-compiled vmapped
  call, from a list of logs or from one log and an object table.
- `online_identifier(...)`: optax-style init/update over an `OnlineState`.

Why Levenberg-Marquardt and not a first-order optax optimiser: this is a
least-squares fit of 2-5 parameters whose every residual costs a coupled slide
(60 RK4 steps); LM converges in ~4 iterations and yields the Fisher
information for the errors, where Adam needs hundreds of evaluations.
`identify(..., solver="lbfgs")` runs optax.lbfgs for comparison.

The scaling law of Coulomb friction gives slide(mu_d, a * twist) =
slide(mu_d / a^2, twist) exactly. Two consequences: (1) the Jacobian columns
of mu_d and e_r come from one tangent (the twist scale), so fitting
(mu_d, s, e_r) costs two tangents; (2) rest poses of pokes logged with tool
velocities alone identify (1 + e_r)^2 / mu_d, never mu_d and e_r apart:
`identify` then fits and reports that combination
(`Identification.combination`, with what would separate them).

Rows: a row with a measured impulse uses it (e_r does not enter); a row with
only a tool velocity uses impulse = delivered_impulse(|V|, m, lambda, e_r)
along V (eq. 15). Rows are left out for a reason (`flags`: non_finite,
no_contact, missed, outlier; `Identification.row_flags`): a row is missed
when it moved far less than its logged hit moves the object at any friction
inside the bounds, so the threshold scales with the poke.
"""

from jaxpoke.identification.api import identify, identify_batch
from jaxpoke.identification.result import Combination, Identification
from jaxpoke.identification.bounds import DEFAULT_BOUNDS, Bounds
from jaxpoke.identification.closed_form import (IdentificationError, closed_form_estimates,
                                                mu_d_closed_form, restitution_closed_form,
                                                slip_onset_time, static_friction_from_force)
from jaxpoke.identification.data import DEFAULT_POSE_NOISE, PARAMETERS, FitData
from jaxpoke.identification.flags import REASONS, MissedRule
from jaxpoke.identification.model import LOSSES, FitConfig, fitted_object
from jaxpoke.identification.online import (OnlineIdentifier, OnlineState, Poke,
                                           online_identifier, poke_from_log)
from jaxpoke.identification.solver import FitResult, fit_theta
from jaxpoke.identification.straight_hits import straight_hit_log

__all__ = [
    "Bounds", "Combination", "DEFAULT_BOUNDS", "MissedRule", "REASONS",
    "DEFAULT_POSE_NOISE", "FitConfig", "FitData", "FitResult", "Identification",
    "IdentificationError", "LOSSES", "OnlineIdentifier", "OnlineState", "PARAMETERS", "Poke",
    "closed_form_estimates", "fit_theta", "fitted_object", "identify", "identify_batch",
    "mu_d_closed_form", "online_identifier", "poke_from_log", "restitution_closed_form",
    "slip_onset_time", "static_friction_from_force", "straight_hit_log",
]
