"""Training-time reward shaping of a single env: :class:`ProximityPenalty` (the batched form for
a ``VecEnv`` is :class:`agents.rl.vec.VecProximityPenalty`, by the same formula).

Imports stable-baselines3 through :mod:`agents.rl.vec`; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from agents.rl.vec import approach_penalty, check_proximity_args, proximity_penalty

__all__ = ["ProximityPenalty"]


class ProximityPenalty(gym.Wrapper):
    """Training-time shaping: subtract ``weight * (1 - clearance / margin)`` from the reward
    of every step that ends with the clearance under ``margin``.

    The clearance is the nearest lidar range (``observation[lidar_start:] * lidar_scale`` [m])
    minus ``robot_radius``; the lidar starts at entry 4 of the holonomic robot's observation
    and at 6 of the differential-drive robot's. The penalty is also reported as
    ``info["proximity_penalty"]``; ``info["is_success"]`` and ``info["collision"]`` pass
    through unchanged.

    With ``approach_weight > 0`` the penalty also holds the closing-speed term of
    :func:`agents.rl.vec.approach_penalty` (the speed toward each return closer than
    ``approach_margin``), reported alone as ``info["approach_penalty"]``.
    """

    def __init__(self, env: gym.Env, weight: float, margin: float = 0.3,
                 robot_radius: float = 0.2, lidar_scale: float = 5.0,
                 lidar_start: int = 4, approach_weight: float = 0.0,
                 approach_margin: float = 0.6) -> None:
        super().__init__(env)
        check_proximity_args("ProximityPenalty", weight, margin, lidar_scale, approach_weight,
                             approach_margin)
        self.approach_weight = float(approach_weight)
        self.approach_margin = float(approach_margin)
        self.weight = float(weight)
        self.margin = float(margin)
        self.robot_radius = float(robot_radius)
        self.lidar_scale = float(lidar_scale)
        if isinstance(lidar_start, bool) or not isinstance(lidar_start, int) \
                or lidar_start < 0:
            raise ValueError(f"ProximityPenalty: expected lidar_start a non-negative "
                             f"integer, got {lidar_start!r}")
        self.lidar_start = lidar_start

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        nearest = float(np.min(observation[self.lidar_start:]))
        penalty = float(proximity_penalty(nearest, self.weight, self.margin, self.robot_radius,
                                          self.lidar_scale))
        info = {**info}
        if self.approach_weight > 0:
            approach = float(approach_penalty(
                np.asarray(observation, dtype=np.float64)[None, :], self.lidar_start,
                self.approach_weight, self.approach_margin, self.robot_radius,
                self.lidar_scale)[0])
            info["approach_penalty"] = approach
            penalty += approach
        info["proximity_penalty"] = penalty
        return observation, float(reward) - penalty, terminated, truncated, info
