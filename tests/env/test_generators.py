"""Scenario generators: solvable (proved by an independent fine-grid search), shaped as their
names promise, and driven only by the generator they are given."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import ndimage

from iapf_gym import GENERATORS, Scenario
from iapf_gym import grid as iapf_grid

SEEDS = range(500)


def _reachable_fine(scenario: Scenario, cell: float = 0.05) -> bool:
    """Exact-clearance free cells (centre clears everything by the robot radius) on a 0.05 m
    grid, 8-connected components by scipy: an independent check of the generators' proof."""
    xs, ys = iapf_grid.cell_centres(scenario.size, cell)
    radius = scenario.robot_radius
    free = ((xs[None, :] > radius) & (xs[None, :] < scenario.size[0] - radius)
            & (ys[:, None] > radius) & (ys[:, None] < scenario.size[1] - radius))
    for x, y, r in scenario.obstacle_array(moving=False):
        free &= (xs[None, :] - x) ** 2 + (ys[:, None] - y) ** 2 > (r + radius) ** 2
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


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_generated_scenarios_are_solvable_over_500_seeds(name: str) -> None:
    for seed in SEEDS:
        scenario = GENERATORS[name](np.random.default_rng(seed))
        assert _reachable_fine(scenario), f"{name} seed {seed} is not solvable"
        distance = np.hypot(*np.subtract(scenario.goal, scenario.start))
        assert distance >= 15.0, f"{name} seed {seed}: start and goal {distance:.2f} m apart"
        assert scenario.size == (25.0, 20.0) and scenario.robot_radius == 0.2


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
