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
``clutter``    the paper's world with 60-120 obstacles of radius 0.3-0.7 m
``narrow``     1-3 walls of touching obstacles across the world, each with one passage of
               0.5-0.8 m between obstacle surfaces that every route must use, and light clutter
``maze``       3-5 staggered walls with alternating gaps, then a U-trap nested inside a U-trap
               in front of the goal, opening toward the maze; the traps are unknown
               (``known: false``) in half of the scenarios
``crowd``      a sparse static map and 10-30 crowd movers (0.3-1.0 m/s) walking between random
               goals, steered by ORCA (:mod:`iapf_gym.crowd`); they do not see the robot
``crowd_sees_robot``  the same crowd, with ``crowd.sees_robot``: the movers avoid the robot too
``large``      100 m x 100 m with 400 obstacles of radius 0.3-0.7 m, start and goal 40-135 m apart
``dense_crowd``  the crowd's sparse map and 40-60 movers (0.3-1.0 m/s) blind to the robot, half
               ORCA crowd movers, half linear movers that reflect off the walls
``crossing``   the crowd's sparse map and 8-12 linear movers (0.8-1.5 m/s) aimed across the
               start-goal line, timed to cross it about when a 1 m/s robot passes
=============  ==================================================================================

The first four are the standard suites, the rest (``crowd_sees_robot`` aside) the hard ones
(:data:`iapf_gym.HARD_ENV_IDS`; the last two are issue 21's crowd suites, which also keep every
mover unable to reach the robot's start disk in its first second, :func:`movers_clear_of_start`,
and begin with the crowd's draws, so a seed mostly gives the same static map, start and goal
as ``crowd``: the crowd suites differ in their movers). Proofs use :func:`is_solvable` with
grids fine enough for each suite: ``narrow`` adds a 0.04 m grid, on which any passage of at
least 0.5 m between surfaces is provably open for the 0.2 m robot (its free waist, 0.5 - 2 x
(0.2 + 0.04 x sqrt(2) / 2) = 0.043 m, exceeds the cell, so a chain of free cells crosses it).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable

import numpy as np

from iapf_gym import grid
from iapf_gym.scenario import EPISODE_DISTANCE_FACTOR, CrowdParams, Obstacle, Scenario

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


_EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)


def is_solvable(scenario: Scenario, cells: tuple[float, ...] = SOLVABILITY_CELLS) -> bool:
    """Whether the robot can reach the goal among the static obstacles.

    Proved on conservative grids (:func:`iapf_gym.grid.free_space`): a path on any of them is a
    real path. The coarse grid is tried first because it is four times cheaper and settles
    almost every map. Connectivity is that of 8-connected free cells (scipy's labelling, the
    same answer as :func:`iapf_gym.grid.reachable`, faster on large grids).

    :param cells: the grids' cell sizes [m], tried in turn.
    """
    from scipy import ndimage

    circles = scenario.obstacle_array(moving=False)
    for cell in cells:
        free = grid.free_space(scenario.size, circles, scenario.robot_radius, cell)
        source = grid.to_cell(scenario.start, scenario.size, free.shape)
        target = grid.to_cell(scenario.goal, scenario.size, free.shape)
        if not (free[source] and free[target]):
            continue
        labels, _ = ndimage.label(free, structure=_EIGHT_CONNECTED)
        if labels[source] == labels[target]:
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


def _draw(rng: np.random.Generator, attempt: Callable[[np.random.Generator], Scenario | None],
          cells: tuple[float, ...] = SOLVABILITY_CELLS) -> Scenario:
    """Call ``attempt`` until it returns a solvable scenario (proved on grids of ``cells``)."""
    for _ in range(MAX_ATTEMPTS):
        scenario = attempt(rng)
        if scenario is not None and is_solvable(scenario, cells):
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


# -- the hard suites (issue 10) ---------------------------------------------------------------


def _radii(rng: np.random.Generator, count: int, low: float, high: float) -> np.ndarray:
    return rng.uniform(low, high, size=count)


def _scatter(rng: np.random.Generator, size: tuple[float, float], radii: np.ndarray
             ) -> np.ndarray:
    """Circles of the given radii, centres uniform over the world, each wholly inside it."""
    radii = np.asarray(radii, dtype=np.float64)
    low = np.column_stack((radii, radii))
    high = np.column_stack((size[0] - radii, size[1] - radii))
    return np.column_stack((rng.uniform(low, high), radii))


def _start_goal_in(rng: np.random.Generator, size: tuple[float, float], circles: np.ndarray,
                   distance: tuple[float, float]) -> tuple[np.ndarray, np.ndarray] | None:
    """Start and goal clear of ``circles`` by ``START_CLEARANCE``, ``distance`` [m] apart."""
    gap = border = ROBOT_RADIUS + START_CLEARANCE
    for _ in range(MAX_ATTEMPTS):
        start = _point(rng, size, border)
        goal = _point(rng, size, border)
        apart = float(np.hypot(*(goal - start)))
        if (distance[0] <= apart <= distance[1] and _clear(start, circles, gap)
                and _clear(goal, circles, gap)):
            return start, goal
    return None


def _sized(name: str, size: tuple[float, float], start: np.ndarray, goal: np.ndarray,
           obstacles: list[Obstacle], crowd: CrowdParams | None = None) -> Scenario:
    return Scenario(name=name, size=size, robot_radius=ROBOT_RADIUS,
                    start=(float(start[0]), float(start[1])),
                    goal=(float(goal[0]), float(goal[1])), obstacles=tuple(obstacles), crowd=crowd)


def _flip(rng: np.random.Generator, size: tuple[float, float], *arrays: np.ndarray
          ) -> list[np.ndarray]:
    """Mirror points or circles (x, y first) in x and/or y, each with probability 1/2, so a
    layout built in one frame comes in all four orientations."""
    flips = rng.random(2) < 0.5
    mirrored = []
    for array in arrays:
        out = np.array(array, dtype=np.float64, copy=True)
        for axis in range(2):
            if flips[axis]:
                out[..., axis] = size[axis] - out[..., axis]
        mirrored.append(out)
    return mirrored


def _row(first: np.ndarray, last: np.ndarray, radius: float, spacing: float) -> np.ndarray:
    """Circles of ``radius`` from centre ``first`` to centre ``last``, evenly, at most
    ``spacing`` apart (centre to centre)."""
    length = float(np.hypot(*(last - first)))
    count = max(2, math.ceil(length / spacing) + 1)
    t = np.linspace(0.0, 1.0, count)[:, None]
    centres = first[None, :] + t * (last - first)[None, :]
    return np.column_stack((centres, np.full(count, radius)))


def _gaps(circles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Surface gap of each point to the nearest circle, (P,)."""
    if not len(circles):
        return np.full(len(points), np.inf)
    return (np.hypot(points[:, None, 0] - circles[None, :, 0],
                     points[:, None, 1] - circles[None, :, 1]) - circles[None, :, 2]).min(axis=1)


CLUTTER_COUNT = (60, 120)  # obstacles, inclusive
CLUTTER_RADIUS = (0.3, 0.7)  # [m]


def clutter(rng: np.random.Generator) -> Scenario:
    """The paper's world much more densely cluttered: 60-120 obstacles of radius 0.3-0.7 m."""

    def attempt(rng: np.random.Generator) -> Scenario | None:
        count = int(rng.integers(CLUTTER_COUNT[0], CLUTTER_COUNT[1] + 1))
        circles = _scatter(rng, PAPER_SIZE, _radii(rng, count, *CLUTTER_RADIUS))
        ends = _start_goal_in(rng, PAPER_SIZE, circles, (MIN_START_GOAL_DISTANCE, math.inf))
        if ends is None:
            return None
        return _sized("clutter", PAPER_SIZE, *ends, _static(circles))

    return _draw(rng, attempt)


NARROW_WALLS = (1, 3)  # walls across the world, inclusive
NARROW_PASSAGE = (0.5, 0.8)  # [m] between the two obstacle surfaces of a wall's passage
NARROW_WALL_RADIUS = 0.4  # [m]
NARROW_TOUCHING = 0.98  # wall obstacles' centres are this fraction of a diameter apart
NARROW_TILT = math.radians(10.0)  # walls lean at most this far from the y axis
NARROW_WALL_ZONE = (6.5, 18.5)  # [m] x range of the walls' mid-points (canonical frame)
NARROW_START_X = (0.7, 3.0)  # [m] the start's strip (canonical frame)
NARROW_GOAL_X = (22.0, 24.3)  # [m] the goal's strip (canonical frame)
NARROW_MIN_WALL_GAP = 2.5  # [m] between two walls' centre lines
NARROW_CLUTTER = (8, 16)  # obstacles, inclusive
NARROW_CLUTTER_RADIUS = (0.3, 0.5)  # [m]
NARROW_CLUTTER_GAP = 1.0  # [m] clutter keeps this gap to the walls' surfaces
NARROW_CELLS = (0.1, 0.04)  # [m] the 0.04 m grid proves any passage >= 0.5 m open


def narrow_wall(x_mid: float, tilt: float, passage_at: float, passage: float,
                height: float = PAPER_SIZE[1], radius: float = NARROW_WALL_RADIUS
                ) -> tuple[np.ndarray, np.ndarray]:
    """A wall of touching obstacles across the world from y = 0 to y = ``height``, with one
    passage; returns the circles and the passage's mid-point.

    :param x_mid: x of the wall's centre line at mid-height [m].
    :param tilt: the wall's angle from the y axis [rad].
    :param passage_at: where the passage is, as a fraction of the wall's length.
    :param passage: the gap between the surfaces of the two obstacles beside it [m].
    """
    direction = np.array((math.sin(tilt), math.cos(tilt)))
    first = np.array((x_mid - (height / 2.0 - radius) * math.tan(tilt), radius))
    length = (height - 2.0 * radius) / math.cos(tilt)  # end obstacles touch the world's walls
    middle = passage_at * length
    half = radius + passage / 2.0  # from the passage's mid-point to each side's centre
    spacing = 2.0 * radius * NARROW_TOUCHING
    below = _row(first, first + (middle - half) * direction, radius, spacing)
    above = _row(first + (middle + half) * direction, first + length * direction, radius,
                 spacing)
    return np.concatenate((below, above)), first + middle * direction


def narrow(rng: np.random.Generator) -> Scenario:
    """1-3 walls across the world, each closed but for one passage of 0.5-0.8 m."""

    def attempt(rng: np.random.Generator) -> Scenario | None:
        count = int(rng.integers(NARROW_WALLS[0], NARROW_WALLS[1] + 1))
        zone = NARROW_WALL_ZONE
        pitch = (zone[1] - zone[0]) / count
        mids = zone[0] + pitch * (np.arange(count) + 0.5) + rng.uniform(-0.2, 0.2, count) * pitch
        tilts = rng.uniform(-NARROW_TILT, NARROW_TILT, count)
        fractions = rng.uniform(0.15, 0.85, count)
        widths = rng.uniform(*NARROW_PASSAGE, count)
        height = PAPER_SIZE[1]
        ends = [(mid - height / 2.0 * math.tan(t), mid + height / 2.0 * math.tan(t))
                for mid, t in zip(mids, tilts, strict=True)]
        for (low_a, high_a), (low_b, high_b) in itertools.pairwise(ends):
            if min(low_b - low_a, high_b - high_a) < NARROW_MIN_WALL_GAP:
                return None
        walls = [narrow_wall(mid, t, f, w)
                 for mid, t, f, w in zip(mids, tilts, fractions, widths, strict=True)]
        wall_circles = np.concatenate([circles for circles, _ in walls])
        passages = np.array([middle for _, middle in walls])
        start = np.array((rng.uniform(*NARROW_START_X), rng.uniform(0.7, height - 0.7)))
        goal = np.array((rng.uniform(*NARROW_GOAL_X), rng.uniform(0.7, height - 0.7)))
        extra = int(rng.integers(NARROW_CLUTTER[0], NARROW_CLUTTER[1] + 1))
        loose = _scatter(rng, PAPER_SIZE, _radii(rng, extra, *NARROW_CLUTTER_RADIUS))
        keep = ((_gaps(wall_circles, loose[:, :2]) - loose[:, 2] >= NARROW_CLUTTER_GAP)
                & (_gaps(np.column_stack((passages, np.zeros(count))), loose[:, :2])
                   - loose[:, 2] >= 1.5))
        circles = np.concatenate((wall_circles, loose[keep]))
        gap = ROBOT_RADIUS + START_CLEARANCE
        if not (_clear(start, circles, gap) and _clear(goal, circles, gap)):
            return None
        circles, start, goal = _flip(rng, PAPER_SIZE, circles, start, goal)
        return _sized("narrow", PAPER_SIZE, start, goal, _static(circles))

    return _draw(rng, attempt, NARROW_CELLS)


MAZE_WALLS = (3, 5)  # inclusive
MAZE_WALL_RADIUS = 0.35  # [m]
MAZE_WALL_SPACING = 0.6  # [m] overlapping: no gap between a wall's obstacles
MAZE_WALL_ZONE = (3.5, 15.5)  # [m] x of the first and last wall (canonical frame)
MAZE_GAP = (1.2, 2.0)  # [m] each wall's gap, between its end obstacle and the world's wall
MAZE_TRAP_RADIUS = 0.25  # [m] the U-traps' obstacles
MAZE_TRAP_SPACING = 0.4  # [m]
MAZE_OUTER = (3.9, 3.0)  # [m] outer U: arms' centre lines apart, arm length
MAZE_INNER = (1.4, 1.2)  # [m] inner U: the same
MAZE_INNER_SETBACK = 0.9  # [m] inner U's bottom in front of the outer's, toward the mouth
MAZE_GOAL_BEHIND = 1.6  # [m] goal behind the outer U's bottom
MAZE_GOAL_X = (22.0, 24.0)  # [m] canonical frame
MAZE_UNKNOWN_SHARE = 0.5  # share of scenarios whose traps are unknown
# a maze's route is up to about 5x its straight line, beyond the env's default rule (3x the
# straight line): the generator sets max_steps to that rule applied to the route instead
MAZE_ROUTE_CELL = 0.2  # [m] grid of the route's length (8-connected: never shorter than it)
MAZE_SPEED, MAZE_DT = 1.0, 0.1  # [m/s], [s] the env's defaults, at which max_steps is set


def u_trap(bottom_centre: np.ndarray, toward_goal: np.ndarray, width: float, depth: float,
           radius: float = MAZE_TRAP_RADIUS, spacing: float = MAZE_TRAP_SPACING) -> np.ndarray:
    """A gap-free U of obstacles of ``radius``: bottom centred at ``bottom_centre`` across
    ``toward_goal``, arms ``width`` apart (centre lines) reaching back ``depth`` [m]."""
    forward = toward_goal / np.hypot(*toward_goal)
    normal = np.array((-forward[1], forward[0]))
    corners = [bottom_centre + side * width / 2.0 * normal for side in (-1.0, 1.0)]
    bottom = _row(corners[0], corners[1], radius, spacing)
    arms = [_row(corner, corner - depth * forward, radius, spacing)[1:] for corner in corners]
    return np.concatenate([bottom, *arms])


def nested_u(bottom_centre: np.ndarray, toward_goal: np.ndarray) -> np.ndarray:
    """An outer U with an inner U inside its bowl, both opening away from the goal: a robot
    entering the mouth meets the inner U's bottom, and the channels beside the inner U lead
    to the outer U's bottom, which the robot cannot pass (0.4 m between the bottoms)."""
    forward = toward_goal / np.hypot(*toward_goal)
    outer = u_trap(bottom_centre, forward, *MAZE_OUTER)
    inner = u_trap(bottom_centre - MAZE_INNER_SETBACK * forward, forward, *MAZE_INNER)
    return np.concatenate((outer, inner))


def _route_length(start: np.ndarray, goal: np.ndarray, circles: np.ndarray) -> float | None:
    """Length [m] of an 8-connected grid route of the robot among ``circles`` (cells of
    ``MAZE_ROUTE_CELL``; at least the true shortest path's), or None if the grid finds none."""
    free = grid.free_space(PAPER_SIZE, circles, ROBOT_RADIUS, MAZE_ROUTE_CELL)
    source = grid.to_cell((float(start[0]), float(start[1])), PAPER_SIZE, free.shape)
    target = grid.to_cell((float(goal[0]), float(goal[1])), PAPER_SIZE, free.shape)
    cells = grid.shortest_path(free, source, target)
    if cells is None:
        return None
    steps = np.abs(np.diff(np.array(cells, dtype=np.float64), axis=0))
    return float(np.hypot(steps[:, 0], steps[:, 1]).sum() * MAZE_ROUTE_CELL)


def maze(rng: np.random.Generator) -> Scenario:
    """Staggered walls with alternating gaps, then nested U-traps in front of the goal."""

    def attempt(rng: np.random.Generator) -> Scenario | None:
        height = PAPER_SIZE[1]
        count = int(rng.integers(MAZE_WALLS[0], MAZE_WALLS[1] + 1))
        pitch = (MAZE_WALL_ZONE[1] - MAZE_WALL_ZONE[0]) / (count - 1)
        xs = MAZE_WALL_ZONE[0] + pitch * np.arange(count) + rng.uniform(-0.1, 0.1, count) * pitch
        gaps = rng.uniform(*MAZE_GAP, count)
        top_first = bool(rng.random() < 0.5)
        r = MAZE_WALL_RADIUS
        walls = []
        mouths = []
        for index, (x, gap) in enumerate(zip(xs, gaps, strict=True)):
            gap_on_top = (index % 2 == 0) == top_first
            if gap_on_top:  # the wall rises from the floor and stops short of the ceiling
                low, high = r, height - gap - r
                mouths.append((x, height - gap / 2.0))
            else:
                low, high = gap + r, height - r
                mouths.append((x, gap / 2.0))
            walls.append(_row(np.array((x, low)), np.array((x, high)), r, MAZE_WALL_SPACING))
        wall_circles = np.concatenate(walls)
        goal = np.array((rng.uniform(*MAZE_GOAL_X), rng.uniform(4.0, height - 4.0)))
        mouth = np.array(mouths[-1])
        toward = goal - mouth
        forward = toward / np.hypot(*toward)
        traps = nested_u(goal - MAZE_GOAL_BEHIND * forward, forward)
        if not _inside(traps, PAPER_SIZE):
            return None
        if (_gaps(traps, wall_circles[:, :2]) - wall_circles[:, 2]).min() < 1.0:
            return None
        start = np.array((rng.uniform(0.7, xs[0] - r - 1.0), rng.uniform(0.7, height - 0.7)))
        circles = np.concatenate((wall_circles, traps))
        gap = ROBOT_RADIUS + START_CLEARANCE
        if not (_clear(start, circles, gap) and _clear(goal, circles, gap)):
            return None
        known = bool(rng.random() >= MAZE_UNKNOWN_SHARE)
        wall_circles, traps, start, goal = _flip(rng, PAPER_SIZE, wall_circles, traps, start,
                                                 goal)
        route = _route_length(start, goal, np.concatenate((wall_circles, traps)))
        if route is None:
            return None
        scenario = _sized("maze", PAPER_SIZE, start, goal,
                          _static(wall_circles) + _static(traps, known=known))
        limit = max(scenario.max_episode_steps(MAZE_SPEED, MAZE_DT),
                    math.ceil(EPISODE_DISTANCE_FACTOR * route / (MAZE_SPEED * MAZE_DT)))
        return dataclasses.replace(scenario, max_steps=limit)

    return _draw(rng, attempt)


CROWD_STATIC = (6, 12)  # sparse static obstacles, inclusive
CROWD_STATIC_GAP = 2.0  # [m] between static surfaces: isolated convex obstacles ORCA slides by
CROWD_MOVERS = (10, 30)  # inclusive
CROWD_SPEED = (0.3, 1.0)  # [m/s]
CROWD_MOVER_RADIUS = (0.25, 0.35)  # [m] a person's shoulders
CROWD_SPAWN_GAP = 1.5  # [m] no mover's surface within this of the robot's at the start
CROWD_GOALS = 16  # goals per mover, walked in turn and looped (about 150 m at 1 m/s)
CROWD_GOAL_CLEARANCE = 0.3  # [m] goals and spawn points keep this gap to static surfaces


def _sparse(rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` paper-sized obstacles, drawn one by one at least ``CROWD_STATIC_GAP`` apart."""
    circles = np.empty((0, 3))
    for _ in range(MAX_ATTEMPTS):
        if len(circles) == count:
            break
        candidate = _scatter(rng, PAPER_SIZE, np.array([OBSTACLE_RADIUS]))
        if _clear(candidate[0, :2], circles, OBSTACLE_RADIUS + CROWD_STATIC_GAP):
            circles = np.concatenate((circles, candidate))
    return circles


CROWD_POOL = 128  # candidate points per map, from which spawn points and goals are chosen
CROWD_LEG_GAP = CROWD_MOVER_RADIUS[1] + 0.1  # [m] a leg passes static surfaces by more


def _legs_clear(a: np.ndarray, b: np.ndarray, circles: np.ndarray, gap: float) -> np.ndarray:
    """(A, B): whether the segment a[i]-b[j] passes every circle's surface at more than gap."""
    if not len(circles):
        return np.ones((len(a), len(b)), dtype=bool)
    direction = b[None, :, :] - a[:, None, :]  # (A, B, 2)
    length2 = np.maximum(np.einsum("abj,abj->ab", direction, direction), 1e-12)
    clear = np.ones((len(a), len(b)), dtype=bool)
    for x, y, radius in circles:
        offset = np.array((x, y)) - a  # (A, 2)
        t = np.clip(np.einsum("aj,abj->ab", offset, direction) / length2, 0.0, 1.0)
        dx = a[:, None, 0] + t * direction[..., 0] - x
        dy = a[:, None, 1] + t * direction[..., 1] - y
        clear &= dx * dx + dy * dy > (radius + gap) ** 2
    return clear


def _crowd(rng: np.random.Generator, sees_robot: bool) -> Scenario:
    """Movers spawn at, and walk between, points of one pool drawn clear of the static map
    (for the largest mover); each leg (spawn to the first goal, goal to goal, and the last
    back to the first) is a straight line clear of the static obstacles, so a mover never aims
    through one, which ORCA alone would meet head-on and stop at."""

    def attempt(rng: np.random.Generator) -> Scenario | None:
        static = _sparse(rng, int(rng.integers(CROWD_STATIC[0], CROWD_STATIC[1] + 1)))
        start, goal = _start_goal(rng, static)
        border = CROWD_MOVER_RADIUS[1] + CROWD_GOAL_CLEARANCE
        pool = rng.uniform((border, border), (PAPER_SIZE[0] - border, PAPER_SIZE[1] - border),
                           size=(CROWD_POOL, 2))
        pool = pool[_gaps(static, pool) >= border]
        legs = _legs_clear(pool, pool, static, CROWD_LEG_GAP)
        np.fill_diagonal(legs, False)
        count = int(rng.integers(CROWD_MOVERS[0], CROWD_MOVERS[1] + 1))
        radii = rng.uniform(*CROWD_MOVER_RADIUS, count)
        speeds = rng.uniform(*CROWD_SPEED, count)
        spawn_ok = ((_gaps(np.array([[*start, ROBOT_RADIUS + CROWD_SPAWN_GAP]]), pool)
                     >= CROWD_MOVER_RADIUS[1])
                    & (_gaps(np.array([[*goal, ROBOT_RADIUS + START_CLEARANCE]]), pool)
                       >= CROWD_MOVER_RADIUS[1]))
        movers: list[Obstacle] = []
        for radius, speed in zip(radii, speeds, strict=True):
            free = np.flatnonzero(spawn_ok)
            if not len(free):
                return None
            here = int(rng.choice(free))
            # no later mover spawns on this one
            spawn_ok &= _gaps(np.array([[*pool[here], radius]]), pool) >= \
                CROWD_MOVER_RADIUS[1] + 0.1
            route = [here]
            for index in range(CROWD_GOALS):
                options = legs[route[-1]].copy()
                if index == CROWD_GOALS - 1:
                    options &= legs[:, route[1]]  # the loop closes back to the first goal
                if not options.any():
                    return None
                route.append(int(rng.choice(np.flatnonzero(options))))
            goals = pool[route[1:]]
            heading = goals[0] - pool[here]
            velocity = heading * (speed / max(float(np.hypot(*heading)), 1e-9))
            movers.append(Obstacle(center=(float(pool[here][0]), float(pool[here][1])),
                                   radius=float(radius),
                                   velocity=(float(velocity[0]), float(velocity[1])),
                                   goals=tuple((float(x), float(y)) for x, y in goals)))
        return _sized("crowd", PAPER_SIZE, start, goal, _static(static) + movers,
                      crowd=CrowdParams(sees_robot=sees_robot))

    return _draw(rng, attempt)


def crowd(rng: np.random.Generator) -> Scenario:
    """A sparse map and 10-30 ORCA movers walking between random goals, blind to the robot."""
    return _crowd(rng, sees_robot=False)


def crowd_sees_robot(rng: np.random.Generator) -> Scenario:
    """:func:`crowd` (the same draws) with movers that avoid the robot as well."""
    return _crowd(rng, sees_robot=True)


LARGE_SIZE = (100.0, 100.0)  # [m]
LARGE_OBSTACLES = 400
LARGE_RADIUS = (0.3, 0.7)  # [m]
LARGE_DISTANCE = (40.0, 135.0)  # [m] start to goal


def large(rng: np.random.Generator) -> Scenario:
    """100 m x 100 m with 400 obstacles; start and goal 40-135 m apart."""

    def attempt(rng: np.random.Generator) -> Scenario | None:
        circles = _scatter(rng, LARGE_SIZE, _radii(rng, LARGE_OBSTACLES, *LARGE_RADIUS))
        ends = _start_goal_in(rng, LARGE_SIZE, circles, LARGE_DISTANCE)
        if ends is None:
            return None
        return _sized("large", LARGE_SIZE, *ends, _static(circles))

    return _draw(rng, attempt)



# -- the crowd suites (issue 21) --------------------------------------------------------------

MOVER_START_HORIZON = 1.0  # [s] no mover can reach the robot's disk at the start this soon


def movers_clear_of_start(scenario: Scenario, horizon: float = MOVER_START_HORIZON) -> bool:
    """Whether no moving obstacle starts on, or can run into, the robot's disk at the start
    within ``horizon`` seconds: every mover's surface gap to that disk exceeds
    ``|velocity| * horizon``.

    Sound for every kind of mover: a linear one moves at ``|velocity|`` (a reflection off a wall
    keeps its speed) and an ORCA one at most at ``|velocity|`` (its preferred speed, which
    :class:`iapf_gym.crowd.Crowd` never exceeds), so in ``horizon`` seconds neither gets closer
    to the start than ``|velocity| * horizon``.

    :param horizon: the time [s] the robot is left to move off its start.
    """
    for obstacle in scenario.obstacles:
        if not obstacle.moving:
            continue
        gap = math.dist(obstacle.center, scenario.start) - obstacle.radius - scenario.robot_radius
        if gap <= math.hypot(*obstacle.velocity) * horizon:
            return False
    return True


def _walk_route(rng: np.random.Generator, legs: np.ndarray, here: int, goals: int
                ) -> list[int] | None:
    """Indices into the pool: ``here``, then ``goals`` goals, each leg one of ``legs`` (the
    last back to the first goal, so the loop closes); None if the legs run out."""
    route = [here]
    for index in range(goals):
        options = legs[route[-1]].copy()
        if index == goals - 1:
            options &= legs[:, route[1]]
        if not options.any():
            return None
        route.append(int(rng.choice(np.flatnonzero(options))))
    return route


DENSE_MOVERS = (40, 60)  # inclusive
DENSE_SPEED = (0.3, 1.0)  # [m/s]
DENSE_WALKER_SHARE = 0.5  # ORCA crowd movers; the rest walk straight lines and reflect
DENSE_CANDIDATES = 64  # spawn points drawn at once for a linear mover


def _mover(center: np.ndarray, radius: float, velocity: np.ndarray,
           goals: tuple[tuple[float, float], ...] = ()) -> Obstacle:
    return Obstacle(center=(float(center[0]), float(center[1])), radius=float(radius),
                    velocity=(float(velocity[0]), float(velocity[1])), goals=goals)


def _spawn_gap(speed: float) -> float:
    """The surface gap [m] a mover of ``speed`` keeps to the robot's disk at the start: the
    crowd suite's, and never less than what it covers in :data:`MOVER_START_HORIZON` plus
    0.5 m."""
    return max(CROWD_SPAWN_GAP, speed * MOVER_START_HORIZON + 0.5)


def _check_range(value: tuple[float, float], name: str) -> None:
    low, high = value
    if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high):
        raise ValueError(f"{name}: expected a range (low, high) with 0 < low <= high, got "
                         f"{tuple(value)}")


def dense_crowd(rng: np.random.Generator, movers: tuple[int, int] = DENSE_MOVERS,
                speed: tuple[float, float] = DENSE_SPEED) -> Scenario:
    """A sparse map and 40-60 movers blind to the robot: half ORCA crowd movers walking
    between goals (as in :func:`crowd`), half linear movers crossing the world in straight
    lines and reflecting off its walls, at 0.3-1.0 m/s.

    Why both: ORCA movers are the crowd-navigation benchmarks' pedestrians (they avoid each
    other, so they form lanes and clusters); linear movers ignore everyone (CrowdNav's
    non-cooperative agents) and give the uniform density and head-on encounters that ORCA's
    mutual avoidance thins out. The ORCA movers avoid the linear ones; the linear ones pass
    through the static obstacles, as in the ``dynamic`` suite.

    :param movers: how many movers (inclusive range; the registered suite's by default).
    :param speed: their speeds [m/s] (uniform range); a sweep changes these two only.
    """
    _check_range(movers, "movers")
    _check_range(speed, "speed")

    def attempt(rng: np.random.Generator) -> Scenario | None:
        static = _sparse(rng, int(rng.integers(CROWD_STATIC[0], CROWD_STATIC[1] + 1)))
        start, goal = _start_goal(rng, static)
        border = CROWD_MOVER_RADIUS[1] + CROWD_GOAL_CLEARANCE
        pool = rng.uniform((border, border), (PAPER_SIZE[0] - border, PAPER_SIZE[1] - border),
                           size=(CROWD_POOL, 2))
        pool = pool[_gaps(static, pool) >= border]
        legs = _legs_clear(pool, pool, static, CROWD_LEG_GAP)
        np.fill_diagonal(legs, False)
        count = int(rng.integers(movers[0], movers[1] + 1))
        walkers = round(count * DENSE_WALKER_SHARE)
        radii = rng.uniform(*CROWD_MOVER_RADIUS, count)
        speeds = rng.uniform(*speed, count)
        placed = np.empty((0, 3))  # movers so far: x, y, radius
        drawn: list[Obstacle] = []
        goal_disk = np.array([[*goal, ROBOT_RADIUS + START_CLEARANCE]])
        for number, (radius, pace) in enumerate(zip(radii, speeds, strict=True)):
            start_disk = np.array([[*start, ROBOT_RADIUS + _spawn_gap(float(pace))]])
            if number < walkers:
                candidates = pool
            else:
                candidates = _scatter(rng, PAPER_SIZE, np.full(DENSE_CANDIDATES, radius))[:, :2]
            ok = ((_gaps(start_disk, candidates) >= radius)
                  & (_gaps(goal_disk, candidates) >= radius)
                  & (_gaps(static, candidates) >= radius)
                  & (_gaps(placed, candidates) >= radius + 0.1))
            free = np.flatnonzero(ok)
            if not len(free):
                return None
            if number < walkers:
                here = int(rng.choice(free))
                route = _walk_route(rng, legs, here, CROWD_GOALS)
                if route is None:
                    return None
                heading = pool[route[1]] - pool[here]
                velocity = heading * (pace / max(float(np.hypot(*heading)), 1e-9))
                center = pool[here]
                goals = tuple((float(x), float(y)) for x, y in pool[route[1:]])
            else:
                center = candidates[free[0]]
                angle = rng.uniform(0.0, 2.0 * math.pi)
                velocity = pace * np.array((math.cos(angle), math.sin(angle)))
                goals = ()
            placed = np.concatenate((placed, [[center[0], center[1], radius]]))
            drawn.append(_mover(center, radius, velocity, goals))
        scenario = _sized("dense_crowd", PAPER_SIZE, start, goal, _static(static) + drawn,
                          crowd=CrowdParams(sees_robot=False))
        return scenario if movers_clear_of_start(scenario) else None

    return _draw(rng, attempt)


CROSSING_MOVERS = (8, 12)  # inclusive
CROSSING_SPEED = (0.8, 1.5)  # [m/s]
CROSSING_AT = (0.2, 0.8)  # where on the start-goal line a mover crosses it, as a fraction
CROSSING_ANGLE = (math.radians(45.0), math.radians(135.0))  # heading against the line
CROSSING_ROBOT_SPEED = 1.0  # [m/s] a mover crosses about when a robot this fast would pass
CROSSING_TIMING = (-2.0, 2.0)  # [s] its crossing time about the robot's, uniform
CROSSING_TRIES = 20  # draws per mover before the attempt is given up


def _unfold(free: np.ndarray, velocity: np.ndarray, radius: float,
            size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Where a mover whose unbounded straight path is at ``free`` now really is, and its
    velocity, when it reflects off the walls (a triangle wave per axis: what the world
    integrates); the inverse of running the reflection forward from here."""
    center, signed = np.empty(2), np.empty(2)
    for axis in range(2):
        low, span = radius, size[axis] - 2.0 * radius
        phase = float(np.mod(free[axis] - low, 2.0 * span))
        center[axis] = low + (phase if phase <= span else 2.0 * span - phase)
        signed[axis] = velocity[axis] if phase <= span else -velocity[axis]
    return center, signed


def crossing(rng: np.random.Generator, movers: tuple[int, int] = CROSSING_MOVERS,
             speed: tuple[float, float] = CROSSING_SPEED) -> Scenario:
    """A sparse map and 8-12 linear movers at 0.8-1.5 m/s, each aimed at a point of the
    start-goal line (20-80% of the way) at 45-135 degrees to it, timed to cross it within 2 s
    of when a robot driving the line at 1 m/s passes there; they reflect off the walls (so a
    mover may bounce before its crossing) and pass through the static obstacles.

    :param movers: how many movers (inclusive range; the registered suite's by default).
    :param speed: their speeds [m/s] (uniform range); a sweep changes these two only.
    """
    _check_range(movers, "movers")
    _check_range(speed, "speed")

    def attempt(rng: np.random.Generator) -> Scenario | None:
        static = _sparse(rng, int(rng.integers(CROWD_STATIC[0], CROWD_STATIC[1] + 1)))
        start, goal = _start_goal(rng, static)
        line = goal - start
        length = float(np.hypot(*line))
        forward = line / length
        count = int(rng.integers(movers[0], movers[1] + 1))
        radii = rng.uniform(*CROWD_MOVER_RADIUS, count)
        speeds = rng.uniform(*speed, count)
        placed = np.empty((0, 3))
        drawn: list[Obstacle] = []
        goal_disk = np.array([[*goal, ROBOT_RADIUS + START_CLEARANCE]])
        for radius, pace in zip(radii, speeds, strict=True):
            start_disk = np.array([[*start, ROBOT_RADIUS + _spawn_gap(float(pace))]])
            for _ in range(CROSSING_TRIES):
                fraction = rng.uniform(*CROSSING_AT)
                angle = rng.uniform(*CROSSING_ANGLE) * rng.choice((-1.0, 1.0))
                timing = rng.uniform(*CROSSING_TIMING)
                heading = np.array((forward[0] * math.cos(angle) - forward[1] * math.sin(angle),
                                    forward[0] * math.sin(angle) + forward[1] * math.cos(angle)))
                crossing_point = start + fraction * line
                when = max(fraction * length / CROSSING_ROBOT_SPEED + timing, 0.0)
                velocity = pace * heading
                center, signed = _unfold(crossing_point - velocity * when, velocity, radius,
                                         PAPER_SIZE)
                point = center[None, :]
                if (_gaps(start_disk, point)[0] >= radius and _gaps(goal_disk, point)[0] >= radius
                        and _gaps(static, point)[0] >= radius
                        and _gaps(placed, point)[0] >= radius + 0.1):
                    break
            else:
                return None
            placed = np.concatenate((placed, [[center[0], center[1], radius]]))
            drawn.append(_mover(center, radius, signed))
        scenario = _sized("crossing", PAPER_SIZE, start, goal, _static(static) + drawn)
        return scenario if movers_clear_of_start(scenario) else None

    return _draw(rng, attempt)

GENERATORS: dict[str, Generator] = {
    "paper": paper,
    "trap": trap,
    "unknown": unknown,
    "dynamic": dynamic,
    "clutter": clutter,
    "narrow": narrow,
    "maze": maze,
    "crowd": crowd,
    "crowd_sees_robot": crowd_sees_robot,
    "large": large,
    "dense_crowd": dense_crowd,
    "crossing": crossing,
}
