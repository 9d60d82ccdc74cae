"""PPO on the differential-drive robot: the goal features, the shaping and the load checks
read its observation layout (6 + n_beams, the goal offset in the robot's frame)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import iapf_gym  # noqa: F401
from agents.rl.config import PPOConfig
from agents.rl.envs import is_diff, lidar_start, make_vec_env
from agents.rl.features import GoalFeatures
from agents.rl.loading import check_env_fits, check_model_fits
from agents.rl.memory import PolicyMeta
from agents.rl.model import build_model

DIAGONAL = math.hypot(25.0, 20.0)


def test_diff_ids_are_recognised_and_their_lidar_starts_after_the_heading() -> None:
    assert is_diff(["IAPF-Nav-Trap-Diff-v0", "IAPF-Nav-Diff-v0"])
    assert not is_diff(["IAPF-Nav-v0"])
    env = gym.make("IAPF-Nav-Diff-v0")
    observation, info = env.reset(seed=1)
    start = lidar_start(observation.shape[0], len(info["lidar_angles"]))
    assert start == 6
    # the lidar block is what the env measured, the heading block is not lidar
    assert np.all(observation[start:] >= 0.0) and np.all(observation[start:] <= 1.0)
    assert observation[4] ** 2 + observation[5] ** 2 == pytest.approx(1.0, abs=1e-6)


def test_goal_features_scale_the_robot_frame_offset_by_the_diagonal() -> None:
    space = gym.make("IAPF-Nav-Diff-v0").observation_space
    features = GoalFeatures(space, diagonal=True)
    observation = torch.zeros((1, space.shape[0]))
    observation[0, 0:2] = torch.tensor([0.3, -0.4])
    out = features(observation)
    distance = 0.5 * DIAGONAL
    assert out[0, -3:-1].tolist() == pytest.approx([0.6, -0.8], abs=1e-6)
    assert out[0, -1].item() == pytest.approx(distance / (1 + distance), rel=1e-6)


def test_a_diff_model_gets_the_diagonal_and_the_shaping_skips_the_heading() -> None:
    config = PPOConfig(n_envs=4, n_steps=8, batch_size=32)
    venv = make_vec_env("IAPF-Nav-Diff-v0", 4, seed=0, config=config)
    try:
        model = build_model(venv, config, seed=0, diff=True)
        assert model.policy.features_extractor.scale.tolist() == pytest.approx(
            [DIAGONAL, DIAGONAL], rel=1e-6)
        assert venv.venv.lidar_start == 6  # VecMonitor over VecProximityPenalty
        venv.reset()
        _, _, _, infos = venv.step(np.zeros((4, 2), dtype=np.float32))
        # at rest far from obstacles the penalty is 0; with obs[4:] it would read cos/sin
        assert all(info["proximity_penalty"] >= 0.0 for info in infos)
        check_model_fits(model, "diff.zip", PolicyMeta())  # a diff model loads
        _, info = gym.make("IAPF-Nav-Diff-v0").reset(seed=0)
        check_env_fits(model, PolicyMeta(), info)
        _, holonomic = gym.make("IAPF-Nav-v0").reset(seed=0)
        with pytest.raises(ValueError, match="holonomic robot's 36"):
            check_env_fits(model, PolicyMeta(), holonomic)
    finally:
        venv.close()
