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


# -- hostile input (issue 8) ------------------------------------------------------------------
def _save_text(tmp_path: Path, text: str, name: str = "hostile.json") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_json_number_too_large_for_a_float_is_a_value_error_naming_the_file(
        tmp_path: Path) -> None:
    text = json.dumps(EXAMPLE).replace('"robot_radius": 0.2', '"robot_radius": 1' + "0" * 400)
    path = _save_text(tmp_path, text)
    with pytest.raises(ValueError, match=r"hostile\.json: robot_radius: expected a finite"):
        Scenario.load(path)
    with pytest.raises(ValueError, match="robot_radius"):
        Scenario.from_dict({**EXAMPLE, "robot_radius": 10**400})
    huge = json.dumps(EXAMPLE).replace('"robot_radius": 0.2', '"robot_radius": 1' + "0" * 5000)
    with pytest.raises(ValueError, match=r"hostile\.json: scenario: malformed JSON"):
        Scenario.load(_save_text(tmp_path, huge))


def test_deeply_nested_json_is_a_value_error_naming_the_file(tmp_path: Path) -> None:
    path = _save_text(tmp_path, '{"name": ' + "[" * 200_000 + "]" * 200_000 + "}")
    with pytest.raises(ValueError, match=r"hostile\.json: scenario: malformed JSON \(nested"):
        Scenario.load(path)


def test_a_scenario_file_over_16_mib_is_refused_before_it_is_read(tmp_path: Path) -> None:
    path = _save_text(tmp_path, json.dumps(EXAMPLE) + " " * (16 * 2**20))
    with pytest.raises(ValueError, match=r"hostile\.json: expected a scenario file of at most"):
        Scenario.load(path)


def test_a_scenario_file_loads_whatever_its_name(tmp_path: Path) -> None:
    path = _save_text(tmp_path, json.dumps(EXAMPLE), name="map.txt")
    assert Scenario.load(path) == Scenario.from_dict(EXAMPLE)


def test_the_world_size_limit_is_1000_m_a_side() -> None:
    big = {**EXAMPLE, "size": [1000.0, 1000.0]}
    assert Scenario.from_dict(big).size == (1000.0, 1000.0)
    for size in ([1000.5, 20.0], [25.0, 1e6]):
        with pytest.raises(ValueError, match=r"size: expected each side at most .*1000"):
            Scenario.from_dict({**EXAMPLE, "size": size})


def test_more_than_10000_obstacles_are_refused_before_any_is_built() -> None:
    many = {**EXAMPLE, "obstacles": [{"center": "not even checked"}] * 10_001}
    with pytest.raises(ValueError, match=r"obstacles: expected at most .*10000 obstacles, got "
                                         r"10001"):
        Scenario.from_dict(many)
    obstacles = tuple(Obstacle(center=(1.0 + (i % 100) * 0.05, 15.0 + (i // 100) * 0.04),
                               radius=0.01) for i in range(10_001))
    with pytest.raises(ValueError, match="at most"):
        Scenario(name="many", size=(25.0, 20.0), robot_radius=0.2, start=(2.0, 2.0),
                 goal=(20.0, 2.0), obstacles=obstacles)
    assert len(Scenario(name="many", size=(25.0, 20.0), robot_radius=0.2, start=(2.0, 2.0),
                        goal=(20.0, 2.0), obstacles=obstacles[:10_000]).obstacles) == 10_000


@pytest.mark.parametrize("point", ["start", "goal"])
def test_touching_is_refused_for_walls_and_obstacles_alike(point: str) -> None:
    """One rule: a gap of exactly 0 is a collision, whether to a wall or to an obstacle."""
    radius = 0.25  # binary-exact numbers, so that each gap below is exactly what it says
    base = {**EXAMPLE, "robot_radius": radius, "start": [2.0, 2.0], "goal": [22.0, 18.0],
            "obstacles": [{"center": [10.0, 10.0], "radius": 0.5}]}
    touching_wall = {**base, point: [radius, 6.0]}
    touching_top_wall = {**base, point: [6.0, 20.0 - radius]}
    touching_obstacle = {**base, point: [10.0 - 0.5 - radius, 10.0]}
    for data, named in ((touching_wall, "clear of every wall"),
                        (touching_top_wall, "clear of every wall"),
                        (touching_obstacle, "clear of every obstacle")):
        with pytest.raises(ValueError, match=f"{point}: expected a point .*{named}"):
            Scenario.from_dict(data)
    clear = 2.0**-29  # just above CLEARANCE_TOLERANCE (1e-9 m)
    Scenario.from_dict({**base, point: [radius + clear, 6.0]})
    Scenario.from_dict({**base, point: [10.0 - 0.5 - radius - clear, 10.0]})


@pytest.mark.parametrize("point", ["start", "goal"])
def test_a_gap_within_the_clearance_tolerance_is_refused(point: str) -> None:
    """A gap of 2e-16 m (or anything up to CLEARANCE_TOLERANCE, 1e-9 m) is contact, not room:
    it used to pass and collide on the first step."""
    from iapf_gym.scenario import CLEARANCE_TOLERANCE

    assert CLEARANCE_TOLERANCE == 1e-9
    radius = 0.25
    base = {**EXAMPLE, "robot_radius": radius, "start": [2.0, 2.0], "goal": [22.0, 18.0],
            "obstacles": [{"center": [10.0, 10.0], "radius": 0.5}]}
    for tiny in (2e-16, 2.0**-40, 2.0**-31):
        near_obstacle = {**base, point: [10.0 - 0.5 - radius - tiny, 10.0]}
        near_wall = {**base, point: [radius + tiny, 6.0]}
        with pytest.raises(ValueError, match=rf"{point}: .*CLEARANCE_TOLERANCE.*obstacles\[0\]"):
            Scenario.from_dict(near_obstacle)
        with pytest.raises(ValueError, match=rf"{point}: .*clear of every wall"):
            Scenario.from_dict(near_wall)


@pytest.mark.parametrize("center", [[1e155, 10.0], [-30.0, 10.0], [12.0, -1e300], [27.0, 23.0]])
def test_an_obstacle_outside_the_world_is_refused_by_index(center: list[float]) -> None:
    """An obstacle that does not reach into the world (its centre more than its radius outside;
    at 1e155 m the single env's lidar gave NaN) is refused in one line naming it."""
    data = {**EXAMPLE, "obstacles": [{"center": [5.0, 5.0], "radius": 0.5},
                                     {"center": center, "radius": 2.0}]}
    with pytest.raises(ValueError, match=r"^obstacles\[1\]\.center: expected an obstacle "
                                         r"reaching into the 25.0 x 20.0 world") as error:
        Scenario.from_dict(data)
    assert "\n" not in str(error.value)
    # a disk across a wall, or touching it from outside, still counts as in the world
    Scenario.from_dict({**EXAMPLE, "obstacles": [{"center": [-1.5, 5.0], "radius": 2.0},
                                                 {"center": [27.0, 10.0], "radius": 2.0}]})


@pytest.mark.parametrize("steps", [2**63, 2**64, 10**9 + 1])
def test_max_steps_is_bounded_in_the_schema(steps: int) -> None:
    from iapf_gym.scenario import MAX_STEPS

    with pytest.raises(ValueError, match=f"max_steps: expected at most MAX_STEPS={MAX_STEPS}"):
        Scenario.from_dict({**EXAMPLE, "max_steps": steps})
    assert Scenario.from_dict({**EXAMPLE, "max_steps": MAX_STEPS}).max_steps == MAX_STEPS


@pytest.mark.parametrize(("key", "value"), [
    ("max_neighbors", 2**64), ("max_neighbors", 10_001), ("neighbor_dist", 1e300),
    ("neighbor_dist", 2001.0), ("time_horizon", 1e39), ("time_horizon_obst", 1e39),
    ("goal_radius", 1e6)])
def test_orca_parameters_are_bounded_in_the_schema(key: str, value: float) -> None:
    """Each ORCA parameter has a documented range (CROWD_LIMITS): max_neighbors 2**64 used to
    pass the schema and fail inside pyrvo."""
    from iapf_gym.scenario import CROWD_LIMITS

    with pytest.raises(ValueError, match=rf"^crowd\.{key}: expected .* \(CROWD_LIMITS\)"):
        Scenario.from_dict({**EXAMPLE, "crowd": {key: value}})
    high = CROWD_LIMITS[key][1]
    accepted = Scenario.from_dict({**EXAMPLE, "crowd": {key: high}})
    assert accepted.crowd is not None and getattr(accepted.crowd, key) == high


def test_numpy_scalars_are_accepted_in_every_field() -> None:
    import numpy as np

    scenario = Scenario.from_dict({
        **EXAMPLE, "size": np.array([25.0, 20.0], dtype=np.float32),
        "robot_radius": np.float32(0.25), "start": [np.int64(2), np.float64(10.0)],
        "goal_tolerance": np.float16(0.5), "max_steps": np.int32(1200),
        "obstacles": [{"center": np.array([12, 10]), "radius": np.float32(0.5),
                       "known": np.bool_(False)}]})
    assert scenario.robot_radius == 0.25 and type(scenario.robot_radius) is float
    assert scenario.start == (2.0, 10.0) and scenario.max_steps == 1200
    assert scenario.obstacles[0].known is False
    with pytest.raises(ValueError, match="robot_radius"):
        Scenario.from_dict({**EXAMPLE, "robot_radius": np.bool_(True)})
