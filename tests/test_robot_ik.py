"""Poking-aware IK: accuracy checked with MuJoCo's forward kinematics, ranking, errors."""

import mujoco
import numpy as np
import pytest

from jaxpoke.robot.ik import poking_ik, rank_key
from jaxpoke.robot.model import DQ_MAX, LIMIT_SAFETY, PANDA_XML, Q_MAX, Q_MIN

_POSITION_TOLERANCE = 1e-3  # [m]
_AXIS_TOLERANCE = np.deg2rad(1.0)  # [rad]

_POKES = [
  ((0.5, 0.1, 0.1), (1.0, 0.0)),
  ((0.4, 0.3, 0.1), (0.0, 1.0)),
  ((0.7, -0.2, 0.06), (1.0, -1.0)),
  ((0.45, -0.35, 0.12), (-0.3, -1.0)),
]


@pytest.mark.parametrize("point, direction", _POKES)
def test_solutions_reach_point_and_axis_in_mujoco(point, direction):
  m = mujoco.MjModel.from_xml_path(str(PANDA_XML))
  d = mujoco.MjData(m)
  site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool_tip")
  u = np.array([*direction, 0.0]) / np.linalg.norm(direction)
  solutions = poking_ik(point, direction, impulse=0.3, object_mass=0.9, restitution=0.5)
  assert solutions
  for sol in solutions:
    assert np.all(sol.q >= Q_MIN) and np.all(sol.q <= Q_MAX)
    d.qpos[:] = sol.q
    mujoco.mj_kinematics(m, d)
    assert np.linalg.norm(d.site_xpos[site] - point) <= _POSITION_TOLERANCE
    axis = d.site_xmat[site].reshape(3, 3)[:, 2]
    assert np.arccos(np.clip(axis @ u, -1, 1)) <= _AXIS_TOLERANCE
    assert sol.position_error <= _POSITION_TOLERANCE and sol.axis_error <= _AXIS_TOLERANCE
    assert sol.directional_mass > 0
    if sol.velocity_feasible:
      assert np.all(np.abs(sol.joint_velocity) <= LIMIT_SAFETY * DQ_MAX + 1e-9)
  # Deduplicated and ranked.
  qs = np.array([s.q for s in solutions])
  for i in range(len(qs)):
    for j in range(i):
      assert np.max(np.abs(qs[i] - qs[j])) > 0.05
  keys = [rank_key(s) for s in solutions]
  assert keys == sorted(keys)


def test_large_impulse_is_flagged_infeasible():
  solutions = poking_ik((0.5, 0.0, 0.1), (1.0, 0.0), impulse=20.0, object_mass=0.9)
  assert not any(s.velocity_feasible for s in solutions)


@pytest.mark.parametrize(
  "point, direction, message",
  [
    ((1.6, 0.0, 0.1), (1.0, 0.0), "unreachable"),
    ((0.5, 0.0, 0.1), (0.0, 0.0), "horizontal"),
    ((0.5, 0.0, 0.1), (1.0, 0.0, 0.5), "horizontal"),
    ((0.5, np.nan, 0.1), (1.0, 0.0), "finite"),
    ((0.5, 0.0), (1.0, 0.0), "shape"),
  ],
)
def test_bad_requests_raise(point, direction, message):
  with pytest.raises(ValueError, match=message):
    poking_ik(point, direction, num_random_seeds=4, iterations=40)
