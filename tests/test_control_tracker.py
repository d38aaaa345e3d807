"""QPTracker.command: its model terms, and the exact path against OSQP alone, tick by tick."""

import numpy as np
import pinocchio as pin

from jaxpoke import TABLE_I
from jaxpoke.control import Obstacle, QPTracker, Reference, object_geometry
from jaxpoke.robot import Q_HOME, mass_matrix, tool_pose

# [rad/s^2] OSQP at the tracker's eps 1e-4 against the exact optimum: up to
# ~0.1 on the episode's ticks (experiments/bench_tracker.py replays).
_OSQP_TOL = 0.2
# [N m] Rounding only.
_EXACT_TOL = 1e-9


def _ticks(rng, n):
  """(q, dq, reference) near the home pose, references pulling at the limits now and then."""
  for k in range(n):
    q = Q_HOME + rng.normal(0.0, 0.2, 7)
    dq = rng.normal(0.0, 0.3, 7)
    pull = (0.1, 1.0, 20.0)[k % 3]
    yield q, dq, Reference(q + rng.normal(0, 0.01, 7), dq, rng.normal(0.0, pull, 7))


def test_torque_is_mass_matrix_times_command_plus_bias():
  tracker = QPTracker()
  model, data = tracker.model, tracker.model.createData()
  for q, dq, reference in _ticks(np.random.default_rng(0), 20):
    cmd = tracker.command(q, dq, reference)
    bias = pin.nonLinearEffects(model, data, q, dq)
    assert not cmd.clipped
    np.testing.assert_allclose(cmd.tau, mass_matrix(q) @ cmd.ddq + bias, atol=_EXACT_TOL)


def test_exact_path_tracker_matches_osqp_tracker():
  exact, osqp_only = QPTracker(), QPTracker(projection=False)
  geometry = object_geometry(TABLE_I["box1"])
  methods = set()
  for q, dq, reference in _ticks(np.random.default_rng(1), 60):
    tip = tool_pose(q).position
    obstacle = Obstacle(geometry, np.array([tip[0] + 0.12, tip[1], 0.0]))
    a = exact.command(q, dq, reference, obstacle)
    b = osqp_only.command(q, dq, reference, obstacle)
    methods.add(a.method)
    assert a.relaxed == b.relaxed and b.method == "osqp"
    np.testing.assert_allclose(a.ddq, b.ddq, atol=_OSQP_TOL)
    np.testing.assert_array_equal(a.min_distance, b.min_distance)
    # Same state for the next tick: the last command is what the rows depend on.
    exact.prev_ddq, exact.prev_tau = b.ddq, b.tau
  assert {"box", "one_row"} <= methods, methods
