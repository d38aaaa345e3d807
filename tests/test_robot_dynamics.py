"""Effective mass, impact relations (eqs. 10, 15, 17, 20) and a MuJoCo strike."""

import mujoco
import numpy as np
import pytest

from jaxpoke.robot import dynamics, limits
from jaxpoke.robot.ik import poking_ik
from jaxpoke.robot.model import PANDA_XML, Q_MAX, Q_MIN, SCENE_XML, TAU_MAX

_TOLERANCE = 1e-8  # Lambda [kg] against MuJoCo's J and M
_IMPACT_TOLERANCE = 0.10  # relative error of the predicted box speed after a strike


def _random_q(n, seed=0):
  return np.random.default_rng(seed).uniform(Q_MIN, Q_MAX, size=(n, 7))


def test_effective_mass_matches_mujoco():
  m = mujoco.MjModel.from_xml_path(str(PANDA_XML))
  d = mujoco.MjData(m)
  site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool_tip")
  for q in _random_q(10, seed=3):
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    full = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, full)
    jacp = np.zeros((3, 7))
    mujoco.mj_jacSite(m, d, jacp, None, site)
    reference = np.linalg.inv(jacp @ np.linalg.inv(full) @ jacp.T)
    lam = dynamics.effective_mass(q)
    np.testing.assert_allclose(lam, reference, rtol=_TOLERANCE, atol=_TOLERANCE)
    u = np.array([0.6, 0.8, 0.0])
    assert dynamics.directional_mass(q, u) == pytest.approx(u @ reference @ u, rel=1e-10)


def test_impact_relations_are_consistent():
  q = _random_q(1, seed=4)[0]
  u = np.array([1.0, 0.0, 0.0])
  lam = dynamics.directional_mass(q, u)
  speed = dynamics.pre_impact_speed(0.4, 0.9, lam, 0.5)
  assert dynamics.impulse_from_speed(speed, 0.9, lam, 0.5) == pytest.approx(0.4)
  # Eq. (15) in closed form.
  assert speed == pytest.approx(0.4 / 1.5 * (0.9 + lam) / (lam * 0.9))
  # Eq. (10)-(11): J dq = Lambda^-1 iota.
  iota = np.array([0.3, -0.2, 0.1])
  jump = dynamics.joint_velocity_jump(q, iota)
  np.testing.assert_allclose(
    dynamics.translational_jacobian(q) @ jump,
    np.linalg.solve(dynamics.effective_mass(q), iota),
    atol=1e-10,
  )
  np.testing.assert_allclose(
    dynamics.torque_jump(q, iota), dynamics.translational_jacobian(q).T @ iota
  )


def test_impulse_limit_and_max_mass():
  q = poking_ik((0.5, 0.0, 0.1), (1.0, 0.0))[0].q
  u = np.array([1.0, 0.0, 0.0])
  lim = limits.impulse_limit(q, u, 0.9, 0.5)
  qdot = lim.joint_velocity_per_speed * lim.max_speed
  assert np.all(np.abs(qdot) <= limits.LIMIT_SAFETY * limits.DQ_MAX + 1e-9)
  assert lim.max_speed <= limits.LIMIT_SAFETY * limits.CARTESIAN_SPEED_MAX + 1e-12
  lever = np.abs(dynamics.translational_jacobian(q).T @ u)
  m_max = limits.max_pokable_mass(q, u, 0.3)
  assert m_max == pytest.approx(np.min(TAU_MAX / (9.81 * 0.3 * lever)))
  with pytest.raises(ValueError, match="restitution"):
    dynamics.pre_impact_speed(0.3, 0.9, 4.0, 1.5)
  with pytest.raises(ValueError, match="object_mass"):
    dynamics.pre_impact_speed(0.3, -1.0, 4.0, 0.5)


def _strike(speed):
  """Coasts the tool (gravity and Coriolis compensated) into the resting box at `speed`.

  Returns (measured V^- [m/s], lambda at contact [kg], box speed after [m/s]).
  Friction is made tiny so that only the impact law is measured, and only the
  tool tip collides (the links would graze the table at this tool height).
  """
  m = mujoco.MjModel.from_xml_path(str(SCENE_XML))
  m.opt.timestep = 2e-4
  d = mujoco.MjData(m)
  tip_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "tool_tip_col")
  box_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "box_geom")
  table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
  for g in range(m.ngeom):
    if m.geom_bodyid[g] != m.geom_bodyid[box_geom] and g not in (tip_geom, table):
      m.geom_contype[g] = m.geom_conaffinity[g] = 0
  m.geom_friction[[box_geom, table, tip_geom], 0] = 1e-3
  m.jnt_limited[:7] = 0  # IK solutions may sit on a limit; the strike is about the impact only
  site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool_tip")
  z, x_contact = 0.051, 0.5  # tool-tip centre at the box's CoM height
  u = np.array([1.0, 0.0, 0.0])
  q0 = poking_ik((x_contact - 0.02, 0.0, z), u[:2])[0].q
  per_speed = np.linalg.pinv(dynamics.translational_jacobian(q0)) @ u
  d.qpos[:7] = q0
  d.qvel[:7] = per_speed * speed
  d.qpos[7:10] = [x_contact + 0.015 + 0.1185, 0.0, 0.051]
  d.qpos[10:14] = [1, 0, 0, 0]
  tool_speed, lam, box_speed = None, None, 0.0
  jacp = np.zeros((3, m.nv))
  contact_time = None
  while d.time < 0.5 and (contact_time is None or d.time < contact_time + 0.06):
    mujoco.mj_forward(m, d)
    d.qfrc_applied[:7] = d.qfrc_bias[:7]
    touching = any({c.geom1, c.geom2} == {tip_geom, box_geom} for c in d.contact[: d.ncon])
    if tool_speed is None and touching:
      mujoco.mj_jacSite(m, d, jacp, None, site)
      tool_speed = float(u @ jacp[:, :7] @ d.qvel[:7])
      lam = dynamics.directional_mass(d.qpos[:7].copy(), u)
      contact_time = d.time
    mujoco.mj_step(m, d)
    box_speed = max(box_speed, float(d.qvel[7]))
  assert tool_speed is not None, "the tool never touched the box"
  return tool_speed, lam, box_speed, float(m.body_mass[m.geom_bodyid[box_geom]])


def test_eq15_against_a_mujoco_strike():
  v1, lam1, c1, mass = _strike(0.3)
  restitution = (mass + lam1) / lam1 * c1 / v1 - 1.0  # eq. (33)
  assert 0.0 <= restitution <= 1.0
  # A different impulse: plan the speed with eq. (15), strike, compare the box speed.
  target_box_speed = 0.9
  lam = lam1
  planned_speed = dynamics.pre_impact_speed(target_box_speed * mass, mass, lam, restitution)
  v2, lam2, c2, _ = _strike(planned_speed)
  predicted = dynamics.impulse_from_speed(v2, mass, lam2, restitution) / mass
  assert c2 == pytest.approx(predicted, rel=_IMPACT_TOLERANCE)
  assert c2 == pytest.approx(target_box_speed, rel=_IMPACT_TOLERANCE)
