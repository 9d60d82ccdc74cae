"""``iapf-nav bench planners``: how fast the planners are, measured in one run.

A* on the paper map
    The known map of ``IAPF-Nav-v0`` episodes (``map_seeds``), gridded at 0.1 m (250 x 200
    cells, the cost map of :mod:`agents.planners.occupancy`), start and goal across
    the map (both diagonals, 1 m from the corners). Each plan is timed on a fresh grid whose
    search graph and heuristic are *not* built yet (what the first plan of an episode costs):
    ``astar_ms_median``, with the planner's default backend (``astar_backend``: numba where
    installed); the same plan again on the prepared grid (what a replan costs when the map has
    not changed) gives ``astar_warm_ms_median``, and the pure numpy/scipy backend's first plan
    ``astar_numpy_ms_median``. The reference, ``textbook_astar_ms_median``, is a plain
    heapq-and-dict A* over every cell with the same moves, costs (eq. 12 weighted by the cost
    map) and heuristic (eq. 13), :func:`textbook_astar`, run on the same grids; ``ratio`` is
    textbook / ours (first plan), ``ratio_numpy`` textbook / the numpy backend. Every plan's
    cost is checked equal to the reference's to 1e-9 (``costs_equal``) and its cells equal to
    the numpy backend's (``paths_equal``). Numba compiles its kernels on the first call (or
    loads them from its cache): one warm-up plan runs before anything is timed, and its time,
    ``astar_first_call_s``, is in no median. Each plan runs ``repeats`` times and keeps its
    fastest time (on a shared machine, the others hold pauses while another process had the
    core); the figures are medians over the plans.

IAPF per control step
    The IAPF policy's wall time per ``predict`` over whole episodes (map updates and replans
    included) on each suite of ``iapf_env_ids`` (``iapf_seeds`` episodes each):
    ``iapf_step_ms_median`` and ``iapf_step_ms_p99`` over all steps of all suites, and the
    same per suite (``iapf_densecrowd_step_ms_median``, ... for ``IAPF-Nav-DenseCrowd-v0``,
    where the tracker and the predictive step have the most movers to handle). The
    episodes are deterministic, so each runs ``iapf_repeats`` times and
    every step keeps its fastest time: on a shared machine a single run's wall time also holds
    the pauses while another process has the core (its p99 is ``iapf_step_ms_p99_single_run``;
    the thread CPU time is ``iapf_step_cpu_ms_*``).

A* + DWA per control step
    The same measure for :class:`agents.planners.dwa.DWAPolicy` on the same suites, seeds and
    repeats: ``dwa_step_ms_median``, ``dwa_step_ms_p99``, ... (issue 11: median <= 0.5 ms).
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

import iapf_gym  # noqa: F401  (registers the envs)
from agents.planners.astar import AStarPlanner, resolve_backend, warm_up
from agents.planners.dwa import DWAPolicy
from agents.planners.iapf import IAPFPolicy
from agents.planners.occupancy import GridSpec, OccupancyGrid
from agents.planners.policy import Policy

_SQRT2 = math.sqrt(2.0)
_MOVES = ((0, 1, 1.0), (0, -1, 1.0), (1, 0, 1.0), (-1, 0, 1.0),
          (1, 1, _SQRT2), (1, -1, _SQRT2), (-1, 1, _SQRT2), (-1, -1, _SQRT2))
# the four standard suites, the hard ones with a per-step target (issue 10: IAPF median
# <= 0.3 ms, p99 <= 10 ms on Crowd and Large; issue 21: <= 0.5 ms, <= 10 ms on DenseCrowd, the
# predictive step's worst case) and Crossing; per-suite keys report each
DEFAULT_IAPF_ENV_IDS = ("IAPF-Nav-v0", "IAPF-Nav-Trap-v0", "IAPF-Nav-Unknown-v0",
                        "IAPF-Nav-Dynamic-v0", "IAPF-Nav-Crowd-v0", "IAPF-Nav-Large-v0",
                        "IAPF-Nav-DenseCrowd-v0", "IAPF-Nav-Crossing-v0")


def textbook_astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
                   resolution: float, factors: np.ndarray | None = None
                   ) -> tuple[float, list[tuple[int, int]]]:
    """Reference A*: ``heapq`` open list, ``dict`` costs and parents, every cell a node.

    8-connected, no corner cutting; g from eq. (12) (each step weighted by the mean cost
    factor of its two cells when ``factors`` is given), h from eq. (13).

    :param free: (rows, columns) boolean, True where the robot's centre may be.
    :param factors: (rows, columns) cost factors (>= 1), or None for plain lengths.
    :returns: (cost [m], cells from start to goal); ``(inf, [])`` when there is no path.
    """
    rows, columns = free.shape
    grid = free.tolist()  # nested lists, as a textbook Python A* holds its grid
    weight = (np.ones(free.shape) if factors is None else factors).tolist()
    goal_row, goal_column = goal
    cost = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    closed: set[tuple[int, int]] = set()
    frontier = [(resolution * math.hypot(goal_row - start[0], goal_column - start[1]), start)]
    while frontier:
        _, node = heapq.heappop(frontier)
        if node in closed:
            continue
        if node == goal:
            path = [node]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return cost[node], path[::-1]
        closed.add(node)
        row, column = node
        for d_row, d_column, length in _MOVES:
            next_row, next_column = row + d_row, column + d_column
            if not (0 <= next_row < rows and 0 <= next_column < columns):
                continue
            if not grid[next_row][next_column]:
                continue
            if d_row and d_column and not (grid[row + d_row][column]
                                           and grid[row][column + d_column]):
                continue
            neighbour = (next_row, next_column)
            new_cost = cost[node] + length * resolution * 0.5 * (
                weight[row][column] + weight[next_row][next_column])
            if new_cost < cost.get(neighbour, math.inf):
                cost[neighbour] = new_cost
                parent[neighbour] = node
                estimate = resolution * math.hypot(goal_row - next_row, goal_column - next_column)
                heapq.heappush(frontier, (new_cost + estimate, neighbour))
    return math.inf, []


def _paper_maps(seeds: Sequence[int]) -> list[tuple[np.ndarray, tuple[float, float], float]]:
    """(known obstacles, world size, robot radius) of IAPF-Nav-v0 episodes."""
    env = gym.make("IAPF-Nav-v0")
    maps = []
    try:
        for seed in seeds:
            _, info = env.reset(seed=int(seed))
            maps.append((np.asarray(info["known_obstacles"]),
                         (float(info["world_size"][0]), float(info["world_size"][1])),
                         float(info["robot_radius"])))
    finally:
        env.close()
    return maps


def bench_astar(map_seeds: Sequence[int] = range(5), repeats: int = 3,
                resolution: float = 0.1, backend: str = "auto"
                ) -> dict[str, float | int | bool | str]:
    """A* timings on paper maps (see the module docstring): each plan is timed ``repeats``
    times and keeps its fastest time; the figures are medians over the plans.

    :param backend: the backend timed as ours (:func:`agents.planners.astar.resolve_backend`);
        the numpy backend is timed beside it either way.
    """
    if repeats < 1:
        raise ValueError(f"repeats: expected at least 1, got {repeats}")
    backend = resolve_backend(backend)
    first_call_s = warm_up(backend)  # numba's compile (or cache load): in no median
    warm_up("numpy")
    cold, warm, numpy_cold, textbook = [], [], [], []
    costs_equal = paths_equal = True
    expansions = []
    for known, size, robot_radius in _paper_maps(map_seeds):
        spec = GridSpec(size, resolution)
        width, height = size
        corner = 1.0  # [m] from the walls
        pairs = [((corner, corner), (width - corner, height - corner)),
                 ((corner, height - corner), (width - corner, corner))]
        for start, goal in pairs:
            start_point, goal_point = np.array(start), np.array(goal)
            cold_runs, warm_runs, numpy_runs, textbook_runs = [], [], [], []
            for _ in range(repeats):
                grid = OccupancyGrid(spec, known, robot_radius)
                planner = AStarPlanner(grid, backend=backend)
                began = time.perf_counter_ns()
                result = planner.plan(start_point, goal_point)
                cold_runs.append((time.perf_counter_ns() - began) * 1e-6)
                began = time.perf_counter_ns()
                planner.plan(start_point, goal_point)
                warm_runs.append((time.perf_counter_ns() - began) * 1e-6)
                numpy_planner = AStarPlanner(OccupancyGrid(spec, known, robot_radius),
                                             backend="numpy")
                began = time.perf_counter_ns()
                numpy_result = numpy_planner.plan(start_point, goal_point)
                numpy_runs.append((time.perf_counter_ns() - began) * 1e-6)
                factors = grid.cost_grid()
                stride = spec.padded_columns
                cells = [((cell // stride) - 1, (cell % stride) - 1)
                         for cell in (result.cells[0], result.cells[-1])]
                began = time.perf_counter_ns()
                reference, _ = textbook_astar(np.isfinite(factors), cells[0], cells[1],
                                              resolution, factors)
                textbook_runs.append((time.perf_counter_ns() - began) * 1e-6)
                costs_equal &= abs(reference - result.cost) <= 1e-9
                costs_equal &= abs(reference - numpy_result.cost) <= 1e-9
                paths_equal &= result.cells == numpy_result.cells
            cold.append(min(cold_runs))
            warm.append(min(warm_runs))
            numpy_cold.append(min(numpy_runs))
            textbook.append(min(textbook_runs))
            expansions.append(result.expansions)
    astar_ms = float(np.median(cold))
    numpy_ms = float(np.median(numpy_cold))
    textbook_ms = float(np.median(textbook))
    return {
        "astar_backend": backend,
        "astar_first_call_s": first_call_s,
        "astar_ms_median": astar_ms,
        "astar_warm_ms_median": float(np.median(warm)),
        "astar_numpy_ms_median": numpy_ms,
        "textbook_astar_ms_median": textbook_ms,
        "ratio": textbook_ms / astar_ms,
        "ratio_numpy": textbook_ms / numpy_ms,
        "astar_expansions_median": float(np.median(expansions)),
        "astar_plans": len(cold),
        "costs_equal": bool(costs_equal),
        "paths_equal": bool(paths_equal),
    }


def _timed_episode(env: gym.Env, seed: int, make_policy: Callable[[], Policy] = IAPFPolicy
                   ) -> tuple[np.ndarray, np.ndarray, bool]:
    """Wall and thread CPU time [ms] of every ``predict`` of one episode (IAPF unless
    ``make_policy`` says otherwise), and success."""
    observation, info = env.reset(seed=seed)
    policy = make_policy()
    policy.reset(info)
    wall: list[float] = []
    cpu: list[float] = []
    terminated = truncated = False
    while not (terminated or truncated):
        began_wall, began_cpu = time.perf_counter_ns(), time.thread_time_ns()
        action, _ = policy.predict(observation, deterministic=True)
        cpu.append((time.thread_time_ns() - began_cpu) * 1e-6)
        wall.append((time.perf_counter_ns() - began_wall) * 1e-6)
        observation, _, terminated, truncated, info = env.step(action)
    return np.asarray(wall), np.asarray(cpu), bool(info["is_success"])


def bench_iapf_steps(env_ids: Sequence[str] = DEFAULT_IAPF_ENV_IDS,
                     seeds: Sequence[int] = range(5), repeats: int = 3,
                     make_policy: Callable[[], Policy] = IAPFPolicy, name: str = "iapf"
                     ) -> dict[str, float | int]:
    """IAPF cost per control step over whole episodes (see the module docstring).

    Episodes are deterministic, so each is run ``repeats`` times and every step's time is the
    fastest of its identical runs: a pause while another process had the core hits one run,
    not all of them. The p99 of the first run alone is reported too
    (``iapf_step_ms_p99_single_run``). ``make_policy`` and ``name`` time another policy
    under the keys ``{name}_...`` (:func:`bench_dwa_steps`).
    """
    if repeats < 1:
        raise ValueError(f"repeats: expected at least 1, got {repeats}")
    best_all: list[np.ndarray] = []
    single_all: list[np.ndarray] = []
    cpu_all: list[np.ndarray] = []
    result: dict[str, float | int] = {}
    for env_id in env_ids:
        env = gym.make(env_id)
        best_suite: list[np.ndarray] = []
        successes = 0
        try:
            for seed in seeds:
                runs = [_timed_episode(env, int(seed), make_policy) for _ in range(repeats)]
                walls = [run[0] for run in runs]
                if any(len(wall) != len(walls[0]) for wall in walls):
                    raise RuntimeError(f"{env_id} seed {seed}: expected identical episodes, got "
                                       f"{[len(wall) for wall in walls]} steps")
                best_suite.append(np.min(walls, axis=0))
                single_all.append(walls[0])
                cpu_all.append(np.min([run[1] for run in runs], axis=0))
                successes += runs[0][2]
        finally:
            env.close()
        best = np.concatenate(best_suite)
        best_all.append(best)
        key = _suite_key(env_id)
        result[f"{name}_{key}_step_ms_median"] = float(np.median(best))
        result[f"{name}_{key}_step_ms_p99"] = float(np.percentile(best, 99))
        result[f"{name}_{key}_successes"] = successes
    best = np.concatenate(best_all)
    cpu = np.concatenate(cpu_all)
    return {
        f"{name}_step_ms_median": float(np.median(best)),
        f"{name}_step_ms_p99": float(np.percentile(best, 99)),
        f"{name}_step_ms_max": float(best.max()),
        f"{name}_step_ms_p99_single_run": float(np.percentile(np.concatenate(single_all), 99)),
        f"{name}_step_cpu_ms_median": float(np.median(cpu)),
        f"{name}_step_cpu_ms_p99": float(np.percentile(cpu, 99)),
        f"{name}_steps": int(best.size),
        **result,
    }


def bench_dwa_steps(env_ids: Sequence[str] = DEFAULT_IAPF_ENV_IDS,
                    seeds: Sequence[int] = range(5), repeats: int = 3
                    ) -> dict[str, float | int]:
    """A* + DWA's cost per control step, measured as :func:`bench_iapf_steps` measures IAPF's
    (same suites, seeds and repeats): the keys ``dwa_step_ms_median``, ``dwa_step_ms_p99``,
    ... (issue 11's target: median <= 0.5 ms)."""
    return bench_iapf_steps(env_ids, seeds, repeats, DWAPolicy, "dwa")


#: the standard suites and their differential-drive twins (issue 19's step-cost target)
DIFF_PAIRS: tuple[tuple[str, str], ...] = (
    ("IAPF-Nav-v0", "IAPF-Nav-Diff-v0"), ("IAPF-Nav-Trap-v0", "IAPF-Nav-Trap-Diff-v0"),
    ("IAPF-Nav-Unknown-v0", "IAPF-Nav-Unknown-Diff-v0"),
    ("IAPF-Nav-Dynamic-v0", "IAPF-Nav-Dynamic-Diff-v0"))


def bench_diff_steps(seeds: Sequence[int] = range(10_000, 10_005),
                     pairs: Sequence[tuple[str, str]] = DIFF_PAIRS, repeats: int = 3
                     ) -> dict[str, float | int]:
    """IAPF's cost per control step on the differential-drive robot against the holonomic
    one (issue 19's target: a diff median at most 1.3x): thread CPU time of every
    ``predict`` over whole episodes, the holonomic and the diff episode of each suite and seed
    run one after the other in this process (so a busy spell of the machine hits both),
    medians and p99 over all steps, and their ratios.

    As in :func:`bench_iapf_steps`, each episode (deterministic) is run ``repeats`` times,
    the two robots' runs alternating, and every step's time is the fastest of its identical
    runs; the ratios of the first runs alone are reported too (``..._single_run``)."""
    if repeats < 1:
        raise ValueError(f"repeats: expected at least 1, got {repeats}")
    best: dict[str, list[np.ndarray]] = {"holonomic": [], "diff": []}
    first: dict[str, list[np.ndarray]] = {"holonomic": [], "diff": []}
    for seed in seeds:
        for holonomic_id, diff_id in pairs:
            runs: dict[str, list[np.ndarray]] = {"holonomic": [], "diff": []}
            for _ in range(repeats):
                for env_id, robot in ((holonomic_id, "holonomic"), (diff_id, "diff")):
                    env = gym.make(env_id)
                    try:
                        runs[robot].append(_timed_episode(env, int(seed))[1])
                    finally:
                        env.close()
            for robot, times in runs.items():
                if any(len(run) != len(times[0]) for run in times):
                    raise RuntimeError(f"{robot} seed {seed}: expected identical episodes, got "
                                       f"{[len(run) for run in times]} steps")
                best[robot].append(np.min(times, axis=0))
                first[robot].append(times[0])
    if not best["holonomic"]:
        raise ValueError("seeds: expected at least one seed, got none")
    hol, dif = np.concatenate(best["holonomic"]), np.concatenate(best["diff"])
    result: dict[str, float | int] = {
        "iapf_holonomic_step_cpu_ms_median": float(np.median(hol)),
        "iapf_holonomic_step_cpu_ms_p99": float(np.percentile(hol, 99)),
        "iapf_diff_step_cpu_ms_median": float(np.median(dif)),
        "iapf_diff_step_cpu_ms_p99": float(np.percentile(dif, 99)),
        "iapf_holonomic_steps": int(hol.size), "iapf_diff_steps": int(dif.size),
        "repeats": repeats}
    result["diff_over_holonomic_median"] = (result["iapf_diff_step_cpu_ms_median"]
                                            / result["iapf_holonomic_step_cpu_ms_median"])
    result["diff_over_holonomic_p99"] = (result["iapf_diff_step_cpu_ms_p99"]
                                         / result["iapf_holonomic_step_cpu_ms_p99"])
    hol1, dif1 = np.concatenate(first["holonomic"]), np.concatenate(first["diff"])
    result["diff_over_holonomic_median_single_run"] = float(np.median(dif1) / np.median(hol1))
    return result


def _suite_key(env_id: str) -> str:
    """``IAPF-Nav-Trap-v0`` -> ``trap``; the plain ``IAPF-Nav-v0`` is ``paper``."""
    name = env_id.removesuffix("-v0").removeprefix("IAPF-Nav")
    return name.strip("-").lower() or "paper"


def run_planner_bench(map_seeds: Sequence[int] = range(5), repeats: int = 3,
                      iapf_env_ids: Sequence[str] = DEFAULT_IAPF_ENV_IDS,
                      iapf_seeds: Sequence[int] = range(5), iapf_repeats: int = 3
                      ) -> dict[str, float | int | bool | str]:
    """Every planner figure of ``iapf-nav bench planners`` in one dict (module docstring).

    :param map_seeds: IAPF-Nav-v0 seeds whose maps the A* timings use (2 plans each).
    :param repeats: cold and warm timings per plan.
    :param iapf_env_ids: suites whose episodes time the IAPF policy.
    :param iapf_seeds: episodes per suite.
    :param iapf_repeats: identical runs of each episode; each step keeps its fastest.

    DWA's per-step cost is measured on the same suites, seeds and repeats (``dwa_*``).
    """
    return {**bench_astar(map_seeds, repeats),
            **bench_iapf_steps(iapf_env_ids, iapf_seeds, iapf_repeats),
            **bench_dwa_steps(iapf_env_ids, iapf_seeds, iapf_repeats)}
