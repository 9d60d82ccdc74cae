"""The numba backend of the grid A* (:mod:`agents.planners.astar`): its searches compiled.

Imported only when that backend is chosen (numba is the optional ``fast`` extra); every
function compiles on its first call (``cache=True``: later processes load the machine code from
``__pycache__``). No graph is built: the weights of eq. (12) are computed on the fly from the
cost factors, as :mod:`agents.planners.astar_walk` defines them.

The heuristic is computed lazily, as Silver's Reverse Resumable A* does ("Cooperative
Pathfinding", AIIDE 2005): the cost-to-go toward the goal on the known layer comes from an A*
run *from the goal*, prioritised by the Euclidean distance (eq. 13) to the first start it was
asked about, and paused as soon as it has closed what the caller needs; a closed cell's
distance is final (the Euclidean distance is consistent, every factor being at least 1). The
first plan therefore settles the cells of the ellipse-like region ``g + e <= C*`` (about a
quarter of the paper map) instead of the whole map, and a later question about another cell
resumes the same search. :func:`settle_backward` is that search; :func:`search_forward` is the
start's A* on the reduced costs of the heuristic (Dijkstra on reduced costs), resuming the
backward search for every cell it touches; :data:`walk_down` is the shared path walk compiled.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from agents.planners import astar_walk

_JIT = numba.njit(cache=True, nogil=True)
# the heap's two operations are inlined into the searches (calls cost a third of the time)
_INLINE = numba.njit(cache=True, nogil=True, inline="always")

walk_down = _JIT(astar_walk.walk_down)

# (row, column) step of each neighbour slot (the slot order of the offsets): the backward
# search moves the row and column with the cell instead of dividing by the stride (two
# integer divisions per neighbour were half its time)
_ROW_STEP = np.array((-1, -1, -1, 0, 0, 1, 1, 1), dtype=np.int64)
_COLUMN_STEP = np.array((-1, 0, 1, -1, 1, -1, 0, 1), dtype=np.int64)


@_INLINE
def _push(keys: np.ndarray, items: np.ndarray, count: int, key: float, item: int) -> int:
    """Add (key, item) to the binary min-heap of ``count`` entries; the new count.

    A cell improved while open gets a second entry (lazy deletion): its best entry, the
    smallest, is popped first, so a search skips every entry of a cell already closed."""
    position = count
    while position > 0:
        parent = (position - 1) >> 1
        if keys[parent] <= key:
            break
        keys[position] = keys[parent]
        items[position] = items[parent]
        position = parent
    keys[position] = key
    items[position] = item
    return count + 1


@_INLINE
def _pop(keys: np.ndarray, items: np.ndarray, count: int) -> tuple[float, int, int]:
    """Remove the heap's smallest entry: (key, item, new count)."""
    key, item = keys[0], items[0]
    count -= 1
    last_key, last_item = keys[count], items[count]
    position = 0
    while True:
        child = 2 * position + 1
        if child >= count:
            break
        if child + 1 < count and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= last_key:
            break
        keys[position] = keys[child]
        items[position] = items[child]
        position = child
    keys[position] = last_key
    items[position] = last_item
    return key, item, count


@_JIT
def settle_backward(cost: np.ndarray, offsets: np.ndarray, half_lengths: np.ndarray,
                    side_x: np.ndarray, side_y: np.ndarray, stride: int, resolution: float,
                    anchor: int, tentative: np.ndarray, closed: np.ndarray, h: np.ndarray,
                    keys: np.ndarray, items: np.ndarray, count: np.ndarray, until_cell: int,
                    until_f: float) -> int:
    """Resume the A* from the goal on ``cost`` (plain weights, priority ``g`` plus the
    Euclidean distance to ``anchor``) until ``until_cell`` is closed (``-1``: no such cell)
    and no open cell has a priority at or below ``until_f`` [m] (``-inf``: none asked).

    The state lives in the arrays: ``tentative`` (best ``g`` found), ``closed``, ``h`` (the
    closed cells' final cost-to-go, ``inf`` elsewhere), the heap (``keys`` the priorities,
    ``items`` the cells; ``count[0]`` entries).

    :returns: the cells it closed.
    """
    infinity = math.inf
    anchor_row, anchor_column = anchor // stride, anchor % stride
    heap_size = count[0]
    closed_now = 0
    while heap_size > 0:
        if (until_cell < 0 or closed[until_cell]) and keys[0] > until_f:
            break
        _, node, heap_size = _pop(keys, items, heap_size)
        if closed[node]:
            continue  # an entry superseded by a shorter way
        g = tentative[node]
        row_offset = node // stride - anchor_row
        column_offset = node % stride - anchor_column
        closed[node] = True
        h[node] = g
        closed_now += 1
        here = cost[node]
        if not here < infinity:
            continue
        for slot in range(8):
            neighbour = node + offsets[slot]
            if closed[neighbour]:
                continue
            there = cost[neighbour]
            if not there < infinity:
                continue
            if side_x[slot] != 0 and not (cost[node + side_x[slot]] < infinity
                                          and cost[node + side_y[slot]] < infinity):
                continue  # no cutting a lethal corner
            candidate = g + half_lengths[slot] * (here + there)
            if candidate >= tentative[neighbour]:
                continue
            tentative[neighbour] = candidate
            d_row = row_offset + _ROW_STEP[slot]
            d_column = column_offset + _COLUMN_STEP[slot]
            euclid = resolution * math.sqrt(d_row * d_row + d_column * d_column)
            heap_size = _push(keys, items, heap_size, candidate + euclid, neighbour)
    count[0] = heap_size
    return closed_now


@_JIT
def search_forward(cost: np.ndarray, known_cost: np.ndarray, offsets: np.ndarray,
                   half_lengths: np.ndarray, side_x: np.ndarray, side_y: np.ndarray,
                   stride: int, resolution: float, anchor: int, tentative: np.ndarray,
                   closed: np.ndarray, h: np.ndarray, keys: np.ndarray, items: np.ndarray,
                   count: np.ndarray, start: int, goal: int, limit: float
                   ) -> tuple[np.ndarray, int]:
    """A* from ``start`` to ``goal`` on ``cost``: Dijkstra on the reduced costs of ``h``, the
    backward search's cost-to-go on ``known_cost`` (its state as for :func:`settle_backward`,
    resumed for every cell this search touches).

    It stops once the goal and every cell within :data:`astar_walk.SETTLE_SLACK` of the goal's
    distance are settled, and settles none farther than ``limit`` [m] (``inf``: no limit).

    :returns: (size,) reduced distance [m] from ``start`` of every settled cell (``inf``
        elsewhere), and the number of settled cells.
    """
    size = cost.shape[0]
    infinity = math.inf
    distance = np.full(size, infinity)
    settled = np.zeros(size, dtype=np.bool_)
    capacity = 8 * size + 1
    own_keys = np.empty(capacity)
    own_items = np.empty(capacity, dtype=np.int64)
    if not closed[start]:
        settle_backward(known_cost, offsets, half_lengths, side_x, side_y, stride, resolution,
                        anchor, tentative, closed, h, keys, items, count, start, -infinity)
    heap_size = _push(own_keys, own_items, 0, 0.0, start)
    distance[start] = 0.0
    settled_count = 0
    stop = infinity
    while heap_size > 0:
        key, node, heap_size = _pop(own_keys, own_items, heap_size)
        if key > stop:
            break
        if settled[node]:
            continue
        settled[node] = True
        settled_count += 1
        if node == goal:
            stop = key + astar_walk.SETTLE_SLACK
        here = cost[node]
        h_here = h[node]
        if not (here < infinity and h_here < infinity):
            continue  # a lethal cell, or one from which the goal is out of reach
        for slot in range(8):
            neighbour = node + offsets[slot]
            if settled[neighbour]:
                continue
            there = cost[neighbour]
            if not there < infinity:
                continue
            if side_x[slot] != 0 and not (cost[node + side_x[slot]] < infinity
                                          and cost[node + side_y[slot]] < infinity):
                continue
            if not closed[neighbour]:
                settle_backward(known_cost, offsets, half_lengths, side_x, side_y, stride,
                                resolution, anchor, tentative, closed, h, keys, items, count,
                                neighbour, -infinity)
            weight = half_lengths[slot] * (here + there)
            weight = weight + (h[neighbour] - h_here)
            if not weight < infinity:
                continue
            if weight < 0.0:
                weight = 0.0
            candidate = key + weight
            if candidate > limit or candidate >= distance[neighbour]:
                continue
            distance[neighbour] = candidate
            heap_size = _push(own_keys, own_items, heap_size, candidate, neighbour)
    for cell in range(size):
        if not settled[cell]:
            distance[cell] = infinity
    return distance, settled_count
