"""Batched forward kinematics of the tool tip in numpy (many configurations at once).

Pinocchio is fast per call but has a Python round trip per configuration; the
workspace map and multi-seed IK evaluate thousands of configurations per step,
so the chain is rebuilt here from pinocchio's joint placements (panda.xml is the
only source) and evaluated with einsum. Tested against pinocchio to 1e-12.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from jaxpoke.robot.model import PandaModel, default_panda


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
