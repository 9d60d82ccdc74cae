"""Pure pursuit of the global layer's lookahead point (:mod:`agents.planners.pursuit`): full
speed at the lookahead point, still without a path, the very base action of ``ppo-guided``'s
residual without the shield, deterministic, and with the shield free of collisions."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.evaluation.harness import EpisodeTask, resolve_suite
from agents.evaluation.harness import run_episode as harness_episode
from agents.planners.global_layer import GlobalLayer, GlobalLayerParams
from agents.planners.policy import EpisodeInfo, decode_observation
from agents.planners.pursuit import PursuitPolicy
from agents.rl.guided import GUIDE_SIZE, GuidedObservation, pursuit_action
from tests.planners.helpers import run_episode

OPEN: dict[str, object] = {  # no obstacles, start and goal beyond the filter's reach of walls
    "name": "open", "size": [12.0, 8.0], "robot_radius": 0.2, "start": [2.0, 2.0],
    "goal": [10.0, 6.0], "obstacles": []}


def _walled_in_goal() -> dict[str, object]:
    """A goal inside a ring of overlapping known obstacles: no path on the known map."""
    angles = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    return {"name": "walled-in goal", "size": [25.0, 20.0], "robot_radius": 0.2,
            "start": [4.0, 4.0], "goal": [20.0, 12.0],
            "obstacles": [{"center": [20.0 + 1.5 * math.cos(a), 12.0 + 1.5 * math.sin(a)],
                           "radius": 0.5} for a in angles]}


@pytest.mark.parametrize("shield", [False, True])
def test_without_obstacles_it_runs_at_full_speed_at_the_lookahead_point(shield: bool) -> None:
    env = gym.make("IAPF-Nav-v0")
    observation, info = env.reset(seed=0, options={"scenario": OPEN})
    policy = PursuitPolicy(shield=shield)
    policy.reset(info)
    episode = EpisodeInfo.from_info(info)
    reference = GlobalLayer(GlobalLayerParams())  # the same layer, fed by hand
    reference.reset(episode)
    lookahead = GlobalLayerParams().lookahead
    full_speed = slowing = 0
    terminated = truncated = False
    step = 0
    while not (terminated or truncated):
        action, _ = policy.predict(observation)
        perception = decode_observation(episode, observation)
        target = reference.update(perception.position, perception.ranges, step).target
        assert target is not None
        offset = (target - perception.position) / lookahead
        norm = float(np.linalg.norm(offset))
        # full speed straight at the point, slower within a lookahead of the goal
        np.testing.assert_allclose(action, offset / max(norm, 1.0), atol=1e-6)
        if norm >= 1.0 - 1e-6:
            assert float(np.linalg.norm(action)) == pytest.approx(1.0, abs=1e-6)
            full_speed += 1
        else:
            slowing += 1
        observation, _, terminated, truncated, info = env.step(action)
        step += 1
    assert info["is_success"]
    assert full_speed > 75 and slowing > 0  # 8.9 m at 1 m/s and 10 Hz, the last 0.8 m slower
    env.close()


@pytest.mark.parametrize("shield", [False, True])
def test_without_a_path_the_command_is_zero(shield: bool) -> None:
    env = gym.make("IAPF-Nav-v0")
    observation, info = env.reset(seed=0, options={"scenario": _walled_in_goal()})
    policy = PursuitPolicy(shield=shield)
    policy.reset(info)
    assert policy.status == "stopped" and policy.path is None
    for _ in range(5):
        action, _ = policy.predict(observation)
        np.testing.assert_array_equal(action, [0.0, 0.0])
        observation, *_ = env.step(action)
    env.close()
    # a layer stopped mid-episode: the same
    env = gym.make("IAPF-Nav-v0")
    observation, info = env.reset(seed=0, options={"scenario": OPEN})
    policy.reset(info)
    assert np.linalg.norm(policy.predict(observation)[0]) > 0.9
    policy.stop("test: no path")
    np.testing.assert_array_equal(policy.predict(observation)[0], [0.0, 0.0])
    env.close()


@pytest.mark.parametrize("seed", [0, 4])
def test_unshielded_pursuit_is_ppo_guideds_base_action(seed: int) -> None:
    # ppo-guided's layer and guide entries, on the env the policy drives
    env = GuidedObservation(gym.make("IAPF-Nav-Unknown-v0"))
    observation, info = env.reset(seed=seed)
    policy = PursuitPolicy(shield=False)
    policy.reset(info)
    base = EpisodeInfo.from_info(info).observation_size
    moved = 0
    for _ in range(200):
        action, _ = policy.predict(observation[:base])
        np.testing.assert_allclose(action, pursuit_action(observation[-GUIDE_SIZE:]),
                                   atol=1e-6)
        moved += int(np.linalg.norm(action) > 0.5)
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert moved > 50 and policy.replans  # it went somewhere, and replanned on the way
    env.close()


def test_same_seed_same_episode() -> None:
    policy = PursuitPolicy()
    first = run_episode(policy, "IAPF-Nav-Dynamic-v0", seed=3)
    again = run_episode(policy, "IAPF-Nav-Dynamic-v0", seed=3)  # reset clears the shield too
    fresh = run_episode(PursuitPolicy(), "IAPF-Nav-Dynamic-v0", seed=3)
    for other in (again, fresh):
        np.testing.assert_array_equal(first.positions, other.positions)
        np.testing.assert_array_equal(first.actions, other.actions)
        assert first.outcome == other.outcome
    other_seed = run_episode(PursuitPolicy(), "IAPF-Nav-Dynamic-v0", seed=4)
    assert not np.array_equal(first.positions[:10], other_seed.positions[:10])


def test_shielded_pursuit_does_not_collide_on_unknown_obstacles() -> None:
    suite = resolve_suite("IAPF-Nav-Unknown-v0")[0]
    differs = 0
    for seed in range(6):
        shielded = harness_episode(EpisodeTask("pursuit-shield", suite, seed)).record
        assert not shielded.collision and shielded.min_clearance >= 0.0, (seed, shielded)
        bare = harness_episode(EpisodeTask("pursuit", suite, seed)).record
        differs += int(dataclasses.replace(bare, policy="", compute_ms_per_step=0.0)
                       != dataclasses.replace(shielded, policy="", compute_ms_per_step=0.0))
    assert differs > 0  # the shield acted on some of these episodes
