"""RLlib PPO over the native vector env on a local Ray instance (issue 16): the episodes RLlib
records equal those of single ``gym.make`` envs, in the driver's env runner and in a worker
process, and ``algo.train()`` runs.

These tests need ``ray[rllib]``, which pins its own Gymnasium (1.2.2 for ray 2.60): they run in
their own venv, ``make test-rllib`` (``.venv-rllib``), and the main run leaves this folder out
(``--ignore=tests/rllib`` in pyproject's pytest options) instead of skipping it. So nothing here
skips itself: a missing ray is an import error.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import ray
import torch
from gymnasium.vector import AutoresetMode
from ray.rllib.algorithms.ppo import PPOConfig

import iapf_gym  # noqa: F401  (the driver's own env runner: the plain id)

SEED = 7
LIMIT = 40  # an extra TimeLimit on both sides: many truncations, and collisions before them


@pytest.fixture(scope="module", autouse=True)
def local_ray() -> Iterator[None]:
    # the driver's env runner and learner run here: one torch thread (two spin against a
    # loaded 2-core machine, 50x slower per update); Ray gives its workers one already
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    yield
    ray.shutdown()
    torch.set_num_threads(threads)


def _tag_env_index(*, episode: Any, env_index: int, **_: Any) -> None:
    """Which sub-env an episode ran in (RLlib's episodes do not say)."""
    episode.custom_data["env_index"] = env_index


def _config(env: str, num_envs: int, runners: int, limit: int | None = LIMIT,
            **env_config: Any) -> PPOConfig:
    if limit is not None:
        env_config["max_episode_steps"] = limit
    return (PPOConfig()
            .environment(env, env_config=env_config,
                         # the raw actions reach the env, which clips them itself, so the
                         # actions RLlib records are exactly what the env was given
                         normalize_actions=False, clip_actions=False)
            .env_runners(num_env_runners=runners, num_envs_per_env_runner=num_envs,
                         gym_env_vectorize_mode="vector_entry_point")
            .callbacks(on_episode_start=_tag_env_index)
            .training(train_batch_size_per_learner=256, minibatch_size=128, num_epochs=1)
            .debugging(seed=SEED))


def _chains(episodes: list[Any]) -> dict[int, list[Any]]:
    """The episodes of each sub-env, in order (completion order is chronological in one)."""
    chains: dict[int, list[Any]] = defaultdict(list)
    for episode in episodes:
        chains[episode.custom_data["env_index"]].append(episode)
    return chains


def _check_against_single_envs(episodes: list[Any], num_envs: int, seed: int,
                               limit: int | None = LIMIT) -> list[str]:
    """Replay every recorded episode's actions on single ``gym.make`` envs, env i reset with
    ``seed + i`` and then unseeded (the vector env's autoreset): every observation, reward,
    flag and the length must match. Returns the mismatches."""
    chains = _chains(episodes)
    assert set(chains) <= set(range(num_envs))
    problems = []
    for index, chain in sorted(chains.items()):
        env = gym.make("IAPF-Nav-v0", max_episode_steps=limit)
        for k, episode in enumerate(chain):
            name = f"env {index} episode {k}"
            observations = np.asarray(episode.get_observations())
            actions = np.asarray(episode.get_actions())
            rewards = np.asarray(episode.get_rewards())
            first, _ = env.reset(seed=seed + index if k == 0 else None)
            if not np.array_equal(observations[0], first):
                problems.append(f"{name}: first observation differs")
            if not np.all(observations[0][2:4] == 0.0):
                problems.append(f"{name}: does not start at rest ({observations[0][2:4]})")
            for t, action in enumerate(actions):
                observation, reward, terminated, truncated, _ = env.step(action)
                done = terminated or truncated
                if not (np.array_equal(observation, observations[t + 1])
                        and reward == pytest.approx(rewards[t], abs=1e-6)):
                    problems.append(f"{name}: step {t + 1} differs")
                    break
                if done != (t == len(actions) - 1):
                    problems.append(f"{name}: length {len(episode)}, the single env's "
                                    f"episode {'ends' if done else 'goes on'} at {t + 1}")
                    break
                if done and (terminated, truncated) != (episode.is_terminated,
                                                        episode.is_truncated):
                    problems.append(f"{name}: terminated/truncated differ")
        env.close()
    return problems


def test_driver_env_runner_records_the_single_envs_episodes() -> None:
    num_envs = 8
    algo = _config("IAPF-Nav-v0", num_envs, runners=0).build_algo()
    try:
        episodes = algo.env_runner.sample(num_episodes=40, explore=True)
        assert len(episodes) >= 40
        lengths = [len(episode) for episode in episodes]
        # both ends are exercised: collisions or arrivals, and truncations at the limit
        assert any(episode.is_terminated for episode in episodes)
        assert any(episode.is_truncated for episode in episodes) and max(lengths) == LIMIT
        assert max(len(chain) for chain in _chains(episodes).values()) >= 2  # autoresets
        assert _check_against_single_envs(episodes, num_envs, SEED) == []
        # and one PPO iteration over the same env runner
        result = algo.train()
        assert result["env_runners"]["num_env_steps_sampled"] >= 256
    finally:
        algo.stop()


def test_full_length_episodes_keep_the_scenarios_own_limit() -> None:
    # no extra TimeLimit: the env truncates by the scenario's 1,000 steps (the issue saw 999)
    num_envs = 4  # with this seed: three collisions (98, 912, 965 steps) and one truncation
    algo = _config("IAPF-Nav-v0", num_envs, runners=0, limit=None).build_algo()
    try:
        episodes = algo.env_runner.sample(num_episodes=4, explore=True)
        assert any(len(episode) == 1000 and episode.is_truncated for episode in episodes)
        assert _check_against_single_envs(episodes, num_envs, SEED, limit=None) == []
    finally:
        algo.stop()


def test_same_step_autoreset_is_what_the_check_catches() -> None:
    # the bug the default fixes (issue 16): RLlib assumes NEXT_STEP; under SAME_STEP each
    # episode lost its first transition and began with the previous one's last observation
    num_envs = 4
    algo = _config("IAPF-Nav-v0", num_envs, runners=0,
                   autoreset_mode=AutoresetMode.SAME_STEP).build_algo()
    try:
        episodes = algo.env_runner.sample(num_episodes=12, explore=True)
        problems = _check_against_single_envs(episodes, num_envs, SEED)
        assert any("first observation differs" in problem for problem in problems)
    finally:
        algo.stop()


def test_a_worker_process_makes_the_env_by_the_prefixed_id_and_trains() -> None:
    # a Ray worker never imports iapf_gym, so the plain id is NameNotFound there; the
    # "iapf_gym:" prefix makes Gymnasium import the package (and so register the ids) first
    num_envs = 4
    algo = _config("iapf_gym:IAPF-Nav-v0", num_envs, runners=1).build_algo()
    try:
        (episodes,) = algo.env_runner_group.foreach_env_runner(
            lambda runner: runner.sample(num_episodes=12, explore=True),
            local_env_runner=False)
        assert len(episodes) >= 12
        # Ray seeds worker w with seed + w
        assert _check_against_single_envs(episodes, num_envs, SEED + 1) == []
        result = algo.train()
        assert result["env_runners"]["num_env_steps_sampled"] >= 256
    finally:
        algo.stop()

