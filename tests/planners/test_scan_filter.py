"""The scan filter (agents/planners/scan_filter.py): confirm, hold, margin, and nothing at all
on exact sensing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.planners.scan_filter import ScanFilter, ScanFilterParams, SensorModel

BEAMS = 32
MAX_RANGE = 5.0
SPACING = 2.0 * math.pi / BEAMS
ANGLES = np.arange(BEAMS) * SPACING
DIRECTIONS = np.column_stack((np.cos(ANGLES), np.sin(ANGLES)))
ORIGIN = np.array((10.0, 10.0))


def _filter(model: SensorModel | None = None, **params: float) -> ScanFilter:
    return ScanFilter(model or SensorModel(dropout=0.01, spurious=0.003), MAX_RANGE, SPACING,
                      ScanFilterParams(**params))


def _open_scan() -> np.ndarray:
    return np.full(BEAMS, MAX_RANGE)


def _wall_scan() -> np.ndarray:
    """Beams 6-10 see a surface 1 m away (a wall seen face-on: neighbouring returns close)."""
    ranges = _open_scan()
    ranges[6:11] = 1.0
    return ranges


def test_sensor_model_from_info() -> None:
    assert SensorModel.from_info({}) is None
    assert SensorModel.from_info({"sensor_noise": None}) is None
    assert SensorModel.from_info({"sensor_noise": {"range_std": 0.0, "dropout": 0.0,
                                                   "spurious": 0.0}}) is None
    model = SensorModel.from_info({"sensor_noise": {"range_std": 0.03, "dropout": 0.01,
                                                    "spurious": 0.003, "angle_std": 0.0}})
    assert model == SensorModel(0.03, 0.01, 0.003)
    with pytest.raises(ValueError, match="sensor_noise"):
        SensorModel.from_info({"sensor_noise": "realistic"})
    with pytest.raises(ValueError, match="dropout"):
        SensorModel(dropout=1.0)


def test_a_lone_return_counts_only_when_the_next_scan_confirms_it() -> None:
    scan_filter = _filter()
    ranges = _open_scan()
    ranges[3] = 0.4  # one beam, nothing beside it, never seen before: a ghost
    out = scan_filter.filter(ORIGIN, ranges, DIRECTIONS)
    np.testing.assert_array_equal(out, _open_scan())
    assert scan_filter.rejected[3] and scan_filter.rejected.sum() == 1
    # the same return a scan later (an obstacle first seen by one beam) is confirmed
    out = scan_filter.filter(ORIGIN, ranges, DIRECTIONS)
    assert out[3] == 0.4 and not scan_filter.rejected.any()


def test_neighbouring_beams_confirm_a_surface_at_once() -> None:
    out = _filter().filter(ORIGIN, _wall_scan(), DIRECTIONS)
    np.testing.assert_array_equal(out, _wall_scan())


def test_a_ghost_in_front_of_a_known_surface_is_dropped_and_the_surface_kept() -> None:
    scan_filter = _filter()
    scan_filter.filter(ORIGIN, _wall_scan(), DIRECTIONS)
    ghost = _wall_scan()
    ghost[8] = 0.3  # spurious: shorter than the truth (1 m)
    out = scan_filter.filter(ORIGIN, ghost, DIRECTIONS)
    assert out[8] == pytest.approx(1.0)  # the beam keeps its last return
    assert scan_filter.rejected[8] and scan_filter.held[8]


def test_a_dropout_keeps_the_last_return_for_a_few_scans_then_lets_go() -> None:
    scan_filter = _filter(SensorModel(dropout=0.05))
    assert scan_filter.hold_steps == 3  # ceil(log 1e-3 / log 0.05)
    scan_filter.filter(ORIGIN, _wall_scan(), DIRECTIONS)
    dropped = _wall_scan()
    dropped[8] = MAX_RANGE
    moved = ORIGIN + np.array((0.0, 0.1))  # the robot moved 0.1 m toward the wall's side
    for _ in range(scan_filter.hold_steps):
        out = scan_filter.filter(moved, dropped, DIRECTIONS)
        point = ORIGIN + DIRECTIONS[8]  # the world point last seen
        assert out[8] == pytest.approx(float(np.hypot(*(point - moved))))
        assert scan_filter.held[8] and not scan_filter.rejected[8]
    out = scan_filter.filter(moved, dropped, DIRECTIONS)  # the surface has really gone
    assert out[8] == MAX_RANGE and not scan_filter.held.any()


def test_the_margin_grows_with_the_range_noise() -> None:
    scan_filter = _filter(SensorModel(range_std=0.05))
    out = scan_filter.filter(ORIGIN, _wall_scan(), DIRECTIONS)
    np.testing.assert_allclose(out[6:11], 1.0 - 0.05)
    assert scan_filter.distance == pytest.approx(0.25 + 3 * 0.05)


def test_a_mover_is_followed_from_scan_to_scan() -> None:
    """An object moving 0.2 m per scan (2 m/s) stays confirmed on a single beam."""
    scan_filter = _filter()
    for step in range(5):
        ranges = _open_scan()
        ranges[0] = 3.0 - 0.2 * step
        out = scan_filter.filter(ORIGIN, ranges, DIRECTIONS)
        if step:
            assert out[0] == pytest.approx(3.0 - 0.2 * step)


def test_same_scans_same_output() -> None:
    rng = np.random.default_rng(0)
    scans = [np.where(rng.random(BEAMS) < 0.5, rng.uniform(0.2, 5.0, BEAMS), MAX_RANGE)
             for _ in range(20)]
    runs = []
    for _ in range(2):
        scan_filter = _filter(SensorModel(0.05, 0.1, 0.02))
        runs.append(np.stack([scan_filter.filter(ORIGIN, s, DIRECTIONS) for s in scans]))
        scan_filter.reset()
        again = np.stack([scan_filter.filter(ORIGIN, s, DIRECTIONS) for s in scans])
        np.testing.assert_array_equal(again, runs[-1])
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_return_inside_the_robot_is_impossible_even_beside_a_near_surface() -> None:
    """A spurious range shorter than the robot's radius next to a surface 0.25 m away lands
    within the confirmation distance of the surface's own returns; it must still not count
    (found on a Trap episode: the safety filter swerved from such a ghost into an obstacle)."""
    model = SensorModel(range_std=0.03, dropout=0.01, spurious=0.003)
    near = _open_scan()
    near[6:11] = 0.25  # a surface 5 cm from the robot's edge
    ghost = near.copy()
    ghost[8] = 0.04  # inside the robot's disk
    with_radius = ScanFilter(model, MAX_RANGE, SPACING, robot_radius=0.2)
    without = ScanFilter(model, MAX_RANGE, SPACING)
    for scan_filter in (with_radius, without):
        scan_filter.filter(ORIGIN, near, DIRECTIONS)
    held = with_radius.filter(ORIGIN, ghost, DIRECTIONS)
    assert held[8] == pytest.approx(0.25 - with_radius.margin)  # the last return, held
    assert with_radius.rejected[8] and with_radius.held[8]
    assert without.filter(ORIGIN, ghost, DIRECTIONS)[8] < 0.1  # what it did before
    # a real return just inside the margin of noise still counts
    close = near.copy()
    close[8] = 0.2 - 2.0 * model.range_std
    assert with_radius.filter(ORIGIN, close, DIRECTIONS)[8] < 0.2
    with pytest.raises(ValueError, match="robot_radius"):
        ScanFilter(model, MAX_RANGE, SPACING, robot_radius=-1.0)
