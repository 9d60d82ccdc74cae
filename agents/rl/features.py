"""The policy's input: :class:`GoalFeatures`, the observation plus the goal's direction and
distance, computed inside the policy network and saved with it (so the saved model acts on the
env's raw observation).

The models saved before the split of :mod:`agents.rl.ppo` pickle this class as
``agents.rl.ppo.GoalFeatures``; :mod:`agents.rl.ppo` re-exports it so that they still load.

This module imports torch and stable-baselines3; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

__all__ = ["GoalFeatures"]


class GoalFeatures(BaseFeaturesExtractor):
    """The observation plus the goal's unit direction and a distance feature.

    The observation's first two entries are the goal offset over the world's size; this
    turns them back into metres (``world_size``), and appends ``offset / |offset|`` (2) and
    ``d / (1 + d)`` for the distance ``d`` [m], which resolves the last metre before the goal
    that the raw offset (0.3 m is 0.012) hardly shows. No parameters: it is saved with the
    model and costs a few tensor operations.

    :param observation_space: the env's ``Box`` of shape ``(4 + n_beams,)``, or ``k`` of them
        stacked (``frame_size``).
    :param world_size: [m] width and height the offset was divided by.
    :param diagonal: the offset is in the robot's frame over the world's diagonal (the
        differential-drive robot's observation, :mod:`iapf_gym.kinematics`): both entries are
        scaled by ``hypot(*world_size)``.
    :param frame_size: entries of one frame when ``k`` observations are stacked oldest first
        (:mod:`agents.rl.memory`): the goal offset is read from the newest frame. ``None``: one
        frame (the models saved before frame stacking).
    :param near_range: [m] with a positive value, also append each beam's nearness
        ``max(0, 1 - clearance / near_range)`` of the newest frame, where the clearance is the
        range (``observation[lidar_start + i] * lidar_scale``) minus ``robot_radius``. The raw
        range is over 5 m, so the last 0.3 m before a touch are 0.06 of an input; the nearness
        spreads them over 0.3 / near_range. 0 (the default, and every model saved before it):
        not appended.
    :param lidar_start: the newest frame's entry where the lidar begins (4 for the holonomic
        robot, 6 for the differential-drive robot).
    """

    def __init__(self, observation_space: gym.spaces.Box,
                 world_size: Sequence[float] = (25.0, 20.0),
                 frame_size: int | None = None, diagonal: bool = False,
                 near_range: float = 0.0, lidar_start: int = 4, lidar_scale: float = 5.0,
                 robot_radius: float = 0.2) -> None:
        shape = observation_space.shape
        if shape is None or len(shape) != 1 or shape[0] < 4:
            raise ValueError(f"observation_space: expected a 1-D Box with at least 4 entries "
                             f"(goal offset, velocity, ...), got shape {shape}")
        size = int(shape[0]) if frame_size is None else frame_size
        if not isinstance(size, int) or not 4 <= size <= shape[0] or shape[0] % size:
            raise ValueError(f"frame_size: expected a divisor of {shape[0]} of at least 4, got "
                             f"{frame_size!r}")
        if not (math.isfinite(near_range) and near_range >= 0):
            raise ValueError(f"near_range: expected a non-negative finite number [m], got "
                             f"{near_range!r}")
        if near_range > 0 and not 4 <= lidar_start < size:
            raise ValueError(f"lidar_start: expected an entry in [4, {size}) of a frame, got "
                             f"{lidar_start!r}")
        n_near = size - lidar_start if near_range > 0 else 0
        super().__init__(observation_space, features_dim=int(shape[0]) + 3 + n_near)
        self.start = int(shape[0]) - size  # the newest frame's first entry
        self.near_range = float(near_range)
        self.lidar_start = int(lidar_start)
        self.lidar_scale = float(lidar_scale)
        self.robot_radius = float(robot_radius)
        scale = tuple(world_size)
        if diagonal:
            scale = (math.hypot(*scale),) * 2
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        offset = observations[:, self.start:self.start + 2] * self.scale
        distance = torch.linalg.vector_norm(offset, dim=1, keepdim=True)
        direction = offset / distance.clamp_min(1e-6)
        parts = [observations, direction, distance / (1.0 + distance)]
        if self.near_range > 0:
            ranges = observations[:, self.start + self.lidar_start:]
            clearance = ranges * self.lidar_scale - self.robot_radius
            parts.append((1.0 - clearance / self.near_range).clamp(0.0, 1.0))
        return torch.cat(parts, dim=1)
