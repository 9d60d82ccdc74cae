"""The numba backend of :func:`agents.planners.occupancy.clearance_field`: its loop over the
circles compiled.

Imported only when numba is installed (the optional ``fast`` extra); the pure path is the numpy
loop of :func:`agents.planners.occupancy.clearance_field`, which :func:`circles_min` follows
operation for operation (the same bounding box of each circle's reach, ``sqrt(dy * dy + dx *
dx) - (radius + robot_radius)`` with the libm ``sqrt``, the minimum kept on ties), so both give
the same field bit for bit (tested). What it saves is numpy's per-circle cost: a scenario has a
few dozen circles, and each one took five numpy calls and two temporary arrays of its box
(three fields per episode reset: the lethal samples, the centres' clearance, and the lidar
mapper's raster, about a third of a guided env's reset). Compiles on its first call
(``cache=True``: later processes load the machine code from ``__pycache__``).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def _box(x: float, y: float, extent: float, step: float, columns: int, rows: int
         ) -> tuple[int, int, int, int]:
    """The columns ``[c0, c1)`` and rows ``[r0, r1)`` of the samples (``step`` [m] apart)
    within ``extent`` [m] of ``(x, y)`` on either axis, clipped to the grid."""
    c0 = max(0, math.floor((x - extent) / step))
    c1 = min(columns, math.ceil((x + extent) / step) + 1)
    r0 = max(0, math.floor((y - extent) / step))
    r1 = min(rows, math.ceil((y + extent) / step) + 1)
    return c0, c1, r0, r1


@numba.njit(cache=True, nogil=True)
def circles_min(field: np.ndarray, xs: np.ndarray, ys: np.ndarray, circles: np.ndarray,
                robot_radius: float, reach: float, step: float) -> None:
    """Lower ``field`` (rows, columns; the samples at ``ys`` x ``xs`` [m]) in place to the
    clearance of the robot disk to each circle (K, 3: x, y, radius [m]) within its reach."""
    columns, rows = len(xs), len(ys)
    for index in range(circles.shape[0]):
        x, y, radius = circles[index, 0], circles[index, 1], circles[index, 2]
        c0, c1, r0, r1 = _box(x, y, radius + robot_radius + reach, step, columns, rows)
        if c0 >= c1 or r0 >= r1:
            continue
        inflated = radius + robot_radius
        for row in range(r0, r1):
            dy = ys[row] - y
            dy2 = dy * dy
            for column in range(c0, c1):
                dx = xs[column] - x
                rho = math.sqrt(dy2 + dx * dx) - inflated
                if rho < field[row, column]:
                    field[row, column] = rho


@numba.njit(cache=True, nogil=True)
def circles_below(xs: np.ndarray, ys: np.ndarray, wall_x: np.ndarray, wall_y: np.ndarray,
                  circles: np.ndarray, robot_radius: float, reach: float, step: float,
                  threshold: float, strict: bool) -> np.ndarray:
    """``clearance_field(...) <= threshold`` (``< threshold`` if ``strict``) as (rows, columns)
    booleans, without the field: a sample is below when its wall clearance (``min(wall_y,
    wall_x)``) or the clearance to one circle within that circle's box is; the same
    comparisons of the same numbers, since the field's cap ``reach`` is above ``threshold``
    (the caller's condition)."""
    columns, rows = len(xs), len(ys)
    out = np.empty((rows, columns), dtype=np.bool_)
    for row in range(rows):
        wy = wall_y[row]
        for column in range(columns):
            wall = min(wy, wall_x[column])
            out[row, column] = wall < threshold if strict else wall <= threshold
    for index in range(circles.shape[0]):
        x, y, radius = circles[index, 0], circles[index, 1], circles[index, 2]
        c0, c1, r0, r1 = _box(x, y, radius + robot_radius + reach, step, columns, rows)
        if c0 >= c1 or r0 >= r1:
            continue
        inflated = radius + robot_radius
        for row in range(r0, r1):
            dy = ys[row] - y
            dy2 = dy * dy
            for column in range(c0, c1):
                dx = xs[column] - x
                rho = math.sqrt(dy2 + dx * dx) - inflated
                if rho < threshold if strict else rho <= threshold:
                    out[row, column] = True
    return out


@numba.njit(cache=True, nogil=True)
def blocks_all(samples: np.ndarray, k: int) -> np.ndarray:
    """Whether every sample of each ``k x k`` block of ``samples`` (rows * k, columns * k) is
    set: ``samples.reshape(rows, k, columns, k).all(axis=(1, 3))``, which numpy reduces slowly
    over the two strided axes."""
    rows, columns = samples.shape[0] // k, samples.shape[1] // k
    out = np.empty((rows, columns), dtype=np.bool_)
    for row in range(rows):
        for column in range(columns):
            full = True
            for i in range(row * k, row * k + k):
                for j in range(column * k, column * k + k):
                    if not samples[i, j]:
                        full = False
                        break
                if not full:
                    break
            out[row, column] = full
    return out
