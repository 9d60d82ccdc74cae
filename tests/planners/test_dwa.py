"""A* + the Dynamic Window Approach (Fox, Burgard and Thrun 1997): the window's bounds, the
admissibility test, the objective's terms, and the policy on the fixtures and the suites."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.planners.astar import AStarPolicy
from agents.planners.dwa import (
    DWAParams,
    DWAPolicy,
    braking_distance,
    clearance_profile,
    dwa_choose,
    dynamic_window,
    free_distance,
    heading_term,
    objective,
    rollout,
    rollout_times,
)
from agents.planners.global_layer import GlobalLayerParams
from tests.planners.helpers import (
    GOAL_NEAR_OBSTACLE,
    U_TRAP,
    UNKNOWN_WALL,
    assert_workers_do_not_change_the_records,
    run_episode,
)

SUITES = ("IAPF-Nav-v0", "IAPF-Nav-Trap-v0", "IAPF-Nav-Unknown-v0", "IAPF-Nav-Dynamic-v0")
NO_POINTS = np.empty((0, 2))


# -- the dynamic window -----------------------------------------------------------------------
@pytest.mark.parametrize("velocity", [(0.0, 0.0), (0.5, -0.3), (1.0, 0.0), (0.6, 0.8)])
def test_the_window_holds_what_one_step_can_reach_and_no_more(
        velocity: tuple[float, float]) -> None:
    v0 = np.array(velocity)
    candidates = dynamic_window(v0, max_speed=1.0, acceleration=2.0, dt=0.1, samples=11)
    grid, brake = candidates[:-1], candidates[-1]
    assert np.all(np.abs(candidates - v0) <= 0.2 + 1e-12)  # |v_i - v_i,0| <= a dt
    assert np.all(np.hypot(candidates[:, 0], candidates[:, 1]) <= 1.0 + 1e-12)  # V_s
    # the whole box is sampled where it lies in V_s: its extremes are there
    inside = [c for c in ((-0.2, -0.2), (0.2, 0.2), (-0.2, 0.2), (0.2, -0.2), (0.0, 0.0))
              if math.hypot(*(v0 + c)) <= 1.0]
    for corner in inside:
        assert np.any(np.all(np.isclose(grid, v0 + corner), axis=1))
    # the braking command: the window's largest slow-down along v_0
    speed = math.hypot(*v0)
    expected = np.zeros(2) if speed <= 0.2 else v0 * (1.0 - 0.2 / speed)
    assert np.allclose(brake, expected)

#: the window of the unit tests below: their distances are worked out at 2 m/s^2 (the default
#: until issue 21), which the logic they test does not depend on
AT_2 = DWAParams(acceleration=2.0)


def test_the_window_scales_with_the_acceleration_limit() -> None:
    narrow = dynamic_window(np.array([0.3, 0.0]), 1.0, 0.5, 0.1, 5)
    assert np.ptp(narrow[:-1, 0]) == pytest.approx(0.1)  # 2 a dt
    assert len(narrow) == 5 * 5 + 1
    too_fast = dynamic_window(np.array([2.0, 0.0]), 1.0, 2.0, 0.1, 11)  # scaled onto V_s
    assert np.all(np.hypot(too_fast[:, 0], too_fast[:, 1]) <= 1.0 + 1e-12)


@pytest.mark.parametrize("max_accel", [None, 1.0])
def test_the_policy_never_asks_for_more_than_the_acceleration_limit(
        max_accel: float | None) -> None:
    """The env would change the velocity at once; the planner must not rely on it: it keeps
    to its own window (per axis) or, when the robot publishes a limit (``max_accel``), to
    that one (Euclidean), so that the env applies exactly what it asked."""
    env = gym.make("IAPF-Nav-Trap-v0", max_accel=max_accel)
    observation, info = env.reset(seed=0)
    policy = DWAPolicy()
    policy.reset(info)
    try:
        for _ in range(150):
            action, _ = policy.predict(observation)
            velocity = observation[2:4] * info["max_speed"]
            command = action * info["max_speed"]
            if max_accel is None:
                assert np.all(np.abs(command - velocity) <= DWAParams().acceleration * 0.1
                              + 1e-5)
            else:
                assert math.hypot(*(command - velocity)) <= max_accel * 0.1 + 1e-5
            observation, _, terminated, _, _ = env.step(action)
            if terminated:
                break
    finally:
        env.close()


# -- rollout and admissibility ----------------------------------------------------------------
def test_rollout_holds_each_candidate_over_the_horizon() -> None:
    candidates = np.array([[1.0, 0.0], [0.0, -0.5]])
    times = rollout_times(horizon=1.5, dt=0.1)
    assert np.allclose(times, 0.1 * np.arange(1, 16))
    trajectories = rollout(np.array([2.0, 3.0]), candidates, times)
    assert trajectories.shape == (2, 15, 2)
    assert np.allclose(trajectories[0, -1], [3.5, 3.0])
    assert np.allclose(trajectories[1, 4], [2.0, 2.75])


def test_clearance_profile_is_the_gap_to_the_nearest_point_along_the_rollout() -> None:
    rng = np.random.default_rng(0)
    position = np.array([4.0, 5.0])
    candidates = rng.uniform(-1, 1, (7, 2))
    times = rollout_times(1.5, 0.1)
    points = position + rng.uniform(-3, 3, (9, 2))
    trajectories = rollout(position, candidates, times)
    brute = np.hypot(trajectories[:, :, None, 0] - points[None, None, :, 0],
                     trajectories[:, :, None, 1] - points[None, None, :, 1]).min(axis=2) - 0.2
    offsets = points - position
    assert np.allclose(clearance_profile(candidates, times, offsets, 0.2), brute, atol=1e-9)
    grown = clearance_profile(candidates, times, offsets, 0.2, obstacle_speed=0.5)
    assert np.allclose(grown, brute - 0.5 * times[None, :], atol=1e-9)
    assert np.all(clearance_profile(candidates, times, NO_POINTS, 0.2) == math.inf)


def test_free_distance_stops_at_the_last_sample_before_a_hit() -> None:
    profile = np.array([[0.5, 0.3, 0.1, 0.02, 0.3], [0.5, 0.4, 0.3, 0.2, 0.1],
                        [0.01, 0.2, 0.3, 0.4, 0.5]])
    times = 0.1 * np.arange(1, 6)
    distance = free_distance(profile, np.array([1.0, 1.0, 0.5]), times, threshold=0.05)
    assert distance[0] == pytest.approx(0.3)  # hit at t = 0.4: 0.3 s of free travel
    assert distance[1] == math.inf
    assert distance[2] == 0.0


def test_braking_distance_is_one_step_of_reaction_then_braking() -> None:
    assert braking_distance(np.array([1.0]), 2.0, 0.1)[0] == pytest.approx(0.1 + 0.25)
    assert braking_distance(np.array([0.0]), 2.0, 0.1)[0] == 0.0


def test_a_candidate_that_cannot_stop_before_a_return_is_rejected() -> None:
    """V_a: moving at 1 m/s toward a return 0.6 m ahead, full speed cannot stop in time
    (0.3 m free against 0.35 m needed); braking can, and the choice is admissible."""
    position, velocity = np.zeros(2), np.array([1.0, 0.0])
    wall = np.array([[0.6, y] for y in np.linspace(-1.0, 1.0, 21)])
    params = AT_2
    choice = dwa_choose(position, velocity, np.array([5.0, 0.0]), wall, NO_POINTS, 0.2, 1.0,
                        0.1, params)
    straight = np.flatnonzero(np.all(np.isclose(choice.candidates, [1.0, 0.0]), axis=1))
    assert straight.size and not choice.admissible[straight[0]]
    assert choice.admissible[-1]  # the braking command
    assert choice.admissible[choice.index]
    assert choice.velocity[0] < 1.0
    # the same return far away leaves full speed admissible and chosen
    far = dwa_choose(position, velocity, np.array([5.0, 0.0]), wall + np.array([3.0, 0.0]),
                     NO_POINTS, 0.2, 1.0, 0.1, params)
    assert np.allclose(far.velocity, [1.0, 0.0])


def test_a_return_that_may_move_is_grown_with_time() -> None:
    """The extension: an unexplained return may come toward the robot at obstacle_speed."""
    position, velocity = np.zeros(2), np.array([1.0, 0.0])
    beside = np.array([[0.6, 0.55]])  # passed at 0.35 m gap by the straight candidate
    target = np.array([5.0, 0.0])
    static = dwa_choose(position, velocity, target, beside, NO_POINTS, 0.2, 1.0, 0.1,
                        DWAParams())
    moving = dwa_choose(position, velocity, target, NO_POINTS, beside, 0.2, 1.0, 0.1,
                        DWAParams())
    straight = np.flatnonzero(np.all(np.isclose(static.candidates, [1.0, 0.0]), axis=1))[0]
    assert static.distance[straight] == math.inf
    assert moving.distance[straight] < 1.0
    paper = dwa_choose(position, velocity, target, NO_POINTS, beside, 0.2, 1.0, 0.1,
                       DWAParams(obstacle_speed=0.0))
    assert np.array_equal(paper.distance, static.distance)


def test_nothing_admissible_means_putting_off_the_hit() -> None:
    """A return that may move, 0.4 m ahead and 0.1 m aside: no candidate can stop in time;
    of those that stay free the longest, the one that gains the most room is taken (slowest
    forward, swerving away), not full speed toward the goal."""
    mover = np.array([[0.4, 0.1]])
    choice = dwa_choose(np.zeros(2), np.array([0.8, 0.0]), np.array([5.0, 0.0]), NO_POINTS,
                        mover, 0.2, 1.0, 0.1, AT_2)
    assert not choice.admissible.any()
    assert choice.free_time[choice.index] == choice.free_time.max()
    assert np.allclose(choice.velocity, [0.6, -0.2])


# -- the objective ----------------------------------------------------------------------------
def test_the_heading_term() -> None:
    position, target = np.zeros(2), np.array([10.0, 0.0])
    candidates = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, 0.0], [0.5, 0.5]])
    heading = heading_term(position, candidates, target, dt=0.1)
    assert heading[0] == pytest.approx(1.0)
    # perpendicular: the target seen from p + v dt is a little more than 90 degrees off
    theta = math.pi / 2 + math.atan2(0.1, 10.0)
    assert heading[1] == pytest.approx(1.0 - theta / math.pi)
    assert heading[2] == pytest.approx(0.0)
    assert heading[3] == 0.0  # standing still heads nowhere
    assert heading[4] == pytest.approx(1.0 - (math.pi / 4 + math.atan2(0.05, 9.95)) / math.pi)


def test_the_objective_is_the_weighted_sum_of_its_terms() -> None:
    params = DWAParams(heading_weight=2.0, clearance_weight=0.5, speed_weight=0.25,
                       clearance_cap=1.0)
    heading = np.array([1.0, 0.5, 0.0, 0.2])
    distance = np.array([math.inf, 0.4, 2.0, 0.0])
    speeds = np.array([1.0, 0.5, 0.0, 0.2])
    score = objective(heading, distance, speeds, params, max_speed=1.0)
    expected = 2.0 * heading + 0.5 * np.array([1.0, 0.4, 1.0, 0.0]) + 0.25 * speeds
    assert np.allclose(score, expected)
    # each weight moves its own term only
    only_speed = objective(heading, distance, speeds, DWAParams(
        heading_weight=0.0, clearance_weight=0.0, speed_weight=1.0), max_speed=2.0)
    assert np.allclose(only_speed, speeds / 2.0)


def test_the_choice_heads_for_the_target_in_the_open() -> None:
    choice = dwa_choose(np.array([5.0, 5.0]), np.array([0.0, 0.0]), np.array([5.0, 9.0]),
                        NO_POINTS, NO_POINTS, 0.2, 1.0, 0.1, AT_2)
    assert choice.velocity[0] == pytest.approx(0.0)
    assert choice.velocity[1] == pytest.approx(0.2)


def test_a_hit_is_what_the_global_layer_calls_touching() -> None:
    """The local planner may not refuse a passage the cost map's path takes (a stall with no
    way out): its hit margin is at most the layer's lethal tolerance."""
    assert DWAParams().hit_margin <= GlobalLayerParams().cost_model.lethal_tolerance


def test_params_are_checked() -> None:
    with pytest.raises(ValueError, match="acceleration: expected a positive finite number"):
        DWAParams(acceleration=0.0)
    with pytest.raises(ValueError, match="samples: expected an odd integer >= 3"):
        DWAParams(samples=10)
    with pytest.raises(ValueError, match="obstacle_speed: expected a finite number >= 0"):
        DWAParams(obstacle_speed=-0.1)


# -- the policy -------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", SUITES)
def test_dwa_arrives_on_every_suite(env_id: str) -> None:
    for seed in range(2):
        policy = DWAPolicy()
        episode = run_episode(policy, env_id, seed)
        assert episode.success, (env_id, seed, episode.outcome, policy.failure_reason)


def test_u_trap_is_left_by_the_global_path() -> None:
    policy = DWAPolicy()
    episode = run_episode(policy, scenario=str(U_TRAP))
    assert episode.success
    assert episode.steps < 400


def test_unknown_wall_is_sensed_and_replanned_round() -> None:
    assert run_episode(AStarPolicy(), scenario=str(UNKNOWN_WALL)).collision
    policy = DWAPolicy()
    episode = run_episode(policy, scenario=str(UNKNOWN_WALL))
    assert episode.success
    assert any(plan.trigger == "blocked" for plan in policy.replans)


def test_goal_next_to_obstacles_is_reached() -> None:
    policy = DWAPolicy()
    episode = run_episode(policy, scenario=str(GOAL_NEAR_OBSTACLE))
    assert episode.success and not episode.collision
    assert episode.steps < 300  # no crawl toward the goal (see the module docstring)


def test_workers_do_not_change_the_records() -> None:
    assert_workers_do_not_change_the_records("dwa", "IAPF-Nav-Dynamic-v0", seed=5)


def test_predict_before_reset_and_malformed_observations() -> None:
    env = gym.make("IAPF-Nav-Unknown-v0")
    observation, info = env.reset(seed=0)
    env.close()
    policy = DWAPolicy()
    with pytest.raises(RuntimeError, match="expected reset"):
        policy.predict(observation)
    policy.reset(info)
    with pytest.raises(ValueError, match="expected shape"):
        policy.predict(observation[:-1])
    bad = observation.copy()
    bad[10] = np.inf
    with pytest.raises(ValueError, match="expected finite numbers"):
        policy.predict(bad)
    assert policy.step_count == 0 and policy.last_choice is None
    assert policy.grid is not None and policy.grid.sensed_cells.size == 0
    action, _ = policy.predict(observation)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    assert policy.last_choice is not None


# -- differential drive (issue 19): Fox et al.'s DWA in (v, w) ------------------------------------
@pytest.mark.parametrize("env_id", ["IAPF-Nav-Diff-v0", "IAPF-Nav-Unknown-Diff-v0"])
@pytest.mark.parametrize("seed", range(2))
def test_dwa_drives_the_diff_robot_to_the_goal(env_id: str, seed: int) -> None:
    episode = run_episode(DWAPolicy(), env_id, seed)
    assert episode.success, f"{env_id} seed {seed}: {episode.outcome}"


def test_the_diff_dwa_commands_stay_in_the_window_and_admissible() -> None:
    from agents.planners.unicycle import DWAUnicycleChoice, velocity_window

    env = gym.make("IAPF-Nav-Diff-v0")
    try:
        observation, info = env.reset(seed=3)
        policy = DWAPolicy()
        policy.reset(info)
        limits = policy.episode.drive_limits if policy.episode is not None else None
        assert limits is not None
        applied = np.zeros(2)
        for _ in range(150):
            action, _ = policy.predict(observation)
            choice = policy.last_choice
            assert isinstance(choice, DWAUnicycleChoice)
            if choice.admissible.any():
                assert choice.admissible[choice.index]
            v_low, v_high, w_low, w_high = velocity_window(applied[0], applied[1], limits, 0.1)
            command = choice.command
            assert v_low - 1e-6 <= command.speed <= v_high + 1e-6
            assert w_low - 1e-6 <= command.turn_rate <= w_high + 1e-6
            observation, _, terminated, truncated, info = env.step(action)
            # the env applied what was asked: nothing was beyond the limits
            assert np.allclose(info["applied_command"], [command.speed, command.turn_rate],
                               atol=1e-5)
            applied = np.asarray(info["applied_command"], dtype=np.float64)
            if terminated or truncated:
                break
    finally:
        env.close()


# -- prediction (issue 21) ----------------------------------------------------------------------
def test_the_rollout_rejects_a_cell_that_meets_a_predicted_mover() -> None:
    """A return 0.8 m ahead and 0.8 m to the right, crossing at 1 m/s: full speed straight
    on meets it at t = 0.8 s, within mover_time, so that cell is inadmissible; the same return
    static, or grown at the old worst case of 0.5 m/s, leaves it admissible (the fixed
    growth could not tell a crosser from a bystander). The choice keeps clear of it."""
    position, velocity = np.zeros(2), np.array([1.0, 0.0])
    target = np.array([5.0, 0.0])
    crosser = np.array([[0.8, -0.8]])
    params = DWAParams()
    predicted = dwa_choose(position, velocity, target, NO_POINTS, crosser, 0.2, 1.0, 0.1,
                           params, np.array([[0.0, 1.0]]), np.array([0.1]))
    straight = np.flatnonzero(np.all(np.isclose(predicted.candidates, [1.0, 0.0]), axis=1))
    assert straight.size and not predicted.admissible[straight[0]]
    assert predicted.free_time[straight[0]] < params.mover_time
    worst_case = dwa_choose(position, velocity, target, NO_POINTS, crosser, 0.2, 1.0, 0.1,
                            params)
    assert worst_case.admissible[straight[0]]
    static = dwa_choose(position, velocity, target, crosser, NO_POINTS, 0.2, 1.0, 0.1, params)
    assert static.admissible[straight[0]]
    # what it takes does not meet the crosser within the horizon
    chosen = predicted.velocity
    times = rollout_times(params.horizon, 0.1)
    robot = chosen[None, :] * times[:, None]
    mover = crosser[0][None, :] + np.array([0.0, 1.0])[None, :] * times[:, None]
    assert np.hypot(*(robot - mover).T).min() > 0.2 + params.hit_margin


def test_a_receding_mover_is_not_trusted_to_clear_the_way() -> None:
    """A walker 0.5 m ahead going the same way at 0.8 m/s: its velocity away from the robot
    is dropped (receding_share 1), so full speed behind it is inadmissible."""
    position, velocity = np.zeros(2), np.array([1.0, 0.0])
    ahead = np.array([[0.5, 0.0]])
    params = DWAParams()
    choice = dwa_choose(position, velocity, np.array([5.0, 0.0]), NO_POINTS, ahead, 0.2, 1.0,
                        0.1, params, np.array([[0.8, 0.0]]), np.array([0.1]))
    straight = np.flatnonzero(np.all(np.isclose(choice.candidates, [1.0, 0.0]), axis=1))[0]
    assert not choice.admissible[straight]
    trusting = dwa_choose(position, velocity, np.array([5.0, 0.0]), NO_POINTS, ahead, 0.2,
                          1.0, 0.1, DWAParams(receding_share=0.0), np.array([[0.8, 0.0]]),
                          np.array([0.0]))
    assert trusting.free_time[straight] > choice.free_time[straight]


def test_dwa_avoids_a_crosser_on_a_hand_built_scenario() -> None:
    """A mover timed to cross the robot's line where the robot would be at 1 m/s."""
    episode = run_episode(DWAPolicy(), scenario=CROSSER, max_steps=300)
    assert not episode.collision, episode.outcome
    assert episode.success


CROSSER: dict[str, object] = {
    "name": "crosser", "size": [16.0, 10.0], "robot_radius": 0.2, "start": [2.0, 5.0],
    "goal": [13.0, 5.0],
    "obstacles": [{"center": [6.0, 1.2], "radius": 0.3, "known": False,
                   "velocity": [0.0, 1.0]}]}


def test_a_tracked_return_said_to_move_off_still_blocks_where_it_is_now() -> None:
    """A wall's returns slide along it as the robot passes and may read as a mover crossing
    out of the way; the robot must still be able to stop before where that return is now
    (the predicted rollout alone let DWA drive into maze walls)."""
    from agents.planners.dwa import dwa_choose

    position, velocity = np.array([5.0, 5.0]), np.array([1.0, 0.0])
    ahead = np.array([[5.55, 5.0]])  # 0.35 m from the robot's surface, straight ahead
    choice = dwa_choose(position, velocity, np.array([10.0, 5.0]), np.empty((0, 2)), ahead,
                        0.2, 1.0, 0.1, AT_2, moving_velocities=np.array([[0.0, 3.0]]),
                        moving_growth=np.zeros(1))
    forward = (choice.candidates[:, 0] > 0.9) & (np.abs(choice.candidates[:, 1]) < 0.05)
    assert forward.any() and not choice.admissible[forward].any()


def _dense_crowd_collisions(params: DWAParams, seeds: range) -> int:
    env = gym.make("IAPF-Nav-DenseCrowd-v0")
    collisions = 0
    try:
        for seed in seeds:
            observation, info = env.reset(seed=seed)
            policy = DWAPolicy(params)
            policy.reset(info)
            terminated = truncated = False
            while not (terminated or truncated):
                action, _ = policy.predict(observation)
                observation, _, terminated, truncated, info = env.step(action)
            collisions += bool(info["collision"])
    finally:
        env.close()
    return collisions


def test_the_default_window_gets_out_of_a_dense_crowds_way() -> None:
    """Movers as fast as the robot: the old 2 m/s^2 window (0.2 m/s a step) cannot dodge
    them, the default (the robot has no acceleration limit) can (development seeds)."""
    seeds = range(10)
    assert _dense_crowd_collisions(DWAParams(), seeds) == 0
    assert _dense_crowd_collisions(AT_2, seeds) >= 2  # the control: 3 of these 10 at 2
