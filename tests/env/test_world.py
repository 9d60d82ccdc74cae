"""The pymunk world: no tunnelling, bounded overlap, exact dynamics, moving obstacles."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401
from iapf_gym import Obstacle, Scenario
from iapf_gym.world import World, WorldConfig


def _true_clearance(env: gym.Env) -> float:
    world = env.unwrapped
    position = world._world.position
    width, height = world.scenario.size
    circles = world.ground_truth_obstacles()
    gaps = np.hypot(*(circles[:, :2] - position).T) - circles[:, 2]
    wall = min(position[0], width - position[0], position[1], height - position[1])
    return float(min(wall, gaps.min())) - world.scenario.robot_radius


@pytest.mark.parametrize("env_id", ["IAPF-Nav-v0", "IAPF-Nav-Dynamic-v0"])
def test_full_speed_random_driving_never_overlaps_more_than_a_centimetre(env_id: str) -> None:
    """50,000 steps per env id (100,000 in all) at full speed in random directions."""
    env = gym.make(env_id)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    worst = math.inf
    collisions = 0
    headings = rng.uniform(0, 2 * math.pi, size=50_000)
    for step, heading in enumerate(headings):
        # keep a heading for a while so the robot really travels and meets things
        heading = headings[step - step % 20]
        _, _, terminated, truncated, info = env.step(np.array([math.cos(heading),
                                                               math.sin(heading)]))
        clearance = _true_clearance(env)
        worst = min(worst, clearance)
        x, y = info["position"]
        width, height = env.unwrapped.scenario.size
        assert 0.0 <= x <= width and 0.0 <= y <= height
        assert clearance > -0.01, f"step {step}: overlap {-clearance:.4f} m"
        if info["collision"]:
            collisions += 1
            assert clearance < 1e-9  # a collision is a real contact
        if terminated or truncated:
            env.reset()
    assert collisions > 100  # the test did drive into things


def test_split_of_the_control_step_does_not_change_the_dynamics() -> None:
    scenario = Scenario(name="open", size=(25.0, 20.0), robot_radius=0.2, start=(12.0, 10.0),
                        goal=(20.0, 10.0))
    coarse, fine = World(scenario, WorldConfig()), World(scenario, WorldConfig())
    rng = np.random.default_rng(1)
    for _ in range(30):
        command = rng.uniform(-0.7, 0.7, size=2)
        coarse.step(command)
        fine._clearance_bound = -math.inf  # force fine sub-steps
        fine.step(command)
        np.testing.assert_allclose(coarse.position, fine.position, atol=1e-12)
    assert not coarse.collided


def test_a_command_moves_the_robot_after_one_physics_substep() -> None:
    scenario = Scenario(name="open", size=(25.0, 20.0), robot_radius=0.2, start=(12.0, 10.0),
                        goal=(20.0, 10.0))
    world = World(scenario, WorldConfig())
    world.step(np.array([1.0, 0.0]))
    np.testing.assert_allclose(world.position, [12.0 + 0.095, 10.0], atol=1e-12)
    world.step(np.array([1.0, 0.0]))
    np.testing.assert_allclose(world.position, [12.0 + 0.195, 10.0], atol=1e-12)
    np.testing.assert_allclose(world.velocity, [1.0, 0.0])


def test_moving_obstacles_move_and_stay_in_the_world() -> None:
    scenario = Scenario(
        name="movers", size=(10.0, 8.0), robot_radius=0.2, start=(1.0, 1.0), goal=(9.0, 7.0),
        obstacles=(Obstacle(center=(5.0, 4.0), radius=0.5, velocity=(0.9, 0.35)),
                   Obstacle(center=(3.0, 6.0), radius=0.3, velocity=(-0.4, 0.0))))
    world = World(scenario, WorldConfig())
    start = world.moving_obstacles().copy()
    seen_x = []
    for _ in range(600):
        world._command = (0.0, 0.0)
        world.step(np.zeros(2))
        if world.collided:
            break
        movers = world.moving_obstacles()
        assert np.all(movers[:, 0] >= movers[:, 2] - 1e-12)
        assert np.all(movers[:, 0] <= 10.0 - movers[:, 2] + 1e-12)
        assert np.all(movers[:, 1] >= movers[:, 2] - 1e-12)
        assert np.all(movers[:, 1] <= 8.0 - movers[:, 2] + 1e-12)
        seen_x.append(movers[0, 0])
    assert not np.allclose(start, world.moving_obstacles())
    assert min(seen_x) < 1.0 and max(seen_x) > 9.0  # bounced off both side walls


def test_a_moving_obstacle_that_hits_the_robot_is_a_collision() -> None:
    scenario = Scenario(
        name="hit", size=(10.0, 8.0), robot_radius=0.2, start=(5.0, 4.0), goal=(9.0, 7.0),
        obstacles=(Obstacle(center=(2.0, 4.0), radius=0.5, velocity=(0.5, 0.0)),))
    world = World(scenario, WorldConfig())
    for _ in range(100):
        world.step(np.zeros(2))
        if world.collided:
            break
    assert world.collided
    assert world.clearance() > -0.01


@pytest.mark.parametrize(("kwargs", "named"), [
    ({"control_dt": 0.1, "physics_dt": 0.03}, "whole multiple"),
    ({"max_speed": -1.0}, "max_speed"),
    ({"max_speed": 5.0}, "max_overlap"),
    ({"physics_dt": math.nan}, "physics_dt"),
])
def test_impossible_world_parameters(kwargs: dict[str, float], named: str) -> None:
    with pytest.raises(ValueError, match=named):
        WorldConfig(**kwargs)


def test_too_fast_an_obstacle_is_refused() -> None:
    scenario = Scenario(name="fast", size=(10.0, 8.0), robot_radius=0.2, start=(1.0, 1.0),
                        goal=(9.0, 7.0),
                        obstacles=(Obstacle(center=(5.0, 4.0), radius=0.5, velocity=(5, 0)),))
    with pytest.raises(ValueError, match="obstacle velocity"):
        World(scenario, WorldConfig())
