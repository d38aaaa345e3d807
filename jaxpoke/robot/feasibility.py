"""Whole-poke feasibility and planning: IK + directional mass + q_dot limits + Ruckig.

`check_poke` answers "can the robot deliver this impulse here, starting from its
current (possibly moving) state?" with a reason when not; `plan_poke_motion`
builds the full Sec. V-C chain (retract, avoid, launch, poke, brake) sampled at 1 kHz.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxpoke.robot import dynamics
from jaxpoke.robot.ik import IKSolution, horizontal_direction, poking_ik
from jaxpoke.robot.limits import max_pokable_mass
from jaxpoke.robot.model import LIMIT_SAFETY, validate_vector
from jaxpoke.robot.trajectory import (
    JointLimits,
    JointState,
    SampledTrajectory,
    Segment,
    launch_distance_for,
    plan_brake,
    plan_segment,
    planning_limits,
    sample,
    transition_points,
)
from jaxpoke.robot.workspace_map import cached_radial_solutions


class PokeFeasibility(NamedTuple):
    """feasible: bool; reason: '' when feasible, else what failed (str).

    solution: the IKSolution used (or the best one tried); approach: Segment from
    the current state to the poke state; brake: Segment from the post-impact
    state to rest; post_impact_velocity: (7,) [rad/s] q_dot after the jump (eq. 10).
    """

    feasible: bool
    reason: str
    solution: IKSolution | None = None
    approach: Segment | None = None
    brake: Segment | None = None
    post_impact_velocity: np.ndarray | None = None


def library_seeds(point, direction, count: int = 4) -> np.ndarray:
    """(<= count, 7) [rad] IK seeds from the cached radial solutions at the point's height."""
    z_cm = int(np.clip(round(float(point[2]) * 100), 1, 60))
    return cached_radial_solutions(z_cm).seeds_for(point, direction, count)


def post_impact_velocity(q, pre_impact_velocity, impulse: float, direction, panda=None):
    """q_dot^+ = q_dot^- + M^-1 J^T (-iota u) [rad/s] (7,): the robot receives -iota u."""
    u = horizontal_direction(direction)
    return pre_impact_velocity + dynamics.joint_velocity_jump(q, -impulse * u, panda)


def check_poke(
    point,
    direction,
    impulse: float,
    object_mass: float,
    restitution: float,
    current: JointState,
    *,
    static_friction: float | None = None,
    seeds: np.ndarray | None = None,
    use_library: bool = True,
    num_random_seeds: int = 0,
    iterations: int = 30,
    limits: JointLimits | None = None,
    max_candidates: int = 3,
    num_library_seeds: int = 2,
    patience: int | None = 4,
) -> PokeFeasibility:
    """Feasibility of poking `point` (3,) [m] along `direction` with `impulse` [N s].

    object_mass [kg], restitution e_r; current: the robot's state now (may move).
    static_friction mu_s: if given, also require object_mass <= m_max (eq. 20).
    Tries up to max_candidates IK solutions in rank order; each must be
    velocity-feasible, then Ruckig must reach (q, q_dot^-, 0) from `current`
    and stop from the post-impact state within the joint range.
    patience: IK iterations allowed to the other seeds once one has converged.
    Raises ValueError only for malformed inputs; infeasibility is a result.
    """
    limits = planning_limits() if limits is None else limits
    point = validate_vector(point, 3, "point", "[m]")
    u = horizontal_direction(direction)
    all_seeds = [] if seeds is None else [np.asarray(seeds, float).reshape(-1, 7)]
    if use_library:
        all_seeds.append(library_seeds(point, u, num_library_seeds))
    seed_array = np.concatenate(all_seeds) if all_seeds else None
    if (seed_array is None or len(seed_array) == 0) and num_random_seeds == 0:
        num_random_seeds = 8  # nothing stored near this point: fall back to random seeds
    ik_args = dict(impulse=impulse, object_mass=object_mass, restitution=restitution,
                   velocity_scale=LIMIT_SAFETY)
    try:
        solutions = poking_ik(point, u, seeds=seed_array, num_random_seeds=num_random_seeds,
                              iterations=iterations, patience=patience, **ik_args)
    except ValueError:
        try:  # the stored seeds did not converge: a slower search from random seeds
            solutions = poking_ik(point, u, num_random_seeds=16, iterations=100, **ik_args)
        except ValueError as error:
            return PokeFeasibility(False, f"unreachable: {error}")
    best = solutions[0]
    if not best.velocity_feasible:
        return PokeFeasibility(
            False, f"impulse infeasible: {impulse:.3f} N s needs V^- = {best.speed:.3f} m/s "
            f"(lambda = {best.directional_mass:.2f} kg), beyond {LIMIT_SAFETY} x the joint "
            "velocity limits in every IK solution", best)
    reasons = []
    for solution in [s for s in solutions if s.velocity_feasible][:max_candidates]:
        if static_friction is not None:
            m_max = max_pokable_mass(solution.q, u, static_friction)
            if object_mass > m_max:
                reasons.append(f"object mass {object_mass} kg above m_max = {m_max:.2f} kg (eq. 20)")
                continue
        try:
            approach = plan_segment(current, JointState(solution.q, solution.joint_velocity),
                                    limits, label="approach")
            after = post_impact_velocity(solution.q, solution.joint_velocity, impulse, u)
            brake = plan_brake(JointState(solution.q, after), limits)
        except ValueError as error:
            reasons.append(str(error))
            continue
        return PokeFeasibility(True, "", solution, approach, brake, after)
    return PokeFeasibility(False, "trajectory infeasible: " + "; ".join(reasons), best)


class PokeMotion(NamedTuple):
    """Full poke motion: segments (retract, avoid, launch, poke, brake), sampled at 1 kHz.

    waypoints: dict label -> (3,) [m] tool-tip targets; impact_time: [s] time of the poke
    state in `trajectory.t`; solution: the IKSolution of the poke.
    """

    segments: list[Segment]
    trajectory: SampledTrajectory
    waypoints: dict
    impact_time: float
    solution: IKSolution


def _nearest_rest_ik(point, u, previous_q) -> np.ndarray:
    seeds = np.concatenate([previous_q[None], library_seeds(point, u)])
    solutions = poking_ik(point, u, seeds=seeds, num_random_seeds=4)
    return min(solutions, key=lambda s: np.max(np.abs(s.q - previous_q))).q


def plan_poke_motion(
    current: JointState,
    start_point,
    point,
    direction,
    impulse: float,
    object_mass: float,
    restitution: float,
    box_diagonal: float,
    *,
    limits: JointLimits | None = None,
    dt: float = 1e-3,
) -> PokeMotion:
    """Plans current -> retract -> avoid -> launch -> poke -> brake (Sec. V-C).

    start_point: (2,) or (3,) [m] where the tool is now (previous poke point or
    rest position); point (3,) [m] poke point (its z is the tool height for
    all waypoints); box_diagonal [m] sets the retract/avoid offsets.
    Raises ValueError with the reason if any step is infeasible.
    """
    limits = planning_limits() if limits is None else limits
    point = validate_vector(point, 3, "point", "[m]")
    u = horizontal_direction(direction)
    check = check_poke(point, u, impulse, object_mass, restitution, current, limits=limits)
    if not check.feasible:
        raise ValueError(f"poke infeasible: {check.reason}")
    sol = check.solution
    points = transition_points(point[:2], u[:2], np.asarray(start_point, float)[:2], box_diagonal,
                               launch_distance_for(sol.speed))
    segments, waypoints = [], {}
    state = current
    for label, xy in zip(("retract", "avoid", "launch"), points):
        target = np.array([xy[0], xy[1], point[2]])
        try:
            q = _nearest_rest_ik(target, u, np.asarray(state.q, float))
        except ValueError as error:
            raise ValueError(f"{label} point {target} unreachable: {error}") from error
        segments.append(plan_segment(state, JointState(q), limits, label=label))
        waypoints[label] = target
        state = JointState(q)
    segments.append(plan_segment(state, JointState(sol.q, sol.joint_velocity), limits, label="poke"))
    waypoints["poke"] = point
    impact_time = sum(s.duration for s in segments)
    segments.append(plan_brake(JointState(sol.q, check.post_impact_velocity), limits))
    return PokeMotion(segments, sample(segments, dt), waypoints, impact_time, sol)
