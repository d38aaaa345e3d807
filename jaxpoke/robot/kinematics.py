"""Batched forward kinematics of the tool tip in numpy (many configurations at once).

Pinocchio is fast per call but has a Python round trip per configuration; the
workspace map and multi-seed IK evaluate thousands of configurations per step,
so the chain is rebuilt here from pinocchio's joint placements (panda.xml is the
only source) and evaluated with einsum. Tested against pinocchio to 1e-12.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import numpy as np

from jaxpoke.robot.model import PANDA_XML, PandaModel, default_panda


@dataclasses.dataclass(frozen=True)
class Chain:
  """Serial chain of 7 revolute z-axis joints.

  joint_rotations: (7, 3, 3), joint_translations: (7, 3) [m]: placement of
    joint i in the frame of joint i-1 (world for i = 0).
  tip_rotation: (3, 3), tip_translation: (3,) [m]: tool_tip site in joint 7's frame.
  """

  joint_rotations: np.ndarray
  joint_translations: np.ndarray
  tip_rotation: np.ndarray
  tip_translation: np.ndarray


def chain_from_model(panda: PandaModel) -> Chain:
  """Extracts the kinematic chain from a PandaModel (checks every joint is RZ)."""
  model = panda.pin_model
  rotations, translations = [], []
  for j in range(1, model.njoints):
    if model.joints[j].shortname() not in ("JointModelRZ",):
      raise ValueError(f"joint {j} is {model.joints[j].shortname()}, expected JointModelRZ")
    rotations.append(np.array(model.jointPlacements[j].rotation))
    translations.append(np.array(model.jointPlacements[j].translation))
  frame = model.frames[panda.tool_frame]
  if frame.parentJoint != model.njoints - 1:
    raise ValueError("tool_tip must be attached to the last joint's body")
  return Chain(
    np.stack(rotations),
    np.stack(translations),
    np.array(frame.placement.rotation),
    np.array(frame.placement.translation),
  )


@functools.lru_cache(maxsize=1)
def default_chain() -> Chain:
  """The chain of the cached default Panda."""
  return chain_from_model(default_panda())


def tool_kinematics(q: np.ndarray, chain: Chain | None = None):
  """Tool-tip position, tool axis and their Jacobians for a batch of configurations.

  q: (N, 7) [rad].
  Returns (tip, axis, jac_pos, jac_axis, origins):
    tip: (N, 3) [m] world position of the tool_tip site,
    axis: (N, 3) unit tool axis (site z axis, pointing out of the tip),
    jac_pos: (N, 3, 7) [m/rad] d tip / d q,
    jac_axis: (N, 3, 7) [1/rad] d axis / d q,
    origins: (N, 7, 3) [m] world joint origins (for clearance checks).
  """
  chain = default_chain() if chain is None else chain
  q = np.asarray(q, dtype=float)
  n = q.shape[0]
  rot = np.broadcast_to(np.eye(3), (n, 3, 3))
  pos = np.zeros((n, 3))
  axes = np.empty((n, 7, 3))
  origins = np.empty((n, 7, 3))
  c, s = np.cos(q), np.sin(q)
  for i in range(7):
    pos = pos + rot @ chain.joint_translations[i]
    rot = rot @ chain.joint_rotations[i]
    origins[:, i] = pos
    axes[:, i] = rot[:, :, 2]  # joint axis is the local z, unchanged by Rz(q_i)
    # rot @ Rz(q_i): mix the first two columns.
    col0 = rot[:, :, 0] * c[:, i, None] + rot[:, :, 1] * s[:, i, None]
    col1 = -rot[:, :, 0] * s[:, i, None] + rot[:, :, 1] * c[:, i, None]
    rot = np.stack([col0, col1, rot[:, :, 2]], axis=-1)
  tip = pos + rot @ chain.tip_translation
  axis = rot @ chain.tip_rotation[:, 2]
  jac_pos = np.cross(axes, tip[:, None, :] - origins).transpose(0, 2, 1)
  jac_axis = np.cross(axes, axis[:, None, :]).transpose(0, 2, 1)
  return tip, axis, jac_pos, jac_axis, origins


def joint_frames(q: np.ndarray, chain: Chain | None = None):
  """World placements of the 7 joint frames (after each joint's rotation).

  q: (N, 7) [rad]. Returns (rotations (N, 7, 3, 3), origins (N, 7, 3) [m]);
  frame i is pinocchio's joint i + 1 (oMi), so a point p in that frame is at
  origins[:, i] + rotations[:, i] @ p.
  """
  chain = default_chain() if chain is None else chain
  q = np.asarray(q, dtype=float)
  n = q.shape[0]
  rot = np.broadcast_to(np.eye(3), (n, 3, 3))
  pos = np.zeros((n, 3))
  rotations = np.empty((n, 7, 3, 3))
  origins = np.empty((n, 7, 3))
  c, s = np.cos(q), np.sin(q)
  for i in range(7):
    pos = pos + rot @ chain.joint_translations[i]
    rot = rot @ chain.joint_rotations[i]
    col0 = rot[:, :, 0] * c[:, i, None] + rot[:, :, 1] * s[:, i, None]
    col1 = -rot[:, :, 0] * s[:, i, None] + rot[:, :, 1] * c[:, i, None]
    rot = np.stack([col0, col1, rot[:, :, 2]], axis=-1)
    rotations[:, i], origins[:, i] = rot, pos
  return rotations, origins


class Capsules(NamedTuple):
  """The arm's collision geoms as capsules in their joint's frame (spheres: a = b).

  joint: (G,) int, frame index i of `joint_frames` (pinocchio joint i + 1);
  a, b: (G, 3) [m] segment ends in that frame; radius: (G,) [m]; names: geom names.
  """

  joint: np.ndarray
  a: np.ndarray
  b: np.ndarray
  radius: np.ndarray
  names: tuple


@functools.lru_cache(maxsize=1)
def arm_capsules() -> Capsules:
  """Every collision geom of links 1-7 and the tool in models/panda.xml.

  Read from MuJoCo at q = 0 and moved into the frame of the joint that
  carries it, so `joint_frames` places them for any q without MuJoCo.
  """
  # MuJoCo loads only for this one-off read of the geoms (cached); kinematics is numpy.
  import mujoco

  m = mujoco.MjModel.from_xml_path(str(PANDA_XML))
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  rotations, origins = joint_frames(np.zeros((1, 7)))
  joint_of_body = {}
  for body in range(1, m.nbody):
    jnt = m.body_jntadr[body]
    joint_of_body[body] = (
      int(m.jnt_qposadr[jnt]) if jnt >= 0 else joint_of_body.get(int(m.body_parentid[body]))
    )
  joint, a, b, radius, names = [], [], [], [], []
  for g in range(m.ngeom):
    i = joint_of_body.get(int(m.geom_bodyid[g]))
    if i is None or m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
      continue  # the base (link0) or a visual geom
    kind = m.geom_type[g]
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
      half = 0.0
    elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
      half = float(m.geom_size[g, 1])
    else:
      raise ValueError(f"geom {m.geom(g).name}: only spheres and capsules are supported")
    centre, axis = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)[:, 2]
    to_joint = lambda p: rotations[0, i].T @ (p - origins[0, i])
    joint.append(i)
    a.append(to_joint(centre - half * axis))
    b.append(to_joint(centre + half * axis))
    radius.append(float(m.geom_size[g, 0]))
    names.append(m.geom(g).name)
  return Capsules(np.array(joint), np.array(a), np.array(b), np.array(radius), tuple(names))


def capsule_heights(q: np.ndarray, capsules: Capsules | None = None) -> np.ndarray:
  """(N, G) [m] height above z = 0 of each capsule's lowest surface point."""
  capsules = arm_capsules() if capsules is None else capsules
  rotations, origins = joint_frames(np.atleast_2d(q))
  rot = rotations[:, capsules.joint]  # (N, G, 3, 3)
  z_a = origins[:, capsules.joint, 2] + np.einsum("ngj,gj->ng", rot[:, :, 2], capsules.a)
  z_b = origins[:, capsules.joint, 2] + np.einsum("ngj,gj->ng", rot[:, :, 2], capsules.b)
  return np.minimum(z_a, z_b) - capsules.radius


class Spheres(NamedTuple):
  """Spheres covering the capsules of `arm_capsules`, in their joint's frame.

  joint: (S,) frame index; offset: (S, 3) [m]; radius: (S,) [m]; geom: (S,)
  index into the capsules' names. Centres are spaced at most one radius
  apart along each capsule, so the union misses its surface by at most
  0.14 radius.
  """

  joint: np.ndarray
  offset: np.ndarray
  radius: np.ndarray
  geom: np.ndarray


@functools.lru_cache(maxsize=1)
def arm_spheres() -> Spheres:
  """Spheres along every capsule of `arm_capsules()`."""
  capsules = arm_capsules()
  joint, offset, radius, geom = [], [], [], []
  for g in range(len(capsules.names)):
    length = float(np.linalg.norm(capsules.b[g] - capsules.a[g]))
    n = int(np.ceil(length / capsules.radius[g])) + 1 if length > 0 else 1
    for t in np.linspace(0.0, 1.0, n):
      joint.append(capsules.joint[g])
      offset.append(capsules.a[g] + t * (capsules.b[g] - capsules.a[g]))
      radius.append(capsules.radius[g])
      geom.append(g)
  return Spheres(np.array(joint), np.array(offset), np.array(radius), np.array(geom))


def sphere_centres(q: np.ndarray, spheres: Spheres | None = None) -> np.ndarray:
  """(N, S, 3) [m] world centres of `spheres` (default `arm_spheres()`) for q (N, 7)."""
  spheres = arm_spheres() if spheres is None else spheres
  rotations, origins = joint_frames(np.atleast_2d(q))
  return origins[:, spheres.joint] + np.einsum(
    "nsij,sj->nsi", rotations[:, spheres.joint], spheres.offset
  )
