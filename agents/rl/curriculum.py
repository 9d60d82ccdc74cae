"""Sampling the training suite of each episode for learnability (issue 12, item 1).

With ``--curriculum learnability`` every training worker of a mixture runs all the mixture's
suites and draws the suite of each new episode with probability proportional to

    base_weight * max(p * (1 - p), floor)

where ``p`` is the suite's success rate over its last ``window`` training episodes (0.5 until
``min_episodes`` have finished): the variance of a Bernoulli outcome, largest where the policy
succeeds half of the time, near zero where it always or never does. This is the
"sampling for learnability" of Rutherford et al. 2024 ("No Regrets: Investigating and
Improving Regret Approximations for Curriculum Discovery", the JaxNav paper), here at the level
of suites rather than single levels; the ``floor`` (0.05 by default, a fifth of the largest
possible 0.25) keeps a mastered suite in the mix so it is not forgotten.

:class:`Curriculum` holds the statistics; :class:`SuiteSampler` is one worker (a ``gym.Env``
over one env per suite). Workers built in one process (``DummyVecEnv``) share one
``Curriculum``; ``SubprocVecEnv`` workers each get a copy and learn from their own episodes.
The draw uses the worker's own generator, seeded at its first ``reset``, so the same seed gives
the same sequence of suites.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["Curriculum", "SuiteSampler"]


class Curriculum:
    """Per-suite recent success and the learnability weights.

    :param suites: the mixture's env ids.
    :param base_weights: the mixture's weights (same order); uniform by default.
    :param window: training episodes per suite the success rate is taken over.
    :param floor: the smallest learnability score, in ``(0, 0.25]``.
    :param min_episodes: episodes of a suite before its rate is used (0.5 before).
    """

    def __init__(self, suites: Sequence[str], base_weights: Sequence[float] | None = None,
                 window: int = 100, floor: float = 0.05, min_episodes: int = 10) -> None:
        self.suites = tuple(suites)
        if not self.suites or len(set(self.suites)) != len(self.suites):
            raise ValueError(f"suites: expected distinct env ids, got {list(self.suites)}")
        weights = np.ones(len(self.suites)) if base_weights is None else np.asarray(
            base_weights, dtype=np.float64)
        if weights.shape != (len(self.suites),) or not np.all(np.isfinite(weights)) or np.any(
                weights <= 0):
            raise ValueError(f"base_weights: expected {len(self.suites)} positive numbers, got "
                             f"{base_weights!r}")
        if not isinstance(window, int) or isinstance(window, bool) or window < 1:
            raise ValueError(f"window: expected a positive integer, got {window!r}")
        if isinstance(floor, bool) or not isinstance(floor, (int, float)) or not (
                0 < floor <= 0.25):
            raise ValueError(f"floor: expected a number in (0, 0.25], got {floor!r}")
        if (not isinstance(min_episodes, int) or isinstance(min_episodes, bool)
                or not 1 <= min_episodes <= window):
            raise ValueError(f"min_episodes: expected an integer in [1, window], got "
                             f"{min_episodes!r}")
        self.base_weights = weights / weights.sum()
        self.floor = float(floor)
        self.min_episodes = min_episodes
        self.outcomes: list[deque[bool]] = [deque(maxlen=window) for _ in self.suites]
        self.episodes = np.zeros(len(self.suites), dtype=np.int64)

    def record(self, index: int, success: bool) -> None:
        """One finished training episode of suite ``index``."""
        self.outcomes[index].append(bool(success))
        self.episodes[index] += 1

    def success_rates(self) -> np.ndarray:
        """Recent success per suite (0.5 where fewer than ``min_episodes`` finished)."""
        return np.array([np.mean(o) if len(o) >= self.min_episodes else 0.5
                         for o in self.outcomes])

    def probabilities(self) -> np.ndarray:
        """The probability of drawing each suite for the next episode."""
        p = self.success_rates()
        score = self.base_weights * np.maximum(p * (1.0 - p), self.floor)
        return score / score.sum()


class SuiteSampler(gym.Env):  # type: ignore[type-arg]
    """One training worker over every suite of a :class:`Curriculum`: each ``reset`` draws
    the suite of the new episode (:meth:`Curriculum.probabilities`), each finished episode is
    recorded (``info["is_success"]``). ``info["suite"]`` names the episode's suite.

    The first ``reset(seed=s)`` seeds the draw and each suite's env (its first reset uses ``s``
    too: the suites' generators differ, so their scenarios do); later resets continue.

    :param curriculum: the shared statistics.
    :param factories: one env factory per suite, in the curriculum's order (the training
        envs, shaping included); all must have the same spaces.
    """

    def __init__(self, curriculum: Curriculum,
                 factories: Sequence[Callable[[], gym.Env]]) -> None:
        if len(factories) != len(curriculum.suites):
            raise ValueError(f"factories: expected {len(curriculum.suites)} (one per suite), "
                             f"got {len(factories)}")
        self.curriculum = curriculum
        self.envs = [make() for make in factories]
        first = self.envs[0]
        for suite, env in zip(curriculum.suites, self.envs, strict=True):
            if (env.observation_space != first.observation_space
                    or env.action_space != first.action_space):
                raise ValueError(f"{suite}: expected the spaces of {curriculum.suites[0]}, got "
                                 f"{env.observation_space} / {env.action_space}")
        self.observation_space = first.observation_space
        self.action_space = first.action_space
        self.metadata = first.metadata
        self.current = 0
        self._rng: np.random.Generator | None = None
        self._seed: int | None = None
        self._seeded = [False] * len(self.envs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
            self._seed = seed
            self._seeded = [False] * len(self.envs)
        self.current = int(self._rng.choice(len(self.envs), p=self.curriculum.probabilities()))
        env_seed = None
        if not self._seeded[self.current]:
            env_seed = self._seed
            self._seeded[self.current] = True
        observation, info = self.envs[self.current].reset(seed=env_seed, options=options)
        return observation, {**info, "suite": self.curriculum.suites[self.current]}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.envs[self.current].step(action)
        if terminated or truncated:
            self.curriculum.record(self.current, bool(info.get("is_success", False)))
        return observation, float(reward), terminated, truncated, {
            **info, "suite": self.curriculum.suites[self.current]}

    def close(self) -> None:
        for env in self.envs:
            env.close()
