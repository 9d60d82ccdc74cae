"""Evaluation on fixed seeds: :func:`evaluate_model` runs a model for one episode per seed (a few
episodes batched), :func:`rates` summarises the outcomes, and :func:`success_summary` loads a
model zip and evaluates it as the zip records it (frame stack, guide layer, residual, shield).

This module imports stable-baselines3 through :mod:`agents.rl.loading`; import it lazily (the
``rl`` extra).
"""

from __future__ import annotations

import zipfile
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import iapf_gym  # noqa: F401  (registers the envs)
from agents.planners.global_layer import GlobalLayerParams
from agents.planners.safety import ShieldParams
from agents.rl.guided import GuidedObservation
from agents.rl.loading import _is_recurrent, load_ppo
from agents.rl.memory import ModelRunner, PolicyMeta, read_policy_meta

__all__ = ["EpisodeOutcome", "evaluate_model", "rates", "success_summary"]


@dataclass(frozen=True)
class EpisodeOutcome:
    """One evaluation episode: its seed, outcome, return and length [steps]."""

    seed: int
    success: bool
    collision: bool
    episode_return: float
    steps: int


def evaluate_model(model: Any, env_id: str, seeds: Sequence[int], n_parallel: int = 8,
                   guide_params: GlobalLayerParams | None = None, residual: bool = False,
                   meta: PolicyMeta | None = None,
                   shield: ShieldParams | None = None,
                   env_kwargs: Mapping[str, Any] | None = None) -> list[EpisodeOutcome]:
    """Run ``model.predict(..., deterministic=True)`` for one episode per seed.

    Each episode is ``gym.make(env_id)`` reset with its seed, the loop of
    :mod:`agents.evaluation.harness`; ``n_parallel`` episodes advance together so that one batched
    forward pass serves them all (only the batching differs from the harness). The model's
    memory (:class:`agents.rl.memory.ModelRunner`) is cleared at each episode's start.

    :param guide_params: a guided model: the envs get the guide entries of this layer
        (:class:`agents.rl.guided.GuidedObservation`; reward and outcome unchanged).
    :param residual: a guided model whose action is a residual on the pursuit.
    :param shield: a guided model whose action passes through IAPF's safety filter.
    :param meta: frame stack and algorithm; by default a ``RecurrentPPO`` model is recurrent
        and nothing is stacked.
    :param env_kwargs: passed to every ``gym.make`` (the training run's ``--env-kwarg``).
    :returns: one outcome per seed, in the order of ``seeds``.
    """
    if not seeds:
        raise ValueError("seeds: expected at least one seed, got none")
    if meta is None:
        meta = PolicyMeta(algo="recurrent_ppo" if _is_recurrent(model) else "ppo")
    queue = deque(int(seed) for seed in seeds)
    slots = min(max(1, n_parallel), len(queue))
    envs: list[gym.Env] = [gym.make(env_id, **dict(env_kwargs or {})) for _ in range(slots)]
    if guide_params is not None:
        envs = [GuidedObservation(env, guide_params, residual, shield) for env in envs]
    size = int(envs[0].observation_space.shape[0])
    runner = ModelRunner(model, meta, size, slots)
    running: list[list[Any] | None] = [None] * slots  # [seed, return, steps]
    outcomes: dict[int, EpisodeOutcome] = {}

    def start(slot: int) -> None:
        if queue:
            seed = queue.popleft()
            observation, _ = envs[slot].reset(seed=seed)
            runner.start(slot, observation)
            running[slot] = [seed, 0.0, 0]
        else:
            running[slot] = None

    try:
        for slot in range(slots):
            start(slot)
        while any(entry is not None for entry in running):
            actions = runner.act(deterministic=True)
            for slot in range(slots):
                entry = running[slot]
                if entry is None:
                    continue
                observation, reward, terminated, truncated, info = envs[slot].step(
                    np.clip(actions[slot], -1.0, 1.0))
                entry[1] += float(reward)
                entry[2] += 1
                if terminated or truncated:
                    outcomes[entry[0]] = EpisodeOutcome(
                        entry[0], bool(info["is_success"]), bool(info["collision"]),
                        entry[1], entry[2])
                    start(slot)
                else:
                    runner.observe(slot, observation)
    finally:
        for env in envs:
            env.close()
    return [outcomes[int(seed)] for seed in seeds]


def rates(outcomes: Sequence[EpisodeOutcome]) -> dict[str, float]:
    """Success, collision and timeout rates, mean return and mean length of ``outcomes``."""
    count = len(outcomes)
    if count == 0:
        raise ValueError("outcomes: expected at least one episode, got none")
    success = sum(o.success for o in outcomes) / count
    collision = sum(o.collision for o in outcomes) / count
    return {"episodes": count, "success_rate": success, "collision_rate": collision,
            "timeout_rate": 1.0 - success - collision,
            "mean_reward": float(np.mean([o.episode_return for o in outcomes])),
            "mean_steps": float(np.mean([o.steps for o in outcomes]))}


def success_summary(path: str | Path, env_id: str, seeds: Sequence[int]) -> dict[str, Any]:
    """Load ``path`` and evaluate it on ``seeds`` as its zip records it (frame stack, and for a
    ``ppo-guided`` model the layer, residual and shield): :func:`rates` plus the seeds."""
    from agents.rl.guided import GUIDE_MEMBER, read_guide

    with zipfile.ZipFile(path) as archive:
        guide = read_guide(path) if GUIDE_MEMBER in archive.namelist() else None
    outcomes = evaluate_model(load_ppo(path), env_id, seeds, meta=read_policy_meta(path),
                              guide_params=guide.params if guide else None,
                              residual=guide.residual if guide else False,
                              shield=guide.shield if guide else None)
    return {"env_id": env_id, "seeds": [int(s) for s in seeds], **rates(outcomes),
            "failures": [{"seed": o.seed, "collision": o.collision} for o in outcomes
                         if not o.success]}
