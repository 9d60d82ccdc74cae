"""The planners under a noisy lidar: one bad beam does not fool them, and exact sensing is
untouched bit for bit."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.planners.apf import APFPolicy
from agents.planners.apf_rw import APFRandomWalkPolicy
from agents.planners.astar import AStarPolicy
from agents.planners.dwa import DWAPolicy
from agents.planners.iapf import IAPFPolicy
from agents.planners.policy import ScriptedPolicy
from agents.planners.scan_filter import ScanFilter
from tests.planners.helpers import MOVER_NO_PATH, UNKNOWN_WALL

POLICIES: dict[str, Callable[[], ScriptedPolicy]] = {
    "iapf": IAPFPolicy, "dwa": DWAPolicy, "apf": APFPolicy, "apf-rw": APFRandomWalkPolicy,
    "astar": AStarPolicy}
#: the planners' model of the env's "realistic" preset, without the range error (so that a
#: lockstep twin on exact scans sees exactly the same filtered ranges)
BEAM_FAULTS = {"range_std": 0.0, "dropout": 0.01, "spurious": 0.003}


def _action_hash(name: str, env_id: str, seed: int, steps: int, **env_kwargs: Any) -> str:
    env = gym.make(env_id, **env_kwargs)
    policy = POLICIES[name]()
    observation, info = env.reset(seed=seed)
    policy.reset(info)
    digest = hashlib.sha256()
    for _ in range(steps):
        action, _ = policy.predict(observation)
        digest.update(np.asarray(action, np.float32).tobytes())
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    return digest.hexdigest()


#: sha256 of 150 actions (float32) of each policy, recorded at commit aa9aa14, before the scan
#: filter existed; APF, APF-RW and A* only (IAPF's and DWA's local planners change for other
#: reasons: :func:`test_exact_sensing_never_runs_the_filter` covers them)
EXACT_GOLDEN = {
    ("apf", "IAPF-Nav-Unknown-v0", 2):
        "7028c70b55fc1b8d3201f280a5396e8f8b58aed41c4e1240e23ae45a50ac892b",
    ("apf-rw", "IAPF-Nav-Unknown-v0", 2):
        "7028c70b55fc1b8d3201f280a5396e8f8b58aed41c4e1240e23ae45a50ac892b",
    ("astar", "IAPF-Nav-Unknown-v0", 2):
        "ea918b61e6cd5dce27e5ef6d71d6dc51f8cbc604dcee4ee95ad2347fa60bf5ff",
    ("apf", "IAPF-Nav-Dynamic-v0", 3):
        "99f07dd930455ba174d32ec3863347687720db22e0675a04a2ea0ea8dcea9e13",
    ("apf-rw", "IAPF-Nav-Dynamic-v0", 3):
        "99f07dd930455ba174d32ec3863347687720db22e0675a04a2ea0ea8dcea9e13",
    ("astar", "IAPF-Nav-Dynamic-v0", 3):
        "0d6b875ee21a8ab231fbfbccb40f526b84c7f41026e37172667661b2e953f35b",
    ("apf", "IAPF-Nav-v0", 1):
        "73521ec58d3cce5f13d9db0638b30eae9e8cdad2b1cb7d5a6ca68f8eff878835",
    ("apf-rw", "IAPF-Nav-v0", 1):
        "73521ec58d3cce5f13d9db0638b30eae9e8cdad2b1cb7d5a6ca68f8eff878835",
    ("astar", "IAPF-Nav-v0", 1):
        "0d73813d3272a78322486a127a0803e5c8a8ada6e93db47fdcfe9e6d369a7697",
}


@pytest.mark.parametrize("key", sorted(EXACT_GOLDEN))
def test_exact_sensing_actions_are_unchanged_bit_for_bit(key: tuple[str, str, int]) -> None:
    name, env_id, seed = key
    assert _action_hash(name, env_id, seed, 150) == EXACT_GOLDEN[key]


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_exact_sensing_never_runs_the_filter(name: str, monkeypatch: pytest.MonkeyPatch
                                             ) -> None:
    def refuse(*args: Any, **kwargs: Any) -> np.ndarray:
        raise AssertionError("the scan filter ran on exact sensing")

    monkeypatch.setattr(ScanFilter, "filter", refuse)
    policy = POLICIES[name]()
    env = gym.make("IAPF-Nav-Dynamic-v0")
    observation, info = env.reset(seed=3)
    assert info["sensor_noise"] is None
    policy.reset(info)
    assert policy.scan_filter is None
    for _ in range(20):
        action, _ = policy.predict(observation)
        observation, *_ = env.step(action)


def test_a_noisy_env_gives_the_planners_a_filter_from_its_info() -> None:
    _, info = gym.make("IAPF-Nav-v0", sensor_noise="realistic").reset(seed=0)
    policy = IAPFPolicy()
    policy.reset(info)
    assert policy.scan_filter is not None
    assert policy.scan_filter.model.range_std == info["sensor_noise"]["range_std"] > 0.0


def _ghost_lockstep(factory: Callable[[], ScriptedPolicy], planner_info: dict[str, Any],
                    ghost_step: int = 25, steps: int = 50) -> tuple[int, ScriptedPolicy,
                                                                    ScriptedPolicy]:
    """Two twins of a policy driven on the same episode; the second's scan at ``ghost_step``
    gets a spurious 0.5 m return on the beam nearest the robot's heading toward the goal (one
    that has no return). Returns the first step at which their actions differ (``steps`` if
    never) and the twins."""
    env = gym.make("IAPF-Nav-v0")
    observation, info = env.reset(seed=0, options={"scenario": str(UNKNOWN_WALL)})
    info = {**info, **planner_info}
    clean, fooled = factory(), factory()
    clean.reset(info)
    fooled.reset(info)
    max_range = info["lidar_max_range"]
    angles = np.asarray(info["lidar_angles"])
    try:
        for step in range(steps):
            seen = observation.copy()
            if step == ghost_step:
                ahead = observation[0:2] * np.asarray(info["world_size"])  # goal - position
                bearing = float(np.arctan2(ahead[1], ahead[0]))
                order = np.argsort(np.abs(np.angle(np.exp(1j * (angles - bearing)))))
                beam = next(int(b) for b in order if seen[4 + b] >= 1.0)
                seen[4 + beam] = 0.5 / max_range
            action, _ = clean.predict(observation)
            other, _ = fooled.predict(seen)
            if not np.array_equal(action, other):
                return step, clean, fooled
            observation, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    finally:
        env.close()
    return steps, clean, fooled


@pytest.mark.parametrize("name", ["iapf", "dwa"])
def test_a_spurious_ghost_ahead_neither_brakes_nor_replans(name: str) -> None:
    first, clean, fooled = _ghost_lockstep(POLICIES[name], {"sensor_noise": BEAM_FAULTS})
    assert first == 50  # the same actions throughout
    assert len(fooled.plans) == len(clean.plans)
    # without the filter (exact sensing assumed) the same ghost changes the action at once
    first, _, _ = _ghost_lockstep(POLICIES[name], {"sensor_noise": None})
    assert first == 25


def _dropped_near(factory: Callable[[], ScriptedPolicy], planner_info: dict[str, Any],
                  near: float = 1.2, steps: int = 400) -> dict[str, Any]:
    """``mover_no_path`` (the start walled in by unknown obstacles, a mover heading for the
    robot) with every beam whose return is nearer than ``near`` [m] dropped ("no return") on
    three scans of every four; the final info."""
    env = gym.make("IAPF-Nav-v0")
    observation, info = env.reset(seed=0, options={"scenario": str(MOVER_NO_PATH)})
    policy = factory()
    policy.reset({**info, **planner_info})
    max_range = info["lidar_max_range"]
    try:
        for step in range(steps):
            seen = observation.copy()
            if step % 4 != 3:
                seen[4:][seen[4:] * max_range < near] = 1.0
            action, _ = policy.predict(seen)
            observation, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    finally:
        env.close()
    return info


@pytest.mark.parametrize("name", ["iapf", "dwa"])
def test_dropouts_on_what_is_near_do_not_drive_the_robot_into_it(name: str) -> None:
    assert not _dropped_near(POLICIES[name], {"sensor_noise": BEAM_FAULTS})["collision"]


def test_dropouts_taken_at_their_word_do_drive_iapf_into_the_mover() -> None:
    """The control of the test above: without the filter (exact sensing assumed) IAPF is hit
    (DWA, whose movers' prediction changes apart from this work, is left out). Three scans of
    four are dropped: with one of two, since the tracker cuts a cluster no circle fits, the
    mover has a track of its own apart from the wall, and with two of three, since the
    predictive step weighs a contact within its 3 s horizon above a full-speed side-step,
    IAPF gets away unfiltered."""
    assert _dropped_near(IAPFPolicy, {"sensor_noise": None})["collision"]


@pytest.mark.parametrize("name", ["iapf", "dwa"])
def test_dropouts_and_ghosts_in_the_env_do_not_stop_the_planners(name: str) -> None:
    """A fifth of the returns dropped and 2% ghosts, every scan: the robot still arrives
    without touching anything (each dropout is held, each ghost unconfirmed)."""
    env = gym.make("IAPF-Nav-v0", sensor_noise={"dropout": 0.2, "spurious": 0.02})
    observation, info = env.reset(seed=0, options={"scenario": str(UNKNOWN_WALL)})
    policy = POLICIES[name]()
    policy.reset(info)
    assert policy.scan_filter is not None and policy.scan_filter.hold_steps == 5
    terminated = truncated = False
    while not (terminated or truncated):
        action, _ = policy.predict(observation)
        observation, _, terminated, truncated, info = env.step(action)
    assert not info["collision"]
    assert info["is_success"]


def test_noisy_episodes_are_deterministic() -> None:
    kwargs = {"sensor_noise": "harsh"}
    assert _action_hash("iapf", "IAPF-Nav-Dynamic-v0", 5, 80, **kwargs) == _action_hash(
        "iapf", "IAPF-Nav-Dynamic-v0", 5, 80, **kwargs)
    assert _action_hash("dwa", "IAPF-Nav-Unknown-v0", 5, 80, **kwargs) != _action_hash(
        "dwa", "IAPF-Nav-Unknown-v0", 5, 80)
