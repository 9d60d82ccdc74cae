"""Scenario generators: random worlds drawn only from the generator they are given.

Every generator returns a scenario that is *solvable*: the robot disk can reach the goal among
the static obstacles, proved on a conservative grid (:func:`iapf_gym.grid.free_space`). Draws
that fail the check are thrown away and drawn again, so the distribution is that of the
paper's random placement conditioned on solvability.

=============  ==================================================================================
name           world
=============  ==================================================================================
``paper``      the paper's section 5: 25 m x 20 m, 26 obstacles of radius 0.5 m placed uniformly,
               robot radius 0.2 m, start and goal at least 15 m apart
``trap``       ``paper`` clutter plus a U-shaped wall of obstacles across the start-goal line,
               opening toward the start: the local minimum of section 2.3
``unknown``    a ``paper`` map plus a wall of goods stacked across the known map's shortest path
               after the map was made (``known: false``, section 4)
``dynamic``    a ``paper`` map plus obstacles moving across the start-goal line (0.2-0.5 m/s)
=============  ==================================================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from iapf_gym import grid
from iapf_gym.scenario import Obstacle, Scenario

PAPER_SIZE = (25.0, 20.0)  # [m]
PAPER_OBSTACLES = 26
OBSTACLE_RADIUS = 0.5  # [m]
ROBOT_RADIUS = 0.2  # [m]
MIN_START_GOAL_DISTANCE = 15.0  # [m]
START_CLEARANCE = 0.5  # [m] start and goal keep at least this gap to every obstacle surface
SOLVABILITY_CELLS = (0.2, 0.1)  # [m] grids of the solvability proof, coarse (fast) first
WALL_SPACING = 0.8  # [m] centre spacing of obstacles forming a wall: overlapping, no gap
MAX_ATTEMPTS = 1000

Generator = Callable[[np.random.Generator], Scenario]


def _point(rng: np.random.Generator, size: tuple[float, float], border: float) -> np.ndarray:
    return rng.uniform((border, border), (size[0] - border, size[1] - border))


def _clear(point: np.ndarray, circles: np.ndarray, gap: float) -> bool:
    """Whether ``point`` is at least ``gap`` from the surface of every circle."""
    if not len(circles):
        return True
    distances = np.hypot(circles[:, 0] - point[0], circles[:, 1] - point[1]) - circles[:, 2]
    return bool(distances.min() >= gap)


def _inside(circles: np.ndarray, size: tuple[float, float]) -> bool:
    """Whether every circle lies wholly inside the world."""
    return bool(np.all((circles[:, 0] >= circles[:, 2]) & (circles[:, 0] <= size[0] - circles[:, 2])
                       & (circles[:, 1] >= circles[:, 2])
                       & (circles[:, 1] <= size[1] - circles[:, 2])))


def _clutter(rng: np.random.Generator, count: int = PAPER_OBSTACLES) -> np.ndarray:
    """``count`` obstacles of the paper's radius, centres uniform over the world."""
    centres = rng.uniform((OBSTACLE_RADIUS, OBSTACLE_RADIUS),
                          (PAPER_SIZE[0] - OBSTACLE_RADIUS, PAPER_SIZE[1] - OBSTACLE_RADIUS),
                          size=(count, 2))
    return np.column_stack((centres, np.full(count, OBSTACLE_RADIUS)))


def _start_goal(rng: np.random.Generator, circles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and goal clear of ``circles``, at least ``MIN_START_GOAL_DISTANCE`` apart."""
    gap = ROBOT_RADIUS + START_CLEARANCE
    border = ROBOT_RADIUS + START_CLEARANCE
    for _ in range(MAX_ATTEMPTS):
        start = _point(rng, PAPER_SIZE, border)
        goal = _point(rng, PAPER_SIZE, border)
        if (np.hypot(*(goal - start)) >= MIN_START_GOAL_DISTANCE and _clear(start, circles, gap)
                and _clear(goal, circles, gap)):
            return start, goal
    raise RuntimeError("could not place a start and a goal; the map is too crowded")


def _wall(centre: np.ndarray, direction: np.ndarray, length: float) -> np.ndarray:
    """Obstacles in a gap-free row of ``length`` metres along ``direction``, centred."""
    count = max(2, math.ceil(length / WALL_SPACING) + 1)
    offsets = np.linspace(-length / 2.0, length / 2.0, count)
    centres = centre[None, :] + offsets[:, None] * direction[None, :]
    return np.column_stack((centres, np.full(count, OBSTACLE_RADIUS)))


def is_solvable(scenario: Scenario, cells: tuple[float, ...] = SOLVABILITY_CELLS) -> bool:
    """Whether the robot can reach the goal among the static obstacles.

    Proved on conservative grids: a path on any of them is a real path. The coarse grid is
    tried first because it is four times cheaper and settles almost every map.
    """
    circles = scenario.obstacle_array(moving=False)
    for cell in cells:
        free = grid.free_space(scenario.size, circles, scenario.robot_radius, cell)
        source = grid.to_cell(scenario.start, scenario.size, free.shape)
        target = grid.to_cell(scenario.goal, scenario.size, free.shape)
        if grid.reachable(free, source, target):
            return True
    return False


def _scenario(name: str, start: np.ndarray, goal: np.ndarray, obstacles: list[Obstacle]
              ) -> Scenario:
    return Scenario(name=name, size=PAPER_SIZE, robot_radius=ROBOT_RADIUS,
                    start=(float(start[0]), float(start[1])),
                    goal=(float(goal[0]), float(goal[1])), obstacles=tuple(obstacles))


def _static(circles: np.ndarray, known: bool = True) -> list[Obstacle]:
    return [Obstacle(center=(float(x), float(y)), radius=float(r), known=known)
            for x, y, r in circles]


def _draw(rng: np.random.Generator, attempt: Callable[[np.random.Generator], Scenario | None]
          ) -> Scenario:
    """Call ``attempt`` until it returns a solvable scenario."""
    for _ in range(MAX_ATTEMPTS):
        scenario = attempt(rng)
        if scenario is not None and is_solvable(scenario):
            return scenario
    raise RuntimeError(f"no solvable scenario in {MAX_ATTEMPTS} draws")


def paper(rng: np.random.Generator) -> Scenario:
    """The paper's experimental world (section 5)."""

    def attempt(rng: np.random.Generator) -> Scenario:
        circles = _clutter(rng)
        start, goal = _start_goal(rng, circles)
        return _scenario("paper", start, goal, _static(circles))

    return _draw(rng, attempt)


TRAP_WIDTH = 3.6  # [m] inner width of the U
TRAP_DEPTH = 2.4  # [m] length of the U's arms


def u_shape(bottom_centre: np.ndarray, toward_goal: np.ndarray,
            width: float = TRAP_WIDTH, depth: float = TRAP_DEPTH) -> np.ndarray:
    """A U of gap-free obstacles whose bottom is centred at ``bottom_centre`` and faces
    ``toward_goal``; its arms reach back by ``depth``, so it opens away from the goal."""
    forward = toward_goal / np.hypot(*toward_goal)
    normal = np.array((-forward[1], forward[0]))
    bottom = _wall(bottom_centre, normal, width)
    arm_count = max(2, math.ceil(depth / WALL_SPACING) + 1)
    back = np.linspace(0.0, depth, arm_count)[1:]
    arms = [bottom_centre[None, :] + side * width / 2.0 * normal[None, :]
            - back[:, None] * forward[None, :] for side in (-1.0, 1.0)]
    arm_circles = [np.column_stack((arm, np.full(len(arm), OBSTACLE_RADIUS))) for arm in arms]
    return np.concatenate([bottom, *arm_circles])


def trap(rng: np.random.Generator, traps: int = 1) -> Scenario:
    """``paper`` clutter plus ``traps`` U-shaped groups across the start-goal line."""
    if traps < 1:
        raise ValueError(f"traps: expected at least 1, got {traps}")

    def attempt(rng: np.random.Generator) -> Scenario | None:
        clutter = _clutter(rng)
        start, goal = _start_goal(rng, clutter)
        line = goal - start
        distance = float(np.hypot(*line))
        fractions = np.sort(rng.uniform(0.45, 0.65, size=traps)) if traps == 1 else \
            np.linspace(0.35, 0.75, traps)
        shapes = [u_shape(start + fraction * line, line) for fraction in fractions]
        u_circles = np.concatenate(shapes)
        if not _inside(u_circles, PAPER_SIZE):
            return None
        gap = ROBOT_RADIUS + START_CLEARANCE + 1.0
        if not (_clear(start, u_circles, gap) and _clear(goal, u_circles, gap)):
            return None
        # clutter inside a U's bowl or in its mouth would change the trap: leave it out
        keep = np.ones(len(clutter), dtype=bool)
        forward = line / distance
        for fraction in fractions:
            along = (clutter[:, :2] - start) @ forward - fraction * distance
            across = (clutter[:, :2] - start) @ np.array((-forward[1], forward[0]))
            keep &= ~((along > -TRAP_DEPTH - 1.5) & (along < 0.5)
                      & (np.abs(across) < TRAP_WIDTH / 2.0 + 0.2))
        return _scenario("trap", start, goal, _static(np.concatenate((clutter[keep], u_circles))))

    return _draw(rng, attempt)


UNKNOWN_WALL_LENGTH = 3.2  # [m] goods stacked across the planned path
UNKNOWN_SEARCH_CELL = 0.2  # [m] grid of the known map's shortest path


def unknown(rng: np.random.Generator) -> Scenario:
    """A ``paper`` map plus a wall of unknown goods across the known map's shortest path."""

    def attempt(rng: np.random.Generator) -> Scenario | None:
        known = _clutter(rng)
        start, goal = _start_goal(rng, known)
        base = _scenario("unknown", start, goal, _static(known))
        free = grid.free_space(PAPER_SIZE, known, ROBOT_RADIUS, UNKNOWN_SEARCH_CELL)
        source = grid.to_cell(base.start, PAPER_SIZE, free.shape)
        target = grid.to_cell(base.goal, PAPER_SIZE, free.shape)
        cells = grid.shortest_path(free, source, target)
        if cells is None:
            return None
        xs, ys = grid.cell_centres(PAPER_SIZE, UNKNOWN_SEARCH_CELL)
        path = np.array([(xs[column], ys[row]) for row, column in cells])
        steps = np.hypot(*np.diff(path, axis=0).T)
        arc = np.concatenate(([0.0], np.cumsum(steps)))
        index = int(np.searchsorted(arc, rng.uniform(0.35, 0.65) * arc[-1]))
        index = min(max(index, 2), len(path) - 3)
        tangent = path[index + 2] - path[index - 2]
        tangent /= np.hypot(*tangent)
        goods = _wall(path[index], np.array((-tangent[1], tangent[0])), UNKNOWN_WALL_LENGTH)
        gap = ROBOT_RADIUS + START_CLEARANCE + 1.0
        if not (_inside(goods, PAPER_SIZE) and _clear(start, goods, gap)
                and _clear(goal, goods, gap)):
            return None
        return _scenario("unknown", start, goal, _static(known) + _static(goods, known=False))

    return _draw(rng, attempt)


MOVING_OBSTACLES = 4
MOVING_SPEED = (0.2, 0.5)  # [m/s]


def dynamic(rng: np.random.Generator) -> Scenario:
    """A ``paper`` map plus obstacles moving back and forth across the start-goal line."""

    def attempt(rng: np.random.Generator) -> Scenario | None:
        static = _clutter(rng)
        start, goal = _start_goal(rng, static)
        line = goal - start
        normal = np.array((-line[1], line[0])) / np.hypot(*line)
        fractions = np.linspace(0.25, 0.75, MOVING_OBSTACLES)
        offsets = rng.uniform(-3.0, 3.0, size=MOVING_OBSTACLES)
        speeds = rng.uniform(*MOVING_SPEED, size=MOVING_OBSTACLES)
        signs = rng.choice((-1.0, 1.0), size=MOVING_OBSTACLES)
        centres = start + fractions[:, None] * line + offsets[:, None] * normal
        movers = np.column_stack((centres, np.full(MOVING_OBSTACLES, OBSTACLE_RADIUS)))
        gap = ROBOT_RADIUS + START_CLEARANCE + 1.0
        if not (_inside(movers, PAPER_SIZE) and _clear(start, movers, gap)
                and _clear(goal, movers, gap)):
            return None
        moving = [Obstacle(center=(float(x), float(y)), radius=OBSTACLE_RADIUS,
                           velocity=(float(v[0]), float(v[1])))
                  for (x, y), v in zip(centres, (signs * speeds)[:, None] * normal, strict=True)]
        return _scenario("dynamic", start, goal, _static(static) + moving)

    return _draw(rng, attempt)


GENERATORS: dict[str, Generator] = {
    "paper": paper,
    "trap": trap,
    "unknown": unknown,
    "dynamic": dynamic,
}
