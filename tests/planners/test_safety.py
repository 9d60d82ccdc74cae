"""IAPF's safety filter as a shield (:mod:`agents.planners.safety`): the same command as IAPF's
own filter on the same inputs, a clearance that does not drop below the filter's however hard
the robot is driven at a wall or a known obstacle, commands that need no filtering passed as
they are, and its parameters validated."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from agents.planners.global_layer import GlobalLayerParams, GlobalStep, LayeredPolicy
from agents.planners.iapf import IAPFParams, IAPFPolicy
from agents.planners.policy import EpisodeInfo, Perception
from agents.planners.safety import SafetyShield, ShieldParams
from agents.planners.tracking import TrackedObject
from tests.planners.helpers import run_episode

ROOM: dict[str, object] = {
    "name": "room", "size": [10.0, 6.0], "robot_radius": 0.2, "start": [7.0, 3.0],
    "goal": [1.0, 1.0], "obstacles": [{"center": [3.0, 4.5], "radius": 0.5}]}
# the env's 5 ms actuation delay (the previous command moves the robot for the first 5 ms of a
# step) lets the clearance dip below the filter's by 5 ms times the drop in approach speed
# between two steps: far below this on the slowing approaches here
DELAY_TOLERANCE = 1e-3  # [m]


def _room(start: tuple[float, float]) -> dict[str, object]:
    return {**ROOM, "start": list(start)}


def _clearances(positions: np.ndarray, scenario: dict[str, object]) -> np.ndarray:
    """Each position's clearance [m] to the walls and the (static) obstacles of ``scenario``."""
    width, height = scenario["size"]  # type: ignore[misc]
    radius = float(scenario["robot_radius"])  # type: ignore[arg-type]
    x, y = positions[:, 0], positions[:, 1]
    gaps = [x - radius, width - x - radius, y - radius, height - y - radius]
    for obstacle in scenario["obstacles"]:  # type: ignore[attr-defined]
        cx, cy = obstacle["center"]
        gaps.append(np.hypot(x - cx, y - cy) - obstacle["radius"] - radius)
    return np.min(gaps, axis=0)


class _ConstantCommand(LayeredPolicy):
    """The global layer (for its classification of the returns) and a constant command, through
    a shield or not."""

    def __init__(self, direction: tuple[float, float], shield: ShieldParams | None) -> None:
        super().__init__(GlobalLayerParams())
        self.direction = np.asarray(direction, dtype=np.float64)
        self.shield = None if shield is None else SafetyShield(shield)

    def _on_reset(self, episode: EpisodeInfo) -> None:
        super()._on_reset(episode)
        if self.shield is not None:
            self.shield.reset(episode)

    def _local_command(self, perception: Perception, step: GlobalStep) -> np.ndarray:
        assert self.episode is not None
        command = self.direction * self.episode.max_speed
        if self.shield is None:
            return command
        return self.shield.apply(perception.position, command, step, perception.ranges)


# -- the shield is IAPF's filter --------------------------------------------------------------
class _RecordingIAPF(IAPFPolicy):
    """IAPF that keeps what its filter was given and returned at the last step."""

    def _local_command(self, perception: Perception, step: GlobalStep) -> np.ndarray:
        self.seen = (perception.position.copy(), perception.ranges.copy(), step)
        return super()._local_command(perception, step)

    def filtered(self, position: np.ndarray, command: np.ndarray, points: np.ndarray,
                 unexplained: np.ndarray, objects: list[TrackedObject]) -> np.ndarray:
        result = super().filtered(position, command, points, unexplained, objects)
        self.call = (np.array(command, copy=True), np.array(result, copy=True))
        return result


@pytest.mark.parametrize(("seed", "time", "reach"), [
    (0, IAPFParams().safety_time, IAPFParams().safety_range),  # IAPF's own filter
    (1, 1.0, 2.0),  # a slower, farther-reaching one: active at most steps
])
def test_shield_gives_iapfs_filtered_command_on_the_same_inputs(seed: int, time: float,
                                                                reach: float) -> None:
    env = gym.make("IAPF-Nav-Dynamic-v0")
    observation, info = env.reset(seed=seed)
    iapf = _RecordingIAPF(IAPFParams(safety_time=time, safety_range=reach))
    iapf.reset(info)
    assert iapf.episode is not None
    params = ShieldParams(IAPFParams().safety_clearance, time, reach)
    # one shield on IAPF's own commands, one on a probe at full speed toward the nearest
    # return (IAPF's commands need filtering only now and then; the probe often does)
    shield, probe_shield = SafetyShield(params), SafetyShield(params)
    shield.reset(iapf.episode)
    probe_shield.reset(iapf.episode)
    filtered = probed = approaching = 0
    for _ in range(300):
        action, _ = iapf.predict(observation)
        position, ranges, step = iapf.seen
        command, expected = iapf.call
        mapper = iapf.mapper
        assert mapper is not None
        confirmed = mapper.confirmed(mapper.grid.spec.flat_of_points(step.points))
        np.testing.assert_array_equal(shield.apply(position, command, step, ranges, confirmed),
                                      expected)
        filtered += int(not np.array_equal(expected, command))
        nearest = int(np.argmin(ranges))
        probe = iapf.episode.max_speed * iapf.episode.beam_directions[nearest]
        probe_expected = iapf.filtered(position, probe, step.points, step.unexplained,
                                       iapf.objects)
        np.testing.assert_array_equal(
            probe_shield.apply(position, probe, step, ranges, confirmed), probe_expected)
        probed += int(not np.array_equal(probe_expected, probe))
        # the movers' approach speed enters the filter: the tracker must agree with IAPF's
        assert shield.tracker is not None
        for mine, theirs in zip(shield.tracker.objects, iapf.objects, strict=True):
            assert mine.beams == theirs.beams and mine.age == theirs.age
            np.testing.assert_array_equal(mine.velocity, theirs.velocity)
        approaching += sum(obj.age >= 1 and obj.radial_speed < -0.1 for obj in iapf.objects)
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert filtered + probed > 0 and approaching > 0
    env.close()


# -- the clearance it keeps -------------------------------------------------------------------
@pytest.mark.parametrize(("start", "direction", "params"), [
    ((7.0, 3.0), (1.0, 0.0), ShieldParams()),  # head-on into the right wall
    ((7.0, 3.0), (math.sqrt(0.5), math.sqrt(0.5)), ShieldParams()),  # into the corner
    ((3.0, 2.5), (0.0, 1.0), ShieldParams(clearance=0.1, time=0.5)),  # at the known circle
    ((7.0, 3.0), (-0.928, 0.371), ShieldParams()),  # glancing off the circle, then the wall
])
def test_full_speed_into_a_wall_or_known_obstacle_keeps_the_filters_clearance(
        start: tuple[float, float], direction: tuple[float, float],
        params: ShieldParams) -> None:
    scenario = _room(start)
    bare = run_episode(_ConstantCommand(direction, None), scenario=scenario, max_steps=80)
    assert bare.collision  # without the shield the command runs into it
    shielded = run_episode(_ConstantCommand(direction, params), scenario=scenario,
                           max_steps=80)
    assert not shielded.collision and shielded.steps == 80
    clearance = _clearances(shielded.positions, scenario)
    assert clearance.min() >= params.clearance - DELAY_TOLERANCE
    # not by stopping short: it closes in to the filter's clearance
    assert clearance.min() <= params.clearance + 0.02


def _episode(start: tuple[float, float]) -> tuple[EpisodeInfo, GlobalStep, np.ndarray]:
    """The room's episode and a scan with no unexplained return (only the map's geometry
    enters the filter)."""
    env = gym.make("IAPF-Nav-v0")
    _, info = env.reset(seed=0, options={"scenario": _room(start)})
    env.close()
    episode = EpisodeInfo.from_info(info)
    n = len(episode.lidar_angles)
    ranges = np.full(n, episode.lidar_max_range)
    step = GlobalStep(None, math.inf, np.asarray(start) + ranges[:, None]
                      * episode.beam_directions, np.zeros(n, dtype=bool),
                      np.empty(0, dtype=np.intp))
    return episode, step, ranges


def test_commands_that_need_no_filtering_pass_unchanged() -> None:
    # the middle of the room: walls and the known circle beyond the filter's range
    episode, step, ranges = _episode((5.5, 2.5))
    shield = SafetyShield()
    shield.reset(episode)
    position = np.array([5.5, 2.5])
    for angle in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False):
        command = episode.max_speed * np.array([math.cos(angle), math.sin(angle)])
        np.testing.assert_array_equal(shield.apply(position, command, step, ranges), command)
    # 0.2 m from the left wall: away from it or along it passes, toward it is cut to the bound
    episode, step, ranges = _episode((0.4, 3.0))
    shield.reset(episode)
    position = np.array([0.4, 3.0])
    for command in ([1.0, 0.0], [0.6, 0.8], [0.0, -1.0], [-0.5, 0.0]):
        np.testing.assert_array_equal(shield.apply(position, np.array(command), step, ranges),
                                      command)
    p = ShieldParams()
    bound = (0.4 - 0.2 - p.clearance) / p.time  # (rho - clearance) / time [m/s]
    np.testing.assert_allclose(shield.apply(position, np.array([-0.9, 0.3]), step, ranges),
                               [-bound, 0.3], atol=1e-12)


def test_apply_before_reset_is_a_clear_error() -> None:
    _, step, ranges = _episode((5.5, 2.5))
    with pytest.raises(RuntimeError, match="apply: expected reset\\(episode\\) first"):
        SafetyShield().apply(np.array([5.5, 2.5]), np.zeros(2), step, ranges)


# -- parameters -------------------------------------------------------------------------------
def test_default_parameters_are_iapfs() -> None:
    iapf = IAPFParams()
    assert ShieldParams() == ShieldParams(iapf.safety_clearance, iapf.safety_time,
                                          iapf.safety_range)
    assert ShieldParams(clearance=0.0).clearance == 0.0  # no margin is a valid choice


@pytest.mark.parametrize(("field", "value"), [
    ("clearance", -0.01), ("clearance", math.inf), ("clearance", True),
    ("time", 0.0), ("time", -1.0), ("time", math.nan), ("time", True),
    ("range", 0.0), ("range", math.nan), ("range", "1.0"), ("range", None),
])
def test_bad_shield_parameters_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"shield {field}: expected a finite number"):
        ShieldParams(**{field: value})  # type: ignore[arg-type]
