"""iapf_gym.wrappers.TimeFeature: the time feature for a per-scenario step limit (issue 16),
where Gymnasium's TimeAwareObservation refuses the env (no max_episode_steps in the spec)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RecordVideo, TimeAwareObservation

import iapf_gym  # noqa: F401
from iapf_gym.wrappers import TimeFeature


def _open_world(max_steps: int) -> dict[str, Any]:
    """An empty world in which standing still ends the episode only by its step limit."""
    return {"name": "open", "size": [10.0, 10.0], "robot_radius": 0.2, "start": [1.0, 1.0],
            "goal": [9.0, 9.0], "obstacles": [], "max_steps": max_steps}


def _stand(env: gym.Env, steps: int) -> list[tuple[np.ndarray, bool]]:
    out = []
    for _ in range(steps):
        observation, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        assert not terminated
        out.append((observation, truncated))
    return out


def test_gymnasiums_time_aware_observation_refuses_the_env() -> None:
    # the reason for the wrapper: the limit is the scenario's, not the spec's
    with pytest.raises(ValueError, match="max_episode_steps"):
        TimeAwareObservation(gym.make("IAPF-Nav-v0"))


@pytest.mark.parametrize("remaining", [True, False])
def test_the_feature_follows_each_episodes_own_limit(remaining: bool) -> None:
    env = TimeFeature(gym.make("IAPF-Nav-v0"), remaining=remaining)
    space = env.observation_space
    assert space.shape == (37,) and space.dtype == np.float32
    assert space.low[-1] == 0.0 and space.high[-1] == 1.0
    np.testing.assert_array_equal(space.low[:-1], env.env.observation_space.low)
    start = 1.0 if remaining else 0.0
    sign = -1.0 if remaining else 1.0
    for limit in (7, 20, 7):  # a long episode after a short one, and back: the limit per reset
        observation, info = env.reset(seed=limit, options={"scenario": _open_world(limit)})
        assert info["max_episode_steps"] == limit
        assert observation[-1] == start and space.contains(observation)
        steps = _stand(env, limit)
        for t, (observation, truncated) in enumerate(steps, start=1):
            assert space.contains(observation)
            assert observation[-1] == pytest.approx(start + sign * t / limit, abs=1e-6)
            assert truncated == (t == limit)
        assert observation[-1] == 1.0 - start  # reached exactly at the truncating step


def test_the_raw_observation_is_unchanged_and_a_generated_suite_works() -> None:
    wrapped, plain = TimeFeature(gym.make("IAPF-Nav-Trap-v0")), gym.make("IAPF-Nav-Trap-v0")
    observation, info = wrapped.reset(seed=3)
    reference, _ = plain.reset(seed=3)
    np.testing.assert_array_equal(observation[:-1], reference)
    limit = info["max_episode_steps"]
    for t in range(1, 6):
        action = np.array([0.2, 0.1], np.float32)
        observation, *_ = wrapped.step(action)
        reference, *_ = plain.step(action)
        np.testing.assert_array_equal(observation[:-1], reference)
        assert observation[-1] == pytest.approx(1.0 - t / limit)
        assert wrapped.time_feature == pytest.approx(1.0 - t / limit)


def test_in_a_gymnasium_vector_env_each_env_keeps_its_own_clock() -> None:
    envs = gym.make_vec("IAPF-Nav-v0", num_envs=2, vectorization_mode="sync",
                        wrappers=[TimeFeature])
    assert envs.single_observation_space.shape == (37,)
    observations, _ = envs.reset(seed=0, options={"scenario": _open_world(4)})
    assert observations[:, -1].tolist() == [1.0, 1.0]
    for t in range(1, 5):
        observations, _, _, truncated, _ = envs.step(np.zeros((2, 2), np.float32))
        np.testing.assert_allclose(observations[:, -1], 1.0 - t / 4, atol=1e-6)
    assert truncated.all()
    observations, *_ = envs.step(np.zeros((2, 2), np.float32))  # NEXT_STEP: the reset step
    assert observations[:, -1].tolist() == [1.0, 1.0]
    envs.close()


def test_it_refuses_a_space_or_info_it_cannot_extend() -> None:
    with pytest.raises(ValueError, match="flat Box"):
        TimeFeature(_DictEnv())
    env = TimeFeature(_NoLimitEnv())
    with pytest.raises(RuntimeError, match="reset"):
        _ = env.time_feature
    with pytest.raises(ValueError, match="max_episode_steps"):
        env.reset()


class _DictEnv(gym.Env):
    observation_space = gym.spaces.Dict({"x": gym.spaces.Box(0, 1, (2,))})
    action_space = gym.spaces.Discrete(2)


class _NoLimitEnv(gym.Env):
    observation_space = gym.spaces.Box(0, 1, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        return np.zeros(2, np.float32), {}


def test_record_video_writes_an_mp4_for_a_short_episode(tmp_path: Path) -> None:
    # RecordVideo needs moviepy: the video extra (and the test extra, so this never skips)
    folder = tmp_path / "videos"
    env = RecordVideo(gym.make("IAPF-Nav-v0", render_mode="rgb_array"), str(folder),
                      episode_trigger=lambda episode: True, name_prefix="nav")
    env.reset(seed=0, options={"scenario": _open_world(12)})
    truncated = False
    while not truncated:
        *_, terminated, truncated, _ = env.step(np.array([0.5, 0.5], np.float32))
        assert not terminated
    env.close()
    videos = sorted(folder.glob("*.mp4"))
    assert [video.name for video in videos] == ["nav-episode-0.mp4"]
    data = videos[0].read_bytes()
    assert len(data) > 1000 and data[4:8] == b"ftyp"  # an MP4 container
