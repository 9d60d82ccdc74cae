"""The near-range features (``PPOConfig.near_range``) and the graft that starts a run with
them from a model trained without: the nearness values, the widened network computing what
the saved one did, and the refusals."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.save_util import load_from_zip_file

from agents.rl.config import PPOConfig
from agents.rl.envs import make_vec_env
from agents.rl.features import GoalFeatures
from agents.rl.graft import graft_parameters, saved_near_range
from agents.rl.loading import load_ppo
from agents.rl.model import build_model
from agents.rl.train import train_ppo

TINY = {"n_steps": 32, "batch_size": 64, "n_epochs": 1, "eval_freq": 10_000,
        "eval_episodes": 2}
SPACE = gym.spaces.Box(-1.0, 1.0, shape=(36,), dtype=np.float32)


def _train(path: Path, config: PPOConfig, init: Path | None = None, seed: int = 1):
    return train_ppo("IAPF-Nav-v0", timesteps=64, n_envs=2, seed=seed, out=path,
                     config=config, init=init, progress_bar=False, tensorboard_log=None,
                     evaluate=False)


def _read(path: Path) -> tuple[dict, dict]:
    """A zip's data and parameters, as ``--init`` reads them."""
    data, params, _ = load_from_zip_file(str(path), device="cpu")
    return data, params


@pytest.fixture(scope="module")
def base_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _train(tmp_path_factory.mktemp("graft") / "base.zip", PPOConfig(**TINY)).path


def _clutter_observations(count: int = 8) -> np.ndarray:
    env = gym.make("IAPF-Nav-Clutter-v0")
    rows = []
    for seed in range(count):
        observation, _ = env.reset(seed=seed)
        for _ in range(15):  # drive toward the goal until something is near
            observation, *_ = env.step(observation[:2] / np.abs(observation[:2]).max())
        rows.append(observation)
    return np.stack(rows)


def test_nearness_is_one_at_a_touch_zero_beyond_the_range_and_linear_between() -> None:
    features = GoalFeatures(SPACE, near_range=1.0)
    assert features.features_dim == 36 + 3 + 32
    observation = torch.ones((1, 36))
    observation[0, :2] = torch.tensor([0.2, 0.1])
    metres = {0: 0.2, 1: 0.7, 2: 1.2, 3: 1.5, 4: 0.1}  # beam -> range [m]
    for beam, value in metres.items():
        observation[0, 4 + beam] = value / 5.0
    near = features(observation)[0, -32:]
    # clearance = range - 0.2 m: 0 (a touch), 0.5, 1.0 (the range), 1.3, and -0.1 (clamped)
    assert near[:5].tolist() == pytest.approx([1.0, 0.5, 0.0, 0.0, 1.0], abs=1e-6)
    assert near[5:].abs().max().item() == 0.0  # no return within 5 m
    plain = GoalFeatures(SPACE)
    assert plain.features_dim == 39  # off by default: every saved model's input
    torch.testing.assert_close(features(observation)[:, :39], plain(observation))


def test_nearness_reads_the_newest_frame_and_the_diff_robots_lidar() -> None:
    diff = GoalFeatures(gym.spaces.Box(-1.0, 1.0, shape=(38,)), diagonal=True,
                        near_range=0.5, lidar_start=6)
    observation = torch.ones((1, 38))
    observation[0, 4:6] = 0.0  # cos, sin of the heading: not lidar
    observation[0, 6] = 0.45 / 5.0  # clearance 0.25 m
    assert diff(observation)[0, -32:][0].item() == pytest.approx(0.5, abs=1e-6)
    stacked = GoalFeatures(gym.spaces.Box(-1.0, 1.0, shape=(72,)), frame_size=36,
                           near_range=1.0)
    frames = torch.ones((1, 72))
    frames[0, 4] = 0.2 / 5.0  # the older frame touches
    frames[0, 36 + 5] = 0.7 / 5.0  # the newest frame: beam 1 at 0.5 m clearance
    near = stacked(frames)[0, -32:]
    assert near[0].item() == 0.0 and near[1].item() == pytest.approx(0.5, abs=1e-6)


@pytest.mark.parametrize("kwargs", [{"near_range": -1.0}, {"near_range": float("nan")},
                                    {"near_range": 1.0, "lidar_start": 36}])
def test_bad_near_arguments_are_refused(kwargs: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs)) if len(kwargs) == 1
                       else "lidar_start"):
        GoalFeatures(SPACE, **kwargs)


def test_config_refuses_near_features_without_goal_features() -> None:
    with pytest.raises(ValueError, match="near_range: expected goal_features=True"):
        PPOConfig(near_range=1.0, goal_features=False)
    with pytest.raises(ValueError, match="near_range: expected a non-negative"):
        PPOConfig(near_range=-0.5)


def test_the_grafted_network_computes_what_the_saved_one_did(base_model: Path) -> None:
    config = PPOConfig(**TINY, near_range=1.0)
    venv = make_vec_env("IAPF-Nav-v0", 2, seed=0, config=config)
    try:
        model = build_model(venv, config, seed=0)
        assert graft_parameters(model, _read(base_model)[1]) == 32
    finally:
        venv.close()
    saved = load_ppo(base_model)
    observations = _clutter_observations()
    near = model.policy.features_extractor(torch.as_tensor(observations))[:, -32:]
    assert near.max().item() > 0.1  # the new inputs are not zero: their weights must be
    np.testing.assert_array_equal(model.predict(observations, deterministic=True)[0],
                                  saved.predict(observations, deterministic=True)[0])
    with torch.no_grad():
        torch.testing.assert_close(
            model.policy.predict_values(torch.as_tensor(observations)),
            saved.policy.predict_values(torch.as_tensor(observations)))
    first = model.policy.state_dict()["mlp_extractor.policy_net.0.weight"]
    assert first.shape[1] == 71 and first[:, 39:].abs().max().item() == 0.0


def test_a_run_with_near_features_starts_from_a_plain_model(base_model: Path,
                                                            tmp_path: Path) -> None:
    result = _train(tmp_path / "near.zip", PPOConfig(**TINY, near_range=1.0), base_model)
    assert result.config["near_range"] == 1.0
    assert saved_near_range(_read(result.path)[0]) == 1.0
    assert saved_near_range(_read(base_model)[0]) == 0.0
    model = load_ppo(result.path)  # loads and acts on the env's raw observation
    assert model.policy.features_extractor.near_range == 1.0
    actions = model.predict(_clutter_observations(2), deterministic=True)[0]
    assert actions.shape == (2, 2) and np.isfinite(actions).all()
    # and the other way round, or another range, is refused
    for config in (PPOConfig(**TINY), PPOConfig(**TINY, near_range=0.5)):
        with pytest.raises(ValueError, match="near features"):
            _train(tmp_path / "back.zip", config, result.path, seed=2)


def test_graft_refuses_another_network(base_model: Path) -> None:
    config = PPOConfig(**TINY, near_range=1.0, net_arch=(64, 64))
    venv = make_vec_env("IAPF-Nav-v0", 2, seed=0, config=config)
    try:
        model = build_model(venv, config, seed=0)
        with pytest.raises(ValueError, match=r"init: expected .* of shape"):
            graft_parameters(model, _read(base_model)[1])
    finally:
        venv.close()
