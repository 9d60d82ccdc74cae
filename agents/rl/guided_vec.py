"""``ppo-guided`` training on the native vector env: one global layer per env behind the adapter.

:class:`VecGuidedObservation` is :class:`agents.rl.guided.GuidedObservation` for a whole
stable-baselines3 ``VecEnv`` over :class:`agents.rl.vec.NativeVecEnv`: env ``i`` has its own
:class:`agents.rl.guided.Guide` (and shield), fed in order with that env's observations, so
every env sees exactly the guide entries, and takes exactly the residual and shielded actions,
that ``GuidedObservation`` around a single env would give it (tested against ``DummyVecEnv``
over ``GuidedObservation``, step for step, and bit for bit against the per-env loop).

What is per env and what is batched: each env's layer (the lidar mapper, the path, the
replans) and each env's shield (its tracker and filter) keep their own state and run one after
another; everything around them runs once for all envs in numpy, the same operations on the
same numbers, so the same bits: the decoding of the observations, the guide entries (the
lookahead offset, the distance to each env's path over all envs' segments at once, the
remaining length), the residual's pursuit and the shield's scaling and clipping
(``batched=False`` runs :meth:`agents.rl.guided.Guide.features`,
:func:`agents.rl.guided.residual_action` and :func:`agents.rl.guided.shielded_action` per env
instead: the reference the tests compare with). Diff-drive episodes always take the per-env
path. The simulator is batched, the planning is not, and the layers are now most of a guided
step's cost.

This module imports stable-baselines3; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from agents.planners.global_layer import GlobalLayerParams
from agents.planners.safety import SafetyShield, ShieldParams
from agents.rl.guided import (
    GUIDE_CLIP,
    GUIDE_SIZE,
    REMAINING_SCALE,
    Guide,
    _distance_to_path,
    guide_space,
    residual_action,
    shielded_action,
)

__all__ = ["PathSegments", "VecGuidedObservation"]

_NO_PATH = np.array([0.0, 0.0, 1.0, 1.0, 1.0], dtype=np.float32)


class PathSegments:
    """The segments of every env's current path, concatenated, for the distance from each
    robot to its own path in one pass (:func:`agents.rl.guided._distance_to_path` for all
    envs; a one-point path takes that function itself).

    Each env's ``start``, ``segment`` and squared length are computed once per path (when the
    layer's path object changes, at a replan) by the same expressions as the function's; the
    concatenation is rebuilt only when a path or the set of envs with a path changes.
    """

    def __init__(self, num_envs: int) -> None:
        self._paths: list[np.ndarray | None] = [None] * num_envs
        self._parts: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = [None] * num_envs
        self._key: tuple[int, ...] | None = None
        self._starts = np.empty((0, 2))
        self._segments = np.empty((0, 2))
        self._lengths2 = np.empty(0)
        self._counts = np.empty(0, dtype=np.intp)
        self._offsets = np.empty(0, dtype=np.intp)

    def distances(self, indices: list[int], paths: list[np.ndarray],
                  positions: np.ndarray) -> np.ndarray:
        """Distance [m] from ``positions[k]`` (K, 2) to ``paths[k]`` (env ``indices[k]``'s
        current path, (M, 2) float64 with M >= 2), as ``_distance_to_path`` gives each."""
        changed = False
        for index, path in zip(indices, paths, strict=True):
            if self._paths[index] is not path:
                start, end = path[:-1], path[1:]
                segment = end - start
                self._parts[index] = (start, segment,
                                      np.einsum("ij,ij->i", segment, segment))
                self._paths[index] = path
                changed = True
        key = tuple(indices)
        if changed or key != self._key:
            parts = [self._parts[index] for index in indices]
            self._starts = np.concatenate([part[0] for part in parts])  # type: ignore[index]
            self._segments = np.concatenate([part[1] for part in parts])  # type: ignore[index]
            self._lengths2 = np.concatenate([part[2] for part in parts])  # type: ignore[index]
            self._counts = np.array([len(part[2]) for part in parts],  # type: ignore[index]
                                    dtype=np.intp)
            self._offsets = np.concatenate(([0], np.cumsum(self._counts)[:-1])).astype(np.intp)
            self._key = key
        start, segment = self._starts, self._segments
        position = np.repeat(positions, self._counts, axis=0)
        t = np.clip(np.einsum("ij,ij->i", position - start, segment)
                    / np.maximum(self._lengths2, 1e-12), 0.0, 1.0)
        nearest = start + t[:, None] * segment
        distance = np.linalg.norm(position - nearest, axis=1)
        return np.minimum.reduceat(distance, self._offsets)


class VecGuidedObservation(VecEnvWrapper):
    """The guide entries appended to every env's observation, the residual and the shield
    applied to every env's action (see the module docstring).

    :param venv: a ``VecEnv`` (or wrappers around one) whose ``reset_infos[i]`` holds env
        ``i``'s reset info after each reset, automatic ones included
        (:class:`agents.rl.vec.NativeVecEnv`), and whose observations are the env's own
        layout.
    :param params: the global layer's parameters.
    :param residual: actions are residuals on the pursuit of the lookahead point.
    :param shield: the shield's parameters, or ``None`` for no shield.
    :param batched: the work around the layers and shields batched over the envs (the same
        numbers); ``False``: the per-env reference loop.
    """

    def __init__(self, venv: VecEnv, params: GlobalLayerParams | None = None,
                 residual: bool = False, shield: ShieldParams | None = None,
                 batched: bool = True) -> None:
        super().__init__(venv, observation_space=guide_space(venv.observation_space))
        n = self.num_envs
        self.guides = [Guide(params) for _ in range(n)]
        self.residual = bool(residual)
        self.shields = None if shield is None else [SafetyShield(shield) for _ in range(n)]
        self.batched = bool(batched)
        self._features = np.zeros((n, GUIDE_SIZE), dtype=np.float32)
        # each env's episode constants, for the batched decoding (set at each env's start)
        self._goal = np.zeros((n, 2))
        self._world = np.zeros((n, 2))
        self._max_speed = np.zeros(n)
        self._range = np.zeros(n)
        self._size = np.zeros(n, dtype=np.intp)
        self._diff = np.zeros(n, dtype=bool)
        # and each env's lidar mapper's raster (LidarMapper.raster), for its scan's lookups
        self._hit_limit = np.zeros(n)
        self._directions: np.ndarray | None = None  # (n, beams, 2)
        self._raster_scale = np.ones(n)
        self._raster_columns = np.ones(n, dtype=np.intp)
        self._raster_rows = np.ones(n, dtype=np.intp)
        self._rasters: list[np.ndarray | None] = [None] * n
        self._segments = PathSegments(n)
        # (positions, ranges) of every env's latest observation, from the batched features
        self._scans: tuple[np.ndarray, np.ndarray] | None = None

    def _start(self, index: int) -> None:
        guide = self.guides[index]
        guide.reset(self._reset_info(index))
        episode = guide.episode
        if self.shields is not None and episode is not None:
            self.shields[index].reset(episode)
        if episode is not None:
            self._goal[index] = episode.goal
            self._world[index] = episode.world_size
            self._max_speed[index] = episode.max_speed
            self._range[index] = episode.lidar_max_range
            self._size[index] = episode.observation_size
            self._diff[index] = episode.is_diff
            self._hit_limit[index] = episode.lidar_max_range * (1.0 - 1e-6)
            directions = episode.beam_directions
            if self._directions is None or self._directions.shape[1:] != directions.shape:
                self._directions = np.zeros((self.num_envs, *directions.shape))
            self._directions[index] = directions
            mapper = guide.layer.mapper
            raster = None if mapper is None else mapper.raster()
            self._rasters[index] = None if raster is None else raster[3]
            if raster is not None:
                self._raster_scale[index] = raster[0]
                self._raster_columns[index] = raster[1]
                self._raster_rows[index] = raster[2]

    def _reset_info(self, index: int) -> dict[str, Any]:
        base = self.venv  # wrappers keep reset_infos of their own: ask the env underneath
        while isinstance(base, VecEnvWrapper):
            base = base.venv
        infos = getattr(base, "reset_infos", None)
        if infos is None or not infos[index]:
            raise ValueError("VecGuidedObservation: expected a VecEnv with each env's reset "
                             "info in reset_infos (NativeVecEnv), got none")
        return infos[index]

    def reset(self) -> VecEnvObs:
        observations = self.venv.reset()
        for index in range(self.num_envs):
            self._start(index)
        self._features = self._all_features(observations)
        return np.concatenate([np.asarray(observations, dtype=np.float32), self._features],
                              axis=1)

    def step_async(self, actions: np.ndarray) -> None:
        if self.residual or self.shields is not None:
            commands = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 2)
            if not np.all(np.isfinite(commands)):
                index = int(np.flatnonzero(~np.isfinite(commands).all(axis=1))[0])
                raise ValueError(f"actions[{index}]: expected 2 finite numbers, got "
                                 f"{commands[index].tolist()}")
            actions = (self._batched_actions(commands)
                       if self._batchable() and self._scans is not None
                       else self._actions(commands))
        self.venv.step_async(actions)

    def _actions(self, commands: np.ndarray) -> np.ndarray:
        """The reference: each env's residual and shield, one after another."""
        out = np.empty_like(commands)
        for index in range(self.num_envs):
            action = (residual_action(self._features[index], commands[index])
                      if self.residual else commands[index])
            if self.shields is not None:
                action = shielded_action(self.guides[index], self.shields[index], action)
            out[index] = action
        return out

    def _batched_actions(self, commands: np.ndarray) -> np.ndarray:
        """:meth:`_actions` with ``residual_action`` and ``shielded_action``'s arithmetic done
        for all envs at once (the same operations element for element); each env's shield
        still filters its own command."""
        actions = commands
        if self.residual:  # pursuit_action, then residual_action
            offset = self._features[:, :2].astype(np.float64)
            norm = np.hypot(offset[:, 0], offset[:, 1])
            far = norm > 1.0
            pursuit = offset.copy()
            pursuit[far] = offset[far] / norm[far, None]
            actions = np.clip(pursuit.astype(np.float32) + commands, -1.0, 1.0
                              ).astype(np.float32)
        if self.shields is None:
            return actions
        max_speed = self._max_speed
        command = np.clip(actions.astype(np.float64), -1.0, 1.0)
        command *= max_speed[:, None]
        speed = np.hypot(command[:, 0], command[:, 1])
        over = speed > max_speed
        command[over] *= (max_speed[over] / speed[over])[:, None]
        filtered = np.empty_like(command)
        scans = self._scans
        if scans is None:
            raise RuntimeError("shielded_action: expected the guide's features of an "
                               "observation first, got none")
        positions, ranges = scans
        for index, (guide, shield) in enumerate(zip(self.guides, self.shields, strict=True)):
            step = guide.last
            if step is None:
                raise RuntimeError("shielded_action: expected the guide's features of an "
                                   "observation first, got none")
            filtered[index] = shield.apply(positions[index], command[index], step,
                                           ranges[index])
        return np.clip(filtered / max_speed[:, None], -1.0, 1.0).astype(np.float32)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        for index in np.flatnonzero(dones).tolist():
            # the last observation advances the old episode's layer
            terminal = infos[index]["terminal_observation"]
            last = self.guides[index].features(terminal)
            infos[index]["terminal_observation"] = np.concatenate(
                [np.asarray(terminal, dtype=np.float32), last])
            self._start(index)
        self._features = self._all_features(observations)
        return (np.concatenate([np.asarray(observations, dtype=np.float32), self._features],
                               axis=1), rewards, dones, infos)

    # -- the guide entries --------------------------------------------------------------------
    def _batchable(self) -> bool:
        return self.batched and not self._diff.any()

    def _all_features(self, observations: np.ndarray) -> np.ndarray:
        """(num_envs, GUIDE_SIZE) float32: each env's ``Guide.features`` of its observation."""
        if self._batchable():
            obs = np.asarray(observations, dtype=np.float64)
            if (obs.ndim == 2 and len(obs) == self.num_envs
                    and bool(np.all(self._size == obs.shape[1])) and np.isfinite(obs).all()):
                return self._batched_features(obs)
        # the reference (and the per-env errors for a wrong shape or a non-finite entry)
        self._scans = None
        features = np.empty((self.num_envs, GUIDE_SIZE), dtype=np.float32)
        for index in range(self.num_envs):
            features[index] = self.guides[index].features(observations[index])
        return features

    def _batched_features(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`agents.rl.guided.Guide.features` of every env (holonomic, checked
        observations): decoding and the entries batched, each layer updated in turn."""
        positions = self._goal - obs[:, 0:2] * self._world
        velocities = obs[:, 2:4] * self._max_speed[:, None]
        ranges = obs[:, 4:] * self._range[:, None]
        self._scans = (positions, ranges)  # what the shields read (batched_actions)
        # the lidar mappers' first step (LidarMapper.update): hit points, raster lookups
        directions = self._directions
        if directions is None or directions.shape[1] != ranges.shape[1]:
            raise RuntimeError("features: expected reset(info) after env.reset, got no episode")
        hits = ranges < self._hit_limit[:, None]
        points = positions[:, None, :] + ranges[:, :, None] * directions
        scaled = (points * self._raster_scale[:, None, None]).astype(np.intp)
        columns = self._raster_columns[:, None]
        lookup = (np.minimum(np.maximum(scaled[:, :, 1], 0), self._raster_rows[:, None] - 1)
                  * columns + np.minimum(np.maximum(scaled[:, :, 0], 0), columns - 1))
        features = np.empty((self.num_envs, GUIDE_SIZE), dtype=np.float32)
        features[:] = _NO_PATH
        with_path: list[int] = []
        paths: list[np.ndarray] = []
        targets: list[np.ndarray] = []
        remaining: list[float] = []
        single: list[int] = []
        for index, guide in enumerate(self.guides):
            episode = guide.episode
            if episode is None:
                raise RuntimeError("features: expected reset(info) after env.reset, got no "
                                   "episode")
            position, scan = positions[index], ranges[index]
            raster = self._rasters[index]
            step = guide.layer.update(
                position, scan, guide._step, scan=None if raster is None else (
                    points[index], hits[index] & ~raster[lookup[index]]))
            guide.advanced(step, position, velocities[index], scan, episode.beam_directions)
            path = guide.layer.path
            if step.target is None or path is None or len(path) == 0:
                continue
            if len(path) == 1:
                single.append(len(with_path))
            with_path.append(index)
            paths.append(np.asarray(path, dtype=np.float64))
            targets.append(step.target)
            remaining.append(step.remaining)
        if not with_path:
            return features
        where = np.array(with_path, dtype=np.intp)
        position = positions[where]
        distance = np.empty(len(with_path))
        many = [k for k in range(len(with_path)) if len(paths[k]) > 1]
        if many:
            distance[many] = self._segments.distances(
                [with_path[k] for k in many], [paths[k] for k in many], position[many])
        for k in single:
            distance[k] = _distance_to_path(position[k], paths[k])
        lookahead = self.guides[0].params.lookahead
        offset = np.clip((np.array(targets, dtype=np.float64) - position) / lookahead,
                         -GUIDE_CLIP, GUIDE_CLIP)
        left = np.array(remaining, dtype=np.float64)
        finite = np.isfinite(left)
        remaining_feature = np.ones(len(with_path))
        remaining_feature[finite] = left[finite] / (left[finite] + REMAINING_SCALE)
        block = np.empty((len(with_path), GUIDE_SIZE))
        block[:, 0:2] = offset
        block[:, 2] = distance / (1.0 + distance)
        block[:, 3] = 0.0
        block[:, 4] = remaining_feature
        features[where] = block.astype(np.float32)
        return features
