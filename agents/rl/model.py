"""A fresh model for training: :func:`build_model`, a stable-baselines3 ``PPO`` or sb3-contrib
``RecurrentPPO`` with :class:`agents.rl.config.PPOConfig`'s network and hyper-parameters (and
:class:`agents.rl.features.GoalFeatures` as its features extractor), keeping the env's training
seeds.

This module imports torch and stable-baselines3 at the top; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from agents.rl.config import PPOConfig
from agents.rl.features import GoalFeatures

__all__ = ["build_model"]


def build_model(env: VecEnv, config: PPOConfig, seed: int,
                tensorboard_log: str | None = None, verbose: int = 0, diff: bool = False) -> Any:
    """A fresh PPO (or sb3-contrib ``RecurrentPPO``, ``config.algo``) on ``env`` with
    ``config``; the env's training seeds are kept.

    :param diff: the env runs the differential-drive robot, whose goal offset is in the robot's
        frame over the world's diagonal (:class:`agents.rl.features.GoalFeatures`)."""
    torch.set_num_threads(config.torch_threads)
    activation = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[config.activation]
    policy_kwargs: dict[str, Any] = {
        "net_arch": {"pi": list(config.net_arch), "vf": list(config.net_arch)},
        "activation_fn": activation,
        "log_std_init": config.log_std_init,
    }
    if config.goal_features:
        policy_kwargs["features_extractor_class"] = GoalFeatures
        policy_kwargs["features_extractor_kwargs"] = {"world_size": list(config.world_size)}
        if diff:
            policy_kwargs["features_extractor_kwargs"]["diagonal"] = True
        if config.frame_stack > 1:  # the goal features of the newest frame
            policy_kwargs["features_extractor_kwargs"]["frame_size"] = int(
                env.observation_space.shape[0]) // config.frame_stack
        if config.near_range > 0:
            policy_kwargs["features_extractor_kwargs"].update(
                near_range=config.near_range, lidar_start=6 if diff else 4,
                lidar_scale=config.lidar_scale, robot_radius=config.robot_radius)
    # PPO(seed=...) re-seeds the env with seed + i, which would put the workers on the test
    # seeds; remember the training seeds and put them back
    seeds = list(getattr(_base_venv(env), "_seeds", []))
    algo: Any = PPO
    policy: Any = "MlpPolicy"
    if config.resolve_action_head(diff).action_head == "disk":
        from agents.rl.policies import DiskPolicy

        policy = DiskPolicy
    if config.algo == "recurrent_ppo":
        from sb3_contrib import RecurrentPPO  # the rl extra

        algo, policy = RecurrentPPO, "MlpLstmPolicy"
        policy_kwargs["lstm_hidden_size"] = config.lstm_hidden_size
    model = algo(policy, env, n_steps=config.n_steps, batch_size=config.batch_size,
                n_epochs=config.n_epochs, learning_rate=config.learning_rate,
                gamma=config.gamma, gae_lambda=config.gae_lambda, clip_range=config.clip_range,
                ent_coef=config.ent_coef, vf_coef=config.vf_coef,
                max_grad_norm=config.max_grad_norm, policy_kwargs=policy_kwargs,
                tensorboard_log=tensorboard_log, seed=seed, device="cpu", verbose=verbose)
    if seeds and seeds[0] is not None:
        env.seed(int(seeds[0]))
    return model


def _base_venv(env: VecEnv) -> VecEnv:
    while hasattr(env, "venv"):
        env = env.venv
    return env
