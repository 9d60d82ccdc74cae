"""The numba backend of :meth:`agents.planners.mapping.LidarMapper._seen_by_bearing`: which
sensed cells this scan's beams see through, in one loop over the cells.

Imported only when numba is installed (the optional ``fast`` extra); the pure path is the numpy
code of :meth:`~agents.planners.mapping.LidarMapper._seen_within`, which :func:`seen_by_bearing`
follows operation for operation (``hypot``, the same products and sums in the same order, the
same half-to-even rounding of the bearing to a beam, Python's modulo for the beam index). The
one difference is the bearing's ``atan2``: numpy's may come from its own vector library (SVML
on AVX-512 machines), which can differ from libm's in the last bit, so the two paths agree
except where a cell lies within an ulp of a beam's edge (never seen in the tests' random scans).
What it saves is numpy's per-call cost on a few hundred cells, twelve array operations a scan
(a crowd's marks: about a tenth of IAPF's step on DenseCrowd).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def seen_by_bearing(x: float, y: float, points: np.ndarray, cells: np.ndarray,
                    evidence: np.ndarray, ranges: np.ndarray, reach: float, first: float,
                    spacing: float, resolution: float, confirm_evidence: float,
                    hit_evidence: float, keep_before_hit: float) -> np.ndarray:
    """(M,) bool over the sensed cells (their return ``points`` (M, 2) [m], flat ``cells``
    (M,) into ``evidence``) of those the beam nearest each by bearing (beam 0 at ``first``
    [rad], ``spacing`` [rad] apart; ``ranges`` (n,) [m]) passes through and goes on beyond by
    ``keep_before_hit``; only cells within ``reach`` [m] of the robot ``(x, y)`` count."""
    count = points.shape[0]
    beams = ranges.shape[0]
    seen = np.zeros(count, dtype=np.bool_)
    reach2 = reach * reach
    scale = 1.0 / spacing
    for i in range(count):
        dx = points[i, 0] - x
        dy = points[i, 1] - y
        if not dx * dx + dy * dy < reach2:
            continue
        value = evidence[cells[i]]
        distance = math.hypot(dx, dy)
        offset = (math.atan2(dy, dx) - first) * scale
        nearest = np.rint(offset)
        across = abs(offset - nearest) * (spacing * distance)
        beam = int(nearest) % beams
        width = (0.25 if value >= confirm_evidence else 0.5) * resolution
        inferred = value < hit_evidence
        if inferred:
            width = max(width, 0.5 * spacing * distance)
        if not across <= width:
            continue
        if not distance < ranges[beam] - keep_before_hit:
            continue
        if inferred:
            # both beams either side must go on beyond it
            other = (beam + (1 if offset - nearest >= 0.0 else -1)) % beams
            if not distance < ranges[other] - keep_before_hit:
                continue
        seen[i] = True
    return seen
