"""The crowd: movers that walk between goals and avoid each other and the static obstacles.

The steering is ORCA (van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision
avoidance", ISRR 2009) from RVO2, the authors' C++ library, through its Python bindings
`pyrvo <https://github.com/hanruihua/pyrvo>`_ (the ``crowd`` extra: ``pip install
'iapf-gym[crowd]'``). Nothing of ORCA is written here: this module only feeds RVO2 the state
of the pymunk world at each control step and reads back the movers' new velocities.

- Every moving obstacle is an RVO2 agent. A *crowd mover* (an obstacle with ``goals``) prefers
  to walk straight to its current goal at its speed ``|velocity|``; within ``goal_radius`` it
  moves on to the next goal, looping over the list. A plain moving obstacle (no goals) keeps
  its velocity: it is an agent that the crowd movers avoid, and RVO2's answer for it is ignored.
- With ``crowd.sees_robot`` the robot is one more such agent, at its current velocity and
  ``ROBOT_SPACE`` larger than it is, so the movers take their half of the avoidance (ORCA's
  reciprocity) and keep clear of a robot that does not take its own. Without it (the default, the
  "invisible robot" of crowd-navigation benchmarks) they do not yield.
- Static obstacles (known or not: movers see the real world) are RVO2 polygons circumscribing
  each circle inflated by ``OBSTACLE_MARGIN``, and the world's rectangle is a bounding
  polygon. ORCA keeps the obstacle constraints hard, but RVO2 computes in float32 and its
  polygons' edges are lines, so a last guard in float64 shortens any step that would still
  bring a mover's disk into a static obstacle or through a wall (:func:`limit_to_free`): a
  mover never overlaps a static obstacle (tested over many steps), and the guard rarely acts.

RVO2 is single-threaded here (the wheel is built without OpenMP) and its state is rebuilt from
the world at every step (positions, velocities, preferred velocities), so the crowd is a pure
function of the world's state, each mover's goal index and its window (below): the same
scenario gives the same crowd, bit for bit, whatever the seed, and a pickled world resumes
exactly.

Building RVO2's obstacle set is quadratic in its edges (its obstacle k-d tree picks each split
by counting the edges on either side: one mover among 1,000 static obstacles took 10 s), so:

- RVO2 gets every static obstacle up to ``FULL_BUILD_MAX`` (64) of them: every registered
  suite (a Crowd map has 6-12), whose crowds are therefore exactly what they always were.
- Beyond that it gets only those in a *window* around each crowd mover: the circles within
  ``range + WINDOW_DISTANCE + WINDOW_SLACK`` of where the mover was when the window was drawn,
  ``range`` being RVO2's own obstacle search radius, ``time_horizon_obst * speed + radius``
  (``Agent::computeNeighbors`` ignores every edge farther than that from the agent). When a
  mover has gone ``WINDOW_DISTANCE`` (5 m) from that point, every window is redrawn at the
  movers' current positions. Until then each mover is within ``WINDOW_DISTANCE`` of its
  window's centre, so every edge within ``range`` of it belongs to a circle of the window (an
  edge lies within the polygon's circumscribed radius of its circle's centre): the movers meet
  exactly the obstacle edges of the full set. The velocities are not always the same bits as
  with every obstacle built in, only because RVO2's k-d tree, built over other edges, splits
  some edges at other points (a split edge becomes two collinear ones), which moves its float32
  answers by a rounding that the walk then carries: two movers over 60 s among 300 obstacles
  stayed within 2.4e-5 m of their paths with every obstacle (``tests/env/test_crowd.py``).
  Culling only what a mover cannot reach in a whole episode would not be exact either, for the
  same reason, and would cull nothing in a small world.
- A built simulator is kept (:data:`SIMULATOR_CACHE_SIZE` of them, per process) keyed by
  everything given to it, so a reset, autoreset or unpickle of the same scenario builds nothing.
  Sharing one is safe: every call of :meth:`Crowd.velocities` sets every agent's state before
  RVO2's step and reads its answer right after.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Any

import numpy as np

from iapf_gym.scenario import CrowdParams, Scenario

OBSTACLE_SIDES = 12  # polygon sides per circular obstacle given to RVO2
OBSTACLE_MARGIN = 0.02  # [m] the polygon circumscribes the circle grown by this much
# [m] movers that see the robot keep this much more room around it: ORCA is reciprocal, so a
# robot that does not take its half (one standing still) was touched by a mover within 60 s in
# 8 of 40 Crowd scenarios with no extra room, and in none with 0.1 m
ROBOT_SPACE = 0.1
GUARD_MARGIN = 1e-6  # [m] the float64 guard keeps this gap to every static surface and wall
FULL_BUILD_MAX = 64  # static obstacles up to which RVO2 gets every one of them (no window)
WINDOW_DISTANCE = 5.0  # [m] a mover goes this far from its window's centre before it is redrawn
# [m] beyond RVO2's float32 obstacle range: its squared distances round by far less than this
WINDOW_SLACK = 0.5
SIMULATOR_CACHE_SIZE = 4  # built RVO2 simulators kept per process, least recently used dropped
#: the key of everything given to RVO2 -> the simulator built from it (see the module docstring)
_SIMULATORS: OrderedDict[tuple[Any, ...], Any] = OrderedDict()


def _rvo() -> Any:
    try:
        import pyrvo
    except ImportError:  # pragma: no cover - depends on the installation
        raise ImportError("crowd movers (IAPF-Nav-Crowd-v0, or a scenario obstacle with "
                          "'goals') need pyrvo: pip install 'iapf-gym[crowd]'") from None
    return pyrvo


def circle_polygon(center: tuple[float, float], radius: float, sides: int = OBSTACLE_SIDES
                   ) -> list[tuple[float, float]]:
    """Vertices, counter-clockwise (an RVO2 obstacle), of a regular polygon containing the circle.

    :param radius: the circle's radius [m]; the polygon's inscribed circle has this radius.
    """
    outer = radius / math.cos(math.pi / sides)
    return [(center[0] + outer * math.cos(2.0 * math.pi * k / sides),
             center[1] + outer * math.sin(2.0 * math.pi * k / sides)) for k in range(sides)]


def limit_to_free(positions: np.ndarray, velocities: np.ndarray, radii: np.ndarray,
                  circles: np.ndarray, size: tuple[float, float], dt: float,
                  margin: float = GUARD_MARGIN) -> np.ndarray:
    """Velocities shortened so that no disk enters a static circle or crosses a wall within dt.

    Each disk moves in a straight line for ``dt``; if that line would bring it within ``margin``
    of a circle's surface or a wall, its velocity is scaled to stop at the first such contact
    (or to zero if it is already that close and approaching).

    :param positions: (N, 2) disk centres [m]. :param velocities: (N, 2) [m/s].
    :param radii: (N,) disk radii [m]. :param circles: (M, 3) static x, y, radius [m].
    :param size: the world's width and height [m]. :param dt: the step [s].
    """
    displacement = velocities * dt
    fraction = np.ones(len(positions))
    if len(circles) and len(positions):
        offset = positions[:, None, :] - circles[None, :, :2]  # (N, M, 2)
        reach = circles[None, :, 2] + radii[:, None] + margin
        a = np.einsum("nj,nj->n", displacement, displacement)[:, None]
        b = 2.0 * np.einsum("nmj,nj->nm", offset, displacement)
        c = np.einsum("nmj,nmj->nm", offset, offset) - reach * reach
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))
            entry = (-b - root) / (2.0 * a)
        hits = (c > 0.0) & (a > 0.0) & (b * b - 4.0 * a * c > 0.0) & (entry >= 0.0) & (entry < 1.0)
        stops = np.where(hits, entry, 1.0)
        stops = np.where((c <= 0.0) & (b < 0.0), 0.0, stops)  # touching and approaching
        fraction = np.minimum(fraction, stops.min(axis=1))
    for axis in range(2):
        low = radii + margin
        high = size[axis] - radii - margin
        start = positions[:, axis]
        move = displacement[:, axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            to_low = np.where(move < 0.0, (low - start) / move, 1.0)
            to_high = np.where(move > 0.0, (high - start) / move, 1.0)
        fraction = np.minimum(fraction, np.clip(np.minimum(to_low, to_high), 0.0, 1.0))
    return velocities * fraction[:, None]


class Crowd:
    """ORCA steering of a scenario's moving obstacles, one control step at a time.

    :param scenario: the episode's scenario; its moving obstacles, in order, are the agents.
    :param dt: the control step [s]: each velocity is held for this long.
    :raises ValueError: if a crowd mover starts overlapping a static obstacle.
    :raises ImportError: if pyrvo is not installed.
    """

    def __init__(self, scenario: Scenario, dt: float) -> None:
        self.params: CrowdParams = scenario.crowd if scenario.crowd is not None else CrowdParams()
        self.dt = float(dt)
        self.size = scenario.size
        self.robot_radius = scenario.robot_radius
        movers = [o for o in scenario.obstacles if o.moving]
        self.radii = np.array([o.radius for o in movers], dtype=np.float64)
        self.speeds = np.array([math.hypot(*o.velocity) for o in movers], dtype=np.float64)
        self.goals = [np.array(o.goals, dtype=np.float64).reshape(-1, 2) for o in movers]
        self.walkers = np.array([len(o.goals) > 0 for o in movers], dtype=bool)
        self.static = scenario.obstacle_array(moving=False)
        for index, obstacle in enumerate(scenario.obstacles):
            if obstacle.goals and len(self.static):
                gaps = (np.hypot(*(self.static[:, :2] - obstacle.center).T) - self.static[:, 2]
                        - obstacle.radius)
                if gaps.min() <= 0.0:
                    raise ValueError(f"obstacles[{index}].center: expected a crowd mover clear of "
                                     f"every static obstacle, got an overlap of "
                                     f"{-gaps.min():.3f} m")
        self.goal_index = np.zeros(len(movers), dtype=np.int64)
        # RVO2's obstacle search radius of each mover (Agent::computeNeighbors)
        self.obstacle_range = (self.params.time_horizon_obst * np.maximum(self.speeds, 1e-6)
                               + self.radii)
        #: where each crowd mover's window was drawn, (W, 2) [m]; None: RVO2 has every obstacle
        self.window_centers: np.ndarray | None = None
        if len(self.static) > FULL_BUILD_MAX:
            self.window_centers = np.array([o.center for o in movers if o.goals],
                                           dtype=np.float64).reshape(-1, 2)
        self._build()

    def rvo_obstacles(self) -> np.ndarray:
        """The static circles RVO2 is given now, (K, 3) x, y, radius [m]: every one, or those of
        the movers' windows (see the module docstring), in the scenario's order."""
        if self.window_centers is None:
            return self.static
        outer = (self.static[:, 2] + OBSTACLE_MARGIN) / math.cos(math.pi / OBSTACLE_SIDES)
        reach = self.obstacle_range[self.walkers] + WINDOW_DISTANCE + WINDOW_SLACK
        keep = np.zeros(len(self.static), dtype=bool)
        for center, radius in zip(self.window_centers, reach, strict=True):
            keep |= (np.hypot(*(self.static[:, :2] - center).T) <= radius + outer)
        return self.static[keep]

    def _redraw_windows(self, positions: np.ndarray) -> None:
        """Redraw every window at the movers' positions if one has left its window's inner
        ``WINDOW_DISTANCE`` (the obstacles within RVO2's range of it might not all be there)."""
        if self.window_centers is None or not len(self.window_centers):
            return
        here = positions[self.walkers]
        if np.any(np.hypot(*(here - self.window_centers).T) > WINDOW_DISTANCE):
            self.window_centers = here.astype(np.float64, copy=True)
            self._build()

    def _build(self) -> None:
        circles = self.rvo_obstacles()
        params = self.params
        agents = [(radius, speed) for radius, speed in zip(self.radii, self.speeds, strict=True)]
        if params.sees_robot:
            agents.append((self.robot_radius + ROBOT_SPACE, 1.0))
        key = (self.dt, self.size, circles.tobytes(), tuple(agents), params)
        simulator = _SIMULATORS.get(key)
        if simulator is None:
            simulator = self._new_simulator(circles, agents)
            _SIMULATORS[key] = simulator
            if len(_SIMULATORS) > SIMULATOR_CACHE_SIZE:
                _SIMULATORS.popitem(last=False)
        else:
            _SIMULATORS.move_to_end(key)
        self._simulator = simulator
        self.rvo_obstacle_count = len(circles)

    def _new_simulator(self, circles: np.ndarray, agents: list[tuple[float, float]]) -> Any:
        """An RVO2 simulator with these static circles, the world's walls and these agents
        (radius, top speed)."""
        pyrvo = _rvo()
        params = self.params
        simulator = pyrvo.RVOSimulator()
        simulator.set_time_step(self.dt)
        for (x, y, radius) in circles:
            simulator.add_obstacle(circle_polygon((float(x), float(y)),
                                                  float(radius) + OBSTACLE_MARGIN))
        width, height = self.size
        # a bounding polygon is listed clockwise (RVO2's convention): agents stay inside
        simulator.add_obstacle([(0.0, 0.0), (0.0, height), (width, height), (width, 0.0)])
        simulator.process_obstacles()
        for radius, speed in agents:
            simulator.add_agent((0.0, 0.0), params.neighbor_dist, params.max_neighbors,
                                params.time_horizon, params.time_horizon_obst, float(radius),
                                float(max(speed, 1e-6)))
        return simulator

    def _preferred(self, index: int, position: np.ndarray) -> np.ndarray:
        """Walk toward the current goal at the mover's speed; advance the goal when reached."""
        goals = self.goals[index]
        goal = goals[self.goal_index[index]]
        if math.dist(position, goal) < self.params.goal_radius:
            self.goal_index[index] = (self.goal_index[index] + 1) % len(goals)
            goal = goals[self.goal_index[index]]
        offset = goal - position
        distance = math.hypot(*offset)
        if distance <= 1e-12:
            return np.zeros(2)
        speed = min(self.speeds[index], distance / self.dt)  # arrive, do not overshoot
        return offset * (speed / distance)

    def velocities(self, positions: np.ndarray, velocities: np.ndarray,
                   robot_position: np.ndarray, robot_velocity: np.ndarray) -> np.ndarray:
        """The moving obstacles' velocities for the next control step, (N, 2) [m/s].

        :param positions: (N, 2) the moving obstacles' centres now [m].
        :param velocities: (N, 2) their velocities during the last step [m/s].
        :param robot_position: the robot's centre [m], seen only with ``sees_robot``.
        :param robot_velocity: the robot's velocity [m/s], seen only with ``sees_robot``.
        """
        self._redraw_windows(positions)
        simulator = self._simulator
        count = len(self.radii)
        preferred = velocities.copy()
        for index in range(count):
            if self.walkers[index]:
                preferred[index] = self._preferred(index, positions[index])
        states = [(positions[i], velocities[i], preferred[i]) for i in range(count)]
        if self.params.sees_robot:
            states.append((robot_position, robot_velocity, robot_velocity))
        for agent, (position, velocity, wish) in enumerate(states):
            simulator.set_agent_position(agent, (float(position[0]), float(position[1])))
            simulator.set_agent_velocity(agent, (float(velocity[0]), float(velocity[1])))
            simulator.set_agent_pref_velocity(agent, (float(wish[0]), float(wish[1])))
        simulator.do_step()
        new = velocities.copy()
        for index in np.flatnonzero(self.walkers):
            solved = simulator.get_agent_velocity(int(index))
            velocity = np.array((solved.x, solved.y), dtype=np.float64)
            speed = math.hypot(*velocity)
            if speed > self.speeds[index]:  # float32 rounding: never above the mover's speed
                velocity *= self.speeds[index] / speed
            new[index] = velocity
        walkers = self.walkers
        new[walkers] = limit_to_free(positions[walkers], new[walkers], self.radii[walkers],
                                     self.static, self.size, self.dt)
        return new

    # -- pickling ----------------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the RVO2 simulator, which is rebuilt on load."""
        state = self.__dict__.copy()
        del state["_simulator"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if "window_centers" not in state:  # pickled before windows existed: every obstacle
            self.window_centers = None
            self.obstacle_range = (self.params.time_horizon_obst
                                   * np.maximum(self.speeds, 1e-6) + self.radii)
        self._build()
