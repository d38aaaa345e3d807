"""Robot side of jaxpoke: Panda model, impact dynamics, poking limits, IK, Ruckig trajectories.

numpy + pinocchio + ruckig (no JAX). The poking-workspace constraint the planner
uses lives in jaxpoke.workspace; workspace_map builds it from this package.
"""

from jaxpoke.robot.dynamics import (directional_mass, effective_mass, impulse_from_speed,
                                    joint_velocity_jump, mass_matrix, pre_impact_speed,
                                    tool_pose, torque_jump, translational_jacobian)
from jaxpoke.robot.feasibility import PokeFeasibility, PokeMotion, check_poke, plan_poke_motion
from jaxpoke.robot.ik import IKSolution, poking_ik
from jaxpoke.robot.limits import ImpulseLimit, impulse_limit, max_pokable_mass, slide_distance
from jaxpoke.robot.model import (DDDQ_MAX, DDQ_MAX, DQ_MAX, DTAU_MAX, LIMIT_SAFETY, PANDA_XML,
                                 Q_HOME, Q_MAX, Q_MIN, SCENE_XML, TAU_MAX, PandaModel,
                                 default_panda, load_mujoco, load_panda, validate_q)
from jaxpoke.robot.trajectory import (JointLimits, JointState, SampledTrajectory, Segment,
                                      plan_brake, plan_segment, planning_limits, sample,
                                      transition_points)
from jaxpoke.robot.workspace_map import WorkspaceMaps, radial_solutions, workspace_maps

__all__ = [name for name in dir() if not name.startswith("_") and name not in ("dynamics", "feasibility", "ik", "limits", "model", "trajectory", "workspace_map", "kinematics")]
