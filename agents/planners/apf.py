"""Traditional artificial potential field (paper section 2, after Khatib 1986).

The potential (eq. 9) is the attractive bowl of the goal plus one Khatib repulsive term per
obstacle; the robot's velocity command follows the force (eq. 10), its negative gradient:

- attraction, eqs. (5)-(6): ``U_att = 1/2 k |X - X_g|^2``, ``F_att = k (X_g - X)``;
- repulsion, eqs. (7)-(8): ``U_rep = 1/2 eta (1/rho - 1/rho0)^2`` for ``rho <= rho0`` (else 0),
  ``F_rep = eta (1/rho - 1/rho0) (1/rho^2) d rho / d X``, where ``rho`` is the *clearance*: the
  distance from the robot's surface to the obstacle's surface (centre distance minus both
  radii; for a wall, the distance to the wall minus the robot radius);
- superposition, eqs. (9)-(10): ``U = U_att + sum_i U_rep,i``, ``F = F_att + sum_i F_rep,i``.

Obstacles are circles: the known map's (``info["known_obstacles"]``), the four walls, and the
lidar's returns that the known map does not explain, each taken as a point obstacle (radius 0).
Only one point per object is kept, the nearest: a return whose range is a local minimum of the
scan over its neighbouring beams (so an object seen by five beams repels once, not five times).

Speed mapping (first-order, "kinematic" APF): the force is read as a velocity in m/s, so the
command is ``F`` itself, its magnitude capped at the robot's max speed. Units: ``k`` [1/s],
``eta`` [m^4/s] (so ``F_rep`` is in m/s), ``rho0`` [m].

Defaults for the 25 x 20 world (robot radius 0.2 m, obstacles 0.5 m, 1 m/s): ``k = 1 /s`` (full
speed until 1 m from the goal), ``eta = 0.5 m^4/s`` and ``rho0 = 1.5 m``: 20 m from the goal the
attraction (20 m/s) balances the repulsion at 0.27 m clearance, 2 m from it at 0.55 m. Over 100
paper maps the robot's closest approach to any obstacle was 0.21 m, and it never collided.

This is the traditional method on purpose: there is no escape logic. Where attraction and
repulsion cancel (a U-shaped group opening toward the robot, the paper's Figure 3 (a), (c)) the
robot stops at the local minimum, without colliding and without progress. Nor is the "goal
non-reachable with obstacle nearby" case handled: with an obstacle within ``rho0`` of the goal
the field's minimum lies short of the goal (:mod:`agents.planners.iapf` handles both).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from agents.planners.policy import EpisodeInfo, Perception, ScriptedPolicy, explained_by_map
from agents.planners.scan_filter import EXPLAINED_SIGMAS

DEFAULT_ATTRACTION_GAIN = 1.0  # k [1/s]
DEFAULT_REPULSION_GAIN = 0.5  # eta [m^4/s]
DEFAULT_INFLUENCE_DISTANCE = 1.5  # rho0 [m]
MIN_CLEARANCE = 1e-3  # [m]: rho is floored here, inside an obstacle the push stays finite


# -- eqs. (5)-(8) ------------------------------------------------------------------------------
def attractive_potential(position: np.ndarray, goal: np.ndarray, gain: float) -> np.ndarray:
    """Eq. (5): ``1/2 k |X - X_g|^2`` for points (..., 2) [m]."""
    offset = np.asarray(position, dtype=np.float64) - goal
    return 0.5 * gain * np.sum(offset * offset, axis=-1)


def attractive_force(position: np.ndarray, goal: np.ndarray, gain: float) -> np.ndarray:
    """Eq. (6): ``k (X_g - X)`` for points (..., 2) [m]."""
    return gain * (np.asarray(goal, dtype=np.float64) - position)


def repulsive_potential(clearance: np.ndarray, gain: float, influence: float) -> np.ndarray:
    """Eq. (7): ``1/2 eta (1/rho - 1/rho0)^2`` where ``rho <= rho0``, else 0.

    :param clearance: rho [m] (floored at ``MIN_CLEARANCE``).
    """
    rho = np.maximum(clearance, MIN_CLEARANCE)
    term = 1.0 / rho - 1.0 / influence
    return np.where(rho <= influence, 0.5 * gain * term * term, 0.0)


def repulsive_magnitude(clearance: np.ndarray, gain: float, influence: float) -> np.ndarray:
    """Eq. (8) without its direction: ``eta (1/rho - 1/rho0) / rho^2`` where ``rho <= rho0``
    (else 0), the force along ``d rho / d X`` [m/s]."""
    rho = np.maximum(clearance, MIN_CLEARANCE)
    return np.where(rho <= influence, gain * (1.0 / rho - 1.0 / influence) / (rho * rho), 0.0)


@dataclass(frozen=True)
class APFParams:
    """Gains of the field (see the module docstring for units and why these defaults).

    :param attraction_gain: k [1/s].
    :param repulsion_gain: eta [m^4/s].
    :param influence_distance: rho0 [m].
    """

    attraction_gain: float = DEFAULT_ATTRACTION_GAIN
    repulsion_gain: float = DEFAULT_REPULSION_GAIN
    influence_distance: float = DEFAULT_INFLUENCE_DISTANCE

    def __post_init__(self) -> None:
        for name in ("attraction_gain", "repulsion_gain", "influence_distance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")


class PotentialField:
    """The field of eqs. (9)-(10) for a fixed set of circular obstacles and the walls.

    :param goal: X_g [m].
    :param circles: (K, 3) x, y, radius [m]; radius 0 makes a point obstacle.
    :param robot_radius: [m], subtracted so that rho is the surface-to-surface clearance.
    :param params: gains.
    :param world_size: width and height [m] of the walled world, or None for no walls.
    """

    def __init__(self, goal: np.ndarray, circles: np.ndarray, robot_radius: float,
                 params: APFParams, world_size: np.ndarray | None = None) -> None:
        self.goal = np.asarray(goal, dtype=np.float64).reshape(2)
        circles = np.asarray(circles, dtype=np.float64)
        if circles.size and (circles.ndim != 2 or circles.shape[1] != 3):
            raise ValueError(f"circles: expected shape (K, 3), got {circles.shape}")
        self.circles = circles.reshape(-1, 3)
        self.robot_radius = float(robot_radius)
        self.params = params
        self.world_size = None if world_size is None else np.asarray(world_size, np.float64)

    def _clearances(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """rho (N, M) to every circle and wall, and d rho / d X (N, M, 2)."""
        offsets = points[:, None, :] - self.circles[None, :, :2]
        distances = np.hypot(offsets[..., 0], offsets[..., 1])
        rho = distances - self.circles[None, :, 2] - self.robot_radius
        gradient = offsets / np.maximum(distances, 1e-12)[..., None]
        if self.world_size is not None:
            width, height = self.world_size
            x, y = points[:, 0], points[:, 1]
            walls = np.column_stack((x, width - x, y, height - y)) - self.robot_radius
            normals = np.broadcast_to(np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0],
                                                [0.0, -1.0]]), (len(points), 4, 2))
            rho = np.concatenate((rho, walls), axis=1)
            gradient = np.concatenate((gradient, normals), axis=1)
        return rho, gradient

    def potential(self, points: np.ndarray) -> np.ndarray:
        """Eq. (9) at points (2,) or (N, 2) [m]; for heat maps."""
        points = np.asarray(points, dtype=np.float64)
        flat = points.reshape(-1, 2)
        p = self.params
        rho, _ = self._clearances(flat)
        total = attractive_potential(flat, self.goal, p.attraction_gain)
        total = total + repulsive_potential(rho, p.repulsion_gain,
                                            p.influence_distance).sum(axis=1)
        return total.reshape(points.shape[:-1])

    def force(self, points: np.ndarray) -> np.ndarray:
        """Eq. (10), ``-grad U``, at points (2,) or (N, 2) [m]; same shape as ``points``."""
        points = np.asarray(points, dtype=np.float64)
        flat = points.reshape(-1, 2)
        p = self.params
        rho, gradient = self._clearances(flat)
        magnitude = repulsive_magnitude(rho, p.repulsion_gain, p.influence_distance)
        total = attractive_force(flat, self.goal, p.attraction_gain)
        total = total + np.einsum("nm,nmk->nk", magnitude, gradient)
        return total.reshape(points.shape)


def nearest_returns(points: np.ndarray, ranges: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """The hit points whose range is a local minimum of the scan (cyclic over the beams): the
    nearest point of each object the lidar sees.

    :param points: (n, 2) hit point of every beam [m] (ignored where ``hit`` is False).
    :param ranges: (n,) [m].
    :param hit: (n,) whether each beam returned.
    """
    masked = np.where(hit, ranges, np.inf)
    previous, following = _neighbours(len(ranges))
    # strict on one side so that a plateau of equal ranges yields a single point
    local = hit & (masked < masked[previous]) & (masked <= masked[following])
    if not local.any() and hit.any():  # every returning beam at the same range
        local[int(np.argmin(masked))] = True
    return points[local]


@functools.lru_cache(maxsize=8)
def _neighbours(count: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the previous and the next beam, cyclically."""
    index = np.arange(count)
    return (index - 1) % count, (index + 1) % count


def speed_mapping(force: np.ndarray, max_speed: float) -> np.ndarray:
    """Force read as a velocity [m/s], its magnitude capped at ``max_speed``."""
    x, y = float(force[0]), float(force[1])
    magnitude = math.hypot(x, y)
    if magnitude > max_speed:
        return np.array((x * (max_speed / magnitude), y * (max_speed / magnitude)))
    return np.array((x, y))


class APFPolicy(ScriptedPolicy):
    """Traditional APF: repulsion from the known map, the walls and unexplained lidar returns.

    :param params: k, eta, rho0.
    :param use_lidar: add repulsion from lidar returns the known map does not explain.
    """

    def __init__(self, params: APFParams | None = None, use_lidar: bool = True) -> None:
        super().__init__()
        self.params = APFParams() if params is None else params
        self.use_lidar = bool(use_lidar)
        self.field: PotentialField | None = None

    def _on_reset(self, episode: EpisodeInfo) -> None:
        self.field = PotentialField(episode.goal, episode.known_obstacles, episode.robot_radius,
                                    self.params, episode.world_size)

    def potential(self, points: np.ndarray) -> np.ndarray:
        """Eq. (9) of the known map's field at points (..., 2) [m] (for heat maps)."""
        if self.field is None:
            raise RuntimeError("potential: expected reset(info) first, got no episode")
        return self.field.potential(points)

    def local_field(self, perception: Perception) -> PotentialField:
        """The field the robot acts on now: the known map plus the unexplained returns."""
        episode, field = self.episode, self.field
        if episode is None or field is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        if not self.use_lidar:
            return field
        points = unexplained_nearest(episode, perception)
        if len(points) == 0:
            return field
        circles = np.vstack((field.circles, np.column_stack((points, np.zeros(len(points))))))
        return PotentialField(field.goal, circles, field.robot_radius, field.params,
                              field.world_size)

    def _act(self, perception: Perception) -> np.ndarray:
        if self.episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        force = self.local_field(perception).force(perception.position)
        return speed_mapping(force, self.episode.max_speed)


def unexplained_nearest(episode: EpisodeInfo, perception: Perception,
                        tolerance: float = 0.05) -> np.ndarray:
    """Nearest point of each object the lidar sees that the known map does not explain: the
    local range minima among the returns lying farther than ``tolerance`` [m] from every wall
    and known obstacle surface."""
    ranges = perception.ranges
    hit = ranges < episode.lidar_max_range * (1.0 - 1e-6)
    if not hit.any():
        return np.empty((0, 2))
    points = perception.position[None, :] + ranges[:, None] * perception.beam_directions
    if episode.range_std:  # a noisy lidar reads known surfaces short (mapping.py)
        tolerance += EXPLAINED_SIGMAS * episode.range_std
    hit &= ~explained_by_map(episode, points, tolerance)
    if not hit.any():
        return np.empty((0, 2))
    return nearest_returns(points, ranges, hit)
