"""execute_motion stops a poke whose tool falls behind its reference before the impact.

The arm is a stand-in that follows its reference exactly until it freezes; the
tool tip is the Panda's forward kinematics (pinocchio) at the arm's joints.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from jaxpoke.robot.dynamics import tool_pose
from jaxpoke.robot.model import Q_HOME
from jaxpoke.sim.execution import TRACKING_ABORT, execute_motion
from jaxpoke.sim.scene import DT

LABELS = ("launch", "poke", "strike", "brake")
BOUNDS = (0, 100, 300, 350, 400)  # tick where each segment begins, and the end
IMPACT_TICK = BOUNDS[3]


def _motion():
  """400 ticks turning joint 0 by 0.2 rad (the tool tip moves ~0.1 m)."""
  n = BOUNDS[-1]
  q = np.tile(Q_HOME, (n, 1))
  q[:, 0] += np.linspace(0.0, 0.2, n)
  segment = np.repeat(np.arange(len(LABELS)), np.diff(BOUNDS))
  trajectory = SimpleNamespace(t=np.arange(n) * DT, q=q, dq=np.zeros_like(q),
                               ddq=np.zeros_like(q), segment=segment)
  return SimpleNamespace(trajectory=trajectory, segments=[SimpleNamespace(label=s) for s in LABELS],
                         impact_time=IMPACT_TICK * DT,
                         # where a perfect tracker's tool is after the tick before the impact
                         waypoints={"poke": tool_pose(q[IMPACT_TICK - 1]).position})


class _Arm:
  """The parts of EpisodeSim that execute_motion uses; frozen from tick `freeze` on."""

  def __init__(self, freeze: int | None, start=None):
    self.freeze, self.k = freeze, 0
    self.q = np.array(Q_HOME if start is None else start, float)
    self.contact_times, self.object_qvel = [], 0
    self.tracker = SimpleNamespace(prev_ddq=np.zeros(7), prev_tau=np.zeros(7))
    self.data = SimpleNamespace(time=0.0, qpos=self.q, qvel=np.zeros(9), site=self._site)

  def _site(self, name):
    assert name == "tool_tip"
    return SimpleNamespace(xpos=tool_pose(self.q).position)

  def reset_contacts(self):
    self.contact_times = []

  def robot_state(self):
    return self.q.copy(), np.zeros(7)

  def tick(self, reference, exempt):
    if self.freeze is None or self.k < self.freeze:
      self.q[:] = reference.q
    self.k += 1
    self.data.time += DT


def test_a_tool_that_follows_its_reference_is_not_stopped():
  execution = execute_motion(_Arm(freeze=None), _motion())
  assert execution.abort == ""
  assert execution.impact_error < 1e-9  # at the planned impact, at the poke waypoint


def test_a_tool_that_falls_behind_in_the_poke_is_stopped_before_the_impact():
  arm, motion = _Arm(freeze=150), _motion()  # frozen in the poke segment, before the strike
  execution = execute_motion(arm, motion)
  assert "before the impact" in execution.abort
  assert np.isnan(execution.impact_error)  # stopped before the planned impact
  stopped = arm.k  # ticks run: the first whose lag exceeded TRACKING_ABORT
  lags = [np.linalg.norm(tool_pose(motion.trajectory.q[k]).position
                         - tool_pose(motion.trajectory.q[149]).position) for k in range(150, 400)]
  first_over = 150 + int(np.argmax(np.array(lags) > TRACKING_ABORT))
  assert stopped == first_over
  assert BOUNDS[1] < stopped < IMPACT_TICK


def test_a_tool_behind_when_the_poke_begins_is_stopped_at_once():
  start = Q_HOME.copy()
  start[0] -= 0.04  # tens of mm behind when the poke begins, within the transit's 0.1 rad
  arm = _Arm(freeze=0, start=start)
  execution = execute_motion(arm, _motion())
  assert "when the poke began" in execution.abort
  assert arm.k == BOUNDS[1]


@pytest.mark.parametrize("freeze", [IMPACT_TICK - 5, IMPACT_TICK + 10])
def test_a_lag_that_stays_small_or_comes_after_the_impact_is_not_stopped(freeze):
  # 5 ticks before the impact the tool falls < 10 mm behind; after it, the
  # tool has met the object and its lag is the contact's business.
  execution = execute_motion(_Arm(freeze=freeze), _motion())
  assert execution.abort == ""
