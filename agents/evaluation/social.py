"""Social metrics of one episode among movers, and the BARN score: pure functions of arrays.

The robot's trajectory is ``robot[k]``, its centre at time ``k * dt`` (k = 0 .. T); the movers'
ground-truth centres are ``movers[k, j]`` at the same times (from
``env.unwrapped.ground_truth_obstacles()``, which planners never see), with radii ``radii[j]``.
Every metric is a finite float: distances and times that have no value are capped (an episode of
one sample has no velocity, so its time to collision is the cap).

=========================  ========================================================================
key                        meaning
=========================  ========================================================================
``min_distance``           smallest surface-to-surface distance robot-mover over the samples [m],
                           negative on an overlap; capped at :data:`DISTANCE_CAP`
``discomfort_share``       share of the samples at which some mover's surface is within
                           :data:`DISCOMFORT_DISTANCE` (0.25 m) of the robot's: CrowdNav++'s
                           discomfort distance (Liu et al., "Intention aware robot crowd navigation
                           with attention-based interaction graph", ICRA 2023; CrowdNav, Chen et
                           al. ICRA 2019, used 0.2 m), surface to surface as there
``intimate_share``         share of the samples at which the nearest mover's *centre* is within
                           :data:`INTIMATE_DISTANCE` (0.45 m) of the robot's surface: HuNavSim's
                           intimate space (Pérez-Higueras et al., "HuNavSim: a ROS 2 human
                           navigation simulator for benchmarking human-aware robot navigation",
                           RA-L 2023; ``hunav_evaluator``'s ``space_intrusions``, which measures
                           robot surface to person centre), Hall's proxemics
``personal_share``         the same for HuNavSim's personal space, [0.45 m, 1.2 m)
``min_ttc_s``              the smallest constant-velocity time to collision over the samples and
                           movers [s], capped at :data:`TTC_HORIZON` (5 s); 0 while overlapping
``path_irregularity``      SocNavBench's path irregularity [rad/m] (Biswas et al., "SocNavBench: a
                           grounded simulation testing framework for evaluating social navigation",
                           THRI 2022, after Guzzi et al. ICRA 2013): the sum over samples of the
                           angle between the robot's heading and the direction to the goal,
                           over the path length; the holonomic robot's heading is the direction
                           of its next step (steps under :data:`MIN_STEP` carry none and are
                           skipped). A sum per sample, so it grows with the control rate: here
                           dt = 0.1 s.
=========================  ========================================================================

Time to collision at sample k, for a mover at relative position ``p = m_k - r_k`` and relative
velocity ``v = (m_{k+1} - m_k - r_{k+1} + r_k) / dt`` (the step that follows; the last sample
uses the step before it): the smallest ``tau >= 0`` with ``|p + v tau| = R`` (R the sum of the
radii), or the cap if the two never meet on those lines. The velocities are finite differences
of the sampled positions, not the commands: what a bystander with a stopwatch would measure.

:func:`barn_score` is the BARN challenge's navigation metric (Perille et al., "Benchmarking
metric ground navigation", SSRR 2020; the challenge's ``run.py``, Xiao et al., "Autonomous
ground navigation in highly constrained spaces: lessons learned from the BARN challenge at
ICRA 2022", RA-M 2022): ``success * optimal_time / clip(actual_time, 2 optimal_time, 8
optimal_time)``, in [0, 0.5]; ``optimal_time`` is the reference shortest path's length over the
robot's top speed (BARN: the path over the Jackal's 2 m/s). Some years of the challenge clip at
4x instead of 2x; :data:`BARN_CLIP` says which this is.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BARN_CLIP",
    "DISCOMFORT_DISTANCE",
    "DISTANCE_CAP",
    "INTIMATE_DISTANCE",
    "PERSONAL_DISTANCE",
    "SOCIAL_KEYS",
    "TTC_HORIZON",
    "barn_score",
    "min_time_to_collision",
    "path_irregularity",
    "social_metrics",
]

DISCOMFORT_DISTANCE = 0.25  # [m] surface to surface (CrowdNav++)
INTIMATE_DISTANCE = 0.45  # [m] robot surface to person centre (HuNavSim)
PERSONAL_DISTANCE = 1.2  # [m] the personal band's outer edge (HuNavSim)
TTC_HORIZON = 5.0  # [s] a time to collision beyond this is "none coming"
DISTANCE_CAP = 2000.0  # [m] beyond any world's diagonal (sides of at most 1,000 m: 1,415 m)
MIN_STEP = 1e-3  # [m] steps shorter than this carry no heading
BARN_CLIP = (2.0, 8.0)  # actual time is clipped to these multiples of the optimal time

#: the keys of :func:`social_metrics`, in order
SOCIAL_KEYS = ("min_distance", "discomfort_share", "intimate_share", "personal_share",
               "min_ttc_s", "path_irregularity")

FloatArray = NDArray[np.float64]


def _finite(array: ArrayLike, shape_tail: tuple[int, ...], name: str) -> FloatArray:
    values = np.asarray(array, dtype=np.float64)
    if values.ndim != 1 + len(shape_tail) or values.shape[1:] != shape_tail or len(values) == 0:
        raise ValueError(f"{name}: expected shape (T+1, {', '.join(map(str, shape_tail))}) with "
                         f"T+1 >= 1, got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name}: expected finite numbers, got NaN or inf")
    return values


def _inputs(robot: ArrayLike, movers: ArrayLike, radii: ArrayLike
            ) -> tuple[FloatArray, FloatArray, FloatArray]:
    points = _finite(robot, (2,), "robot")
    mover_radii = np.asarray(radii, dtype=np.float64).reshape(-1)
    if len(mover_radii) == 0:
        raise ValueError("radii: expected at least one mover, got none")
    if not np.all(np.isfinite(mover_radii) & (mover_radii > 0.0)):
        raise ValueError(f"radii: expected positive finite radii, got {mover_radii}")
    centres = _finite(movers, (len(mover_radii), 2), "movers")
    if len(centres) != len(points):
        raise ValueError(f"movers: expected {len(points)} samples (one per robot position), got "
                         f"{len(centres)}")
    return points, centres, mover_radii


def _check_positive(value: float, name: str) -> float:
    number = float(value)
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return number


def _velocities(track: FloatArray, dt: float) -> FloatArray:
    """Per-sample velocity: the step that follows, the last sample the step before; zero for a
    single sample."""
    if len(track) == 1:
        return np.zeros_like(track)
    steps = np.diff(track, axis=0) / dt
    return np.concatenate((steps, steps[-1:]), axis=0)


def min_time_to_collision(robot: ArrayLike, movers: ArrayLike, radii: ArrayLike,
                          robot_radius: float, dt: float, horizon: float = TTC_HORIZON) -> float:
    """The smallest constant-velocity time to collision [s] over the samples and movers, capped
    at ``horizon``; 0 at a sample where the robot overlaps a mover (see the module docstring).

    :param robot: (T+1, 2) robot centres [m]. :param movers: (T+1, K, 2) mover centres [m].
    :param radii: (K,) mover radii [m]. :param robot_radius: [m]. :param dt: the step [s].
    :param horizon: the cap [s].
    """
    points, centres, mover_radii = _inputs(robot, movers, radii)
    dt = _check_positive(dt, "dt")
    horizon = _check_positive(horizon, "horizon")
    reach = mover_radii[None, :] + _check_positive(robot_radius, "robot_radius")  # (1, K)
    offset = centres - points[:, None, :]  # (T+1, K, 2)
    closing = _velocities(centres, dt) - _velocities(points, dt)[:, None, :]
    a = np.einsum("tkj,tkj->tk", closing, closing)
    b = 2.0 * np.einsum("tkj,tkj->tk", offset, closing)
    c = np.einsum("tkj,tkj->tk", offset, offset) - reach * reach
    discriminant = b * b - 4.0 * a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        entry = (-b - np.sqrt(np.maximum(discriminant, 0.0))) / (2.0 * a)
    meets = (a > 0.0) & (discriminant >= 0.0) & (entry >= 0.0)
    ttc = np.where(meets, entry, horizon)
    ttc = np.where(c <= 0.0, 0.0, ttc)  # overlapping now
    return float(min(np.min(ttc), horizon))


def path_irregularity(robot: ArrayLike, goal: ArrayLike, min_step: float = MIN_STEP) -> float:
    """SocNavBench's path irregularity [rad/m]: the sum, over the samples that move, of the
    angle between the step's heading and the direction from its start to the goal, over the
    path length; 0.0 for a robot that never moved.

    :param robot: (T+1, 2) robot centres [m]. :param goal: the goal (2,) [m].
    :param min_step: steps shorter than this [m] carry no heading and are skipped.
    """
    points = _finite(robot, (2,), "robot")
    target = np.asarray(goal, dtype=np.float64).reshape(-1)
    if target.shape != (2,) or not np.all(np.isfinite(target)):
        raise ValueError(f"goal: expected a finite point (x, y), got {goal!r}")
    steps = np.diff(points, axis=0)
    lengths = np.hypot(steps[:, 0], steps[:, 1])
    total = float(lengths.sum())
    moving = lengths > min_step
    if total == 0.0 or not moving.any():
        return 0.0
    to_goal = target[None, :] - points[:-1][moving]
    heading = steps[moving]
    cross = heading[:, 0] * to_goal[:, 1] - heading[:, 1] * to_goal[:, 0]
    dot = np.einsum("kj,kj->k", heading, to_goal)
    # a step taken from the goal itself has no direction to the goal: it counts as on course
    angle = np.where(np.hypot(*to_goal.T) > 0.0, np.abs(np.arctan2(cross, dot)), 0.0)
    return float(angle.sum() / total)


def social_metrics(robot: ArrayLike, movers: ArrayLike, radii: ArrayLike, robot_radius: float,
                   dt: float, goal: ArrayLike) -> dict[str, float]:
    """Every metric of the module docstring, keyed by :data:`SOCIAL_KEYS`; finite floats.

    :param robot: (T+1, 2) robot centres [m], ``robot[k]`` at time ``k * dt``.
    :param movers: (T+1, K, 2) the movers' centres at the same times [m], K >= 1.
    :param radii: (K,) the movers' radii [m]. :param robot_radius: [m].
    :param dt: the control step [s]. :param goal: the robot's goal (2,) [m].
    :raises ValueError: for shapes that do not match, no mover, or non-finite numbers.
    """
    points, centres, mover_radii = _inputs(robot, movers, radii)
    robot_radius = _check_positive(robot_radius, "robot_radius")
    offset = centres - points[:, None, :]
    centre_distance = np.hypot(offset[..., 0], offset[..., 1])  # (T+1, K)
    surface = (centre_distance - mover_radii[None, :]).min(axis=1) - robot_radius  # (T+1,)
    to_centre = centre_distance.min(axis=1) - robot_radius  # HuNavSim: robot surface to centre
    return {
        "min_distance": float(min(surface.min(), DISTANCE_CAP)),
        "discomfort_share": float(np.mean(surface < DISCOMFORT_DISTANCE)),
        "intimate_share": float(np.mean(to_centre < INTIMATE_DISTANCE)),
        "personal_share": float(np.mean((to_centre >= INTIMATE_DISTANCE)
                                        & (to_centre < PERSONAL_DISTANCE))),
        "min_ttc_s": min_time_to_collision(points, centres, mover_radii, robot_radius, dt),
        "path_irregularity": path_irregularity(points, goal),
    }


def barn_score(success: bool, actual_time: float, reference_length: float, max_speed: float,
               clip: tuple[float, float] = BARN_CLIP) -> float:
    """The BARN navigation metric: ``success * OT / clip(actual_time, 2 OT, 8 OT)`` with the
    optimal time ``OT = reference_length / max_speed``; 0.0 on a failure or when no reference
    path exists (an infinite or non-positive ``reference_length``).

    :param actual_time: the episode's simulated time [s]. :param reference_length: the shortest
        collision-free path's length [m]. :param max_speed: the robot's top speed [m/s].
    :param clip: the multiples of OT that the actual time is clipped to.
    """
    speed = _check_positive(max_speed, "max_speed")
    if not success or not (math.isfinite(reference_length) and reference_length > 0.0):
        return 0.0
    if not (math.isfinite(actual_time) and actual_time >= 0.0):
        raise ValueError(f"actual_time: expected a finite time >= 0, got {actual_time!r}")
    optimal = reference_length / speed
    return float(optimal / min(max(actual_time, clip[0] * optimal), clip[1] * optimal))
