"""The QP tracker follows a Ruckig poke trajectory in MuJoCo (free space)."""

import numpy as np

from jaxpoke import TABLE_I
from jaxpoke.control import Reference, tracking_planning_limits
from jaxpoke.robot import JointState, Q_HOME, plan_poke_motion, tool_pose
from jaxpoke.sim.episode import EpisodeConfig, EpisodeSim

# Tool-tip position error at the planned impact time [m] (the brief's target).
_IMPACT_TOLERANCE = 1e-3


def test_tracks_poke_trajectory_to_impact():
    obj = TABLE_I["box1"]
    # The object far to the side: free-space tracking of a poke along +x.
    sim = EpisodeSim(obj, (0.55, 0.45, 0.0), EpisodeConfig(), np.random.default_rng(0))
    target = np.array([0.42, 0.0, 0.09])
    motion = plan_poke_motion(JointState(Q_HOME), tool_pose(Q_HOME).position[:2], target,
                              np.array([1.0, 0.0, 0.0]), 0.1, 0.21, 0.11, 0.31,
                              limits=tracking_planning_limits())
    traj = motion.trajectory
    k_impact = int(round(motion.impact_time / 1e-3))
    error = None
    for k in range(k_impact):
        sim.tick(Reference(traj.q[k], traj.dq[k], traj.ddq[k]))
    error = np.linalg.norm(sim.data.site("tool_tip").xpos - motion.waypoints["poke"])
    assert error <= _IMPACT_TOLERANCE, error
    assert sim.violations.position == 0 and sim.violations.torque == 0
    assert sim.violations.robot_table == 0
