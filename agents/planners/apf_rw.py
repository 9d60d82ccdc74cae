"""Traditional APF with random-walk escape: the randomized potential field planner.

Barraquand and Latombe, "Robot motion planning: a distributed representation approach", IJRR
10(6), 1991 (the randomized path planner, RPP); LaValle, *Planning Algorithms*, section 5.4.3
("randomized potential fields"). The planner alternates two modes:

1. *Gradient descent*: the project's traditional APF, :class:`agents.planners.apf.APFPolicy`
   unchanged (eqs. 5-10 of the paper: the force is the velocity command). Nothing here alters
   its field or its command.
2. *Random walk*, entered when a local minimum is detected: the robot moves as a random walk of
   bounded duration and length, then gradient descent resumes from where the walk ended.

Local-minimum detection is IAPF's stall test (the global layer's,
:mod:`agents.planners.global_layer`, with its defaults): the robot moved less than
``stall_distance`` (0.2 m) over the last ``stall_window`` (2 s) while farther than the goal
tolerance from the goal. After a walk the test waits for a full window of descent
before it may fire again.

The walk. Its ``k``-th minimum in a row (``k = 1, 2, ...``) starts a walk bounded by a duration
``T_k = min(walk_duration * growth^(k-1), max_walk_duration)`` and a length ``L_k =
min(walk_length * growth^(k-1), max_walk_length)``; the walk ends at whichever bound comes
first, so repeated minima lengthen the walk (Barraquand and Latombe escape a basin of attraction
of unknown size by walks of growing length). A row of minima ends, and ``k`` starts again from
1, once the robot is ``escape_distance`` closer to the goal than at the nearest minimum of the
row: that basin is behind it. The walk is a sequence of straight steps of ``segment_length`` in
directions drawn uniformly on the circle, driven at ``max_speed``; a step is cut short and a new
direction drawn when the next control step's move would break the clearance rule below.

Safety: before every control step of the walk the move ``p -> p + v dt`` is checked, as a
segment, against every lidar return of the current scan (point obstacles), every known
obstacle (circles from ``info["known_obstacles"]``) and the four walls: the robot's surface must
stay ``walk_clearance`` away from each (or, where it already is closer, not get closer). A
direction that fails is redrawn, up to ``direction_tries`` times; when none passes the robot
stands still for that step. On a static map the walk therefore never causes a collision.

Defaults, and why. The first walk of a row lasts at most 10 s and 10 m, each further minimum
of the row multiplies both by 1.5, up to 40 s and 40 m: four walks fit in a 100 s episode after
the first minimum (10 + 15 + 22.5 + 33.75 s). A step of the walk is 3 m long, the size of the
obstacle groups that make minima (the trap suite's U is 3.6 m wide and 2.4 m deep): a few
steps carry the robot out of such a group's basin, where steps of 1 m diffuse out too slowly.
These were chosen on the trap suite's seeds 0-49 among a handful of variants (1 m steps, first
walks of 5 s doubling: 13 of 50 escaped; 3 m steps, 10 s growing by 1.5: 36 of 50), and are
reported on seeds 0-199. ``walk_clearance = 0.1 m`` is half the closest approach of the
traditional APF over 100 paper maps (0.21 m, :mod:`agents.planners.apf`).

Randomness: one generator per episode, ``numpy.random.default_rng(SeedSequence([seed, *words]))``
where ``seed`` is the constructor's argument (default 0) and ``words`` are the 32-bit words of
the float64 bit patterns of ``info["start"]`` and ``info["goal"]``. The reset ``info`` holds no
episode seed, and start and goal identify the episode: the same episode gives the same walks in
any process (so results do not depend on ``--workers``), and different episodes draw different
walks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.planners.apf import APFParams, APFPolicy
from agents.planners.policy import EpisodeInfo, Perception


@dataclass(frozen=True)
class RandomWalkParams:
    """Parameters of the escape (units in brackets; defaults for the 25 x 20 world at 1 m/s).

    :param stall_window: time over which progress is measured for the stall test [s].
    :param stall_distance: moving less than this over the window is a local minimum [m].
    :param walk_duration: duration bound of the first walk of a row of minima [s].
    :param walk_length: length bound of the first walk of a row [m].
    :param growth: factor applied to both bounds for each further minimum of the row.
    :param max_walk_duration: cap of the duration bound [s].
    :param max_walk_length: cap of the length bound [m].
    :param segment_length: length of one straight step of the walk [m].
    :param walk_clearance: gap kept between the robot's surface and anything sensed or known
        during the walk [m].
    :param escape_distance: getting this much closer to the goal than at the row's nearest
        minimum ends the row [m].
    :param direction_tries: directions drawn per control step before standing still.
    """

    stall_window: float = 2.0  # [s], the global layer's (IAPF's)
    stall_distance: float = 0.2  # [m], the global layer's (IAPF's)
    walk_duration: float = 10.0  # [s]
    walk_length: float = 10.0  # [m]
    growth: float = 1.5
    max_walk_duration: float = 40.0  # [s]
    max_walk_length: float = 40.0  # [m]
    segment_length: float = 3.0  # [m]
    walk_clearance: float = 0.1  # [m]
    escape_distance: float = 1.0  # [m]
    direction_tries: int = 16

    def __post_init__(self) -> None:
        for name in ("stall_window", "stall_distance", "walk_duration", "walk_length",
                     "max_walk_duration", "max_walk_length", "segment_length",
                     "walk_clearance", "escape_distance"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
        if isinstance(self.growth, bool) or not isinstance(self.growth, (int, float)) or not (
                math.isfinite(self.growth) and self.growth >= 1.0):
            raise ValueError(f"growth: expected a finite number >= 1, got {self.growth!r}")
        if self.max_walk_duration < self.walk_duration:
            raise ValueError(f"max_walk_duration: expected at least walk_duration "
                             f"({self.walk_duration}), got {self.max_walk_duration!r}")
        if self.max_walk_length < self.walk_length:
            raise ValueError(f"max_walk_length: expected at least walk_length "
                             f"({self.walk_length}), got {self.max_walk_length!r}")
        if isinstance(self.direction_tries, bool) or not isinstance(self.direction_tries, int) \
                or self.direction_tries < 1:
            raise ValueError(f"direction_tries: expected an integer >= 1, got "
                             f"{self.direction_tries!r}")

    def bounds(self, minimum: int) -> tuple[float, float]:
        """(duration [s], length [m]) bounds of the walk started by the ``minimum``-th local
        minimum of a row (1-based)."""
        if isinstance(minimum, bool) or not isinstance(minimum, int) or minimum < 1:
            raise ValueError(f"minimum: expected an integer >= 1, got {minimum!r}")
        scale = self.growth ** (minimum - 1)
        return (min(self.walk_duration * scale, self.max_walk_duration),
                min(self.walk_length * scale, self.max_walk_length))


@dataclass
class WalkRecord:
    """One random walk, for tests and plots.

    :param step: control step at which it started.
    :param start: robot position then [m].
    :param minimum: its rank in the row of minima (1 = first).
    :param duration_bound: [s].
    :param length_bound: [m].
    :param steps: control steps it lasted.
    :param length: path length commanded [m] (speed x dt summed).
    :param ended: ``"duration"``, ``"length"``, or ``"running"``.
    """

    step: int
    start: np.ndarray
    minimum: int
    duration_bound: float
    length_bound: float
    steps: int = 0
    length: float = 0.0
    ended: str = "running"


def episode_generator(seed: int, start: np.ndarray, goal: np.ndarray) -> np.random.Generator:
    """The walk's generator for an episode: ``default_rng(SeedSequence([seed, *words]))``,
    ``words`` the 32-bit words of the float64 bit patterns of ``start`` and ``goal``."""
    words = np.ascontiguousarray(np.concatenate((np.asarray(start, np.float64).reshape(2),
                                                 np.asarray(goal, np.float64).reshape(2))))
    return np.random.default_rng(np.random.SeedSequence(
        [int(seed), *words.view(np.uint32).tolist()]))


def segment_clearance(start: np.ndarray, end: np.ndarray, centres: np.ndarray,
                      radii: np.ndarray) -> float:
    """Smallest gap [m] between a point moving from ``start`` to ``end`` and circles
    ``(centres (N, 2), radii (N,))``: the segment-to-centre distance minus the radius
    (``inf`` for no circles)."""
    if len(centres) == 0:
        return math.inf
    direction = end - start
    length2 = float(direction @ direction)
    offsets = centres - start
    if length2 > 0.0:
        along = np.clip(offsets @ direction / length2, 0.0, 1.0)
        offsets = offsets - along[:, None] * direction
    return float(np.min(np.hypot(offsets[:, 0], offsets[:, 1]) - radii))


class APFRandomWalkPolicy(APFPolicy):
    """Traditional APF that escapes local minima by random walks (see the module docstring).

    :param params: the APF gains (``APFParams()``, the traditional method's).
    :param walk: the escape's parameters.
    :param seed: mixed with the episode's start and goal to seed each episode's generator.
    """

    def __init__(self, params: APFParams | None = None, walk: RandomWalkParams | None = None,
                 seed: int = 0) -> None:
        super().__init__(params)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
        self.walk_params = RandomWalkParams() if walk is None else walk
        self.seed = int(seed)
        self.rng: np.random.Generator | None = None
        self.walks: list[WalkRecord] = []
        self.stalls = 0
        self._history = np.zeros((2, 2))
        self._quiet_until = 0
        self._row = 0
        self._row_distance = math.inf
        self._walk: WalkRecord | None = None
        self._direction = np.zeros(2)
        self._segment_left = 0.0

    @property
    def walking(self) -> bool:
        """Whether a random walk is under way."""
        return self._walk is not None

    # -- episode ------------------------------------------------------------------------------
    def _on_reset(self, episode: EpisodeInfo) -> None:
        super()._on_reset(episode)
        self.rng = episode_generator(self.seed, episode.start, episode.goal)
        window = max(2, round(self.walk_params.stall_window / episode.dt))
        self._history = np.tile(episode.start, (window, 1))
        self._quiet_until = window
        self.walks = []
        self.stalls = 0
        self._row = 0
        self._row_distance = math.inf
        self._walk = None
        self._segment_left = 0.0

    # -- step ---------------------------------------------------------------------------------
    def _act(self, perception: Perception) -> np.ndarray:
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        position = perception.position
        x, y = float(position[0]), float(position[1])
        history = self._history
        slot = self.step_count % len(history)
        ago_x, ago_y = history[slot]  # the position len(history) steps back
        history[slot] = (x, y)
        distance = math.hypot(float(episode.goal[0]) - x, float(episode.goal[1]) - y)
        if distance < self._row_distance - self.walk_params.escape_distance:
            self._row = 0  # the row's basin is behind: the next minimum starts a new row
            self._row_distance = math.inf

        if self._walk is None and (
                self.step_count >= self._quiet_until
                and distance > episode.goal_tolerance
                and math.hypot(x - ago_x, y - ago_y) < self.walk_params.stall_distance):
            self._start_walk(position, distance)
        if self._walk is not None:
            command = self._walk_step(perception)
            if command is not None:
                return command
        return super()._act(perception)

    def _start_walk(self, position: np.ndarray, distance: float) -> None:
        self.stalls += 1
        self._row += 1
        self._row_distance = min(self._row_distance, distance)
        duration, length = self.walk_params.bounds(self._row)
        self._walk = WalkRecord(self.step_count, np.array(position), self._row, duration,
                                length)
        self.walks.append(self._walk)
        self._segment_left = 0.0

    def _end_walk(self, reason: str) -> None:
        walk = self._walk
        if walk is not None:
            walk.ended = reason
        self._walk = None
        # the stall test needs a full window of descent before it may fire again
        self._quiet_until = self.step_count + len(self._history)

    def _walk_step(self, perception: Perception) -> np.ndarray | None:
        """The walk's command for this step [m/s], or None once the walk has ended."""
        episode, walk, rng = self.episode, self._walk, self.rng
        if episode is None or walk is None or rng is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        dt = episode.dt
        if walk.steps * dt >= walk.duration_bound - 1e-9:
            self._end_walk("duration")
            return None
        left = walk.length_bound - walk.length
        if left <= 1e-9:
            self._end_walk("length")
            return None
        speed = episode.max_speed
        move = min(speed * dt, left)
        obstacles, radii = self._obstacles(perception)
        position = perception.position
        command = np.zeros(2)
        for attempt in range(self.walk_params.direction_tries):
            if attempt > 0 or self._segment_left <= 1e-9:  # a new step of the walk
                angle = rng.uniform(0.0, 2.0 * math.pi)
                self._direction = np.array((math.cos(angle), math.sin(angle)))
                self._segment_left = self.walk_params.segment_length
            step = min(move, self._segment_left)
            if self._safe(position, position + self._direction * step, obstacles, radii):
                command = self._direction * (step / dt)
                self._segment_left -= step
                break
        else:  # no direction passed: stand still, draw afresh next step
            self._segment_left = 0.0
        walk.steps += 1
        walk.length += float(math.hypot(command[0], command[1])) * dt
        return command

    def _obstacles(self, perception: Perception) -> tuple[np.ndarray, np.ndarray]:
        """Centres (N, 2) and radii (N,) [m] of what the step is checked against: every lidar
        return of this scan (radius 0) and every known obstacle, all grown by the robot
        radius."""
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        ranges = perception.ranges
        hit = ranges < episode.lidar_max_range * (1.0 - 1e-6)
        points = perception.position[None, :] + ranges[hit, None] * perception.beam_directions[hit]
        known = episode.known_obstacles
        centres = np.vstack((points, known[:, :2]))
        radii = np.concatenate((np.zeros(len(points)), known[:, 2])) + episode.robot_radius
        return centres, radii

    def _safe(self, start: np.ndarray, end: np.ndarray, centres: np.ndarray,
              radii: np.ndarray) -> bool:
        """Whether moving from ``start`` to ``end`` keeps the clearance rule (module
        docstring) against the given circles and the walls."""
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        needed = self.walk_params.walk_clearance
        width, height = float(episode.world_size[0]), float(episode.world_size[1])
        radius = episode.robot_radius

        def walls(point: np.ndarray) -> float:
            x, y = float(point[0]), float(point[1])
            return min(x, width - x, y, height - y) - radius

        # walls: the gap along a segment is smallest at one of its ends
        if walls(end) < min(needed, walls(start)):
            return False
        if len(centres) == 0:
            return True
        now = segment_clearance(start, start, centres, radii)
        return segment_clearance(start, end, centres, radii) >= min(needed, now)
