"""The global layer shared by the hybrid planners: map, A* path, replanning, lookahead point.

IAPF (:mod:`agents.planners.iapf`) is this layer plus a potential-field local planner; the DWA
planner is this layer plus the Dynamic Window Approach. Keeping the layer in one place makes a
comparison of the two isolate the local planner. It implements steps 1, 2 and 4 of the paper's
flow chart (section 4, Figure 2): map construction from the sensors, global planning with A*
(eqs. 11-13), and the real-time update of both; step 3, local planning, is the caller's.

API
---
::

    layer = GlobalLayer(GlobalLayerParams())
    layer.reset(episode)                          # EpisodeInfo of the reset info; plans once
    step = layer.update(position, ranges, k)      # every control step k = 0, 1, 2, ...
    if step.target is None:                       # no path (waiting or stopped)
        ...
    else:
        ...steer toward step.target, avoid step.points[step.unexplained]...

- ``reset(episode)``: builds the grid of the known map, the lidar mapper and the planner,
  plans from the start (trigger ``"initial"``). A goal unreachable on the known map alone
  stops the layer at once (``status == "stopped"``): sensing cannot open a way.
- ``update(position, ranges, step) -> GlobalStep``: folds the scan into the map, replans when
  a sensed obstacle blocks the rest of the path (at most once per ``replan_interval``; the
  cells that blocked it are confirmed, so a beam from afar cannot reopen the route) or on a
  stall (moved less than ``stall_distance`` over
  ``stall_window``), reviews the route every ``review_interval`` while the map changes (a new
  route is taken only if it costs clearly less than what is left of the current one:
  ``switch_share`` and ``switch_margin``, so that two routes of about the same cost never
  alternate), retries every ``retry_interval`` while there is no path, and returns the
  lookahead point. ``step`` is the control step's index (the caller's step counter, 0 at the
  first ``update`` after a reset).
- :class:`GlobalStep` (what ``update`` returns): ``target``, the path point ``lookahead``
  [m] ahead of the robot's projection on the path, or ``None`` while there is no path;
  ``remaining``, the path length left [m] (``inf`` without a path); ``points``, the hit point
  of every beam (n, 2) [m]; ``unexplained``, (n,) the returns the known map does not explain
  (unknown or moving obstacles); ``new_cells``, the grid cells newly marked; ``trigger``, the
  replan made at this step (``"blocked"``, ``"stall"``, ``"review"``, ``"retry"``) or
  ``None``. A review that keeps the current route is recorded with reason
  ``"kept_current"``.
- Properties for plots, logs and tests: ``path`` (current waypoints (M, 2) [m] or ``None``),
  ``plans`` (every (re)plan, a :class:`agents.planners.policy.PlanRecord` each), ``status``
  (``"idle"`` before the first reset, ``"running"``, ``"waiting"`` while it has no path and
  retries, ``"stopped"`` for good), ``failure_reason`` (``None``, or e.g.
  ``"no_path: unreachable"``), ``stalls`` (stall replans so far), and the parts: ``grid``,
  ``mapper``, ``planner``, ``follower``, ``watch``.
- ``stop(reason)``: give up for good (``update`` then returns no target).

:class:`LayeredPolicy` is the base of a policy built on the layer: it runs ``reset`` and
exposes ``path``, ``plans``, ``replans``, ``status`` and ``failure_reason`` as the interface of
:mod:`agents.planners.policy` documents; a subclass implements ``_local_command(perception,
step)``, the velocity command [m/s] of its local planner given the layer's step.

Retries: when no path exists, the layer waits (no target) and retries every
``retry_interval``, first forgetting the sensed cells beyond the lidar's range (they may be
stale, a mover that has gone, and cannot be checked from where the robot is). After more than
``max_retries`` failed plans in the episode it stops for good.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.planners.astar import AStarPlanner
from agents.planners.following import PathFollower, PathWatch
from agents.planners.mapping import LidarMapper
from agents.planners.occupancy import DEFAULT_RESOLUTION, CostModel, GridSpec, OccupancyGrid
from agents.planners.policy import EpisodeInfo, Perception, PlanRecord, ScriptedPolicy, timed_ms
from agents.planners.unicycle import DriveCommand


@dataclass(frozen=True)
class GlobalLayerParams:
    """Parameters of the global layer (units in brackets; defaults for the 25 x 20 world).

    :param resolution: grid cell side [m] (coarsened for large worlds:
        :meth:`agents.planners.occupancy.GridSpec.for_world`).
    :param cost_model: the cost map's function (lethal tolerance and inflation, see
        :mod:`agents.planners.occupancy`).
    :param lookahead: arc length [m] from the robot's projection to the returned target.
    :param replan_interval: shortest time between two replans triggered by a blocked path [s].
    :param stall_window: time over which progress is measured for stall detection [s].
    :param stall_distance: moving less than this over the window is a stall [m].
    :param retry_interval: time between retries when no path exists [s].
    :param max_retries: failed plans allowed in an episode before stopping for good.
    :param review_interval: time between two reviews of the route while the map changes
        [s]: a plan from where the robot is, adopted only if clearly better.
    :param switch_share: a reviewed route must cost less than ``1 - switch_share`` of the
        current route's remaining cost...
    :param switch_margin: ...and ``switch_margin`` [m] less (hysteresis: two routes of about
        the same cost never alternate).
    """

    resolution: float = DEFAULT_RESOLUTION  # [m]
    cost_model: CostModel = field(default_factory=CostModel)
    lookahead: float = 0.8  # [m]
    replan_interval: float = 0.5  # [s]
    stall_window: float = 2.0  # [s]
    stall_distance: float = 0.2  # [m]
    retry_interval: float = 1.0  # [s]
    max_retries: int = 10
    review_interval: float = 5.0  # [s]
    switch_share: float = 0.1
    switch_margin: float = 0.5  # [m]

    def __post_init__(self) -> None:
        for name in ("resolution", "lookahead", "replan_interval", "stall_window",
                     "stall_distance", "retry_interval", "review_interval"):
            _check_positive(name, getattr(self, name))
        if not (isinstance(self.switch_share, (int, float)) and 0.0 <= self.switch_share < 1.0):
            raise ValueError(f"switch_share: expected a share in [0, 1), got "
                             f"{self.switch_share!r}")
        if not (isinstance(self.switch_margin, (int, float)) and math.isfinite(self.switch_margin)
                and self.switch_margin >= 0.0):
            raise ValueError(f"switch_margin: expected a cost >= 0 [m], got "
                             f"{self.switch_margin!r}")
        if not isinstance(self.cost_model, CostModel):
            raise ValueError(f"cost_model: expected a CostModel, got {self.cost_model!r}")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or \
                self.max_retries < 0:
            raise ValueError(f"max_retries: expected an integer >= 0, got {self.max_retries!r}")


def _check_positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")


@dataclass
class GlobalStep:
    """What :meth:`GlobalLayer.update` returns (see the module docstring).

    :param target: lookahead point [m], or ``None`` while there is no path.
    :param remaining: path length left after the robot's projection [m] (``inf`` without one).
    :param points: (n, 2) hit point of every beam [m] (the beam's end where it has no return).
    :param unexplained: (n,) True for returns the known map does not explain.
    :param new_cells: padded flat indices of the grid cells newly marked by this scan.
    :param trigger: the replan made at this step, or ``None``.
    """

    target: np.ndarray | None
    remaining: float
    points: np.ndarray
    unexplained: np.ndarray
    new_cells: np.ndarray
    trigger: str | None = None


class GlobalLayer:
    """Map, A* path, replanning and lookahead point (see the module docstring).

    :param params: the parameters; ``GlobalLayerParams()`` by default.
    """

    def __init__(self, params: GlobalLayerParams | None = None) -> None:
        self.params = GlobalLayerParams() if params is None else params
        self.episode: EpisodeInfo | None = None
        self.grid: OccupancyGrid | None = None
        self.planner: AStarPlanner | None = None
        self.mapper: LidarMapper | None = None
        self.follower: PathFollower | None = None
        self.watch: PathWatch | None = None
        self.path: np.ndarray | None = None
        self.plans: list[PlanRecord] = []
        self.status = "idle"
        self.failure_reason: str | None = None
        self.stalls = 0
        # the last positions (stall detection), x and y in a ring as plain floats: two numpy
        # rows read and written per step cost more than the rest of the check
        self._history_x: list[float] = []
        self._history_y: list[float] = []
        self._goal = (0.0, 0.0)
        self._blocked_pending = False
        self._last_plan_step = 0
        self._failures = 0
        self._step = 0
        self._plan_version = 0

    # -- episode ------------------------------------------------------------------------------
    def reset(self, episode: EpisodeInfo) -> None:
        """Build the map of a new episode and plan from its start (trigger ``"initial"``)."""
        p = self.params
        self.episode = episode
        spec = GridSpec.for_world(episode.world_size, p.resolution)
        self.grid = OccupancyGrid(spec, episode.known_obstacles, episode.robot_radius,
                                  p.cost_model)
        self.planner = AStarPlanner(self.grid)
        self.mapper = LidarMapper(self.grid, episode)
        self.follower = None
        self.watch = None
        self.path = None
        self.plans = []
        self.status = "running"
        self.failure_reason = None
        window = max(2, round(p.stall_window / episode.dt))
        self._history_x = [float(episode.start[0])] * window
        self._history_y = [float(episode.start[1])] * window
        self._goal = (float(episode.goal[0]), float(episode.goal[1]))
        self.stalls = 0
        self._failures = 0
        self._last_plan_step = 0
        self._blocked_pending = False
        self._step = 0
        self._plan(episode.start, "initial")
        if self.follower is None:
            # nothing sensed yet: the known map alone has no path, retrying cannot help
            self.stop(self.failure_reason or "no_path")

    def stop(self, reason: str) -> None:
        """Give up for good: from now on ``update`` returns no target."""
        self.status = "stopped"
        self.failure_reason = reason

    @property
    def replans(self) -> list[PlanRecord]:
        """The plans after the initial one."""
        return self.plans[1:]

    def route_cost(self, position: np.ndarray) -> float:
        """Cost [m] of what is left of the current path from ``position`` on the current cost
        map (``inf`` without a path or through a lethal cell)."""
        follower, grid = self.follower, self.grid
        if follower is None or grid is None:
            return math.inf
        progress = follower.project(position)
        index = min(follower.segment + 1, len(follower.points) - 1)
        points = np.vstack((follower.point_at(progress)[None, :], follower.points[index:]))
        cost = grid.segment_cost(position, points[0])
        for a, b in itertools.pairwise(points):
            cost += grid.segment_cost(a, b)
        return cost

    def _plan(self, position: np.ndarray, trigger: str, keep_unless_better: bool = False
              ) -> bool:
        """Plan from ``position``; with ``keep_unless_better`` the new path replaces the
        current one only when it costs clearly less (``switch_share`` and ``switch_margin``)."""
        planner, grid, episode = self.planner, self.grid, self.episode
        if planner is None or grid is None or episode is None:
            raise RuntimeError("expected reset(episode) before planning, got no episode")
        began = time.perf_counter_ns()
        result = planner.plan(position, episode.goal)
        self._last_plan_step = self._step
        self._plan_version = grid.version
        if keep_unless_better and result.found and self.follower is not None:
            p = self.params
            current = self.route_cost(position)
            waypoints = result.waypoints
            new = sum(grid.segment_cost(a, b) for a, b in itertools.pairwise(waypoints))
            if new > (1.0 - p.switch_share) * current - p.switch_margin:
                self.plans.append(PlanRecord(self._step, np.array(position, dtype=np.float64),
                                             trigger, True, "kept_current",
                                             np.array(self.path), timed_ms(began)))
                return True
        self.plans.append(PlanRecord(self._step, np.array(position, dtype=np.float64), trigger,
                                     result.found, result.reason, np.array(result.waypoints),
                                     timed_ms(began)))
        self._blocked_pending = False
        if result.found:
            self.path = np.array(result.waypoints)
            self.follower = PathFollower(self.path)
            self.watch = PathWatch(self.follower, grid, near=0.0)
            self.status = "running"
            self.failure_reason = None
            return True
        self.path = None
        self.follower = None
        self.watch = None
        self._failures += 1
        self.status = "waiting"
        self.failure_reason = f"no_path: {result.reason}"
        return False

    # -- step ---------------------------------------------------------------------------------
    def update(self, position: np.ndarray, ranges: np.ndarray, step: int,
               directions: np.ndarray | None = None, heading: float = 0.0,
               scan: tuple[np.ndarray, np.ndarray] | None = None) -> GlobalStep:
        """Fold one scan into the map, replan if needed, return the lookahead point.

        :param position: robot centre [m].
        :param ranges: (n,) lidar ranges [m] (the maximum where a beam has no return).
        :param step: index of this control step in the episode (0 at the first update).
        :param directions: (n, 2) this scan's world-frame beam directions (the episode's when
            ``None``); ``heading``: their turn from ``lidar_angles`` [rad] (diff drive).
        :param scan: this scan's ``(points, unexplained)`` computed by the caller
            (:meth:`agents.planners.mapping.LidarMapper.update`); ``None``: by the mapper.
        """
        episode, grid, mapper = self.episode, self.grid, self.mapper
        if episode is None or grid is None or mapper is None:
            raise RuntimeError("expected reset(episode) before update, got no episode")
        self._step = step
        if self.status == "stopped":
            empty = np.empty(0, dtype=np.intp)
            beams = episode.beam_directions if directions is None else directions
            hit_points = position[None, :] + ranges[:, None] * beams
            return GlobalStep(None, math.inf, hit_points, np.zeros(len(ranges), dtype=bool),
                              empty)
        p = self.params
        points, unexplained, new_cells = mapper.update(position, ranges, directions, heading,
                                                       scan)
        steps_since_plan = step - self._last_plan_step
        dt = episode.dt

        if self.follower is None:
            trigger = self._retry(position, steps_since_plan)
            return GlobalStep(None, math.inf, points, unexplained, new_cells, trigger)

        # real-time update (step 4): a sensed obstacle blocks the rest of the path
        if self.watch is not None and new_cells.size:
            blocking = self.watch.blocking(new_cells, grid)
            if blocking.size:
                self._blocked_pending = True
                # what blocked the route stays until beams from close see through it
                mapper.confirm(blocking)
        trigger = None
        if self._blocked_pending and steps_since_plan * dt >= p.replan_interval:
            trigger = "blocked"
            if not self._plan(position, "blocked"):
                return GlobalStep(None, math.inf, points, unexplained, new_cells, trigger)

        # local-minimum stall: little displacement over the window
        x, y = float(position[0]), float(position[1])
        history_x, history_y = self._history_x, self._history_y
        window = len(history_x)
        slot = step % window
        ago_x, ago_y = history_x[slot], history_y[slot]  # the position window steps back
        history_x[slot], history_y[slot] = x, y
        goal_x, goal_y = self._goal
        if (steps_since_plan >= window
                and math.hypot(goal_x - x, goal_y - y) > episode.goal_tolerance
                and math.hypot(x - ago_x, y - ago_y) < p.stall_distance):
            self.stalls += 1
            trigger = "stall"
            if not self._plan(position, "stall"):
                return GlobalStep(None, math.inf, points, unexplained, new_cells, trigger)

        # review: the map changed since the last plan; a new route only if clearly better
        if (trigger is None and steps_since_plan * dt >= p.review_interval
                and grid.version != self._plan_version):
            trigger = "review"
            self._plan(position, "review", keep_unless_better=True)

        follower = self.follower
        if follower is None:
            return GlobalStep(None, math.inf, points, unexplained, new_cells, trigger)
        target, remaining = follower.carrot(position, p.lookahead)
        return GlobalStep(target, remaining, points, unexplained, new_cells, trigger)

    def _retry(self, position: np.ndarray, steps_since_plan: int) -> str | None:
        """No path: retry every ``retry_interval``, give up after ``max_retries``."""
        episode, mapper = self.episode, self.mapper
        if episode is None or mapper is None:
            raise RuntimeError("expected reset(episode) before update, got no episode")
        p = self.params
        if steps_since_plan * episode.dt < p.retry_interval:
            return None
        if self._failures > p.max_retries:
            self.stop(self.failure_reason or "no_path")
            return None
        # sensed cells out of the lidar's reach may be stale (a mover that has gone) and
        # cannot be checked from here; those in reach are kept up to date every scan
        mapper.forget_beyond(position, episode.lidar_max_range)
        self._plan(position, "retry")
        return "retry"


class LayeredPolicy(ScriptedPolicy):
    """Base of the policies made of the :class:`GlobalLayer` and a local planner.

    ``path``, ``plans``, ``replans``, ``follower``, ``grid`` and ``mapper`` are the layer's;
    ``status`` and ``failure_reason`` follow the layer's after every reset and step. A subclass
    implements :meth:`_local_command`.

    :param layer_params: the global layer's parameters.
    """

    def __init__(self, layer_params: GlobalLayerParams | None = None) -> None:
        super().__init__()
        self.layer = GlobalLayer(layer_params)

    # the planning policies' introspection, read from the layer
    @property
    def path(self) -> np.ndarray | None:
        """Current global path (M, 2) [m], or ``None``."""
        return self.layer.path

    @property
    def plans(self) -> list[PlanRecord]:
        """Every (re)plan of the episode."""
        return self.layer.plans

    @property
    def replans(self) -> list[PlanRecord]:
        """The plans after the initial one."""
        return self.layer.replans

    @property
    def follower(self) -> PathFollower | None:
        """The follower of the current path, or ``None``."""
        return self.layer.follower

    @property
    def grid(self) -> OccupancyGrid | None:
        """The layer's grid (``None`` before the first reset)."""
        return self.layer.grid

    @property
    def mapper(self) -> LidarMapper | None:
        """The layer's lidar mapper (``None`` before the first reset)."""
        return self.layer.mapper

    @property
    def planner(self) -> AStarPlanner | None:
        """The layer's A* planner (``None`` before the first reset)."""
        return self.layer.planner

    @property
    def watch(self) -> PathWatch | None:
        """What watches the current path for sensed obstacles."""
        return self.layer.watch

    @property
    def stalls(self) -> int:
        """Stall replans in the episode so far."""
        return self.layer.stalls

    def reset(self, info: Mapping[str, Any]) -> None:
        super().reset(info)
        self._sync()

    def stop(self, reason: str) -> None:
        super().stop(reason)
        if self.layer.status != "idle":
            self.layer.stop(reason)

    def _sync(self) -> None:
        self.status = self.layer.status
        self.failure_reason = self.layer.failure_reason

    def _on_reset(self, episode: EpisodeInfo) -> None:
        self.layer.reset(episode)

    def _act(self, perception: Perception) -> np.ndarray | DriveCommand:
        step = self.layer.update(perception.position, perception.ranges, self.step_count,
                                 perception.beam_directions, perception.heading)
        self._sync()
        return self._local_command(perception, step)

    def _local_command(self, perception: Perception, step: GlobalStep
                       ) -> np.ndarray | DriveCommand:
        """Velocity command [m/s] of the local planner, or (diff) its ``(v, w)``
        (subclasses)."""
        raise NotImplementedError(f"{type(self).__name__}: expected a _local_command override")
