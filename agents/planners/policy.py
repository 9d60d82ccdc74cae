"""One interface for every policy, scripted or learned, so that one evaluator measures them all.

The interface
-------------
Every policy speaks stable-baselines3's ``predict`` shape and has one episode-start hook::

    policy = IAPFPolicy()
    observation, info = env.reset(seed=seed)
    policy.reset(info)                                   # episode-start hook: the map
    while True:
        action, _ = policy.predict(observation, deterministic=True)
        observation, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break

- ``reset(info)`` takes the ``info`` dict that ``env.reset`` returned. A scripted planner reads
  from it only what the environment publishes for planners: ``start``, ``goal``,
  ``world_size``, ``robot_radius``, ``known_obstacles`` (the static known map),
  ``lidar_angles``, ``lidar_max_range``, ``max_speed``, ``dt`` and ``goal_tolerance``; never
  ``info["scenario"]``, whose obstacle list holds the unknown and moving obstacles too. It must
  be called after every ``env.reset``; ``predict`` raises ``RuntimeError`` if it never was.
- ``predict(observation, state=None, episode_start=None, deterministic=True)`` reads everything
  else from the observation alone, so the evaluator passes nothing but what a learned policy
  gets: position ``= goal - observation[0:2] * world_size``, velocity ``= observation[2:4] *
  max_speed``, lidar ranges ``= observation[4:] * lidar_max_range`` (a range equal to the
  maximum is no return). It returns ``(action, state)`` with the action in ``[-1, 1]^2``
  (``velocity command / max_speed``) and ``state`` passed through unchanged; scripted policies
  keep their memory (map, path, stall window) on the object, which is why the episode starts
  with ``reset``. ``episode_start`` and ``deterministic`` are accepted for compatibility and
  change nothing: the scripted policies are deterministic. An observation of shape ``(1, n)``
  (a one-env vectorised batch) gives an action of shape ``(1, 2)``.

Planning policies (A*, IAPF) also expose, for plots and tests:

- ``path``: the current global path, (M, 2) waypoints [m] from the point where it was planned
  to the goal, or ``None``;
- ``plans``: the history of (re)plans, one :class:`PlanRecord` each (step, position, trigger,
  outcome, waypoints, time spent);
- ``status`` (``"idle"`` before the first reset, ``"running"``, ``"waiting"`` while IAPF has no
  path and retries, ``"stopped"`` for good) and ``failure_reason`` (``None``, or why it waits or
  stopped, e.g. ``"no_path: unreachable"``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from agents.planners.following import PathFollower
from agents.planners.scan_filter import ScanFilter, SensorModel
from agents.planners.unicycle import (
    DriveCommand,
    DriveLimits,
    PursuitParams,
    RegulatedPurePursuit,
    UnicycleController,
    compiled_kernel,
    drive_action,
)

KINEMATICS = ("holonomic", "diff")
DRIVE_MARGIN = 0.02  # [m]: the diff controller stops this far short of a return ahead (the
# cost map's lethal tolerance: a wider corridor would see the sides of a 0.5 m passage ahead)

_REQUIRED_INFO_KEYS = ("start", "goal", "world_size", "robot_radius", "goal_tolerance",
                       "known_obstacles", "lidar_angles", "lidar_max_range", "max_speed", "dt")


@runtime_checkable
class Policy(Protocol):
    """What an evaluator needs from a policy (see the module docstring)."""

    def reset(self, info: Mapping[str, Any]) -> None:
        """Episode-start hook: take the reset ``info``."""

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: Any = None, deterministic: bool = True
                ) -> tuple[np.ndarray, Any]:
        """Action in [-1, 1]^2 for one observation, and the (unchanged) state."""


def _vector(info: Mapping[str, Any], key: str, length: int | None = None) -> np.ndarray:
    value = np.asarray(info[key], dtype=np.float64).reshape(-1)
    if length is not None and value.shape != (length,):
        raise ValueError(f"info[{key!r}]: expected {length} numbers, got shape {value.shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"info[{key!r}]: expected finite numbers, got {value}")
    return value


def _positive(info: Mapping[str, Any], key: str) -> float:
    value = float(info[key])
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"info[{key!r}]: expected a positive number, got {value}")
    return value


@dataclass(frozen=True)
class EpisodeInfo:
    """What a planner may know about an episode, taken from the reset ``info``.

    :param start: start position [m].
    :param goal: goal position [m].
    :param world_size: world width and height [m].
    :param robot_radius: [m].
    :param known_obstacles: (K, 3) x, y, radius [m] of the static known obstacles.
    :param lidar_angles: (n,) world-frame beam angles [rad].
    :param lidar_max_range: [m].
    :param max_speed: speed of a unit action [m/s].
    :param dt: control step [s].
    :param goal_tolerance: success radius around the goal [m].
    :param beam_directions: (n, 2) unit vectors of the beams (world frame for holonomic; for
        diff the robot-frame ones: :class:`Perception` has this step's world-frame ones).
    :param kinematics: ``"holonomic"`` or ``"diff"`` (``info["kinematics"]``; a missing key is
        holonomic).
    :param drive_limits: the diff robot's limits (``info["drive_limits"]``), ``None`` for
        holonomic.
    :param sensor: the lidar's noise model (``info["sensor_noise"]``,
        :class:`agents.planners.scan_filter.SensorModel`), ``None`` for exact sensing.
    :param max_accel: the holonomic robot's acceleration limit [m/s^2] (``info["max_accel"]``,
        the Euclidean change of the commanded velocity per second), ``None`` when it has none.
    """

    start: np.ndarray
    goal: np.ndarray
    world_size: np.ndarray
    robot_radius: float
    known_obstacles: np.ndarray
    lidar_angles: np.ndarray
    lidar_max_range: float
    max_speed: float
    dt: float
    goal_tolerance: float
    beam_directions: np.ndarray
    kinematics: str = "holonomic"
    drive_limits: DriveLimits | None = None
    sensor: SensorModel | None = None
    max_accel: float | None = None

    @classmethod
    def from_info(cls, info: Mapping[str, Any]) -> EpisodeInfo:
        """Validate and copy the planner-visible part of a reset ``info``."""
        if not isinstance(info, Mapping):
            raise TypeError(f"info: expected the dict returned by env.reset, got "
                            f"{type(info).__name__}")
        missing = [key for key in _REQUIRED_INFO_KEYS if key not in info]
        if missing:
            raise KeyError(f"info: expected the reset info with keys {list(_REQUIRED_INFO_KEYS)}"
                           f", got one missing {missing} (pass the info of env.reset, not of "
                           f"env.step)")
        known = np.asarray(info["known_obstacles"], dtype=np.float64)
        if known.size == 0:
            known = np.empty((0, 3))
        if known.ndim != 2 or known.shape[1] != 3:
            raise ValueError(f"info['known_obstacles']: expected shape (K, 3), got {known.shape}")
        angles = _vector(info, "lidar_angles")
        kinematics = info.get("kinematics", "holonomic")
        if kinematics not in KINEMATICS:
            raise ValueError(f"info['kinematics']: expected one of {KINEMATICS}, got "
                             f"{kinematics!r}")
        limits = None
        if kinematics == "diff":
            if "drive_limits" not in info:
                raise KeyError("info: expected 'drive_limits' with kinematics 'diff', got none")
            limits = DriveLimits.from_mapping(info["drive_limits"])
        return cls(start=_vector(info, "start", 2), goal=_vector(info, "goal", 2),
                   world_size=_vector(info, "world_size", 2),
                   robot_radius=_positive(info, "robot_radius"), known_obstacles=known.copy(),
                   lidar_angles=angles,
                   lidar_max_range=_positive(info, "lidar_max_range"),
                   max_speed=_positive(info, "max_speed"),
                   dt=_positive(info, "dt"), goal_tolerance=_positive(info, "goal_tolerance"),
                   beam_directions=np.column_stack((np.cos(angles), np.sin(angles))),
                   kinematics=kinematics, drive_limits=limits,
                   sensor=SensorModel.from_info(info),
                   max_accel=(None if info.get("max_accel") is None
                              else _positive(info, "max_accel")))

    @property
    def range_std(self) -> float:
        """The lidar's range noise [m] (0 for exact sensing): what margins grow by."""
        return 0.0 if self.sensor is None else self.sensor.range_std

    @property
    def is_diff(self) -> bool:
        """Whether the robot is differential drive."""
        return self.kinematics == "diff"

    @property
    def observation_size(self) -> int:
        """Expected observation length: 4 + number of beams (holonomic), 6 + beams (diff)."""
        return (6 if self.kinematics == "diff" else 4) + len(self.lidar_angles)


@dataclass(frozen=True)
class Perception:
    """One observation decoded into SI units.

    :param position: robot centre [m].
    :param velocity: world-frame velocity [m/s].
    :param ranges: lidar ranges [m], ``lidar_max_range`` where a beam has no return.
    :param beam_directions: (n, 2) world-frame unit vectors of the beams at this step (the
        episode's fixed ones for holonomic).
    :param heading: [rad] (diff; 0.0 for holonomic, where nothing uses it).
    :param speed: forward speed v [m/s] (diff; 0.0 for holonomic).
    :param turn_rate: w [rad/s] (diff; 0.0 for holonomic).
    """

    position: np.ndarray
    velocity: np.ndarray
    ranges: np.ndarray
    beam_directions: np.ndarray
    heading: float = 0.0
    speed: float = 0.0
    turn_rate: float = 0.0


def decode_observation(episode: EpisodeInfo, observation: np.ndarray) -> Perception:
    """Invert the observation layout (see the module docstring; the diff layout is
    ``6 + n``: goal offset in the robot frame over the world's diagonal, ``v / max_forward``,
    ``w / max_turn``, ``cos`` and ``sin`` of the heading, ranges of beams at robot-frame
    angles ``lidar_angles``).

    :raises ValueError: for a wrong shape, or NaN or inf anywhere in the observation.
    """
    obs = np.asarray(observation, dtype=np.float64)
    if obs.shape != (episode.observation_size,):
        raise ValueError(f"observation: expected shape ({episode.observation_size},) for "
                         f"{len(episode.lidar_angles)} beams, got {obs.shape}")
    if not np.isfinite(obs).all():
        bad = np.flatnonzero(~np.isfinite(obs))
        raise ValueError(f"observation: expected finite numbers, got {obs[bad[0]]} at index "
                         f"{int(bad[0])} ({bad.size} non-finite entries)")
    if episode.kinematics == "diff":
        return _decode_diff(episode, obs)
    position = episode.goal - obs[0:2] * episode.world_size
    velocity = obs[2:4] * episode.max_speed
    ranges = obs[4:] * episode.lidar_max_range
    return Perception(position, velocity, ranges, episode.beam_directions)


def _decode_diff(episode: EpisodeInfo, obs: np.ndarray) -> Perception:
    """The diff layout (:func:`decode_observation`)."""
    limits = episode.drive_limits
    if limits is None:
        raise RuntimeError("expected drive_limits for a diff episode, got none")
    diagonal = math.hypot(float(episode.world_size[0]), float(episode.world_size[1]))
    kernel = compiled_kernel()
    if kernel is not None:  # the same numbers in one compiled call (numba, the fast extra)
        return Perception(*kernel.decode_diff(obs, episode.goal, diagonal,
                                              limits.max_forward_speed, limits.max_turn_rate,
                                              episode.lidar_max_range, episode.beam_directions))
    heading = math.atan2(float(obs[5]), float(obs[4]))
    cos_h, sin_h = math.cos(heading), math.sin(heading)
    ahead, left = float(obs[0]) * diagonal, float(obs[1]) * diagonal
    position = episode.goal - np.array((cos_h * ahead - sin_h * left,
                                        sin_h * ahead + cos_h * left))
    speed = float(obs[2]) * limits.max_forward_speed
    turn_rate = float(obs[3]) * limits.max_turn_rate
    velocity = np.array((speed * cos_h, speed * sin_h))
    ranges = obs[6:] * episode.lidar_max_range
    # the robot-frame beams turned by the heading
    local = episode.beam_directions
    directions = np.column_stack((local[:, 0] * cos_h - local[:, 1] * sin_h,
                                  local[:, 0] * sin_h + local[:, 1] * cos_h))
    return Perception(position, velocity, ranges, directions, heading, speed, turn_rate)


def explained_by_map(episode: EpisodeInfo, points: np.ndarray, tolerance: float
                     ) -> np.ndarray:
    """Whether each point (N, 2) [m] lies within ``tolerance`` [m] of a wall or of a known
    obstacle's surface (a lidar return the known map explains)."""
    width, height = episode.world_size
    x, y = points[:, 0], points[:, 1]
    explained = (x <= tolerance) | (x >= width - tolerance) | (y <= tolerance) | (
        y >= height - tolerance)
    known = episode.known_obstacles
    if len(known) and len(points):
        # a return is never inside an obstacle, so |p - c| <= r + tolerance is the test
        dx = x[:, None] - known[None, :, 0]
        dy = y[:, None] - known[None, :, 1]
        reach = known[:, 2] + tolerance
        explained |= (dx * dx + dy * dy <= reach * reach).any(axis=1)
    return explained


@dataclass(frozen=True)
class PlanRecord:
    """One (re)plan, for plots and logs.

    :param step: control step at which it was made (0 = episode start).
    :param position: robot position at that step [m].
    :param trigger: why: ``"initial"``, ``"blocked"``, ``"stall"``, ``"review"``, ``"retry"``.
    :param found: whether a path was found.
    :param reason: the planner's outcome (``"ok"`` or why not; ``"kept_current"`` for a review
        that kept the current route).
    :param waypoints: (M, 2) [m]; empty when not found.
    :param elapsed_ms: wall time of the plan [ms].
    """

    step: int
    position: np.ndarray
    trigger: str
    found: bool
    reason: str
    waypoints: np.ndarray
    elapsed_ms: float


class ScriptedPolicy:
    """Base class of the scripted policies: decodes observations, holds the episode, maps a
    velocity command [m/s] to an action. Subclasses implement ``_on_reset`` and ``_act``.

    Differential drive (``episode.kinematics == "diff"``, read from the reset ``info``): ``_act``
    may return a world-frame velocity [m/s], which :class:`agents.planners.unicycle.
    UnicycleController` turns into ``(v, w)`` (how APF, IAPF and APF-RW drive the robot), or a
    :class:`agents.planners.unicycle.DriveCommand` of its own (A*'s pure pursuit, DWA); the
    action is then ``(a_v, a_w)`` in units of the limits
    (:func:`agents.planners.unicycle.drive_action`).

    A noisy lidar (``info["sensor_noise"]``): every scan goes through
    :class:`agents.planners.scan_filter.ScanFilter` (confirmation, hold, margin) before
    ``_act`` sees it, so every planner gets the same cleaned ranges; with exact sensing there is
    no filter (``scan_filter`` is ``None``) and the ranges are the observation's.
    """

    def __init__(self) -> None:
        self.episode: EpisodeInfo | None = None
        self.step_count = 0
        self.status = "idle"
        self.failure_reason: str | None = None
        self.controller: UnicycleController | None = None
        self.last_drive: DriveCommand | None = None
        self.scan_filter: ScanFilter | None = None

    def reset(self, info: Mapping[str, Any]) -> None:
        """Episode-start hook: read the map and the episode's constants from ``info``."""
        self.episode = EpisodeInfo.from_info(info)
        limits = self.episode.drive_limits
        self.controller = (UnicycleController(limits, self.episode.dt) if limits is not None
                           else None)
        self.last_drive = None
        sensor = self.episode.sensor
        count = len(self.episode.lidar_angles)
        self.scan_filter = (ScanFilter(sensor, self.episode.lidar_max_range,
                                       2.0 * math.pi / max(count, 1),
                                       robot_radius=self.episode.robot_radius)
                            if sensor is not None else None)
        self.step_count = 0
        self.status = "running"
        self.failure_reason = None
        self._on_reset(self.episode)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """stable-baselines3-shaped step: ``(action in [-1, 1]^2 as float32, state)``."""
        if self.episode is None:
            raise RuntimeError("predict: expected reset(info) after env.reset, got no episode")
        obs = np.asarray(observation)
        batched = obs.ndim == 2
        if batched:
            if obs.shape[0] != 1:
                raise ValueError(f"observation: expected one observation or a batch of one, "
                                 f"got a batch of {obs.shape[0]}")
            obs = obs[0]
        perception = decode_observation(self.episode, obs)
        if self.scan_filter is not None:
            perception = replace(perception, ranges=self.scan_filter.filter(
                perception.position, perception.ranges, perception.beam_directions))
        command = self._act(perception)
        self.step_count += 1
        if self.controller is None:
            action = self.action_of(command)
        else:
            drive = self.drive_of(command, perception)
            self.last_drive = drive
            action = drive_action(drive, self.controller.limits)
        return (action[None, :] if batched else action), state

    def drive_of(self, command: np.ndarray | DriveCommand, perception: Perception
                 ) -> DriveCommand:
        """A diff robot's ``(v, w)``: ``command`` itself if it is one, else the controller's
        for the world-frame velocity ``command`` [m/s]."""
        if isinstance(command, DriveCommand):
            return command
        if self.controller is None:
            raise RuntimeError("drive_of: expected a diff episode, got a holonomic one")
        episode = self.episode
        if episode is None:
            raise RuntimeError("drive_of: expected reset(info) first, got no episode")
        # robot-frame beams: a speed it can stop from before what lies straight ahead
        return self.controller.command_ahead(command, perception.heading, perception.speed,
                                             perception.turn_rate, perception.ranges,
                                             episode.beam_directions, episode.lidar_max_range,
                                             episode.robot_radius, DRIVE_MARGIN)

    def action_of(self, command: np.ndarray) -> np.ndarray:
        """Velocity command [m/s] to action: divided by max speed, clipped to [-1, 1] (a
        non-finite command becomes zero)."""
        if self.episode is None:
            raise RuntimeError("expected reset(info) before acting, got no episode")
        scale = 1.0 / self.episode.max_speed
        x, y = float(command[0]) * scale, float(command[1]) * scale
        if not (math.isfinite(x) and math.isfinite(y)):
            x = y = 0.0
        return np.array((min(1.0, max(-1.0, x)), min(1.0, max(-1.0, y))), dtype=np.float32)

    def stop(self, reason: str) -> None:
        """Give up cleanly: from now on every action is zero."""
        self.status = "stopped"
        self.failure_reason = reason

    # -- subclass hooks ----------------------------------------------------------------------
    def _on_reset(self, episode: EpisodeInfo) -> None:
        """Take the episode's map (subclasses)."""
        raise NotImplementedError(f"{type(self).__name__}: expected an _on_reset override")

    def _act(self, perception: Perception) -> np.ndarray | DriveCommand:
        """Velocity command [m/s] for one decoded observation, or (diff) a ``(v, w)``
        :class:`agents.planners.unicycle.DriveCommand` (subclasses)."""
        raise NotImplementedError(f"{type(self).__name__}: expected an _act override")


class PlanningPolicy(ScriptedPolicy):
    """Base of the policies that follow a global path: keeps the path, its follower and the plan
    history."""

    def __init__(self, pursuit_params: PursuitParams | None = None) -> None:
        super().__init__()
        self.path: np.ndarray | None = None
        self.plans: list[PlanRecord] = []
        self.follower: PathFollower | None = None
        self.pursuit_params = pursuit_params or PursuitParams()
        self.tracker: RegulatedPurePursuit | None = None

    @property
    def replans(self) -> list[PlanRecord]:
        """The plans after the initial one."""
        return self.plans[1:]

    def reset(self, info: Mapping[str, Any]) -> None:
        self.path = None
        self.plans = []
        self.follower = None
        self.tracker = None
        super().reset(info)

    def pursue(self, perception: Perception) -> DriveCommand:
        """Diff drive: regulated pure pursuit of the path
        (:class:`agents.planners.unicycle.RegulatedPurePursuit`), slowed near what the known
        map holds (walls and known obstacles); a stop without a path."""
        episode = self.episode
        if episode is None or episode.drive_limits is None:
            raise RuntimeError("pursue: expected a diff episode, got none")
        if self.tracker is None:
            self.tracker = RegulatedPurePursuit(episode.drive_limits, episode.dt,
                                                self.pursuit_params)
        if self.follower is None:
            return self.tracker.stop(perception.speed, perception.turn_rate)
        return self.tracker.command(self.follower, perception.position, perception.heading,
                                    perception.speed, perception.turn_rate,
                                    known_clearance(episode, perception.position))

    def adopt_plan(self, found: bool, reason: str, waypoints: np.ndarray,
                   position: np.ndarray, trigger: str, elapsed_ms: float) -> None:
        """Record a plan and, when it was found, make it the path to follow."""
        self.plans.append(PlanRecord(self.step_count, np.array(position, dtype=np.float64),
                                     trigger, found, reason, np.array(waypoints), elapsed_ms))
        if found:
            self.path = np.array(waypoints)
            self.follower = PathFollower(self.path)
        else:
            self.path = None
            self.follower = None


def known_clearance(episode: EpisodeInfo, position: np.ndarray) -> float:
    """The robot's surface to the nearest wall or known obstacle [m]."""
    x, y = float(position[0]), float(position[1])
    width, height = float(episode.world_size[0]), float(episode.world_size[1])
    nearest = min(x, width - x, y, height - y)
    known = episode.known_obstacles
    if len(known):
        gaps = np.hypot(known[:, 0] - x, known[:, 1] - y) - known[:, 2]
        nearest = min(nearest, float(gaps.min()))
    return nearest - episode.robot_radius


def timed_ms(start_ns: int) -> float:
    """Milliseconds since ``time.perf_counter_ns()`` returned ``start_ns``."""
    return (time.perf_counter_ns() - start_ns) * 1e-6
