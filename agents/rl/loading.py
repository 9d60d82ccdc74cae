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

__all__ = [
    "MAX_DATA_BYTES",
    "MAX_ZIP_BYTES",
    "PPOPolicy",
    "check_env_fits",
    "check_model_fits",
    "env_observation_size",
    "load_ppo",
]

#: the most a model zip may inflate to in all, and its ``data`` member (stable-baselines3's
#: JSON of the model's settings, read whole by ``PPO.load``): the shipped models are under
#: 1 MB in all and 30 kB of ``data``; a zip above either is refused before ``PPO.load`` reads it
#: (a zip bomb would otherwise take the machine's memory)
MAX_ZIP_BYTES = 1 << 30
MAX_DATA_BYTES = 64 << 20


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
    _check_sizes(model_path)
    meta = read_policy_meta(model_path)
    algo: Any = PPO
    if meta.recurrent:
        from sb3_contrib import RecurrentPPO  # the rl extra

        algo = RecurrentPPO
    try:
        return algo.load(model_path, device="cpu")
    except Exception as error:  # a damaged zip fails in many ways
        message = " ".join(str(error).split())
        if len(message) > 200:
            message = message[:200] + "..."
        raise ValueError(f"expected a stable-baselines3 PPO model at {model_path}, got one "
                         f"that does not load ({type(error).__name__}: {message})") from None


def _check_sizes(model_path: Path) -> None:
    """Refuse a zip that would inflate to more than :data:`MAX_ZIP_BYTES` in all or whose
    ``data`` member exceeds :data:`MAX_DATA_BYTES` (declared sizes: ``PPO.load`` then reads
    no more than that, and zipfile checks each member's size and CRC as it reads)."""
    try:
        with zipfile.ZipFile(model_path) as archive:
            infos = archive.infolist()
    except (zipfile.BadZipFile, OSError, EOFError) as error:
        raise ValueError(f"expected a stable-baselines3 PPO model zip at {model_path}, got one "
                         f"whose index does not read ({type(error).__name__}: {error})") from None
    total = sum(info.file_size for info in infos)
    if total > MAX_ZIP_BYTES:
        raise ValueError(f"expected a model zip that inflates to at most {MAX_ZIP_BYTES:,} "
                         f"bytes at {model_path}, got one of {total:,} bytes (refused unread)")
    for info in infos:
        if info.filename == "data" and info.file_size > MAX_DATA_BYTES:
            raise ValueError(f"{model_path}: data: expected stable-baselines3's settings of at "
                             f"most {MAX_DATA_BYTES:,} bytes, got {info.file_size:,} bytes "
                             f"(refused unread)")


def env_observation_size(kinematics: str = "holonomic") -> int:
    """Entries of one IAPF-Nav observation as the harness's envs give it: the 4 of the goal
    offset and velocity (6 with the differential-drive robot's heading) plus the default
    lidar's beams (36, or 38 for ``kinematics="diff"``)."""
    from iapf_gym.episode import DIFF_OBSERVATION_HEAD, OBSERVATION_HEAD
    from iapf_gym.sensors import LidarConfig

    head = DIFF_OBSERVATION_HEAD if kinematics == "diff" else OBSERVATION_HEAD
    return head + LidarConfig().n_beams


def check_model_fits(model: Any, path: str | Path, meta: PolicyMeta, guided: bool = False,
                     spec: str = "ppo") -> None:
    """At load, before any episode: the model's observation and action spaces are those of
    an IAPF-Nav policy with ``meta``'s frame stack (and the guide entries for ``guided``).

    :param spec: the policy spec's prefix, for the message (``ppo``, ``rppo``).
    :raises ValueError: naming the file, on one line: a ``ppo-guided`` zip under ``ppo:`` (use
        ``ppo-guided:``), or a model whose observation shape or action shape does not fit (a
        frame-stack record on an unstacked model, a model of another env).
    """
    from agents.rl.guided import GUIDE_MEMBER, GUIDE_SIZE

    model_path = Path(path)
    if not guided:
        try:
            with zipfile.ZipFile(model_path) as archive:
                has_guide = GUIDE_MEMBER in archive.namelist()
        except (zipfile.BadZipFile, OSError):
            has_guide = False
        if has_guide:
            raise ValueError(f"{spec}:{model_path}: expected a plain PPO model, got a "
                             f"ppo-guided model (zip member {GUIDE_MEMBER}): use "
                             f"ppo-guided:{model_path}")
    sizes = [env_observation_size(robot) + (GUIDE_SIZE if guided else 0)
             for robot in ("holonomic", "diff")]
    shape = tuple(getattr(getattr(model, "observation_space", None), "shape", None) or ())
    if shape not in [(size * meta.frame_stack,) for size in sizes]:
        size, expected = sizes[0], (sizes[0] * meta.frame_stack,)
        what = (f"{size} entries, or {sizes[1]} for the differential-drive robot"
                + (" (the env's and the guide's)" if guided else ""))
        stack = (f" x the frame stack of {meta.frame_stack} its iapf_policy.json records"
                 if meta.frame_stack > 1 else "")
        raise ValueError(f"{model_path}: expected a model of IAPF-Nav's observation ({what}"
                         f"{stack}: shape {expected}), got a model of observation shape "
                         f"{shape or None}")
    action = tuple(getattr(getattr(model, "action_space", None), "shape", None) or ())
    if action != (2,):
        raise ValueError(f"{model_path}: expected a model of IAPF-Nav's action (shape (2,)), "
                         f"got a model of action space {getattr(model, 'action_space', None)}")



def check_env_fits(model: Any, meta: PolicyMeta, info: Mapping[str, Any],
                   extra: int = 0) -> None:
    """At an episode's start: the env's observation (its robot's layout and beams, from the
    reset ``info``) is the one the model was trained on (``extra``: entries appended to it,
    the guide's).

    :raises ValueError: naming both sizes and the env's robot."""
    from iapf_gym.episode import DIFF_OBSERVATION_HEAD, OBSERVATION_HEAD

    shape = getattr(getattr(model, "observation_space", None), "shape", None)
    if not shape or "lidar_angles" not in info:
        return
    kinematics = str(info.get("kinematics", "holonomic"))
    head = DIFF_OBSERVATION_HEAD if kinematics == "diff" else OBSERVATION_HEAD
    size = head + len(info["lidar_angles"]) + extra
    if int(shape[0]) != size * meta.frame_stack:
        raise ValueError(f"model: expected an env whose observation has the model's "
                         f"{int(shape[0]) // meta.frame_stack - extra} entries, got the "
                         f"{kinematics} robot's {size - extra} ({len(info['lidar_angles'])} "
                         f"beams); a model drives only the robot it was trained on")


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
            check_model_fits(loaded, model, meta)
            model = loaded
        self.model = model
        self.meta = meta or PolicyMeta(algo="recurrent_ppo" if _is_recurrent(model) else "ppo")
        self._reset_called = False
        self._runner = EpisodeRunner(self.model, self.meta)

    def reset(self, info: Mapping[str, Any]) -> None:
        """Episode start: the memory is cleared (``predict`` before the first ``reset``
        raises, as for every policy).

        :raises ValueError: for an env whose observation is not the model's (a model of the
            differential-drive robot on the holonomic one, or another lidar)."""
        check_env_fits(self.model, self.meta, info)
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
