"""Wrappers for what Gymnasium's own cannot express about this env.

:class:`TimeFeature` is the time feature for a per-scenario step limit.
``gymnasium.wrappers.TimeAwareObservation`` refuses these envs: it reads one fixed limit from
``env.spec.max_episode_steps``, and the ids are registered without one because the limit is
the scenario's (``info["max_episode_steps"]`` at reset, see
:meth:`iapf_gym.scenario.Scenario.max_episode_steps`). The wrapper reads that limit from every
reset's info instead, so a mixture of short and long scenarios gets the right fraction in each
episode.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["TimeFeature"]


class TimeFeature(gym.ObservationWrapper[np.ndarray, Any, np.ndarray]):
    """Append the episode's time, as a fraction of its own step limit, to the observation.

    The feature is ``1 - t / limit`` (the remaining fraction, as sb3-contrib's
    ``TimeFeatureWrapper`` and Pardo et al., "Time Limits in Reinforcement Learning", 2018) or,
    with ``remaining=False``, ``t / limit`` (the elapsed fraction, as Gymnasium's
    ``TimeAwareObservation(normalize_time=True)``), where ``t`` is the steps taken since the
    last reset and ``limit`` that reset's ``info["max_episode_steps"]``. So it is 1 (or 0) at
    reset, moves by ``1 / limit`` per step and reaches 0 (or 1) at the step that truncates;
    clipped to [0, 1] if a caller steps past the limit. The observation space is the wrapped
    ``Box`` with one more entry, bounded by [0, 1], of the same dtype.

    Example::

        env = TimeFeature(gym.make("IAPF-Nav-v0"))       # Box(float32, (37,))
        envs = gym.make_vec("IAPF-Nav-v0", num_envs=8, vectorization_mode="sync",
                            wrappers=[TimeFeature])

    A ``TimeLimit`` from ``gym.make(id, max_episode_steps=N)`` is not seen: the feature
    follows the scenario's limit (the env truncates at the smaller of the two).
    """

    def __init__(self, env: gym.Env[np.ndarray, Any], remaining: bool = True) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"TimeFeature: expected a flat Box observation space, got {space}")
        dtype = space.dtype
        self.observation_space = spaces.Box(
            np.append(space.low, 0.0).astype(dtype), np.append(space.high, 1.0).astype(dtype),
            dtype=dtype)
        self.remaining = bool(remaining)
        self._elapsed = 0
        self._limit: int | None = None

    @property
    def time_feature(self) -> float:
        """The feature's current value (what the last observation ends with)."""
        if self._limit is None:
            raise RuntimeError("TimeFeature: call reset() before reading the time feature")
        fraction = min(1.0, self._elapsed / self._limit)
        return 1.0 - fraction if self.remaining else fraction

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        limit = info.get("max_episode_steps")
        if limit is None or int(limit) < 1:
            raise ValueError(f"TimeFeature: expected info['max_episode_steps'] >= 1 at reset "
                             f"(the scenario's step limit), got {limit!r}")
        self._limit, self._elapsed = int(limit), 0
        return self.observation(observation), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._elapsed += 1
        return self.observation(observation), reward, terminated, truncated, info

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.append(observation, self.time_feature).astype(self.observation_space.dtype,
                                                                copy=False)
