"""Scenario generators: solvable (proved by an independent fine-grid search), shaped as their
names promise, and driven only by the generator they are given."""

from __future__ import annotations

import dataclasses
import itertools
import math

import gymnasium as gym
import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse.csgraph import connected_components

from iapf_gym import GENERATORS, HARD_ENV_IDS, Obstacle, Scenario, difficulty, is_solvable
from iapf_gym import grid as iapf_grid
from iapf_gym.generators import NARROW_CELLS, movers_clear_of_start, narrow_wall

SEEDS = range(500)
# crowd_sees_robot is crowd's draws with one flag changed (tested below), not a separate world
SUITES = sorted(set(GENERATORS) - {"crowd_sees_robot"})
PAPER_WORLDS = sorted(set(SUITES) - {"large"})
# the independent check's grid: 0.05 m on the paper's world, 0.2 m (1 / 4,000 of the side,
# 250,000 cells) on the 100 m one, which keeps 500 seeds of it to a few seconds
CHECK_CELL = {"large": 0.2}


def _reachable_fine(scenario: Scenario, cell: float = 0.05) -> bool:
    """Exact-clearance free cells (centre clears everything by the robot radius) on a 0.05 m
    grid, 8-connected components by scipy: an independent check of the generators' proof."""
    xs, ys = iapf_grid.cell_centres(scenario.size, cell)
    radius = scenario.robot_radius
    free = ((xs[None, :] > radius) & (xs[None, :] < scenario.size[0] - radius)
            & (ys[:, None] > radius) & (ys[:, None] < scenario.size[1] - radius))
    for x, y, r in scenario.obstacle_array(moving=False):
        reach = r + radius
        columns = (xs > x - reach - cell) & (xs < x + reach + cell)  # the circle's neighbourhood
        rows = (ys > y - reach - cell) & (ys < y + reach + cell)
        block = np.ix_(rows, columns)
        free[block] &= (xs[columns][None, :] - x) ** 2 + (ys[rows][:, None] - y) ** 2 > reach**2
    labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
    start = iapf_grid.to_cell(scenario.start, scenario.size, free.shape)
    goal = iapf_grid.to_cell(scenario.goal, scenario.size, free.shape)
    return bool(labels[start] != 0 and labels[start] == labels[goal])


def _segment_hits(start: np.ndarray, goal: np.ndarray, circles: np.ndarray, inflate: float
                  ) -> np.ndarray:
    """Which circles (inflated) the segment start-goal passes through."""
    direction = goal - start
    length = np.hypot(*direction)
    t = np.clip(((circles[:, :2] - start) @ direction) / length**2, 0.0, 1.0)
    nearest = start + t[:, None] * direction
    return np.hypot(*(circles[:, :2] - nearest).T) < circles[:, 2] + inflate


@pytest.mark.parametrize("name", SUITES)
def test_generated_scenarios_are_solvable_over_500_seeds(name: str) -> None:
    cell = CHECK_CELL.get(name, 0.05)
    for seed in SEEDS:
        scenario = GENERATORS[name](np.random.default_rng(seed))
        assert _reachable_fine(scenario, cell), f"{name} seed {seed} is not solvable"
        distance = np.hypot(*np.subtract(scenario.goal, scenario.start))
        if name == "large":
            assert 40.0 <= distance <= 135.0, f"seed {seed}: start and goal {distance:.2f} m apart"
            assert scenario.size == (100.0, 100.0)
        else:
            assert distance >= 15.0, f"{name} seed {seed}: start and goal {distance:.2f} m apart"
            assert scenario.size == (25.0, 20.0)
        assert scenario.robot_radius == 0.2


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_generators_are_deterministic_in_their_generator(name: str) -> None:
    first = GENERATORS[name](np.random.default_rng(7))
    assert GENERATORS[name](np.random.default_rng(7)) == first
    assert GENERATORS[name](np.random.default_rng(8)) != first


def test_paper_has_26_obstacles_of_radius_half_a_metre() -> None:
    for seed in range(50):
        scenario = GENERATORS["paper"](np.random.default_rng(seed))
        assert len(scenario.obstacles) == 26
        assert all(o.radius == 0.5 and o.known and not o.moving for o in scenario.obstacles)


def test_trap_puts_a_u_across_the_start_goal_line() -> None:
    for seed in range(50):
        scenario = GENERATORS["trap"](np.random.default_rng(seed))
        start, goal = np.array(scenario.start), np.array(scenario.goal)
        circles = scenario.obstacle_array()
        assert len(circles) > 26 - 6  # clutter (some cleared from the U's bowl) plus the U
        assert _segment_hits(start, goal, circles, 0.2).any(), f"seed {seed}: line is clear"


def test_unknown_blocks_the_known_shortest_path_with_unknown_goods() -> None:
    for seed in range(50):
        scenario = GENERATORS["unknown"](np.random.default_rng(seed))
        unknown = scenario.obstacle_array(known=False)
        assert len(unknown) >= 2
        known = scenario.known_static_obstacles()
        free = iapf_grid.free_space(scenario.size, known, scenario.robot_radius, 0.2)
        cells = iapf_grid.shortest_path(
            free, iapf_grid.to_cell(scenario.start, scenario.size, free.shape),
            iapf_grid.to_cell(scenario.goal, scenario.size, free.shape))
        assert cells is not None
        xs, ys = iapf_grid.cell_centres(scenario.size, 0.2)
        path = np.array([(xs[c], ys[r]) for r, c in cells])
        gaps = np.hypot(path[:, None, 0] - unknown[None, :, 0],
                        path[:, None, 1] - unknown[None, :, 1]) - unknown[None, :, 2]
        assert gaps.min() < scenario.robot_radius, f"seed {seed}: known path misses the goods"


def test_dynamic_has_moving_obstacles_crossing_the_line() -> None:
    for seed in range(50):
        scenario = GENERATORS["dynamic"](np.random.default_rng(seed))
        moving = [o for o in scenario.obstacles if o.moving]
        assert len(moving) == 4
        line = np.subtract(scenario.goal, scenario.start)
        for obstacle in moving:
            speed = np.hypot(*obstacle.velocity)
            assert 0.2 <= speed <= 0.5
            # velocity across the line, not along it
            assert abs(np.dot(obstacle.velocity, line)) / (speed * np.hypot(*line)) < 1e-9


def test_conservative_grid_path_is_collision_free() -> None:
    """The proof's premise: consecutive free cell centres are joined by collision-free
    segments, checked densely on random maps."""
    for seed in range(20):
        scenario = GENERATORS["paper"](np.random.default_rng(seed))
        circles = scenario.obstacle_array()
        free = iapf_grid.free_space(scenario.size, circles, scenario.robot_radius, 0.2)
        cells = iapf_grid.shortest_path(
            free, iapf_grid.to_cell(scenario.start, scenario.size, free.shape),
            iapf_grid.to_cell(scenario.goal, scenario.size, free.shape))
        if cells is None:
            continue
        xs, ys = iapf_grid.cell_centres(scenario.size, 0.2)
        path = np.array([(xs[c], ys[r]) for r, c in cells])
        dense = np.concatenate([np.linspace(a, b, 20) for a, b in itertools.pairwise(path)])
        gaps = np.hypot(dense[:, None, 0] - circles[None, :, 0],
                        dense[:, None, 1] - circles[None, :, 1]) - circles[None, :, 2]
        assert gaps.min() > scenario.robot_radius


# -- the hard suites (issue 10) ---------------------------------------------------------------


def test_hard_ids_name_the_new_generators() -> None:
    assert HARD_ENV_IDS == {"IAPF-Nav-Clutter-v0": "clutter", "IAPF-Nav-Narrow-v0": "narrow",
                            "IAPF-Nav-Maze-v0": "maze", "IAPF-Nav-Crowd-v0": "crowd",
                            "IAPF-Nav-Large-v0": "large", "IAPF-Nav-DenseCrowd-v0": "dense_crowd",
                            "IAPF-Nav-Crossing-v0": "crossing"}
    assert set(HARD_ENV_IDS.values()) <= set(GENERATORS)


def test_clutter_has_60_to_120_obstacles_of_radius_03_to_07() -> None:
    counts = []
    for seed in range(100):
        scenario = GENERATORS["clutter"](np.random.default_rng(seed))
        circles = scenario.obstacle_array()
        counts.append(len(circles))
        assert 60 <= len(circles) <= 120
        assert np.all((circles[:, 2] >= 0.3) & (circles[:, 2] <= 0.7))
        assert all(o.known and not o.moving for o in scenario.obstacles)
        # every obstacle lies wholly inside the world
        assert np.all(circles[:, :2] - circles[:, 2:] >= 0.0)
        assert np.all(circles[:, :2] + circles[:, 2:] <= np.array(scenario.size))
    assert min(counts) < 75 and max(counts) > 105  # the whole range is drawn


def _walls(scenario: Scenario, radius: float, link: float) -> list[np.ndarray]:
    """The obstacles of exactly ``radius`` grouped into chains: two are linked when their
    surfaces are at most ``link`` apart."""
    circles = scenario.obstacle_array()
    members = circles[np.isclose(circles[:, 2], radius, rtol=0.0, atol=1e-12)]
    gaps = (np.hypot(members[:, None, 0] - members[None, :, 0],
                     members[:, None, 1] - members[None, :, 1]) - 2.0 * radius)
    _, labels = connected_components(gaps <= link, directed=False)
    return [members[labels == label] for label in range(labels.max() + 1)]


def _plug(scenario: Scenario, circles: list[tuple[float, float, float]]) -> Scenario:
    extra = tuple(Obstacle(center=(x, y), radius=r) for x, y, r in circles)
    return dataclasses.replace(scenario, obstacles=scenario.obstacles + extra)


def test_narrow_walls_are_closed_but_for_one_passage_every_route_uses() -> None:
    wall_counts = set()
    widths = []
    for seed in range(60):
        scenario = GENERATORS["narrow"](np.random.default_rng(seed))
        walls = _walls(scenario, radius=0.4, link=0.85)
        wall_counts.add(len(walls))
        assert 1 <= len(walls) <= 3, f"seed {seed}: {len(walls)} walls"
        for wall in walls:
            # each wall spans the world from its floor to its ceiling
            assert wall[:, 1].min() - 0.4 <= 1e-9
            assert wall[:, 1].max() + 0.4 >= scenario.size[1] - 1e-9
            order = np.argsort(wall[:, 1])
            ordered = wall[order]
            gaps = np.hypot(*np.diff(ordered[:, :2], axis=0).T) - 0.8
            passages = np.flatnonzero(gaps > 1e-9)
            assert len(passages) == 1, f"seed {seed}: a wall with {len(passages)} openings"
            width = float(gaps[passages[0]])
            widths.append(width)
            assert 0.5 <= width <= 0.8, f"seed {seed}: passage of {width:.3f} m"
            # plugging the passage closes the world: every route uses it
            a, b = ordered[passages[0]], ordered[passages[0] + 1]
            middle = (a[:2] + b[:2]) / 2.0
            plugged = _plug(scenario, [(float(middle[0]), float(middle[1]), 0.45)])
            assert not _reachable_fine(plugged), f"seed {seed}: a route avoids the passage"
    assert wall_counts == {1, 2, 3}
    assert min(widths) < 0.55 and max(widths) > 0.75


def test_maze_has_staggered_walls_and_nested_traps_unknown_in_half_the_scenarios() -> None:
    unknown_share = []
    for seed in range(100):
        scenario = GENERATORS["maze"](np.random.default_rng(seed))
        walls = _walls(scenario, radius=0.35, link=0.0)
        assert 3 <= len(walls) <= 5, f"seed {seed}: {len(walls)} walls"
        traps = [o for o in scenario.obstacles if o.radius == 0.25]
        assert len({o.known for o in traps}) == 1  # all traps known, or all unknown
        assert all(o.known for o in scenario.obstacles if o.radius == 0.35)
        unknown_share.append(not traps[0].known)
        # two U's: the trap obstacles form two separate gap-free groups
        assert len(_walls(scenario, radius=0.25, link=0.0)) == 2
        if seed < 20 and not traps[0].known:
            # the traps lie across the plan the robot makes from its prior map
            assert difficulty(scenario)["unknown_blocked_share"] > 0.0, f"seed {seed}"
    assert 0.35 <= np.mean(unknown_share) <= 0.65


def test_maze_gaps_alternate_between_the_two_ends_of_the_walls() -> None:
    for seed in range(30):
        scenario = GENERATORS["maze"](np.random.default_rng(seed))
        walls = _walls(scenario, radius=0.35, link=0.0)
        # the walls run across one axis of the world; their open ends alternate
        axis = 1 if np.ptp(walls[0][:, 1]) > np.ptp(walls[0][:, 0]) else 0
        across = 1 - axis
        walls.sort(key=lambda wall: float(wall[0, across]))
        side = [bool(wall[:, axis].min() > 0.35 + 1e-6) for wall in walls]  # gap at the low end
        assert all(a != b for a, b in itertools.pairwise(side)), f"seed {seed}: {side}"


def test_crowd_movers_walk_between_goals_and_spawn_away_from_the_start() -> None:
    counts = []
    for seed in range(100):
        scenario = GENERATORS["crowd"](np.random.default_rng(seed))
        movers = [o for o in scenario.obstacles if o.moving]
        counts.append(len(movers))
        assert 10 <= len(movers) <= 30
        assert scenario.crowd is not None and not scenario.crowd.sees_robot
        static = scenario.obstacle_array(moving=False)
        for mover in movers:
            assert 0.3 <= np.hypot(*mover.velocity) <= 1.0
            assert len(mover.goals) >= 2
            gap = math.dist(mover.center, scenario.start) - mover.radius - scenario.robot_radius
            assert gap >= 1.5, f"seed {seed}: a mover spawns {gap:.2f} m from the robot"
            gaps = np.hypot(*(static[:, :2] - mover.center).T) - static[:, 2] - mover.radius
            assert gaps.min() > 0.0
        assert len(static) <= 12  # a sparse static map
    assert min(counts) < 14 and max(counts) > 26


def test_crowd_sees_robot_is_the_same_draw_with_the_flag_set() -> None:
    for seed in range(10):
        blind = GENERATORS["crowd"](np.random.default_rng(seed))
        seen = GENERATORS["crowd_sees_robot"](np.random.default_rng(seed))
        assert seen.crowd is not None and seen.crowd.sees_robot
        assert seen.obstacles == blind.obstacles and seen.start == blind.start


def test_large_is_100_m_square_with_400_obstacles() -> None:
    distances = []
    for seed in range(30):
        scenario = GENERATORS["large"](np.random.default_rng(seed))
        assert scenario.size == (100.0, 100.0)
        assert len(scenario.obstacles) == 400
        distances.append(math.dist(scenario.start, scenario.goal))
    assert min(distances) >= 40.0 and max(distances) <= 135.0
    assert max(distances) > 80.0  # long scenarios are drawn, not only the short end


def test_new_scenarios_round_trip_through_json() -> None:
    for name in ("clutter", "narrow", "maze", "crowd", "crowd_sees_robot", "large", "dense_crowd",
                 "crossing"):
        scenario = GENERATORS[name](np.random.default_rng(3))
        assert Scenario.from_json(scenario.to_json()) == scenario


@pytest.mark.parametrize("passage, provable", [(0.5, True), (0.39, False)])
def test_narrow_proof_opens_any_half_metre_doorway_and_never_a_closed_one(
        passage: float, provable: bool) -> None:
    """The 0.04 m grid proves a 0.5 m doorway open wherever it is and however the wall leans,
    and (being conservative) never one narrower than the robot's diameter."""
    rng = np.random.default_rng(0)
    for _ in range(60):
        circles, _ = narrow_wall(rng.uniform(8.0, 17.0), rng.uniform(-0.17, 0.17),
                                 rng.uniform(0.15, 0.85), passage)
        scenario = Scenario(name="doorway", size=(25.0, 20.0), robot_radius=0.2,
                            start=(2.0, 10.0), goal=(23.0, 10.0),
                            obstacles=tuple(Obstacle(center=(x, y), radius=r)
                                            for x, y, r in circles))
        assert is_solvable(scenario, NARROW_CELLS) is provable


def test_maze_step_limit_allows_three_times_the_route() -> None:
    """A maze's route runs up to about 5x its straight line: the generator sets max_steps to
    the env's rule applied to the route (3x its length at the default 1 m/s, 0.1 s)."""
    from iapf_gym.difficulty import grid_shortest_path

    for seed in range(12):
        scenario = GENERATORS["maze"](np.random.default_rng(seed))
        assert scenario.max_steps is not None
        route = grid_shortest_path(scenario, scenario.obstacle_array(moving=False))
        assert route is not None
        length = float(np.hypot(*np.diff(route, axis=0).T).sum())
        assert scenario.max_steps >= 3.0 * length / (1.0 * 0.1)
        assert Scenario.from_json(scenario.to_json()).max_steps == scenario.max_steps
    env = gym.make("IAPF-Nav-Maze-v0")
    _, info = env.reset(seed=3)
    assert info["max_episode_steps"] == info["scenario"].max_steps > 1000
    env.close()


# -- the crowd suites (issue 21) --------------------------------------------------------------


def _first_second_gap(scenario: Scenario, mover: Obstacle) -> float:
    """The smallest surface gap [m] between ``mover`` and the robot's disk at the start over
    the mover's first second, on its straight path (reflections only move it away from a
    point inside the world's margin, so the straight path is the worst case)."""
    times = np.linspace(0.0, 1.0, 101)[:, None]
    path = np.array(mover.center) + times * np.array(mover.velocity)
    distance = np.hypot(*(path - np.array(scenario.start)).T)
    return float(distance.min() - mover.radius - scenario.robot_radius)


def test_dense_crowd_has_40_to_60_movers_half_of_them_orca() -> None:
    counts = []
    for seed in range(60):
        scenario = GENERATORS["dense_crowd"](np.random.default_rng(seed))
        movers = [o for o in scenario.obstacles if o.moving]
        walkers = [o for o in movers if o.goals]
        counts.append(len(movers))
        assert 40 <= len(movers) <= 60
        assert len(walkers) == round(len(movers) / 2)
        assert scenario.crowd is not None and not scenario.crowd.sees_robot
        assert scenario.size == (25.0, 20.0) and len(scenario.obstacle_array(moving=False)) <= 12
        static = scenario.obstacle_array(moving=False)
        centres = np.array([o.center for o in movers])
        radii = np.array([o.radius for o in movers])
        for mover in movers:
            assert 0.3 <= math.hypot(*mover.velocity) <= 1.0
            assert _first_second_gap(scenario, mover) > 0.0, f"seed {seed}"
            gaps = np.hypot(*(static[:, :2] - mover.center).T) - static[:, 2] - mover.radius
            assert gaps.min() > 0.0, f"seed {seed}: a mover spawns in a static obstacle"
        apart = (np.hypot(centres[:, None, 0] - centres[None, :, 0],
                          centres[:, None, 1] - centres[None, :, 1])
                 - radii[:, None] - radii[None, :])
        np.fill_diagonal(apart, np.inf)
        assert apart.min() > 0.0, f"seed {seed}: two movers spawn overlapping"
        assert movers_clear_of_start(scenario)
    assert min(counts) < 44 and max(counts) > 56


def _line_crossing(scenario: Scenario, mover: Obstacle) -> float | None:
    """When [s] the mover's reflected path first crosses the start-goal segment, or None
    within 60 s (sampled every 0.05 s)."""
    times = np.arange(0.0, 60.0, 0.05)
    from agents.evaluation.metrics import moving_obstacle_centers

    one = dataclasses.replace(scenario, obstacles=(mover,))
    path = moving_obstacle_centers(one, times)[:, 0]
    start, goal = np.array(scenario.start), np.array(scenario.goal)
    line = goal - start
    normal = np.array((-line[1], line[0]))
    side = (path - start) @ normal
    along = (path - start) @ line / (line @ line)
    flips = np.flatnonzero((np.sign(side[:-1]) != np.sign(side[1:]))
                           & (along[:-1] > 0.0) & (along[:-1] < 1.0))
    return float(times[flips[0]]) if len(flips) else None


def test_crossing_movers_are_fast_and_cross_the_line_when_the_robot_would() -> None:
    counts, speeds = [], []
    for seed in range(60):
        scenario = GENERATORS["crossing"](np.random.default_rng(seed))
        movers = [o for o in scenario.obstacles if o.moving]
        counts.append(len(movers))
        assert 8 <= len(movers) <= 12
        length = math.dist(scenario.start, scenario.goal)
        for mover in movers:
            speed = math.hypot(*mover.velocity)
            speeds.append(speed)
            assert 0.8 <= speed <= 1.5 and not mover.goals
            assert _first_second_gap(scenario, mover) > 0.0, f"seed {seed}"
            when = _line_crossing(scenario, mover)
            # aimed at 20-80% of the line, timed within 2 s of a 1 m/s robot (at least 0 s)
            assert when is not None, f"seed {seed}: a mover never crosses the line"
            assert when <= 0.8 * length + 2.0 + 0.1, f"seed {seed}: crosses at {when:.1f} s"
        assert movers_clear_of_start(scenario)
    assert min(counts) == 8 and max(counts) == 12
    assert min(speeds) < 0.85 and max(speeds) > 1.45


def test_mover_check_refuses_a_mover_that_reaches_the_start_within_a_second() -> None:
    base = Scenario(name="s", size=(25.0, 20.0), robot_radius=0.2, start=(5.0, 10.0),
                    goal=(20.0, 10.0))
    # surface gap 2.0 - 0.3 - 0.2 = 1.5 m: a mover at 1.4 m/s cannot close it in 1 s, 1.6 can
    slow = Obstacle(center=(7.0, 10.0), radius=0.3, velocity=(-1.4, 0.0))
    fast = Obstacle(center=(7.0, 10.0), radius=0.3, velocity=(-1.6, 0.0))
    assert movers_clear_of_start(dataclasses.replace(base, obstacles=(slow,)))
    assert not movers_clear_of_start(dataclasses.replace(base, obstacles=(fast,)))
    # moving away counts the same: the check bounds any path, not the straight one
    away = Obstacle(center=(7.0, 10.0), radius=0.3, velocity=(1.6, 0.0))
    assert not movers_clear_of_start(dataclasses.replace(base, obstacles=(away,)))
    assert movers_clear_of_start(dataclasses.replace(base, obstacles=(away,)), horizon=0.5)
    # static obstacles are not movers
    wall = Obstacle(center=(5.6, 10.0), radius=0.3)
    assert movers_clear_of_start(dataclasses.replace(base, obstacles=(wall,)))


def test_crowd_suites_run_in_the_env() -> None:
    for env_id in ("IAPF-Nav-DenseCrowd-v0", "IAPF-Nav-Crossing-v0"):
        env = gym.make(env_id)
        _, info = env.reset(seed=10_000)
        assert info["scenario"].name == HARD_ENV_IDS[env_id]
        for _ in range(10):  # standing still for a second: no mover reaches the robot
            _, _, terminated, _, info = env.step(np.zeros(2, dtype=np.float32))
            assert not terminated and not info["collision"]
        env.close()


def test_crowd_suites_take_the_sweeps_mover_count_and_speed() -> None:
    from iapf_gym.generators import crossing, dense_crowd

    sparse = dense_crowd(np.random.default_rng(0), movers=(12, 12), speed=(0.5, 0.5))
    movers = [o for o in sparse.obstacles if o.moving]
    assert len(movers) == 12 and sum(bool(o.goals) for o in movers) == 6
    assert all(math.isclose(math.hypot(*o.velocity), 0.5) for o in movers)
    fast = crossing(np.random.default_rng(0), movers=(6, 6), speed=(2.0, 2.0))
    assert [round(math.hypot(*o.velocity), 9) for o in fast.obstacles if o.moving] == [2.0] * 6
    assert movers_clear_of_start(fast)
    # the defaults are the registered suites' draws
    assert dense_crowd(np.random.default_rng(4)) == GENERATORS["dense_crowd"](
        np.random.default_rng(4))
    with pytest.raises(ValueError, match=r"speed: expected a range \(low, high\) with 0 < low"):
        crossing(np.random.default_rng(0), speed=(1.5, 0.8))
    with pytest.raises(ValueError, match=r"movers: expected a range"):
        dense_crowd(np.random.default_rng(0), movers=(0, 5))
