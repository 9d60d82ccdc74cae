"""The scenario schema: JSON round trips, and validation errors that name the field."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

from iapf_gym import Obstacle, Scenario

EXAMPLE: dict[str, Any] = {
    "name": "u-trap",
    "size": [25.0, 20.0],
    "robot_radius": 0.2,
    "start": [2.0, 10.0],
    "goal": [22.0, 10.0],
    "goal_tolerance": 0.3,
    "obstacles": [
        {"center": [12.0, 10.0], "radius": 0.5},
        {"center": [15.0, 4.0], "radius": 0.5, "known": False},
        {"center": [8.0, 15.0], "radius": 0.5, "velocity": [0.0, -0.4]},
    ],
}


def test_the_issue_example_loads_with_its_meaning() -> None:
    scenario = Scenario.from_dict(EXAMPLE)
    assert scenario.size == (25.0, 20.0)
    assert [o.known for o in scenario.obstacles] == [True, False, True]
    assert [o.moving for o in scenario.obstacles] == [False, False, True]
    assert scenario.obstacles[2].velocity == (0.0, -0.4)
    assert scenario.known_static_obstacles().tolist() == [[12.0, 10.0, 0.5]]


def test_json_round_trips_exactly(tmp_path: Path) -> None:
    scenario = Scenario.from_dict(EXAMPLE)
    assert Scenario.from_json(scenario.to_json()) == scenario
    assert scenario.to_dict() == EXAMPLE
    path = tmp_path / "s.json"
    scenario.save(path)
    assert Scenario.load(path) == scenario
    assert json.loads(path.read_text()) == EXAMPLE


def test_goal_tolerance_is_optional() -> None:
    data = copy.deepcopy(EXAMPLE)
    del data["goal_tolerance"]
    assert Scenario.from_dict(data).goal_tolerance == 0.3


def _edit(path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    data = copy.deepcopy(EXAMPLE)
    target: Any = data
    for key in path[:-1]:
        target = target[key]
    if value is _DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


_DELETE = object()

BAD = [
    (("size",), [0.0, 20.0], "size"),
    (("size",), [25.0, -1.0], "size"),
    (("size",), [25.0], "size"),
    (("robot_radius",), 0.0, "robot_radius"),
    (("robot_radius",), "0.2", "robot_radius"),
    (("robot_radius",), math.nan, "robot_radius"),
    (("goal_tolerance",), -0.1, "goal_tolerance"),
    (("start",), [-1.0, 10.0], "start"),
    (("start",), [2.0, math.inf], "start"),
    (("goal",), [24.95, 10.0], "goal"),
    (("goal",), [12.3, 10.0], "goal"),  # inside obstacle 0 (robot radius included)
    (("goal",), [12.0, 10.69], "goal"),  # 0.69 < 0.5 + 0.2 from obstacle 0's centre
    (("name",), 3, "name"),
    (("obstacles",), {"center": [1, 1]}, "obstacles"),
    (("obstacles", 0, "radius"), -0.5, "obstacles[0].radius"),
    (("obstacles", 1, "known"), "no", "obstacles[1].known"),
    (("obstacles", 2, "velocity"), [0.0, math.nan], "obstacles[2].velocity"),
    (("obstacles", 0, "center"), [1.0, 2.0, 3.0], "obstacles[0].center"),
    (("obstacles", 0, "colour"), "red", "colour"),
    (("obstacles", 0, "radius"), _DELETE, "obstacles[0].radius"),
    (("colour",), "red", "colour"),
    (("start",), _DELETE, "start"),
]


@pytest.mark.parametrize(("path", "value", "named"), BAD)
def test_invalid_scenarios_raise_value_error_naming_the_field(
        path: tuple[Any, ...], value: Any, named: str) -> None:
    with pytest.raises(ValueError, match=named.replace("[", r"\[").replace("]", r"\]")):
        Scenario.from_dict(_edit(path, value))


def test_malformed_json_and_missing_files() -> None:
    with pytest.raises(ValueError, match="malformed JSON"):
        Scenario.from_json("{not json")
    with pytest.raises(FileNotFoundError, match="not found"):
        Scenario.load("/nonexistent/scenario.json")


def test_obstacle_accepts_exactly_the_schema() -> None:
    obstacle = Obstacle.from_dict({"center": [1, 2], "radius": 1})
    assert obstacle == Obstacle(center=(1.0, 2.0), radius=1.0)
    assert obstacle.to_dict() == {"center": [1.0, 2.0], "radius": 1.0}
