"""A* (eqs. 11-13) on the cost map: optimal against Dijkstra and a textbook A*, valid paths
that keep their distance where there is room, clear failures, and the single-A* baseline
policy."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest

from agents.bench.planners import textbook_astar
from agents.planners import astar
from agents.planners.astar import (
    AStarPlanner,
    AStarPolicy,
    CostGraph,
    GridGraph,
    KernelGraph,
    heuristic,
    resolve_backend,
    step_cost,
)
from agents.planners.occupancy import GridSpec, OccupancyGrid
from tests.planners.helpers import UNKNOWN_WALL, dijkstra_cost, run_episode

PAPER = GridSpec((25.0, 20.0), 0.1)
GRAPHS = [CostGraph, pytest.param(KernelGraph, marks=pytest.mark.skipif(
    not astar.numba_available(), reason="the numba backend needs numba (the fast extra)"))]
needs_numba = pytest.mark.skipif(not astar.numba_available(),
                                 reason="the numba backend needs numba (the fast extra)")


def _random_circles(rng: np.random.Generator, count: int) -> np.ndarray:
    return np.column_stack((rng.uniform(0.0, 25.0, count), rng.uniform(0.0, 20.0, count),
                            rng.uniform(0.2, 1.2, count)))


def _corner_to_corner_map(rng: np.random.Generator, count: int) -> np.ndarray:
    """Random circles, none within 2.5 m of the corners (1, 1) and (24, 19)."""
    circles = _random_circles(rng, count)
    keep = ((np.hypot(circles[:, 0] - 1.0, circles[:, 1] - 1.0) > 2.5)
            & (np.hypot(circles[:, 0] - 24.0, circles[:, 1] - 19.0) > 2.5))
    return circles[keep]


def _unpadded(values: np.ndarray, spec: GridSpec) -> np.ndarray:
    return values.reshape(spec.rows + 2, spec.padded_columns)[1:-1, 1:-1]


def _cell(flat: int, stride: int) -> tuple[int, int]:
    row, column = divmod(flat, stride)
    return row - 1, column - 1


def test_equations_12_and_13() -> None:
    assert step_cost(0, 1, 0.1) == pytest.approx(0.1)
    assert step_cost(1, 1, 0.1) == pytest.approx(0.1 * math.sqrt(2.0))
    assert heuristic(0, 0, 3, 4, 0.1) == pytest.approx(0.5)


def _search(grid: OccupancyGrid, start: int, goal: int) -> tuple[float, list[int]]:
    graph = CostGraph(grid.spec, grid.known_cost)
    graph.sync(grid.cost, goal)
    result = graph.search(start, goal)
    return result.cost, result.cells


@pytest.mark.parametrize("map_seed", range(16))
def test_cost_equals_dijkstra_on_random_circle_maps(map_seed: int) -> None:
    """Paper-sized maps, 0.1 m cells, random circles, sensed cells and endpoints: the A* cost
    equals Dijkstra's over every cell with the same weights."""
    rng = np.random.default_rng(1000 + map_seed)
    grid = OccupancyGrid(PAPER, _random_circles(rng, int(rng.integers(10, 60))), 0.2)
    if map_seed % 2:  # sensed cells raise the cost above the heuristic's known map
        grid.add_sensed(rng.uniform((0.0, 0.0), (25.0, 20.0), size=(40, 2)))
    free_cells = np.flatnonzero(grid.free)
    start, goal = (int(cell) for cell in rng.choice(free_cells, 2, replace=False))
    cost, cells = _search(grid, start, goal)
    stride = PAPER.padded_columns
    factors = _unpadded(grid.cost, PAPER)
    reference = dijkstra_cost(np.isfinite(factors), _cell(start, stride), _cell(goal, stride),
                              0.1, factors)
    if math.isinf(reference):
        assert math.isinf(cost) and cells == []
    else:
        assert abs(cost - reference) <= 1e-9


def _noise_grid(map_seed: int) -> tuple[GridSpec, np.ndarray, np.ndarray, int, int]:
    """A small grid of random factors and lethal cells (many corners, uneven costs): spec,
    padded cost, a weaker known layer (every free cell 1), start and goal."""
    rng = np.random.default_rng(2000 + map_seed)
    rows, columns = int(rng.integers(2, 30)), int(rng.integers(2, 30))
    spec = GridSpec((columns * 1.0, rows * 1.0), 1.0)
    cost = np.full((rows + 2, columns + 2), np.inf)
    inner = rng.uniform(1.0, 3.0, (rows, columns))
    inner[rng.random((rows, columns)) < rng.uniform(0.0, 0.4)] = np.inf
    cost[1:-1, 1:-1] = inner
    free_cells = np.flatnonzero(np.isfinite(cost))
    if free_cells.size < 2:
        cost[1, 1] = cost[rows, columns] = 1.0
        free_cells = np.flatnonzero(np.isfinite(cost))
    start, goal = (int(cell) for cell in rng.choice(free_cells, 2, replace=False))
    known = np.where(np.isfinite(cost), 1.0, np.inf).reshape(-1)
    return spec, cost.reshape(-1), known, start, goal


@pytest.mark.parametrize("graph_kind", GRAPHS)
@pytest.mark.parametrize("map_seed", range(40))
def test_cost_equals_the_textbook_astar_on_random_cost_noise(map_seed: int,
                                                            graph_kind: type[GridGraph]
                                                            ) -> None:
    """Small grids of random factors and lethal cells (many corners, uneven costs)."""
    spec, cost, known, start, goal = _noise_grid(map_seed)
    graph = graph_kind(spec, known)
    graph.sync(cost, goal)
    result = graph.search(start, goal)
    stride = spec.padded_columns
    factors = _unpadded(cost, spec)
    reference, _ = textbook_astar(np.isfinite(factors), _cell(start, stride),
                                  _cell(goal, stride), 1.0,
                                  np.where(np.isfinite(factors), factors, 1.0))
    if math.isinf(reference):
        assert not result.found
    else:
        assert result.found
        assert abs(result.cost - reference) <= 1e-9


def _both(spec: GridSpec, known: np.ndarray) -> tuple[CostGraph, KernelGraph]:
    return CostGraph(spec, known), KernelGraph(spec, known)


def _assert_same_search(graphs: tuple[CostGraph, KernelGraph], cost: np.ndarray, start: int,
                        goal: int, bound: float | None = None) -> float:
    """Both backends find the same cells, costs and g to 1e-9; returns the cost."""
    results = []
    for graph in graphs:
        graph.sync(cost, goal)
        results.append(graph.search(start, goal, bound))
    numpy_result, numba_result = results
    assert numba_result.found == numpy_result.found
    assert numba_result.cells == numpy_result.cells
    if numpy_result.found:
        assert abs(numba_result.cost - numpy_result.cost) <= 1e-9
        assert np.max(np.abs(numba_result.g - numpy_result.g)) <= 1e-9
    return numpy_result.cost


def _textbook_cost(spec: GridSpec, cost: np.ndarray, start: int, goal: int) -> float:
    factors = _unpadded(cost, spec)
    stride = spec.padded_columns
    return textbook_astar(np.isfinite(factors), _cell(start, stride), _cell(goal, stride),
                          spec.resolution, np.where(np.isfinite(factors), factors, 1.0))[0]


@needs_numba
@pytest.mark.parametrize("map_seed", range(12))
def test_numba_and_numpy_backends_agree_on_random_cost_noise(map_seed: int) -> None:
    """Same cells and costs on uneven small grids, from the start and from a second start
    (the numba heuristic resumes its search), with a bound, and against the textbook."""
    spec, cost, known, start, goal = _noise_grid(map_seed)
    graphs = _both(spec, known)
    found = _assert_same_search(graphs, cost, start, goal)
    reference = _textbook_cost(spec, cost, start, goal)
    assert found == reference or abs(found - reference) <= 1e-9
    free_cells = np.flatnonzero(np.isfinite(cost))
    other = int(free_cells[map_seed % free_cells.size])
    _assert_same_search(graphs, cost, other, goal)
    if math.isfinite(found):
        _assert_same_search(graphs, cost, start, goal, bound=found + 0.5)


def _paper_map_grids() -> list[OccupancyGrid]:
    """The known maps of IAPF-Nav-v0 seeds 0 and 1 at 0.1 m, as the planners grid them."""
    from agents.bench.planners import _paper_maps

    return [OccupancyGrid(GridSpec(size, 0.1), known, robot_radius)
            for known, size, robot_radius in _paper_maps([0, 1])]


@needs_numba
@pytest.mark.parametrize("map_seed", [*range(6), "paper-0", "paper-1"])
def test_numba_and_numpy_backends_agree_on_paper_sized_maps(map_seed: int | str) -> None:
    """Random circle maps and the paper's own: the same cells and costs (to 1e-9) on the
    known map, from a second start, and after sensed cells changed the cost (the reduced
    search), each equal to the textbook A*'s cost."""
    rng = np.random.default_rng(7000 + (map_seed if isinstance(map_seed, int)
                                        else 100 + int(map_seed[-1])))
    if isinstance(map_seed, str):
        grid = _paper_map_grids()[int(map_seed[-1])]
    else:
        grid = OccupancyGrid(PAPER, _corner_to_corner_map(rng, 40), 0.2)
    spec = grid.spec
    planner = AStarPlanner(grid, backend="numba")
    start_cell = planner.plan(np.array([1.0, 1.0]), np.array([24.0, 19.0])).cells[0]
    goal_cell = planner.plan(np.array([1.0, 1.0]), np.array([24.0, 19.0])).cells[-1]
    graphs = _both(spec, grid.known_cost)
    free_cells = np.flatnonzero(grid.free)
    second = int(rng.choice(free_cells))
    for start in (start_cell, second):
        cost = _assert_same_search(graphs, grid.cost, start, goal_cell)
        assert abs(cost - _textbook_cost(spec, grid.cost, start, goal_cell)) <= 1e-9
    grid.add_sensed(rng.uniform((5.0, 5.0), (20.0, 15.0), size=(60, 2)))
    for start in (start_cell, second):
        cost = _assert_same_search(graphs, grid.cost, start, goal_cell)
        assert abs(cost - _textbook_cost(spec, grid.cost, start, goal_cell)) <= 1e-9
    _assert_same_search(graphs, grid.cost, start_cell, goal_cell, bound=cost + 1.0)


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_planner_backends_give_the_same_plan(backend: str) -> None:
    rng = np.random.default_rng(8)
    grid = OccupancyGrid(PAPER, _corner_to_corner_map(rng, 40), 0.2)
    reference = AStarPlanner(grid, backend="numpy").plan(np.array([1.0, 1.0]),
                                                          np.array([24.0, 19.0]))
    result = AStarPlanner(grid, backend=backend).plan(np.array([1.0, 1.0]),
                                                       np.array([24.0, 19.0]))
    assert result.cells == reference.cells
    assert abs(result.cost - reference.cost) <= 1e-9
    np.testing.assert_allclose(result.waypoints, reference.waypoints, rtol=0.0, atol=1e-12)


@needs_numba
def test_backends_agree_that_a_goal_is_unreachable() -> None:
    angles = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    ring = np.column_stack((20.0 + 1.5 * np.cos(angles), 15.0 + 1.5 * np.sin(angles),
                            np.full(24, 0.5)))
    grid = OccupancyGrid(PAPER, ring, 0.2)
    inside, outside = PAPER.flat_of(np.array([20.0, 15.0])), PAPER.flat_of(np.array([3.0, 3.0]))
    graphs = _both(PAPER, grid.known_cost)
    for start, goal in ((outside, inside), (inside, outside)):
        assert math.isinf(_assert_same_search(graphs, grid.cost, start, goal))
    grid.add_sensed(np.array([[10.0, 10.0]]))  # the reduced search: the same answer
    for start, goal in ((outside, inside), (inside, outside)):
        assert math.isinf(_assert_same_search(graphs, grid.cost, start, goal))
    for backend in ("numpy", "numba"):
        result = AStarPlanner(grid, backend=backend).plan(np.array([3.0, 3.0]),
                                                          np.array([20.0, 15.0]))
        assert not result.found and result.reason == "unreachable"


@needs_numba
def test_backends_agree_when_start_is_goal() -> None:
    grid = OccupancyGrid(PAPER, np.array([[10.0, 10.0, 1.0]]), 0.2)
    cell = PAPER.flat_of(np.array([5.0, 5.0]))
    graphs = _both(PAPER, grid.known_cost)
    assert _assert_same_search(graphs, grid.cost, cell, cell) == 0.0
    grid.add_sensed(np.array([[6.0, 6.0]]))
    assert _assert_same_search(graphs, grid.cost, cell, cell) == 0.0
    for graph in graphs:
        assert graph.search(cell, cell).cells == [cell]
    for backend in ("numpy", "numba"):
        result = AStarPlanner(grid, backend=backend).plan(np.array([5.0, 5.0]),
                                                          np.array([5.0, 5.0]))
        assert result.found and result.cost == 0.0 and result.cells == [cell]


def test_the_backend_is_validated() -> None:
    grid = OccupancyGrid(PAPER, np.empty((0, 3)), 0.2)
    with pytest.raises(ValueError, match="backend: expected one of 'auto', 'numba', 'numpy', "
                                         "got 'cuda'"):
        AStarPlanner(grid, backend="cuda")
    assert AStarPlanner(grid, backend="numpy").backend == "numpy"
    assert resolve_backend("auto") == ("numba" if astar.numba_available() else "numpy")


def test_without_numba_auto_is_numpy_and_numba_is_a_clear_error(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(astar, "numba_available", lambda: False)
    assert resolve_backend("auto") == "numpy"
    with pytest.raises(ImportError, match=r"pip install 'iapf-gym\[fast\]'"):
        resolve_backend("numba")


@pytest.mark.parametrize("map_seed", range(5))
def test_path_is_a_legal_chain_of_cells_with_that_cost(map_seed: int) -> None:
    rng = np.random.default_rng(3000 + map_seed)
    grid = OccupancyGrid(PAPER, _corner_to_corner_map(rng, 40), 0.2)
    result = AStarPlanner(grid).plan(np.array([1.0, 1.0]), np.array([24.0, 19.0]))
    assert result.found and result.reason == "ok"
    stride = PAPER.padded_columns
    free, factors = grid.free, grid.cost
    cost = 0.0
    for a, b in itertools.pairwise(result.cells):
        (ra, ca), (rb, cb) = divmod(a, stride), divmod(b, stride)
        assert max(abs(rb - ra), abs(cb - ca)) == 1
        assert free[a] and free[b]
        if ra != rb and ca != cb:  # no corner cutting
            assert free[ra * stride + cb] and free[rb * stride + ca]
        cost += step_cost(rb - ra, cb - ca, 0.1) * 0.5 * (factors[a] + factors[b])
    assert cost == pytest.approx(result.cost, abs=1e-9)


@pytest.mark.parametrize("map_seed", range(5))
def test_shortcut_waypoints_cost_no_more_than_the_grid_path(map_seed: int) -> None:
    rng = np.random.default_rng(4000 + map_seed)
    grid = OccupancyGrid(PAPER, _corner_to_corner_map(rng, 40), 0.2)
    result = AStarPlanner(grid).plan(np.array([1.0, 1.0]), np.array([24.0, 19.0]))
    assert result.found
    waypoints = result.waypoints
    assert np.allclose(waypoints[0], [1.0, 1.0]) and np.allclose(waypoints[-1], [24.0, 19.0])
    total = 0.0
    for a, b in itertools.pairwise(waypoints):
        assert grid.segment_free(a, b)
        total += grid.segment_cost(a, b)
    assert total <= result.cost + 0.3  # the joins to the true start and goal aside
    assert len(waypoints) < 40


def test_textbook_reference_agrees() -> None:
    rng = np.random.default_rng(5)
    grid = OccupancyGrid(PAPER, _corner_to_corner_map(rng, 26), 0.2)
    result = AStarPlanner(grid).plan(np.array([1.0, 1.0]), np.array([24.0, 19.0]))
    assert result.found
    stride = PAPER.padded_columns
    factors = grid.cost_grid()
    cost, cells = textbook_astar(np.isfinite(factors), _cell(result.cells[0], stride),
                                 _cell(result.cells[-1], stride), 0.1, factors)
    assert abs(cost - result.cost) <= 1e-9
    assert cells[0] == _cell(result.cells[0], stride)


def test_the_path_keeps_its_distance_where_there_is_room() -> None:
    """Between two obstacles 1.2 m apart (0.8 m of room for the robot) the path keeps to the
    middle, not to the lethal edge of either."""
    obstacles = np.array([[12.5, 9.4, 0.5], [12.5, 11.6 + 0.1, 0.5], [12.5, 5.0, 3.5],
                          [12.5, 16.2, 4.0]])
    grid = OccupancyGrid(PAPER, obstacles, 0.2)
    result = AStarPlanner(grid).plan(np.array([6.0, 10.5]), np.array([19.0, 10.6]))
    assert result.found
    points, _ = _densify(result.waypoints)
    at_gap = points[np.argmin(np.abs(points[:, 0] - 12.5))]
    lower = math.hypot(*(at_gap - (12.5, 9.4))) - 0.7
    upper = math.hypot(*(at_gap - (12.5, 11.7))) - 0.7
    assert min(lower, upper) >= 0.3 and abs(lower - upper) <= 0.12


def _densify(waypoints: np.ndarray, step: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    points = [waypoints[0]]
    for a, b in itertools.pairwise(waypoints):
        count = max(1, math.ceil(np.hypot(*(b - a)) / step))
        points += [a + (b - a) * t for t in np.arange(1, count + 1) / count]
    points_array = np.asarray(points)
    return points_array, np.concatenate(([0.0], np.cumsum(np.hypot(
        *np.diff(points_array, axis=0).T))))


def test_a_narrow_passage_is_used_when_the_detour_is_long() -> None:
    """A wall across the world with one 0.5 m gap: the plan goes through it."""
    centres = [(12.5, 9.25 - 0.99 * k) for k in range(10)] + [
        (12.5, 10.75 + 0.99 * k) for k in range(10)]
    wall = np.column_stack((np.asarray(centres), np.full(len(centres), 0.5)))
    lowest_top = wall[len(wall) // 2:, 1].min()
    highest_bottom = wall[:len(wall) // 2, 1].max()
    gap = lowest_top - highest_bottom - 1.0
    assert 0.45 <= gap <= 0.55
    grid = OccupancyGrid(PAPER, wall, 0.2)
    result = AStarPlanner(grid).plan(np.array([5.0, 10.0]), np.array([20.0, 10.0]))
    assert result.found
    points, _ = _densify(result.waypoints)
    crossing = points[np.argmin(np.abs(points[:, 0] - 12.5))]
    assert highest_bottom + 0.5 < crossing[1] < lowest_top - 0.5


def test_unreachable_goal_is_a_quick_clear_no_path() -> None:
    angles = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    ring = np.column_stack((20.0 + 1.5 * np.cos(angles), 15.0 + 1.5 * np.sin(angles),
                            np.full(24, 0.5)))
    grid = OccupancyGrid(PAPER, ring, 0.2)
    planner = AStarPlanner(grid)
    began = time.perf_counter()
    outside_in = planner.plan(np.array([3.0, 3.0]), np.array([20.0, 15.0]))
    inside_out = planner.plan(np.array([20.0, 15.0]), np.array([3.0, 3.0]))
    elapsed = time.perf_counter() - began
    for result in (outside_in, inside_out):
        assert not result.found
        assert result.reason == "unreachable"
        assert result.waypoints.shape == (0, 2)
    assert elapsed < 2.0  # generous: about 0.1 s on the project's machine


def test_a_lethal_start_is_snapped_and_a_start_inside_an_obstacle_is_refused() -> None:
    obstacle = np.array([[10.0, 10.0, 0.5]])
    grid = OccupancyGrid(PAPER, obstacle, 0.2)
    planner = AStarPlanner(grid)
    brushing = np.array([10.0 + 0.5 + 0.21, 10.0])  # 0.01 m clearance: a lethal cell
    result = planner.plan(brushing, np.array([20.0, 10.0]))
    assert result.found and np.allclose(result.waypoints[0], brushing)
    result = planner.plan(np.array([10.0, 10.0]), np.array([20.0, 10.0]))
    assert not result.found and result.reason == "start_blocked"
    result = planner.plan(np.array([20.0, 10.0]), np.array([10.0, 10.0]))
    assert not result.found and result.reason == "goal_blocked"


@needs_numba
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_goal_walled_in_by_sensed_cells_is_unreachable(backend: str) -> None:
    """Open on the known map, closed by what the lidar found: the start's search finds the
    goal at infinite cost, which must read as no path (it once walked an empty path)."""
    grid = OccupancyGrid(PAPER, np.empty((0, 3)), 0.2)
    planner = AStarPlanner(grid, backend=backend)
    start, goal = np.array([3.0, 3.0]), np.array([20.0, 15.0])
    assert planner.plan(start, goal).found
    angles = np.linspace(0.0, 2.0 * math.pi, 400, endpoint=False)
    grid.add_sensed(np.column_stack((20.0 + 1.5 * np.cos(angles), 15.0 + 1.5 * np.sin(angles))))
    result = planner.plan(start, goal)
    assert not result.found and result.reason == "unreachable"


def test_sensed_cells_change_the_plan() -> None:
    grid = OccupancyGrid(PAPER, np.empty((0, 3)), 0.2)
    planner = AStarPlanner(grid)
    start, goal = np.array([3.0, 10.0]), np.array([20.0, 10.0])
    straight = planner.plan(start, goal)
    assert len(straight.waypoints) == 2
    wall = np.column_stack((np.full(40, 12.0), np.linspace(8.0, 12.0, 40)))
    grid.add_sensed(wall)
    around = planner.plan(start, goal)
    assert around.found and around.cost > straight.cost + 0.5
    grid.forget_sensed()
    assert planner.plan(start, goal).cost == pytest.approx(straight.cost)


def test_a_replan_on_an_unchanged_map_is_fast() -> None:
    rng = np.random.default_rng(6)
    grid = OccupancyGrid(PAPER, _corner_to_corner_map(rng, 26), 0.2)
    planner = AStarPlanner(grid)
    first = planner.plan(np.array([1.0, 1.0]), np.array([24.0, 19.0]))
    replan = planner.plan(np.array([1.2, 1.1]), np.array([24.0, 19.0]))
    assert first.found and replan.found
    # the heuristic is the known map's cost-to-go: the search settles little beyond the path
    assert replan.expansions < 20 * len(replan.cells)


def test_policy_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="lookahead: expected a positive distance"):
        AStarPolicy(lookahead=0.0)


@pytest.mark.parametrize("seed", range(3))
def test_astar_policy_reaches_the_goal_on_the_known_paper_map(seed: int) -> None:
    policy = AStarPolicy()
    episode = run_episode(policy, "IAPF-Nav-v0", seed)
    assert episode.success, episode.outcome
    assert len(policy.plans) == 1 and policy.plans[0].trigger == "initial"
    assert policy.path is not None and policy.path.shape[1] == 2


def test_pure_astar_runs_into_the_unknown_wall() -> None:
    """The single-A* baseline of section 4: it does not react to what it was not told about."""
    policy = AStarPolicy()
    episode = run_episode(policy, scenario=str(UNKNOWN_WALL))
    assert episode.collision
    assert len(policy.plans) == 1


def test_astar_fails_on_most_unknown_suite_seeds() -> None:
    outcomes = [run_episode(AStarPolicy(), "IAPF-Nav-Unknown-v0", seed).outcome
                for seed in range(4)]
    assert outcomes.count("success") <= 1, outcomes


def test_replan_on_block_option_goes_round_the_unknown_wall() -> None:
    policy = AStarPolicy(replan_on_block=True)
    episode = run_episode(policy, scenario=str(UNKNOWN_WALL))
    assert episode.success, episode.outcome
    assert any(plan.trigger == "blocked" for plan in policy.replans)
