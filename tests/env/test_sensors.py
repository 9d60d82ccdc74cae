"""The lidar against a brute-force reference: sphere tracing along each beam on the exact
signed distance of the world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from iapf_gym.sensors import Lidar, LidarConfig

SIZE = (25.0, 20.0)


def _distance_to_surfaces(point: np.ndarray, circles: np.ndarray) -> float:
    wall = min(point[0], SIZE[0] - point[0], point[1], SIZE[1] - point[1])
    if not len(circles):
        return wall
    return min(wall, float((np.hypot(*(circles[:, :2] - point).T) - circles[:, 2]).min()))


def _reference_range(origin: np.ndarray, angle: float, circles: np.ndarray,
                     max_range: float) -> float:
    """March along the beam by the distance to the nearest surface (never overshoots)."""
    direction = np.array((math.cos(angle), math.sin(angle)))
    travelled = 0.0
    while travelled < max_range:
        gap = _distance_to_surfaces(origin + travelled * direction, circles)
        if gap < 1e-10:
            return travelled
        travelled += gap
    return max_range


@pytest.mark.parametrize("seed", range(20))
def test_lidar_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lidar = Lidar(LidarConfig(n_beams=int(rng.integers(4, 64)), max_range=float(
        rng.uniform(2.0, 12.0))))
    circles = np.column_stack((rng.uniform(0, SIZE[0], 30), rng.uniform(0, SIZE[1], 30),
                               rng.uniform(0.2, 1.5, 30)))
    while True:
        origin = rng.uniform((0.3, 0.3), (SIZE[0] - 0.3, SIZE[1] - 0.3))
        if _distance_to_surfaces(origin, circles) > 0.05:
            break
    ranges = lidar.scan(origin, circles, SIZE)
    reference = [_reference_range(origin, a, circles, lidar.max_range) for a in lidar.angles]
    np.testing.assert_allclose(ranges, reference, rtol=0, atol=1e-6)


def test_beams_along_the_axes_hit_the_walls() -> None:
    lidar = Lidar(LidarConfig(n_beams=4, max_range=100.0))
    ranges = lidar.scan(np.array([5.0, 8.0]), np.empty((0, 3)), SIZE)
    np.testing.assert_allclose(ranges, [20.0, 12.0, 5.0, 8.0])


def test_no_return_reads_max_range_and_circles_behind_are_ignored() -> None:
    lidar = Lidar(LidarConfig(n_beams=2, max_range=3.0))
    circles = np.array([[12.0, 10.0, 0.5], [8.0, 10.0, 0.5]])  # one ahead (+x), one behind
    ranges = lidar.scan(np.array([10.0, 10.0]), circles[:1], SIZE)
    np.testing.assert_allclose(ranges, [1.5, 3.0])
    ranges = lidar.scan(np.array([10.0, 10.0]), circles, SIZE)
    np.testing.assert_allclose(ranges, [1.5, 1.5])


@pytest.mark.parametrize(("n_beams", "max_range"), [(0, 5.0), (True, 5.0), (32, 0.0),
                                                    (32, math.nan), (2.5, 5.0)])
def test_bad_sensor_parameters(n_beams: int, max_range: float) -> None:
    with pytest.raises(ValueError, match=r"n_beams|max_range"):
        LidarConfig(n_beams=n_beams, max_range=max_range)
