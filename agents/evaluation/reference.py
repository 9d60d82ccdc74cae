"""Exact shortest collision-free path for a disk robot among circular obstacles.

The benchmark reports every policy's path length over the *shortest possible* path, so that a
planner is judged against geometry, not against another planner. This module computes that
shortest path exactly.

Method (the tangent visibility graph, e.g. LaValle, *Planning Algorithms*, sec. 6.2.4, and
Latombe, *Robot Motion Planning*, ch. 4):

1. Configuration space. The robot is a disk of radius ``R``; growing every obstacle by ``R``
   (an obstacle of radius ``r`` becomes a disk of radius ``r + R``) and shrinking the world
   ``[0, W] x [0, H]`` to ``[R, W - R] x [R, H - R]`` turns it into a point. A path may touch an
   inflated disk or the shrunk rectangle, never enter them.
2. Shape of the optimum. A shortest path in a convex region with convex obstacles is a chain of
   straight segments, each tangent to the disks at its ends, and arcs along the disks' boundaries.
   It never bends at the rectangle (a taut string cannot wrap a convex boundary from inside) nor
   at a point where a disk meets the rectangle or another disk (free space is locally convex
   there), so these candidates suffice:

   * the segment start -> goal;
   * the two tangents from start and from goal to each disk;
   * the four bitangents of every pair of disks (two external; two internal if they are apart);
   * arcs along each disk between consecutive tangent points on it.

3. Validity. A tangent point inside another disk or outside the rectangle is dropped; a segment
   that enters a disk is dropped (endpoints are inside the convex rectangle, so the segment is
   too); an arc between consecutive tangent points is dropped if it enters another disk or leaves
   the rectangle (tested exactly with the angular intervals that those cover on the disk).
4. Dijkstra (``scipy.sparse.csgraph``) from start to goal over the graph of those segments and
   arcs. The result is the exact length, up to floating point; ``inf`` when the goal cannot be
   reached.

Bounded memory (the candidates are O(M^2), and testing each against every disk at once took
gigabytes from a few hundred disks on): the disks are paired in chunks, and each candidate
segment goes through three filters, cheapest first, none of which changes the answer:

* its tangent points must lie on free boundary (the covered arcs of each disk are merged into
  sorted angle intervals: a table of 256 bins per disk, then an exact search in the mixed
  bins); disks whose whole boundary is covered carry no tangent point at all;
* a segment at least ``reach`` long (the radius holding about 60 centres at the map's mean
  density) is dropped if, at either end, a neighbour within ``reach`` of the end disk blocks
  the tangent ray there. For a neighbour at distance D and bearing phi, the blocked tangent
  angles a of a ray leaving counter-clockwise form one interval, ``|D cos(a - phi) - r| < r_k``
  with the neighbour ahead, precomputed per disk and sense (:class:`_Shadows`); the interval is
  shrunk by margins far above rounding, so it only drops what the exact test would;
* the exact test, distance from each disk's centre to the segment, on the disks listed in a
  uniform grid near points sampled along the segment (a disk is listed in every cell within
  its radius plus half the sample spacing, so none that can touch the segment is missed), in
  windows that double in length, so that a segment leaves as soon as one disk blocks it.

The per-pair arithmetic is the same as testing every segment against every disk, and the old
dense implementation is kept in ``tests/evaluation/reference_oracle.py``: on 40 random maps
(mixed radii, overlaps, disks across walls, duplicates, grid-aligned ties) the lengths agree to
1e-12 and the paths point for point.

Bounded cost on large worlds (an ellipse cull, exact): every point ``p`` of a path of length
``L`` from ``s`` to ``g`` has ``|p - s| + |p - g| <= L``, so the path lies in the ellipse
``E_L`` with foci ``s`` and ``g``. A disk of centre ``c`` and inflated radius ``rho`` with
``|c - s| + |c - g| - 2 rho > L`` lies wholly outside ``E_L`` (every point of it has a focal sum
of at least that). From ``CULL_MIN_DISKS`` (256) disks on, the problem is first solved with only
the disks that meet ``E_B`` for a bound ``B`` (``1.05 |g - s|`` plus two of the largest radii). If
its answer ``L'`` is at most ``B``, it is the answer: removing disks cannot lengthen the shortest
path (``L* >= L'``), and the path found lies in ``E_B``, clear of every removed disk (by a margin),
so it is a path of the full problem (``L* <= L'``). Otherwise ``B`` grows (to ``1.02 L'``, at
least doubling its excess over ``|g - s|``) until the answer fits or no disk is left out. The
length agrees with the uncut solve to rounding (an arc may be cut at fewer tangent points, so
its pieces sum differently), and below 256 disks nothing changes at all.

Overlapping disks need no special case: their shared interior swallows the tangent points and
arcs that would cross it. Moving obstacles are not static geometry; callers leave them out.

Tested (``tests/evaluation/test_reference.py``) against analytic cases (no obstacle: the straight
line; one disk: tangent + arc + tangent) and on random maps against a 16-connected 0.025 m grid
whose paths are collision-free by construction: the exact length never exceeds a grid path, the
grid path pulled taut lands within 1% above it (0.34% at worst over 45 maps), and the exact path
itself, sampled, is collision-free.

Cost (one core of the 2-core development machine, CPU time; peak memory traced by
``tracemalloc``): 26 disks about 3 ms; 25 m x 20 m with 600 disks of radius 0.1 m 0.2 s and
40 MB (the dense version: ``MemoryError``), with 2,000 0.8 s and 80 MB; 100 m x 100 m with 400
disks of radius 0.5 m 0.35 s and 35 MB (the dense version: 18 s and 6 GB). Memory is the
chunks' (tens of MB) plus the graph of clear segments, which in a large, nearly empty world
grows towards 4 M^2 edges.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

__all__ = ["ReferencePath", "reference_length", "reference_path"]

# Geometric tolerance [m]: a point this close to a disk's boundary counts as touching, not inside.
TOLERANCE = 1e-9
# Dijkstra treats an edge of weight 0 as missing in some sparse layouts; coincident nodes get this.
_TINY_EDGE = 1e-12
_TWO_PI = 2.0 * np.pi
# Work sizes of the chunked steps; they bound the memory (about 100 bytes per unit).
_PAIR_CHUNK = 1 << 16  # disk pairs per bitangent batch (up to 4 bitangents each)
_SEGMENT_CHUNK = 1 << 16  # prefiltered segments per exact test
_TEST_CHUNK = 1 << 19  # (segment, disk) distance tests per batch
_DENSE_TESTS = 1 << 15  # below this many, every segment is tested against every disk
_MAX_CELLS = 1 << 20  # cells of the disk grid
CULL_MIN_DISKS = 256  # from this many disks on, the ellipse cull (see the module docstring)
_CULL_FIRST = 1.05  # the first bound B, over |goal - start|
_CULL_MARGIN = 1e-6  # [m] per metre of B: removed disks clear E_B by at least this much

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ReferencePath:
    """The shortest path: its length [m] and a dense polyline of it (N, 2) [m].

    ``points`` is empty when the goal is unreachable (``length`` is then ``inf``).
    """

    length: float
    points: FloatArray


@dataclass(frozen=True)
class _Problem:
    start: FloatArray
    goal: FloatArray
    centers: FloatArray  # (M, 2)
    radii: FloatArray  # (M,) inflated
    lower: FloatArray  # (2,) corner of the shrunk rectangle
    upper: FloatArray  # (2,)


def reference_length(
    start: ArrayLike,
    goal: ArrayLike,
    circles: ArrayLike,
    robot_radius: float,
    world_size: ArrayLike,
) -> float:
    """Length [m] of the shortest collision-free path of the robot disk from start to goal.

    :param start: robot centre at the start, (x, y) [m].
    :param goal: robot centre at the goal, (x, y) [m].
    :param circles: static obstacles, array (M, 3) of x, y, radius [m]; M may be 0.
    :param robot_radius: robot disk radius R [m], >= 0.
    :param world_size: (W, H) [m]; the world is [0, W] x [0, H] with walls on its border.
    :return: the exact length, or ``inf`` if the goal cannot be reached.
    :raises ValueError: on malformed input, or a start or goal that is inside an inflated
        obstacle or outside the shrunk world.
    """
    problem = _problem(start, goal, circles, robot_radius, world_size)
    return _solve_culled(problem, want_path=False).length


def reference_path(
    start: ArrayLike,
    goal: ArrayLike,
    circles: ArrayLike,
    robot_radius: float,
    world_size: ArrayLike,
    arc_step: float = 0.05,
) -> ReferencePath:
    """The shortest path itself (same arguments as :func:`reference_length`).

    :param arc_step: spacing [m] of the points that sample each arc of the returned polyline.
    """
    if not (np.isfinite(arc_step) and arc_step > 0):
        raise ValueError(f"expected arc_step > 0, got {arc_step!r}")
    problem = _problem(start, goal, circles, robot_radius, world_size)
    return _solve_culled(problem, want_path=True, arc_step=arc_step)


def _solve_culled(problem: _Problem, want_path: bool, arc_step: float = 0.05) -> ReferencePath:
    """:func:`_solve`, on the disks near the start-goal ellipse first when there are many (the
    exact cull of the module docstring)."""
    count = len(problem.radii)
    straight = float(np.hypot(*(problem.goal - problem.start)))
    if count < CULL_MIN_DISKS or straight == 0.0:
        return _solve(problem, want_path, arc_step)
    focal = (np.hypot(*(problem.centers - problem.start).T)
             + np.hypot(*(problem.centers - problem.goal).T) - 2.0 * problem.radii)
    bound = _CULL_FIRST * straight + 2.0 * float(problem.radii.max())
    while True:
        keep = focal <= bound + _CULL_MARGIN * (1.0 + bound)
        if keep.all():
            return _solve(problem, want_path, arc_step)
        inner = dataclasses.replace(problem, centers=problem.centers[keep],
                                    radii=problem.radii[keep])
        found = _solve(inner, want_path, arc_step)
        if found.length <= bound:
            return found
        grown = straight + 2.0 * (bound - straight)
        bound = max(grown, 1.02 * found.length) if np.isfinite(found.length) else grown


def _as_point(value: ArrayLike, name: str) -> FloatArray:
    point = np.asarray(value, dtype=np.float64)
    if point.shape != (2,) or not np.all(np.isfinite(point)):
        raise ValueError(f"expected {name} as 2 finite numbers, got {value!r}")
    return point


def _problem(
    start: ArrayLike,
    goal: ArrayLike,
    circles: ArrayLike,
    robot_radius: float,
    world_size: ArrayLike,
) -> _Problem:
    start_point = _as_point(start, "start")
    goal_point = _as_point(goal, "goal")
    size = _as_point(world_size, "world_size")
    if np.any(size <= 0):
        raise ValueError(f"expected a positive world_size, got {size.tolist()}")
    if not (np.isfinite(robot_radius) and robot_radius >= 0):
        raise ValueError(f"expected robot_radius >= 0, got {robot_radius!r}")
    obstacles = np.asarray(circles, dtype=np.float64)
    if obstacles.size == 0:
        obstacles = obstacles.reshape(0, 3)
    if obstacles.ndim != 2 or obstacles.shape[1] != 3:
        raise ValueError(f"expected circles of shape (M, 3), got {obstacles.shape}")
    if not np.all(np.isfinite(obstacles)) or np.any(obstacles[:, 2] <= 0):
        raise ValueError("expected finite circles with positive radii, got a bad row")
    lower = np.full(2, float(robot_radius))
    upper = size - robot_radius
    if np.any(lower > upper):
        raise ValueError(
            f"expected a robot that fits the world {size.tolist()}, got radius {robot_radius}"
        )
    centers = obstacles[:, :2].copy()
    radii = obstacles[:, 2] + robot_radius
    for name, point in (("start", start_point), ("goal", goal_point)):
        if np.any(point < lower - TOLERANCE) or np.any(point > upper + TOLERANCE):
            raise ValueError(
                f"expected {name} at least robot_radius from the walls, got {point.tolist()}"
            )
        inside = np.flatnonzero(np.hypot(*(centers - point).T) < radii - TOLERANCE)
        if inside.size:
            raise ValueError(
                f"expected {name} outside every obstacle inflated by robot_radius, got "
                f"{point.tolist()} inside obstacle {int(inside[0])}"
            )
    return _Problem(start_point, goal_point, centers, radii, lower, upper)


def _unit(angle: FloatArray) -> FloatArray:
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


_ANGLE_TOLERANCE = 1e-9


# Bins per turn of the table that answers most angle queries without a search.
_ANGLE_BINS = 256
_BIN_WIDTH = _TWO_PI / _ANGLE_BINS
_OUT, _IN, _MIXED = 0, 1, 2


@dataclass(frozen=True)
class _AngleSets:
    """Unions of open intervals of angles, one union per owner (a disk, or a disk and a sense).

    Each interval ``(lower, upper)``, shorter than a turn, is split in two pieces
    ``(lower, 2 pi + 1)`` and ``(-1, upper - 2 pi)`` where it crosses angle 0 (after a whole
    turn is taken off its ends). ``key`` holds the pieces as ``owner + 1j * lower`` sorted
    (complex numbers compare lexicographically, so ``searchsorted`` on them is exact), ``upper``
    their upper ends and ``reach`` the running maximum of ``owner + 1j * upper`` in that order.
    An angle is in the union iff the last piece of its owner that starts before it reaches
    beyond it.

    ``table[owner * _ANGLE_BINS + bin]`` says whether a bin of angles lies inside the union,
    outside it, or is mixed (with a margin for rounding): only mixed bins need the search.
    """

    key: NDArray[np.complex128]
    upper: FloatArray
    reach: NDArray[np.complex128]
    table: NDArray[np.int8]

    @classmethod
    def build(
        cls, owner: NDArray[np.int64], lower: FloatArray, upper: FloatArray, owners: int
    ) -> _AngleSets:
        """:param owner: owner of each interval, in [0, owners); ``lower``, ``upper``: its ends
        [rad], with ``upper - lower`` under 2 pi (empty intervals are dropped)."""
        used = upper > lower
        owner, lower, upper = owner[used], lower[used], upper[used]
        turns = np.floor(lower / _TWO_PI)
        shifted = turns != 0
        lower = np.where(shifted, lower - turns * _TWO_PI, lower)
        crosses = np.where(shifted, upper - turns * _TWO_PI, upper) > _TWO_PI
        whole = ~crosses
        piece_owner = np.concatenate([owner[whole], owner[crosses], owner[crosses]])
        start = np.concatenate(
            [lower[whole], lower[crosses], np.full(int(crosses.sum()), -1.0)]
        )
        end = np.concatenate(
            [
                np.where(shifted, upper - turns * _TWO_PI, upper)[whole],
                np.full(int(crosses.sum()), _TWO_PI + 1.0),
                upper[crosses] - (turns[crosses] + 1.0) * _TWO_PI,
            ]
        )
        order = np.lexsort((start, piece_owner))
        piece_owner, start, end = piece_owner[order], start[order], end[order]
        key = piece_owner + 1j * start
        reach = np.maximum.accumulate(piece_owner + 1j * end) if len(end) else key
        return cls(key, end, reach, _bin_table(key, reach, owners))

    def contains(self, owner: NDArray[np.int64], angles: FloatArray) -> NDArray[np.bool_]:
        """Whether each angle [rad, in [0, 2 pi]] lies in its owner's union."""
        bins = np.clip(np.floor(angles / _BIN_WIDTH), 0, _ANGLE_BINS - 1).astype(np.int64)
        state = self.table[owner * _ANGLE_BINS + bins]
        inside = state == _IN
        mixed = np.flatnonzero(state == _MIXED)
        query = owner[mixed] + 1j * angles[mixed]
        before = np.searchsorted(self.key, query, side="left") - 1
        # A piece of an earlier owner reaches less far than any angle of this one.
        inside[mixed] = (before >= 0) & (self.reach[np.maximum(before, 0)] > query)
        return inside


def _bin_table(
    key: NDArray[np.complex128], reach: NDArray[np.complex128], owners: int
) -> NDArray[np.int8]:
    """The bins that the merged runs of pieces cover wholly (_IN), touch (_MIXED) or miss."""
    table = np.zeros(owners * _ANGLE_BINS, dtype=np.int8)
    if len(key) == 0:
        return table
    # A run of overlapping pieces starts where a piece starts beyond all before it.
    starts = np.flatnonzero(np.concatenate([[True], key[1:] >= reach[:-1]]))
    run_owner = key[starts].real.astype(np.int64)
    run_lower = key[starts].imag
    run_upper = reach[np.concatenate([starts[1:], [len(key)]]) - 1].imag
    margin = 1e-9
    base = run_owner * _ANGLE_BINS
    last = _ANGLE_BINS - 1
    for state, first, final in (
        (_MIXED, np.floor((run_lower - margin) / _BIN_WIDTH),
         np.floor((run_upper + margin) / _BIN_WIDTH)),
        (_IN, np.ceil((run_lower + margin) / _BIN_WIDTH),
         np.floor((run_upper - margin) / _BIN_WIDTH) - 1),
    ):
        # Clipped to the turn; a run past its end (first beyond last) marks nothing.
        first = np.clip(first, 0, last + 1).astype(np.int64)
        final = np.clip(final, -1, last).astype(np.int64)
        ok = final >= first
        # Runs of one owner are disjoint: mark their bins with a difference array.
        marks = np.zeros(len(table) + 1, dtype=np.int64)
        np.add.at(marks, base[ok] + first[ok], 1)
        np.add.at(marks, base[ok] + final[ok] + 1, -1)
        table[np.cumsum(marks[:-1]) > 0] = state
    return table


@dataclass(frozen=True)
class _CoveredArcs:
    """Arcs of each inflated disk's boundary that are not free space.

    ``swallowed[i]``: disk i's whole boundary lies inside one other disk or outside the shrunk
    rectangle. ``owner[k]`` and ``middle[k]``: the k-th covered arc belongs to disk ``owner[k]``
    (sorted) and is centred on angle ``middle[k]`` in [0, 2 pi). A boundary point of disk i at
    angle a is covered when it lies strictly inside a covered arc, ``|a - middle| < half_width -
    _ANGLE_TOLERANCE`` (angles modulo 2 pi): ``sets`` holds those open intervals.
    """

    swallowed: NDArray[np.bool_]
    owner: NDArray[np.int64]
    middle: FloatArray
    sets: _AngleSets

    def free(self, disks: NDArray[np.int64], angles: FloatArray) -> NDArray[np.bool_]:
        """Whether the boundary point of each disk at each angle [rad, in [0, 2 pi]] is free."""
        return ~self.swallowed[disks] & ~self.sets.contains(disks, angles)

    def live(self) -> NDArray[np.bool_]:
        """Disks with some free boundary point: only these can carry a tangent point.

        The uncovered set of a boundary is closed, so if it is not empty its lowest angle is 0
        or the upper end of a covered piece: testing those candidates is exact.
        """
        alive = ~self.swallowed
        disks = self.sets.key.real.astype(np.int64)
        below_turn = self.sets.upper < _TWO_PI
        with_pieces = np.unique(disks)
        probe_disks = np.concatenate([with_pieces, disks[below_turn]])
        probe_angles = np.concatenate([np.zeros(len(with_pieces)), self.sets.upper[below_turn]])
        some_free = np.zeros(len(alive), dtype=bool)
        some_free[probe_disks[self.free(probe_disks, probe_angles)]] = True
        no_pieces = np.ones(len(alive), dtype=bool)
        no_pieces[with_pieces] = False
        return alive & (no_pieces | some_free)


def _covered_arcs(problem: _Problem) -> _CoveredArcs:
    centers, radii = problem.centers, problem.radii
    count = len(radii)
    swallowed = np.zeros(count, dtype=bool)
    owners: list[NDArray[np.int64]] = []
    middles: list[FloatArray] = []
    halves: list[FloatArray] = []
    if count >= 2:
        # Only disks closer than the sum of their radii interact: a k-d tree finds those pairs.
        pairs = cKDTree(centers).query_pairs(2.0 * float(radii.max()), output_type="ndarray")
        owner = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
        other = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
        delta = centers[other] - centers[owner]
        dist = np.hypot(delta[:, 0], delta[:, 1])
        r_i, r_j = radii[owner], radii[other]
        # Disk i inside disk j (strictly, so that two identical disks do not remove each other).
        swallowed[owner[dist < r_j - r_i - TOLERANCE]] = True
        crossing = (dist < r_i + r_j - TOLERANCE) & (dist > np.abs(r_i - r_j))
        owner, other, d = owner[crossing], other[crossing], dist[crossing]
        cos_half = (radii[owner] ** 2 + d**2 - radii[other] ** 2) / (2.0 * radii[owner] * d)
        owners.append(owner)
        middles.append(np.arctan2(delta[crossing, 1], delta[crossing, 0]))
        halves.append(np.arccos(np.clip(cos_half, -1.0, 1.0)))
    # Walls: the part of disk i beyond a wall line, seen from the centre along the wall's normal.
    walls = (
        (np.pi, centers[:, 0] - problem.lower[0]),
        (0.0, problem.upper[0] - centers[:, 0]),
        (-0.5 * np.pi, centers[:, 1] - problem.lower[1]),
        (0.5 * np.pi, problem.upper[1] - centers[:, 1]),
    )
    for normal, inner_distance in walls:
        ratio = inner_distance / radii
        swallowed |= ratio <= -1.0
        cut = np.flatnonzero((ratio < 1.0 - TOLERANCE) & (ratio > -1.0))
        owners.append(cut)
        middles.append(np.full(len(cut), normal))
        halves.append(np.arccos(ratio[cut]))
    owner_all = np.concatenate(owners).astype(np.int64)
    order = np.argsort(owner_all, kind="stable")
    owner_all = owner_all[order]
    middle_all = np.mod(np.concatenate(middles), _TWO_PI)[order]
    open_half = np.concatenate(halves)[order] - _ANGLE_TOLERANCE
    sets = _AngleSets.build(
        owner_all, middle_all - open_half, middle_all + open_half, count
    )
    return _CoveredArcs(swallowed, owner_all, middle_all, sets)


# The shadows' safety margins: a shadow only holds angles whose tangent ray passes this far
# inside the neighbour [m] and ahead of the tangent point [rad], and it is shrunk by an angle
# [rad] above the rounding of arccos near +-1 (about 5e-8), so that what it prunes the exact
# test would reject too.
_SHADOW_DEPTH = 1e-5
_SHADOW_AHEAD = 1e-6
_SHADOW_SHRINK = 1e-7
# Neighbours per disk that the shadows consider, on average.
_SHADOW_NEIGHBOURS = 60


@dataclass(frozen=True)
class _Shadows:
    """Which tangent rays the near neighbours of a disk block, to discard most long segments
    before the exact test.

    The tangent ray at angle a of disk i starts at ``c_i + r_i u(a)`` and runs along
    ``+-perp(u(a))`` (sense 0: counter-clockwise, +; sense 1: -). A neighbour k whose centre is
    within ``reach`` of ``c_i``, at distance D and bearing phi, blocks every such ray longer than
    D whose line passes strictly inside it, ``|D cos(a - phi) - r_i| < r_k``, with k ahead,
    ``sin(phi - a) > 0`` (sense 0) or ``< 0`` (sense 1): one interval of ``a`` per neighbour
    and sense, ``phi - arccos(lo) .. phi - arccos(hi)`` (sense 0; its mirror image for sense 1)
    with ``lo = (r_i - r_k) / D`` and ``hi = (r_i + r_k) / D``. ``sets`` holds their unions with
    owner ``2 i + sense``.
    """

    reach: float  # [m]
    sets: _AngleSets

    @classmethod
    def build(cls, problem: _Problem) -> _Shadows:
        centers, radii = problem.centers, problem.radii
        count = len(radii)
        width, height = problem.upper + problem.lower
        # A radius that holds about _SHADOW_NEIGHBOURS centres at the map's mean density.
        reach = float(np.sqrt(_SHADOW_NEIGHBOURS * width * height / (np.pi * max(count, 1))))
        reach = max(reach, 2.0 * float(radii.max()) if count else 0.0)
        none = np.zeros(0, dtype=np.int64)
        if count < 2:
            return cls(reach, _AngleSets.build(none, np.zeros(0), np.zeros(0), 2 * count))
        pairs = cKDTree(centers).query_pairs(reach, output_type="ndarray")
        owner = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
        other = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
        delta = centers[other] - centers[owner]
        dist = np.maximum(np.hypot(delta[:, 0], delta[:, 1]), 1e-300)
        bearing = np.arctan2(delta[:, 1], delta[:, 0])
        r_i, r_k = radii[owner], radii[other] - _SHADOW_DEPTH
        far = np.arccos(np.clip((r_i - r_k) / dist, -1.0, 1.0))  # psi = -far .. -near
        near = np.arccos(np.clip((r_i + r_k) / dist, -1.0, 1.0))
        far = np.minimum(far, np.pi - _SHADOW_AHEAD) - _SHADOW_SHRINK
        near = np.maximum(near, _SHADOW_AHEAD) + _SHADOW_SHRINK
        counter = _AngleSets.build(
            np.concatenate([2 * owner, 2 * owner + 1]),
            np.concatenate([bearing - far, bearing + near]),
            np.concatenate([bearing - near, bearing + far]),
            2 * count,
        )
        return cls(reach, counter)

    def blocked(
        self, disks: NDArray[np.int64], angles: FloatArray, sense: NDArray[np.int8]
    ) -> NDArray[np.bool_]:
        """Whether a neighbour blocks the tangent ray from each disk at each angle [rad] in
        ``sense`` (0: counter-clockwise, 1: clockwise), for segments at least ``reach`` long."""
        return self.sets.contains(2 * disks + sense, angles)


@dataclass(frozen=True)
class _DiskGrid:
    """A uniform grid over the world in which each disk is listed in every cell within
    ``radius + spacing / 2`` of it, so that the disks listed in the cells of points sampled
    every ``spacing`` along a segment include every disk that the segment comes within
    ``radius`` of (the nearest sample is within ``spacing / 2`` of any point of the segment).
    """

    spacing: float  # [m], also the cell size
    columns: int
    rows: int
    cell_start: NDArray[np.int64]  # (columns * rows + 1,): CSR offsets into ``disks``
    cell_count: NDArray[np.int64]  # (columns * rows,): disks listed per cell
    disks: NDArray[np.int64]

    @classmethod
    def build(cls, problem: _Problem) -> _DiskGrid:
        width, height = problem.upper + problem.lower  # the world's size
        radii = problem.radii
        # About one radius: a segment is usually blocked within a few samples in clutter, and
        # the cells stay few enough to hold few disks each in open maps.
        spacing = float(np.median(radii)) if len(radii) else max(width, height)
        spacing = max(spacing, float(np.sqrt(width * height / _MAX_CELLS)))
        columns = max(int(np.ceil(width / spacing)), 1)
        rows = max(int(np.ceil(height / spacing)), 1)
        reach = radii + 0.5 * spacing + 1e-9 * (1.0 + radii)
        first_col = np.clip(np.floor((problem.centers[:, 0] - reach) / spacing), 0, columns - 1)
        last_col = np.clip(np.floor((problem.centers[:, 0] + reach) / spacing), 0, columns - 1)
        first_row = np.clip(np.floor((problem.centers[:, 1] - reach) / spacing), 0, rows - 1)
        last_row = np.clip(np.floor((problem.centers[:, 1] + reach) / spacing), 0, rows - 1)
        span_col = (last_col - first_col + 1).astype(np.int64)
        span_row = (last_row - first_row + 1).astype(np.int64)
        per_disk = span_col * span_row
        disk = np.repeat(np.arange(len(radii), dtype=np.int64), per_disk)
        local = np.arange(len(disk), dtype=np.int64) - np.repeat(
            np.cumsum(per_disk) - per_disk, per_disk
        )
        col = first_col.astype(np.int64)[disk] + local // span_row[disk]
        row = first_row.astype(np.int64)[disk] + local % span_row[disk]
        cell = col * rows + row
        order = np.argsort(cell, kind="stable")
        cell_count = np.bincount(cell, minlength=columns * rows).astype(np.int64)
        cell_start = np.zeros(columns * rows + 1, dtype=np.int64)
        np.cumsum(cell_count, out=cell_start[1:])
        return cls(spacing, columns, rows, cell_start, cell_count, disk[order])

    def segments_clear(
        self, seg_a: FloatArray, seg_b: FloatArray, centers: FloatArray, radii: FloatArray
    ) -> NDArray[np.bool_]:
        """For each segment a -> b (rows), whether it stays outside every disk (touching
        allowed), testing only the disks listed near its samples.

        The samples are visited in windows that double in length, from a's end, and a segment
        leaves the work as soon as one disk blocks it: in clutter most do within a few samples.
        """
        count = len(seg_a)
        blocked = np.zeros(count, dtype=bool)
        if count == 0 or len(centers) == 0:
            return ~blocked
        direction = seg_b - seg_a
        if count * len(centers) <= _DENSE_TESTS:  # few enough to test every disk at once
            return np.all(
                _pairs_clear(seg_a[:, None], direction[:, None], centers[None], radii[None]),
                axis=1,
            )
        steps = np.maximum(
            np.ceil(np.hypot(direction[:, 0], direction[:, 1]) / self.spacing), 1.0
        ).astype(np.int64)
        done = np.zeros(count, dtype=np.int64)  # samples 0 .. done - 1 are tested
        active = np.arange(count, dtype=np.int64)
        window = 4
        while len(active):
            take = np.minimum(steps[active] + 1 - done[active], window)
            # Batches of segments whose samples fit the budget (each sample lists a few disks).
            ends = np.cumsum(take)
            limit = max(_TEST_CHUNK // 8, 1)
            cuts = np.searchsorted(ends, np.arange(limit, int(ends[-1]), limit), side="left")
            for part in np.split(np.arange(len(active)), np.unique(cuts + 1)):
                if len(part):
                    self._test_samples(
                        active[part], take[part], done, steps, seg_a, direction, centers,
                        radii, blocked,
                    )
            done[active] += take
            active = active[~blocked[active] & (done[active] <= steps[active])]
            window *= 2
        return ~blocked

    def _test_samples(
        self,
        segments: NDArray[np.int64],
        take: NDArray[np.int64],
        done: NDArray[np.int64],
        steps: NDArray[np.int64],
        seg_a: FloatArray,
        direction: FloatArray,
        centers: FloatArray,
        radii: FloatArray,
        blocked: NDArray[np.bool_],
    ) -> None:
        """Mark in ``blocked`` the segments that a disk listed at one of their next samples
        blocks: samples ``done .. done + take - 1`` of each of ``segments``."""
        segment = np.repeat(segments, take)
        index = done[segment] + np.arange(len(segment)) - np.repeat(np.cumsum(take) - take, take)
        fraction = index / steps[segment]
        x = seg_a[segment, 0] + fraction * direction[segment, 0]
        y = seg_a[segment, 1] + fraction * direction[segment, 1]
        col = np.clip(np.floor(x / self.spacing), 0, self.columns - 1).astype(np.int64)
        row = np.clip(np.floor(y / self.spacing), 0, self.rows - 1).astype(np.int64)
        cell = col * self.rows + row
        first, listed = self.cell_start[cell], self.cell_count[cell]
        # The (segment, disk) tests in pieces of at most _TEST_CHUNK.
        ends = np.cumsum(listed)
        if len(ends) == 0 or ends[-1] == 0:
            return
        cuts = np.searchsorted(ends, np.arange(_TEST_CHUNK, int(ends[-1]), _TEST_CHUNK))
        for part in np.split(np.arange(len(segment)), np.unique(cuts + 1)):
            if len(part) == 0:
                continue
            n = listed[part]
            pair_segment = np.repeat(segment[part], n)
            offset = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
            pair_disk = self.disks[np.repeat(first[part], n) + offset]
            clear = _pairs_clear(
                seg_a[pair_segment], direction[pair_segment], centers[pair_disk], radii[pair_disk]
            )
            blocked[pair_segment[~clear]] = True


def _pairs_clear(
    seg_a: FloatArray, direction: FloatArray, centers: FloatArray, radii: FloatArray
) -> NDArray[np.bool_]:
    """Whether the segment from a along ``direction`` (b - a) stays outside the disk (touching
    allowed), element by element; the arrays broadcast, with (x, y) on the last axis."""
    dir_x = direction[..., 0]
    dir_y = direction[..., 1]
    length_sq = dir_x * dir_x + dir_y * dir_y
    rel_x = centers[..., 0] - seg_a[..., 0]
    rel_y = centers[..., 1] - seg_a[..., 1]
    t = (rel_x * dir_x + rel_y * dir_y) / np.where(length_sq > 0, length_sq, 1.0)
    np.clip(t, 0.0, 1.0, out=t)
    gap_x = rel_x - t * dir_x
    gap_y = rel_y - t * dir_y
    limit = np.maximum(radii - TOLERANCE, 0.0) ** 2
    return gap_x * gap_x + gap_y * gap_y >= limit


_START, _GOAL = 0, 1
_NO_DISK = -1


@dataclass(frozen=True)
class _Segments:
    """Candidate segments between two ends, each a (disk, angle) tangent point or, with disk
    -1, the start or goal (``node`` 0 or 1; -1 for a tangent point).

    ``sense``: at a tangent point, whether the segment leaves it counter-clockwise (0, along
    ``perp(u(angle))``) or clockwise (1); ``length``: the segment's length [m].
    """

    disk_a: NDArray[np.int64]
    angle_a: FloatArray
    node_a: NDArray[np.int64]
    sense_a: NDArray[np.int8]
    disk_b: NDArray[np.int64]
    angle_b: FloatArray
    node_b: NDArray[np.int64]
    sense_b: NDArray[np.int8]
    length: FloatArray

    def take(self, keep: NDArray[np.bool_] | NDArray[np.int64]) -> _Segments:
        return _Segments(*(getattr(self, f.name)[keep] for f in dataclasses.fields(self)))


def _start_to_goal(problem: _Problem) -> _Segments:
    no_disk, no_sense = np.array([_NO_DISK]), np.zeros(1, dtype=np.int8)
    length = np.array([np.hypot(*(problem.goal - problem.start))])
    return _Segments(no_disk, np.zeros(1), np.array([_START]), no_sense,
                     no_disk, np.zeros(1), np.array([_GOAL]), no_sense, length)


def _point_tangents(
    problem: _Problem, node: int, point: FloatArray, disks: NDArray[np.int64]
) -> _Segments:
    """Both tangents from a point (the start or the goal) to each of ``disks``."""
    rel = point - problem.centers[disks]  # from centre to point
    dist = np.hypot(rel[:, 0], rel[:, 1])
    base = np.arctan2(rel[:, 1], rel[:, 0])
    # A start or goal on a disk's boundary (dist == radius) touches it at one point.
    offset = np.arccos(np.clip(problem.radii[disks] / np.maximum(dist, 1e-300), -1.0, 1.0))
    disks = np.concatenate([disks, disks])
    angles = np.concatenate([base + offset, base - offset])
    count = len(disks)
    touch = problem.centers[disks] + problem.radii[disks, None] * _unit(angles)
    toward = point - touch  # the ray from the tangent point
    cross = np.cos(angles) * toward[:, 1] - np.sin(angles) * toward[:, 0]
    return _Segments(
        np.full(count, _NO_DISK), np.zeros(count), np.full(count, node),
        np.zeros(count, dtype=np.int8), disks, angles, np.full(count, -1),
        (cross < 0).astype(np.int8), np.hypot(toward[:, 0], toward[:, 1]),
    )


def _pair_chunks(disks: NDArray[np.int64]) -> Iterator[tuple[NDArray[np.int64], ...]]:
    """Every pair (disks[i], disks[j]), i < j, in batches of about ``_PAIR_CHUNK`` pairs."""
    count = len(disks)
    per_row = np.arange(count - 1, -1, -1, dtype=np.int64)  # row i pairs with the count-1-i after
    ends = np.cumsum(per_row)
    row = 0
    while row < count - 1:
        done_before = ends[row] - per_row[row]
        last = int(np.searchsorted(ends, done_before + _PAIR_CHUNK, side="right"))
        last = min(max(last, row + 1), count)
        rows = np.arange(row, last, dtype=np.int64)
        n = per_row[rows]
        first = np.repeat(rows, n)
        second = first + 1 + np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        yield disks[first], disks[second]
        row = last


def _bitangents(
    problem: _Problem,
    covered: _CoveredArcs,
    shadows: _Shadows,
    first: NDArray[np.int64],
    second: NDArray[np.int64],
) -> tuple[_Segments, FloatArray, FloatArray]:
    """The bitangents of the disk pairs (first, second), from disk ``first`` to ``second``,
    that pass :func:`_keep_ends`, with their end points."""
    delta = problem.centers[second] - problem.centers[first]
    dist = np.hypot(delta[:, 0], delta[:, 1])
    heading = np.arctan2(delta[:, 1], delta[:, 0])
    r_i, r_j = problem.radii[first], problem.radii[second]
    safe = np.maximum(dist, 1e-300)
    # External: unit normal n at heading +- alpha with (c_j - c_i) . n = r_i - r_j; it touches
    # both disks at the same angle. Internal: (c_j - c_i) . n = r_i + r_j; it touches j at the
    # opposite angle. Internal ones exist only for disks that are apart. The segment is
    # d = c_j - c_i - (r_i -+ r_j) n, so cross(n, d) = cross(n, c_j - c_i) = -+ D sin(offset):
    # the offset's sign gives the senses at both ends.
    external = np.flatnonzero(dist > np.abs(r_i - r_j) + TOLERANCE)
    internal = np.flatnonzero(dist > r_i + r_j + TOLERANCE)
    d_ext, d_int = dist[external], dist[internal]
    r_i_ext, r_j_ext = r_i[external], r_j[external]
    r_sum = r_i[internal] + r_j[internal]
    alpha = np.arccos(np.clip((r_i_ext - r_j_ext) / safe[external], -1.0, 1.0))
    beta = np.arccos(np.clip(r_sum / safe[internal], -1.0, 1.0))
    ext_length = np.sqrt(np.maximum(d_ext**2 - (r_i_ext - r_j_ext) ** 2, 0.0))
    int_length = np.sqrt(np.maximum(d_int**2 - r_sum**2, 0.0))
    parts: list[_Segments] = []
    for pairs, offset, flip, sense_i, sense_j, length in (
        (external, alpha, 0.0, 1, 0, ext_length),
        (external, -alpha, 0.0, 0, 1, ext_length),
        (internal, beta, np.pi, 1, 1, int_length),
        (internal, -beta, np.pi, 0, 0, int_length),
    ):
        raw = heading[pairs] + offset
        angle_i = np.mod(raw, _TWO_PI)
        angle_j = np.mod(raw + flip, _TWO_PI)
        disk_i, disk_j = first[pairs], second[pairs]
        keep = _keep_ends(covered, shadows, disk_i, angle_i, sense_i, disk_j, angle_j, sense_j,
                          length)
        count = len(keep)
        parts.append(_Segments(
            disk_i[keep], angle_i[keep], np.full(count, -1), np.full(count, sense_i, np.int8),
            disk_j[keep], angle_j[keep], np.full(count, -1), np.full(count, sense_j, np.int8),
            length[keep],
        ))
    segments = _Segments(*(
        np.concatenate([getattr(part, f.name) for part in parts])
        for f in dataclasses.fields(_Segments)
    ))
    return segments, *_segment_ends(problem, segments)


def _keep_ends(
    covered: _CoveredArcs,
    shadows: _Shadows,
    disk_a: NDArray[np.int64],
    angle_a: FloatArray,
    sense_a: NDArray[np.int8] | int,
    disk_b: NDArray[np.int64],
    angle_b: FloatArray,
    sense_b: NDArray[np.int8] | int,
    length: FloatArray,
) -> NDArray[np.int64]:
    """The segments (indices) left after the cheap tests on angles alone [rad, in [0, 2 pi]]:
    an end on a covered part of a boundary, then, for long segments, an end disk's near
    neighbour blocking the tangent ray."""
    # Shadows hold for segments at least ``reach`` long; the margin absorbs the rounding of
    # the length, computed from the centres rather than the end points.
    long = length >= shadows.reach * (1.0 + 1e-9) + 1e-9
    keep = np.ones(len(angle_a), dtype=bool)
    for disks, angles, sense in ((disk_a, angle_a, sense_a), (disk_b, angle_b, sense_b)):
        test = np.flatnonzero(keep & (disks >= 0))
        keep[test] = covered.free(disks[test], angles[test])
        test = test[keep[test] & long[test]]
        ray_sense = sense if isinstance(sense, int) else sense[test]
        keep[test] = ~shadows.blocked(disks[test], angles[test], ray_sense)
    return np.flatnonzero(keep)


def _prefilter(
    problem: _Problem, covered: _CoveredArcs, shadows: _Shadows, segments: _Segments
) -> tuple[_Segments, FloatArray, FloatArray]:
    """The segments that pass :func:`_keep_ends`, with their end points."""
    segments = dataclasses.replace(
        segments,
        angle_a=np.mod(segments.angle_a, _TWO_PI),
        angle_b=np.mod(segments.angle_b, _TWO_PI),
    )
    segments = segments.take(_keep_ends(
        covered, shadows, segments.disk_a, segments.angle_a, segments.sense_a,
        segments.disk_b, segments.angle_b, segments.sense_b, segments.length,
    ))
    return segments, *_segment_ends(problem, segments)


def _segment_ends(problem: _Problem, segments: _Segments) -> tuple[FloatArray, FloatArray]:
    return (
        _end_points(problem, segments.disk_a, segments.angle_a, segments.node_a),
        _end_points(problem, segments.disk_b, segments.angle_b, segments.node_b),
    )


def _clear_segments(
    problem: _Problem, grid: _DiskGrid, batches: list[tuple[_Segments, FloatArray, FloatArray]]
) -> tuple[_Segments, FloatArray, FloatArray]:
    """The prefiltered segments of ``batches`` that the exact test finds clear of every disk."""
    segments = _Segments(*(
        np.concatenate([getattr(batch, f.name) for batch, _, _ in batches])
        for f in dataclasses.fields(_Segments)
    ))
    p_a = np.concatenate([p for _, p, _ in batches])
    p_b = np.concatenate([p for _, _, p in batches])
    clear = grid.segments_clear(p_a, p_b, problem.centers, problem.radii)
    return segments.take(clear), p_a[clear], p_b[clear]


@dataclass(frozen=True)
class _Graph:
    graph: csr_matrix
    node_point: FloatArray  # (N, 2)
    node_disk: NDArray[np.int64]  # (N,), -1 for start and goal
    node_angle: FloatArray  # (N,)
    ccw_arcs: NDArray[np.int64]  # sorted u * N + v of the arc edges turning counter-clockwise


def _build_graph(problem: _Problem) -> _Graph:
    covered = _covered_arcs(problem)
    shadows = _Shadows.build(problem)
    grid = _DiskGrid.build(problem)
    live = np.flatnonzero(covered.live()).astype(np.int64)
    # Every candidate segment as (disk, angle) at each end; start and goal are "disk" -1.
    batches = [_start_to_goal(problem)] + [
        _point_tangents(problem, node, point, live)
        for node, point in ((_START, problem.start), (_GOAL, problem.goal))
    ]
    # Prefiltered segments wait in ``pending`` until there are enough for one exact test.
    pending = [_prefilter(problem, covered, shadows, batch) for batch in batches]
    waiting = sum(len(p) for _, p, _ in pending)
    kept = []
    for first, second in _pair_chunks(live):
        pending.append(_bitangents(problem, covered, shadows, first, second))
        waiting += len(pending[-1][1])
        if waiting >= _SEGMENT_CHUNK:
            kept.append(_clear_segments(problem, grid, pending))
            pending, waiting = [], 0
    if pending:
        kept.append(_clear_segments(problem, grid, pending))
    d_a, ang_a, n_a, d_b, ang_b, n_b = (
        np.concatenate([getattr(s, name) for s, _, _ in kept])
        for name in ("disk_a", "angle_a", "node_a", "disk_b", "angle_b", "node_b")
    )
    p_a = np.concatenate([p for _, p, _ in kept])
    p_b = np.concatenate([p for _, _, p in kept])
    del kept, pending, batches

    # One node per tangent-point end of a kept segment; start and goal keep ids 0 and 1.
    tangent_a = n_a < 0
    tangent_b = n_b < 0
    count_a, count_b = int(tangent_a.sum()), int(tangent_b.sum())
    n_a = n_a.astype(np.int64)
    n_b = n_b.astype(np.int64)
    n_a[tangent_a] = 2 + np.arange(count_a)
    n_b[tangent_b] = 2 + count_a + np.arange(count_b)
    n_nodes = 2 + count_a + count_b
    node_point = np.zeros((n_nodes, 2))
    node_point[_START], node_point[_GOAL] = problem.start, problem.goal
    node_point[n_a], node_point[n_b] = p_a, p_b
    node_disk = np.full(n_nodes, _NO_DISK, dtype=np.int64)
    node_angle = np.zeros(n_nodes)
    node_disk[n_a], node_disk[n_b] = d_a, d_b
    node_angle[n_a], node_angle[n_b] = ang_a, ang_b
    seg_len = np.hypot(*(p_b - p_a).T)

    arc_from, arc_to, arc_len = _arc_edges(problem, covered, node_disk, node_angle)
    row = np.concatenate([n_a, n_b, arc_from, arc_to])
    col = np.concatenate([n_b, n_a, arc_to, arc_from])
    weight = np.maximum(np.concatenate([seg_len, seg_len, arc_len, arc_len]), _TINY_EDGE)
    return _Graph(
        _graph(row, col, weight, n_nodes),
        node_point,
        node_disk,
        node_angle,
        np.sort(arc_from * n_nodes + arc_to),
    )


def _end_points(
    problem: _Problem, disks: NDArray[np.int64], angles: FloatArray, nodes: NDArray[np.int64]
) -> FloatArray:
    points = np.empty((len(disks), 2))
    on_disk = disks >= 0
    ids = disks[on_disk]
    points[on_disk] = problem.centers[ids] + problem.radii[ids, None] * _unit(angles[on_disk])
    points[nodes == _START] = problem.start
    points[nodes == _GOAL] = problem.goal
    return points


def _arc_edges(
    problem: _Problem,
    covered: _CoveredArcs,
    node_disk: NDArray[np.int64],
    node_angle: FloatArray,
) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:
    """Counter-clockwise arcs between consecutive tangent points on each disk, if free.

    A covered arc holds no tangent point, so it lies inside one gap between consecutive points;
    the gap that holds its middle angle is the one it blocks.
    """
    nodes = np.flatnonzero(node_disk >= 0)
    disks, angles = node_disk[nodes], node_angle[nodes]
    order = np.lexsort((angles, disks))
    nodes, disks, angles = nodes[order], disks[order], angles[order]
    if len(nodes) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    count = len(problem.radii)
    per_disk = np.bincount(disks, minlength=count)
    group_first = np.concatenate([[0], np.cumsum(per_disk)[:-1]])
    group_last = group_first + per_disk - 1
    position = np.arange(len(nodes))
    # Successor within the disk's circular order; the last point wraps to the first.
    successor = np.where(position == group_last[disks], group_first[disks], position + 1)
    sweep = np.mod(angles[successor] - angles, _TWO_PI)
    sweep[successor == position] = 0.0
    is_open = (per_disk[disks] >= 2) & ~covered.swallowed[disks]
    # Locate each covered arc's middle among the sorted (disk, angle) keys (complex numbers
    # compare lexicographically, so the search is exact).
    has_points = per_disk[covered.owner] > 0
    owner, middle = covered.owner[has_points], covered.middle[has_points]
    key = disks + 1j * angles
    where = np.searchsorted(key, owner + 1j * middle, side="right") - 1
    # Before the disk's first point means the wrap-around gap, which starts at its last point.
    where = np.where(where < group_first[owner], group_last[owner], where)
    is_open[where] = False
    # Two points on a disk make two arcs between the same pair of nodes: keep the shorter open
    # one, so that no edge is duplicated (a sparse build would add duplicates up).
    pair_first = group_first[(per_disk == 2)]
    both = is_open[pair_first] & is_open[pair_first + 1]
    longer = np.where(sweep[pair_first] > sweep[pair_first + 1], pair_first, pair_first + 1)
    is_open[longer[both]] = False
    radius = problem.radii[disks]
    return nodes[is_open], nodes[successor][is_open], (sweep * radius)[is_open]


def _solve(problem: _Problem, want_path: bool, arc_step: float = 0.05) -> ReferencePath:
    if np.array_equal(problem.start, problem.goal):
        return ReferencePath(0.0, np.stack([problem.start, problem.goal]))
    built = _build_graph(problem)
    dist, pred = dijkstra(built.graph, directed=True, indices=_START, return_predecessors=True)
    length = float(dist[_GOAL])
    if not np.isfinite(length):
        return ReferencePath(float("inf"), np.zeros((0, 2)))
    if not want_path:
        return ReferencePath(length, np.zeros((0, 2)))
    chain = [_GOAL]
    while chain[-1] != _START:
        chain.append(int(pred[chain[-1]]))
    chain.reverse()
    points = [built.node_point[chain[0]]]
    for prev, node in itertools.pairwise(chain):
        points.extend(_arc_points(problem, built, prev, node, arc_step))
        points.append(built.node_point[node])
    return ReferencePath(length, np.asarray(points))


def _arc_points(
    problem: _Problem, built: _Graph, prev: int, node: int, step: float
) -> list[FloatArray]:
    """Interior points of the edge prev -> node if it is an arc (none for a segment)."""
    disk = int(built.node_disk[node])
    if disk < 0 or built.node_disk[prev] != disk:
        return []
    used = float(built.graph[prev, node])
    radius = problem.radii[disk]
    turn = np.mod(built.node_angle[node] - built.node_angle[prev], _TWO_PI)
    # Counter-clockwise if that arc edge exists with this length, else the clockwise one.
    arc_key = prev * len(built.node_disk) + node
    where = int(np.searchsorted(built.ccw_arcs, arc_key))
    is_ccw_arc = where < len(built.ccw_arcs) and built.ccw_arcs[where] == arc_key
    ccw_fits = is_ccw_arc and abs(turn * radius - used) <= 1e-9 * (1 + used)
    sweep = turn if ccw_fits else turn - _TWO_PI
    pieces = max(int(np.ceil(abs(sweep) * radius / step)), 1)
    angles = built.node_angle[prev] + sweep * np.arange(1, pieces) / pieces
    return list(problem.centers[disk] + radius * _unit(angles))


def _graph(row: np.ndarray, col: np.ndarray, weight: np.ndarray, size: int) -> csr_matrix:
    """Sparse graph of the edges, each given once per direction (:func:`_arc_edges` and the
    fresh node ids of segment ends guarantee no pair repeats)."""
    return csr_matrix((weight, (row, col)), shape=(size, size))
