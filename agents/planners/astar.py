"""Grid A* (paper section 3, eqs. 11-13) on a cost map, and the single-A* policy whose failure
section 4 describes.

Search
------
The grid is the :class:`agents.planners.occupancy.OccupancyGrid` (0.1 m cells by default; a
cost factor ``c >= 1`` per cell, ``inf`` where the robot would touch an obstacle: see
:mod:`agents.planners.occupancy` for the cost function). Nodes are the cells that are not
lethal, 8-connected; a diagonal move is allowed only when both cells it passes between are not
lethal (it never cuts a lethal corner). The search is A* with

- ``f(n) = g(n) + h(n)`` (eq. 11),
- ``g`` accumulating the Euclidean step length between cell centres (eq. 12: ``resolution`` for
  a straight step, ``sqrt(2) * resolution`` for a diagonal one) weighted by the mean cost factor
  of the two cells, ``D(n-1, n) (c(n-1) + c(n)) / 2``,
- ``h(n)`` the Euclidean distance from the cell centre to the goal's (eq. 13), admissible and
  consistent since every factor is at least 1 (and tightened, below).

Jump Point Search, which the planner used on the binary grid, prunes symmetric paths of equal
cost, and a weighted grid has none to prune, so the search runs instead as Dijkstra's algorithm
on *reduced costs* ``w'(m, n) = w(m, n) + h(n) - h(m)`` (non-negative since ``h`` is
consistent), which expands the nodes in the order of A*'s ``f`` (Hart, Nilsson and Raphael's
A* is Dijkstra on reduced costs).

The heuristic is eq. (13) tightened: the known map's cost-to-go toward the goal. The sensed
layer only adds cost, so it stays a lower bound of the true cost-to-go (admissible and
consistent) and is at least the Euclidean distance; while nothing is sensed, the path is read
straight off it, and a replan explores only where the sensed obstacles raised the cost.

Two backends (``backend=``, :func:`resolve_backend`) give the same paths and costs:

- ``"numba"`` (the ``fast`` extra; ``"auto"`` picks it where installed):
  :mod:`agents.planners.astar_kernel`, compiled on first use. The heuristic is a Reverse
  Resumable A* from the goal (Silver 2005) that closes only the cells a question needs (the
  first plan: the cells with ``g + e <= C*``, about a quarter of the paper map); the start's
  A* computes its weights from the cost factors on the fly and stops at the goal.
- ``"numpy"``: ``scipy.sparse.csgraph.dijkstra`` over a compressed sparse row graph built once
  per grid (a map update rewrites only the weights of the edges around the cells whose cost
  changed); the heuristic is one Dijkstra over the whole known map, and the start's search
  settles every node within a bound on the excess over the heuristic (A*'s expansions are the
  nodes with ``f <= C*``): 0.05 m, then 0.5 m, 4 m, and none, or the ``bound`` given.

Both read the path off their distance field with the same rule
(:func:`agents.planners.astar_walk.walk_down`: steepest descent, ties to the lowest neighbour
slot), so equal-cost alternatives do not depend on a heap's tie order.
``tests/planners/test_astar.py`` checks the two backends against each other (cells equal,
costs to 1e-9) and the cost against a textbook A* and Dijkstra over every cell, with and
without sensed cells, on random maps and the paper's. ``iapf-nav bench planners`` times both
against a textbook heapq A* on the paper map: ``docs/performance-astar.md``.

An unreachable goal is answered when the search has exhausted the start's connected region.

Post-processing: the grid path is cut at its turns, then shortcut greedily, from each kept
point to the farthest later one whose straight segment costs no more than the grid path
between them (the segment's length times the mean factor of its samples, one per quarter
cell, none lethal): the path straightens in the open and keeps its clearance where the cost
map asked for it. The true start and goal are the first and last waypoints; each joins the
path directly when that costs no more, or through its own cell when it lies in a lethal cell.

Policy
------
:class:`AStarPolicy` plans once at the start of the episode on the known map and follows the
path with a lookahead ("carrot") controller. By default it does not react to anything it was not
told about: the single-A* baseline of section 4, which runs into unknown obstacles. With
``replan_on_block=True`` it marks lidar returns that the known map does not explain in the grid
and replans when they block the rest of its path.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.planners import astar_walk
from agents.planners.following import PathWatch
from agents.planners.mapping import LidarMapper
from agents.planners.occupancy import DEFAULT_RESOLUTION, CostModel, GridSpec, OccupancyGrid
from agents.planners.policy import EpisodeInfo, Perception, PlanningPolicy, timed_ms

_SQRT2 = math.sqrt(2.0)


# -- eq. (12) and (13) ----------------------------------------------------------------------
def step_cost(d_row: int, d_column: int, resolution: float) -> float:
    """Eq. (12): Euclidean length [m] of one 8-connected step between cell centres."""
    return resolution * math.hypot(d_row, d_column)


def heuristic(row: int, column: int, goal_row: int, goal_column: int, resolution: float
              ) -> float:
    """Eq. (13): Euclidean distance [m] from a cell centre to the goal cell's centre."""
    return resolution * math.hypot(goal_row - row, goal_column - column)


def _csgraph() -> tuple[object, object]:
    try:
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra
    except ImportError as error:  # pragma: no cover - scipy comes with the eval extra
        raise ImportError("the grid planners need scipy; install it with: pip install "
                          "'iapf-gym[eval]'") from error
    return csr_matrix, dijkstra


# -- the graph ---------------------------------------------------------------------------------
BACKENDS = ("auto", "numba", "numpy")


def numba_available() -> bool:
    """Whether numba (the ``fast`` extra) is installed, without importing it."""
    return importlib.util.find_spec("numba") is not None


def resolve_backend(backend: str) -> str:
    """The search backend that ``backend`` names: ``"numba"`` (the compiled kernels of
    :mod:`agents.planners.astar_kernel`, the ``fast`` extra), ``"numpy"`` (numpy and
    ``scipy.sparse.csgraph``), or ``"auto"``: numba where it is installed, numpy otherwise.
    Both give the same paths, and costs equal to 1e-9.

    :raises ValueError: for any other name; ImportError for ``"numba"`` without numba.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {', '.join(map(repr, BACKENDS))}, got "
                         f"{backend!r}")
    if backend == "auto":
        return "numba" if numba_available() else "numpy"
    if backend == "numba" and not numba_available():
        raise ImportError("backend='numba': expected numba to be installed, got none; "
                          "install it with: pip install 'iapf-gym[fast]', or use "
                          "backend='numpy'")
    return backend


@functools.lru_cache(maxsize=4)
def _structure(rows: int, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """Column indices and row pointers of the 8-slot graph of a grid (shared, read-only):
    slot k of cell n points at n + offset k (the offsets of :class:`GridGraph`). Padding cells
    are lethal (their weights stay inf); wrapping their slots keeps every row's indices
    distinct and inside the matrix."""
    stride = columns + 2
    size = (rows + 2) * stride
    offsets = np.array((-stride - 1, -stride, -stride + 1, -1, 1, stride - 1, stride,
                        stride + 1), dtype=np.intp)
    nodes = np.arange(size, dtype=np.intp)
    indices = ((nodes[:, None] + offsets[None, :]) % size).astype(np.int32).reshape(-1)
    indptr = np.arange(0, 8 * size + 1, 8, dtype=np.int32)
    indices.flags.writeable = False
    indptr.flags.writeable = False
    return indices, indptr


class GridGraph:
    """What both backends share: the 8 moves of the padded flat grid, the goal, whether the
    map is still the known one, and the search that reads the path off a distance field with
    :func:`agents.planners.astar_walk.walk_down`.

    A backend provides the heuristic (:meth:`_start_heuristic`, :meth:`_heuristic_of`,
    :meth:`_ready_walk`, the field :attr:`heuristic_field`), the start's search
    (:meth:`_search_from`) and the walk (:meth:`_walk`: compiled or not).

    :param spec: the grid geometry.
    :param known_cost: flat padded cost factors of the known layer (the heuristic's map).
    """

    backend = ""
    # bounds [m] on the reduced distance (the excess over the heuristic that sensed obstacles
    # add) that the start's search tries in turn when no bound is given
    _excess_limits: tuple[float, ...] = (math.inf,)

    def __init__(self, spec: GridSpec, known_cost: np.ndarray) -> None:
        stride = spec.padded_columns
        self.spec = spec
        self.size = spec.padded_size
        self.known_cost = known_cost
        # neighbour slots in increasing offset order (slot 7 - k is the reverse of slot k)
        self.offsets = np.array((-stride - 1, -stride, -stride + 1, -1, 1, stride - 1, stride,
                                 stride + 1), dtype=np.intp)
        self.diagonal = np.array((True, False, True, False, False, True, False, True))
        self.lengths = np.where(self.diagonal, _SQRT2, 1.0) * spec.resolution
        self.half_lengths = 0.5 * self.lengths
        # the two cells a diagonal move passes between: its x part and its y part
        self.side_x = np.array((-1, 0, 1, 0, 0, -1, 0, 1), dtype=np.intp)
        self.side_y = np.array((-stride, 0, -stride, 0, 0, stride, 0, stride), dtype=np.intp)
        self._zeros = np.zeros(self.size)
        self.heuristic_field = np.full(self.size, np.inf)
        self._cost = known_cost
        self._on_known = True
        self.goal: int | None = None

    def sync(self, cost: np.ndarray, goal: int) -> None:
        """Bring the search up to date with the grid's ``cost`` and with ``goal``.

        For a new goal the heuristic starts afresh: the cost-to-go on the known layer, by a
        search from the goal. The sensed layer only adds cost, so it is a lower bound of the
        true cost-to-go at least as large as eq. (13)'s Euclidean distance (every factor is at
        least 1), and it is consistent: the tightest admissible heuristic the known map gives,
        which keeps a replan's search to the region the sensed obstacles changed. While the
        map is the known one, that field answers by itself (the path walks down it)."""
        if goal != self.goal:
            self.goal = goal
            self._start_heuristic(goal)
        self._on_known = bool(np.array_equal(cost, self.known_cost))
        self._cost = cost

    def search(self, start: int, goal: int, bound: float | None = None) -> SearchResult:
        """A* (Dijkstra on the reduced costs) from ``start`` to ``goal`` (padded flat cells),
        with the map as of the last :meth:`sync` for this goal.

        :param bound: an upper bound [m] on the path cost, if one is known (a path found
            earlier); the search then explores no node with ``f`` above it (and searches
            again without it if that finds nothing).
        """
        if goal != self.goal:
            raise RuntimeError(f"search: expected sync(cost, {goal}) first, got the graph "
                               f"synced to goal {self.goal}")
        h_start = self._heuristic_of(start)
        if not math.isfinite(h_start):  # not even the known map joins them
            return SearchResult(False, math.inf, [], 0)
        if self._on_known:
            # the known map as it is: walk down the heuristic's own field
            self._ready_walk(start, h_start)
            h = self.heuristic_field
            path = self._walk(h, self.known_cost, self._zeros, start, goal)
            return SearchResult(True, h_start, path.tolist(), len(path), h_start - h[path])
        if bound is not None and math.isfinite(bound):
            limits = [bound - h_start + 1e-6, math.inf]
        else:
            limits = self._excess_limits
        explored = 0
        for limit in limits:
            distance, settled = self._search_from(start, goal, limit)
            explored += settled
            # a goal settled just under the limit may have tied cells past it: the next
            # limit, so that the walk sees the same cells in both backends
            # (an unreachable goal stays at inf, which is <= inf - slack: not found)
            if math.isfinite(distance[goal]) and (
                    distance[goal] <= limit - astar_walk.SETTLE_SLACK or limit == math.inf):
                break
        else:
            return SearchResult(False, math.inf, [], explored)
        h = self.heuristic_field
        path = self._walk(distance, self._cost, h, goal, start)[::-1]
        g = distance[path] + h_start - h[path]
        return SearchResult(True, float(g[-1]), path.tolist(), explored, g)

    # -- the backend's part --------------------------------------------------------------------
    def _start_heuristic(self, goal: int) -> None:
        raise NotImplementedError

    def _heuristic_of(self, cell: int) -> float:
        """h of ``cell`` [m] (``inf`` where the known map alone cannot reach the goal)."""
        raise NotImplementedError

    def _ready_walk(self, start: int, h_start: float) -> None:
        """Make :attr:`heuristic_field` final wherever the walk from ``start`` looks."""

    def _search_from(self, start: int, goal: int, limit: float) -> tuple[np.ndarray, int]:
        """(reduced distance [m] from ``start`` on the current cost of every cell the search
        settled, ``inf`` elsewhere; the number settled), settling the goal and every cell
        within :data:`astar_walk.SETTLE_SLACK` of its distance, none beyond ``limit``."""
        raise NotImplementedError

    def _walk(self, field: np.ndarray, cost: np.ndarray, h: np.ndarray, origin: int,
              source: int) -> np.ndarray:
        raise NotImplementedError


class KernelGraph(GridGraph):
    """The numba backend (:mod:`agents.planners.astar_kernel`): the weights computed on the fly
    from the cost factors, the heuristic a Reverse Resumable A* from the goal that closes only
    what is asked of it, and the start's search stopping at the goal, so a plan costs what it
    explores."""

    backend = "numba"

    def __init__(self, spec: GridSpec, known_cost: np.ndarray) -> None:
        super().__init__(spec, known_cost)
        self._kernel  # noqa: B018 - import numba now: a missing extra fails at construction
        self._anchor = -1

    @property
    def _kernel(self) -> Any:
        """The compiled kernels' module, looked up at each use rather than stored, so that a
        policy holding this graph pickles (Ray and process pools ship policies)."""
        from agents.planners import astar_kernel  # imports numba: only for this backend

        return astar_kernel

    def _start_heuristic(self, goal: int) -> None:
        size = self.size
        self._anchor = -1  # set by the first start asked about
        self._tentative = np.full(size, np.inf)
        self._closed = np.zeros(size, dtype=np.bool_)
        self.heuristic_field = np.full(size, np.inf)
        capacity = 8 * size + 1
        self._keys = np.empty(capacity)
        self._items = np.empty(capacity, dtype=np.int64)
        self._keys[0], self._items[0] = 0.0, goal
        self._count = np.ones(1, dtype=np.int64)
        self._tentative[goal] = 0.0

    def _state(self) -> tuple[object, ...]:
        return (self.offsets, self.half_lengths, self.side_x, self.side_y,
                self.spec.padded_columns, self.spec.resolution, self._anchor,
                self._tentative, self._closed, self.heuristic_field, self._keys, self._items,
                self._count)

    def _settle(self, until_cell: int, until_f: float) -> None:
        self._kernel.settle_backward(self.known_cost, *self._state(), until_cell, until_f)

    def _heuristic_of(self, cell: int) -> float:
        if self._anchor < 0:
            self._anchor = cell
            stride = self.spec.padded_columns
            row, column = divmod(self.goal if self.goal is not None else cell, stride)
            # the goal's priority: its Euclidean distance to the anchor
            self._keys[0] = self.spec.resolution * math.hypot(row - cell // stride,
                                                              column - cell % stride)
        if not self._closed[cell]:
            self._settle(cell, -math.inf)
        return float(self.heuristic_field[cell])

    def _ready_walk(self, start: int, h_start: float) -> None:
        # the walk from start looks only at cells of priority at most start's (the Euclidean
        # distance to the anchor changes along a move by no more than the move costs)
        stride = self.spec.padded_columns
        anchor = self._anchor
        euclid = self.spec.resolution * math.hypot(start // stride - anchor // stride,
                                                   start % stride - anchor % stride)
        self._settle(-1, h_start + euclid + astar_walk.SETTLE_SLACK)

    def _search_from(self, start: int, goal: int, limit: float) -> tuple[np.ndarray, int]:
        distance, settled = self._kernel.search_forward(self._cost, self.known_cost,
                                                        *self._state(), start, goal, limit)
        return distance, int(settled)

    def _walk(self, field: np.ndarray, cost: np.ndarray, h: np.ndarray, origin: int,
              source: int) -> np.ndarray:
        return self._kernel.walk_down(field, cost, h, origin, source, self.offsets,
                                      self.half_lengths, self.side_x, self.side_y)


class CostGraph(GridGraph):
    """The numpy backend: the 8-connected graph of a grid with the weights of eq. (12) times
    the cost factors, as a compressed sparse row matrix over the padded flat cells (8 slots per
    cell) searched by ``scipy.sparse.csgraph.dijkstra``, holding the reduced costs toward one
    goal (see the module docstring). The heuristic is one Dijkstra over the whole known map; a
    map update rewrites only the weights of the edges around the cells whose cost changed; the
    path walk runs interpreted."""

    backend = "numpy"
    # scipy cannot stop at the goal: small limits first (none on the known map: the search
    # then settles little more than the path itself)
    _excess_limits = (0.05, 0.5, 4.0, math.inf)

    def __init__(self, spec: GridSpec, known_cost: np.ndarray) -> None:
        super().__init__(spec, known_cost)
        csr_matrix, _ = _csgraph()
        indices, indptr = _structure(spec.rows, spec.columns)
        data = np.full(8 * self.size, np.inf)
        self.matrix = csr_matrix((data, indices, indptr), shape=(self.size, self.size),
                                 copy=False)
        self._cost_seen = np.full(self.size, np.inf)  # the cost the weights were written for
        self._weights_h: np.ndarray | None = None  # the heuristic they were written for
        self._neighbourhood = np.concatenate(([0], self.offsets))
        self._interior = (spec.padded_columns + 1, self.size - spec.padded_columns - 1)
        # the interpreted walk reads Python numbers faster than numpy scalars (same values)
        self._walk_moves = (tuple(int(value) for value in self.offsets),
                            tuple(float(value) for value in self.half_lengths),
                            tuple(int(value) for value in self.side_x),
                            tuple(int(value) for value in self.side_y))

    def _start_heuristic(self, goal: int) -> None:
        # plain weights (h = 0) on the known layer: symmetric, so the distances from the goal
        # are the costs-to-go
        self.heuristic_field = self._dijkstra(self.known_cost, self._zeros, goal, math.inf)

    def _heuristic_of(self, cell: int) -> float:
        return float(self.heuristic_field[cell])

    def _search_from(self, start: int, goal: int, limit: float) -> tuple[np.ndarray, int]:
        # scipy cannot stop at a target: it settles everything within the limit
        distance = self._dijkstra(self._cost, self.heuristic_field, start, limit)
        return distance, int(np.count_nonzero(np.isfinite(distance)))

    def _dijkstra(self, cost: np.ndarray, h: np.ndarray, source: int, limit: float
                  ) -> np.ndarray:
        _, dijkstra = _csgraph()
        self._write_for(cost, h)
        return dijkstra(self.matrix, indices=source, limit=max(limit, 0.0))

    def _write_for(self, cost: np.ndarray, h: np.ndarray) -> None:
        """Bring the weights to ``cost`` and ``h``: all of them for a new ``h``, otherwise
        only the edges around the cells whose cost changed."""
        if h is not self._weights_h:
            self._weights_h = h
            self._cost_seen = cost.copy()
            self._rewrite(None)
            return
        changed = np.flatnonzero(cost != self._cost_seen)
        if changed.size == 0:
            return
        self._cost_seen[changed] = cost[changed]
        if changed.size * 9 > self.size // 4:
            self._rewrite(None)
        else:
            self._rewrite(np.unique((changed[:, None] + self._neighbourhood[None, :])
                                    .reshape(-1)))

    def _walk(self, field: np.ndarray, cost: np.ndarray, h: np.ndarray, origin: int,
              source: int) -> np.ndarray:
        return astar_walk.walk_down(field, cost, h, origin, source, *self._walk_moves)

    def _rewrite(self, rows: np.ndarray | None) -> None:
        """Recompute the reduced weights of the edges leaving ``rows`` (all when ``None``).

        Only the cells from (1, 1) to the last interior cell are rewritten: every neighbour
        of those lies in the array, and the padding cells, lethal, keep their ``inf``."""
        cost, h = self._cost_seen, self._weights_h
        if h is None:
            raise RuntimeError("_rewrite: expected a heuristic to write for, got none")
        low, high = self._interior
        data = self.matrix.data.reshape(self.size, 8)
        with np.errstate(invalid="ignore"):  # inf - inf where h is inf: handled below
            self._write(rows, data, cost, h, low, high)

    def _write(self, rows: np.ndarray | None, data: np.ndarray, cost: np.ndarray,
               h: np.ndarray, low: int, high: int) -> None:
        if rows is None:
            here, h_here = cost[low:high], h[low:high]
            sides = [(cost[low + x:high + x], cost[low + y:high + y])
                     for x, y in zip(self.side_x, self.side_y, strict=True)]
            for slot, offset in enumerate(self.offsets):
                there = cost[low + offset:high + offset]
                weight = (0.5 * self.lengths[slot]) * (here + there)
                if self.diagonal[slot]:
                    beside_x, beside_y = sides[slot]
                    weight[~(np.isfinite(beside_x) & np.isfinite(beside_y))] = np.inf
                weight += h[low + offset:high + offset] - h_here
                # rounding only (h is consistent); nan where h is inf: no way to the goal
                np.fmax(weight, 0.0, out=weight)
                weight[~np.isfinite(h_here)] = np.inf
                data[low:high, slot] = weight
            return
        rows = rows[(rows >= low) & (rows < high)]
        if rows.size == 0:
            return
        neighbours = rows[:, None] + self.offsets[None, :]
        weight = (0.5 * self.lengths[None, :]) * (cost[rows][:, None] + cost[neighbours])
        diagonal = self.diagonal
        corner = (np.isfinite(cost[rows[:, None] + self.side_x[None, diagonal]])
                  & np.isfinite(cost[rows[:, None] + self.side_y[None, diagonal]]))
        weight[:, diagonal] = np.where(corner, weight[:, diagonal], np.inf)
        weight += h[neighbours] - h[rows][:, None]
        np.fmax(weight, 0.0, out=weight)
        weight[~np.isfinite(h[rows])] = np.inf
        data[rows] = weight


@dataclass
class SearchResult:
    """Outcome of a grid search.

    :param found: whether a path exists.
    :param cost: path cost [m] (the weighted eq. 12 summed); ``inf`` when not found.
    :param cells: padded flat indices of the path's cells, start to goal.
    :param expansions: nodes the search settled.
    :param g: (len(cells),) cost [m] from the start to each cell of the path.
    """

    found: bool
    cost: float
    cells: list[int] = field(default_factory=list)
    expansions: int = 0
    g: np.ndarray = field(default_factory=lambda: np.empty(0))


# -- planner ---------------------------------------------------------------------------------
@dataclass
class PlanResult:
    """A global plan.

    :param found: whether a path was found.
    :param reason: ``"ok"``, or why not: ``"start_blocked"``, ``"goal_blocked"``,
        ``"unreachable"``.
    :param waypoints: (M, 2) [m], from the start point to the goal point, after shortcutting;
        empty when not found.
    :param cost: grid path cost [m] between the start and goal cells (weighted eq. 12 summed).
    :param cells: padded flat cells of the grid path (start and goal cells included).
    :param expansions: nodes the search settled.
    """

    found: bool
    reason: str
    waypoints: np.ndarray
    cost: float = math.inf
    cells: list[int] = field(default_factory=list)
    expansions: int = 0


class AStarPlanner:
    """Plans on an :class:`OccupancyGrid`, keeping its graph's weights in step with the grid.

    :param grid: the occupancy grid.
    :param snap_distance: how far [m] a start or goal in a lethal cell may be moved to the
        nearest cell that is not (a robot brushing an obstacle, a goal closer to an obstacle
        than the robot radius); ``None`` means the grid's inflation plus two cells.
    :param backend: ``"auto"`` (numba where installed), ``"numba"`` or ``"numpy"``: see
        :func:`resolve_backend`.
    """

    def __init__(self, grid: OccupancyGrid, snap_distance: float | None = None,
                 backend: str = "auto") -> None:
        self.grid = grid
        self.snap_distance = (grid.inflation + 2.0 * grid.spec.resolution
                              if snap_distance is None else float(snap_distance))
        if not (math.isfinite(self.snap_distance) and self.snap_distance >= 0.0):
            raise ValueError(f"snap_distance: expected a distance >= 0 [m], got "
                             f"{self.snap_distance}")
        self.backend = resolve_backend(backend)
        self._graph: GridGraph | None = None

    def graph(self, goal_cell: int) -> GridGraph:
        """The search graph, synced with the grid's current cost and ``goal_cell``."""
        if self._graph is None:
            kind = KernelGraph if self.backend == "numba" else CostGraph
            self._graph = kind(self.grid.spec, self.grid.known_cost)
        self._graph.sync(self.grid.cost, goal_cell)
        return self._graph

    def plan(self, start: np.ndarray, goal: np.ndarray, shortcut: bool = True,
             bound: float | None = None) -> PlanResult:
        """Plan from ``start`` to ``goal`` (points [m]).

        :param shortcut: apply the cost-aware shortcutting to the waypoints.
        :param bound: an upper bound on the grid path cost [m] if one is known (it only
            speeds the search up; a bound below the optimum gives no path).
        """
        grid = self.grid
        spec = grid.spec
        start = np.asarray(start, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        empty = np.empty((0, 2))
        blocked = grid.blocked
        start_cell = spec.flat_of(start)
        start_snapped = bool(blocked[start_cell])
        if start_snapped:
            snapped = grid.nearest_free(start, self.snap_distance)
            if snapped is None:
                return PlanResult(False, "start_blocked", empty)
            start_cell = snapped
        goal_cell = spec.flat_of(goal)
        goal_snapped = bool(blocked[goal_cell])
        if goal_snapped:
            snapped = grid.nearest_free(goal, self.snap_distance)
            if snapped is None:
                return PlanResult(False, "goal_blocked", empty)
            goal_cell = snapped
        graph = self.graph(goal_cell)
        result = graph.search(start_cell, goal_cell, bound)
        if not result.found:  # the search has exhausted the start's component
            return PlanResult(False, "unreachable", empty, expansions=result.expansions)
        centres = spec.centres_of_flat(np.asarray(result.cells))
        g = result.g
        if shortcut:
            turns = _turns(np.asarray(result.cells))
            centres, g = self.shortcut(centres[turns], g[turns])
        points = np.vstack((start[None, :], centres, goal[None, :]))
        if shortcut:
            cost = grid.segment_cost
            # a true start or goal in a free cell joins the path directly when that costs no
            # more; one in a lethal cell keeps the short join to its snapped cell
            if not start_snapped and len(points) > 2 and cost(points[0], points[2]) <= (
                    cost(points[0], points[1]) + cost(points[1], points[2]) + 1e-9):
                points = np.delete(points, 1, axis=0)
            if not goal_snapped and len(points) > 2 and cost(points[-3], points[-1]) <= (
                    cost(points[-3], points[-2]) + cost(points[-2], points[-1]) + 1e-9):
                points = np.delete(points, -2, axis=0)
        return PlanResult(True, "ok", _drop_repeats(points), result.cost, result.cells,
                          result.expansions)

    def shortcut(self, points: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Greedy cost-aware shortcutting of a chain of cell centres with their path costs
        ``g`` [m]: from each kept point, go to the farthest later point whose straight segment
        costs no more than the chain between them (:meth:`OccupancyGrid.segment_cost`). The
        last point is tried first (the common case in open space), otherwise a bisection over
        the later points; consecutive points are joined by a straight or diagonal run of the
        grid path, so every kept segment is a tested one or a grid-path one."""
        if len(points) <= 2:
            return points, g
        cost = self.grid.segment_cost

        def cheaper(a: int, b: int) -> bool:
            return cost(points[a], points[b]) <= g[b] - g[a] + 1e-9

        kept = [0]
        anchor = 0
        last = len(points) - 1
        while anchor < last:
            if cheaper(anchor, last):
                anchor = last
            else:
                low, high = anchor + 1, last
                while high - low > 1:
                    middle = (low + high) // 2
                    if cheaper(anchor, middle):
                        low = middle
                    else:
                        high = middle
                anchor = low
            kept.append(anchor)
        return points[kept], g[kept]


def _turns(cells: np.ndarray) -> np.ndarray:
    """Indices of the cells of a grid path where it turns (first and last included)."""
    if len(cells) <= 2:
        return np.arange(len(cells))
    steps = np.diff(cells)
    turn = np.flatnonzero(steps[1:] != steps[:-1]) + 1
    return np.concatenate(([0], turn, [len(cells) - 1]))


def _drop_repeats(points: np.ndarray) -> np.ndarray:
    """Remove consecutive duplicate points."""
    if len(points) < 2:
        return points
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(np.abs(np.diff(points, axis=0)) > 1e-12, axis=1)
    return points[keep]


def warm_up(backend: str = "auto") -> float:
    """Plan once on a small grid, with and without sensed cells, so that the numba backend's
    kernels are compiled (or loaded from the on-disk cache) before anything is timed.

    :returns: the time it took [s] (numba's first-call compile, about a second or two, or the
        cache load; the numpy backend's small plans).
    """
    began = time.perf_counter()
    spec = GridSpec((3.0, 2.0), 0.1)
    grid = OccupancyGrid(spec, np.array([[1.5, 1.0, 0.3]]), 0.1)
    planner = AStarPlanner(grid, backend=backend)
    start, goal = np.array([0.3, 0.3]), np.array([2.7, 1.7])
    planner.plan(start, goal)
    grid.add_sensed(np.array([[2.0, 1.0]]))
    planner.plan(start, goal)
    planner.plan(start, goal, bound=10.0)
    return time.perf_counter() - began


# -- policy ----------------------------------------------------------------------------------
def steer(position: np.ndarray, target: np.ndarray, speed: float) -> np.ndarray:
    """Velocity command [m/s] of magnitude ``speed`` toward ``target`` (zero at the target)."""
    offset = target - position
    distance = math.hypot(offset[0], offset[1])
    if distance < 1e-9:
        return np.zeros(2)
    return offset * (speed / distance)


class AStarPolicy(PlanningPolicy):
    """Single-A* baseline: plan once on the known map, follow the path with a lookahead.

    The command points at the path point ``lookahead`` ahead of the robot's projection on the
    path, at full speed until ``slow_radius`` from the goal, then proportionally slower.

    :param resolution: grid cell side [m] (coarsened for large worlds:
        :meth:`agents.planners.occupancy.GridSpec.for_world`).
    :param cost_model: the cost map's function; ``CostModel()`` by default.
    :param lookahead: distance along the path [m] of the point the robot steers at.
    :param slow_radius: within this path distance of the goal [m] the speed falls linearly.
    :param replan_on_block: if True, lidar returns not explained by the known map are marked in
        the grid and the path is replanned when they block it; the default False is the pure
        baseline of section 4, which does not react to what it was not told about.
    """

    def __init__(self, resolution: float = DEFAULT_RESOLUTION,
                 cost_model: CostModel | None = None, lookahead: float = 0.4,
                 slow_radius: float = 0.5, replan_on_block: bool = False) -> None:
        super().__init__()
        for name, value in (("resolution", resolution), ("lookahead", lookahead),
                            ("slow_radius", slow_radius)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive distance [m], got {value}")
        self.resolution = float(resolution)
        self.cost_model = CostModel() if cost_model is None else cost_model
        self.lookahead = float(lookahead)
        self.slow_radius = float(slow_radius)
        self.replan_on_block = bool(replan_on_block)
        self.grid: OccupancyGrid | None = None
        self.planner: AStarPlanner | None = None
        self.mapper: LidarMapper | None = None
        self.watch: PathWatch | None = None

    def _on_reset(self, episode: EpisodeInfo) -> None:
        spec = GridSpec.for_world(episode.world_size, self.resolution)
        self.grid = OccupancyGrid(spec, episode.known_obstacles, episode.robot_radius,
                                  self.cost_model)
        self.planner = AStarPlanner(self.grid)
        self.mapper = LidarMapper(self.grid, episode) if self.replan_on_block else None
        self._plan(episode.start, "initial")

    def _plan(self, position: np.ndarray, trigger: str) -> None:
        if self.planner is None or self.episode is None or self.grid is None:
            raise RuntimeError("expected reset(info) before planning, got no episode")
        began = time.perf_counter_ns()
        result = self.planner.plan(position, self.episode.goal)
        self.adopt_plan(result.found, result.reason, result.waypoints, position, trigger,
                        timed_ms(began))
        self.watch = (PathWatch(self.follower, self.grid, near=0.0)
                      if self.follower is not None else None)
        if not result.found:
            self.stop(f"no_path: {result.reason}")

    def _act(self, perception: Perception) -> np.ndarray:
        position = perception.position
        if self.mapper is not None and self.status == "running":
            _, _, new_cells = self.mapper.update(position, perception.ranges,
                                                 perception.beam_directions, perception.heading)
            if (self.watch is not None and self.grid is not None
                    and self.watch.touched_by(new_cells, self.grid)):
                self._plan(position, "blocked")
        if self.follower is None or self.status != "running":
            return np.zeros(2)
        if self.episode is not None and self.episode.is_diff:
            return self.pursue(perception)  # regulated pure pursuit (agents.planners.unicycle)
        target, remaining = self.follower.carrot(position, self.lookahead)
        speed = self.episode.max_speed if self.episode is not None else 1.0
        return steer(position, target, speed * min(1.0, remaining / self.slow_radius))
