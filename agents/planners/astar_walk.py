"""The path walk of the grid A* (:mod:`agents.planners.astar`): a fixed rule that reads a path
off a distance field, shared by both backends so that they give the same cells.

It is plain Python over numpy arrays, in the subset numba compiles: the numpy backend runs it
interpreted, :mod:`agents.planners.astar_kernel` compiles this same function. The weights are
computed exactly as :class:`agents.planners.astar.CostGraph` writes them and the kernel's
searches add them (the same operations in the same order): for the move from cell ``m`` to
neighbour ``n`` through slot ``k``, ``w = (0.5 * length[k]) * (c(m) + c(n)) + (h(n) - h(m))``,
clipped at 0 from below (rounding: ``h`` is consistent), no move into a lethal cell, out of a
cell whose ``h`` is infinite, or diagonally past a lethal side cell.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# [m] two descent candidates within this of each other are a tie (the backends' fields differ
# by rounding, about 1e-14 m on the paper map)
WALK_TOLERANCE = 1e-10
# [m] every search keeps settling cells this far past what the walk needs, so that every cell
# the walk may consider holds its final distance in both backends
SETTLE_SLACK = 1e-9

# the neighbour tables: numpy arrays (compiled) or tuples of Python numbers (interpreted)
IntTable = np.ndarray | Sequence[int]
FloatTable = np.ndarray | Sequence[float]


def walk_down(field: np.ndarray, cost: np.ndarray, h: np.ndarray, origin: int, source: int,
              offsets: IntTable, half_lengths: FloatTable, side_x: IntTable,
              side_y: IntTable) -> np.ndarray:
    """The path from ``origin`` down the distance ``field`` (distances from ``source`` over
    the reduced costs of ``h``; ``inf`` where not known) to ``source``.

    From each cell ``c`` it steps to the neighbour ``p`` that minimises
    ``field(p) + w(p, c)`` (``w`` the reduced weight of the move from ``p`` to ``c``; the
    minimum is ``field(c)`` on a shortest path), taking the lowest slot among those within
    :data:`WALK_TOLERANCE` of the minimum: the rule, not a search's arbitrary tie order, picks
    among equal-cost paths. Each step lowers the field by the move's reduced weight, and around
    any cycle those sum to its length, so the walk never loops.

    :param offsets: (8,) flat offsets of the neighbour slots (slot 7 - k reverses slot k);
        ``half_lengths`` (8,) half the step length [m] of each; ``side_x``, ``side_y`` (8,)
        the flat offsets of the two cells a diagonal move passes between (0 when straight).

    :returns: the cells from ``origin`` to ``source``; empty when ``field(origin)`` is
        infinite or the walk is stuck (a field that is not a distance field).
    """
    size = cost.shape[0]
    infinity = math.inf
    cells = np.empty(size, dtype=np.int64)
    if not field[origin] < infinity:
        return cells[:0]
    cells[0] = origin
    length = 1
    current = origin
    values = np.empty(8)
    while current != source:
        if length >= size:
            return cells[:0]
        there = cost[current]
        h_there = h[current]
        best = infinity
        for slot in range(8):
            values[slot] = infinity
            previous = current + offsets[slot]
            reached = field[previous]
            if not reached < infinity:
                continue
            here = cost[previous]
            if not (here < infinity and h[previous] < infinity):
                continue
            # the move previous -> current passes the same side cells as current -> previous
            if side_x[slot] != 0 and not (cost[current + side_x[slot]] < infinity
                                          and cost[current + side_y[slot]] < infinity):
                continue
            weight = half_lengths[slot] * (here + there)
            weight = weight + (h_there - h[previous])
            if weight < 0.0:
                weight = 0.0
            value = reached + weight
            values[slot] = value
            if value < best:
                best = value
        if not best < infinity:
            return cells[:0]
        chosen = -1
        for slot in range(8):
            if values[slot] <= best + WALK_TOLERANCE:
                chosen = slot
                break
        current = current + offsets[chosen]
        cells[length] = current
        length += 1
    return cells[:length]
