"""The oracles: the movers' future as the env steps it, paths the env's robot can drive, and the
hand-made cases where a collision is and is not avoidable."""

from __future__ import annotations

import dataclasses
import itertools

import gymnasium as gym
import numpy as np
import pytest

from agents.evaluation.oracle import (
    cornered_at,
    mover_tracks,
    oracle_summary,
    space_time_search,
)
from iapf_gym import GENERATORS, Obstacle, Scenario

DT = 0.1


def _replay(scenario: Scenario, path: np.ndarray) -> dict:
    """Drive the env's robot along ``path`` (one lattice point per step); the last info."""
    env = gym.make("IAPF-Nav-v0")
    _, info = env.reset(seed=0, options={"scenario": scenario})
    np.testing.assert_allclose(info["position"], path[0], atol=1e-12)
    for here, there in itertools.pairwise(path):
        action = ((there - here) / (DT * 1.0)).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        assert not info["collision"], f"collision at {info['position']}"
        if terminated or truncated:
            break
    env.close()
    return info


@pytest.mark.parametrize("name", ["dense_crowd", "crossing", "dynamic"])
def test_mover_tracks_are_the_envs_movers(name: str) -> None:
    scenario = GENERATORS[name](np.random.default_rng(3))
    steps = 60
    tracks = mover_tracks(scenario, steps, DT)
    env = gym.make("IAPF-Nav-v0")
    env.reset(seed=0, options={"scenario": scenario})
    static = len(scenario.obstacle_array(moving=False))
    for step in range(1, steps + 1):
        _, _, terminated, _, _ = env.step(np.zeros(2, dtype=np.float32))
        truth = env.unwrapped.ground_truth_obstacles()[static:, :2]
        np.testing.assert_allclose(tracks[step], truth, rtol=0, atol=1e-6,
                                   err_msg=f"{name} step {step}")
        if terminated:  # the still robot was hit: the world stopped short
            break
    env.close()


def _wall(gap: tuple[float, float] | None) -> Scenario:
    """A wall of overlapping movers across the whole world at x = 12, sweeping toward the
    start at 1.5 m/s (faster than the robot), with an opening of ``gap`` (y range) or none."""
    ys = np.linspace(0.5, 19.5, 25)  # 0.79 m apart: overlapping, no gap
    if gap is not None:
        ys = ys[(ys + 0.5 < gap[0]) | (ys - 0.5 > gap[1])]
    movers = tuple(Obstacle(center=(12.0, float(y)), radius=0.5, velocity=(-1.5, 0.0))
                   for y in ys)
    return Scenario(name="wall", size=(25.0, 20.0), robot_radius=0.2, start=(2.0, 10.0),
                    goal=(22.0, 10.0), obstacles=movers)


def test_a_wall_faster_than_the_robot_is_unavoidable() -> None:
    scenario = _wall(gap=None)
    result = space_time_search(scenario, DT)
    assert not result.reaches_goal and not result.survives
    # pinned against the world's left wall: the wall of movers (x >= 0.5 at its reflection)
    # leaves the robot no room after (12 - 1.2) / 1.5 = 7.2 s, give or take the margins
    assert 60 <= result.last_step <= 75
    # the reachability bound cannot see it: no single mover covers the reachable disk
    assert cornered_at(scenario, mover_tracks(scenario, 100, DT), DT) is None


def test_the_same_wall_with_an_opening_is_passed_and_the_path_drives_in_the_env() -> None:
    scenario = _wall(gap=(9.0, 10.8))
    result = space_time_search(scenario, DT, keep_path=True)
    assert result.reaches_goal and result.path is not None
    assert len(result.path) == result.steps + 1
    speeds = np.hypot(*np.diff(result.path, axis=0).T) / DT
    assert speeds.max() <= 1.0 + 1e-9
    info = _replay(scenario, result.path)
    assert info["is_success"]


@pytest.mark.parametrize(("name", "seed"), [("crossing", 10_000), ("dense_crowd", 10_001)])
def test_paths_found_on_the_crowd_suites_drive_in_the_env(name: str, seed: int) -> None:
    scenario = GENERATORS[name](np.random.default_rng(seed))
    result = space_time_search(scenario, DT, keep_path=True)
    assert result.reaches_goal and result.path is not None
    assert _replay(scenario, result.path)["is_success"]


def test_a_fast_mover_next_to_the_start_corners_the_robot() -> None:
    # a mover of radius 1 whose surface is 0.1 m from the robot's, closing at 3 m/s: at 0.1 s
    # its centre is 1.0 m away, and 1.0 + 1 m/s x 0.1 s = 1.1 <= 1.0 + 0.2, so it covers every
    # point the robot can reach
    mover = Obstacle(center=(3.3, 10.0), radius=1.0, velocity=(-3.0, 0.0))
    scenario = Scenario(name="corner", size=(25.0, 20.0), robot_radius=0.2, start=(2.0, 10.0),
                        goal=(22.0, 10.0), obstacles=(mover,))
    assert cornered_at(scenario, mover_tracks(scenario, 10, DT), DT) == pytest.approx(0.1)
    summary = oracle_summary(scenario, DT)
    assert summary["cornered_at_s"] == pytest.approx(0.1)
    assert summary["reachable"] is False and summary["survivable"] is False
    # the same mover moving away: nothing is unavoidable
    away = dataclasses.replace(scenario, obstacles=(dataclasses.replace(mover,
                                                                        velocity=(3.0, 0.0)),))
    assert cornered_at(away, mover_tracks(away, 10, DT), DT) is None


def test_movers_that_see_the_robot_have_no_fixed_future() -> None:
    scenario = GENERATORS["crowd_sees_robot"](np.random.default_rng(0))
    with pytest.raises(ValueError, match="sees_robot true"):
        mover_tracks(scenario, 5, DT)


def test_oracle_rates_command_prints_one_json_line_per_generator(
        capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from agents.evaluation.oracle import main

    assert main(["crossing", "--episodes", "2", "--seed", "10000"]) == 0
    (line,) = capsys.readouterr().out.strip().splitlines()
    rates = json.loads(line)
    assert rates["generator"] == "crossing" and rates["episodes"] == 2
    assert rates["cornered"] == rates["no_path_to_goal"] == rates["no_surviving_path"] == 0
    with pytest.raises(ValueError, match="generator: expected one of"):
        main(["nowhere", "--episodes", "1"])
