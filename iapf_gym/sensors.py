"""A 360-degree range sensor (lidar), closed-form and vectorised in numpy.

Beams start at the robot's centre and point in fixed world-frame directions (the holonomic
robot has no heading). Each beam returns the distance to the first obstacle surface or wall it
meets, or ``max_range``. The sensor sees every obstacle: known, unknown and moving.

Measured on the project's machine: one 32-beam scan among 26 circles costs about as much as a
single pymunk ``segment_query_first`` per beam would cost for two beams.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LidarConfig:
    """:param n_beams: number of beams, evenly spread over 360 degrees, the first along +x.
    :param max_range: the range reported when a beam meets nothing [m]."""

    n_beams: int = 32
    max_range: float = 5.0  # [m]

    def __post_init__(self) -> None:
        if isinstance(self.n_beams, bool) or not isinstance(self.n_beams, (int, np.integer)) \
                or self.n_beams < 1:
            raise ValueError(f"n_beams: expected a positive integer, got {self.n_beams!r}")
        if isinstance(self.max_range, bool) or not isinstance(self.max_range, (int, float)) \
                or not (math.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"max_range: expected a positive finite distance, got "
                             f"{self.max_range!r}")


class Lidar:
    """Closed-form ray casting against circles and the world's rectangle.

    :param config: beam count and range.
    """

    def __init__(self, config: LidarConfig) -> None:
        self.config = config
        self.angles = np.arange(config.n_beams) * (2.0 * math.pi / config.n_beams)
        self.directions = np.column_stack((np.cos(self.angles), np.sin(self.angles)))
        directions = self.directions.T.copy()  # (2, n)
        directions[np.abs(directions) < 1e-15] = 0.0
        with np.errstate(divide="ignore"):
            self._inverse = 1.0 / np.abs(directions)  # inf along a wall: it is never hit
        self._toward_far_wall = directions > 0.0
        self._wall_size: tuple[float, float] | None = None

    @property
    def max_range(self) -> float:
        return float(self.config.max_range)

    def scan(self, origin: np.ndarray, circles: np.ndarray, size: tuple[float, float]
             ) -> np.ndarray:
        """Ranges [m] from ``origin`` along every beam, float64 (n_beams,).

        :param origin: beam origin (the robot's centre), inside the world.
        :param circles: (M, 3) x, y, radius of every obstacle.
        :param size: the world's width and height; its walls bound every beam.
        """
        if self._wall_size != size:
            # the wall each beam meets on each axis, as a signed coordinate: +far or -near (0)
            self._wall_size = size
            self._wall_sign = np.where(self._toward_far_wall, 1.0, -1.0)
            self._wall_coordinate = np.where(self._toward_far_wall,
                                             np.array(size, dtype=np.float64)[:, None], 0.0)
        # walls: distance to the wall ahead on each axis over |direction|, the nearer axis wins
        origin_column = np.asarray(origin, dtype=np.float64)[:, None]
        ahead = (self._wall_coordinate - origin_column) * self._wall_sign * self._inverse
        ranges = ahead.min(axis=0)
        np.minimum(ranges, self.config.max_range, out=ranges)
        if len(circles):
            offsets = circles[:, :2] - origin_column[:, 0]  # (M, 2)
            # t = b - sqrt(b^2 - c): b the offset's projection on the beam, c = |offset|^2 - r^2
            along = self.directions @ offsets.T  # (n, M)
            inside = np.einsum("ij,ij->i", offsets, offsets) - circles[:, 2] * circles[:, 2]
            discriminant = along * along - inside
            hit = along - np.sqrt(np.maximum(discriminant, 0.0))
            # a miss (negative discriminant) or a circle behind the origin: no return
            hit[(discriminant < 0.0) | (hit < 0.0)] = np.inf
            if inside.min() <= 0.0:  # an origin inside a circle (only ever after a collision)
                hit[:, inside <= 0.0] = 0.0
            np.minimum(ranges, hit.min(axis=1), out=ranges)
        return ranges
