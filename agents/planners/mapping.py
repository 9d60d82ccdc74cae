"""Mapping from the lidar: the sensed layer of an occupancy grid kept in step with each scan."""

from __future__ import annotations

import functools
import importlib.util
import math
from types import ModuleType

import numpy as np

from agents.planners.occupancy import GridSpec, OccupancyGrid, _distinct, inflated_circles
from agents.planners.policy import EpisodeInfo, explained_by_map
from agents.planners.scan_filter import EXPLAINED_SIGMAS

RASTER_CELLS = 2_000_000  # the most cells of the raster that tells explained returns


@functools.cache
def _kernel() -> ModuleType | None:
    """:mod:`agents.planners.mapping_kernel` (imports numba), or None without numba."""
    if importlib.util.find_spec("numba") is None:
        return None
    from agents.planners import mapping_kernel

    return mapping_kernel


class LidarMapper:
    """Keeps an occupancy grid's sensed layer in step with the lidar (paper section 4, step 1:
    "information collection and map construction"), from evidence accumulated per cell.

    Every scan, each return that neither a wall nor a known obstacle explains adds
    ``hit_evidence`` to its cell (up to ``max_evidence``); a cell with positive evidence is a
    sensed obstacle of the grid. Each marked cell that a beam now passes through (its centre
    within half a cell of the beam and more than two cells short of the beam's return) loses
    ``miss_evidence``, and is unmarked when its evidence reaches zero (a mover that has gone).
    A cell with at least ``confirm_evidence`` (seen in that many scans) is *confirmed*: a beam
    passing through it counts only from within ``resolve_range`` of the robot, where
    neighbouring beams are at most the robot's diameter apart and so resolve a gap the robot
    could use. A beam from farther away may thread a gap narrower than the robot between
    marked cells and must not open it (the flip-flop of nested unknown U-traps: the gap looks
    open from afar, the robot drives to it, sees it closed, turns back, and from afar it opens
    again). So a fresh mark (a mover's return, a stray grazing return) is cleared by the next
    beam through it, and a confirmed obstacle only by repeated beams from close. Known
    obstacles are never touched.

    Whether a return is explained is read from a raster (cells of ``explained_tolerance / 2``,
    coarser for a world too large for that: at most ``RASTER_CELLS`` cells) marking every cell
    whose centre lies within ``explained_tolerance`` plus half a raster cell diagonal of a wall
    or known obstacle surface: every return within ``explained_tolerance`` of the known map is
    explained, and none farther than 1.7 raster cells beyond it.

    :param grid: the grid to update.
    :param episode: the episode (beam directions, map, ranges).
    :param explained_tolerance: distance [m] to a wall or known obstacle surface under which a
        return is explained by the map (widened by ``EXPLAINED_SIGMAS`` times the episode's
        ``range_std`` on a noisy lidar).
    :param hit_evidence: evidence a return adds to its cell.
    :param miss_evidence: evidence a beam passing through a marked cell takes away.
    :param confirm_evidence: evidence from which a cell is confirmed.
    :param max_evidence: the most evidence a cell holds (how many clearing beams a confirmed
        cell takes: ``max_evidence / miss_evidence``).
    :param resolve_range: distance [m] within which a beam clears a confirmed cell; ``None``
        means the robot's diameter over the angle between neighbouring beams (2.0 m for 32
        beams and a 0.2 m robot).
    :param join_distance: neighbouring unexplained returns closer than this [m] are joined by
        a segment whose cells are marked too (with half a hit's evidence: the next beam
        through clears them); ``None`` means 1.5 robot diameters. The beams of a scan sample a
        surface every ``range * beam angle`` (0.6 m at 3 m for 32 beams): an unknown wall seen
        from afar is a row of points with holes between them that the robot could not use and
        the planner would try one by one. A real gap this narrow, seen from afar, stays closed
        until a beam passes through it.
    """

    def __init__(self, grid: OccupancyGrid, episode: EpisodeInfo,
                 explained_tolerance: float = 0.05, hit_evidence: float = 1.0,
                 miss_evidence: float = 0.5, confirm_evidence: float = 2.0,
                 max_evidence: float = 3.0, resolve_range: float | None = None,
                 join_distance: float | None = None) -> None:
        for name, value in (("explained_tolerance", explained_tolerance),
                            ("hit_evidence", hit_evidence), ("miss_evidence", miss_evidence),
                            ("confirm_evidence", confirm_evidence),
                            ("max_evidence", max_evidence)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive number, got {value}")
        self.grid = grid
        self.episode = episode
        self.explained_tolerance = float(explained_tolerance)
        if episode.range_std:
            self.explained_tolerance += EXPLAINED_SIGMAS * episode.range_std
        self.hit_evidence = float(hit_evidence)
        self.miss_evidence = float(miss_evidence)
        self.confirm_evidence = float(confirm_evidence)
        self.max_evidence = float(max_evidence)
        self.keep_before_hit = 2.0 * grid.spec.resolution
        angles = episode.lidar_angles
        count = len(angles)
        self._spacing = 2.0 * math.pi / count if count else 0.0
        if resolve_range is None:
            resolve_range = (2.0 * episode.robot_radius / self._spacing if count
                             else episode.lidar_max_range)
        if not (math.isfinite(resolve_range) and resolve_range > 0.0):
            raise ValueError(f"resolve_range: expected a positive distance [m], got "
                             f"{resolve_range}")
        self.resolve_range = float(resolve_range)
        self.join_distance = (3.0 * episode.robot_radius if join_distance is None
                              else float(join_distance))
        self._following = np.roll(np.arange(count), -1)
        # samples every half cell along a segment as long as the join distance
        samples = max(2, math.ceil(self.join_distance / (0.5 * grid.spec.resolution)))
        self._between_t = np.linspace(0.0, 1.0, samples)[1:-1]
        self.evidence = np.zeros(grid.spec.padded_size, dtype=np.float32)
        # the cells whose evidence reached ``confirm_evidence`` in the last scan
        self.newly_confirmed = np.empty(0, dtype=np.intp)
        self._first_angle = float(angles[0]) if count else 0.0
        self._heading = 0.0  # the turn of this scan's beams from ``lidar_angles`` [rad]
        # evenly spread beams (the env's) let each sensed cell find its beam by its bearing
        # (also what the free-space evidence of slow movers needs)
        self.uniform = count > 1 and bool(np.allclose(
            np.angle(np.exp(1j * (angles - angles[0] - self._spacing * np.arange(count)))),
            0.0, atol=1e-9))
        self._raster: GridSpec | None = None
        self._explained = np.empty(0, dtype=bool)
        raster = GridSpec.for_world(tuple(episode.world_size), self.explained_tolerance / 2.0,
                                    RASTER_CELLS)
        reach = self.explained_tolerance + raster.resolution * math.sqrt(0.5)
        self._explained = inflated_circles(raster, episode.known_obstacles, reach).reshape(-1)
        self._raster = raster

    def confirm(self, cells: np.ndarray) -> None:
        """Raise marked cells to confirmed (the global layer's call for the cells that blocked
        its path: a route found blocked is not reopened by a beam from afar)."""
        cells = np.asarray(cells, dtype=np.intp)
        cells = cells[self.evidence[cells] > 0.0]
        self.evidence[cells] = np.maximum(self.evidence[cells], self.confirm_evidence)


    def confirmed(self, cells: np.ndarray) -> np.ndarray:
        """Whether each padded flat cell is a confirmed sensed obstacle."""
        return self.evidence[cells] >= self.confirm_evidence

    def explained(self, points: np.ndarray) -> np.ndarray:
        """Whether each return (N, 2) [m] is explained by the walls or the known map."""
        raster = self._raster
        if raster is None:
            return explained_by_map(self.episode, points, self.explained_tolerance)
        scaled = (points * (1.0 / raster.resolution)).astype(np.intp)
        columns = np.minimum(np.maximum(scaled[:, 0], 0), raster.columns - 1)
        rows = np.minimum(np.maximum(scaled[:, 1], 0), raster.rows - 1)
        return self._explained[rows * raster.columns + columns]

    def raster(self) -> tuple[float, int, int, np.ndarray] | None:
        """What :meth:`explained` reads, for a caller that computes many scans' lookups at
        once (the batched guided adapter): ``(1 / resolution, columns, rows, the flat raster
        of explained cells)``; a return at ``point`` is explained by
        ``raster[min(max(int(y * scale), 0), rows - 1) * columns + min(max(int(x * scale), 0),
        columns - 1)]`` (the truncation of ``astype(np.intp)``). ``None`` without a raster."""
        raster = self._raster
        if raster is None:
            return None
        return 1.0 / raster.resolution, raster.columns, raster.rows, self._explained

    def update(self, position: np.ndarray, ranges: np.ndarray,
               directions: np.ndarray | None = None, heading: float = 0.0,
               scan: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fold one scan into the grid: take evidence from the marked cells the beams see
        through, add evidence to the cells of the returns the map does not explain.

        :param directions: (n, 2) world-frame beam directions of this scan
            (:attr:`agents.planners.policy.Perception.beam_directions`); the episode's when
            ``None``.
        :param heading: the angle [rad] by which the beams are turned from the episode's
            ``lidar_angles`` (a diff robot's heading; 0 for holonomic).
        :param scan: ``(points, unexplained)``, this scan's hit points and unexplained returns
            as this method computes them first (``position + ranges * directions``; the hits,
            ``ranges < lidar_max_range * (1 - 1e-6)``, not explained by :meth:`raster`),
            computed by the caller for many scans at once; ``None``: computed here.
        :returns: (hit point of every beam (n, 2) [m], mask of the unexplained returns (n,),
            padded flat indices of the newly marked cells).
        """
        episode, grid = self.episode, self.grid
        if directions is None:
            directions = episode.beam_directions
        self._heading = heading
        if scan is None:
            hit = ranges < episode.lidar_max_range * (1.0 - 1e-6)
            points = position[None, :] + ranges[:, None] * directions
            unexplained = hit & ~self.explained(points)
        else:
            points, unexplained = scan
        self.newly_confirmed = np.empty(0, dtype=np.intp)
        if grid.sensed_cells.size:
            if self.uniform:
                seen = self._seen_by_bearing(position, ranges)
            else:
                seen = grid.seen_through(position, directions, ranges, self.keep_before_hit)
            if seen.any():
                self._miss(position, grid.sensed_cells[seen], grid.sensed_centres[seen])
        if unexplained.any():
            marked = points[unexplained]
            hit_cells = grid.spec.flat_of_points(marked)
            evidence = self.evidence
            # a cell hit by several beams of one scan gains the evidence once
            cells = _distinct(hit_cells)
            before = evidence[cells]
            evidence[cells] = np.minimum(before + self.hit_evidence, self.max_evidence)
            self.newly_confirmed = cells[(before < self.confirm_evidence)
                                         & (evidence[cells] >= self.confirm_evidence)]
            between, between_points = self._between(points, unexplained)
            if between.size:
                fresh = evidence[between] < self.hit_evidence
                between, between_points = between[fresh], between_points[fresh]
                evidence[between] = np.maximum(evidence[between], self.hit_evidence * 0.5)
                hit_cells = np.concatenate((hit_cells, between))
                marked = np.concatenate((marked, between_points))
            new_cells = grid.add_sensed_cells(hit_cells, marked)
        else:
            new_cells = np.empty(0, dtype=np.intp)
        return points, unexplained, new_cells

    def _between(self, points: np.ndarray, unexplained: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Cells of the segments joining neighbouring unexplained returns closer than
        ``join_distance`` (a surface the beams sampled at both ends; see the class docstring),
        their end cells excluded."""
        none = (np.empty(0, dtype=np.intp), np.empty((0, 2)))
        join = self.join_distance
        if join <= 0.0:
            return none
        following = self._following
        pair = unexplained & unexplained[following]
        if not pair.any():
            return none
        a = points[pair]
        b = points[following[pair]]
        gap = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
        keep = (gap <= join) & (gap > self.grid.spec.resolution)
        if not keep.any():
            return none
        a, b = a[keep], b[keep]
        t = self._between_t
        samples = (a[:, None, :] + (b - a)[:, None, :] * t[None, :, None]).reshape(-1, 2)
        return self.grid.spec.flat_of_points(samples), samples

    def _miss(self, position: np.ndarray, cells: np.ndarray, centres: np.ndarray) -> None:
        """Take evidence from marked cells a beam passed through (confirmed ones only when
        the beam came from within ``resolve_range``)."""
        evidence = self.evidence
        offsets = centres - position[None, :]
        close = offsets[:, 0] ** 2 + offsets[:, 1] ** 2 <= self.resolve_range ** 2
        counts = close | (evidence[cells] < self.confirm_evidence)
        if not counts.any():
            return
        cells = cells[counts]
        evidence[cells] -= self.miss_evidence
        gone = cells[evidence[cells] <= 0.0]
        if gone.size:
            evidence[gone] = 0.0
            self.grid.remove_sensed(gone)

    def forget_beyond(self, position: np.ndarray, distance: float) -> int:
        """Unmark the sensed cells farther than ``distance`` [m] from ``position`` and drop
        their evidence.

        :returns: how many were unmarked.
        """
        grid = self.grid
        if grid.sensed_cells.size == 0:
            return 0
        offsets = grid.sensed_centres - position[None, :]
        far = offsets[:, 0] ** 2 + offsets[:, 1] ** 2 > distance * distance
        if not far.any():
            return 0
        cells = grid.sensed_cells[far]
        self.evidence[cells] = 0.0
        return grid.remove_sensed(cells)

    def _seen_by_bearing(self, position: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """Mask over the sensed cells of those that their nearest beam (by bearing) passes
        through and goes on beyond by ``keep_before_hit``: within half a cell of its return for
        a fresh mark, within a quarter cell of it for a confirmed one
        (a beam grazing an obstacle passes within half a cell of the centres of the cells on
        its surface, not through the returns on it), and within half the angle between two
        beams for a cell marked between two returns (no beam passes through those from where
        they were seen: the two beams beyond them tell that the surface has gone). The
        small-angle distance to the beam, one beam per cell."""
        grid = self.grid
        reach = self.episode.lidar_max_range
        kernel = _kernel()
        if kernel is not None:  # the same mask in one compiled loop (mapping_kernel)
            first = self._first_angle + self._heading if self._heading else self._first_angle
            return kernel.seen_by_bearing(
                float(position[0]), float(position[1]), grid.sensed_points, grid.sensed_cells,
                self.evidence, ranges, float(reach), first, self._spacing,
                grid.spec.resolution, np.float32(self.confirm_evidence),
                np.float32(self.hit_evidence), self.keep_before_hit)
        return self._seen_by_bearing_numpy(position, ranges)

    def _seen_by_bearing_numpy(self, position: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        """:meth:`_seen_by_bearing` in numpy (without numba, and the kernel's reference)."""
        grid = self.grid
        reach = self.episode.lidar_max_range
        seen = np.zeros(grid.sensed_cells.size, dtype=bool)
        # only what lies within the lidar's reach can be seen through
        relative = grid.sensed_points - position
        within = np.flatnonzero(relative[:, 0] ** 2 + relative[:, 1] ** 2 < reach * reach)
        if within.size == 0:
            return seen
        seen[within] = self._seen_within(position, ranges, within, relative[within])
        return seen

    def _seen_within(self, position: np.ndarray, ranges: np.ndarray, within: np.ndarray,
                     relative: np.ndarray) -> np.ndarray:
        """:meth:`_seen_by_bearing` for the sensed cells ``within`` (indices), whose return
        points lie at ``relative`` to the robot."""
        grid = self.grid
        cells = grid.sensed_cells[within]
        evidence = self.evidence[cells]
        confirmed = evidence >= self.confirm_evidence
        x, y = relative[:, 0], relative[:, 1]
        distance = np.hypot(x, y)
        first = self._first_angle + self._heading if self._heading else self._first_angle
        offset = (np.arctan2(y, x) - first) * (1.0 / self._spacing)
        beam = np.rint(offset)
        across = np.abs(offset - beam) * (self._spacing * distance)
        beam = beam.astype(np.intp) % len(ranges)
        width = np.where(confirmed, 0.25, 0.5) * grid.spec.resolution
        inferred = evidence < self.hit_evidence
        if inferred.any():
            width = np.where(inferred, np.maximum(width, 0.5 * self._spacing * distance), width)
        beyond = distance < ranges[beam] - self.keep_before_hit
        if inferred.any():
            # both beams either side must go on beyond it
            other = (beam + np.where(offset - np.rint(offset) >= 0.0, 1, -1)) % len(ranges)
            beyond &= ~inferred | (distance < ranges[other] - self.keep_before_hit)
        return (across <= width) & beyond
