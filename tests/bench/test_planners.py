"""``iapf-nav bench planners``: the figures are there, and the reference agrees with A*."""

from __future__ import annotations

import math

import pytest

from agents.bench.planners import bench_astar, run_planner_bench
from agents.planners.astar import numba_available

REQUIRED = ("astar_ms_median", "astar_numpy_ms_median", "textbook_astar_ms_median", "ratio",
            "ratio_numpy", "astar_first_call_s", "iapf_step_ms_median", "iapf_step_ms_p99",
            "dwa_step_ms_median", "dwa_step_ms_p99")


def test_bench_reports_every_figure() -> None:
    result = run_planner_bench(map_seeds=[0], repeats=1, iapf_env_ids=["IAPF-Nav-v0"],
                               iapf_seeds=[0], iapf_repeats=2)
    for key in REQUIRED:
        assert isinstance(result[key], float) and math.isfinite(result[key]) and result[key] > 0
    assert result["costs_equal"] is True
    assert result["paths_equal"] is True
    assert result["astar_backend"] == ("numba" if numba_available() else "numpy")
    assert result["ratio"] == result["textbook_astar_ms_median"] / result["astar_ms_median"]
    assert result["ratio_numpy"] == (result["textbook_astar_ms_median"]
                                     / result["astar_numpy_ms_median"])
    assert result["astar_plans"] == 2
    assert result["iapf_paper_successes"] == 1
    assert result["dwa_paper_successes"] == 1


def test_bench_astar_can_time_the_numpy_backend_as_ours() -> None:
    result = bench_astar(map_seeds=[1], repeats=1, backend="numpy")
    assert result["astar_backend"] == "numpy"
    assert result["costs_equal"] is True and result["paths_equal"] is True


def test_bench_astar_rejects_an_unknown_backend() -> None:
    with pytest.raises(ValueError, match="backend: expected one of"):
        bench_astar(map_seeds=[0], repeats=1, backend="fortran")


def test_the_diff_step_bench_reports_both_robots_and_their_ratio() -> None:
    from agents.bench.planners import bench_diff_steps

    result = bench_diff_steps(seeds=[0], pairs=[("IAPF-Nav-v0", "IAPF-Nav-Diff-v0")],
                              repeats=2)
    assert result["iapf_holonomic_steps"] > 0 and result["iapf_diff_steps"] > 0
    assert result["repeats"] == 2 and result["diff_over_holonomic_median_single_run"] > 0.0
    assert result["diff_over_holonomic_median"] == pytest.approx(
        result["iapf_diff_step_cpu_ms_median"] / result["iapf_holonomic_step_cpu_ms_median"])
    with pytest.raises(ValueError, match="seeds"):
        bench_diff_steps(seeds=[])
    with pytest.raises(ValueError, match="repeats"):
        bench_diff_steps(seeds=[0], repeats=0)
