"""The rules of an episode, shared by the single env and the vector env.

:class:`iapf_gym.env.IAPFNavEnv` (one robot) and :class:`iapf_gym.vector.IAPFNavVectorEnv`
(N robots in N worlds) call these functions, so that both compute the same numbers by the same
operations, bit for bit: the action's mapping to a velocity command, the observation, the goal
and collision outcome, the reward terms, the step limit and truncation, and the per-step and
reset ``info`` (the choice of each episode's scenario is :func:`iapf_gym.env.reset_source` and
:func:`iapf_gym.env.start_episode`, also shared). Each function takes floats (the single
env, where numpy's per-call cost would dominate) or arrays over envs, and does the same IEEE
operations on either (``math.sqrt`` and ``np.sqrt`` are both correctly rounded; a clip or a
choice is exact). Norms are written out (``sqrt(x * x + y * y)``, no ``hypot`` or
``math.dist``), since those differ in their last bit between Python and numpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from iapf_gym.kinematics import DriveLimits, wrap_angle
from iapf_gym.noise import (
    ActuationNoise,
    SensorNoise,
    apply_actuation_noise,
    parse_actuation_noise,
    parse_sensor_noise,
)
from iapf_gym.rewards import RewardWeights
from iapf_gym.scenario import Scenario
from iapf_gym.sensors import Lidar
from iapf_gym.world import WorldConfig

OBSERVATION_HEAD = 4  # goal offset (2) and velocity (2) come before the lidar ranges
#: the diff robot's: goal offset in its frame (2), v, w, cos and sin of the heading
DIFF_OBSERVATION_HEAD = 6


def observation_space(n_beams: int) -> spaces.Box:
    """The observation space of one robot: ``Box(float32, (4 + n_beams,))``."""
    low = np.concatenate((np.full(OBSERVATION_HEAD, -1.0), np.zeros(n_beams)))
    return spaces.Box(low.astype(np.float32), np.ones_like(low, np.float32), dtype=np.float32)


def diff_observation_space(n_beams: int, limits: DriveLimits) -> spaces.Box:
    """The diff robot's observation space: ``Box(float32, (6 + n_beams,))`` (see the env)."""
    low = np.concatenate(([-1.0, -1.0, -limits.max_reverse_speed / limits.max_forward_speed,
                           -1.0, -1.0, -1.0], np.zeros(n_beams)))
    return spaces.Box(low.astype(np.float32), np.ones_like(low, np.float32), dtype=np.float32)


def action_space() -> spaces.Box:
    """The action space of one robot: a velocity command in units of ``max_speed``."""
    return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


# -- scalar-or-array arithmetic: the same IEEE operations either way ------------------------
def _sqrt(value: Any) -> Any:
    return np.sqrt(value) if isinstance(value, np.ndarray) else math.sqrt(value)


def _clip(value: Any, low: float, high: float) -> Any:
    if isinstance(value, np.ndarray):  # the ufuncs: np.clip's Python wrapper costs more
        return np.minimum(np.maximum(value, low), high)
    return min(high, max(low, value))


def _choose(condition: Any, value: float, otherwise: float) -> Any:
    if isinstance(condition, np.ndarray):
        return np.where(condition, value, otherwise)
    return value if condition else otherwise


# -- actions --------------------------------------------------------------------------------
def velocity_command(x: Any, y: Any, max_speed: float) -> tuple[Any, Any]:
    """Map finite action components to a velocity command [m/s]: clip each to [-1, 1], scale
    by ``max_speed``, cap the speed at ``max_speed``.

    :param x: the action's first component: a float, or an array over envs.
    :param y: its second component, likewise.
    """
    x = _clip(x, -1.0, 1.0) * max_speed
    y = _clip(y, -1.0, 1.0) * max_speed
    speed = _sqrt(x * x + y * y)
    if isinstance(speed, np.ndarray):
        # x * 1.0 is x exactly, so the uncapped rows are untouched
        scale = np.where(speed > max_speed, max_speed / np.maximum(speed, max_speed), 1.0)
        return x * scale, y * scale
    if speed > max_speed:
        return x * (max_speed / speed), y * (max_speed / speed)
    return x, y


# -- noise ----------------------------------------------------------------------------------
def noise_setting(value: Any, parse: Any, kind: type) -> Any:
    """An env's ``sensor_noise`` / ``actuation_noise`` kwarg checked: ``None`` when not given
    (each scenario's key decides), else the model, an all-zero one for exact (``"none"``, a
    dict of zeros), which overrides a scenario's key too."""
    if value is None:
        return None
    model = parse(value)
    return kind() if model is None else model


def noise_models(scenario: Scenario, sensor: SensorNoise | None,
                 actuation: ActuationNoise | None
                 ) -> tuple[SensorNoise | None, ActuationNoise | None]:
    """The episode's noise: the env's setting (:func:`noise_setting`) where given, else the
    scenario's key; ``None`` for exact."""
    if sensor is None:
        sensor = parse_sensor_noise(scenario.sensor_noise)
    if actuation is None:
        actuation = parse_actuation_noise(scenario.actuation_noise)
    return (sensor if sensor is not None and sensor.active else None,
            actuation if actuation is not None and actuation.active else None)


def actuate(commands: np.ndarray, noise: ActuationNoise, keys: np.ndarray, steps: np.ndarray,
            config: WorldConfig) -> np.ndarray:
    """The commands (N, 2) the robots actually get: perturbed
    (:func:`iapf_gym.noise.apply_actuation_noise`), then held within the robot's limits (a
    motor cannot exceed its top speed): the diff robot's v in [-max_reverse_speed,
    max_forward_speed] and |w| <= max_turn_rate, the holonomic speed at most ``max_speed``
    (direction kept). Arrays in the single env too, so both compute the same bits."""
    limits = config.drive_limits
    out = apply_actuation_noise(commands, noise, keys, steps, diff=limits is not None)
    if limits is not None:
        out[:, 0] = np.minimum(np.maximum(out[:, 0], -limits.max_reverse_speed),
                               limits.max_forward_speed)
        out[:, 1] = np.minimum(np.maximum(out[:, 1], -limits.max_turn_rate),
                               limits.max_turn_rate)
        return out
    max_speed = config.max_speed
    speed = np.sqrt(out[:, 0] * out[:, 0] + out[:, 1] * out[:, 1])
    scale = np.where(speed > max_speed, max_speed / np.maximum(speed, max_speed), 1.0)
    return out * scale[:, None]


# -- observation, outcome, reward -----------------------------------------------------------
def goal_distance(position_x: Any, position_y: Any, goal_x: Any, goal_y: Any) -> Any:
    """Distance [m] from the robot's centre to the goal (floats, or arrays over envs)."""
    offset_x = goal_x - position_x
    offset_y = goal_y - position_y
    return _sqrt(offset_x * offset_x + offset_y * offset_y)


def write_observation(out: np.ndarray, goal_offset: tuple[Any, Any],
                      velocity: tuple[Any, Any], ranges: np.ndarray,
                      size: tuple[Any, Any], max_speed: float, max_range: float) -> np.ndarray:
    """Fill ``out`` (``(4 + n_beams,)`` float32, or ``(N, 4 + n_beams)``): the goal offset
    over the world size, the velocity over ``max_speed`` (clipped to [-1, 1]: it exceeds it
    only in a contact's last sub-step), the lidar ranges over ``max_range``.

    :param goal_offset: goal minus robot centre [m], x and y (floats or arrays over envs).
    :param velocity: the robot's velocity [m/s], x and y.
    :param ranges: lidar ranges [m], ``(n_beams,)`` or ``(N, n_beams)``.
    :param size: the world's width and height [m].
    """
    out[..., 0] = goal_offset[0] / size[0]
    out[..., 1] = goal_offset[1] / size[1]
    out[..., 2] = _clip(velocity[0] / max_speed, -1.0, 1.0)
    out[..., 3] = _clip(velocity[1] / max_speed, -1.0, 1.0)
    out[..., OBSERVATION_HEAD:] = ranges / max_range
    return out


def write_diff_observation(out: np.ndarray, goal_offset: tuple[Any, Any],
                           rotation: tuple[Any, Any], command: tuple[Any, Any],
                           ranges: np.ndarray, size: tuple[Any, Any], limits: DriveLimits,
                           max_range: float) -> np.ndarray:
    """Fill ``out`` (``(6 + n_beams,)`` float32, or ``(N, 6 + n_beams)``) for the diff robot:
    the goal offset in the robot's frame (x forward, y left) over the world's diagonal, v over
    ``max_forward_speed``, w over ``max_turn_rate``, cos and sin of the heading, the lidar
    ranges (robot-frame beams) over ``max_range``.

    :param goal_offset: goal minus robot centre [m], world x and y (floats or arrays).
    :param rotation: cos and sin of the heading.
    :param command: the applied (v [m/s], w [rad/s]).
    """
    cos, sin = rotation
    offset_x, offset_y = goal_offset
    diagonal = _sqrt(size[0] * size[0] + size[1] * size[1])
    out[..., 0] = _clip((offset_x * cos + offset_y * sin) / diagonal, -1.0, 1.0)
    out[..., 1] = _clip((offset_y * cos - offset_x * sin) / diagonal, -1.0, 1.0)
    out[..., 2] = _clip(command[0] / limits.max_forward_speed, -1.0, 1.0)
    out[..., 3] = _clip(command[1] / limits.max_turn_rate, -1.0, 1.0)
    out[..., 4] = cos
    out[..., 5] = sin
    out[..., DIFF_OBSERVATION_HEAD:] = ranges / max_range
    return out


def outcome(distance: Any, goal_tolerance: Any, collided: Any) -> tuple[Any, Any]:
    """``(reached, terminated)``: the goal is reached when the centre is within the tolerance
    and there was no collision; the episode terminates on either."""
    if isinstance(collided, np.ndarray):
        reached = ~collided & (distance <= goal_tolerance)
        return reached, reached | collided
    reached = not collided and bool(distance <= goal_tolerance)
    return reached, reached or bool(collided)


def reward_terms(weights: RewardWeights, progress: Any, reached: Any, collided: Any
                 ) -> dict[str, Any]:
    """The weighted reward terms (see :mod:`iapf_gym.rewards`): floats, or arrays over envs.

    :param progress: decrease of the distance to the goal over the step [m].
    """
    time = weights.time
    if isinstance(progress, np.ndarray):
        time = np.full(progress.shape, weights.time)
    return {
        "progress": weights.progress * progress,
        "goal": _choose(reached, weights.goal, 0.0),
        "collision": _choose(collided, weights.collision, 0.0),
        "time": time,
    }


def total_reward(terms: Mapping[str, Any]) -> Any:
    """The reward: the terms summed in their order."""
    values = iter(terms.values())
    total = next(values)
    for value in values:
        total = total + value
    return total


def step_limit(scenario: Scenario, config: WorldConfig) -> int:
    """The episode's step limit (:meth:`iapf_gym.scenario.Scenario.max_episode_steps`)."""
    return scenario.max_episode_steps(config.max_speed, config.control_dt)


def truncation(elapsed_steps: Any, limit: Any) -> Any:
    """Truncation: the step limit is reached (true from that step on, as ``TimeLimit``)."""
    return elapsed_steps >= limit


# -- info -----------------------------------------------------------------------------------
def step_info(position: Any, velocity: Any, distance: Any, reached: Any, collided: Any,
              terms: Mapping[str, Any]) -> dict[str, Any]:
    """The ``info`` of every step (and reset): one env's values, or arrays over envs."""
    return {"is_success": reached, "collision": collided, "position": position,
            "velocity": velocity, "distance_to_goal": distance, "reward_terms": dict(terms)}


def diff_info(heading: Any, command: tuple[Any, Any]) -> dict[str, Any]:
    """The diff robot's extra per-step ``info``: the heading wrapped to [-pi, pi) and the
    applied (v, w), ``(2,)`` or ``(N, 2)``."""
    if isinstance(heading, np.ndarray):
        return {"heading": wrap_angle(heading), "applied_command": np.column_stack(command)}
    return {"heading": float(wrap_angle(heading)),
            "applied_command": np.array(command, dtype=np.float64)}


def reset_info(scenario: Scenario, lidar: Lidar, world_config: WorldConfig,
               max_episode_steps: int, sensor_noise: SensorNoise | None = None,
               actuation_noise: ActuationNoise | None = None) -> dict[str, Any]:
    """The keys that only the reset ``info`` has: the episode's constants for planners, the
    noise models among them (their dicts, or None: planners may know the sensor model, never
    the true ranges)."""
    extra: dict[str, Any] = {
        "kinematics": world_config.kinematics,
        "sensor_noise": None if sensor_noise is None else sensor_noise.to_dict(),
        "actuation_noise": None if actuation_noise is None else actuation_noise.to_dict()}
    if world_config.drive_limits is not None:
        extra["drive_limits"] = world_config.drive_limits.to_dict()
    if world_config.max_accel is not None:
        extra["max_accel"] = world_config.max_accel
    return {**extra, **{
        "scenario": scenario,
        "known_obstacles": scenario.known_static_obstacles(),
        "start": np.array(scenario.start),
        "goal": np.array(scenario.goal),
        "world_size": np.array(scenario.size),
        "robot_radius": scenario.robot_radius,
        "goal_tolerance": scenario.goal_tolerance,
        "lidar_angles": lidar.angles.copy(),
        "lidar_max_range": lidar.max_range,
        "max_speed": world_config.max_speed,
        "dt": world_config.control_dt,
        "max_episode_steps": max_episode_steps,
    }}
