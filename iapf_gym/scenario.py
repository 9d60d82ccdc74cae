"""Scenarios: the world, the robot's start and goal, and the obstacles of one episode.

A :class:`Scenario` is a frozen dataclass with a public JSON form (other tools write these
files, so the schema is kept exactly)::

    {
      "name": "u-trap",
      "size": [25.0, 20.0],
      "robot_radius": 0.2,
      "start": [2.0, 10.0],
      "goal": [22.0, 10.0],
      "goal_tolerance": 0.3,
      "obstacles": [
        {"center": [12.0, 10.0], "radius": 0.5},
        {"center": [15.0, 4.0], "radius": 0.5, "known": false},
        {"center": [8.0, 15.0], "radius": 0.5, "velocity": [0.0, -0.4]}
      ]
    }

``known`` (default ``true``) says whether the obstacle is on the robot's prior map; ``velocity``
(default ``[0, 0]``, m/s) makes it a moving obstacle that reflects off the world's walls.
``goal_tolerance`` is optional (default 0.3 m). Unknown keys are an error.

A moving obstacle with ``goals`` (a list of points, optional) is a *crowd mover*: instead of
keeping its velocity it walks to each goal in turn, looping, at the speed ``|velocity|`` (its
initial velocity), steered around the other movers and the static obstacles by ORCA
(:mod:`iapf_gym.crowd`). The optional scenario key ``crowd`` holds the ORCA parameters
(:class:`CrowdParams`; every field optional), among them ``sees_robot`` (default ``false``:
the movers do not yield to the robot). The JSON therefore fixes the crowd's trajectories: the
same scenario gives the same crowd, bit for bit, whatever the seed.

The optional key ``max_steps`` (a positive integer) sets the episode's step limit; without it
the limit is the rule of :meth:`Scenario.max_episode_steps`: the larger of
``MIN_EPISODE_STEPS`` (1,000 steps) and the steps that ``EPISODE_DISTANCE_FACTOR`` (3) times
the straight start-goal distance takes at the robot's top speed, so that a long scenario is
never impossible by rule.

The optional key ``kinematics`` (``"holonomic"`` or ``"diff"``) names the robot the scenario is
meant for (an env's ``kinematics`` kwarg overrides it), and ``start_heading`` [rad] the diff
robot's initial heading (default: toward the goal); see :mod:`iapf_gym.kinematics`.

The optional keys ``sensor_noise`` and ``actuation_noise`` (a preset name such as
``"realistic"``, or a dict of :class:`iapf_gym.noise.SensorNoise` /
:class:`iapf_gym.noise.ActuationNoise` fields) give the episodes of this scenario imperfect
sensing or actuation; an env's kwarg of the same name overrides them (see ``docs/noise.md``).

Limits, each a ``ValueError`` naming the field: every side at most ``MAX_WORLD_SIDE``
(1,000 m), at most ``MAX_OBSTACLES`` (10,000) obstacles, a file of at most ``MAX_FILE_BYTES``
(16 MiB), ``max_steps`` at most ``MAX_STEPS`` (10^9), every obstacle reaching into the world (its
centre at most its radius outside the rectangle: one far away only breaks the arithmetic), and
the ORCA parameters within :data:`CROWD_LIMITS`. Touching is a collision, for walls and
obstacles alike: the start and the goal must clear every obstacle *and* every wall by more than
the robot's radius plus ``CLEARANCE_TOLERANCE`` (1e-9 m; a gap of 0, or of 2e-16 m that the
physics rounds to contact, is refused).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from iapf_gym.noise import (
    ActuationNoise,
    SensorNoise,
    parse_actuation_noise,
    parse_sensor_noise,
)

DEFAULT_GOAL_TOLERANCE = 0.3  # [m]
MAX_WORLD_SIDE = 1000.0  # [m] the planners size their grids for this
MAX_OBSTACLES = 10_000  # keeps the lidar, the physics and the reference path practical
MAX_FILE_BYTES = 16 * 2**20  # a pretty-printed 10,000-obstacle scenario takes about 4 MB
MIN_EPISODE_STEPS = 1000  # 100 s at dt = 0.1 s: the limit of the paper-sized suites
EPISODE_DISTANCE_FACTOR = 3.0  # the limit allows 3 x the straight start-goal line at top speed
MAX_STEPS = 10**9  # a scenario's max_steps: 3 years at dt = 0.1 s, and within every int64
CLEARANCE_TOLERANCE = 1e-9  # [m] start and goal clear walls and obstacles by more than this gap
#: the ORCA parameters' ranges, (low, high), low excluded for floats: beyond them RVO2 (float32,
#: C ints) overflows or fails; a world is at most 1,000 m a side, at most 10,000 obstacles
CROWD_LIMITS: dict[str, tuple[float, float]] = {
    "neighbor_dist": (0.0, 2.0 * MAX_WORLD_SIDE),  # [m]
    "max_neighbors": (1, 10_000),  # MAX_OBSTACLES
    "time_horizon": (0.0, 1000.0),  # [s]
    "time_horizon_obst": (0.0, 1000.0),  # [s]
    "goal_radius": (0.0, MAX_WORLD_SIDE),  # [m]
}

_SCENARIO_KEYS = {"name", "size", "robot_radius", "start", "goal", "goal_tolerance", "obstacles",
                  "crowd", "max_steps", "kinematics", "start_heading", "sensor_noise",
                  "actuation_noise"}
_REQUIRED_SCENARIO_KEYS = _SCENARIO_KEYS - {"goal_tolerance", "crowd", "max_steps", "kinematics",
                                            "start_heading", "sensor_noise", "actuation_noise"}
SCENARIO_KINEMATICS = ("holonomic", "diff")  # iapf_gym.kinematics.KINEMATICS
_OBSTACLE_KEYS = {"center", "radius", "known", "velocity", "goals"}


def _number(value: Any, field_name: str) -> float:
    """Return ``value`` as a finite float, or raise ``ValueError`` naming the field."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{field_name}: expected a number, got {type(value).__name__} {value!r}")
    try:
        number = float(value)
    except OverflowError:  # a JSON integer too large for a float
        raise ValueError(f"{field_name}: expected a finite number, got an integer of "
                         f"{len(str(abs(int(value))))} digits") from None
    if not math.isfinite(number):
        raise ValueError(f"{field_name}: expected a finite number, got {number}")
    return number


def _count(value: Any, field_name: str) -> int:
    """Return ``value`` as a positive int (a Python or numpy integer, not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{field_name}: expected a positive integer, got "
                         f"{type(value).__name__} {value!r}")
    if value < 1:
        raise ValueError(f"{field_name}: expected a positive integer, got {value}")
    return int(value)


def _check_obstacle_count(count: int) -> None:
    if count > MAX_OBSTACLES:
        raise ValueError(f"obstacles: expected at most MAX_OBSTACLES={MAX_OBSTACLES} obstacles, "
                         f"got {count}")


def _pair(value: Any, field_name: str) -> tuple[float, float]:
    """Return ``value`` as a pair of finite floats, or raise ``ValueError`` naming the field."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ValueError(f"{field_name}: expected a pair [x, y], got {value!r}")
    if len(value) != 2:
        raise ValueError(f"{field_name}: expected a pair [x, y], got {len(value)} values")
    return (_number(value[0], f"{field_name}[0]"), _number(value[1], f"{field_name}[1]"))


def _points(value: Any, field_name: str) -> tuple[tuple[float, float], ...]:
    """Return ``value`` as a tuple of pairs, or raise ``ValueError`` naming the field."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ValueError(f"{field_name}: expected a list of points [[x, y], ...], got {value!r}")
    return tuple(_pair(point, f"{field_name}[{index}]") for index, point in enumerate(value))


@dataclass(frozen=True)
class CrowdParams:
    """ORCA parameters of the crowd movers (RVO2's names), and whether they see the robot.

    :param sees_robot: whether the movers avoid the robot (an ORCA agent moving at the robot's
        velocity); ``False`` (default) is the "invisible robot" setting of crowd-navigation
        benchmarks: the movers do not yield and the robot must avoid them alone.
    :param neighbor_dist: how far a mover looks for other movers [m].
    :param max_neighbors: how many of the nearest movers it takes into account.
    :param time_horizon: how far ahead collisions with other movers are avoided [s].
    :param time_horizon_obst: how far ahead collisions with static obstacles are avoided [s].
    :param goal_radius: a mover within this distance of its goal moves on to the next [m].
    """

    sees_robot: bool = False
    neighbor_dist: float = 5.0  # [m] a few body lengths at walking speed
    max_neighbors: int = 10
    time_horizon: float = 3.0  # [s] pedestrians react a few seconds ahead
    time_horizon_obst: float = 1.5  # [s] obstacles are avoided late but firmly
    goal_radius: float = 0.3  # [m]

    def __post_init__(self) -> None:
        if not isinstance(self.sees_robot, (bool, np.bool_)):
            raise ValueError(f"crowd.sees_robot: expected true or false, got {self.sees_robot!r}")
        object.__setattr__(self, "sees_robot", bool(self.sees_robot))
        for name in ("neighbor_dist", "time_horizon", "time_horizon_obst", "goal_radius"):
            value = _number(getattr(self, name), f"crowd.{name}")
            low, high = CROWD_LIMITS[name]
            if not low < value <= high:
                raise ValueError(f"crowd.{name}: expected a number in ({low:g}, {high:g}] "
                                 f"(CROWD_LIMITS), got {value}")
            object.__setattr__(self, name, value)
        count = self.max_neighbors
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
            raise ValueError(f"crowd.max_neighbors: expected a positive integer, got {count!r}")
        low, high = CROWD_LIMITS["max_neighbors"]
        if count > high:
            raise ValueError(f"crowd.max_neighbors: expected an integer in [{low:g}, {high:g}] "
                             f"(CROWD_LIMITS), got {count}")
        object.__setattr__(self, "max_neighbors", int(count))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (every field written)."""
        return {"sees_robot": self.sees_robot, "neighbor_dist": self.neighbor_dist,
                "max_neighbors": self.max_neighbors, "time_horizon": self.time_horizon,
                "time_horizon_obst": self.time_horizon_obst, "goal_radius": self.goal_radius}

    @classmethod
    def from_dict(cls, data: Any) -> CrowdParams:
        """Build from the JSON form; every key is optional, unknown keys are an error."""
        if not isinstance(data, Mapping):
            raise ValueError(f"crowd: expected an object, got {type(data).__name__}")
        allowed = set(cls().to_dict())
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"crowd: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        return cls(**dict(data))


@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle.

    :param center: centre at t = 0 [m].
    :param radius: radius [m], > 0.
    :param known: whether the obstacle is on the robot's prior map.
    :param velocity: constant velocity [m/s]; non-zero makes it a moving obstacle that
        reflects off the world's walls.
    :param goals: points [m] a crowd mover walks to in turn (looping) at the speed
        ``|velocity|``, steered by ORCA; empty (default) for any other obstacle.
    """

    center: tuple[float, float]
    radius: float
    known: bool = True
    velocity: tuple[float, float] = (0.0, 0.0)
    goals: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _pair(self.center, "center"))
        object.__setattr__(self, "radius", _number(self.radius, "radius"))
        object.__setattr__(self, "velocity", _pair(self.velocity, "velocity"))
        if self.radius <= 0.0:
            raise ValueError(f"radius: expected a positive radius, got {self.radius}")
        if not isinstance(self.known, (bool, np.bool_)):
            raise ValueError(f"known: expected true or false, got {self.known!r}")
        object.__setattr__(self, "known", bool(self.known))
        object.__setattr__(self, "goals", _points(self.goals, "goals"))
        if self.goals and not self.moving:
            raise ValueError("velocity: expected a non-zero velocity (the walking speed) for an "
                             "obstacle with goals, got [0.0, 0.0]")

    @property
    def moving(self) -> bool:
        """Whether the obstacle has a non-zero velocity."""
        return self.velocity != (0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form; default-valued optional keys are left out."""
        data: dict[str, Any] = {"center": list(self.center), "radius": self.radius}
        if not self.known:
            data["known"] = False
        if self.moving:
            data["velocity"] = list(self.velocity)
        if self.goals:
            data["goals"] = [list(goal) for goal in self.goals]
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "obstacle") -> Obstacle:
        """Build from the JSON form; errors name the field, e.g. ``obstacles[3].radius``."""
        if not isinstance(data, Mapping):
            raise ValueError(f"{where}: expected an object, got {type(data).__name__}")
        unknown = set(data) - _OBSTACLE_KEYS
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: "
                             f"{sorted(_OBSTACLE_KEYS)}")
        for key in ("center", "radius"):
            if key not in data:
                raise ValueError(f"{where}.{key}: missing required key")
        try:
            return cls(center=data["center"], radius=data["radius"],
                       known=data.get("known", True), velocity=data.get("velocity", (0.0, 0.0)),
                       goals=data.get("goals", ()))
        except ValueError as error:
            raise ValueError(f"{where}.{error}") from None


def _noise_key(value: Any, kind: type, parse: Any) -> Any:
    """A scenario's noise key checked: None, a preset name (kept), or the model (a dict
    becomes one, so the scenario stays hashable); errors name ``sensor_noise`` or
    ``actuation_noise``."""
    if value is None or isinstance(value, kind):
        return value
    parse(value)  # raises naming the key and the problem
    if isinstance(value, str):
        return value
    return kind(**value)


@dataclass(frozen=True)
class Scenario:
    """One episode's world: a ``size[0]`` x ``size[1]`` rectangle with its corner at the origin.

    Validated on construction: sizes and radii positive, every side at most
    ``MAX_WORLD_SIDE``, at most ``MAX_OBSTACLES`` obstacles, every number finite, start and goal
    clear of every wall and every obstacle (at t = 0) by more than the robot's radius.

    :param max_steps: the episode's step limit, or None (default) for the rule of
        :meth:`max_episode_steps`.
    :param kinematics: the robot this scenario is meant for, ``"holonomic"`` or ``"diff"``, or
        None (default: the env's, holonomic unless told); an env's ``kinematics`` kwarg
        overrides it.
    :param start_heading: the diff robot's initial heading [rad], or None (default: toward the
        goal); the holonomic robot has no heading and ignores it.
    :param sensor_noise: the lidar noise of this scenario's episodes: a preset name (kept as
        the name, for the JSON), a :class:`iapf_gym.noise.SensorNoise` or its dict (stored as
        one), or None (default: exact); an env's ``sensor_noise`` kwarg overrides it.
    :param actuation_noise: likewise the command's perturbation
        (:class:`iapf_gym.noise.ActuationNoise`).
    """

    name: str
    size: tuple[float, float]
    robot_radius: float
    start: tuple[float, float]
    goal: tuple[float, float]
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE
    crowd: CrowdParams | None = None
    max_steps: int | None = None
    kinematics: str | None = None
    start_heading: float | None = None
    sensor_noise: str | SensorNoise | None = None
    actuation_noise: str | ActuationNoise | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ValueError(f"name: expected a string, got {type(self.name).__name__}")
        set_ = object.__setattr__
        set_(self, "size", _pair(self.size, "size"))
        set_(self, "robot_radius", _number(self.robot_radius, "robot_radius"))
        set_(self, "start", _pair(self.start, "start"))
        set_(self, "goal", _pair(self.goal, "goal"))
        set_(self, "goal_tolerance", _number(self.goal_tolerance, "goal_tolerance"))
        if isinstance(self.obstacles, (str, bytes, Mapping)) or not isinstance(
                self.obstacles, (Sequence, np.ndarray)):
            raise ValueError(f"obstacles: expected a list, got {type(self.obstacles).__name__}")
        for index, obstacle in enumerate(self.obstacles):
            if not isinstance(obstacle, Obstacle):
                raise ValueError(f"obstacles[{index}]: expected an Obstacle, got "
                                 f"{type(obstacle).__name__}")
        set_(self, "obstacles", tuple(self.obstacles))
        _check_obstacle_count(len(self.obstacles))
        if self.max_steps is not None:
            set_(self, "max_steps", _count(self.max_steps, "max_steps"))
            if self.max_steps > MAX_STEPS:
                raise ValueError(f"max_steps: expected at most MAX_STEPS={MAX_STEPS}, got "
                                 f"{self.max_steps}")
        if self.kinematics is not None and (not isinstance(self.kinematics, str)
                                            or self.kinematics not in SCENARIO_KINEMATICS):
            raise ValueError(f"kinematics: expected one of {list(SCENARIO_KINEMATICS)} or None, "
                             f"got {self.kinematics!r}")
        if self.start_heading is not None:
            set_(self, "start_heading", _number(self.start_heading, "start_heading"))
        set_(self, "sensor_noise", _noise_key(self.sensor_noise, SensorNoise,
                                              parse_sensor_noise))
        set_(self, "actuation_noise", _noise_key(self.actuation_noise, ActuationNoise,
                                                 parse_actuation_noise))
        if self.crowd is not None and not isinstance(self.crowd, CrowdParams):
            raise ValueError(f"crowd: expected CrowdParams or None, got "
                             f"{type(self.crowd).__name__}")

        width, height = self.size
        if width <= 0.0 or height <= 0.0:
            raise ValueError(f"size: expected positive width and height, got {list(self.size)}")
        if width > MAX_WORLD_SIDE or height > MAX_WORLD_SIDE:
            raise ValueError(f"size: expected each side at most MAX_WORLD_SIDE={MAX_WORLD_SIDE} "
                             f"m, got {list(self.size)}")
        if self.robot_radius <= 0.0:
            raise ValueError(f"robot_radius: expected a positive radius, got {self.robot_radius}")
        if self.goal_tolerance <= 0.0:
            raise ValueError(f"goal_tolerance: expected a positive distance, got "
                             f"{self.goal_tolerance}")
        for index, obstacle in enumerate(self.obstacles):
            x, y = obstacle.center
            outside = math.hypot(max(-x, 0.0, x - width), max(-y, 0.0, y - height))
            if outside > obstacle.radius:
                raise ValueError(
                    f"obstacles[{index}].center: expected an obstacle reaching into the {width} "
                    f"x {height} world (centre at most its radius {obstacle.radius} outside), "
                    f"got {[x, y]}")
        radius = self.robot_radius
        # touching is a collision: a gap of 0 (or one the physics rounds to 0) is refused
        inner = radius + CLEARANCE_TOLERANCE
        for point_name in ("start", "goal"):
            x, y = getattr(self, point_name)
            if not (inner < x < width - inner and inner < y < height - inner):
                raise ValueError(
                    f"{point_name}: expected a point more than robot_radius={radius} (plus "
                    f"CLEARANCE_TOLERANCE={CLEARANCE_TOLERANCE} m) inside the {width} x "
                    f"{height} world (clear of every wall), got {[x, y]}")
            for index, obstacle in enumerate(self.obstacles):
                gap = math.dist((x, y), obstacle.center) - obstacle.radius - radius
                if gap <= CLEARANCE_TOLERANCE:
                    raise ValueError(
                        f"{point_name}: expected a point clear of every obstacle by the robot "
                        f"radius plus CLEARANCE_TOLERANCE={CLEARANCE_TOLERANCE} m, got {[x, y]} "
                        f"inside obstacles[{index}] (gap {gap:.3g} m)")
        for index, obstacle in enumerate(self.obstacles):
            r = obstacle.radius
            for number, (x, y) in enumerate(obstacle.goals):
                if not (r <= x <= width - r and r <= y <= height - r):
                    raise ValueError(
                        f"obstacles[{index}].goals[{number}]: expected a point at least the "
                        f"radius {r} inside the {width} x {height} world, got {[x, y]}")

    # -- views -------------------------------------------------------------------------------
    def obstacle_array(self, *, known: bool | None = None, moving: bool | None = None
                       ) -> np.ndarray:
        """Obstacles as a float array (K, 3) of x, y, radius at t = 0, optionally filtered."""
        rows = [(*o.center, o.radius) for o in self.obstacles
                if (known is None or o.known == known) and (moving is None or o.moving == moving)]
        return np.array(rows, dtype=np.float64).reshape(-1, 3)

    def known_static_obstacles(self) -> np.ndarray:
        """The prior map: static obstacles with ``known`` true, as (K, 3) x, y, radius."""
        return self.obstacle_array(known=True, moving=False)

    # -- JSON --------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The public JSON form (see the module docstring); ``crowd`` and ``max_steps`` only
        when set."""
        data: dict[str, Any] = {
            "name": self.name,
            "size": list(self.size),
            "robot_radius": self.robot_radius,
            "start": list(self.start),
            "goal": list(self.goal),
            "goal_tolerance": self.goal_tolerance,
            "obstacles": [obstacle.to_dict() for obstacle in self.obstacles],
        }
        if self.crowd is not None:
            data["crowd"] = self.crowd.to_dict()
        if self.max_steps is not None:
            data["max_steps"] = self.max_steps
        if self.kinematics is not None:
            data["kinematics"] = self.kinematics
        if self.start_heading is not None:
            data["start_heading"] = self.start_heading
        for name in ("sensor_noise", "actuation_noise"):
            value = getattr(self, name)
            if value is not None:
                data[name] = value if isinstance(value, str) else value.to_dict()
        return data

    # -- episode limit -----------------------------------------------------------------------
    def max_episode_steps(self, max_speed: float, dt: float) -> int:
        """The episode's step limit: ``max_steps`` when the scenario sets it, else the rule
        ``max(MIN_EPISODE_STEPS, ceil(EPISODE_DISTANCE_FACTOR * |goal - start| / (max_speed *
        dt)))``: at least 1,000 steps, and time for 3 times the straight start-goal line at top
        speed (1,000 steps for every paper-sized 25 m x 20 m scenario at 1 m/s and 0.1 s).

        :param max_speed: the robot's top speed [m/s].
        :param dt: the control step [s].
        """
        if self.max_steps is not None:
            return self.max_steps
        for name, value in (("max_speed", max_speed), ("dt", dt)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
        distance = math.dist(self.start, self.goal)
        return max(MIN_EPISODE_STEPS,
                   math.ceil(EPISODE_DISTANCE_FACTOR * distance / (max_speed * dt)))

    def to_json(self, indent: int | None = 2) -> str:
        """Serialise to JSON text; ``Scenario.from_json(s.to_json()) == s`` exactly."""
        return json.dumps(self.to_dict(), indent=indent)

    def save(self, path: str | Path) -> None:
        """Write the JSON form to ``path``."""
        Path(path).write_text(self.to_json() + "\n", encoding="utf-8")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Build and validate from the JSON form; ``ValueError`` names the offending field."""
        if not isinstance(data, Mapping):
            raise ValueError(f"scenario: expected a JSON object, got {type(data).__name__}")
        unknown = set(data) - _SCENARIO_KEYS
        if unknown:
            raise ValueError(f"scenario: unknown key(s) {sorted(unknown)}; allowed: "
                             f"{sorted(_SCENARIO_KEYS)}")
        missing = _REQUIRED_SCENARIO_KEYS - set(data)
        if missing:
            raise ValueError(f"scenario: missing required key(s) {sorted(missing)}")
        raw_obstacles = data["obstacles"]
        if isinstance(raw_obstacles, (str, bytes, Mapping)) or not isinstance(
                raw_obstacles, Sequence):
            raise ValueError(f"obstacles: expected a list, got {type(raw_obstacles).__name__}")
        _check_obstacle_count(len(raw_obstacles))  # before building any of them
        obstacles = tuple(Obstacle.from_dict(item, where=f"obstacles[{index}]")
                          for index, item in enumerate(raw_obstacles))
        crowd = CrowdParams.from_dict(data["crowd"]) if "crowd" in data else None
        return cls(name=data["name"], size=data["size"], robot_radius=data["robot_radius"],
                   start=data["start"], goal=data["goal"], obstacles=obstacles,
                   goal_tolerance=data.get("goal_tolerance", DEFAULT_GOAL_TOLERANCE),
                   crowd=crowd,
                   max_steps=_count(data["max_steps"], "max_steps") if "max_steps" in data
                   else None,
                   kinematics=data.get("kinematics"),
                   start_heading=_number(data["start_heading"], "start_heading")
                   if "start_heading" in data else None,
                   sensor_noise=data.get("sensor_noise"),
                   actuation_noise=data.get("actuation_noise"))

    @classmethod
    def from_json(cls, text: str) -> Scenario:
        """Parse JSON text; malformed JSON is a ``ValueError`` too (nesting too deep for the
        parser, or an integer of more digits than Python converts, included)."""
        try:
            data = json.loads(text)
        except RecursionError:
            raise ValueError("scenario: malformed JSON (nested too deeply)") from None
        except ValueError as error:  # JSONDecodeError, or an integer beyond 4,300 digits
            raise ValueError(f"scenario: malformed JSON ({error})") from None
        return cls.from_dict(data)

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read a scenario JSON file (any name); a missing file is ``FileNotFoundError``, a
        file over ``MAX_FILE_BYTES`` and invalid content a ``ValueError`` naming the file."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"scenario file not found: {path}")
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ValueError(f"{path}: expected a scenario file of at most MAX_FILE_BYTES="
                             f"{MAX_FILE_BYTES} bytes, got {size} bytes")
        try:
            return cls.from_json(path.read_text(encoding="utf-8"))
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None
