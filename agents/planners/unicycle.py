"""Differential drive for the scripted planners: limits, the (v, w) command, and three ways to
produce it under the acceleration limits.

A differential-drive robot (a unicycle) moves along its heading ``theta`` at the forward speed
``v`` and turns at ``w``: ``x' = v cos(theta)``, ``y' = v sin(theta)``, ``theta' = w``. The env
(``kinematics="diff"``) takes an action ``(a_v, a_w)`` in ``[-1, 1]^2``, ``v = a_v
max_forward_speed`` (``a_v max_reverse_speed`` when negative), ``w = a_w max_turn_rate``, and
rate-limits it per control step ``dt``: the *dynamic window* ``[v_0 - a dt, v_0 + a dt] x [w_0 -
alpha dt, w_0 + alpha dt]`` around the last applied ``(v_0, w_0)`` (what the observation
reports). Every command made here lies in that window, so the env applies it as given.

1. :class:`UnicycleController` turns a desired *world-frame velocity* (the force of APF, IAPF or
   APF-RW read as a velocity) into ``(v, w)``: with ``e`` the angle from the heading to the
   force, ``w = k e`` bounded by the turn-rate limit and by :func:`stopping_turn_rate` (the
   largest rate from which braking at ``alpha``, one step at a time, stops the turn within
   ``|e|``: ``w^2 / (2 alpha) + w dt / 2 <= |e|``, so it never overshoots the force's
   direction), and ``v = |f| cos(e)``, clipped at 0: full speed along the force, slower as it
   points away, and a turn in place when it points behind (the controller never reverses;
   a force straight behind keeps the turn's current sense, so it does not dither). Both are
   then clipped to the window.
2. :class:`RegulatedPurePursuit` follows a path (Macenski, Singh, Martin and Gines, "Regulated
   pure pursuit for robot path tracking", Autonomous Robots 47, 2023): a lookahead point
   ``L = clip(v t_L, L_min, L_max)`` along the path, the pure-pursuit curvature ``kappa = 2
   y_r / L^2`` of the arc to it (``y_r`` its lateral offset in the robot frame), the speed
   regulated down on tight curvature (``v_max r / r_min`` for a radius ``r < r_min``), near
   obstacles (``v * d / d_prox`` within ``d_prox`` of them) and near the goal (linear over
   ``approach_distance``, and never faster than ``sqrt(2 a d_goal)`` so it can stop there),
   ``w = kappa v``; a lookahead point more than ``rotate_threshold`` off the heading (the path
   is behind) is turned to in place first.
3. :func:`dwa_unicycle_choose` is the original Dynamic Window Approach (Fox, Burgard and Thrun,
   "The Dynamic Window Approach to Collision Avoidance", IEEE RAM 4(1), 1997) in ``(v, w)``:
   ``V_s`` the limits (forward only, as the paper's synchro-drive), ``V_d`` the window above
   sampled ``speed_samples x turn_samples`` plus the braking command, each candidate held as a
   circular arc over the horizon, ``V_a`` those with ``dist(v, w) >= v dt + v^2 / (2 a)`` (one
   step of reaction then braking; the robot can brake along the same arc when ``|w / v| a <=
   alpha``, curvature at most 3 /m at the defaults), and the objective ``G = alpha heading +
   beta clearance + gamma velocity``: ``heading = 1 - |theta_t| / pi`` with ``theta_t`` the
   target's bearing from the pose the robot reaches after one step and then braking (the
   paper's), ``clearance = min(dist, cap) / cap`` with ``dist`` the arc length before the first
   hit, ``velocity = v / v_max``.

:func:`arc_guard` is the safety filter in ``(v, w)``: it rolls the command out for one step and
then braking at both limits, and where that path would come closer than ``margin`` to a lidar
return, a known circle or a wall (or closer than the robot already is, inside the margin) it
takes the admissible command of a small set in the window nearest to the asked one (slower
first, then turning), or, when none is, the one that stays farthest from everything.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import ModuleType
from typing import Any

import numpy as np

from agents.planners.following import PathFollower

__all__ = ["GUARD_BACKENDS", "ControllerParams", "DWAUnicycleChoice", "DWAUnicycleParams",
           "DriveCommand", "DriveLimits", "PursuitParams", "RegulatedPurePursuit",
           "UnicycleController", "arc_guard", "arc_rollout", "braking_rollout",
           "compiled_kernel", "drive_action",
           "dwa_unicycle_choose", "free_distance_ahead", "guard_scan", "resolve_guard_backend",
           "stopping_speed", "stopping_turn_rate", "unicycle_window", "velocity_window",
           "wrap_angle"]

DEFAULT_MAX_FORWARD_SPEED = 1.0  # [m/s]
DEFAULT_MAX_REVERSE_SPEED = 0.3  # [m/s]
DEFAULT_MAX_TURN_RATE = 1.5  # [rad/s]
DEFAULT_MAX_LINEAR_ACCEL = 1.0  # [m/s^2]
DEFAULT_MAX_ANGULAR_ACCEL = 3.0  # [rad/s^2]
#: how :func:`guard_scan` and :func:`free_distance_ahead` run: ``"numba"`` (the compiled loops
#: of :mod:`agents.planners.unicycle_kernel`, the ``fast`` extra), ``"numpy"`` (the pure path,
#: the same commands), ``"auto"``: numba where it is installed
GUARD_BACKENDS = ("auto", "numba", "numpy")


def resolve_guard_backend(backend: str = "auto") -> str:
    """The backend ``backend`` names (:data:`GUARD_BACKENDS`): ``"auto"`` is ``"numba"`` where
    numba is installed, else ``"numpy"``.

    :raises ValueError: for another name; ImportError for ``"numba"`` without numba."""
    if backend not in GUARD_BACKENDS:
        raise ValueError(f"backend: expected one of {list(GUARD_BACKENDS)}, got {backend!r}")
    available = _kernel() is not None
    if backend == "auto":
        return "numba" if available else "numpy"
    if backend == "numba" and not available:
        raise ImportError("backend 'numba': expected numba to be installed, got none; "
                          "pip install 'iapf-gym[fast]'", name="numba")
    return backend


@functools.cache
def _kernel() -> ModuleType | None:
    """:mod:`agents.planners.unicycle_kernel` (imports numba), or None without numba."""
    if importlib.util.find_spec("numba") is None:
        return None
    from agents.planners import unicycle_kernel

    return unicycle_kernel


def compiled_kernel() -> ModuleType | None:
    """:mod:`agents.planners.unicycle_kernel` where numba is installed (the ``fast`` extra),
    else None: the diff robot's per-step work compiled (the observation's decoding, the free
    distance ahead, the (v, w) filter), each giving the numbers of its numpy path."""
    return _kernel()


def _kernel_for(backend: str) -> ModuleType | None:
    """The kernel module for a backend name (None: the numpy path)."""
    return _kernel() if resolve_guard_backend(backend) == "numba" else None


def _positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class DriveLimits:
    """The robot's limits as the env publishes them (``info["drive_limits"]``).

    :param max_forward_speed: [m/s].
    :param max_reverse_speed: [m/s] (a positive number).
    :param max_turn_rate: [rad/s].
    :param max_linear_accel: a [m/s^2].
    :param max_angular_accel: alpha [rad/s^2].
    """

    max_forward_speed: float = DEFAULT_MAX_FORWARD_SPEED
    max_reverse_speed: float = DEFAULT_MAX_REVERSE_SPEED
    max_turn_rate: float = DEFAULT_MAX_TURN_RATE
    max_linear_accel: float = DEFAULT_MAX_LINEAR_ACCEL
    max_angular_accel: float = DEFAULT_MAX_ANGULAR_ACCEL

    def __post_init__(self) -> None:
        for item in fields(self):
            _positive(item.name, getattr(self, item.name))

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any]) -> DriveLimits:
        """From ``info["drive_limits"]``; an unknown key is an error that names it."""
        if isinstance(mapping, DriveLimits):
            return mapping
        if not isinstance(mapping, Mapping):
            raise TypeError(f"drive_limits: expected a mapping of the five limits, got "
                            f"{type(mapping).__name__}")
        known = {item.name for item in fields(cls)}
        unknown = sorted(set(mapping) - known)
        if unknown:
            raise ValueError(f"drive_limits: expected keys among {sorted(known)}, got "
                             f"unknown {unknown}")
        return cls(**{key: float(value) for key, value in mapping.items()})


@dataclass(frozen=True)
class DriveCommand:
    """A differential-drive command.

    :param speed: v, forward speed [m/s] (negative: reverse).
    :param turn_rate: w [rad/s], counter-clockwise positive.
    """

    speed: float
    turn_rate: float


def wrap_angle(angle: float) -> float:
    """``angle`` [rad] wrapped to ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def velocity_window(speed: float, turn_rate: float, limits: DriveLimits, dt: float
                    ) -> tuple[float, float, float, float]:
    """The dynamic window ``(v_low, v_high, w_low, w_high)`` reachable in one control step
    from the applied ``(speed, turn_rate)``, intersected with the limits (a measured value
    outside the limits, by rounding, gives the window's nearest edge)."""
    reach_v = limits.max_linear_accel * dt
    reach_w = limits.max_angular_accel * dt
    v_low = max(-limits.max_reverse_speed, speed - reach_v)
    v_high = min(limits.max_forward_speed, speed + reach_v)
    if v_low > v_high:
        v_low = v_high = min(max(speed, -limits.max_reverse_speed), limits.max_forward_speed)
    w_low = max(-limits.max_turn_rate, turn_rate - reach_w)
    w_high = min(limits.max_turn_rate, turn_rate + reach_w)
    if w_low > w_high:
        w_low = w_high = min(max(turn_rate, -limits.max_turn_rate), limits.max_turn_rate)
    return v_low, v_high, w_low, w_high


def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def stopping_turn_rate(error: float, angular_accel: float, dt: float) -> float:
    """The largest turn rate [rad/s] from which braking by ``a = angular_accel * dt`` each
    control step stops the turn within ``|error|`` [rad] (this step included).

    Held for a step each, ``w, w - a, ..., w - n a`` (``n = floor(w / a)``) turn by ``dt ((n +
    1) w - a n (n + 1) / 2)``, linear in ``w`` between multiples of ``a``: solved exactly on
    the piece that the continuous ``w^2 / (2 alpha) + w dt / 2 = |error|`` points at."""
    step = angular_accel * dt
    half = 0.5 * step
    budget = abs(error) / dt
    guess = -half + math.sqrt(half * half + 2.0 * angular_accel * abs(error))
    pieces = int(guess / step)
    for _ in range(4):  # the guess is within a piece of the answer
        rate = (budget + step * pieces * (pieces + 1) / 2.0) / (pieces + 1)
        if rate < pieces * step and pieces > 0:
            pieces -= 1
        elif rate > (pieces + 1) * step:
            pieces += 1
        else:
            return rate
    return min(guess, rate)


def drive_action(command: DriveCommand, limits: DriveLimits) -> np.ndarray:
    """The env's action ``(a_v, a_w)`` in ``[-1, 1]^2`` (float32) for a command: ``v`` over the
    forward (or, negative, the reverse) speed limit, ``w`` over the turn-rate limit; a
    non-finite command becomes zero."""
    speed, turn = float(command.speed), float(command.turn_rate)
    if not (math.isfinite(speed) and math.isfinite(turn)):
        speed = turn = 0.0
    a_v = speed / (limits.max_forward_speed if speed >= 0.0 else limits.max_reverse_speed)
    a_w = turn / limits.max_turn_rate
    return np.array((_clip(a_v, -1.0, 1.0), _clip(a_w, -1.0, 1.0)), dtype=np.float32)


# -- 1. a world velocity to (v, w) -------------------------------------------------------------
@dataclass(frozen=True)
class ControllerParams:
    """Parameters of :class:`UnicycleController`.

    :param heading_gain: k, ``w = k e`` for a heading error ``e`` [1/s] (``k dt`` < 1: no
        overshoot from the gain alone).
    :param behind: a force more than ``pi - behind`` [rad] off the heading counts as straight
        behind: the turn keeps its current sense.
    :param min_force: a desired velocity slower than this [m/s] is a stop.
    """

    heading_gain: float = 3.0  # [1/s]: 0.3 of the error per 0.1 s step
    behind: float = 0.3  # [rad]
    min_force: float = 1e-3  # [m/s]

    def __post_init__(self) -> None:
        for item in fields(self):
            _positive(item.name, getattr(self, item.name))


class UnicycleController:
    """A desired world-frame velocity to a ``(v, w)`` command in the window (module docstring,
    item 1).

    :param limits: the robot's limits.
    :param dt: control step [s].
    :param params: gains.
    """

    def __init__(self, limits: DriveLimits, dt: float, params: ControllerParams | None = None
                 ) -> None:
        self.limits = limits
        self.dt = _positive("dt", dt)
        self.params = params or ControllerParams()

    def command(self, desired: np.ndarray, heading: float, speed: float, turn_rate: float,
                free_distance: float = math.inf) -> DriveCommand:
        """``(v, w)`` for the desired velocity ``desired`` [m/s] (world frame), from the pose's
        ``heading`` [rad] and the applied ``speed`` [m/s] and ``turn_rate`` [rad/s].

        :param free_distance: how far the robot can go straight ahead before it touches
            something [m] (:func:`free_distance_ahead`): ``v`` is kept at
            :func:`stopping_speed` of it, a speed from which it can still stop in time.
        """
        limits, dt, p = self.limits, self.dt, self.params
        fx, fy = float(desired[0]), float(desired[1])
        magnitude = math.hypot(fx, fy)
        v_low, v_high, w_low, w_high = velocity_window(speed, turn_rate, limits, dt)
        if not math.isfinite(magnitude) or magnitude < p.min_force:
            return DriveCommand(_clip(0.0, v_low, v_high), _clip(0.0, w_low, w_high))
        error = wrap_angle(math.atan2(fy, fx) - heading)
        if abs(error) > math.pi - p.behind and turn_rate * error < 0.0:
            # (nearly) straight behind: go on turning the way the robot already turns
            error += math.copysign(2.0 * math.pi, turn_rate)
        bound = min(limits.max_turn_rate, stopping_turn_rate(error, limits.max_angular_accel, dt))
        turn = _clip(p.heading_gain * error, -bound, bound)
        forward = min(magnitude, limits.max_forward_speed) * max(0.0, math.cos(error))
        if free_distance < math.inf:
            forward = min(forward, stopping_speed(free_distance, limits.max_linear_accel, dt))
        return DriveCommand(_clip(forward, v_low, v_high), _clip(turn, w_low, w_high))


    def command_ahead(self, desired: np.ndarray, heading: float, speed: float,
                      turn_rate: float, ranges: np.ndarray, local_directions: np.ndarray,
                      max_range: float, robot_radius: float, margin: float) -> DriveCommand:
        """:meth:`command` with the free distance ahead of :func:`free_distance_ahead` for the
        scan (``ranges`` [m] of robot-frame beams ``local_directions``): one compiled call
        where numba is installed, the same command as the two in numpy."""
        kernel = _kernel()
        if kernel is None:
            free = free_distance_ahead(ranges, local_directions, max_range, robot_radius,
                                       margin, "numpy")
            return self.command(desired, heading, speed, turn_rate, free)
        fx, fy = float(desired[0]), float(desired[1])
        p = self.params
        v, w = kernel.drive_ahead(fx, fy, math.hypot(fx, fy), float(heading), float(speed),
                                  float(turn_rate), ranges, local_directions, float(max_range),
                                  float(robot_radius), float(margin),
                                  _limits_array(self.limits), self.dt, p.heading_gain,
                                  p.behind, p.min_force)
        return DriveCommand(float(v), float(w))

    def guarded_command_ahead(self, desired: np.ndarray, heading: float, speed: float,
                              turn_rate: float, ranges: np.ndarray,
                              local_directions: np.ndarray, max_range: float,
                              robot_radius: float, margin: float, position: np.ndarray,
                              points: np.ndarray, may_move: np.ndarray,
                              remembered: np.ndarray | None, known: np.ndarray,
                              world_size: np.ndarray, guard_margin: float,
                              obstacle_speed: float) -> DriveCommand:
        """:meth:`command_ahead` through :func:`guard_scan` (the scan's hit ``points``, those
        that ``may_move``, the ``remembered`` and ``known`` circles, the walls; ``ranges``
        are also the guard's, at the episode's ``max_range``): one compiled call where numba
        is installed, the same command as the two in numpy."""
        kernel = _kernel()
        if kernel is None:
            drive = self.command_ahead(desired, heading, speed, turn_rate, ranges,
                                       local_directions, max_range, robot_radius, margin)
            return guard_scan(position, heading, drive, speed, turn_rate, points, ranges,
                              max_range, may_move, remembered, known, world_size,
                              robot_radius, self.limits, self.dt, guard_margin,
                              obstacle_speed)
        fx, fy = float(desired[0]), float(desired[1])
        p = self.params
        v, w = kernel.drive_guarded(
            fx, fy, math.hypot(fx, fy), float(heading), float(speed), float(turn_rate), ranges,
            local_directions, float(max_range), float(robot_radius), float(margin),
            _limits_array(self.limits), self.dt, p.heading_gain, p.behind, p.min_force,
            float(position[0]), float(position[1]), points, may_move,
            _EMPTY_POINTS if remembered is None else remembered, known,
            float(world_size[0]), float(world_size[1]), float(guard_margin),
            float(obstacle_speed), 0.05)
        return DriveCommand(float(v), float(w))


def stopping_speed(distance: float, linear_accel: float, dt: float) -> float:
    """The largest forward speed [m/s] that, held for one control step and then braked at
    ``linear_accel``, stops within ``distance`` [m]: the root of ``v dt + v^2 / (2 a) =
    distance`` (0 for no room)."""
    if distance <= 0.0:
        return 0.0
    reaction = linear_accel * dt
    return -reaction + math.sqrt(reaction * reaction + 2.0 * linear_accel * distance)


def free_distance_ahead(ranges: np.ndarray, local_directions: np.ndarray, max_range: float,
                        robot_radius: float, margin: float, backend: str = "auto") -> float:
    """How far [m] the robot can drive straight ahead before its disk, grown by ``margin``,
    touches a lidar return: the nearest return in the corridor ``|y| < radius + margin`` ahead
    (robot frame), less the disk's depth there; ``inf`` when the corridor is clear.

    :param ranges: (n,) [m], ``max_range`` where a beam has no return.
    :param local_directions: (n, 2) the beams' robot-frame unit vectors (beam 0 ahead).
    :param backend: :data:`GUARD_BACKENDS` (the same number from each).
    """
    if backend != "numpy":
        kernel = _kernel() if backend == "auto" else _kernel_for(backend)
        if kernel is not None:  # the same number in one compiled loop
            return float(kernel.free_distance(ranges, local_directions, float(max_range),
                                              float(robot_radius), float(margin)))
    hit = ranges < max_range * (1.0 - 1e-6)
    if not hit.any():
        return math.inf
    ahead = ranges[hit] * local_directions[hit, 0]
    lateral = ranges[hit] * local_directions[hit, 1]
    reach = robot_radius + margin
    inside = (ahead > 0.0) & (np.abs(lateral) < reach)
    if not inside.any():
        return math.inf
    depth = np.sqrt(reach * reach - lateral[inside] ** 2)
    return max(0.0, float(np.min(ahead[inside] - depth)))


# -- 2. regulated pure pursuit ------------------------------------------------------------------
@dataclass(frozen=True)
class PursuitParams:
    """Parameters of :class:`RegulatedPurePursuit` (Macenski et al. 2023's terms).

    :param lookahead_time: ``L = v t_L`` [s] (adaptive lookahead).
    :param min_lookahead: L_min [m].
    :param max_lookahead: L_max [m].
    :param rotate_threshold: a lookahead point farther off the heading than this [rad] is
        turned to in place.
    :param regulated_radius: r_min [m]: tighter turns are driven at ``v_max r / r_min``.
    :param proximity_distance: d_prox [m]: within it of an obstacle the speed scales by
        ``d / d_prox``.
    :param min_speed: the regulated speed's floor [m/s] (the heuristics never stop the robot).
    :param approach_distance: within this path length of the goal the speed falls linearly
        [m]...
    :param min_approach_speed: ...down to this [m/s].
    """

    lookahead_time: float = 1.0  # [s]
    min_lookahead: float = 0.3  # [m]
    max_lookahead: float = 0.9  # [m]
    rotate_threshold: float = 0.785  # [rad]: 45 degrees, Nav2's default
    regulated_radius: float = 0.9  # [m]: Nav2's default
    proximity_distance: float = 0.5  # [m]
    min_speed: float = 0.2  # [m/s]
    approach_distance: float = 0.6  # [m]
    min_approach_speed: float = 0.05  # [m/s]

    def __post_init__(self) -> None:
        for item in fields(self):
            _positive(item.name, getattr(self, item.name))
        if self.min_lookahead > self.max_lookahead:
            raise ValueError(f"min_lookahead: expected at most max_lookahead "
                             f"({self.max_lookahead}), got {self.min_lookahead}")


class RegulatedPurePursuit:
    """Path tracker for the diff-drive robot (module docstring, item 2).

    :param limits: the robot's limits.
    :param dt: control step [s].
    :param params: the tracker's parameters.
    """

    def __init__(self, limits: DriveLimits, dt: float, params: PursuitParams | None = None
                 ) -> None:
        self.limits = limits
        self.dt = _positive("dt", dt)
        self.params = params or PursuitParams()
        self.lookahead_point: np.ndarray | None = None
        self.curvature = 0.0

    def stop(self, speed: float, turn_rate: float) -> DriveCommand:
        """Brake toward standing still within the window."""
        v_low, v_high, w_low, w_high = velocity_window(speed, turn_rate, self.limits, self.dt)
        return DriveCommand(_clip(0.0, v_low, v_high), _clip(0.0, w_low, w_high))

    def command(self, follower: PathFollower, position: np.ndarray, heading: float,
                speed: float, turn_rate: float, clearance: float = math.inf) -> DriveCommand:
        """``(v, w)`` that follows ``follower``'s path from the pose.

        :param position: robot centre [m].
        :param heading: [rad].
        :param speed: applied forward speed [m/s].
        :param turn_rate: applied turn rate [rad/s].
        :param clearance: the robot's surface to the nearest obstacle it knows of [m].
        """
        limits, p, dt = self.limits, self.params, self.dt
        v_low, v_high, w_low, w_high = velocity_window(speed, turn_rate, limits, dt)
        progress = follower.project(position)
        lookahead = _clip(abs(speed) * p.lookahead_time, p.min_lookahead, p.max_lookahead)
        target = follower.point_at(progress + lookahead)
        self.lookahead_point = target
        end = follower.points[-1]
        to_goal = math.hypot(float(end[0]) - float(position[0]),
                             float(end[1]) - float(position[1]))
        remaining = max(follower.total - progress, to_goal if to_goal < lookahead else 0.0)
        dx, dy = float(target[0]) - float(position[0]), float(target[1]) - float(position[1])
        cos_h, sin_h = math.cos(heading), math.sin(heading)
        ahead, lateral = cos_h * dx + sin_h * dy, -sin_h * dx + cos_h * dy
        distance2 = ahead * ahead + lateral * lateral
        if distance2 < 1e-12:  # at the path's end
            return DriveCommand(_clip(0.0, v_low, v_high), _clip(0.0, w_low, w_high))
        bearing = math.atan2(lateral, ahead)
        if abs(bearing) > p.rotate_threshold:
            # the path is behind or to the side: brake and turn toward it in place
            bound = min(limits.max_turn_rate,
                        stopping_turn_rate(bearing, limits.max_angular_accel, dt))
            self.curvature = math.inf
            return DriveCommand(_clip(0.0, v_low, v_high),
                                _clip(math.copysign(bound, bearing), w_low, w_high))
        curvature = 2.0 * lateral / distance2
        self.curvature = curvature
        desired = limits.max_forward_speed
        radius = 1.0 / abs(curvature) if curvature != 0.0 else math.inf
        if radius < p.regulated_radius:
            desired *= radius / p.regulated_radius
        if clearance < p.proximity_distance:
            desired *= max(clearance, 0.0) / p.proximity_distance
        desired = max(desired, min(p.min_speed, limits.max_forward_speed))
        approach = max(p.min_approach_speed,
                       limits.max_forward_speed * remaining / p.approach_distance)
        desired = min(desired, approach, math.sqrt(2.0 * limits.max_linear_accel * remaining))
        if abs(curvature) * desired > limits.max_turn_rate:
            desired = limits.max_turn_rate / abs(curvature)
        forward = _clip(desired, v_low, v_high)
        return DriveCommand(forward, _clip(curvature * forward, w_low, w_high))


# -- rollouts ------------------------------------------------------------------------------------
def arc_rollout(x: float, y: float, heading: float, candidates: np.ndarray, times: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Each ``(v, w)`` candidate (C, 2) held over the sample times (H,) [s]: positions
    (C, H, 2) [m] on its circular arc (a straight line for ``w = 0``) and headings (C, H)."""
    speed = candidates[:, 0:1]
    turn = candidates[:, 1:2]
    angle = turn * times[None, :]
    theta = heading + angle
    straight = np.abs(turn) < 1e-9
    safe_turn = np.where(straight, 1.0, turn)
    # x = x0 + v/w (sin(theta) - sin(theta0)), y = y0 - v/w (cos(theta) - cos(theta0))
    arc_x = np.where(straight, speed * times[None, :] * math.cos(heading),
                     speed / safe_turn * (np.sin(theta) - math.sin(heading)))
    arc_y = np.where(straight, speed * times[None, :] * math.sin(heading),
                     -speed / safe_turn * (np.cos(theta) - math.cos(heading)))
    return np.stack((x + arc_x, y + arc_y), axis=-1), theta


def braking_rollout(x: float, y: float, heading: float, candidates: np.ndarray,
                    limits: DriveLimits, dt: float, step: float = 0.05) -> np.ndarray:
    """Each ``(v, w)`` candidate (C, 2) held for one control step ``dt``, then braked at both
    acceleration limits to a stop: positions (C, H, 2) [m] every ``step`` [s] (midpoint
    integration), the start excluded."""
    speed0 = candidates[:, 0:1]
    turn0 = candidates[:, 1:2]
    longest = dt + max(float(np.max(np.abs(speed0))) / limits.max_linear_accel,
                       float(np.max(np.abs(turn0))) / limits.max_angular_accel, 0.0)
    count = max(1, math.ceil(longest / step - 1e-9))
    mid = (np.arange(count) + 0.5) * step  # midpoints of the sub-steps
    after = np.maximum(mid - dt, 0.0)[None, :]
    speed = np.sign(speed0) * np.maximum(np.abs(speed0) - limits.max_linear_accel * after, 0.0)
    turn = np.sign(turn0) * np.maximum(np.abs(turn0) - limits.max_angular_accel * after, 0.0)
    theta_end = heading + np.cumsum(turn * step, axis=1)
    theta_mid = theta_end - 0.5 * turn * step
    px = x + np.cumsum(speed * np.cos(theta_mid) * step, axis=1)
    py = y + np.cumsum(speed * np.sin(theta_mid) * step, axis=1)
    return np.stack((px, py), axis=-1)


def _gaps(paths: np.ndarray, circles: np.ndarray, world_size: np.ndarray | None,
          robot_radius: float, growth: np.ndarray | None = None,
          times: np.ndarray | None = None) -> np.ndarray:
    """Gap [m] between the robot's surface and the nearest circle (K, 3) or wall at every
    rollout position (C, H, 2): (C, H); ``inf`` with nothing. A circle with a ``growth``
    (K,) [m/s] is grown by ``growth * t`` at the samples' ``times`` (H,) [s]."""
    gaps = np.full(paths.shape[:2], math.inf)
    if len(circles):
        dx = paths[..., 0, None] - circles[:, 0]
        dy = paths[..., 1, None] - circles[:, 1]
        radii = circles[:, 2]
        if growth is not None and times is not None and np.any(growth > 0.0):
            radii = radii[None, None, :] + times[None, :, None] * growth[None, None, :]
        gaps = (np.sqrt(dx * dx + dy * dy) - radii).min(axis=-1) - robot_radius
    if world_size is not None:
        width, height = float(world_size[0]), float(world_size[1])
        px, py = paths[..., 0], paths[..., 1]
        walls = np.minimum(np.minimum(px, width - px), np.minimum(py, height - py))
        gaps = np.minimum(gaps, walls - robot_radius)
    return gaps


# -- the safety filter in (v, w) ----------------------------------------------------------------
def arc_guard(position: np.ndarray, heading: float, command: DriveCommand, speed: float,
              turn_rate: float, circles: np.ndarray, world_size: np.ndarray | None,
              robot_radius: float, limits: DriveLimits, dt: float, margin: float = 0.03,
              growth: np.ndarray | None = None, step: float = 0.05) -> DriveCommand:
    """The command (clipped to the window) if its stopping path (one step, then braking:
    :func:`braking_rollout`) keeps ``margin`` [m] from every circle (K, 3) (lidar returns as
    radius 0, known obstacles)
    and wall, or, inside the margin already, gets no closer than the robot is; else the
    nearest such command among slower ones and turns to the window's edges (module docstring);
    else the one whose stopping path stays farthest from everything. Where a circle grows, that
    last choice is made among the commands that keep the margin from the circles that do not
    grow and the walls (a worst-case mover must not push the robot into what is certainly
    there), else it is the one farthest from those.

    :param speed: applied forward speed [m/s]; ``turn_rate``: applied turn rate [rad/s].
    :param growth: (K,) how fast each circle may come toward the robot [m/s] (what the known
        map does not explain may move): it is grown by ``growth * t`` along the rollout.
    :param step: the rollout's sample spacing [s].
    """
    x, y = float(position[0]), float(position[1])
    v_low, v_high, w_low, w_high = velocity_window(speed, turn_rate, limits, dt)
    command = DriveCommand(_clip(command.speed, v_low, v_high),
                           _clip(command.turn_rate, w_low, w_high))
    fastest = max(abs(command.speed), abs(speed)) + limits.max_linear_accel * dt
    duration = dt + max(fastest / limits.max_linear_accel,
                        (abs(turn_rate) + limits.max_angular_accel * dt)
                        / limits.max_angular_accel)
    reach = fastest * dt + fastest * fastest / (2.0 * limits.max_linear_accel)
    reach += robot_radius + margin + 0.05
    if len(circles):
        dx = circles[:, 0] - x
        dy = circles[:, 1] - y
        extra = 0.0 if growth is None else growth * duration
        near = np.sqrt(dx * dx + dy * dy) - circles[:, 2] <= reach + extra
        circles = circles[near]
        if growth is not None:
            growth = growth[near]
    walls = None
    if world_size is not None:
        width, height = float(world_size[0]), float(world_size[1])
        if min(x, width - x, y, height - y) <= reach:
            walls = world_size
    if len(circles) == 0 and walls is None:
        return command
    now = float(_gaps(np.array([[[x, y]]]), circles, walls, robot_radius)[0, 0])
    needed = min(margin, now) - 1e-9
    asked = np.array([[command.speed, command.turn_rate]])
    paths = braking_rollout(x, y, heading, asked, limits, dt, step)
    times = step * np.arange(1, paths.shape[1] + 1)
    if float(_gaps(paths, circles, walls, robot_radius, growth, times).min()) >= needed:
        return command
    # slower, down to the window's floor: backing off (slowly: the reverse limit) is how a
    # robot that cannot turn on the spot out of an approaching obstacle's way gives room
    speeds = np.linspace(command.speed, min(v_low, command.speed), 4)
    turns = np.array((command.turn_rate, w_low, w_high, _clip(0.0, w_low, w_high)))
    grid = np.column_stack((np.repeat(speeds, len(turns)), np.tile(turns, len(speeds))))
    paths = braking_rollout(x, y, heading, grid, limits, dt, step)
    times = step * np.arange(1, paths.shape[1] + 1)
    worst = _gaps(paths, circles, walls, robot_radius, growth, times).min(axis=1)
    admissible = worst >= needed
    if admissible.any():
        cost = (np.abs(grid[:, 0] - command.speed) / limits.max_forward_speed
                + 2.0 * np.abs(grid[:, 1] - command.turn_rate) / limits.max_turn_rate)
        index = int(np.argmin(np.where(admissible, cost, math.inf)))
    elif growth is not None and np.any(growth > 0.0):
        # what may move, grown at its worst case, leaves no command room: the static world is
        # certain, so a command that keeps the margin from it comes first (the farthest from
        # the grown circles among those), else the one farthest from the static world
        static = _gaps(paths, circles, walls, robot_radius).min(axis=1)
        safe = static >= needed
        index = int(np.argmax(np.where(safe, worst, -math.inf)) if safe.any()
                    else np.argmax(static))
    else:
        index = int(np.argmax(worst))
    return DriveCommand(float(grid[index, 0]), float(grid[index, 1]))


def guard_scan(position: np.ndarray, heading: float, command: DriveCommand, speed: float,
               turn_rate: float, points: np.ndarray, ranges: np.ndarray, max_range: float,
               may_move: np.ndarray, remembered: np.ndarray | None, known: np.ndarray,
               world_size: np.ndarray, robot_radius: float, limits: DriveLimits, dt: float,
               margin: float, obstacle_speed: float, step: float = 0.05,
               backend: str = "auto") -> DriveCommand:
    """:func:`arc_guard` on one scan, as IAPF's (v, w) filter runs it: the circles are the
    scan's returns (``points`` of the beams whose ``ranges`` are under ``max_range``; those
    that ``may_move`` grown by ``obstacle_speed`` [m/s] along the rollout), the
    ``remembered`` (M, 2) points of the sensed map within 1 m of the robot and the ``known``
    (K, 3) circles, with the walls of ``world_size``.

    When nothing (no return, no remembered point within 1 m, no wall) lies within the braking
    path's reach, growth and margin included, the command passes as it is, without a rollout.
    ``backend`` (:data:`GUARD_BACKENDS`): the numba kernel runs the whole of it in one compiled
    call (:func:`agents.planners.unicycle_kernel.guard_scan`), the numpy path below gives the
    same command.
    """
    kernel = _kernel() if backend == "auto" else _kernel_for(backend)
    x, y = float(position[0]), float(position[1])
    if kernel is not None:
        empty = _EMPTY_POINTS if remembered is None else remembered
        v, w = kernel.guard_scan(
            x, y, float(heading), float(command.speed), float(command.turn_rate),
            float(speed), float(turn_rate), points, ranges, max_range * (1.0 - 1e-6),
            may_move, empty, known, float(world_size[0]), float(world_size[1]),
            float(robot_radius), _limits_array(limits), float(dt), float(margin),
            float(obstacle_speed), float(step))
        return DriveCommand(float(v), float(w))
    nearest = float(ranges.min()) - robot_radius
    near = None
    if remembered is not None and len(remembered):
        offsets = remembered - position[None, :]
        near = np.einsum("ij,ij->i", offsets, offsets) <= 1.0  # within 1 m: braking reach
        if near.any():
            nearest = 0.0
    width, height = float(world_size[0]), float(world_size[1])
    nearest = min(nearest, min(x, width - x, y, height - y) - robot_radius)
    fastest = max(abs(command.speed), abs(speed)) + limits.max_linear_accel * dt
    duration = dt + max(fastest / limits.max_linear_accel,
                        abs(turn_rate) / limits.max_angular_accel + dt)
    reach = (fastest * dt + fastest * fastest / (2.0 * limits.max_linear_accel) + margin
             + obstacle_speed * duration + 0.05)
    if nearest > reach:
        return command
    hit = ranges < max_range * (1.0 - 1e-6)
    returns = points[hit]
    moving = may_move[hit]
    if remembered is not None and near is not None and near.any():
        returns = np.vstack((returns, remembered[near]))
        moving = np.concatenate((moving, np.zeros(int(near.sum()), bool)))
    circles = np.vstack((np.column_stack((returns, np.zeros(len(returns)))), known))
    growth = np.concatenate((np.where(moving, obstacle_speed, 0.0), np.zeros(len(known))))
    return arc_guard(position, heading, command, speed, turn_rate, circles, world_size,
                     robot_radius, limits, dt, margin, growth, step)


_EMPTY_POINTS = np.empty((0, 2))


@functools.lru_cache(maxsize=16)
def _limits_array(limits: DriveLimits) -> np.ndarray:
    """The five limits as the kernel takes them (one array: fewer arguments to dispatch)."""
    return np.array((limits.max_forward_speed, limits.max_reverse_speed, limits.max_turn_rate,
                     limits.max_linear_accel, limits.max_angular_accel))


# -- 3. the Dynamic Window Approach in (v, w) ----------------------------------------------------
@dataclass(frozen=True)
class DWAUnicycleParams:
    """Parameters of :func:`dwa_unicycle_choose` (module docstring, item 3).

    :param horizon: arc rollout horizon [s].
    :param speed_samples: samples of ``v`` across the window.
    :param turn_samples: samples of ``w`` across the window.
    :param heading_weight: alpha.
    :param clearance_weight: beta.
    :param speed_weight: gamma.
    :param clearance_cap: arc length beyond which clearance counts no more [m].
    :param hit_margin: added to the robot radius when testing for a hit [m].
    :param obstacle_speed: returns the known map does not explain may move at up to this
        [m/s] (:mod:`agents.planners.dwa`'s extension; 0 is the paper's static world).
    """

    horizon: float = 2.0  # [s]
    speed_samples: int = 7
    turn_samples: int = 15
    heading_weight: float = 1.0
    clearance_weight: float = 0.3
    speed_weight: float = 0.3
    clearance_cap: float = 1.0  # [m]
    hit_margin: float = 0.02  # [m]
    obstacle_speed: float = 0.5  # [m/s]

    def __post_init__(self) -> None:
        for name in ("horizon", "clearance_cap"):
            _positive(name, getattr(self, name))
        for name in ("heading_weight", "clearance_weight", "speed_weight", "hit_margin",
                     "obstacle_speed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
        for name in ("speed_samples", "turn_samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 2:
                raise ValueError(f"{name}: expected an integer >= 2, got {value!r}")


def unicycle_window(speed: float, turn_rate: float, limits: DriveLimits, dt: float,
                    speed_samples: int, turn_samples: int) -> np.ndarray:
    """``V_s ∩ V_d`` sampled: ``speed_samples x turn_samples`` ``(v, w)`` over the window with
    ``v >= 0`` (forward only), then the braking command (last row): (C, 2)."""
    v_low, v_high, w_low, w_high = velocity_window(speed, turn_rate, limits, dt)
    v_low = max(v_low, min(0.0, v_high))
    v_high = max(v_high, v_low)
    speeds = np.linspace(v_low, v_high, speed_samples)
    turns = np.linspace(w_low, w_high, turn_samples)
    grid = np.column_stack((np.repeat(speeds, turn_samples), np.tile(turns, speed_samples)))
    brake = np.array([[v_low, _clip(0.0, w_low, w_high)]])
    return np.concatenate((grid, brake))


@dataclass(frozen=True)
class DWAUnicycleChoice:
    """One step of the diff-drive DWA, for tests and plots.

    :param candidates: (C, 2) ``(v, w)``, braking command last.
    :param distance: (C,) ``dist(v, w)``, arc length before the first hit [m] (``inf``: none).
    :param admissible: (C,) in ``V_a``.
    :param heading: (C,) heading term.
    :param score: (C,) ``G``, ``-inf`` for the inadmissible.
    :param index: the chosen candidate.
    """

    candidates: np.ndarray
    distance: np.ndarray
    admissible: np.ndarray
    heading: np.ndarray
    score: np.ndarray
    index: int

    @property
    def command(self) -> DriveCommand:
        """The chosen ``(v, w)``."""
        return DriveCommand(float(self.candidates[self.index, 0]),
                            float(self.candidates[self.index, 1]))


def dwa_unicycle_choose(position: np.ndarray, heading: float, speed: float, turn_rate: float,
                        target: np.ndarray, static_points: np.ndarray,
                        moving_points: np.ndarray, robot_radius: float, limits: DriveLimits,
                        dt: float, params: DWAUnicycleParams) -> DWAUnicycleChoice:
    """Fox et al.'s step (module docstring, item 3): sample the window, roll out arcs, keep
    ``V_a``, maximise ``G``.

    :param static_points: (P, 2) returns the known map explains [m].
    :param moving_points: (Q, 2) the other returns, grown by ``obstacle_speed * t`` [m].
    """
    candidates = unicycle_window(speed, turn_rate, limits, dt, params.speed_samples,
                                 params.turn_samples)
    x, y = float(position[0]), float(position[1])
    times = dt * np.arange(1, max(1, round(params.horizon / dt)) + 1)
    paths, _ = arc_rollout(x, y, heading, candidates, times)
    speeds = candidates[:, 0]
    reach = (float(speeds.max()) * params.horizon + robot_radius + params.hit_margin
             + params.clearance_cap)
    grown = params.obstacle_speed * times

    def within(points: np.ndarray, extra: float) -> np.ndarray:
        offsets = points - position[None, :]
        limit = reach + extra
        return points[np.einsum("ij,ij->i", offsets, offsets) <= limit * limit]

    static = within(static_points, 0.0)
    moving = within(moving_points, float(grown[-1]))
    gaps = np.full(paths.shape[:2], math.inf)
    now = math.inf
    for points, growth in ((static, None), (moving, grown)):
        if len(points) == 0:
            continue
        dx = paths[..., 0, None] - points[:, 0]
        dy = paths[..., 1, None] - points[:, 1]
        gap = np.sqrt(dx * dx + dy * dy).min(axis=-1) - robot_radius
        if growth is not None:
            gap = gap - growth[None, :]
        gaps = np.minimum(gaps, gap)
        offsets = points - position[None, :]
        now = min(now, math.sqrt(float(np.min(np.einsum("ij,ij->i", offsets, offsets))))
                  - robot_radius)
    # inside the margin already, a sample hits when it comes closer than half the gap left
    # (or a centimetre closer, if less): exactly "no closer than now" would forbid the small
    # approach of driving past the obstacle along its surface, and a diff robot cannot sidestep
    threshold = min(params.hit_margin, max(now - 0.01, 0.5 * now))
    hits = gaps < threshold
    hit_any = hits.any(axis=1)
    # the hit time interpolated between the last free sample and the first hit (the gap at
    # t = 0 is the robot's now), so dist(v, w) is not short by up to a sample's travel
    free = np.full(len(candidates), math.inf)
    if hit_any.any():  # (gaps are finite wherever there are points)
        first = np.argmax(hits, axis=1)
        rows = np.arange(len(candidates))
        padded_times = np.concatenate(([0.0], times))
        gap_before = np.where(first > 0, gaps[rows, first - 1], now)
        gap_hit = gaps[rows, first]
        share = np.clip((gap_before - threshold) / np.maximum(gap_before - gap_hit, 1e-12),
                        0.0, 1.0)
        hit_time = padded_times[first] + share * (padded_times[first + 1] - padded_times[first])
        free = np.where(hit_any, hit_time, math.inf)
    distance = np.where(hit_any, speeds * np.where(hit_any, free, 0.0), math.inf)
    stopping = speeds * dt + speeds * speeds / (2.0 * limits.max_linear_accel)
    admissible = distance >= stopping
    # the bearing of the target from the pose after one step and then braking (Fox et al.)
    turns = candidates[:, 1]
    brake_time = np.maximum(speeds / limits.max_linear_accel,
                            np.abs(turns) / limits.max_angular_accel)
    end_heading = heading + turns * dt + turns * np.abs(turns) / (
        2.0 * limits.max_angular_accel)
    travel = speeds * dt + speeds * speeds / (2.0 * limits.max_linear_accel)
    mid_heading = heading + turns * (dt + 0.5 * brake_time)
    end_x = x + travel * np.cos(mid_heading)
    end_y = y + travel * np.sin(mid_heading)
    bearing = np.arctan2(float(target[1]) - end_y, float(target[0]) - end_x) - end_heading
    bearing = np.abs((bearing + math.pi) % (2.0 * math.pi) - math.pi)
    heading_term = 1.0 - bearing / math.pi
    cap = params.clearance_cap
    value = (params.heading_weight * heading_term
             + params.clearance_weight * np.minimum(distance, cap) / cap
             + params.speed_weight * speeds / limits.max_forward_speed)
    score = np.where(admissible, value, -math.inf)
    still = (np.abs(speeds) < 1e-6) & (np.abs(turns) < 1e-6)
    if abs(speed) < 1e-3 and abs(turn_rate) < 1e-3 and (admissible & ~still).any():
        # standing still wins only when nothing else is admissible: a robot stopped facing
        # its target past an obstacle's surface would otherwise wait there for good (the
        # heading term is at its best), where a turn on the spot opens a way forward
        score = np.where(still, -math.inf, score)
    if admissible.any():
        index = int(np.argmax(score))
    else:  # nothing can stop in time: brake hardest, turned the way that stays free longest
        slowest = speeds <= speeds.min() + 1e-9
        index = int(np.argmax(np.where(slowest, free, -math.inf)))
    return DWAUnicycleChoice(candidates, distance, admissible, heading_term, score, index)
