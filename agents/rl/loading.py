"""Loading a saved model: :func:`load_ppo` (a ``PPO``, or a ``RecurrentPPO`` where the zip's
:mod:`agents.rl.memory` record says so) and :class:`PPOPolicy`, a model behind the project's
policy interface (the harness's ``ppo:PATH`` and ``rppo:PATH``).

Imports neither :mod:`agents.rl.ppo` nor :mod:`agents.rl.train` (nor anything that does), so
:mod:`agents.rl.guided` can load its models from here without an import circle.

This module imports stable-baselines3 at the top; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO

from agents.rl.memory import EpisodeRunner, PolicyMeta, read_policy_meta, single_observation

__all__ = ["PPOPolicy", "load_ppo"]


def load_ppo(path: str | Path) -> Any:
    """Load a model saved by :func:`agents.rl.train.train_ppo` (on the CPU): a ``PPO``, or an
    sb3-contrib ``RecurrentPPO`` where the zip's :mod:`agents.rl.memory` record says so.

    :raises FileNotFoundError: no file at ``path``.
    :raises ValueError: the file is not a loadable stable-baselines3 PPO zip.
    """
    model_path = Path(path)
    if not model_path.is_file():
        raise FileNotFoundError(f"expected a trained PPO model file, got no file at "
                                f"{model_path}")
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"expected a stable-baselines3 PPO model zip at {model_path}, got a "
                         f"file that is not a zip archive ({model_path.stat().st_size} bytes)")
    meta = read_policy_meta(model_path)
    algo: Any = PPO
    if meta.recurrent:
        from sb3_contrib import RecurrentPPO  # the rl extra

        algo = RecurrentPPO
    try:
        return algo.load(model_path, device="cpu")
    except Exception as error:  # a damaged zip fails in many ways
        raise ValueError(f"expected a stable-baselines3 PPO model at {model_path}, got one "
                         f"that does not load ({type(error).__name__}: {error})") from None



class PPOPolicy:
    """A PPO (or recurrent PPO) model behind the project's policy interface
    (:mod:`agents.planners.policy`). Its memory (frame stack, recurrent state;
    :mod:`agents.rl.memory`) is carried across the steps of an episode and cleared by
    :meth:`reset`.

    :param model: a model path (loaded with :func:`load_ppo`, its record read) or a loaded
        model.
    :param meta: how the model runs; read from the zip for a path, else by default a
        ``RecurrentPPO`` is recurrent and nothing is stacked.
    """

    def __init__(self, model: str | Path | Any, meta: PolicyMeta | None = None) -> None:
        if isinstance(model, (str, Path)):
            loaded = load_ppo(model)  # raises for a missing or broken file
            meta = meta or read_policy_meta(model)
            model = loaded
        self.model = model
        self.meta = meta or PolicyMeta(algo="recurrent_ppo" if _is_recurrent(model) else "ppo")
        self._reset_called = False
        self._runner = EpisodeRunner(self.model, self.meta)

    def reset(self, info: Mapping[str, Any]) -> None:
        """Episode start: the memory is cleared (``predict`` before the first ``reset``
        raises, as for every policy)."""
        self._reset_called = True
        self._runner.clear()

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action in [-1, 1]^2 (shape (2,), or (1, 2) for a (1, n) observation).

        :raises RuntimeError: if :meth:`reset` was never called, as for every policy
            (:mod:`agents.planners.policy`).
        """
        if not self._reset_called:
            raise RuntimeError("predict: expected reset(info) after env.reset, got no episode")
        flat, batched = single_observation(observation)
        action = self._runner.act(flat, deterministic)
        return (action.reshape(1, -1) if batched else action.reshape(-1)), None


def _is_recurrent(model: Any) -> bool:
    return type(model).__name__ == "RecurrentPPO"
