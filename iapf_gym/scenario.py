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
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_GOAL_TOLERANCE = 0.3  # [m]

_SCENARIO_KEYS = {"name", "size", "robot_radius", "start", "goal", "goal_tolerance", "obstacles"}
_REQUIRED_SCENARIO_KEYS = _SCENARIO_KEYS - {"goal_tolerance"}
_OBSTACLE_KEYS = {"center", "radius", "known", "velocity"}


def _number(value: Any, field_name: str) -> float:
    """Return ``value`` as a finite float, or raise ``ValueError`` naming the field."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{field_name}: expected a number, got {type(value).__name__} {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{field_name}: expected a finite number, got {number}")
    return number


def _pair(value: Any, field_name: str) -> tuple[float, float]:
    """Return ``value`` as a pair of finite floats, or raise ``ValueError`` naming the field."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ValueError(f"{field_name}: expected a pair [x, y], got {value!r}")
    if len(value) != 2:
        raise ValueError(f"{field_name}: expected a pair [x, y], got {len(value)} values")
    return (_number(value[0], f"{field_name}[0]"), _number(value[1], f"{field_name}[1]"))


@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle.

    :param center: centre at t = 0 [m].
    :param radius: radius [m], > 0.
    :param known: whether the obstacle is on the robot's prior map.
    :param velocity: constant velocity [m/s]; non-zero makes it a moving obstacle that
        reflects off the world's walls.
    """

    center: tuple[float, float]
    radius: float
    known: bool = True
    velocity: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _pair(self.center, "center"))
        object.__setattr__(self, "radius", _number(self.radius, "radius"))
        object.__setattr__(self, "velocity", _pair(self.velocity, "velocity"))
        if self.radius <= 0.0:
            raise ValueError(f"radius: expected a positive radius, got {self.radius}")
        if not isinstance(self.known, (bool, np.bool_)):
            raise ValueError(f"known: expected true or false, got {self.known!r}")
        object.__setattr__(self, "known", bool(self.known))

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
                       known=data.get("known", True), velocity=data.get("velocity", (0.0, 0.0)))
        except ValueError as error:
            raise ValueError(f"{where}.{error}") from None


@dataclass(frozen=True)
class Scenario:
    """One episode's world: a ``size[0]`` x ``size[1]`` rectangle with its corner at the origin.

    Validated on construction: sizes and radii positive, every number finite, start and goal
    inside the world and clear of every obstacle (at t = 0) by the robot's radius.
    """

    name: str
    size: tuple[float, float]
    robot_radius: float
    start: tuple[float, float]
    goal: tuple[float, float]
    obstacles: tuple[Obstacle, ...] = field(default_factory=tuple)
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE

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

        width, height = self.size
        if width <= 0.0 or height <= 0.0:
            raise ValueError(f"size: expected positive width and height, got {list(self.size)}")
        if self.robot_radius <= 0.0:
            raise ValueError(f"robot_radius: expected a positive radius, got {self.robot_radius}")
        if self.goal_tolerance <= 0.0:
            raise ValueError(f"goal_tolerance: expected a positive distance, got "
                             f"{self.goal_tolerance}")
        radius = self.robot_radius
        for point_name in ("start", "goal"):
            x, y = getattr(self, point_name)
            if not (radius <= x <= width - radius and radius <= y <= height - radius):
                raise ValueError(
                    f"{point_name}: expected a point at least robot_radius={radius} inside the "
                    f"{width} x {height} world, got {[x, y]}")
            for index, obstacle in enumerate(self.obstacles):
                gap = math.dist((x, y), obstacle.center) - obstacle.radius - radius
                if gap <= 0.0:
                    raise ValueError(
                        f"{point_name}: expected a point clear of every obstacle by the robot "
                        f"radius, got {[x, y]} inside obstacles[{index}] (gap {gap:.3f} m)")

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
        """The public JSON form (see the module docstring)."""
        return {
            "name": self.name,
            "size": list(self.size),
            "robot_radius": self.robot_radius,
            "start": list(self.start),
            "goal": list(self.goal),
            "goal_tolerance": self.goal_tolerance,
            "obstacles": [obstacle.to_dict() for obstacle in self.obstacles],
        }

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
        obstacles = tuple(Obstacle.from_dict(item, where=f"obstacles[{index}]")
                          for index, item in enumerate(raw_obstacles))
        return cls(name=data["name"], size=data["size"], robot_radius=data["robot_radius"],
                   start=data["start"], goal=data["goal"], obstacles=obstacles,
                   goal_tolerance=data.get("goal_tolerance", DEFAULT_GOAL_TOLERANCE))

    @classmethod
    def from_json(cls, text: str) -> Scenario:
        """Parse JSON text; malformed JSON is a ``ValueError`` too."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"scenario: malformed JSON ({error})") from None
        return cls.from_dict(data)

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read a scenario JSON file; a missing file is ``FileNotFoundError``."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"scenario file not found: {path}")
        try:
            return cls.from_json(path.read_text(encoding="utf-8"))
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None
