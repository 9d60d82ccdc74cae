"""The disk action head (:class:`agents.rl.policies.DiskPolicy`): its mean keeps the network's
direction inside the unit disk where the box head's clip loses it, it keeps a gradient there,
a box model's weights load into it, and it trains, saves and loads through the project's loop."""

from __future__ import annotations

import math
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402

from agents.rl.config import PPOConfig  # noqa: E402
from agents.rl.loading import load_ppo  # noqa: E402
from agents.rl.policies import DiskPolicy, disk_squash  # noqa: E402
from agents.rl.train import train_ppo  # noqa: E402

ENV_ID = "IAPF-Nav-v0"
TINY = PPOConfig(n_steps=256, batch_size=128, n_epochs=2, eval_freq=1024, eval_episodes=2)


def test_the_squash_keeps_the_direction_inside_the_unit_disk() -> None:
    u = torch.tensor([[3.0, 1.0], [1.2, 1.1], [-40.0, 0.5], [0.05, -0.02], [0.0, 0.0]])
    mean = disk_squash(u)
    norms = torch.linalg.vector_norm(mean, dim=1)
    assert torch.all(norms <= 1.0) and torch.all(norms[:2] < 1.0)
    angles = torch.atan2(mean[:4, 1], mean[:4, 0])
    torch.testing.assert_close(angles, torch.atan2(u[:4, 1], u[:4, 0]))
    # (3, 1) and (1.2, 1.1) clip to the same box corner; squashed, they differ by 24 degrees
    assert abs(float(angles[0] - angles[1])) > math.radians(20)
    torch.testing.assert_close(norms[:4], torch.tanh(torch.linalg.vector_norm(u[:4], dim=1)))
    torch.testing.assert_close(mean[4], torch.zeros(2))  # 0 / 0 kept out


def test_the_squash_has_a_gradient_where_the_clip_has_none() -> None:
    u = torch.tensor([[2.0, 1.5], [0.0, 0.0]], requires_grad=True)
    # the speed (the norm) still answers to the network's output beyond the box
    torch.linalg.vector_norm(disk_squash(u), dim=1).sum().backward()
    assert u.grad is not None and torch.all(torch.isfinite(u.grad))
    assert float(torch.linalg.vector_norm(u.grad[0])) > 0.01
    clipped = torch.tensor([[2.0, 1.5]], requires_grad=True)
    torch.linalg.vector_norm(clipped.clamp(-1.0, 1.0), dim=1).sum().backward()
    assert clipped.grad is not None and float(clipped.grad.abs().sum()) == 0.0


def test_a_box_models_weights_load_into_the_disk_head(tmp_path: Path) -> None:
    env = gym.make(ENV_ID)
    box = PPO("MlpPolicy", env, seed=0, device="cpu")
    with torch.no_grad():  # a mean far outside the box, as in a trained box model
        box.policy.action_net.bias.copy_(torch.tensor([3.0, 1.0]))
    box.save(tmp_path / "box.zip")
    disk = PPO(DiskPolicy, env, seed=1, device="cpu")
    disk.set_parameters(str(tmp_path / "box.zip"), exact_match=True, device="cpu")
    observation, _ = env.reset(seed=0)
    box_action, _ = box.predict(observation, deterministic=True)
    disk_action, _ = disk.predict(observation, deterministic=True)
    obs_tensor = torch.as_tensor(observation[None])
    with torch.no_grad():
        raw = box.policy.get_distribution(obs_tensor).distribution.mean.numpy()[0]
    assert np.max(np.abs(raw)) > 1.0
    np.testing.assert_allclose(box_action, np.clip(raw, -1.0, 1.0), atol=1e-6)
    np.testing.assert_allclose(disk_action, raw * math.tanh(np.hypot(*raw)) / np.hypot(*raw),
                               atol=1e-5)


def test_the_disk_head_refuses_another_action_space() -> None:
    env = gym.make("IAPF-Nav-v0")
    env.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    with pytest.raises(ValueError, match="expected a 2-D action"):
        PPO(DiskPolicy, env, device="cpu")


def test_a_default_training_uses_the_disk_head_and_records_it(tmp_path: Path) -> None:
    result = train_ppo(ENV_ID, timesteps=512, n_envs=2, seed=0, out=tmp_path / "disk.zip",
                       vec_env="dummy", config=TINY,
                       progress_bar=False, tensorboard_log=None, evaluate=False)
    model = load_ppo(result.path)
    assert isinstance(model.policy, DiskPolicy)
    env = gym.make(ENV_ID)
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(8)])
    actions, _ = model.predict(observations, deterministic=True)
    assert np.all(np.hypot(actions[:, 0], actions[:, 1]) < 1.0)
    assert '"action_head": "disk"' in (tmp_path / "disk.md").read_text()


@pytest.mark.parametrize(("changes", "message"), [
    ({"action_head": "circle"}, "action_head: expected 'auto', 'box' or 'disk', got 'circle'"),
    ({"action_head": "disk", "algo": "recurrent_ppo"}, "expected 'disk' with algo='ppo'"),
    ({"action_head": "disk", "guided": True}, "guided=False"),
])
def test_bad_action_heads_are_clear_errors(changes: dict, message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        PPOConfig(**changes)


def test_auto_picks_the_disk_for_plain_holonomic_ppo_only() -> None:
    assert PPOConfig().action_head == "auto"
    assert PPOConfig().resolve_action_head().action_head == "disk"
    assert PPOConfig().resolve_action_head(diff=True).action_head == "box"
    assert PPOConfig(guided=True).resolve_action_head().action_head == "box"
    assert PPOConfig(algo="recurrent_ppo").resolve_action_head().action_head == "box"
    assert PPOConfig(action_head="box").resolve_action_head().action_head == "box"


def test_a_default_diff_training_keeps_the_box_head(tmp_path: Path) -> None:
    result = train_ppo("IAPF-Nav-Diff-v0", timesteps=256, n_envs=2, seed=0,
                       out=tmp_path / "diff.zip", vec_env="dummy", config=TINY,
                       progress_bar=False, tensorboard_log=None, evaluate=False)
    assert type(load_ppo(result.path).policy).__name__ == "ActorCriticPolicy"
    assert result.config["action_head"] == "box"


def test_the_disk_head_is_refused_for_the_diff_robot(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="expected 'box' or 'auto' for the differential-drive"):
        train_ppo("IAPF-Nav-Diff-v0", timesteps=256, n_envs=2, seed=0,
                  out=tmp_path / "diff.zip", vec_env="dummy",
                  config=TINY.replace(action_head="disk"), progress_bar=False,
                  tensorboard_log=None, evaluate=False)
