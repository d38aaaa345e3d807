"""panda.xml in pinocchio against MuJoCo, and the limits tables against the MJCF."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from jaxpoke.robot import dynamics
from jaxpoke.robot.feasibility import table_clearance
from jaxpoke.robot.kinematics import arm_capsules, capsule_heights, joint_frames, tool_kinematics
from jaxpoke.robot.model import (
  DQ_MAX,
  PANDA_XML,
  Q_MAX,
  Q_MIN,
  SCENE_XML,
  TAU_MAX,
  default_panda,
  validate_q,
)

_TOLERANCE = 1e-8  # pinocchio vs MuJoCo, mass matrix [kg m^2] and Jacobian [m/rad]
_BATCH_TOLERANCE = 1e-10  # numpy batched kinematics vs pinocchio


@pytest.fixture(scope="module")
def mj():
  m = mujoco.MjModel.from_xml_path(str(PANDA_XML))
  return m, mujoco.MjData(m)


def _random_q(n, seed=0):
  return np.random.default_rng(seed).uniform(Q_MIN, Q_MAX, size=(n, 7))


def test_mass_matrix_and_jacobian_match_mujoco(mj):
  m, d = mj
  site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool_tip")
  for q in _random_q(20):
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    full = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, full)
    jacp, jacr = np.zeros((3, 7)), np.zeros((3, 7))
    mujoco.mj_jacSite(m, d, jacp, jacr, site)
    np.testing.assert_allclose(dynamics.mass_matrix(q), full, atol=_TOLERANCE)
    jac = dynamics.tool_jacobian(q)
    np.testing.assert_allclose(jac[:3], jacp, atol=_TOLERANCE)
    np.testing.assert_allclose(jac[3:], jacr, atol=_TOLERANCE)
    np.testing.assert_allclose(dynamics.tool_pose(q).position, d.site_xpos[site], atol=_TOLERANCE)


def test_batched_kinematics_matches_pinocchio():
  q = _random_q(10, seed=1)
  tip, axis, jac_pos, jac_axis, _ = tool_kinematics(q)
  for k in range(len(q)):
    pose = dynamics.tool_pose(q[k])
    jac = dynamics.tool_jacobian(q[k])
    np.testing.assert_allclose(tip[k], pose.position, atol=_BATCH_TOLERANCE)
    np.testing.assert_allclose(axis[k], pose.axis, atol=_BATCH_TOLERANCE)
    np.testing.assert_allclose(jac_pos[k], jac[:3], atol=_BATCH_TOLERANCE)
    np.testing.assert_allclose(jac_axis[k], np.cross(jac[3:].T, pose.axis).T, atol=_BATCH_TOLERANCE)


def test_joint_frames_match_pinocchio():
  panda = default_panda()
  q = _random_q(10, seed=2)
  rotations, origins = joint_frames(q)
  for k in range(len(q)):
    pin.forwardKinematics(panda.pin_model, panda.pin_data, q[k])
    for i in range(7):
      placement = panda.pin_data.oMi[i + 1]
      np.testing.assert_allclose(origins[k, i], placement.translation, atol=_BATCH_TOLERANCE)
      np.testing.assert_allclose(rotations[k, i], placement.rotation, atol=_BATCH_TOLERANCE)


def test_capsule_heights_match_mujoco_geoms(mj):
  m, d = mj
  capsules = arm_capsules()
  assert "link5_wrist_col" in capsules.names and "tool_tip_col" in capsules.names
  q = _random_q(10, seed=3)
  heights = capsule_heights(q)
  for k in range(len(q)):
    d.qpos[:] = q[k]
    mujoco.mj_kinematics(m, d)
    for g, name in enumerate(capsules.names):
      geom = m.geom(name).id
      half = m.geom_size[geom, 1] if m.geom_type[geom] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0
      axis_z = d.geom_xmat[geom].reshape(3, 3)[2, 2]
      lowest = d.geom_xpos[geom, 2] - abs(half * axis_z) - m.geom_size[geom, 0]
      assert heights[k, g] == pytest.approx(lowest, abs=_BATCH_TOLERANCE), name
  np.testing.assert_allclose(table_clearance(q), heights.min(axis=1))


def test_limits_match_the_mjcf(mj):
  m, _ = mj
  np.testing.assert_allclose(m.jnt_range[:, 0], Q_MIN)
  np.testing.assert_allclose(m.jnt_range[:, 1], Q_MAX)
  np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], TAU_MAX)
  np.testing.assert_allclose(m.numeric("dq_max").data, DQ_MAX)
  assert np.all(m.jnt_limited == 1) and np.all(m.dof_damping == 0)
  panda = default_panda()
  np.testing.assert_allclose(panda.pin_model.lowerPositionLimit, Q_MIN)
  # Primitive collision geoms only.
  allowed = {
    int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_BOX),
  }
  assert {int(t) for t in m.geom_type} <= allowed


def test_scene_loads_with_box_and_elliptic_cone():
  m = mujoco.MjModel.from_xml_path(str(SCENE_XML))
  assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
  assert m.opt.timestep == pytest.approx(0.001)
  box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box")
  assert m.body_mass[box] == pytest.approx(0.21)
  geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "box_geom")
  np.testing.assert_allclose(2 * m.geom_size[geom], [0.237, 0.199, 0.102])
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  assert d.xpos[box][2] == pytest.approx(0.051)


@pytest.mark.parametrize(
  "bad, message",
  [
    (np.zeros(6), "shape"),
    (np.full(7, np.nan), "finite"),
    (np.array([0, 0, 0, 0.5, 0, 1, 0]), "outside joint 4"),
  ],
)
def test_validate_q_errors(bad, message):
  with pytest.raises(ValueError, match=message):
    validate_q(bad)
