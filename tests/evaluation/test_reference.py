"""The exact shortest path (agents.evaluation.reference) against analytic cases, a fine-grid
search and the previous dense implementation (tests/evaluation/reference_oracle.py), and its
memory on large maps."""

from __future__ import annotations

import itertools
import time
import tracemalloc

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from agents.evaluation import reference
from agents.evaluation.reference import reference_length, reference_path
from tests.evaluation import reference_oracle

EMPTY = np.zeros((0, 3))

# 16-connected grid moves: (1, 0), (1, 1), (2, 1) and their symmetries.
GRID_MOVES = [
    (dx, dy)
    for dx in range(-2, 3)
    for dy in range(-2, 3)
    if (dx, dy) != (0, 0) and np.gcd(abs(dx), abs(dy)) == 1
]
# A 16-connected grid path over-estimates a straight line by at most 1 / cos(atan(1/2) / 2) - 1.
GRID_EXCESS = 1.0 / np.cos(0.5 * np.arctan(0.5)) - 1.0  # 0.0275


def grid_path(
    start: np.ndarray,
    goal: np.ndarray,
    circles: np.ndarray,
    robot_radius: float,
    world_size: tuple[float, float],
    cell: float,
    margin: float,
) -> tuple[float, np.ndarray]:
    """Shortest 16-connected grid path whose vertices and edge midpoints keep ``margin`` clear:
    its length and its vertices (empty if none).

    The margin exceeds the worst sagitta of an edge, so every grid path is collision-free for the
    true obstacles: the exact length can never exceed it.
    """
    nx = round(world_size[0] / cell) + 1
    ny = round(world_size[1] / cell) + 1
    xs, ys = np.meshgrid(np.arange(nx) * cell, np.arange(ny) * cell, indexing="ij")

    def free(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        lo = robot_radius + margin
        ok = (x >= lo) & (x <= world_size[0] - lo) & (y >= lo) & (y <= world_size[1] - lo)
        for cx, cy, r in circles:
            ok &= np.hypot(x - cx, y - cy) >= r + robot_radius + margin
        return ok

    node_free = free(xs, ys)
    index = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, weights = [], [], []
    for dx, dy in GRID_MOVES:
        sx = slice(max(0, -dx), nx - max(0, dx))
        sy = slice(max(0, -dy), ny - max(0, dy))
        tx = slice(max(0, dx), nx - max(0, -dx))
        ty = slice(max(0, dy), ny - max(0, -dy))
        ok = node_free[sx, sy] & node_free[tx, ty]
        ok &= free(xs[sx, sy] + 0.5 * dx * cell, ys[sx, sy] + 0.5 * dy * cell)
        rows.append(index[sx, sy][ok])
        cols.append(index[tx, ty][ok])
        weights.append(np.full(int(ok.sum()), np.hypot(dx, dy) * cell))
    graph = csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(nx * ny, nx * ny),
    )
    source = index[round(start[0] / cell), round(start[1] / cell)]
    target = index[round(goal[0] / cell), round(goal[1] / cell)]
    dist, pred = dijkstra(graph, indices=source, return_predecessors=True)
    if not np.isfinite(dist[target]):
        return float("inf"), np.zeros((0, 2))
    chain = [target]
    while chain[-1] != source:
        chain.append(pred[chain[-1]])
    flat = np.array(chain[::-1])
    return float(dist[target]), np.column_stack([xs.ravel()[flat], ys.ravel()[flat]])


def clear_from(points: np.ndarray, end: np.ndarray, circles: np.ndarray,
               robot_radius: float) -> np.ndarray:
    """For each of ``points``, whether the segment to ``end`` stays outside every inflated disk."""
    direction = end - points  # (N, 2)
    length_sq = np.maximum(np.einsum("ij,ij->i", direction, direction), 1e-300)
    offset = circles[None, :, :2] - points[:, None, :]  # (N, M, 2)
    t = np.clip(np.einsum("nmk,nk->nm", offset, direction) / length_sq[:, None], 0.0, 1.0)
    gap = offset - t[..., None] * direction[:, None, :]
    return np.all(np.hypot(gap[..., 0], gap[..., 1]) >= circles[None, :, 2] + robot_radius, axis=1)


def string_pulled(points: np.ndarray, circles: np.ndarray, robot_radius: float) -> float:
    """Shortest path through the grid path's vertices with straight, collision-free shortcuts
    between any two of them (a dynamic programme over the vertices in path order)."""
    best = np.full(len(points), np.inf)
    best[0] = 0.0
    for j in range(1, len(points)):
        visible = clear_from(points[:j], points[j], circles, robot_radius)
        hops = best[:j] + np.hypot(*(points[j] - points[:j]).T)
        best[j] = hops[visible].min() if visible.any() else np.inf
    return float(best[-1])


def random_map(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 6 x 5 m map with 8 disks; start and goal on the 0.025 m grid, clear of every disk."""
    rng = np.random.default_rng(seed)
    circles = np.column_stack(
        [rng.uniform(0.0, 6.0, 8), rng.uniform(0.0, 5.0, 8), rng.uniform(0.2, 0.7, 8)]
    )
    start, goal = np.array([0.5, 0.5]), np.array([5.5, 4.5])
    clear = np.ones(len(circles), dtype=bool)
    for point in (start, goal):
        clear &= np.hypot(*(circles[:, :2] - point).T) > circles[:, 2] + 0.3
    return start, goal, circles[clear]


def test_no_obstacles_is_euclidean() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        start, goal = rng.uniform(0.2, 9.8, 2), rng.uniform(0.2, 9.8, 2)
        length = reference_length(start, goal, EMPTY, 0.2, (10.0, 10.0))
        assert length == pytest.approx(np.hypot(*(goal - start)), rel=1e-12)


def test_same_start_and_goal_is_zero() -> None:
    assert reference_length([3.0, 3.0], [3.0, 3.0], [[5.0, 5.0, 1.0]], 0.2, (10, 10)) == 0.0


def tangent_arc_tangent(distance: float, radius: float) -> float:
    """Start and goal at ``distance`` either side of a disk's centre, on a line through it."""
    tangent = np.sqrt(distance**2 - radius**2)
    return 2.0 * tangent + radius * (np.pi - 2.0 * np.arccos(radius / distance))


@pytest.mark.parametrize(("distance", "radius", "robot_radius"), [(3.0, 1.0, 0.2), (2.0, 1.5, 0.3)])
def test_single_blocking_circle_is_tangent_arc_tangent(
    distance: float, radius: float, robot_radius: float
) -> None:
    circles = [[5.0, 5.0, radius]]
    start, goal = [5.0 - distance, 5.0], [5.0 + distance, 5.0]
    expected = tangent_arc_tangent(distance, radius + robot_radius)
    assert reference_length(start, goal, circles, robot_radius, (10, 10)) == pytest.approx(
        expected, rel=1e-12
    )


def test_start_on_the_inflated_boundary() -> None:
    # The start touches the inflated disk: the path is an arc then a tangent.
    circles = [[5.0, 5.0, 0.8]]
    start, goal = [3.8, 5.0], [8.0, 5.0]  # 1.2 m = 0.8 + 0.4 from the centre
    inflated, distance = 1.2, 3.0
    arc = inflated * (np.pi - np.arccos(inflated / distance))
    expected = np.sqrt(distance**2 - inflated**2) + arc
    assert reference_length(start, goal, circles, 0.4, (10, 10)) == pytest.approx(expected)


def test_a_wall_of_disks_makes_the_goal_unreachable() -> None:
    circles = [[5.0, y, 0.5] for y in np.arange(0.0, 10.5, 0.8)]
    assert reference_length([1.0, 5.0], [9.0, 5.0], circles, 0.2, (10, 10)) == float("inf")
    assert reference_path([1.0, 5.0], [9.0, 5.0], circles, 0.2, (10, 10)).points.shape == (0, 2)


def test_a_disk_closing_the_gap_to_the_wall_forces_the_long_way() -> None:
    # The disk's inflated boundary crosses the bottom wall line: the path must pass above it.
    circles = [[5.0, 0.6, 0.6]]
    length = reference_length([1.0, 0.3], [9.0, 0.3], circles, 0.2, (10, 10))
    inflated, to_start = 0.8, np.array([-4.0, -0.3])
    distance = np.hypot(*to_start)
    # Upper tangent point seen from the centre; the goal's is its mirror image about x = 5.
    touch = np.arctan2(to_start[1], to_start[0]) % (2 * np.pi) - np.arccos(inflated / distance)
    expected = 2 * np.sqrt(distance**2 - inflated**2) + inflated * (2 * touch - np.pi)
    assert length == pytest.approx(expected, rel=1e-12)
    through_the_gap = reference_length([1.0, 0.3], [9.0, 0.3], [[5.0, 0.6, 0.05]], 0.2, (10, 10))
    assert through_the_gap == pytest.approx(8.0)


def test_overlapping_disks_act_as_their_union() -> None:
    # Two overlapping disks on the start-goal line: the path hugs the outer arcs of the union.
    circles = np.array([[4.5, 5.0, 0.8], [5.5, 5.0, 0.8]])
    path = reference_path([1.0, 5.0], [9.0, 5.0], circles, 0.2, (10, 10), arc_step=0.005)
    assert_path_is_clear(path.points, circles, 0.2, (10, 10), arc_step=0.005)
    polyline = np.sum(np.hypot(*np.diff(path.points, axis=0).T))
    assert polyline == pytest.approx(path.length, rel=1e-4)
    # The bound from the hull of the union: tangents to both disks plus the straight top edge.
    assert path.length > 8.0


def assert_path_is_clear(
    points: np.ndarray,
    circles: np.ndarray,
    robot_radius: float,
    size: tuple[float, float],
    arc_step: float,
) -> None:
    """Every point of the polyline is clear, up to the sagitta of the chords sampling each arc."""
    sagitta = arc_step**2 / (8.0 * (circles[:, 2].min() + robot_radius))
    dense = np.concatenate(
        [np.linspace(a, b, 20, endpoint=False) for a, b in itertools.pairwise(points)]
    )
    for cx, cy, r in circles:
        clearance = np.hypot(dense[:, 0] - cx, dense[:, 1] - cy) - r - robot_radius
        assert clearance.min() > -sagitta - 1e-9
    assert dense.min() >= robot_radius - 1e-9
    assert np.all(dense.max(axis=0) <= np.asarray(size) - robot_radius + 1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_against_a_fine_grid(seed: int) -> None:
    start, goal, circles = random_map(seed)
    exact = reference_length(start, goal, circles, 0.2, (6.0, 5.0))
    grid, vertices = grid_path(start, goal, circles, 0.2, (6.0, 5.0), cell=0.025, margin=0.002)
    if not np.isfinite(exact):
        assert not np.isfinite(grid)
        return
    # Every grid path is feasible, so it can never beat the exact optimum...
    assert exact <= grid + 1e-9
    # ...and the grid comes within its angular excess (plus the margin's detour) of it.
    assert grid <= exact * (1.0 + GRID_EXCESS) + 0.05
    # The grid path pulled taut is feasible too, and lands within 1% of the exact length.
    pulled = string_pulled(vertices, circles, 0.2)
    assert exact <= pulled + 1e-9
    assert pulled <= 1.01 * exact
    # The exact path itself is collision-free and as long as claimed: it is no underestimate.
    path = reference_path(start, goal, circles, 0.2, (6.0, 5.0), arc_step=0.01)
    assert_path_is_clear(path.points, circles, 0.2, (6.0, 5.0), arc_step=0.01)
    polyline = np.sum(np.hypot(*np.diff(path.points, axis=0).T))
    assert polyline == pytest.approx(exact, rel=1e-3)
    assert polyline <= exact + 1e-9


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"start": [5.0, 5.0]}, "expected start outside every obstacle"),
        ({"goal": [0.1, 5.0]}, "expected goal at least robot_radius from the walls"),
        ({"circles": [[1.0, 2.0]]}, "expected circles of shape"),
        ({"robot_radius": -1.0}, "expected robot_radius >= 0"),
        ({"start": [np.nan, 1.0]}, "expected start as 2 finite numbers"),
        ({"world_size": [0.0, 10.0]}, "expected a positive world_size"),
    ],
)
def test_bad_input_raises(kwargs: dict, message: str) -> None:
    arguments = {
        "start": [1.0, 1.0],
        "goal": [9.0, 9.0],
        "circles": [[5.0, 5.0, 1.0]],
        "robot_radius": 0.2,
        "world_size": [10.0, 10.0],
    } | kwargs
    with pytest.raises(ValueError, match=message):
        reference_length(**arguments)


def test_fast_enough_on_paper_sized_maps() -> None:
    rng = np.random.default_rng(7)
    circles = np.column_stack([rng.uniform(0, 25, 60), rng.uniform(0, 20, 60), np.full(60, 0.5)])
    start, goal = np.array([1.0, 1.0]), np.array([24.0, 19.0])
    keep = (np.hypot(*(circles[:, :2] - start).T) > 0.8) & (
        np.hypot(*(circles[:, :2] - goal).T) > 0.8
    )
    reference_length(start, goal, circles[keep], 0.2, (25.0, 20.0))
    began = time.perf_counter()
    for _ in range(5):
        reference_length(start, goal, circles[keep], 0.2, (25.0, 20.0))
    # 50 ms is the budget; allow slack for a busy CI machine.
    assert (time.perf_counter() - began) / 5 < 0.2


def clear_point(
    rng: np.random.Generator, circles: np.ndarray, robot_radius: float, size: np.ndarray
) -> np.ndarray | None:
    """A point at least robot_radius inside the world and outside every inflated disk."""
    for _ in range(2000):
        point = rng.uniform(robot_radius, size - robot_radius)
        if np.all(np.hypot(*(circles[:, :2] - point).T) >= circles[:, 2] + robot_radius):
            return point
    return None


def oracle_case(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """A random map with what makes the geometry hard: overlapping disks of mixed radii, disks
    across the walls, duplicated disks, on a grid for exact ties (every third map), and up to
    150 disks so that the culling and the chunked steps do the work."""
    rng = np.random.default_rng([seed, 17])
    size = rng.uniform(4.0, 35.0, 2)
    count = int(rng.integers(1, 150))
    robot_radius = float(rng.choice([0.0, 0.2, 0.45]))
    if seed % 3 == 0:
        size = np.round(size)
        centers = np.round(rng.uniform(0.0, size, (count, 2)) * 2.0) / 2.0
        radii = rng.choice([0.3, 0.5, 1.0], count)
    else:
        centers = rng.uniform(-0.5, size + 0.5, (count, 2))
        smallest = rng.uniform(0.05, 0.8)
        radii = rng.uniform(smallest, 3.0 * smallest, count)
    circles = np.column_stack([centers, radii])
    if seed % 4 == 1:
        circles = np.concatenate([circles, circles[: count // 3]])
    start = clear_point(rng, circles, robot_radius, size)
    goal = clear_point(rng, circles, robot_radius, size)
    if start is None or goal is None:  # a map with no free point: drop disks until there is
        circles = circles[: len(circles) // 4]
        start = clear_point(rng, circles, robot_radius, size)
        goal = clear_point(rng, circles, robot_radius, size)
    assert start is not None and goal is not None
    return start, goal, circles, robot_radius, size


@pytest.mark.parametrize("seed", range(40))
def test_same_length_as_the_dense_oracle(seed: int) -> None:
    case = oracle_case(seed)
    expected = reference_oracle.reference_length(*case)
    got = reference_length(*case)
    if np.isfinite(expected):
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)
    else:
        assert got == float("inf")


@pytest.mark.parametrize("seed", range(0, 40, 5))
def test_same_path_as_the_dense_oracle(seed: int) -> None:
    case = oracle_case(seed)
    expected = reference_oracle.reference_path(*case, arc_step=0.05)
    got = reference_path(*case, arc_step=0.05)
    assert got.points.shape == expected.points.shape
    np.testing.assert_allclose(got.points, expected.points, rtol=0, atol=1e-9)


def test_the_oracle_comparison_exercises_culling_and_shadows(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The comparison above must reach the code paths that large maps take: the grid march
    # (beyond the dense limit) and the near-neighbour shadows, each on many of its maps.
    marched, shadowed = set(), set()
    seed = -1
    test_samples = reference._DiskGrid._test_samples
    blocked = reference._Shadows.blocked

    def counting_samples(self: reference._DiskGrid, *args: object) -> None:
        marched.add(seed)
        test_samples(self, *args)  # type: ignore[arg-type]

    def counting_blocked(self: reference._Shadows, *args: object) -> np.ndarray:
        result = blocked(self, *args)  # type: ignore[arg-type]
        if result.any():
            shadowed.add(seed)
        return result

    monkeypatch.setattr(reference._DiskGrid, "_test_samples", counting_samples)
    monkeypatch.setattr(reference._Shadows, "blocked", counting_blocked)
    for seed in range(40):  # the wrappers read it
        reference_length(*oracle_case(seed))
    assert len(marched) >= 10
    assert len(shadowed) >= 20


def random_intervals(
    rng: np.random.Generator, owners: int, count: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    owner = rng.integers(0, owners, count)
    lower = rng.uniform(-2.0 * np.pi, 2.0 * np.pi, count)
    width = rng.uniform(1e-9, 2.0 * np.pi - 1e-6, count) * rng.choice([1.0, 0.01, 1e-6], count)
    return owner, lower, lower + width


@pytest.mark.parametrize("seed", range(5))
def test_angle_sets_answer_as_a_brute_force(seed: int) -> None:
    # The unions of open angle intervals, with their bin table, against the definition: an
    # angle is inside when it is strictly inside one interval, modulo a turn.
    rng = np.random.default_rng(seed)
    for _ in range(40):
        owners = int(rng.integers(1, 30))
        owner, lower, upper = random_intervals(rng, owners, int(rng.integers(1, 100)))
        sets = reference._AngleSets.build(owner, lower, upper, owners)
        ends = np.mod(np.concatenate([lower, upper]), 2.0 * np.pi)
        angles = np.concatenate([
            rng.uniform(0.0, 2.0 * np.pi, 2000),
            np.clip(ends + rng.choice([-1e-7, 1e-7], len(ends)), 0.0, 2.0 * np.pi),
            np.arange(reference._ANGLE_BINS + 1) * reference._BIN_WIDTH,  # bin edges
        ])
        query_owner = rng.integers(0, owners, len(angles))
        inside = np.zeros(len(angles), dtype=bool)
        ambiguous = np.zeros(len(angles), dtype=bool)
        for o, lo, hi in zip(owner, lower, upper, strict=True):
            offset = np.mod(angles - lo, 2.0 * np.pi)
            mine = query_owner == o
            inside |= mine & (offset > 0) & (offset < hi - lo)
            ambiguous |= mine & (
                (np.abs(offset) < 1e-10)
                | (np.abs(offset - 2.0 * np.pi) < 1e-10)
                | (np.abs(offset - (hi - lo)) < 1e-10)
            )
        got = sets.contains(query_owner, angles)
        assert np.array_equal(got[~ambiguous], inside[~ambiguous])


def dense_rays_clear(start: np.ndarray, end: np.ndarray, circles: np.ndarray) -> np.ndarray:
    return np.all(
        reference._pairs_clear(
            start[:, None], (end - start)[:, None], circles[None, :, :2], circles[None, :, 2]
        ),
        axis=1,
    )


@pytest.mark.parametrize("seed", range(4))
def test_shadows_prune_only_blocked_rays(seed: int) -> None:
    # Every tangent ray that the shadows discard, of the shortest length they apply to, cuts a
    # disk by the exact test; and they do discard many.
    rng = np.random.default_rng(seed)
    size = np.array([30.0, 25.0])
    count = 300
    circles = np.column_stack(
        [rng.uniform(0.0, 30.0, count), rng.uniform(0.0, 25.0, count),
         rng.uniform(0.1, 0.8, count)]
    )
    problem = reference._Problem(  # robot radius 0.2 m: inflated disks, shrunk world
        np.zeros(2), np.zeros(2), circles[:, :2], circles[:, 2] + 0.2, np.full(2, 0.2),
        size - 0.2,
    )
    shadows = reference._Shadows.build(problem)
    disks = rng.integers(0, count, 20000)
    angles = rng.uniform(0.0, 2.0 * np.pi, len(disks))
    sense = rng.integers(0, 2, len(disks)).astype(np.int8)
    blocked = shadows.blocked(disks, angles, sense)
    assert blocked.mean() > 0.5
    normal = np.column_stack([np.cos(angles), np.sin(angles)])
    along = np.column_stack([-normal[:, 1], normal[:, 0]]) * np.where(sense == 0, 1.0, -1.0)[
        :, None
    ]
    start = problem.centers[disks] + problem.radii[disks, None] * normal
    end = start + shadows.reach * along
    inflated = np.column_stack([problem.centers, problem.radii])
    assert not np.any(dense_rays_clear(start[blocked], end[blocked], inflated))


def uniform_map(
    size: tuple[float, float], count: int, radius: float, seed: int, min_gap: float = 0.0,
    max_gap: float = np.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``count`` disks of ``radius`` at uniform random centres; a clear start and goal between
    ``min_gap`` and ``max_gap`` apart."""
    rng = np.random.default_rng(seed)
    world = np.asarray(size)
    circles = np.column_stack(
        [rng.uniform(0.0, size[0], count), rng.uniform(0.0, size[1], count),
         np.full(count, radius)]
    )
    while True:
        start, goal = clear_point(rng, circles, 0.2, world), clear_point(rng, circles, 0.2, world)
        assert start is not None and goal is not None
        if min_gap <= np.hypot(*(goal - start)) <= max_gap:
            return start, goal, circles


def measured(call: object, *args: object) -> tuple[object, float, float]:
    """The call's result, its peak traced memory [MB] and its CPU time [s]."""
    tracemalloc.start()
    began = time.process_time()
    try:
        result = call(*args)  # type: ignore[operator]
        return result, tracemalloc.get_traced_memory()[1] / 2**20, time.process_time() - began
    finally:
        tracemalloc.stop()


def test_bounded_memory_where_the_dense_graph_needed_gigabytes() -> None:
    # The paper's 25 m x 20 m world with 600 obstacles of radius 0.1 m: the dense version
    # failed with MemoryError (1.55 GiB for one of its segments x disks arrays; 400 obstacles
    # took 4 GB). Bounded now: about 40 MB and 0.2 s.
    start, goal, circles = uniform_map((25.0, 20.0), 600, 0.1, seed=1)
    path, peak, cpu = measured(reference_path, start, goal, circles, 0.2, (25.0, 20.0))
    assert peak < 200.0
    assert cpu < 5.0
    # The path it returns is feasible and as long as it says.
    assert np.isfinite(path.length)
    assert_path_is_clear(path.points, circles, 0.2, (25.0, 20.0), arc_step=0.05)
    polyline = np.sum(np.hypot(*np.diff(path.points, axis=0).T))
    assert polyline == pytest.approx(path.length, rel=1e-3)


def test_two_thousand_obstacles_within_the_budget() -> None:
    # The target: at most about 200 MB and 2 s for 2,000 obstacles (here about 80 MB
    # and 0.8 s of CPU on the development machine; the time bound leaves room for a busy one).
    start, goal, circles = uniform_map((25.0, 20.0), 2000, 0.1, seed=1)
    length, peak, cpu = measured(reference_length, start, goal, circles, 0.2, (25.0, 20.0))
    assert peak < 200.0
    assert cpu < 4.0
    assert np.hypot(*(goal - start)) <= length < np.inf


def test_a_large_open_world_is_practical() -> None:
    # 100 m x 100 m with 400 obstacles, start and goal 40-135 m apart: was 18 s and 6 GB.
    start, goal, circles = uniform_map((100.0, 100.0), 400, 0.5, seed=1, min_gap=40.0,
                                       max_gap=135.0)
    length, peak, cpu = measured(reference_length, start, goal, circles, 0.2, (100.0, 100.0))
    assert peak < 200.0
    assert cpu < 3.0
    assert np.hypot(*(goal - start)) <= length < np.inf



# -- issue 17: the ellipse cull on large maps ---------------------------------------------------
def _wall_map(gap: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, float]]:
    """300 disks: 250 scattered, 50 in a wall across x = 50 that leaves a gap at the top (or
    none), so the path must detour far outside the first ellipse (or cannot exist)."""
    rng = np.random.default_rng(5)
    size = (100.0, 60.0)
    scattered = np.column_stack([rng.uniform(0.0, 100.0, 250), rng.uniform(0.0, 60.0, 250),
                                 np.full(250, 0.3)])
    top = 54.0 if gap else 61.0
    wall = np.column_stack([np.full(50, 50.0), np.linspace(0.0, top, 50),
                            np.full(50, 1.0)])
    start, goal = np.array([10.0, 10.0]), np.array([90.0, 10.0])
    far = (np.hypot(*(scattered[:, :2] - start).T) > 1.0) & (
        np.hypot(*(scattered[:, :2] - goal).T) > 1.0)
    return start, goal, np.concatenate([scattered[far], wall]), size


def _uncut(monkeypatch: pytest.MonkeyPatch, function, *args):  # type: ignore[no-untyped-def]
    with monkeypatch.context() as patch:
        patch.setattr(reference, "CULL_MIN_DISKS", 10**9)
        return function(*args)


@pytest.mark.parametrize("case", ["open", "crowded", "detour", "walled"])
def test_the_ellipse_cull_gives_the_uncut_answer_on_fewer_disks(
        monkeypatch: pytest.MonkeyPatch, case: str) -> None:
    """Large maps are solved on the disks near the start-goal ellipse first; the answer is the
    uncut one (to rounding; bit for bit here), a detour outside the first ellipse and an
    unreachable goal included."""
    if case == "open":
        start, goal, circles = uniform_map((100.0, 100.0), 400, 0.5, seed=1, min_gap=40.0,
                                           max_gap=135.0)
        size: tuple[float, float] = (100.0, 100.0)
    elif case == "crowded":
        start, goal, circles = uniform_map((100.0, 100.0), 1000, 0.5, seed=2, min_gap=20.0,
                                           max_gap=135.0)
        size = (100.0, 100.0)
    else:
        start, goal, circles, size = _wall_map(gap=case == "detour")
    assert len(circles) >= reference.CULL_MIN_DISKS
    solved: list[int] = []
    solve = reference._solve

    def counted(problem: reference._Problem, *args: object) -> reference.ReferencePath:
        solved.append(len(problem.radii))
        return solve(problem, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(reference, "_solve", counted)
    length = reference_length(start, goal, circles, 0.2, size)
    path = reference_path(start, goal, circles, 0.2, size)
    assert solved[0] < len(circles)  # the first solve had fewer disks
    expected = _uncut(monkeypatch, reference_length, start, goal, circles, 0.2, size)
    assert solved[-1] == len(circles)  # (the uncut solve, for comparison)
    if case == "walled":
        assert length == expected == path.length == float("inf")
        return
    assert length == pytest.approx(expected, rel=1e-12) and path.length == length
    if case == "detour":
        assert length > 1.3 * float(np.hypot(*(goal - start)))
    assert_path_is_clear(path.points, circles, 0.2, size, arc_step=0.05)
