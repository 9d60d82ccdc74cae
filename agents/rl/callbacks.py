"""The training callbacks: :class:`SuccessRateCallback` (training success and collision rates),
:class:`CurriculumLog` (the curriculum's draw probabilities), :class:`HeldOutEval` (the periodic
evaluation on held-out seeds, the curve and the best model) and :class:`WallClockLimit` (a time
box).

This module imports stable-baselines3 at the top; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from agents.planners.global_layer import GlobalLayerParams
from agents.planners.safety import ShieldParams
from agents.rl.evaluate import evaluate_model, rates
from agents.rl.memory import PolicyMeta

__all__ = ["CurriculumLog", "HeldOutEval", "SuccessRateCallback", "WallClockLimit"]


class SuccessRateCallback(BaseCallback):
    """Logs ``rollout/success_rate`` and ``rollout/collision_rate`` over the last ``window``
    finished training episodes, from ``info["is_success"]`` and ``info["collision"]`` (PPO
    logs neither by itself)."""

    def __init__(self, window: int = 100) -> None:
        super().__init__()
        self.successes: deque[bool] = deque(maxlen=window)
        self.collisions: deque[bool] = deque(maxlen=window)

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done:
                self.successes.append(bool(info.get("is_success", False)))
                self.collisions.append(bool(info.get("collision", False)))
        return True

    def _on_rollout_end(self) -> None:
        if self.successes:
            self.logger.record("rollout/success_rate", float(np.mean(self.successes)))
            self.logger.record("rollout/collision_rate", float(np.mean(self.collisions)))


class CurriculumLog(BaseCallback):
    """With ``--curriculum learnability``: logs ``curriculum/p_<suite>`` (the draw
    probabilities) at each rollout's end and keeps them (``history``: timesteps, then one
    probability per suite) for the training record."""

    def __init__(self) -> None:
        super().__init__()
        self.history: list[tuple[int, list[float]]] = []
        self.suites: tuple[str, ...] = ()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        curriculum = self.training_env.get_attr("curriculum", [0])[0]
        self.suites = curriculum.suites
        probabilities = [float(p) for p in curriculum.probabilities()]
        for suite, probability in zip(self.suites, probabilities, strict=True):
            self.logger.record(f"curriculum/p_{suite}", probability)
        self.history.append((int(self.num_timesteps), probabilities))


class HeldOutEval(BaseCallback):
    """Every ``eval_freq`` env steps (and at the end), evaluate the deterministic policy on
    fixed held-out seeds (:func:`agents.rl.config.eval_seeds`), log ``eval/*``, keep the
    curve, and save the best model (by success rate, then fewer collisions) to
    ``best_path``.

    ``env_id`` may be several ids (a mixture's suites): each is evaluated on ``seeds`` and the
    rates are over all those episodes. ``guide_params``: a guided model's layer;
    ``env_kwargs``: passed to every evaluation env (the training envs' own)."""

    def __init__(self, env_id: str | Sequence[str], seeds: Sequence[int], eval_freq: int,
                 best_path: Path | None = None,
                 guide_params: GlobalLayerParams | None = None, residual: bool = False,
                 meta: PolicyMeta | None = None, shield: ShieldParams | None = None,
                 env_kwargs: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        self.env_kwargs = dict(env_kwargs or {})
        self.shield = shield
        self.env_ids = (env_id,) if isinstance(env_id, str) else tuple(env_id)
        self.guide_params = guide_params
        self.residual = residual
        self.meta = meta
        self.seeds = tuple(seeds)
        self.eval_freq = eval_freq
        self.best_path = best_path
        self.curve: list[dict[str, float]] = []
        self.best: tuple[float, float] | None = None
        self._last = 0

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last >= self.eval_freq:
            self._last = self.num_timesteps
            self.run_eval()
        return True

    def _on_training_end(self) -> None:
        if not self.curve or self.curve[-1]["timesteps"] != self.num_timesteps:
            self.run_eval()

    def run_eval(self) -> dict[str, float]:
        start = time.perf_counter()
        outcomes = [outcome for env_id in self.env_ids for outcome in evaluate_model(
            self.model, env_id, self.seeds, guide_params=self.guide_params,
            residual=self.residual, meta=self.meta, shield=self.shield,
            env_kwargs=self.env_kwargs)]
        summary = rates(outcomes)
        summary = {"timesteps": int(self.num_timesteps), **summary,
                   "wall_s": start - getattr(self, "_start", start),
                   "eval_wall_s": time.perf_counter() - start}
        self.curve.append(summary)
        for key in ("success_rate", "collision_rate", "mean_reward", "mean_steps"):
            self.logger.record(f"eval/{key}", summary[key])
        self.logger.dump(self.num_timesteps)
        score = (summary["success_rate"], -summary["collision_rate"])
        if self.best_path is not None and (self.best is None or score > self.best):
            self.best = score
            self.model.save(self.best_path)
        return summary


class WallClockLimit(BaseCallback):
    """Stops training once ``seconds`` of wall time have passed (a time box, reported)."""

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds
        self.stopped = False
        self._start = 0.0

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        if time.perf_counter() - self._start > self.seconds:
            self.stopped = True
            return False
        return True
