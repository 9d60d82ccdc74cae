"""What the sweeps (:mod:`agents.evaluation.noise_sweep`, :mod:`agents.evaluation.crowd_sweep`)
share: a summary's success and collision rates as JSON, and their curves on a plot."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from agents.evaluation.harness import Summary

__all__ = ["plot_rate_curves", "rate_entries"]


def rate_entries(summary: Summary) -> dict[str, dict[str, float]]:
    """``{"success": {...}, "collision": {...}}``, each the rate and its 95% Wilson interval
    (``rate``, ``low``, ``high``): a sweep row's JSON-ready rates."""
    return {name: {"rate": rate.rate, "low": rate.low, "high": rate.high}
            for name, rate in (("success", summary.success), ("collision", summary.collision))}


def plot_rate_curves(axis: Any, rows: Sequence[dict[str, Any]], colour: Any, policy: str
                     ) -> None:
    """One policy's success (solid) and collision (dashed) rates [%] against the rows'
    ``value`` on a matplotlib ``axis``, with the 95% intervals as bars (``rows`` sorted by
    value, each with :func:`rate_entries`' keys)."""
    xs = [row["value"] for row in rows]
    for key, style in (("success", "-o"), ("collision", "--s")):
        ys = np.array([100.0 * row[key]["rate"] for row in rows])
        low = ys - np.array([100.0 * row[key]["low"] for row in rows])
        high = np.array([100.0 * row[key]["high"] for row in rows]) - ys
        axis.errorbar(xs, ys, yerr=(low, high), fmt=style, capsize=3, color=colour,
                      label=f"{policy} {key}")
