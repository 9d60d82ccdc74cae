"""Motion evidence from free space: a return where an earlier beam saw through is a mover's.

A static surface stops every beam that reaches it, scan after scan, so no beam of an earlier
scan can have passed through the place where it returns now. A mover walks into space the
lidar saw empty a moment ago: a beam of an earlier scan ran past the point where it now
returns. :class:`FreeSpaceMemory` keeps the last few scans (the robot's position, the world
bearing of the first beam and the ranges) and answers, for points of the current scan,
whether the two beams of a kept scan on either side of the point's bearing both went on at
least ``beyond`` past it. This is the classical test of moving-object detection on occupancy grids
(a hit in a cell seen free; Wang, Thorpe and Thrun, ICRA 2003), done on the raw beams of the
last scans instead of a grid, for the few points that ask.

It is evidence, not a velocity: it says *that* an object moves, not how fast; the tracker's
filter says how fast (:mod:`agents.planners.tracking`). It fires on movers that walk slower
than the tracker can tell from a static surface seen from a moving robot (whose visible part
slides as the robot drives by), and seldom on a static surface, whatever the robot does (the
two beams around a return of an obstacle wider than the beam spacing cannot both pass well
behind it; the end of a thin wall seen at a grazing angle sometimes fits between them: on
development seeds none of Unknown-Diff's 269 static tracks was flagged, some of Maze's were).
An occluded beam (one that ended short of the point) is no evidence either way.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FreeSpaceMemory"]


class FreeSpaceMemory:
    """The last ``scans`` scans' beams, for :meth:`seen_through`.

    :param scans: how many earlier scans to keep.
    :param beyond: both beams around the point's bearing must have gone on at least this
        far past it [m]: more than a static surface's depth between two beams (a beam grazing
        a surface passes close to its returns; the two beams around a return of a static
        obstacle the lidar resolves cannot both pass well behind it).
    :param reach: only scans taken within this of the point count [m]: beyond it a 0.35 m
        obstacle (the thinnest static obstacle of the suites) fits between two beams.
    """

    def __init__(self, scans: int = 8, beyond: float = 0.3, reach: float = 2.5) -> None:
        if isinstance(scans, bool) or not isinstance(scans, int) or scans < 1:
            raise ValueError(f"scans: expected an integer >= 1, got {scans!r}")
        for name, value in (("beyond", beyond), ("reach", reach)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive number, got {value}")
        self.scans = scans
        self.beyond = float(beyond)
        self.reach = float(reach)
        self._origins = np.zeros((scans, 2))
        self._starts = np.zeros(scans)
        self._ranges: np.ndarray | None = None  # (scans, n), allocated at the first scan
        self._count = 0  # scans kept
        self._next = 0  # the row the next scan overwrites

    def reset(self) -> None:
        """Forget every scan (a new episode)."""
        self._ranges = None
        self._count = self._next = 0

    def __len__(self) -> int:
        return self._count

    def push(self, position: np.ndarray, first_bearing: float, ranges: np.ndarray) -> None:
        """Keep this scan (after asking about its points: a scan is no evidence about
        itself): the robot ``position`` [m], the world bearing of beam 0 [rad] (the beams are
        evenly spread counter-clockwise over the full turn) and the ``ranges`` (n,) [m] (a beam
        that hit nothing: the maximum range)."""
        ranges = np.asarray(ranges, dtype=np.float64).reshape(-1)
        if self._ranges is None or self._ranges.shape[1] != len(ranges):
            if self._ranges is not None and self._count:
                raise ValueError(f"push: expected scans of {self._ranges.shape[1]} beams, got "
                                 f"{len(ranges)}")
            self._ranges = np.zeros((self.scans, len(ranges)))
        row = self._next
        self._origins[row, 0] = float(position[0])
        self._origins[row, 1] = float(position[1])
        self._starts[row] = float(first_bearing)
        self._ranges[row] = ranges
        self._next = (row + 1) % self.scans
        self._count = min(self._count + 1, self.scans)

    def seen_through(self, points: np.ndarray) -> np.ndarray:
        """(m,) bool: whether, in a kept scan taken within ``reach`` of each of the returns
        ``points`` (m, 2) [m], both beams on either side of the point's bearing went on at
        least ``beyond`` past it."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ranges = self._ranges
        if ranges is None or not self._count or not len(points):
            return np.zeros(len(points), dtype=bool)
        kept = self._count
        origins, ranges = self._origins[:kept], ranges[:kept]  # S, 2 and S, n
        count = ranges.shape[1]
        dx = points[None, :, 0] - origins[:, 0:1]  # S, m
        dy = points[None, :, 1] - origins[:, 1:2]
        distance = np.sqrt(dx * dx + dy * dy)
        bearing = np.arctan2(dy, dx) - self._starts[:kept, None]
        step = 2.0 * math.pi / count
        low = np.floor((bearing % (2.0 * math.pi)) / step).astype(np.intp) % count
        rows = np.arange(kept)[:, None]
        both = np.minimum(ranges[rows, low], ranges[rows, (low + 1) % count])
        return ((distance <= self.reach) & (both >= distance + self.beyond)).any(axis=0)
