"""A 360-degree range sensor (lidar), closed-form, for one robot or a batch of them.

Beams start at the robot's centre and point in fixed world-frame directions (the holonomic
robot has no heading), or, given the robot's rotation (cos, sin of its heading: the diff-drive
robot), in robot-frame directions: beam ``i`` at the robot-frame angle ``2 pi i / n_beams``,
beam 0 straight ahead. A rotated beam's direction is the fixed one rotated by products written
out (``c * ux - s * uy``, ``s * ux + c * uy``), computed by numpy for both backends, so that the
backends still agree bit for bit. Each beam returns the distance to the first obstacle surface
or wall it meets, or ``max_range``. The sensor sees every obstacle: known, unknown and moving.

A beam of unit direction ``d`` from ``o`` meets the circle of centre ``c`` and radius ``r`` at
``t = b - sqrt(b^2 - k)``, with ``b = d . (c - o)`` and ``k = |c - o|^2 - r^2`` (no return when
``b^2 < k`` or ``t < 0``; every beam reads 0 when ``o`` is inside the circle, ``k <= 0``). A wall
is met at the nearer of the two axis-aligned walls ahead.

Two implementations of the same arithmetic, operation for operation, so that they agree bit for
bit (tested): numpy (:meth:`Lidar.scan`, and :meth:`Lidar.scan_batch` with ``backend="numpy"``)
and a numba kernel (``backend="numba"``, the ``fast`` extra), which the vector env uses by
default when numba is installed. Products are written out (no ``@`` or ``einsum``, whose BLAS
kernels may fuse multiply and add) so that every path rounds the same way. The batch scan first
culls the circles whose surface is beyond ``max_range`` of the origin (by a margin far above
rounding): they cannot change any range, so culling changes no result.

Measured on the project's machine: one 32-beam numpy scan among 26 circles costs about as much
as a single pymunk ``segment_query_first`` per beam would cost for two beams; the numba batch
scan of 64 robots costs about as much as two numpy scans.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

LIDAR_BACKENDS = ("auto", "numpy", "numba")
CULL_MARGIN = 1e-6  # [m] circles farther than max_range + radius + this are skipped


@dataclass(frozen=True)
class LidarConfig:
    """:param n_beams: number of beams, evenly spread over 360 degrees, the first along +x.
    :param max_range: the range reported when a beam meets nothing [m]."""

    n_beams: int = 32
    max_range: float = 5.0  # [m]

    def __post_init__(self) -> None:
        if isinstance(self.n_beams, bool) or not isinstance(self.n_beams, (int, np.integer)) \
                or self.n_beams < 1:
            raise ValueError(f"n_beams: expected a positive integer, got {self.n_beams!r}")
        if isinstance(self.max_range, bool) or not isinstance(self.max_range, (int, float)) \
                or not (math.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"max_range: expected a positive finite distance, got "
                             f"{self.max_range!r}")


def numba_available() -> bool:
    """Whether the compiled lidar kernel can be used (numba is installed)."""
    return importlib.util.find_spec("numba") is not None


def _resolve_backend(backend: str) -> str:
    if backend not in LIDAR_BACKENDS:
        raise ValueError(f"backend: expected one of {list(LIDAR_BACKENDS)}, got {backend!r}")
    if backend == "auto":
        return "numba" if numba_available() else "numpy"
    if backend == "numba" and not numba_available():
        raise ImportError("backend 'numba': numba is not installed; install it with: "
                          "pip install 'iapf-gym[fast]'", name="numba")
    return backend


class Lidar:
    """Closed-form ray casting against circles and the world's rectangle.

    :param config: beam count and range.
    :param backend: ``"numpy"`` (default), ``"numba"`` (the compiled batch kernel; needs the
        ``fast`` extra) or ``"auto"`` (numba when installed). Every backend gives the same
        ranges, bit for bit; :meth:`scan` always runs numpy, :meth:`scan_batch` the backend.
    """

    def __init__(self, config: LidarConfig, backend: str = "numpy") -> None:
        self.config = config
        self.backend = _resolve_backend(backend)
        self.angles = np.arange(config.n_beams) * (2.0 * math.pi / config.n_beams)
        self.directions = np.column_stack((np.cos(self.angles), np.sin(self.angles)))
        self._dx = np.ascontiguousarray(self.directions[:, 0])
        self._dy = np.ascontiguousarray(self.directions[:, 1])
        directions = self.directions.T.copy()  # (2, n)
        directions[np.abs(directions) < 1e-15] = 0.0
        with np.errstate(divide="ignore"):
            self._inverse = 1.0 / np.abs(directions)  # inf along a wall: it is never hit
        self._toward_far_wall = directions > 0.0
        # the wall each beam meets on each axis, as a signed coordinate: +far or -near (0)
        self._wall_sign = np.where(self._toward_far_wall, 1.0, -1.0)
        self._kernel: Callable[..., None] | None = None
        self._rotated_kernel: Callable[..., None] | None = None
        self._wall_size: tuple[float, float] | None = None
        self._wall_coordinate = np.zeros((2, config.n_beams))

    @property
    def max_range(self) -> float:
        return float(self.config.max_range)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_kernel"] = None  # a compiled function does not pickle; it is fetched again
        state["_rotated_kernel"] = None
        return state

    def _walls(self, origins: np.ndarray, sizes: np.ndarray) -> np.ndarray:
        """Ranges to the walls, capped at max_range: (N, n_beams) for (N, 2) origins, sizes."""
        wall_coordinate = np.where(self._toward_far_wall, sizes[:, :, None], 0.0)  # (N, 2, n)
        ahead = (wall_coordinate - origins[:, :, None]) * self._wall_sign * self._inverse
        ranges = np.minimum(ahead[:, 0], ahead[:, 1])
        np.minimum(ranges, self.config.max_range, out=ranges)
        return ranges

    def _hits(self, offsets_x: np.ndarray, offsets_y: np.ndarray, radii: np.ndarray
              ) -> np.ndarray:
        """Ranges to circles, (P, n_beams) for P circle offsets from their beams' origin."""
        along = offsets_x[:, None] * self._dx + offsets_y[:, None] * self._dy  # (P, n)
        inside = offsets_x * offsets_x + offsets_y * offsets_y - radii * radii
        discriminant = along * along - inside[:, None]
        hit = along - np.sqrt(np.maximum(discriminant, 0.0))
        # a miss (negative discriminant) or a circle behind the origin: no return
        hit[(discriminant < 0.0) | (hit < 0.0)] = np.inf
        if inside.min() <= 0.0:  # an origin inside a circle (only ever after a collision)
            hit[inside <= 0.0] = 0.0
        return hit

    def rotated_directions(self, cos: np.ndarray, sin: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The beam tables of N rotated robots: ``dx``, ``dy`` (N, n_beams), the inverse
        absolute directions (N, 2, n_beams) and whether each beam heads to the far wall; a
        rotation of 0 (cos 1, sin 0) gives the fixed beams' tables exactly.

        :param cos: (N,) cosines of the headings; ``sin`` likewise.
        """
        c, s = cos[:, None], sin[:, None]
        dx = c * self._dx - s * self._dy
        dy = s * self._dx + c * self._dy
        # as the fixed beams: the hits use the directions as computed, the walls a direction
        # that is rounding noise (cos(pi / 2)) as none
        directions = np.stack((dx, dy), axis=1)  # (N, 2, n)
        directions[np.abs(directions) < 1e-15] = 0.0
        with np.errstate(divide="ignore"):
            inverse = 1.0 / np.abs(directions)
        return dx, dy, inverse, directions > 0.0

    def _scan_rotated(self, origins: np.ndarray, circles: np.ndarray, counts: np.ndarray,
                      sizes: np.ndarray, rotations: np.ndarray, out: np.ndarray) -> np.ndarray:
        """:meth:`scan_batch` for rotated robots: ``rotations`` (N, 2) cos, sin."""
        max_range = float(self.config.max_range)
        if self.backend == "numba":
            if self._rotated_kernel is None:
                self._rotated_kernel = _numba_rotated_kernel()
            self._rotated_kernel(origins, circles, counts, sizes,
                                 np.ascontiguousarray(rotations), self._dx, self._dy,
                                 max_range, CULL_MARGIN, out)
            return out
        dx, dy, inverse, toward = self.rotated_directions(
            np.ascontiguousarray(rotations[:, 0]), np.ascontiguousarray(rotations[:, 1]))
        wall_coordinate = np.where(toward, sizes[:, :, None], 0.0)  # (N, 2, n)
        sign = np.where(toward, 1.0, -1.0)
        ahead = (wall_coordinate - origins[:, :, None]) * sign * inverse
        np.minimum(ahead[:, 0], ahead[:, 1], out=out)
        np.minimum(out, max_range, out=out)
        if circles.shape[1] == 0:
            return out
        offsets_x = circles[:, :, 0] - origins[:, 0:1]  # (N, M)
        offsets_y = circles[:, :, 1] - origins[:, 1:2]
        reach = max_range + circles[:, :, 2] + CULL_MARGIN
        near = (offsets_x * offsets_x + offsets_y * offsets_y <= reach * reach) & (
            np.arange(circles.shape[1]) < counts[:, None])
        env_index, circle_index = np.nonzero(near)  # sorted by env
        if len(env_index) == 0:
            return out
        px = offsets_x[env_index, circle_index]
        py = offsets_y[env_index, circle_index]
        radii = circles[env_index, circle_index, 2]
        along = px[:, None] * dx[env_index] + py[:, None] * dy[env_index]  # (P, n)
        inside = px * px + py * py - radii * radii
        discriminant = along * along - inside[:, None]
        hit = along - np.sqrt(np.maximum(discriminant, 0.0))
        hit[(discriminant < 0.0) | (hit < 0.0)] = np.inf
        if inside.min() <= 0.0:
            hit[inside <= 0.0] = 0.0
        starts = np.flatnonzero(np.r_[True, env_index[1:] != env_index[:-1]])
        envs = env_index[starts]
        out[envs] = np.minimum(out[envs], np.minimum.reduceat(hit, starts, axis=0))
        return out

    def scan(self, origin: np.ndarray, circles: np.ndarray, size: tuple[float, float],
             rotation: tuple[float, float] | None = None) -> np.ndarray:
        """Ranges [m] from ``origin`` along every beam, float64 (n_beams,).

        :param origin: beam origin (the robot's centre), inside the world.
        :param circles: (M, 3) x, y, radius of every obstacle.
        :param size: the world's width and height; its walls bound every beam.
        :param rotation: (cos, sin) of the robot's heading: beams in the robot's frame (always
            the numpy arithmetic of :meth:`scan_batch`); None: fixed world-frame beams.
        """
        if rotation is not None:
            origin = np.asarray(origin, dtype=np.float64).reshape(1, 2)
            out = np.empty((1, self.config.n_beams))
            backend, self.backend = self.backend, "numpy"
            try:
                self._scan_rotated(origin, np.asarray(circles, np.float64).reshape(1, -1, 3),
                                   np.array([len(circles)]),
                                   np.array([size], dtype=np.float64),
                                   np.array([rotation], dtype=np.float64), out)
            finally:
                self.backend = backend
            return out[0]
        if self._wall_size != size:
            self._wall_size = size
            self._wall_coordinate = np.where(self._toward_far_wall,
                                             np.array(size, dtype=np.float64)[:, None], 0.0)
        origin = np.asarray(origin, dtype=np.float64)
        # walls: distance to the wall ahead on each axis over |direction|, the nearer axis wins
        ahead = (self._wall_coordinate - origin[:, None]) * self._wall_sign * self._inverse
        ranges = np.minimum(ahead[0], ahead[1])
        np.minimum(ranges, self.config.max_range, out=ranges)
        if len(circles):
            hit = self._hits(circles[:, 0] - origin[0], circles[:, 1] - origin[1], circles[:, 2])
            np.minimum(ranges, hit.min(axis=0), out=ranges)
        return ranges

    def scan_batch(self, origins: np.ndarray, circles: np.ndarray, counts: np.ndarray,
                   sizes: np.ndarray, out: np.ndarray | None = None,
                   rotations: np.ndarray | None = None) -> np.ndarray:
        """Ranges [m] of N robots in N worlds, float64 (N, n_beams), with this lidar's backend.

        :param origins: (N, 2) beam origins.
        :param circles: (N, M, 3) x, y, radius; only the first ``counts[i]`` of world i count.
        :param counts: (N,) integer circle counts.
        :param sizes: (N, 2) world widths and heights.
        :param out: an optional (N, n_beams) float64 array to write into.
        :param rotations: (N, 2) cos, sin of the robots' headings: beams in each robot's frame
            (the diff robot); None: fixed world-frame beams.
        """
        n_envs = len(origins)
        if out is None:
            out = np.empty((n_envs, self.config.n_beams), dtype=np.float64)
        if rotations is not None:
            return self._scan_rotated(origins, circles, counts, sizes, rotations, out)
        if self.backend == "numba":
            if self._kernel is None:
                self._kernel = _numba_kernel()
            self._kernel(origins, circles, counts, sizes, self._dx, self._dy, self._inverse,
                         self._toward_far_wall, float(self.config.max_range), CULL_MARGIN, out)
            return out
        out[:] = self._walls(origins, sizes)
        if circles.shape[1] == 0:
            return out
        offsets_x = circles[:, :, 0] - origins[:, 0:1]  # (N, M)
        offsets_y = circles[:, :, 1] - origins[:, 1:2]
        reach = self.config.max_range + circles[:, :, 2] + CULL_MARGIN
        near = (offsets_x * offsets_x + offsets_y * offsets_y <= reach * reach) & (
            np.arange(circles.shape[1]) < counts[:, None])
        env_index, circle_index = np.nonzero(near)  # sorted by env
        if len(env_index) == 0:
            return out
        hit = self._hits(offsets_x[env_index, circle_index], offsets_y[env_index, circle_index],
                         circles[env_index, circle_index, 2])
        starts = np.flatnonzero(np.r_[True, env_index[1:] != env_index[:-1]])
        envs = env_index[starts]
        out[envs] = np.minimum(out[envs], np.minimum.reduceat(hit, starts, axis=0))
        return out


_KERNEL: Callable[..., None] | None = None
_ROTATED_KERNEL: Callable[..., None] | None = None


def _numba_kernel() -> Callable[..., None]:
    """The compiled batch scan (compiled once per process, cached on disk by numba)."""
    global _KERNEL
    if _KERNEL is None:
        import numba

        _KERNEL = numba.njit(cache=True, nogil=True)(_scan_batch_loops)
    return _KERNEL


def _numba_rotated_kernel() -> Callable[..., None]:
    """The compiled batch scan of rotated robots (compiled once per process)."""
    global _ROTATED_KERNEL
    if _ROTATED_KERNEL is None:
        import numba

        _ROTATED_KERNEL = numba.njit(cache=True, nogil=True)(_scan_rotated_loops)
    return _ROTATED_KERNEL


def _scan_rotated_loops(origins: np.ndarray, circles: np.ndarray, counts: np.ndarray,
                        sizes: np.ndarray, rotations: np.ndarray, fixed_dx: np.ndarray,
                        fixed_dy: np.ndarray, max_range: float, cull_margin: float,
                        out: np.ndarray) -> None:  # pragma: no cover - runs compiled
    """:meth:`Lidar._scan_rotated` as loops: each env's beams rotated by its (cos, sin), with
    :meth:`Lidar.rotated_directions`' arithmetic (products written out, never fused)."""
    n_beams = fixed_dx.shape[0]
    dx = np.empty(n_beams)
    dy = np.empty(n_beams)
    for env in range(origins.shape[0]):
        ox, oy = origins[env, 0], origins[env, 1]
        c, s = rotations[env, 0], rotations[env, 1]
        for beam in range(n_beams):
            beam_x = c * fixed_dx[beam] - s * fixed_dy[beam]
            beam_y = s * fixed_dx[beam] + c * fixed_dy[beam]
            dx[beam], dy[beam] = beam_x, beam_y
            wall_x, wall_y = beam_x, beam_y
            if abs(wall_x) < 1e-15:
                wall_x = 0.0
            if abs(wall_y) < 1e-15:
                wall_y = 0.0
            # 1 / 0 is inf, as numpy's: a beam along a wall never meets it
            inverse_x = 1.0 / abs(wall_x) if wall_x != 0.0 else math.inf
            inverse_y = 1.0 / abs(wall_y) if wall_y != 0.0 else math.inf
            ahead_x = ((sizes[env, 0] - ox) * 1.0 if wall_x > 0.0 else (0.0 - ox) * -1.0) \
                * inverse_x
            ahead_y = ((sizes[env, 1] - oy) * 1.0 if wall_y > 0.0 else (0.0 - oy) * -1.0) \
                * inverse_y
            value = min(ahead_x, ahead_y)
            out[env, beam] = min(value, max_range)
        for index in range(counts[env]):
            offset_x = circles[env, index, 0] - ox
            offset_y = circles[env, index, 1] - oy
            radius = circles[env, index, 2]
            reach = max_range + radius + cull_margin
            if offset_x * offset_x + offset_y * offset_y > reach * reach:
                continue
            inside = offset_x * offset_x + offset_y * offset_y - radius * radius
            for beam in range(n_beams):
                if inside <= 0.0:
                    out[env, beam] = 0.0
                    continue
                along = offset_x * dx[beam] + offset_y * dy[beam]
                discriminant = along * along - inside
                if discriminant < 0.0:
                    continue
                hit = along - math.sqrt(discriminant)
                if hit >= 0.0 and hit < out[env, beam]:
                    out[env, beam] = hit


def _scan_batch_loops(origins: np.ndarray, circles: np.ndarray, counts: np.ndarray,
                      sizes: np.ndarray, dx: np.ndarray, dy: np.ndarray, inverse: np.ndarray,
                      toward_far_wall: np.ndarray, max_range: float, cull_margin: float,
                      out: np.ndarray) -> None:  # pragma: no cover - runs compiled
    """:meth:`Lidar.scan_batch` as loops, the numpy path's arithmetic in the same order."""
    n_beams = dx.shape[0]
    for env in range(origins.shape[0]):
        ox, oy = origins[env, 0], origins[env, 1]
        for beam in range(n_beams):
            wall_x = sizes[env, 0] if toward_far_wall[0, beam] else 0.0
            wall_y = sizes[env, 1] if toward_far_wall[1, beam] else 0.0
            sign_x = 1.0 if toward_far_wall[0, beam] else -1.0
            sign_y = 1.0 if toward_far_wall[1, beam] else -1.0
            ahead_x = (wall_x - ox) * sign_x * inverse[0, beam]
            ahead_y = (wall_y - oy) * sign_y * inverse[1, beam]
            value = min(ahead_x, ahead_y)
            out[env, beam] = min(value, max_range)
        for index in range(counts[env]):
            offset_x = circles[env, index, 0] - ox
            offset_y = circles[env, index, 1] - oy
            radius = circles[env, index, 2]
            reach = max_range + radius + cull_margin
            if offset_x * offset_x + offset_y * offset_y > reach * reach:
                continue
            inside = offset_x * offset_x + offset_y * offset_y - radius * radius
            for beam in range(n_beams):
                if inside <= 0.0:
                    out[env, beam] = 0.0
                    continue
                along = offset_x * dx[beam] + offset_y * dy[beam]
                discriminant = along * along - inside
                if discriminant < 0.0:
                    continue
                hit = along - math.sqrt(discriminant)
                if hit >= 0.0 and hit < out[env, beam]:
                    out[env, beam] = hit
