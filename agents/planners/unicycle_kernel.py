"""The numba backend of the diff robot's per-step checks (:mod:`agents.planners.unicycle`):
the (v, w) safety filter on a scan (:func:`guard_scan`) and the free distance straight ahead
(:func:`free_distance`), each one compiled call.

Imported only when numba is installed (the optional ``fast`` extra); the pure path is the numpy
code of :func:`agents.planners.unicycle.arc_guard` and
:func:`agents.planners.unicycle.free_distance_ahead`, which these loops follow operation for
operation (the same sums in the same order, ``sqrt``, ``cos`` and ``sin`` of libm), so both
give the same commands (tested). What the loops save is numpy's per-call cost: the filter sees
a few dozen returns and a rollout of about twenty samples, where each numpy call costs more
than the arithmetic, and the loops stop at the first sample that breaks the margin. Every
function compiles on its first call (``cache=True``: later processes load the machine code
from ``__pycache__``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from agents.planners.unicycle import stopping_turn_rate

_JIT = numba.njit(cache=True, nogil=True)
_INLINE = numba.njit(cache=True, nogil=True, inline="always")

#: the rollout's samples at most (a 1 m/s command brakes in 1.1 s: 22 at 0.05 s)
_MAX_SAMPLES = 4096


@_INLINE
def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


@_INLINE
def _sign(value: float) -> float:
    return 1.0 if value > 0.0 else -1.0 if value < 0.0 else 0.0


@_INLINE
def _window(speed: float, turn_rate: float, max_forward: float, max_reverse: float,
            max_turn: float, accel: float, alpha: float, dt: float
            ) -> tuple[float, float, float, float]:
    """:func:`agents.planners.unicycle.velocity_window` on the five limits, the same steps."""
    reach_v = accel * dt
    reach_w = alpha * dt
    v_low = max(-max_reverse, speed - reach_v)
    v_high = min(max_forward, speed + reach_v)
    if v_low > v_high:
        v_low = v_high = min(max(speed, -max_reverse), max_forward)
    w_low = max(-max_turn, turn_rate - reach_w)
    w_high = min(max_turn, turn_rate + reach_w)
    if w_low > w_high:
        w_low = w_high = min(max(turn_rate, -max_turn), max_turn)
    return v_low, v_high, w_low, w_high


@_INLINE
def _samples(longest: float, step: float) -> int:
    return max(1, math.ceil(longest / step - 1e-9))


@_INLINE
def _worst_gap(x: float, y: float, heading: float, speed0: float, turn0: float,
               count: int, circles: np.ndarray, growth: np.ndarray, near: int,
               width: float, height: float, walls: bool, radius: float, accel: float,
               alpha: float, dt: float, step: float, needed: float, stop_early: bool
               ) -> float:
    """The smallest gap along the braking rollout of ``(speed0, turn0)`` (one step held, then
    braked at both limits, ``count`` samples: :func:`agents.planners.unicycle.braking_rollout`
    and ``_gaps``) to the first ``near`` circles and the walls; with ``stop_early`` the first
    gap below ``needed`` is returned as soon as it is found."""
    sign_v = _sign(speed0)
    sign_w = _sign(turn0)
    abs_v = abs(speed0)
    abs_w = abs(turn0)
    turned = 0.0
    moved_x = 0.0
    moved_y = 0.0
    worst = math.inf
    for index in range(count):
        mid = (index + 0.5) * step
        after = max(mid - dt, 0.0)
        speed = sign_v * max(abs_v - accel * after, 0.0)
        turn = sign_w * max(abs_w - alpha * after, 0.0)
        turned += turn * step
        theta_end = heading + turned
        theta_mid = theta_end - 0.5 * turn * step
        moved_x += speed * math.cos(theta_mid) * step
        moved_y += speed * math.sin(theta_mid) * step
        px = x + moved_x
        py = y + moved_y
        time = step * (index + 1)
        gap = math.inf
        for k in range(near):
            dx = px - circles[k, 0]
            dy = py - circles[k, 1]
            value = math.sqrt(dx * dx + dy * dy) - (circles[k, 2] + time * growth[k])
            if value < gap:
                gap = value
        gap -= radius
        if walls:
            wall = min(min(px, width - px), min(py, height - py)) - radius
            if wall < gap:
                gap = wall
        if gap < worst:
            worst = gap
            if stop_early and worst < needed:
                return worst
    return worst


@_JIT
def guard_scan(x: float, y: float, heading: float, command_speed: float,
               command_turn: float, speed: float, turn_rate: float, points: np.ndarray,
               ranges: np.ndarray, hit_limit: float, may_move: np.ndarray,
               remembered: np.ndarray, known: np.ndarray, width: float, height: float,
               radius: float, limits: np.ndarray, dt: float, margin: float,
               obstacle_speed: float, step: float) -> tuple[float, float]:
    """:func:`agents.planners.unicycle.guard_scan`'s numpy path in loops: ``limits`` is
    ``(max_forward, max_reverse, max_turn, linear accel, angular accel)``; returns ``(v, w)``.
    """
    max_forward, max_reverse, max_turn = limits[0], limits[1], limits[2]
    accel, alpha = limits[3], limits[4]
    # nothing within the braking path's reach: the command passes as it is
    nearest = math.inf
    for i in range(ranges.shape[0]):
        if ranges[i] < nearest:
            nearest = ranges[i]
    nearest -= radius
    remembered_near = 0
    for i in range(remembered.shape[0]):
        dx = remembered[i, 0] - x
        dy = remembered[i, 1] - y
        if dx * dx + dy * dy <= 1.0:
            remembered_near += 1
    if remembered_near:
        nearest = 0.0
    nearest = min(nearest, min(min(x, width - x), min(y, height - y)) - radius)
    fastest = max(abs(command_speed), abs(speed)) + accel * dt
    duration = dt + max(fastest / accel, abs(turn_rate) / alpha + dt)
    guard_reach = (fastest * dt + fastest * fastest / (2.0 * accel) + margin
                   + obstacle_speed * duration + 0.05)
    if nearest > guard_reach:
        return command_speed, command_turn
    # the window, and the command clipped to it
    v_low, v_high, w_low, w_high = _window(speed, turn_rate, max_forward, max_reverse,
                                           max_turn, accel, alpha, dt)
    asked_v = _clip(command_speed, v_low, v_high)
    asked_w = _clip(command_turn, w_low, w_high)
    fastest = max(abs(asked_v), abs(speed)) + accel * dt
    duration = dt + max(fastest / accel, (abs(turn_rate) + alpha * dt) / alpha)
    reach = fastest * dt + fastest * fastest / (2.0 * accel)
    reach += radius + margin + 0.05
    # the circles within reach: the scan's returns (those that may move grown), the sensed
    # map's points within 1 m, the known circles, in that order
    total = ranges.shape[0] + remembered_near + known.shape[0]
    circles = np.empty((total, 3))
    growth = np.empty(total)
    near = 0
    for i in range(ranges.shape[0]):
        if ranges[i] < hit_limit:
            grow = obstacle_speed if may_move[i] else 0.0
            dx = points[i, 0] - x
            dy = points[i, 1] - y
            if math.sqrt(dx * dx + dy * dy) - 0.0 <= reach + grow * duration:
                circles[near, 0] = points[i, 0]
                circles[near, 1] = points[i, 1]
                circles[near, 2] = 0.0
                growth[near] = grow
                near += 1
    if remembered_near:
        for i in range(remembered.shape[0]):
            dx = remembered[i, 0] - x
            dy = remembered[i, 1] - y
            if dx * dx + dy * dy <= 1.0 and math.sqrt(dx * dx + dy * dy) - 0.0 <= reach:
                circles[near, 0] = remembered[i, 0]
                circles[near, 1] = remembered[i, 1]
                circles[near, 2] = 0.0
                growth[near] = 0.0
                near += 1
    for i in range(known.shape[0]):
        dx = known[i, 0] - x
        dy = known[i, 1] - y
        if math.sqrt(dx * dx + dy * dy) - known[i, 2] <= reach:
            circles[near, 0] = known[i, 0]
            circles[near, 1] = known[i, 1]
            circles[near, 2] = known[i, 2]
            growth[near] = 0.0
            near += 1
    walls = min(min(x, width - x), min(y, height - y)) <= reach
    if near == 0 and not walls:
        return asked_v, asked_w
    now = math.inf
    for k in range(near):
        dx = x - circles[k, 0]
        dy = y - circles[k, 1]
        value = math.sqrt(dx * dx + dy * dy) - circles[k, 2]
        if value < now:
            now = value
    now -= radius
    if walls:
        now = min(now, min(min(x, width - x), min(y, height - y)) - radius)
    needed = min(margin, now) - 1e-9
    count = _samples(dt + max(max(abs(asked_v) / accel, abs(asked_w) / alpha), 0.0), step)
    count = min(count, _MAX_SAMPLES)
    if _worst_gap(x, y, heading, asked_v, asked_w, count, circles, growth, near, width,
                  height, walls, radius, accel, alpha, dt, step, needed, True) >= needed:
        return asked_v, asked_w
    # slower, down to the window's floor, and turns to the window's edges (4 x 4)
    floor = min(v_low, asked_v)
    share = (floor - asked_v) / 3.0
    speeds = np.empty(4)
    for i in range(3):
        speeds[i] = i * share + asked_v
    speeds[3] = floor
    turns = np.empty(4)
    turns[0] = asked_w
    turns[1] = w_low
    turns[2] = w_high
    turns[3] = _clip(0.0, w_low, w_high)
    fastest_v = 0.0
    fastest_w = 0.0
    for i in range(4):
        fastest_v = max(fastest_v, abs(speeds[i]))
        fastest_w = max(fastest_w, abs(turns[i]))
    count = min(_samples(dt + max(max(fastest_v / accel, fastest_w / alpha), 0.0), step),
                _MAX_SAMPLES)
    best_cost = math.inf
    best_index = -1
    farthest = -math.inf
    farthest_index = 0
    worsts = np.empty(16)
    for index in range(16):
        candidate_v = speeds[index // 4]
        candidate_w = turns[index % 4]
        worst = _worst_gap(x, y, heading, candidate_v, candidate_w, count, circles, growth,
                           near, width, height, walls, radius, accel, alpha, dt, step, needed,
                           False)
        worsts[index] = worst
        if worst > farthest:
            farthest = worst
            farthest_index = index
        if worst >= needed:
            cost = (abs(candidate_v - asked_v) / max_forward
                    + 2.0 * abs(candidate_w - asked_w) / max_turn)
            if cost < best_cost:
                best_cost = cost
                best_index = index
    chosen = best_index if best_index >= 0 else farthest_index
    if best_index < 0:
        grows = False
        for k in range(near):
            if growth[k] > 0.0:
                grows = True
        if grows:
            # the static world first (arc_guard): of the commands that keep the margin from
            # the circles that do not grow and the walls, the farthest from the grown ones;
            # else the farthest from the static world
            still = np.zeros(near)
            safe_best = -math.inf
            safe_index = -1
            static_best = -math.inf
            static_index = 0
            for index in range(16):
                candidate_v = speeds[index // 4]
                candidate_w = turns[index % 4]
                static = _worst_gap(x, y, heading, candidate_v, candidate_w, count, circles,
                                    still, near, width, height, walls, radius, accel, alpha,
                                    dt, step, needed, False)
                if static > static_best:
                    static_best = static
                    static_index = index
                if static >= needed and worsts[index] > safe_best:
                    safe_best = worsts[index]
                    safe_index = index
            chosen = safe_index if safe_index >= 0 else static_index
    return speeds[chosen // 4], turns[chosen % 4]


@_JIT
def free_distance(ranges: np.ndarray, local_directions: np.ndarray, max_range: float,
                  robot_radius: float, margin: float) -> float:
    """:func:`agents.planners.unicycle.free_distance_ahead` in one loop."""
    limit = max_range * (1.0 - 1e-6)
    reach = robot_radius + margin
    best = math.inf
    for i in range(ranges.shape[0]):
        if ranges[i] < limit:
            ahead = ranges[i] * local_directions[i, 0]
            lateral = ranges[i] * local_directions[i, 1]
            if ahead > 0.0 and abs(lateral) < reach:
                value = ahead - math.sqrt(reach * reach - lateral * lateral)
                if value < best:
                    best = value
    return best if best == math.inf else max(0.0, best)


@_JIT
def decode_diff(observation: np.ndarray, goal: np.ndarray, diagonal: float,
                max_forward: float, max_turn: float, max_range: float,
                local_directions: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float, float]:
    """:func:`agents.planners.policy.decode_observation`'s diff layout in one call: the world
    position and velocity, the ranges [m], this step's world-frame beams (the robot-frame ones
    turned by the heading), the heading, v and w; the same products in the same order."""
    heading = math.atan2(observation[5], observation[4])
    cos_h = math.cos(heading)
    sin_h = math.sin(heading)
    ahead = observation[0] * diagonal
    left = observation[1] * diagonal
    position = np.empty(2)
    position[0] = goal[0] - (cos_h * ahead - sin_h * left)
    position[1] = goal[1] - (sin_h * ahead + cos_h * left)
    speed = observation[2] * max_forward
    turn_rate = observation[3] * max_turn
    velocity = np.empty(2)
    velocity[0] = speed * cos_h
    velocity[1] = speed * sin_h
    count = local_directions.shape[0]
    ranges = np.empty(count)
    directions = np.empty((count, 2))
    for i in range(count):
        ranges[i] = observation[6 + i] * max_range
        directions[i, 0] = local_directions[i, 0] * cos_h - local_directions[i, 1] * sin_h
        directions[i, 1] = local_directions[i, 0] * sin_h + local_directions[i, 1] * cos_h
    return position, velocity, ranges, directions, heading, speed, turn_rate


#: :func:`agents.planners.unicycle.stopping_turn_rate` compiled as it is (plain math: one
#: source for both paths)
_stopping_turn_rate = _INLINE(stopping_turn_rate)


@_JIT
def drive_ahead(fx: float, fy: float, magnitude: float, heading: float, speed: float,
                turn_rate: float, ranges: np.ndarray, local_directions: np.ndarray,
                max_range: float, robot_radius: float, margin: float, limits: np.ndarray,
                dt: float, heading_gain: float, behind: float, min_force: float
                ) -> tuple[float, float]:
    """:meth:`agents.planners.unicycle.UnicycleController.command` for the desired velocity
    ``(fx, fy)`` (its ``magnitude`` from ``math.hypot``) with the free distance ahead of
    :func:`free_distance` in one call; returns ``(v, w)``."""
    max_forward, max_reverse, max_turn = limits[0], limits[1], limits[2]
    accel, alpha = limits[3], limits[4]
    v_low, v_high, w_low, w_high = _window(speed, turn_rate, max_forward, max_reverse,
                                           max_turn, accel, alpha, dt)
    if not math.isfinite(magnitude) or magnitude < min_force:
        return _clip(0.0, v_low, v_high), _clip(0.0, w_low, w_high)
    error = (math.atan2(fy, fx) - heading + math.pi) % (2.0 * math.pi) - math.pi
    if abs(error) > math.pi - behind and turn_rate * error < 0.0:
        error += math.copysign(2.0 * math.pi, turn_rate)
    bound = min(max_turn, _stopping_turn_rate(error, alpha, dt))
    turn = _clip(heading_gain * error, -bound, bound)
    forward = min(magnitude, max_forward) * max(0.0, math.cos(error))
    free = free_distance(ranges, local_directions, max_range, robot_radius, margin)
    if free < math.inf:
        stop = 0.0
        if free > 0.0:
            reaction = accel * dt  # unicycle.stopping_speed, the same steps
            stop = -reaction + math.sqrt(reaction * reaction + 2.0 * accel * free)
        forward = min(forward, stop)
    return _clip(forward, v_low, v_high), _clip(turn, w_low, w_high)


@_JIT
def drive_guarded(fx: float, fy: float, magnitude: float, heading: float, speed: float,
                  turn_rate: float, ranges: np.ndarray, local_directions: np.ndarray,
                  max_range: float, robot_radius: float, drive_margin: float,
                  limits: np.ndarray, dt: float, heading_gain: float, behind: float,
                  min_force: float, x: float, y: float, points: np.ndarray,
                  may_move: np.ndarray, remembered: np.ndarray, known: np.ndarray,
                  width: float, height: float, guard_margin: float, obstacle_speed: float,
                  step: float) -> tuple[float, float]:
    """:func:`drive_ahead`'s command through :func:`guard_scan` in one call (IAPF's diff step
    when no mover is predicted: one dispatch instead of two); returns ``(v, w)``."""
    v, w = drive_ahead(fx, fy, magnitude, heading, speed, turn_rate, ranges, local_directions,
                       max_range, robot_radius, drive_margin, limits, dt, heading_gain,
                       behind, min_force)
    return guard_scan(x, y, heading, v, w, speed, turn_rate, points, ranges,
                      max_range * (1.0 - 1e-6), may_move, remembered, known, width, height,
                      robot_radius, limits, dt, guard_margin, obstacle_speed, step)
