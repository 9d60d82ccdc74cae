"""The cost grid shared by the grid planners (A* in :mod:`agents.planners.astar`, the global
layer of IAPF and DWA in :mod:`agents.planners.global_layer`).

Geometry
--------
The world ``[0, width] x [0, height]`` is cut into square cells of side ``resolution``; row ``i``
and column ``j`` is the cell whose centre is ``((j + 0.5) * resolution, (i + 0.5) * resolution)``.
A side the resolution does not divide gets one more cell, which reaches past the wall (and is
lethal there). :meth:`GridSpec.for_world` picks the resolution for a world: the requested one
(0.1 m by default), or the smallest whole multiple of it that keeps the grid within
``MAX_CELLS`` (300,000) cells, so that a 100 m x 100 m world is planned at 0.2 m and a 1,000 m
one at 1.9 m, in bounded memory (a few tens of MB) and time, rather than refused.

The cost function (a cost map instead of a hard safety margin)
---------------------------------------------------------------
Let ``rho`` be the *clearance* of the robot at a point: the distance from the robot disk's
surface to the nearest obstacle surface or wall (centre distance minus both radii). Each cell
gets a cost factor ``c >= 1`` (or is *lethal*):

- lethal, ``c = inf``, when the robot disk would touch an obstacle wherever its centre is in
  the cell, give or take ``lethal_tolerance`` (0.02 m): ``max over the cell of rho <
  lethal_tolerance``. The maximum is taken over 3 x 3 sample points of the cell, so a passage
  whose free band (for the robot's centre) is narrower than a cell still opens: a 0.5 m gap,
  0.1 m wider than the robot, is never closed by the grid;
- inflated, with ``e = max(0, rho_c - lethal_tolerance)`` the clearance beyond the tolerance
  at the cell's centre and ``D = inflation_distance`` (0.6 m), ``lambda = decay_length``
  (0.12 m), ``alpha = inflation_gain`` (1.0)::

      c(e) = 1 + alpha * (exp(-e / lambda) - exp(-D / lambda)) / (1 - exp(-D / lambda)),
             for e < D;   c = 1 for e >= D,

  an exponential decay from ``1 + alpha`` at contact to exactly 1 at ``D`` (continuous), as the
  inflation layer of ROS 2 Nav2 (``cost = 253 exp(-k (d - r_inscribed))``).

A* (:mod:`agents.planners.astar`) weighs each step of eq. (12) by the mean factor of the two
cells it joins, ``g(n) = g(n-1) + D(n-1, n) * (c(n-1) + c(n)) / 2``, so a path costs its length
where it keeps ``D`` of clearance and more where it squeezes by; the heuristic of eq. (13)
stays the Euclidean distance, admissible since ``c >= 1``. The path therefore keeps its
distance where there is room (with the defaults, hugging an obstacle at 0.05 m instead of
0.3 m costs as much as 0.2 m of extra length per metre) and goes through a narrow passage
when the detour costs more. ``alpha`` and ``lambda`` were set so that the paths on the paper
suite stay within 1% of the shortest (the benchmark's path / shortest), while a path between
two obstacles 1.2 m apart keeps to the middle.

Layers
------
- *known*: the static known obstacles of ``info["known_obstacles"]`` and the walls, computed
  once per episode from their exact geometry;
- *sensed*: the cells of lidar returns that the known map does not explain (*raw* cells), each
  holding its return as a point obstacle: a cell is lethal when each of its 3 x 3 samples is
  within ``robot_radius + lethal_tolerance`` of a sensed point or under the tolerance from
  the known layer (the known layer's rule); the inflation cost is stamped from the raw cells'
  centres. Marking and unmarking a raw cell touch only the list of raw cells; the
  cost array is rebuilt from the known layer and the raw cells' stamps (a few scatters) only
  when someone reads it after a change, which the planners do only to replan. Whether new raw
  cells block a path is decided from the cells themselves
  (:class:`agents.planners.following.PathWatch`), so the per-step cost does not depend on the
  map size. Which returns become raw cells, and when they are cleared, is decided by
  :class:`agents.planners.mapping.LidarMapper` from accumulated evidence.

The grid is stored padded by one lethal cell on each side and flattened (row-major): the eight
neighbours of flat cell ``n`` are ``n + offset`` with no bounds checks.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from dataclasses import dataclass
from types import ModuleType

import numpy as np

DEFAULT_RESOLUTION = 0.1  # [m]
MAX_CELLS = 300_000  # cells of a planning grid; a larger world gets a coarser resolution
SUBSAMPLES = 3  # sample points per cell side for the lethal test

_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class CostModel:
    """The cost function of the module docstring.

    :param lethal_tolerance: clearance [m] under which the robot is taken to touch (a
        position error allowance: the env detects contact to 0.01 m).
    :param inflation_distance: clearance beyond the tolerance [m] where the cost reaches 1.
    :param inflation_gain: alpha, the extra cost factor at contact (dimensionless).
    :param decay_length: lambda [m], the decay length of the exponential.
    """

    lethal_tolerance: float = 0.02  # [m]
    inflation_distance: float = 0.6  # [m]
    inflation_gain: float = 1.0
    decay_length: float = 0.12  # [m]

    def __post_init__(self) -> None:
        for name in ("inflation_distance", "decay_length"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive distance [m], got {value!r}")
        for name in ("lethal_tolerance", "inflation_gain"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")

    def factor(self, clearance: np.ndarray) -> np.ndarray:
        """Cost factor ``c`` (>= 1) of cells whose centre has clearance ``rho`` [m]; the lethal
        test is separate (:func:`known_cost`)."""
        excess = np.maximum(np.asarray(clearance, dtype=np.float64) - self.lethal_tolerance,
                            0.0)
        tail = math.exp(-self.inflation_distance / self.decay_length)
        shape = (np.exp(-excess / self.decay_length) - tail) / (1.0 - tail)
        return 1.0 + self.inflation_gain * np.maximum(shape, 0.0)

    @property
    def reach(self) -> float:
        """Clearance [m] beyond which an obstacle no longer changes the cost."""
        return self.lethal_tolerance + self.inflation_distance


@dataclass(frozen=True)
class GridSpec:
    """Geometry of a square-cell grid over the world.

    :param size: world width and height [m].
    :param resolution: cell side [m]; a side it does not divide gets one more cell.
    """

    size: tuple[float, float]
    resolution: float = DEFAULT_RESOLUTION  # [m]

    def __post_init__(self) -> None:
        size = tuple(float(v) for v in np.asarray(self.size, dtype=np.float64).reshape(-1))
        if len(size) != 2 or not all(math.isfinite(v) and v > 0.0 for v in size):
            raise ValueError(f"size: expected a positive finite [width, height], got {self.size}")
        resolution = float(self.resolution)
        if not (math.isfinite(resolution) and resolution > 0.0):
            raise ValueError(f"resolution: expected a positive cell side [m], got {resolution}")
        counts = [max(2, math.ceil(length / resolution - 1e-9)) for length in size]
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "resolution", resolution)
        columns, rows = counts
        # derived constants, kept off the dataclass fields (equality and repr ignore them)
        object.__setattr__(self, "_shape", (rows, columns))
        object.__setattr__(self, "_last_cell", np.array((columns - 1, rows - 1), dtype=np.intp))
        object.__setattr__(self, "_flat_weights", np.array((1, columns + 2), dtype=np.intp))

    @classmethod
    def for_world(cls, size: tuple[float, float] | np.ndarray,
                  resolution: float = DEFAULT_RESOLUTION, max_cells: int = MAX_CELLS
                  ) -> GridSpec:
        """The grid of a world: ``resolution``, or its smallest whole multiple that keeps the
        grid within ``max_cells`` cells (see the module docstring)."""
        spec = cls(tuple(np.asarray(size, dtype=np.float64).reshape(-1)), resolution)
        if max_cells < 4:
            raise ValueError(f"max_cells: expected at least 4, got {max_cells}")
        if spec.cells <= max_cells:
            return spec
        width, height = spec.size
        multiple = max(2, math.ceil(math.sqrt(width * height / max_cells) / spec.resolution))
        while True:
            coarse = cls(spec.size, spec.resolution * multiple)
            if coarse.cells <= max_cells:
                return coarse
            multiple += 1

    @property
    def columns(self) -> int:
        """Number of cells along x."""
        return self._shape[1]

    @property
    def rows(self) -> int:
        """Number of cells along y."""
        return self._shape[0]

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        return self._shape

    @property
    def cells(self) -> int:
        """Number of cells (unpadded)."""
        return self._shape[0] * self._shape[1]

    @property
    def padded_columns(self) -> int:
        """Row stride of the padded flat layout."""
        return self._shape[1] + 2

    @property
    def padded_size(self) -> int:
        """Length of the padded flat layout."""
        return (self._shape[0] + 2) * (self._shape[1] + 2)

    def cell_of(self, point: np.ndarray) -> tuple[int, int]:
        """(row, column) of the cell containing ``point`` [m], clipped to the grid."""
        column = min(self.columns - 1, max(0, math.floor(point[0] / self.resolution)))
        row = min(self.rows - 1, max(0, math.floor(point[1] / self.resolution)))
        return row, column

    def flat_of(self, point: np.ndarray) -> int:
        """Padded flat index of the cell containing ``point``."""
        row, column = self.cell_of(point)
        return (row + 1) * self.padded_columns + column + 1

    def flat_of_points(self, points: np.ndarray) -> np.ndarray:
        """Padded flat indices of the cells containing each of ``points`` (N, 2), clipped."""
        scaled = (points * (1.0 / self.resolution)).astype(np.intp)
        # truncation equals floor for the points inside the world; the clip catches the rest
        np.minimum(scaled, self._last_cell, out=scaled)
        np.maximum(scaled, 0, out=scaled)
        if len(scaled) <= 64:  # a tiny integer dot is cheapest; a large one is slow
            return scaled.dot(self._flat_weights) + (self.padded_columns + 1)
        return scaled[:, 1] * self.padded_columns + scaled[:, 0] + (self.padded_columns + 1)

    def centres_of_flat(self, flat: np.ndarray) -> np.ndarray:
        """World coordinates [m] of the centres of padded flat cells, (N, 2)."""
        return _centre_table(self.rows, self.columns, self.resolution)[flat]


@functools.lru_cache(maxsize=4)
def _centre_table(rows: int, columns: int, resolution: float) -> np.ndarray:
    """Centre [m] of every padded flat cell (padding cells lie half a cell outside)."""
    table = np.empty((rows + 2, columns + 2, 2))
    table[:, :, 0] = (np.arange(columns + 2) - 0.5) * resolution
    table[:, :, 1] = ((np.arange(rows + 2) - 0.5) * resolution)[:, None]
    table = table.reshape(-1, 2)
    table.flags.writeable = False
    return table


def _distinct(cells: np.ndarray) -> np.ndarray:
    """The distinct values of a small index array (a set beats ``np.unique`` below ~100)."""
    if cells.size > 64:
        return np.unique(cells)
    return np.array(sorted(set(cells.tolist())), dtype=np.intp)


@functools.cache
def _kernel() -> ModuleType | None:
    """:mod:`agents.planners.occupancy_kernel` (imports numba), or None without numba."""
    if importlib.util.find_spec("numba") is None:
        return None
    from agents.planners import occupancy_kernel

    return occupancy_kernel


def _samples(spec: GridSpec, robot_radius: float, subsamples: int
             ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(sample spacing [m], sample abscissae, ordinates, and the robot disk's clearance to the
    nearest vertical and horizontal wall at each) of :func:`clearance_field`."""
    k = int(subsamples)
    step = spec.resolution / k
    xs = (np.arange(spec.columns * k) + 0.5) * step
    ys = (np.arange(spec.rows * k) + 0.5) * step
    width, height = spec.size
    wall_x = np.minimum(xs, width - xs) - robot_radius
    wall_y = np.minimum(ys, height - ys) - robot_radius
    return step, xs, ys, wall_x, wall_y


def clearance_below(spec: GridSpec, circles: np.ndarray, robot_radius: float, reach: float,
                    threshold: float, strict: bool = False, subsamples: int = 1
                    ) -> np.ndarray:
    """``clearance_field(spec, circles, robot_radius, reach, subsamples) <= threshold`` (``<``
    if ``strict``), the same booleans; with numba (the fast extra) and ``reach > threshold``
    computed without the float field (a sample is below when one of its clearances is: the
    walls', or one circle's), which saves the field's allocation and the per-circle numpy
    calls (three of these per guided env's reset, the lidar mapper's raster of 800,000 cells
    among them)."""
    circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
    kernel = _kernel()
    if kernel is None or not reach > threshold:
        field = clearance_field(spec, circles, robot_radius, reach, subsamples)
        return field < threshold if strict else field <= threshold
    step, xs, ys, wall_x, wall_y = _samples(spec, robot_radius, subsamples)
    return kernel.circles_below(xs, ys, wall_x, wall_y, np.ascontiguousarray(circles),
                                float(robot_radius), float(reach), float(step),
                                float(threshold), bool(strict))


def clearance_field(spec: GridSpec, circles: np.ndarray, robot_radius: float, reach: float,
                    subsamples: int = 1) -> np.ndarray:
    """Clearance ``rho`` [m] of the robot disk at sample points of every cell: the distance from
    its surface to the nearest circle (K, 3: x, y, radius [m]) or wall, capped at ``reach``.

    :param subsamples: ``k``: the samples are the centres of a ``k x k`` split of each cell.
    :returns: (rows * k, columns * k) float64, the samples of cell (i, j) in the block
        ``[i k:(i + 1) k, j k:(j + 1) k]``.
    """
    step, xs, ys, wall_x, wall_y = _samples(spec, robot_radius, subsamples)
    field = np.minimum(wall_y[:, None], wall_x[None, :])
    np.minimum(field, reach, out=field)
    circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
    kernel = _kernel() if len(circles) else None
    if kernel is not None:  # the same field, the loop compiled (numba, the fast extra)
        kernel.circles_min(field, xs, ys, np.ascontiguousarray(circles), float(robot_radius),
                           float(reach), float(step))
        return field
    for x, y, radius in circles:
        extent = radius + robot_radius + reach
        # only the bounding box of the circle's reach is touched
        c0 = max(0, math.floor((x - extent) / step))
        c1 = min(len(xs), math.ceil((x + extent) / step) + 1)
        r0 = max(0, math.floor((y - extent) / step))
        r1 = min(len(ys), math.ceil((y + extent) / step) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        dx = xs[c0:c1] - x
        dy = ys[r0:r1] - y
        rho = np.sqrt(dy[:, None] ** 2 + dx[None, :] ** 2) - (radius + robot_radius)
        np.minimum(field[r0:r1, c0:c1], rho, out=field[r0:r1, c0:c1])
    return field


def inflated_circles(spec: GridSpec, circles: np.ndarray, inflation: float) -> np.ndarray:
    """Cells (rows, columns) whose centre lies within ``radius + inflation`` of a circle (K, 3:
    x, y, radius [m]) or within ``inflation`` of a wall."""
    return clearance_below(spec, circles, 0.0, inflation + spec.resolution, inflation)


def known_cost(spec: GridSpec, circles: np.ndarray, robot_radius: float, model: CostModel
               ) -> tuple[np.ndarray, np.ndarray]:
    """Cost factor of every cell (rows, columns) from the known circles and the walls: ``inf``
    where lethal (the maximum clearance over the cell's 3 x 3 samples is under the
    tolerance), ``model.factor`` of the centre's clearance elsewhere; and the samples
    (rows * 3, columns * 3) whose clearance is under the tolerance."""
    rows, columns = spec.shape
    k = SUBSAMPLES
    reach_lethal = model.lethal_tolerance + spec.resolution
    covered = clearance_below(spec, circles, robot_radius, reach_lethal, model.lethal_tolerance,
                              strict=True, subsamples=k)
    kernel = _kernel()
    lethal = (covered.reshape(rows, k, columns, k).all(axis=(1, 3)) if kernel is None
              else kernel.blocks_all(covered, k))
    centre = clearance_field(spec, circles, robot_radius, model.reach + spec.resolution)
    cost = model.factor(centre)
    cost[lethal] = np.inf
    return cost, covered


def disk_offsets(spec: GridSpec, radius: float) -> np.ndarray:
    """Padded flat offsets of the cells whose centres lie within ``radius`` [m] of a cell's
    centre (the stamp used to inflate one sensed cell)."""
    offsets, _ = _stamp(spec, radius)
    return offsets


def _stamp(spec: GridSpec, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(padded flat offsets, centre distances [m]) of the cells within ``radius`` of a cell."""
    reach = math.floor(radius / spec.resolution + 1e-9)
    d = np.arange(-reach, reach + 1)
    d_rows, d_columns = np.meshgrid(d, d, indexing="ij")
    distance = np.hypot(d_rows, d_columns) * spec.resolution
    inside = distance <= radius + 1e-12
    offsets = (d_rows[inside] * spec.padded_columns + d_columns[inside]).astype(np.intp)
    return offsets, distance[inside]


class OccupancyGrid:
    """Known + sensed cost in the padded flat layout (see the module docstring).

    :param spec: the grid geometry (at most ``MAX_CELLS`` cells; see
        :meth:`GridSpec.for_world`).
    :param known_obstacles: (K, 3) x, y, radius [m] of the static known obstacles.
    :param robot_radius: the robot's radius [m].
    :param cost_model: the cost function; ``CostModel()`` by default.
    """

    def __init__(self, spec: GridSpec, known_obstacles: np.ndarray, robot_radius: float,
                 cost_model: CostModel | None = None) -> None:
        if not (math.isfinite(robot_radius) and robot_radius > 0.0):
            raise ValueError(f"robot_radius: expected a positive radius [m], got {robot_radius}")
        if spec.cells > MAX_CELLS:
            raise ValueError(f"spec: expected at most {MAX_CELLS} cells, got {spec.rows} x "
                             f"{spec.columns} = {spec.cells} (a {spec.size[0]:g} x "
                             f"{spec.size[1]:g} m world at {spec.resolution:g} m); use "
                             f"GridSpec.for_world, which picks a coarser resolution")
        known = np.asarray(known_obstacles, dtype=np.float64)
        if known.size and (known.ndim != 2 or known.shape[1] != 3):
            raise ValueError(f"known_obstacles: expected shape (K, 3), got {known.shape}")
        self.spec = spec
        self.robot_radius = float(robot_radius)
        self.cost_model = CostModel() if cost_model is None else cost_model
        model = self.cost_model
        # a sensed cell is lethal within this distance of its centre [m]
        self.inflation = self.robot_radius + model.lethal_tolerance
        self.known_obstacles = known.reshape(-1, 3)
        rows, columns = spec.shape
        padded = np.full((rows + 2, columns + 2), np.inf)
        padded[1:-1, 1:-1], self._known_cover = known_cost(spec, self.known_obstacles,
                                                           self.robot_radius, model)
        self._known_cost = padded.reshape(-1)
        self._known_cost.flags.writeable = False
        self._known_blocked = ~np.isfinite(self._known_cost)
        self._known_blocked.flags.writeable = False
        self._cost = self._known_cost.copy()
        self._blocked = self._known_blocked.copy()
        self._cost_version = 0
        self._sensed_raw = np.zeros(spec.padded_size, dtype=bool)
        self._raw = np.empty(0, dtype=np.intp)
        self._raw_centres = np.empty((0, 2))
        self._raw_points = np.empty((0, 2))
        # how many sensed points cover each sample, and the cells they make lethal
        self._sample_count = np.zeros((spec.rows * SUBSAMPLES, spec.columns * SUBSAMPLES),
                                      dtype=np.int32)
        self._lethal_by_points = np.zeros(spec.padded_size, dtype=bool)
        self._dirty: list[np.ndarray] = []
        self._pending: list[tuple[np.ndarray, int]] = []
        # the samples (SUBSAMPLES per cell side) around a sensed point that it may cover
        step = spec.resolution / SUBSAMPLES
        reach = math.ceil(self.inflation / step) + 1
        d = np.arange(-reach, reach + 1)
        offsets = np.stack(np.meshgrid(d, d, indexing="ij"), -1).reshape(-1, 2)
        # a point anywhere in its sample reaches at most half a sample diagonal farther
        self._sample_offsets = offsets[np.hypot(offsets[:, 0], offsets[:, 1]) * step
                                       <= self.inflation + step * 1.5]
        # A stamp around a raw cell next to a wall may wrap into the far end of the previous or
        # next row of the flat layout; those cells are as close to the wall there as to the raw
        # cell, so their cost is already at least the stamp's. Indices beyond the array are
        # clipped to its first or last cell, a padding corner, lethal too.
        self._lethal_stamp = disk_offsets(spec, self.inflation - 1e-9)
        offsets, distance = _stamp(spec, self.robot_radius + model.reach)
        outside = distance >= self.inflation - 1e-9
        factor = model.factor(distance[outside] - self.robot_radius)
        # the stamp's cost rings, lowest factor first (each written over the ones before);
        # 12 rings at most, each at the highest factor of its cells (never below the function)
        inner = offsets[outside]
        order = np.argsort(factor)
        groups = np.array_split(order, min(12, max(1, len(order))))
        self._rings = [(inner[group], float(factor[group].max())) for group in groups
                       if len(group) and factor[group].max() > 1.0]
        self.version = 0

    # -- queries -----------------------------------------------------------------------------
    @property
    def cost(self) -> np.ndarray:
        """Flat padded cost factor (``inf`` lethal) of the known layer with every sensed cell's
        stamp. Rebuilt on demand after the sensed layer changed; treat it as read-only."""
        if self._cost_version != self.version:
            cost = self._known_cost.copy()
            raw = self._raw
            if raw.size:
                last = cost.size - 1
                for offsets, level in self._rings:
                    cells = (raw[:, None] + offsets[None, :]).reshape(-1)
                    np.clip(cells, 0, last, out=cells)
                    cost[cells] = np.maximum(cost[cells], level)
            lethal = self._sensed_lethal()
            if lethal.size:
                cost[lethal] = np.inf
            self._cost = cost
            self._blocked = ~np.isfinite(cost)
            self._cost_version = self.version
        return self._cost

    def _samples_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(flat sample indices, unpadded flat cell indices, index of the point) of the
        samples (``SUBSAMPLES`` per cell side) within ``inflation`` of each of ``points``
        [m]: what they cover."""
        spec = self.spec
        k = SUBSAMPLES
        step = spec.resolution / k
        rows, columns = spec.rows * k, spec.columns * k
        base = np.floor(points / step).astype(np.intp)
        sample = base[:, None, :] + self._sample_offsets[None, :, :]
        centre = (sample + 0.5) * step
        offsets = centre - points[:, None, :]
        inside = (offsets[..., 0] ** 2 + offsets[..., 1] ** 2 < self.inflation ** 2) & (
            sample[..., 0] >= 0) & (sample[..., 0] < columns) & (sample[..., 1] >= 0) & (
            sample[..., 1] < rows)
        sx, sy = sample[..., 0][inside], sample[..., 1][inside]
        owners = np.nonzero(inside)[0]
        return sy * columns + sx, (sy // k) * spec.columns + sx // k, owners

    def _cover(self, points: np.ndarray, sign: int) -> None:
        """Add (``sign`` 1) or take away (-1) the coverage of sensed points, when the cost is
        next read (a mark and its clearing between two replans then cost nothing each step)."""
        if len(points):
            self._pending.append((points, sign))

    def _sensed_lethal(self) -> np.ndarray:
        """Padded flat indices of the cells made lethal by the sensed points: every sample of
        the cell within ``inflation`` of a sensed point or under the known layer's tolerance
        (the known layer's rule, with the sensed points as obstacles of radius 0). Only the
        cells whose coverage changed since the last call are tested again."""
        spec = self.spec
        if self._pending:
            points = np.concatenate([points for points, _ in self._pending])
            signs = np.concatenate([np.full(len(points), sign, dtype=np.int32)
                                    for points, sign in self._pending])
            self._pending = []
            samples, cells, owners = self._samples_of(points)
            np.add.at(self._sample_count.reshape(-1), samples, signs[owners])
            self._dirty.append(cells)
        if self._dirty:
            k = SUBSAMPLES
            touched = np.unique(np.concatenate(self._dirty))
            self._dirty = []
            ty, tx = np.divmod(touched, spec.columns)
            covered = (self._known_cover.reshape(spec.rows, k, spec.columns, k)[ty, :, tx, :]
                       | (self._sample_count.reshape(spec.rows, k, spec.columns, k)
                          [ty, :, tx, :] > 0))
            lethal = covered.reshape(len(touched), -1).all(axis=1)
            self._lethal_by_points[(ty + 1) * spec.padded_columns + tx + 1] = lethal
        return np.flatnonzero(self._lethal_by_points)

    @property
    def blocked(self) -> np.ndarray:
        """Flat padded boolean array: True where the cell is lethal (treat it as read-only)."""
        if self._cost_version != self.version:
            _ = self.cost
        return self._blocked

    @property
    def free(self) -> np.ndarray:
        """Flat padded boolean array: True where the cell is not lethal."""
        return ~self.blocked

    @property
    def known_blocked(self) -> np.ndarray:
        """Flat padded lethal mask of the known layer alone (read-only)."""
        return self._known_blocked

    @property
    def known_cost(self) -> np.ndarray:
        """Flat padded cost factor of the known layer alone (read-only)."""
        return self._known_cost

    def blocked_grid(self) -> np.ndarray:
        """Lethal cells as (rows, columns), unpadded (a copy)."""
        rows, columns = self.spec.shape
        return self.blocked.reshape(rows + 2, columns + 2)[1:-1, 1:-1].copy()

    def cost_grid(self) -> np.ndarray:
        """Cost factors as (rows, columns), unpadded (a copy)."""
        rows, columns = self.spec.shape
        return self.cost.reshape(rows + 2, columns + 2)[1:-1, 1:-1].copy()

    def sensed_grid(self) -> np.ndarray:
        """Raw sensed (lidar-marked) cells as (rows, columns), unpadded (a copy)."""
        rows, columns = self.spec.shape
        return self._sensed_raw.reshape(rows + 2, columns + 2)[1:-1, 1:-1].copy()

    def _segment_cells(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
        spec = self.spec
        ax, ay, bx, by = float(a[0]), float(a[1]), float(b[0]), float(b[1])
        length = math.hypot(bx - ax, by - ay)
        count = max(2, math.ceil(length / (0.25 * spec.resolution)) + 1)
        t = np.arange(count) * (1.0 / (count - 1))
        scale = 1.0 / spec.resolution
        columns = (t * ((bx - ax) * scale) + ax * scale).astype(np.intp)
        rows = (t * ((by - ay) * scale) + ay * scale).astype(np.intp)
        width, height = spec.size
        if not (0.0 <= min(ax, bx) and max(ax, bx) < width and 0.0 <= min(ay, by)
                and max(ay, by) < height):  # a point outside: its samples go to the padding
            np.clip(columns, -1, spec.columns, out=columns)
            np.clip(rows, -1, spec.rows, out=rows)
        stride = spec.padded_columns
        return rows * stride + columns + (stride + 1), length

    def segment_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether every sample of segment ``a``-``b`` [m], taken every quarter cell, lies in
        a cell that is not lethal."""
        cells, _ = self._segment_cells(a, b)
        return not self.blocked[cells].any()

    def segment_cost(self, a: np.ndarray, b: np.ndarray) -> float:
        """Cost [m] of the straight segment ``a``-``b``: its length times the mean cost factor
        of its samples (every quarter cell); ``inf`` through a lethal cell."""
        cells, length = self._segment_cells(a, b)
        return float(self.cost[cells].mean()) * length

    def nearest_free(self, point: np.ndarray, max_distance: float) -> int | None:
        """Padded flat index of the non-lethal cell nearest to ``point`` within
        ``max_distance`` [m], or None."""
        spec = self.spec
        reach = math.ceil(max_distance / spec.resolution)
        row, column = spec.cell_of(point)
        r0, r1 = max(0, row - reach), min(spec.rows, row + reach + 1)
        c0, c1 = max(0, column - reach), min(spec.columns, column + reach + 1)
        stride = spec.padded_columns
        rows = np.arange(r0, r1)
        columns = np.arange(c0, c1)
        flat = (rows[:, None] + 1) * stride + (columns[None, :] + 1)
        xs = (columns + 0.5) * spec.resolution - point[0]
        ys = (rows + 0.5) * spec.resolution - point[1]
        distance2 = ys[:, None] ** 2 + xs[None, :] ** 2
        distance2 = np.where(self.blocked[flat] | (distance2 > max_distance ** 2), np.inf,
                             distance2)
        best = int(np.argmin(distance2))
        if not math.isfinite(distance2.flat[best]):
            return None
        return int(flat.flat[best])

    # -- sensed layer ------------------------------------------------------------------------
    @property
    def sensed_cells(self) -> np.ndarray:
        """Padded flat indices of the raw sensed cells (read-only use)."""
        return self._raw

    @property
    def sensed_centres(self) -> np.ndarray:
        """(M, 2) centres [m] of the raw sensed cells, aligned with ``sensed_cells``."""
        return self._raw_centres

    @property
    def sensed_points(self) -> np.ndarray:
        """(M, 2) obstacle point [m] of each raw sensed cell (the return that marked it),
        aligned with ``sensed_cells``."""
        return self._raw_points

    def add_sensed(self, points: np.ndarray) -> np.ndarray:
        """Mark the cells of lidar hit points (N, 2) [m] as sensed obstacles.

        :returns: padded flat indices of the raw cells that were not marked before.
        """
        if len(points) == 0:
            return np.empty(0, dtype=np.intp)
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return self.add_sensed_cells(self.spec.flat_of_points(points), points)

    def add_sensed_cells(self, cells: np.ndarray, points: np.ndarray | None = None
                         ) -> np.ndarray:
        """Mark padded flat cells as sensed obstacles.

        :param points: (N, 2) the obstacle point [m] in each cell (a lidar return); the cell's
            centre where None. A cell gets the first of its points.
        :returns: the cells that were not marked before.
        """
        cells = np.asarray(cells, dtype=np.intp)
        new = ~self._sensed_raw[cells]
        if not new.any():  # the usual case: every return falls in a cell already marked
            return cells[new]
        cells = cells[new]
        if points is None:
            points = self.spec.centres_of_flat(cells)
        else:
            points = np.asarray(points, dtype=np.float64).reshape(-1, 2)[new]
        if cells.size > 1:
            cells, first = np.unique(cells, return_index=True)
            points = points[first]
        self._sensed_raw[cells] = True
        self._raw = np.concatenate((self._raw, cells))
        self._raw_centres = np.concatenate((self._raw_centres, self.spec.centres_of_flat(cells)))
        self._raw_points = np.concatenate((self._raw_points, points))
        self._cover(points, 1)
        self.version += 1
        return cells

    def remove_sensed(self, cells: np.ndarray) -> int:
        """Unmark raw sensed cells (padded flat indices).

        :returns: how many were marked.
        """
        cells = np.asarray(cells, dtype=np.intp)
        cells = cells[self._sensed_raw[cells]]
        if cells.size == 0:
            return 0
        self._sensed_raw[cells] = False
        keep = self._sensed_raw[self._raw]
        self._cover(self._raw_points[~keep], -1)
        self._raw = self._raw[keep]
        self._raw_centres = self._raw_centres[keep]
        self._raw_points = self._raw_points[keep]
        self.version += 1
        return int(cells.size)

    def clear_seen_through(self, origin: np.ndarray, directions: np.ndarray,
                           ranges: np.ndarray, keep_before_hit: float) -> int:
        """Unmark the raw sensed cells that a beam now passes through (the obstacle moved).

        A beam passes through a cell when the cell's centre lies within half a cell of the beam
        and more than ``keep_before_hit`` [m] short of the beam's range.

        :param origin: beam origin [m].
        :param directions: (n, 2) unit beam directions.
        :param ranges: (n,) ranges [m] (the maximum range where there was no return).
        :returns: how many cells were unmarked.
        """
        if self._raw.size == 0:
            return 0
        through = self.seen_through(origin, directions, ranges, keep_before_hit)
        if not through.any():
            return 0
        return self.remove_sensed(self._raw[through])

    def seen_through(self, origin: np.ndarray, directions: np.ndarray, ranges: np.ndarray,
                     keep_before_hit: float) -> np.ndarray:
        """Mask over ``sensed_cells`` of the cells a beam passes through (the test of
        :meth:`clear_seen_through`)."""
        relative = self._raw_centres - origin[None, :]
        along = relative @ directions.T
        across = np.abs(relative[:, 0:1] * directions[None, :, 1]
                        - relative[:, 1:2] * directions[None, :, 0])
        seen = (along > 0.0) & (across <= 0.5 * self.spec.resolution) & (
            along < ranges[None, :] - keep_before_hit)
        return seen.any(axis=1)

    def forget_sensed_beyond(self, position: np.ndarray, distance: float) -> int:
        """Unmark the raw sensed cells farther than ``distance`` [m] from ``position``.

        :returns: how many were unmarked.
        """
        if self._raw.size == 0:
            return 0
        offsets = self._raw_centres - position[None, :]
        far = offsets[:, 0] ** 2 + offsets[:, 1] ** 2 > distance * distance
        return self.remove_sensed(self._raw[far]) if far.any() else 0

    def forget_sensed(self) -> None:
        """Drop the whole sensed layer (back to the known map)."""
        if self._raw.size:
            self._sensed_raw[:] = False
            self._raw = np.empty(0, dtype=np.intp)
            self._raw_centres = np.empty((0, 2))
            self._raw_points = np.empty((0, 2))
            self._sample_count[:] = 0
            self._lethal_by_points[:] = False
            self._dirty = []
            self._pending = []
            self.version += 1
