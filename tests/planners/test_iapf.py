"""The paper's IAPF (section 4): it arrives where APF stalls and A* collides, reaches a goal
next to obstacles, replans on what it senses, and stops cleanly when there is no way."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.planners.apf import APFPolicy
from agents.planners.astar import AStarPolicy
from agents.planners.iapf import (
    IAPFParams,
    IAPFPolicy,
    dynamic_repulsion,
    goal_scaling,
    repulsion,
    safety_filter,
)
from iapf_gym.scenario import Scenario
from tests.planners.helpers import (
    DOORWAY,
    GOAL_NEAR_OBSTACLE,
    LARGE_120,
    MOVER_NO_PATH,
    NESTED_U,
    U_TRAP,
    UNKNOWN_WALL,
    run_episode,
)

SUITES = ("IAPF-Nav-v0", "IAPF-Nav-Trap-v0", "IAPF-Nav-Unknown-v0", "IAPF-Nav-Dynamic-v0")


def _ring_scenario(known: bool) -> dict[str, object]:
    """A goal walled in by a ring of overlapping obstacles."""
    angles = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    obstacles = [{"center": [20.0 + 1.5 * math.cos(a), 12.0 + 1.5 * math.sin(a)], "radius": 0.5,
                  **({} if known else {"known": False})} for a in angles]
    return {"name": "walled-in goal", "size": [25.0, 20.0], "robot_radius": 0.2,
            "start": [4.0, 4.0], "goal": [20.0, 12.0], "obstacles": obstacles}


@pytest.mark.parametrize("env_id", SUITES)
@pytest.mark.parametrize("seed", range(3))
def test_iapf_arrives_on_every_suite(env_id: str, seed: int) -> None:
    policy = IAPFPolicy()
    episode = run_episode(policy, env_id, seed)
    assert episode.success, (episode.outcome, policy.failure_reason,
                             [plan.trigger for plan in policy.plans])


def test_u_trap_apf_stalls_and_iapf_arrives() -> None:
    assert run_episode(APFPolicy(), scenario=str(U_TRAP)).outcome == "timeout"
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=str(U_TRAP))
    assert episode.success
    assert episode.steps < 400


def test_unknown_wall_astar_collides_and_iapf_replans_round_it() -> None:
    assert run_episode(AStarPolicy(), scenario=str(UNKNOWN_WALL)).collision
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=str(UNKNOWN_WALL))
    assert episode.success
    assert policy.plans[0].trigger == "initial"
    assert any(plan.trigger == "blocked" for plan in policy.replans)
    assert policy.grid is not None and policy.grid.sensed_cells.size > 0


def test_goal_next_to_obstacles_is_reached() -> None:
    """GNRON: two obstacles 0.05 m from the robot's surface at the goal."""
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=str(GOAL_NEAR_OBSTACLE))
    assert episode.success
    assert episode.final_info["distance_to_goal"] <= 0.3


def test_goal_scaled_repulsion_is_conservative_and_vanishes_at_the_goal() -> None:
    """Ge & Cui: U = s(x) U_rep(x) with s = min(1, d/R)^2; its force is s F_rep - U_rep grad s."""
    goal = np.array([10.0, 10.0])
    points = np.array([[10.9, 10.0], [10.0, 10.8], [9.3, 9.2]])
    radius, gain, influence, goal_radius = 0.2, 0.05, 1.0, 1.0

    def potential(x: np.ndarray) -> float:
        scale, _ = goal_scaling(x, goal, goal_radius)
        return scale * repulsion(x, points, radius, gain, influence)[0]

    def force(x: np.ndarray) -> np.ndarray:
        value, push = repulsion(x, points, radius, gain, influence)
        scale, gradient = goal_scaling(x, goal, goal_radius)
        return scale * push - value * gradient

    step = 1e-6
    along_x, along_y = np.array([step, 0.0]), np.array([0.0, step])
    for x in (np.array([10.3, 10.1]), np.array([9.8, 10.4]), np.array([10.1, 9.6])):
        numeric = np.array([potential(x + along_x) - potential(x - along_x),
                            potential(x + along_y) - potential(x - along_y)]) / (2 * step)
        assert np.abs(force(x) + numeric).max() <= 1e-6 * max(1.0, np.abs(force(x)).max())
    assert np.allclose(force(goal), 0.0)
    assert goal_scaling(goal + np.array([2.0, 0.0]), goal, goal_radius)[0] == 1.0


def test_repulsion_is_khatib_per_point() -> None:
    potential, push = repulsion(np.array([0.0, 0.0]), np.array([[1.0, 0.0]]), 0.5, 2.0, 1.0)
    # rho = 0.5: U = 1/2 eta (1/rho - 1/rho0)^2 = 1, |F| = eta (1/rho - 1/rho0) / rho^2 = 8
    assert potential == pytest.approx(1.0)
    assert np.allclose(push, [-8.0, 0.0])
    assert repulsion(np.zeros(2), np.array([[3.0, 0.0]]), 0.5, 2.0, 1.0)[0] == 0.0


def test_a_goal_unreachable_on_the_known_map_stops_at_once() -> None:
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=_ring_scenario(known=True), max_steps=30)
    assert policy.status == "stopped"
    assert policy.failure_reason == "no_path: unreachable"
    assert np.all(episode.actions == 0.0)
    assert not episode.collision


def test_a_goal_walled_in_by_unknown_obstacles_ends_in_a_clean_stop() -> None:
    params = IAPFParams(retry_interval=0.5, max_retries=2)
    policy = IAPFPolicy(params)
    episode = run_episode(policy, scenario=_ring_scenario(known=False))
    assert not episode.success and not episode.collision
    assert policy.status == "stopped"
    assert policy.failure_reason is not None and policy.failure_reason.startswith("no_path")
    triggers = [plan.trigger for plan in policy.plans]
    assert triggers.count("retry") == 2
    assert np.all(episode.actions[-20:] == 0.0)


def test_introspection_for_plots() -> None:
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=str(UNKNOWN_WALL), max_steps=40)
    assert episode.steps == 40
    assert policy.path is not None and policy.path.ndim == 2 and policy.path.shape[1] == 2
    first = policy.plans[0]
    assert first.found and first.reason == "ok" and first.step == 0
    assert first.elapsed_ms >= 0.0 and first.waypoints.shape[1] == 2
    assert policy.attraction_point is not None
    assert policy.status == "running" and policy.failure_reason is None


def test_params_are_checked() -> None:
    with pytest.raises(ValueError, match="lookahead: expected a positive finite number"):
        IAPFParams(lookahead=0.0)
    with pytest.raises(ValueError, match="max_retries: expected an integer >= 0"):
        IAPFParams(max_retries=-1)
    with pytest.raises(ValueError, match="lethal_tolerance: expected a finite number >= 0"):
        IAPFParams(lethal_tolerance=-0.1)
    with pytest.raises(ValueError, match="decay_length: expected a positive distance"):
        IAPFParams(decay_length=0.0)


def test_dynamic_repulsion_acts_only_on_what_closes_in() -> None:
    """Ge & Cui (2002): zero for an object that recedes; away from one that approaches, the
    more the faster; a sideways part along the relative velocity across the line of sight
    (to the right when head-on)."""
    robot = np.zeros(2)
    point = np.array([1.2, 0.0])  # clearance 1.0 m for a 0.2 m robot
    kwargs = {"robot_radius": 0.2, "gain": 0.15, "influence": 1.5, "braking": 2.0}
    receding = dynamic_repulsion(robot, np.zeros(2), point, np.array([0.5, 0.0]), **kwargs)
    assert np.allclose(receding, 0.0)
    slow = dynamic_repulsion(robot, np.zeros(2), point, np.array([-0.3, 0.0]), **kwargs)
    fast = dynamic_repulsion(robot, np.zeros(2), point, np.array([-1.0, 0.0]), **kwargs)
    assert slow[0] < 0.0 and fast[0] < slow[0]  # away from it, stronger when faster
    # head-on: a step to the right of the line of sight (east to the mover: south)
    assert slow[1] < 0.0 and fast[1] == pytest.approx(fast[0])
    # approaching obliquely: the sideways part follows the relative velocity across n
    oblique = dynamic_repulsion(robot, np.zeros(2), point, np.array([-1.0, -0.5]), **kwargs)
    assert oblique[0] < 0.0 and oblique[1] > 0.0
    # F1 of the paper: eta (1 + v/a) / (rho_s - rho_m)^2 with rho_m = v^2 / (2 a)
    rho_m = 1.0 / 4.0
    assert -fast[0] == pytest.approx(0.15 * 1.5 / (1.0 - rho_m) ** 2)


def test_the_safety_filter_keeps_every_constraint() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        count = int(rng.integers(1, 5))
        angles = rng.uniform(0.0, 2.0 * math.pi, count)
        normals = [(math.cos(a), math.sin(a)) for a in angles]
        bounds = rng.uniform(0.0, 1.0, count).tolist()
        command = rng.uniform(-1.0, 1.0, 2)
        command /= max(1.0, math.hypot(*command))
        result = safety_filter(command, normals, bounds, 1.0)
        for (nx, ny), bound in zip(normals, bounds, strict=True):
            assert result[0] * nx + result[1] * ny <= bound + 1e-6
        assert math.hypot(*result) <= 1.0 + 1e-9
        # nothing feasible is nearer to the command (a fine polar grid of candidates; the
        # speed disk is a 16-sided polygon in the filter)
        radii, turns = np.meshgrid(np.linspace(0.0, 1.0, 60), np.linspace(0, 2 * np.pi, 120))
        candidates = np.column_stack(((radii * np.cos(turns)).ravel(),
                                      (radii * np.sin(turns)).ravel()))
        ok = np.all(candidates @ np.asarray(normals).T <= np.asarray(bounds) + 1e-9, axis=1)
        nearest = np.hypot(*(candidates[ok] - command).T).min()
        assert math.hypot(*(result - command)) <= nearest + 0.03
    # a command that keeps every constraint passes unchanged
    assert np.allclose(safety_filter(np.array([0.3, 0.0]), [(0.0, 1.0)], [0.1], 1.0),
                       [0.3, 0.0])
    # moving straight at an obstacle 0.1 m away with a 0.25 s time constant: 0.28 m/s at most
    slowed = safety_filter(np.array([1.0, 0.0]), [(1.0, 0.0)], [(0.1 - 0.03) / 0.25], 1.0)
    assert slowed[0] == pytest.approx(0.28)


def test_the_static_field_slows_the_robot_in_a_narrow_passage_but_never_stops_it() -> None:
    """Between two known obstacles 0.5 m apart the robot's clearance is 0.05 m a side; the
    classical field pushes it back out (a local minimum); here it still moves on."""
    scenario = {"name": "gap", "size": [25.0, 20.0], "robot_radius": 0.2,
                "start": [11.0, 10.0], "goal": [20.0, 10.0],
                "obstacles": [{"center": [12.5, 9.25], "radius": 0.5},
                              {"center": [12.5, 10.75], "radius": 0.5}]}
    import gymnasium as gym

    env = gym.make("IAPF-Nav-v0")
    _, info = env.reset(seed=0, options={"scenario": scenario})
    env.close()
    policy = IAPFPolicy()
    policy.reset(info)
    params = policy.params
    for x in np.linspace(11.9, 12.5, 7):
        position = np.array([x, 10.0])
        target = position + np.array([params.lookahead, 0.0])
        force = policy.local_force(position, target, [])
        attraction = params.attraction_gain * params.lookahead
        assert force[0] >= (1.0 - params.map_push_back) * attraction - 1e-9


def test_a_robot_that_makes_no_progress_triggers_a_stall_replan() -> None:
    """Local-minimum detection: less than ``stall_distance`` over ``stall_window``."""
    import gymnasium as gym

    env = gym.make("IAPF-Nav-v0")
    observation, info = env.reset(seed=0)
    env.close()
    policy = IAPFPolicy(IAPFParams(stall_window=1.0, stall_distance=0.2))
    policy.reset(info)
    for _ in range(9):  # the same observation: the robot is held in place
        policy.predict(observation)
    assert [plan.trigger for plan in policy.plans] == ["initial"]
    for _ in range(3):
        policy.predict(observation)
    assert [plan.trigger for plan in policy.plans] == ["initial", "stall"]
    assert policy.stalls == 1


# -- the four failure modes of issue 10, each a fixture the paper's IAPF with a hard margin,
# far clearing and a standing wait failed (noted per test), and this one passes ---------------
def test_a_055_m_doorway_is_used() -> None:
    """A wall of touching obstacles across the world with one 0.55 m doorway. With obstacles
    inflated by the robot radius plus a 0.15 m margin the doorway was closed: the robot stood
    at its start for 100 s ("no_path")."""
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=str(DOORWAY))
    assert episode.success, (episode.outcome, policy.failure_reason)
    assert not episode.collision
    crossing = episode.positions[np.argmin(np.abs(episode.positions[:, 0] - 12.5))]
    assert 11.0 <= crossing[1] <= 11.55  # through the doorway, the only way


def test_an_unknown_nested_u_is_left_by_the_way_round() -> None:
    """An unknown U with gaps of 0.2-0.5 m between its circles inside an unknown U whose arms
    leave 1.3 m routes along the walls. Cells cleared by beams through the gaps from afar made
    routes reopen: 107 "blocked" replans back and forth and a timeout."""
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=str(NESTED_U))
    assert episode.success, (episode.outcome, len(policy.plans))
    assert not episode.collision
    assert len(policy.replans) < 90


def test_a_mover_closing_on_a_robot_with_no_path_is_dodged() -> None:
    """The start walled in by unknown obstacles (no path once they are seen) and a mover
    heading for the robot. Commanding zero velocity while there was no path, the robot was
    hit after 2.3 s."""
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=str(MOVER_NO_PATH), max_steps=150)
    assert not episode.collision
    assert policy.status in ("waiting", "stopped")
    assert policy.failure_reason is not None and policy.failure_reason.startswith("no_path")
    assert np.abs(episode.actions).max() > 0.3  # it moved out of the way


def test_a_120_m_scenario_is_completed() -> None:
    """A 130 m x 24 m hall, start and goal 120 m apart, two walls with 0.6 m doorways: the
    episode limit is the scenario's (longer than 1,000 steps here) and the planner grids the
    hall within its cell cap."""
    policy = IAPFPolicy()
    episode = run_episode(policy, scenario=str(LARGE_120))
    assert episode.success, (episode.outcome, episode.steps, policy.failure_reason)
    assert not episode.collision
    assert episode.steps > 1000


def test_fleeing_a_mover_never_drives_into_a_known_obstacle() -> None:
    """A mover closing in at 1 m/s from the east, a known obstacle 0.05 m west of the robot:
    whatever the field asks for, the filtered command approaches the known obstacle at most at
    (clearance - safety_clearance) / safety_time, and it still gets out of the mover's way."""
    import gymnasium as gym

    from agents.planners.tracking import TrackedObject

    scenario = {"name": "pinned", "size": [25.0, 20.0], "robot_radius": 0.2,
                "start": [5.0, 10.0], "goal": [20.0, 10.0],
                "obstacles": [{"center": [4.45, 10.0], "radius": 0.3}]}
    env = gym.make("IAPF-Nav-v0")
    _, info = env.reset(seed=0, options={"scenario": scenario})
    env.close()
    policy = IAPFPolicy()
    policy.reset(info)
    params = policy.params
    position = np.array([5.0, 10.0])
    points = np.array([[5.6, 10.0]])  # the mover's nearest return, 0.4 m clearance
    mover = TrackedObject(points[0], 0.6, -1.0, [0], 3, np.array([1.0, 0.0]))
    policy._ranges = np.full(len(policy.episode.lidar_angles), 5.0)  # type: ignore[union-attr]
    force = policy.local_force(position, None, [mover])  # no path: only the mover acts
    assert force[0] < 0.0  # pushed away from the mover, toward the known obstacle
    from agents.planners.apf import speed_mapping

    command = policy.filtered(position, speed_mapping(force, 1.0), points,
                              np.array([True]), [mover])
    allowed = (0.05 - params.safety_clearance) / params.safety_time
    assert -command[0] <= allowed + 1e-9  # toward the known obstacle (west): bounded
    assert abs(command[1]) > 0.3  # out of the way sideways instead


# -- differential drive (issue 19) --------------------------------------------------------------
DIFF_SUITES = ("IAPF-Nav-Diff-v0", "IAPF-Nav-Trap-Diff-v0", "IAPF-Nav-Unknown-Diff-v0")


@pytest.mark.parametrize("env_id", DIFF_SUITES)
@pytest.mark.parametrize("seed", range(2))
def test_iapf_drives_the_diff_robot_to_the_goal(env_id: str, seed: int) -> None:
    episode = run_episode(IAPFPolicy(), env_id, seed)
    assert episode.success, f"{env_id} seed {seed}: {episode.outcome}"


@pytest.mark.parametrize("seed", range(3))
def test_the_trap_holds_for_the_diff_robot_apf_stalls_and_iapf_escapes(seed: int) -> None:
    apf = run_episode(APFPolicy(), "IAPF-Nav-Trap-Diff-v0", seed)
    assert not apf.success and not apf.collision  # the local minimum: stuck, untouched
    assert run_episode(IAPFPolicy(), "IAPF-Nav-Trap-Diff-v0", seed).success


# -- prediction (issue 21) ----------------------------------------------------------------------
def _crossing(velocity: tuple[float, float], center: tuple[float, float],
              kinematics: str | None = None) -> Scenario:
    """A 16 m x 10 m room, start (2, 5), goal (13, 5), one unknown mover of radius 0.3 m."""
    scenario: dict[str, object] = {
        "name": "mover", "size": [16.0, 10.0], "robot_radius": 0.2, "start": [2.0, 5.0],
        "goal": [13.0, 5.0],
        "obstacles": [{"center": list(center), "radius": 0.3, "known": False,
                       "velocity": list(velocity)}]}
    if kinematics is not None:
        scenario["kinematics"] = kinematics
    return Scenario.from_dict(scenario)


def _min_gap(episode_positions: np.ndarray, center: tuple[float, float],
             velocity: tuple[float, float], size: tuple[float, float] = (16.0, 10.0)
             ) -> tuple[np.ndarray, np.ndarray]:
    """The mover's centre at each step (reflected off the walls) and the robot-mover gaps."""
    steps = len(episode_positions)
    times = 0.1 * np.arange(steps)
    path = np.array(center)[None, :] + np.array(velocity)[None, :] * times[:, None]
    for axis in range(2):  # mirror reflection between radius and size - radius
        low, high = 0.3, size[axis] - 0.3
        span = high - low
        phase = np.mod(path[:, axis] - low, 2.0 * span)
        path[:, axis] = low + np.where(phase > span, 2.0 * span - phase, phase)
    gaps = np.hypot(*(episode_positions - path).T) - 0.5
    return path, gaps


def test_time_to_collision_is_the_first_contact_at_constant_velocity() -> None:
    from agents.planners.iapf import time_to_collision

    ttc = time_to_collision(np.zeros(2), np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]),
                            np.array([[3.0, 0.0]]), np.array([[-1.0, 0.0]]), np.array([0.5]))
    assert ttc[0, 0] == pytest.approx(1.25)  # 2.5 m closed at 2 m/s
    assert math.isinf(ttc[1, 0])  # going north at 1 m/s: it passes 2.1 m behind
    assert ttc[2, 0] == pytest.approx(2.5)
    assert math.isinf(time_to_collision(np.zeros(2), np.array([[-1.0, 0.0]]),
                                        np.array([[3.0, 0.0]]), np.array([[0.5, 0.0]]),
                                        np.array([0.5]))[0, 0])


def test_a_command_that_meets_a_predicted_mover_is_replaced_and_others_pass() -> None:
    """The predictive step: full speed east meets a crosser coming from the south in 0.5 s;
    the replacement does not (or much later), and stays near the command (it yields
    or passes behind rather than turning back). A command clear of it passes unchanged."""
    from agents.planners.iapf import PredictionParams, avoid_predicted, time_to_collision
    from agents.planners.tracking import TrackedObject

    params = PredictionParams()
    crosser = TrackedObject(np.array([1.0, -0.7]), 1.2, 0.0, [0], 10, np.array([0.0, -1.0]),
                            np.array([0.0, 1.0]), 0.1, np.array([1.0, -1.0]))
    command = np.array([1.0, 0.0])
    chosen = avoid_predicted(np.zeros(2), command, [crosser], 0.2, 1.0, params)
    assert not np.allclose(chosen, command)
    radius = 0.2 + 0.3 + params.margin
    before = time_to_collision(np.zeros(2), command[None, :], np.array([[1.0, -1.0]]),
                               np.array([[0.0, 1.0]]), np.array([radius]))[0, 0]
    after = time_to_collision(np.zeros(2), chosen[None, :], np.array([[1.0, -1.0]]),
                              np.array([[0.0, 1.0]]), np.array([radius]))[0, 0]
    assert before < 1.0
    assert after > before + 0.5
    assert chosen[0] > 0.0  # still toward the goal side: yield or pass behind, not flee
    away = avoid_predicted(np.zeros(2), np.array([-1.0, 0.0]), [crosser], 0.2, 1.0, params)
    np.testing.assert_array_equal(away, [-1.0, 0.0])


def test_the_robot_yields_to_a_crosser_and_passes_behind_it() -> None:
    """A mover at 1 m/s timed to cross the robot's straight line where the robot would be
    (both at x = 6 at t = 4 s). IAPF arrives without touching it, and crosses the mover's
    line after the mover has gone by (behind it)."""
    center, velocity = (6.0, 1.0), (0.0, 1.0)
    episode = run_episode(IAPFPolicy(), scenario=_crossing(velocity, center), max_steps=400)
    assert episode.success, episode.outcome
    path, gaps = _min_gap(episode.positions, center, velocity)
    assert gaps.min() > 0.05
    crossing = int(np.argmax(episode.positions[:, 0] >= 6.0))
    assert path[crossing, 1] > episode.positions[crossing, 1]  # the mover had passed


def test_fast_crossers_are_side_stepped_not_outrun() -> None:
    """Crossing development seeds (never test seeds) where IAPF with the old weighting of the
    predictive step (2 s ahead, ``0.5 m / ttc``) was caught: a crosser faster than the robot
    came from behind or the side and a contact 0.5 s ahead weighed less than a full-speed
    side-step, so the robot ran ahead of it. With ``2 m / ttc`` over 3 s it steps aside."""
    from agents.planners.iapf import IAPFParams, PredictionParams

    seeds = (78, 104, 114, 128)
    old = IAPFParams(prediction=PredictionParams(horizon=2.0, ttc_weight=0.5))
    caught = [run_episode(IAPFPolicy(old), "IAPF-Nav-Crossing-v0", seed=seed).collision
              for seed in seeds]
    assert sum(caught) >= 3  # the control: these seeds do catch the old weighting
    for seed in seeds:
        episode = run_episode(IAPFPolicy(), "IAPF-Nav-Crossing-v0", seed=seed)
        assert not episode.collision, f"seed {seed}: {episode.outcome}"


def test_a_head_on_mover_is_avoided() -> None:
    center, velocity = (11.0, 5.0), (-1.0, 0.0)
    episode = run_episode(IAPFPolicy(), scenario=_crossing(velocity, center), max_steps=400)
    assert episode.success, episode.outcome
    _, gaps = _min_gap(episode.positions, center, velocity)
    assert gaps.min() > 0.05


@pytest.mark.parametrize(("center", "velocity"), [((6.0, 1.0), (0.0, 1.0)),
                                                  ((11.0, 5.0), (-0.8, 0.0))])
def test_the_diff_robot_evades_a_crosser_and_a_head_on_mover(
        center: tuple[float, float], velocity: tuple[float, float]) -> None:
    """The diff robot cannot step aside: it turns, brakes or backs off within its limits."""
    episode = run_episode(IAPFPolicy(), "IAPF-Nav-Diff-v0",
                          scenario=_crossing(velocity, center, "diff"), max_steps=500)
    assert episode.success, episode.outcome
    _, gaps = _min_gap(episode.positions, center, velocity)
    assert gaps.min() > 0.0
