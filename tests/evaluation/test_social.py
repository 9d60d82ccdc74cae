"""Social metrics and the BARN score on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.evaluation.social import (
    DISTANCE_CAP,
    SOCIAL_KEYS,
    TTC_HORIZON,
    barn_score,
    min_time_to_collision,
    path_irregularity,
    social_metrics,
)

DT = 0.1


def _line(start: tuple[float, float], velocity: tuple[float, float], steps: int) -> np.ndarray:
    t = np.arange(steps + 1)[:, None] * DT
    return np.asarray(start) + t * np.asarray(velocity)


def test_head_on_pair_has_the_hand_computed_metrics() -> None:
    # robot from x = 0 at 1 m/s, a mover of radius 0.3 from x = 10 at -1 m/s, both on y = 0:
    # surfaces 10 - 0.5 = 9.5 m apart closing at 2 m/s, so the time to collision is 4.75 s
    robot = _line((0.0, 0.0), (1.0, 0.0), 20)  # 2 s: they end 6 m apart, 5.5 m of gap
    mover = _line((10.0, 0.0), (-1.0, 0.0), 20)[:, None, :]
    metrics = social_metrics(robot, mover, [0.3], 0.2, DT, goal=(20.0, 0.0))
    assert list(metrics) == list(SOCIAL_KEYS)
    assert metrics["min_distance"] == pytest.approx(10.0 - 4.0 - 0.5)
    assert metrics["min_ttc_s"] == pytest.approx((10.0 - 0.5 - 2.0 * 2.0) / 2.0)  # at 2 s: 2.75
    assert metrics["discomfort_share"] == 0.0
    assert metrics["intimate_share"] == 0.0 and metrics["personal_share"] == 0.0
    assert metrics["path_irregularity"] == 0.0  # straight at the goal


def test_bands_count_the_share_of_samples() -> None:
    # a robot at rest; the mover (radius 0.3) passes at centre distances 3.0, 1.3, 1.0, 0.6,
    # 0.5, 0.4: surface gaps 2.5, 0.8, 0.5, 0.1, 0.0, -0.1 (robot radius 0.2), and robot-surface
    # to mover-centre 2.8, 1.1, 0.8, 0.4, 0.3, 0.2
    distances = np.array([3.0, 1.3, 1.0, 0.6, 0.5, 0.4])
    robot = np.zeros((6, 2))
    mover = np.column_stack((distances, np.zeros(6)))[:, None, :]
    metrics = social_metrics(robot, mover, [0.3], 0.2, DT, goal=(5.0, 5.0))
    assert metrics["min_distance"] == pytest.approx(-0.1)
    assert metrics["discomfort_share"] == pytest.approx(3 / 6)  # 0.1, 0.0, -0.1 < 0.25
    assert metrics["intimate_share"] == pytest.approx(3 / 6)  # 0.4, 0.3, 0.2 < 0.45
    assert metrics["personal_share"] == pytest.approx(2 / 6)  # 1.1, 0.8 in [0.45, 1.2)
    assert metrics["min_ttc_s"] == 0.0  # overlapping at the last sample
    assert metrics["path_irregularity"] == 0.0  # never moved


def test_the_nearest_mover_decides_each_sample() -> None:
    robot = np.zeros((2, 2))
    movers = np.array([[[1.0, 0.0], [5.0, 0.0]], [[5.0, 0.0], [0.6, 0.0]]])
    metrics = social_metrics(robot, movers, [0.3, 0.3], 0.2, DT, goal=(1.0, 1.0))
    assert metrics["min_distance"] == pytest.approx(0.6 - 0.5)
    assert metrics["intimate_share"] == pytest.approx(1 / 2)  # 0.4 at sample 1 only
    assert metrics["personal_share"] == pytest.approx(1 / 2)  # 0.8 at sample 0


def test_ttc_of_a_crossing_and_of_parallel_movers() -> None:
    # the mover crosses the robot's path: the robot at rest at the origin, the mover from
    # (-3, 0) at 1 m/s along x, reach 0.5 m: it touches at x = -0.5, after 2.5 s
    robot = np.zeros((3, 2))
    mover = _line((-3.0, 0.0), (1.0, 0.0), 2)[:, None, :]
    assert min_time_to_collision(robot, mover, [0.3], 0.2, DT) == pytest.approx(2.5 - 2 * DT)
    # a miss: the same mover 0.6 m off the line never comes within 0.5 m
    mover = _line((-3.0, 0.6), (1.0, 0.0), 2)[:, None, :]
    assert min_time_to_collision(robot, mover, [0.3], 0.2, DT) == TTC_HORIZON
    # side by side at the same velocity: never closer, so the cap
    robot = _line((0.0, 0.0), (1.0, 0.0), 5)
    mover = _line((0.0, 2.0), (1.0, 0.0), 5)[:, None, :]
    assert min_time_to_collision(robot, mover, [0.3], 0.2, DT) == TTC_HORIZON
    # receding: the mover is ahead of the robot and faster
    mover = _line((2.0, 0.0), (1.5, 0.0), 5)[:, None, :]
    assert min_time_to_collision(robot, mover, [0.3], 0.2, DT) == TTC_HORIZON
    # far away and closing slowly: beyond the horizon, capped
    mover = _line((100.0, 0.0), (-1.0, 0.0), 5)[:, None, :]
    assert min_time_to_collision(robot, mover, [0.3], 0.2, DT, horizon=5.0) == 5.0
    # a single sample has no velocity: the cap, or 0 when it overlaps
    assert min_time_to_collision(np.zeros((1, 2)), np.array([[[3.0, 0.0]]]), [0.3], 0.2,
                                 DT) == TTC_HORIZON
    assert min_time_to_collision(np.zeros((1, 2)), np.array([[[0.4, 0.0]]]), [0.3], 0.2,
                                 DT) == 0.0


def test_path_irregularity_is_socnavbenchs_angle_to_goal_sum_per_metre() -> None:
    # two steps of 1 m: the first along x with the goal at (1, 1) (45 degrees off), the second
    # from (1, 0) straight up to the goal (on course): (pi / 4 + 0) / 2 m
    robot = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    assert path_irregularity(robot, (1.0, 1.0)) == pytest.approx(math.pi / 4 / 2.0)
    # walking straight away from the goal: pi per step, 10 steps of 0.1 m
    away = _line((0.0, 0.0), (-1.0, 0.0), 10)
    assert path_irregularity(away, (5.0, 0.0)) == pytest.approx(10 * math.pi / 1.0)
    # steps below 1 mm carry no heading but their length counts
    jitter = np.array([[0.0, 0.0], [0.0, 0.0005], [1.0, 0.0005]])
    assert path_irregularity(jitter, (1.0, 0.0)) == pytest.approx(
        abs(math.atan2(-0.0005, 1.0)) / (1.0005), rel=1e-6)


def test_metrics_are_finite_when_nothing_is_near() -> None:
    robot = np.zeros((4, 2))
    mover = np.full((4, 1, 2), 5000.0)  # beyond the distance cap
    metrics = social_metrics(robot, mover, [0.3], 0.2, DT, goal=(1.0, 0.0))
    assert metrics["min_distance"] == DISTANCE_CAP
    assert all(math.isfinite(value) for value in metrics.values())


@pytest.mark.parametrize(("robot", "movers", "radii", "match"), [
    (np.zeros((3, 2)), np.zeros((2, 1, 2)), [0.3], r"movers: expected 3 samples"),
    (np.zeros((3, 2)), np.zeros((3, 2, 2)), [0.3], r"movers: expected shape \(T\+1, 1, 2\)"),
    (np.zeros((3, 2)), np.zeros((3, 0, 2)), [], r"radii: expected at least one mover"),
    (np.full((3, 2), np.nan), np.zeros((3, 1, 2)), [0.3], r"robot: expected finite"),
    (np.zeros((3, 2)), np.zeros((3, 1, 2)), [-0.3], r"radii: expected positive"),
])
def test_bad_inputs_are_refused(robot: np.ndarray, movers: np.ndarray, radii: list[float],
                                match: str) -> None:
    with pytest.raises(ValueError, match=match):
        social_metrics(robot, movers, radii, 0.2, DT, goal=(1.0, 0.0))


def test_barn_score_clips_the_actual_time_to_2x_and_8x_the_optimal() -> None:
    # reference 10 m at 1 m/s: optimal time 10 s
    assert barn_score(True, 10.0, 10.0, 1.0) == pytest.approx(10.0 / 20.0)  # faster than 2x
    assert barn_score(True, 25.0, 10.0, 1.0) == pytest.approx(10.0 / 25.0)
    assert barn_score(True, 80.0, 10.0, 1.0) == pytest.approx(10.0 / 80.0)
    assert barn_score(True, 500.0, 10.0, 1.0) == pytest.approx(10.0 / 80.0)  # slower than 8x
    assert barn_score(True, 25.0, 10.0, 2.0) == pytest.approx(5.0 / 25.0)  # BARN's 2 m/s Jackal
    assert barn_score(False, 25.0, 10.0, 1.0) == 0.0
    assert barn_score(True, 25.0, math.inf, 1.0) == 0.0  # no reference path
    assert barn_score(True, 10.0, 10.0, 1.0, clip=(4.0, 8.0)) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="max_speed"):
        barn_score(True, 10.0, 10.0, 0.0)
