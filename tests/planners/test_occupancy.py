"""The cost grid: geometry, the cost function, the sensed layer, line of sight."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from agents.planners.occupancy import (
    MAX_CELLS,
    CostModel,
    GridSpec,
    OccupancyGrid,
    clearance_below,
    clearance_field,
    disk_offsets,
    inflated_circles,
    known_cost,
)

PAPER = GridSpec((25.0, 20.0), 0.1)
MODEL = CostModel()


def _centres(spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    xs = (np.arange(spec.columns) + 0.5) * spec.resolution
    ys = (np.arange(spec.rows) + 0.5) * spec.resolution
    return np.meshgrid(xs, ys)


def test_paper_grid_is_250_by_200() -> None:
    assert PAPER.shape == (200, 250)
    assert PAPER.padded_columns == 252


def test_a_resolution_that_does_not_divide_the_world_adds_a_cell() -> None:
    spec = GridSpec((25.0, 20.0), 0.3)
    assert spec.shape == (67, 84)  # 20 / 0.3 = 66.7, 25 / 0.3 = 83.3
    grid = OccupancyGrid(spec, np.empty((0, 3)), 0.2)
    # the last column reaches past the wall: lethal
    assert grid.blocked_grid()[:, -1].all()


@pytest.mark.parametrize(("size", "resolution", "message"), [
    ((25.0, 20.0), 0.0, "expected a positive cell side"),
    ((25.0, -1.0), 0.1, "expected a positive finite"),
    ((25.0, math.nan), 0.1, "expected a positive finite"),
])
def test_bad_geometry_is_an_error_that_says_what_was_expected(
        size: tuple[float, float], resolution: float, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        GridSpec(size, resolution)


def test_large_worlds_get_a_coarser_grid_within_the_cell_cap() -> None:
    assert GridSpec.for_world((25.0, 20.0)).resolution == pytest.approx(0.1)
    large = GridSpec.for_world((100.0, 100.0))
    assert large.resolution == pytest.approx(0.2) and large.cells <= MAX_CELLS
    huge = GridSpec.for_world((1000.0, 1000.0))
    assert huge.cells <= MAX_CELLS
    assert huge.resolution / 0.1 == pytest.approx(round(huge.resolution / 0.1))
    # the grid of a 1,000 m world fits in a few tens of MB
    grid = OccupancyGrid(huge, np.array([[500.0, 500.0, 2.0]]), 0.2)
    assert grid.cost.nbytes < 8 * 1.1 * MAX_CELLS


def test_a_grid_over_the_cell_cap_is_refused_up_front() -> None:
    spec = GridSpec((1000.0, 1000.0), 0.1)  # 10^8 cells: refused before anything is allocated
    with pytest.raises(ValueError, match=r"expected at most 300000 cells, got 10000 x 10000"):
        OccupancyGrid(spec, np.empty((0, 3)), 0.2)


def test_flat_indices_and_centres_round_trip() -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(0.0, (25.0, 20.0), size=(1000, 2))
    flat = PAPER.flat_of_points(points)
    centres = PAPER.centres_of_flat(flat)
    assert np.all(np.abs(centres - points) <= PAPER.resolution / 2 + 1e-12)
    assert all(PAPER.flat_of(point) == cell for point, cell in zip(points, flat, strict=True))
    # points on or beyond the border are clipped into the grid
    edge = PAPER.flat_of_points(np.array([[25.0, 20.0], [-1.0, -1.0]]))
    assert np.allclose(PAPER.centres_of_flat(edge), [[24.95, 19.95], [0.05, 0.05]])


def test_inflation_matches_the_definition() -> None:
    rng = np.random.default_rng(1)
    circles = np.column_stack((rng.uniform(0, 25, 30), rng.uniform(0, 20, 30),
                               rng.uniform(0.2, 1.0, 30)))
    inflation = 0.35
    blocked = inflated_circles(PAPER, circles, inflation)
    x, y = _centres(PAPER)
    expected = (x <= inflation) | (x >= 25.0 - inflation) | (y <= inflation) | (
        y >= 20.0 - inflation)
    for cx, cy, radius in circles:
        expected |= np.hypot(x - cx, y - cy) <= radius + inflation
    assert np.array_equal(blocked, expected)


def test_the_cost_factor_decays_from_contact_to_one() -> None:
    tolerance, distance = MODEL.lethal_tolerance, MODEL.inflation_distance
    assert float(MODEL.factor(tolerance)) == pytest.approx(1.0 + MODEL.inflation_gain)
    assert float(MODEL.factor(0.0)) == pytest.approx(1.0 + MODEL.inflation_gain)
    assert float(MODEL.factor(tolerance + distance)) == pytest.approx(1.0)
    assert float(MODEL.factor(5.0)) == 1.0
    samples = MODEL.factor(np.linspace(tolerance, tolerance + distance, 200))
    assert np.all(np.diff(samples) < 0.0)  # strictly decreasing: always worth more room
    # continuous at the end of the inflation
    assert float(MODEL.factor(tolerance + distance - 1e-6)) == pytest.approx(1.0, abs=1e-4)


def test_known_cells_are_lethal_exactly_where_no_sample_of_the_cell_is_clear() -> None:
    rng = np.random.default_rng(2)
    circles = np.column_stack((rng.uniform(0, 25, 30), rng.uniform(0, 20, 30),
                               rng.uniform(0.2, 1.0, 30)))
    grid = OccupancyGrid(PAPER, circles, 0.2)
    lethal = grid.blocked_grid()
    # brute force: the clearance at the 3 x 3 sample points of every cell, every circle
    k = 3
    xs = (np.arange(PAPER.columns * k) + 0.5) * (0.1 / k)
    ys = (np.arange(PAPER.rows * k) + 0.5) * (0.1 / k)
    x, y = np.meshgrid(xs, ys)
    rho = np.minimum.reduce([x, 25.0 - x, y, 20.0 - y]) - 0.2
    for cx, cy, radius in circles:
        rho = np.minimum(rho, np.hypot(x - cx, y - cy) - radius - 0.2)
    best = rho.reshape(PAPER.rows, k, PAPER.columns, k).max(axis=(1, 3))
    assert np.array_equal(lethal, best < MODEL.lethal_tolerance)
    # elsewhere the cost is the factor of the centre's clearance
    cx, cy = _centres(PAPER)
    centre = np.minimum.reduce([cx, 25.0 - cx, cy, 20.0 - cy]) - 0.2
    for ox, oy, radius in circles:
        centre = np.minimum(centre, np.hypot(cx - ox, cy - oy) - radius - 0.2)
    cost = grid.cost_grid()
    assert np.allclose(cost[~lethal], MODEL.factor(centre[~lethal]))


def _connected(free: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether two cells are joined by 8-connected free cells without corner cutting."""
    rows, columns = free.shape
    seen = np.zeros_like(free)
    queue = deque([a])
    seen[a] = True
    while queue:
        row, column = queue.popleft()
        if (row, column) == b:
            return True
        for d_row in (-1, 0, 1):
            for d_column in (-1, 0, 1):
                r, c = row + d_row, column + d_column
                if not (0 <= r < rows and 0 <= c < columns) or seen[r, c] or not free[r, c]:
                    continue
                if d_row and d_column and not (free[row + d_row, column]
                                               and free[row, column + d_column]):
                    continue
                seen[r, c] = True
                queue.append((r, c))
    return False


def _gap_scenario(gap: float, angle: float, shift: np.ndarray) -> np.ndarray:
    """A wall of touching circles (radius 0.5 m) across the world through (12.5, 10) at
    ``angle``, with one gap of ``gap`` [m] between two surfaces."""
    direction = np.array((math.cos(angle), math.sin(angle)))
    centre = np.array((12.5, 10.0)) + shift
    offsets = 0.5 + gap / 2.0 + np.arange(0, 30) * 0.999
    centres = np.vstack([centre + o * direction for o in offsets]
                        + [centre - o * direction for o in offsets])
    return np.column_stack((centres, np.full(len(centres), 0.5)))


@pytest.mark.parametrize("case", range(12))
def test_a_half_metre_gap_stays_open_and_a_narrower_than_robot_gap_is_closed(case: int) -> None:
    """The cost map's promise: lethal only where the robot would touch. A 0.5 m gap leaves the
    0.4 m robot 0.05 m a side, less than a cell; it stays open whatever the wall's angle and
    the gap's place on the grid. A 0.38 m gap is closed."""
    rng = np.random.default_rng(case)
    angle = rng.uniform(0.0, math.pi)
    shift = rng.uniform(-0.05, 0.05, 2)
    across = np.array((-math.sin(angle), math.cos(angle)))
    centre = np.array((12.5, 10.0)) + shift
    a = PAPER.cell_of(centre + 2.0 * across)
    b = PAPER.cell_of(centre - 2.0 * across)
    # the wall crosses the whole window around the gap: joined in it means through the gap
    r0, r1, c0, c1 = 70, 131, 95, 156
    a, b = (a[0] - r0, a[1] - c0), (b[0] - r0, b[1] - c0)
    open_grid = OccupancyGrid(PAPER, _gap_scenario(0.5, angle, shift), 0.2)
    assert _connected(~open_grid.blocked_grid()[r0:r1, c0:c1], a, b)
    closed_grid = OccupancyGrid(PAPER, _gap_scenario(0.38, angle, shift), 0.2)
    assert not _connected(~closed_grid.blocked_grid()[r0:r1, c0:c1], a, b)


def test_grid_padding_is_lethal_and_known_layer_is_read_only() -> None:
    grid = OccupancyGrid(PAPER, np.empty((0, 3)), 0.2)
    padded = grid.blocked.reshape(PAPER.rows + 2, PAPER.padded_columns)
    assert padded[0].all() and padded[-1].all() and padded[:, 0].all() and padded[:, -1].all()
    with pytest.raises(ValueError):
        grid.known_blocked[0] = False
    with pytest.raises(ValueError):
        grid.known_cost[0] = 1.0


def test_sensed_points_are_lethal_where_the_robot_would_touch_them_and_removable() -> None:
    known = np.array([[5.0, 5.0, 0.5]])
    grid = OccupancyGrid(PAPER, known, 0.2)
    before_cost = grid.cost.copy()
    before = grid.blocked.copy()
    points = np.array([[12.03, 10.07], [12.03, 10.08], [18.0, 3.0]])
    added = grid.add_sensed(points)
    assert added.size == 2  # two points in one cell: the cell keeps the first
    assert grid.add_sensed(points).size == 0
    assert np.allclose(np.sort(grid.sensed_points, axis=0), [[12.03, 3.0], [18.0, 10.07]])
    # brute force: a cell is lethal when each of its 3 x 3 samples is within the robot radius
    # plus the tolerance of a point (or lethal by the known layer)
    k = 3
    xs = (np.arange(PAPER.columns * k) + 0.5) * (0.1 / k)
    ys = (np.arange(PAPER.rows * k) + 0.5) * (0.1 / k)
    x, y = np.meshgrid(xs, ys)
    covered = np.zeros_like(x, dtype=bool)
    for px, py in points[[0, 2]]:
        covered |= np.hypot(x - px, y - py) < grid.inflation
    by_points = covered.reshape(PAPER.rows, k, PAPER.columns, k).all(axis=(1, 3))
    expected = before.reshape(PAPER.rows + 2, -1)[1:-1, 1:-1] | by_points
    assert np.array_equal(grid.blocked_grid(), expected)
    assert by_points.sum() >= 9  # a 0.44 m disk holds a few whole cells
    # the inflation around them never costs less than the cost function says
    cx, cy = _centres(PAPER)
    cost = grid.cost_grid()
    for px, py in PAPER.centres_of_flat(added):
        distance = np.hypot(cx - px, cy - py)
        ring = (distance >= grid.inflation) & (distance <= 0.2 + MODEL.reach - 1e-9)
        assert np.all(cost[ring] >= MODEL.factor(distance[ring] - 0.2) - 1e-9)
        finite = cost[ring][np.isfinite(cost[ring])]
        assert finite.size > 100 and np.all(finite <= 1.0 + MODEL.inflation_gain)
    assert grid.sensed_grid().sum() == 2
    assert grid.remove_sensed(added[:1]) == 1
    assert grid.remove_sensed(added) == 1
    assert np.array_equal(grid.blocked, before)
    assert np.array_equal(grid.cost, before_cost)


def test_beams_that_pass_through_sensed_cells_clear_them() -> None:
    grid = OccupancyGrid(PAPER, np.empty((0, 3)), 0.2)
    grid.add_sensed(np.array([[12.05, 10.05], [10.05, 12.05]]))
    origin = np.array([10.05, 10.05])
    directions = np.array([[1.0, 0.0], [0.0, 1.0]])
    # the +x beam now sees 5 m (the obstacle went), the +y beam still hits at 2 m
    cleared = grid.clear_seen_through(origin, directions, np.array([5.0, 2.0]), 0.2)
    assert cleared == 1
    assert np.allclose(grid.sensed_centres, [[10.05, 12.05]])


def test_segment_free_segment_cost_and_nearest_free() -> None:
    grid = OccupancyGrid(PAPER, np.array([[10.0, 10.0, 0.5]]), 0.2)
    assert not grid.segment_free(np.array([8.0, 10.0]), np.array([12.0, 10.0]))
    assert grid.segment_free(np.array([8.0, 12.0]), np.array([12.0, 12.0]))
    assert grid.segment_cost(np.array([8.0, 10.0]), np.array([12.0, 10.0])) == math.inf
    # far from everything a segment costs its length; near an obstacle more
    assert grid.segment_cost(np.array([3.0, 3.0]), np.array([6.0, 7.0])) == pytest.approx(5.0)
    near = grid.segment_cost(np.array([8.0, 10.8]), np.array([12.0, 10.8]))
    assert 4.0 < near < 4.0 * (1.0 + MODEL.inflation_gain)
    cell = grid.nearest_free(np.array([10.0, 10.0]), 1.0)
    assert cell is not None
    distance = np.hypot(*(PAPER.centres_of_flat(np.array([cell]))[0] - 10.0))
    assert 0.68 <= distance <= 0.75  # the robot radius and the tolerance beyond the surface
    assert grid.nearest_free(np.array([10.0, 10.0]), 0.5) is None


def test_clearance_field_is_capped_at_its_reach() -> None:
    field = clearance_field(PAPER, np.array([[10.0, 10.0, 0.5]]), 0.2, 1.0)
    assert field.max() == pytest.approx(1.0)
    assert field.min() < 0.0  # inside the circle


def test_disk_offsets_cover_the_disk() -> None:
    offsets = disk_offsets(PAPER, 0.35)
    assert offsets.size == 37  # cells of a 0.35 m disk on a 0.1 m grid
    assert 0 in offsets


def test_bad_grid_arguments() -> None:
    with pytest.raises(ValueError, match="robot_radius: expected a positive radius"):
        OccupancyGrid(PAPER, np.empty((0, 3)), 0.0)
    with pytest.raises(ValueError, match=r"known_obstacles: expected shape \(K, 3\)"):
        OccupancyGrid(PAPER, np.zeros((2, 2)), 0.2)
    with pytest.raises(ValueError, match="decay_length: expected a positive distance"):
        CostModel(decay_length=-1.0)
    with pytest.raises(ValueError, match="max_cells: expected at least 4"):
        GridSpec.for_world((25.0, 20.0), 0.1, max_cells=1)


def _random_circles(rng: np.random.Generator, world: tuple[float, float]) -> np.ndarray:
    count = int(rng.integers(0, 40))
    return np.column_stack([rng.uniform(-2.0, world[0] + 2.0, count),
                            rng.uniform(-2.0, world[1] + 2.0, count),
                            rng.uniform(0.0, 2.0, count)])


def test_compiled_fields_give_the_numpy_numbers(monkeypatch: pytest.MonkeyPatch) -> None:
    """The numba kernels of the known layer (clearance field, the booleans below a threshold,
    hence the known cost and the lidar mapper's raster) give the numpy path's numbers bit for
    bit, on random worlds, resolutions and circles (walls crossed and boxes clipped)."""
    pytest.importorskip("numba")
    from agents.planners import occupancy

    rng = np.random.default_rng(7)
    cases = []
    for _ in range(25):
        world = (float(rng.uniform(3.0, 40.0)), float(rng.uniform(3.0, 40.0)))
        spec = GridSpec.for_world(world, float(rng.choice([0.05, 0.1, 0.25])))
        cases.append((spec, _random_circles(rng, world), float(rng.uniform(0.0, 0.5))))

    def outputs() -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for spec, circles, radius in cases:
            out.append(clearance_field(spec, circles, radius, 0.7, 3))
            out.append(clearance_field(spec, circles, radius, 0.7))
            out.append(clearance_below(spec, circles, radius, 0.2, 0.12, strict=True,
                                       subsamples=3))
            out.append(clearance_below(spec, circles, radius, 0.2, 0.2))  # reach == threshold
            out.append(inflated_circles(spec, circles, radius))
            out.extend(known_cost(spec, circles, radius + 0.05, MODEL))
        return out

    assert occupancy._kernel() is not None
    compiled = outputs()
    monkeypatch.setattr(occupancy, "_kernel", lambda: None)
    pure = outputs()
    assert len(compiled) == len(pure)
    for a, b in zip(compiled, pure, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()
