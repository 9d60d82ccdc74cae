"""The env under stock stable-baselines3, as a user would run it without our adapter (issue 16):
its env checker, SAC on ``gym.make``, and PPO over SB3's own vector env with the time feature.
(Our adapter, NativeVecEnv, is tested in test_vec.py; Gymnasium's vector wrappers over the
native vector env in tests/env/test_autoreset.py; RLlib in tests/rllib, its own venv.)"""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env

import iapf_gym  # noqa: F401
from iapf_gym.wrappers import TimeFeature


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    # SAC's 250 updates took 300 s with torch's two threads spinning on a loaded 2-core
    # machine, about 10 s with one
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_sb3s_env_checker_accepts_the_env_and_the_time_feature() -> None:
    check_env(gym.make("IAPF-Nav-v0").unwrapped, warn=True)
    check_env(TimeFeature(gym.make("IAPF-Nav-Trap-v0")), warn=True)


def test_sac_learns_a_few_hundred_steps_on_gym_make() -> None:
    env = gym.make("IAPF-Nav-v0")
    model = SAC("MlpPolicy", env, learning_starts=50, seed=0, verbose=0)
    model.learn(300)
    assert model.num_timesteps == 300
    assert model.replay_buffer.size() == 300
    observation, _ = env.reset(seed=1)
    action, _ = model.predict(observation, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
    env.close()


def test_ppo_over_sb3s_own_vector_env_with_the_time_feature() -> None:
    envs = make_vec_env("IAPF-Nav-v0", n_envs=2, seed=0, wrapper_class=TimeFeature)
    assert envs.observation_space.shape == (37,)
    model = PPO("MlpPolicy", envs, n_steps=64, batch_size=64, n_epochs=1, seed=0, verbose=0)
    model.learn(128)
    assert model.num_timesteps == 128
    envs.close()
