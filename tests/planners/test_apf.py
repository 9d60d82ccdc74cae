"""Traditional APF (eqs. 5-10): the force is the potential's negative gradient, and the
method stalls, without colliding, where the paper says it does."""

from __future__ import annotations

import numpy as np
import pytest

from agents.planners.apf import (
    APFParams,
    APFPolicy,
    PotentialField,
    attractive_force,
    attractive_potential,
    nearest_returns,
    repulsive_magnitude,
    repulsive_potential,
    speed_mapping,
)
from tests.planners.helpers import GOAL_NEAR_OBSTACLE, U_TRAP, run_episode


def _field(seed: int) -> PotentialField:
    rng = np.random.default_rng(seed)
    circles = np.column_stack((rng.uniform(2, 23, 26), rng.uniform(2, 18, 26),
                               np.full(26, 0.5)))
    points = np.column_stack((rng.uniform(2, 23, 5), rng.uniform(2, 18, 5), np.zeros(5)))
    return PotentialField(np.array([20.0, 15.0]), np.vstack((circles, points)), 0.2,
                          APFParams(), np.array([25.0, 20.0]))


def test_equations_5_to_8_at_hand_computed_points() -> None:
    goal = np.array([3.0, 4.0])
    assert attractive_potential(np.zeros(2), goal, 2.0) == pytest.approx(25.0)
    assert np.allclose(attractive_force(np.zeros(2), goal, 2.0), [6.0, 8.0])
    assert repulsive_potential(np.array(0.5), 2.0, 1.0) == pytest.approx(1.0)
    assert repulsive_magnitude(np.array(0.5), 2.0, 1.0) == pytest.approx(8.0)
    # nothing beyond rho0, and both continuous at rho0
    assert repulsive_potential(np.array(1.2), 2.0, 1.0) == 0.0
    assert repulsive_magnitude(np.array(1.2), 2.0, 1.0) == 0.0
    assert repulsive_potential(np.array(1.0 - 1e-9), 2.0, 1.0) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_force_is_minus_the_numerical_gradient_of_the_potential(seed: int) -> None:
    field = _field(seed)
    rng = np.random.default_rng(100 + seed)
    checked = 0
    step = 1e-6
    along_x, along_y = np.array([step, 0.0]), np.array([0.0, step])
    while checked < 200:
        point = rng.uniform((0.0, 0.0), (25.0, 20.0))
        clearance = min(np.hypot(*(field.circles[:, :2] - point).T) - field.circles[:, 2]
                        - 0.2)
        wall = min(point[0], 25.0 - point[0], point[1], 20.0 - point[1]) - 0.2
        if min(clearance, wall) < 0.05:  # keep away from the floor of rho (MIN_CLEARANCE)
            continue
        checked += 1
        gradient = np.array([
            field.potential(point + along_x) - field.potential(point - along_x),
            field.potential(point + along_y) - field.potential(point - along_y),
        ]) / (2.0 * step)
        force = field.force(point)
        scale = max(1.0, float(np.abs(force).max()))
        assert np.abs(force + gradient).max() <= 1e-6 * scale


def test_potential_and_force_accept_grids_of_points() -> None:
    field = _field(0)
    xs, ys = np.meshgrid(np.linspace(1, 24, 7), np.linspace(1, 19, 5))
    points = np.stack((xs, ys), axis=-1)
    assert field.potential(points).shape == (5, 7)
    assert field.force(points).shape == (5, 7, 2)


def test_nearest_returns_keep_one_point_per_object() -> None:
    # a scan with two dips: beams 2 and 6 are the nearest points of two objects
    ranges = np.array([5.0, 3.0, 2.0, 3.0, 5.0, 2.5, 2.2, 2.5])
    hit = ranges < 5.0
    points = np.column_stack((np.arange(8.0), np.zeros(8)))
    nearest = nearest_returns(points, ranges, hit)
    assert np.allclose(nearest[:, 0], [2.0, 6.0])


def test_speed_mapping_caps_the_speed_and_keeps_the_direction() -> None:
    assert np.allclose(speed_mapping(np.array([3.0, 4.0]), 1.0), [0.6, 0.8])
    assert np.allclose(speed_mapping(np.array([0.3, 0.4]), 1.0), [0.3, 0.4])


def test_params_are_checked() -> None:
    with pytest.raises(ValueError, match="repulsion_gain: expected a positive finite number"):
        APFParams(repulsion_gain=-1.0)


def test_apf_stalls_in_the_u_trap_without_colliding() -> None:
    """Figure 3 (a), (c): attraction and repulsion cancel inside the U."""
    episode = run_episode(APFPolicy(), scenario=str(U_TRAP))
    assert not episode.success and not episode.collision
    assert episode.steps == 1000  # stopped by the time limit, not by the goal
    tail = episode.positions[-300:]
    assert np.hypot(*(tail.max(axis=0) - tail.min(axis=0))) < 0.5  # no progress
    assert episode.final_info["distance_to_goal"] > 5.0


def test_apf_does_not_handle_a_goal_next_to_obstacles() -> None:
    """The traditional field's minimum lies short of a goal with obstacles within rho0
    (GNRON); IAPF's scaled repulsion handles it (tests/planners/test_iapf.py)."""
    episode = run_episode(APFPolicy(), scenario=str(GOAL_NEAR_OBSTACLE))
    assert not episode.success and not episode.collision


def test_apf_mostly_fails_on_the_trap_suite() -> None:
    outcomes = [run_episode(APFPolicy(), "IAPF-Nav-Trap-v0", seed).outcome for seed in range(3)]
    assert outcomes.count("success") <= 1, outcomes
    assert "collision" not in outcomes


def test_apf_policy_exposes_its_potential_for_heat_maps() -> None:
    import gymnasium as gym

    env = gym.make("IAPF-Nav-v0")
    _, info = env.reset(seed=0)
    env.close()
    policy = APFPolicy()
    with pytest.raises(RuntimeError, match="expected reset"):
        policy.potential(np.zeros(2))
    policy.reset(info)
    values = policy.potential(np.array([[1.0, 1.0], info["goal"]]))
    assert values.shape == (2,) and values[1] < values[0]


@pytest.mark.parametrize("seed", [0, 2])
def test_apf_drives_the_diff_robot_to_the_goal(seed: int) -> None:
    episode = run_episode(APFPolicy(), "IAPF-Nav-Diff-v0", seed)
    assert episode.success, episode.outcome
