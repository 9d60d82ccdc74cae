"""stable-baselines3 on the native vector env: a ``VecEnv`` over ``IAPFNavVectorEnv``.

:class:`NativeVecEnv` gives stable-baselines3 (``PPO``, ``VecMonitor``, ``VecNormalize``,
``check_env``-style checks) what it expects of a ``VecEnv``: ``step`` returns the observations
of the new episodes for the envs that finished, with the last observation in
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` for the
bootstrap of truncated episodes, and the last step's ``is_success`` and ``collision`` in
``infos[i]``; ``seed``, ``set_options``, ``get_attr``, ``set_attr`` and ``env_method`` work.
stable-baselines3 expects finished envs reset in the same step, so the adapter needs the native
env in ``AutoresetMode.SAME_STEP`` (``gym.make_vec(..., autoreset_mode=AutoresetMode.SAME_STEP)``;
:func:`agents.rl.envs.make_vec_env` asks for it) and only re-labels its arrays.

:class:`VecProximityPenalty` is the training-time proximity shaping of
:class:`agents.rl.shaping.ProximityPenalty` on a whole batch, by the same
:func:`proximity_penalty` and :func:`approach_penalty`.

This module imports stable-baselines3; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from iapf_gym.vector import IAPFNavVectorEnv

#: attributes that differ between envs: ``get_attr`` returns each env's own
PER_ENV_ATTRIBUTES: dict[str, Callable[[IAPFNavVectorEnv], Sequence[Any]]] = {
    "scenario": lambda env: env.scenarios,
    "np_random_seed": lambda env: env.np_random_seeds,
    "elapsed_steps": lambda env: env.elapsed_steps.tolist(),
    "max_episode_steps": lambda env: env.episode_step_limits.tolist(),
}
#: methods that act on one env: ``env_method`` calls them with the env's index first
PER_ENV_METHODS = ("ground_truth_obstacles",)
STEP_INFO_KEYS = ("is_success", "collision")


class NativeVecEnv(VecEnv):
    """A stable-baselines3 ``VecEnv`` over :class:`iapf_gym.vector.IAPFNavVectorEnv`.

    :param vector_env: the native vector env (``gym.make_vec(..., vectorization_mode=
        "vector_entry_point")``).
    :param full_infos: put every per-step info key in ``infos[i]`` (``position``,
        ``velocity``, ``distance_to_goal``, ``reward_terms`` too), as ``DummyVecEnv`` would;
        by default only ``is_success`` and ``collision``, which is all PPO and its callbacks
        read, and costs less per step.
    """

    def __init__(self, vector_env: IAPFNavVectorEnv, full_infos: bool = False) -> None:
        if not isinstance(vector_env, IAPFNavVectorEnv):
            raise ValueError(f"vector_env: expected an IAPFNavVectorEnv, got "
                             f"{type(vector_env).__name__}")
        if vector_env.autoreset_mode is not AutoresetMode.SAME_STEP:
            raise ValueError(f"vector_env: expected autoreset_mode=AutoresetMode.SAME_STEP "
                             f"(stable-baselines3 resets finished envs in the same step), got "
                             f"{vector_env.autoreset_mode}")
        self.vector_env = vector_env  # not "venv": stable-baselines3 unwraps that name
        self.full_infos = bool(full_infos)
        super().__init__(vector_env.num_envs, vector_env.single_observation_space,
                         vector_env.single_action_space)
        self.render_mode = vector_env.render_mode
        self._actions: np.ndarray | None = None

    # -- VecEnv API --------------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        seeds = None if all(seed is None for seed in self._seeds) else list(self._seeds)
        pins = [options.get("scenario") for options in self._options]
        unknown = {key for options in self._options for key in options} - {"scenario"}
        if unknown:
            raise ValueError(f"options: unknown key(s) {sorted(unknown)}; allowed: "
                             f"['scenario']")
        options = {"scenario": pins} if any(pin is not None for pin in pins) else None
        observations, infos = self.vector_env.reset(seed=seeds, options=options)
        self.reset_infos = [_row(infos, index) for index in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return observations

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait: expected step_async(actions) first, got none")
        actions, self._actions = self._actions, None
        observations, rewards, terminated, truncated, infos = self.vector_env.step(actions)
        dones = terminated | truncated
        time_limits = (truncated & ~terminated).tolist()
        if self.full_infos:
            step_infos = [_row(infos, index, first_step=False)
                          for index in range(self.num_envs)]
            for index, info in enumerate(step_infos):
                info["TimeLimit.truncated"] = time_limits[index]
        else:  # one pass of plain Python values: this runs at every step for every env
            step_infos = [{"is_success": success, "collision": collision,
                           "TimeLimit.truncated": limit}
                          for success, collision, limit in zip(
                              infos["is_success"].tolist(), infos["collision"].tolist(),
                              time_limits, strict=True)]
        if dones.any():
            final = infos["final_info"]
            for index in np.flatnonzero(dones):
                info = _row(final, index) if self.full_infos else {
                    key: bool(final[key][index]) for key in STEP_INFO_KEYS}
                info["TimeLimit.truncated"] = time_limits[index]
                info["terminal_observation"] = infos["final_obs"][index]
                step_infos[index] = info
                self.reset_infos[index] = _row(infos, index)
        return observations, rewards.astype(np.float32), dones, step_infos

    def close(self) -> None:
        self.vector_env.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        frames = self.vector_env.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Each env's value of ``attr_name``: its own for :data:`PER_ENV_ATTRIBUTES`, else
        the vector env's (the same for every env)."""
        targets = self._indices(indices)
        if attr_name in PER_ENV_ATTRIBUTES:
            values = PER_ENV_ATTRIBUTES[attr_name](self.vector_env)
            return [values[index] for index in targets]
        value = getattr(self.vector_env, attr_name)
        return [value for _ in targets]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set ``attr_name`` on the vector env; every env shares it, so ``indices`` must be
        all of them."""
        if len(self._indices(indices)) != self.num_envs:
            raise ValueError(f"indices: expected all {self.num_envs} envs (they share their "
                             f"attributes), got {indices!r}")
        setattr(self.vector_env, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call ``method_name`` once per env: with the env's index first for
        :data:`PER_ENV_METHODS`, else the vector env's method itself."""
        method = getattr(self.vector_env, method_name)
        targets = self._indices(indices)
        if method_name in PER_ENV_METHODS:
            return [method(index, *method_args, **method_kwargs) for index in targets]
        return [method(*method_args, **method_kwargs) for _ in targets]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]  # no gymnasium wrappers inside

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        return list(self._get_indices(indices))


def proximity_penalty(nearest_range: Any, weight: float, margin: float, robot_radius: float,
                      lidar_scale: float) -> Any:
    """``weight * (1 - clearance / margin)`` for a clearance under ``margin``, else 0.

    :param nearest_range: the smallest lidar entry of the observation (a float, or an array
        over envs); times ``lidar_scale`` [m] minus ``robot_radius`` [m] is the clearance.
    """
    clearance = nearest_range * lidar_scale - robot_radius
    return weight * np.maximum(0.0, 1.0 - np.maximum(clearance, 0.0) / margin)


def approach_penalty(observations: np.ndarray, lidar_start: int, weight: float,
                     margin: float, robot_radius: float, lidar_scale: float) -> np.ndarray:
    """The closing-speed term, per row of ``observations`` (shape ``(n, size)``):
    ``weight * max_i(max(0, v . u_i) * max(0, 1 - clearance_i / margin))``.

    ``v`` is the robot's velocity over its top speed as the observation gives it (entries 2-3,
    world frame, for the holonomic robot; entry 2 along the heading for the diff robot, whose
    lidar starts at 6 and is in its own frame), ``u_i`` the unit vector of beam ``i`` (the
    angle ``2 pi i / n_beams`` in the lidar's frame) and ``clearance_i`` its range
    (``observation[lidar_start + i] * lidar_scale``) minus ``robot_radius``. Zero while the
    robot stands, moves away from or along every near return; largest at full speed straight
    at a surface closer than ``margin``. The proximity term alone charges a close pass the same
    at any speed and heading; this one charges what leads to a collision.
    """
    observations = np.asarray(observations, dtype=np.float64)
    ranges = observations[:, lidar_start:]
    n_beams = ranges.shape[1]
    angles = 2.0 * np.pi * np.arange(n_beams) / n_beams
    vx = observations[:, 2]
    vy = observations[:, 3] if lidar_start == 4 else np.zeros_like(vx)
    closing = np.maximum(0.0, vx[:, None] * np.cos(angles) + vy[:, None] * np.sin(angles))
    clearance = np.maximum(ranges * lidar_scale - robot_radius, 0.0)
    nearness = np.maximum(0.0, 1.0 - clearance / margin)
    return weight * (closing * nearness).max(axis=1)


def check_proximity_args(owner: str, weight: float, margin: float, lidar_scale: float,
                         approach_weight: float = 0.0, approach_margin: float = 0.6) -> None:
    """The shaping's parameters, as both proximity wrappers accept them (``owner`` names the
    wrapper in the error)."""
    values = (weight, margin, lidar_scale, approach_weight, approach_margin)
    if (not all(np.isfinite(v) for v in values) or weight < 0 or margin <= 0
            or lidar_scale <= 0 or approach_weight < 0 or approach_margin <= 0):
        raise ValueError(f"{owner}: expected weight >= 0, margin > 0, lidar_scale > 0, "
                         f"approach_weight >= 0 and approach_margin > 0 (all finite), got "
                         f"{weight}, {margin}, {lidar_scale}, {approach_weight}, "
                         f"{approach_margin}")


class VecProximityPenalty(VecEnvWrapper):
    """:class:`agents.rl.shaping.ProximityPenalty` for a whole ``VecEnv``: the penalty of each
    env's step, from the observation that step ended on (the terminal one for a finished
    episode), is subtracted from its reward and reported as ``infos[i]["proximity_penalty"]``
    (the closing-speed part, with ``approach_weight > 0``, also as
    ``infos[i]["approach_penalty"]``).
    """

    def __init__(self, venv: VecEnv, weight: float, margin: float = 0.3,
                 robot_radius: float = 0.2, lidar_scale: float = 5.0,
                 lidar_start: int = 4, approach_weight: float = 0.0,
                 approach_margin: float = 0.6) -> None:
        super().__init__(venv)
        check_proximity_args("VecProximityPenalty", weight, margin, lidar_scale,
                             approach_weight, approach_margin)
        self.weight = float(weight)
        self.margin = float(margin)
        self.robot_radius = float(robot_radius)
        self.lidar_scale = float(lidar_scale)
        self.approach_weight = float(approach_weight)
        self.approach_margin = float(approach_margin)
        if isinstance(lidar_start, bool) or not isinstance(lidar_start, int) \
                or lidar_start < 0:
            raise ValueError(f"VecProximityPenalty: expected lidar_start a non-negative "
                             f"integer, got {lidar_start!r}")
        self.lidar_start = lidar_start

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        ended = observations
        if dones.any():
            ended = np.array(observations, copy=True)
            for index in np.flatnonzero(dones):
                ended[index] = infos[index]["terminal_observation"]
        nearest = ended[:, self.lidar_start:].min(axis=1).astype(np.float64)
        penalty = proximity_penalty(nearest, self.weight, self.margin, self.robot_radius,
                                    self.lidar_scale)
        if self.approach_weight > 0:
            approach = approach_penalty(ended, self.lidar_start, self.approach_weight,
                                        self.approach_margin, self.robot_radius,
                                        self.lidar_scale)
            for info, value in zip(infos, approach.tolist(), strict=True):
                info["approach_penalty"] = value
            penalty = penalty + approach
        for info, value in zip(infos, penalty.tolist(), strict=True):
            info["proximity_penalty"] = value
        return observations, (rewards - penalty).astype(np.float32), dones, infos


def _row(infos: dict[str, Any], index: int, first_step: bool = True) -> dict[str, Any]:
    """Env ``index``'s entries of a batched info (those its masks mark), as a single env's;
    ``first_step=False`` leaves out the reset-only and final keys."""
    row: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_") or not infos[f"_{key}"][index]:
            continue
        if key in ("final_obs", "final_info") or (not first_step and key not in (
                "is_success", "collision", "position", "velocity", "distance_to_goal",
                "reward_terms")):
            continue
        if isinstance(value, dict):
            row[key] = _row(value, index)
        else:
            item = value[index]
            row[key] = item.item() if isinstance(item, np.generic) else item
    return row
