"""The physical world: a pymunk space holding the robot, the obstacles and the walls.

No gymnasium here: the world takes a velocity command and advances one control step.

Physics
-------
- The robot is a dynamic disk driven through its ``velocity_func``: inside ``Space.step``
  pymunk sets the body's velocity to the command, and the contact solver then acts on it. The
  body's velocity is never written from outside before a step, which (measured) lets a robot
  tunnel through a wall. A control body with a pivot joint (pymunk's tank example) was tried
  and dropped: Chipmunk warm-starts a joint with its last impulse scaled by the ratio of
  consecutive sub-steps, and with the coarse/fine splitting below that made the robot's
  velocity drift and then blow up (measured: 6.5 m/s after 15 steps of commands below 1 m/s).
- Chipmunk integrates positions before velocities, so a new command moves the robot only from
  the second physics sub-step on: every control step begins with one fine sub-step
  (``physics_dt``) that still carries the previous command. This 5 ms actuation delay is the
  same whether the rest of the step is taken as one coarse sub-step or as fine ones, so the
  dynamics do not depend on how the step is split.
- The rest of the step is one coarse sub-step when the robot cannot reach anything during the
  control step (its clearance exceeds the largest possible approach, moving obstacles included),
  and fine sub-steps of ``physics_dt`` otherwise. With ``physics_dt * (max_speed +
  fastest obstacle) <= max_overlap`` the robot overlaps an obstacle or a wall by at most
  ``max_overlap`` when a contact is detected, and sub-stepping stops there. The clearance is
  tracked as a lower bound (it shrinks by at most the largest approach per step) and computed
  exactly only when the bound gets small.
- Static obstacles and walls live on the space's static body; moving obstacles are kinematic
  bodies that reflect off the walls (mirrored exactly, so their paths do not depend on the
  sub-steps either). A fresh ``Space`` is built for every episode: pymunk caches contact
  impulses, which would break replay.
- Any contact of the robot with an obstacle or a wall is a collision, detected by pymunk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk

from iapf_gym.scenario import Scenario

ROBOT, OBSTACLE, WALL = 1, 2, 3  # pymunk collision types
ROBOT_MASS = 1.0  # [kg]; the robot is velocity-driven, so the mass does not matter


@dataclass(frozen=True)
class WorldConfig:
    """Physical parameters of the world.

    :param max_speed: the robot's top speed [m/s].
    :param control_dt: duration of one control step [s].
    :param physics_dt: the fine physics sub-step [s]; ``control_dt`` must be a whole multiple.
    :param max_overlap: the largest overlap with an obstacle or wall that the sub-stepping
        allows when a contact is detected [m].
    """

    max_speed: float = 1.0  # [m/s]
    control_dt: float = 0.1  # [s]
    physics_dt: float = 0.005  # [s]
    max_overlap: float = 0.01  # [m]

    def __post_init__(self) -> None:
        for name in ("max_speed", "control_dt", "physics_dt", "max_overlap"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 2:
            raise ValueError(
                f"control_dt: expected a whole multiple (>= 2) of physics_dt={self.physics_dt}, "
                f"got {self.control_dt}")
        if self.max_speed * self.physics_dt > self.max_overlap:
            raise ValueError(
                f"physics_dt: expected max_speed * physics_dt <= max_overlap={self.max_overlap}, "
                f"got {self.max_speed} * {self.physics_dt} = {self.max_speed * self.physics_dt}")

    @property
    def substeps(self) -> int:
        """Fine sub-steps per control step."""
        return round(self.control_dt / self.physics_dt)


class World:
    """pymunk simulation of one scenario.

    :param scenario: the episode's scenario.
    :param config: physical parameters.
    :raises ValueError: if a moving obstacle is too fast for ``physics_dt`` to keep overlaps
        below ``max_overlap``, or starts outside the world.
    """

    def __init__(self, scenario: Scenario, config: WorldConfig) -> None:
        self.scenario = scenario
        self.config = config
        width, height = scenario.size
        moving = [o for o in scenario.obstacles if o.moving]
        for index, obstacle in enumerate(scenario.obstacles):
            if not obstacle.moving:
                continue
            x, y = obstacle.center
            r = obstacle.radius
            if not (r <= x <= width - r and r <= y <= height - r):
                raise ValueError(f"obstacles[{index}].center: expected a moving obstacle inside "
                                 f"the world, got {list(obstacle.center)} with radius {r}")
        self._max_obstacle_speed = max((math.hypot(*o.velocity) for o in moving), default=0.0)
        relative_speed = config.max_speed + self._max_obstacle_speed
        if relative_speed * config.physics_dt > config.max_overlap + 1e-12:
            raise ValueError(
                f"obstacle velocity: expected (max_speed + obstacle speed) * physics_dt <= "
                f"max_overlap={config.max_overlap}, got ({config.max_speed} + "
                f"{self._max_obstacle_speed:.3f}) * {config.physics_dt}; lower physics_dt")
        self._static = scenario.obstacle_array(moving=False)
        self._moving_radii = np.array([o.radius for o in moving], dtype=np.float64)
        self._build_space(position=scenario.start, velocity=(0.0, 0.0),
                          moving_state=[(o.center, o.velocity) for o in moving])
        self.time = 0.0
        self.collided = False

    # -- construction ------------------------------------------------------------------------
    def _build_space(self, position: tuple[float, float], velocity: tuple[float, float],
                     moving_state: list[tuple[tuple[float, float], tuple[float, float]]]) -> None:
        scenario = self.scenario
        width, height = scenario.size
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        static_body = space.static_body
        for x, y, radius in self._static:
            shape = pymunk.Circle(static_body, float(radius), (float(x), float(y)))
            shape.collision_type = OBSTACLE
            space.add(shape)
        corners = [(0.0, 0.0), (width, 0.0), (width, height), (0.0, height)]
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
            wall = pymunk.Segment(static_body, a, b, 0.0)
            wall.collision_type = WALL
            space.add(wall)
        self._moving_bodies: list[pymunk.Body] = []
        for (center, obstacle_velocity), radius in zip(moving_state, self._moving_radii,
                                                       strict=True):
            body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            body.position = center
            body.velocity = obstacle_velocity
            shape = pymunk.Circle(body, float(radius))
            shape.collision_type = OBSTACLE
            space.add(body, shape)
            self._moving_bodies.append(body)

        robot = pymunk.Body(ROBOT_MASS, math.inf)  # infinite moment: the disk does not spin
        robot.position = position
        robot.velocity = velocity
        robot.velocity_func = self._drive
        robot_shape = pymunk.Circle(robot, scenario.robot_radius)
        robot_shape.collision_type = ROBOT
        space.add(robot, robot_shape)
        space.on_collision(ROBOT, OBSTACLE, begin=self._on_contact)
        space.on_collision(ROBOT, WALL, begin=self._on_contact)
        self._space = space
        self._robot = robot
        self._command = velocity
        self._clearance_bound = -math.inf  # unknown: compute on the first step

    def _drive(self, body: pymunk.Body, gravity: Any, damping: float, dt: float) -> None:
        body.velocity = self._command

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self.collided = True

    # -- state -------------------------------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        """Robot centre [m], float64 (2,)."""
        x, y = self._robot.position
        return np.array((x, y))

    @property
    def velocity(self) -> np.ndarray:
        """Robot velocity [m/s], float64 (2,)."""
        x, y = self._robot.velocity
        return np.array((x, y))

    def moving_obstacles(self) -> np.ndarray:
        """Current x, y, radius of the moving obstacles, (N, 3)."""
        if not self._moving_bodies:
            return np.empty((0, 3))
        centres = np.array([body.position for body in self._moving_bodies], dtype=np.float64)
        return np.column_stack((centres, self._moving_radii))

    def obstacles(self) -> np.ndarray:
        """Every obstacle as it is now (static first, then moving): x, y, radius, (M, 3)."""
        if not self._moving_bodies:
            return self._static
        return np.concatenate((self._static, self.moving_obstacles()))

    def clearance(self, position: np.ndarray | None = None) -> float:
        """Distance from the robot's surface to the nearest obstacle surface or wall [m]."""
        point = self.position if position is None else position
        width, height = self.scenario.size
        wall = min(point[0], width - point[0], point[1], height - point[1])
        circles = self.obstacles()
        nearest = wall
        if len(circles):
            offsets = circles[:, :2] - point
            gaps = np.sqrt(np.einsum("ij,ij->i", offsets, offsets)) - circles[:, 2]
            nearest = min(wall, float(gaps.min()))
        return float(nearest) - self.scenario.robot_radius

    # -- dynamics ----------------------------------------------------------------------------
    def step(self, velocity_command: np.ndarray) -> None:
        """Advance one control step with the robot commanded at ``velocity_command`` [m/s].

        The command must already be finite and within ``max_speed`` (the env checks it).
        Sub-stepping stops at the first contact; ``collided`` then stays true.
        """
        config = self.config
        command = (float(velocity_command[0]), float(velocity_command[1]))
        fine = config.physics_dt
        robot_speed = max(math.hypot(*self._command), math.hypot(*command))
        reach = (robot_speed + self._max_obstacle_speed) * config.control_dt
        needed = reach + config.max_overlap
        if self._clearance_bound <= needed:
            self._clearance_bound = self.clearance()
        if self._clearance_bound > needed:
            steps: tuple[float, ...] = (fine, config.control_dt - fine)
        else:
            steps = (fine,) * config.substeps
        self._clearance_bound -= reach
        self._command = command
        for dt in steps:
            self._space.step(dt)
            if self._moving_bodies:
                self._reflect_moving()
            if self.collided:
                break
        self.time += config.control_dt

    def _reflect_moving(self) -> None:
        """Mirror moving obstacles that crossed a wall back inside, reversing that component."""
        width, height = self.scenario.size
        for body, radius in zip(self._moving_bodies, self._moving_radii, strict=True):
            x, y = body.position
            vx, vy = body.velocity
            low, high = radius, width - radius
            if x < low or x > high:
                x = 2 * low - x if x < low else 2 * high - x
                vx = -vx
            low, high = radius, height - radius
            if y < low or y > high:
                y = 2 * low - y if y < low else 2 * high - y
                vy = -vy
            if (x, y) != tuple(body.position):
                body.position = (x, y)
                body.velocity = (vx, vy)

    # -- pickling ----------------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        """Pickle a snapshot; the pymunk space (with its callbacks) is rebuilt on load."""
        return {
            "scenario": self.scenario, "config": self.config, "time": self.time,
            "collided": self.collided, "command": self._command,
            "position": tuple(self._robot.position), "velocity": tuple(self._robot.velocity),
            "moving": [(tuple(b.position), tuple(b.velocity)) for b in self._moving_bodies],
            "clearance_bound": self._clearance_bound, "static": self._static,
            "moving_radii": self._moving_radii,
            "max_obstacle_speed": self._max_obstacle_speed,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.scenario = state["scenario"]
        self.config = state["config"]
        self._static = state["static"]
        self._moving_radii = state["moving_radii"]
        self._max_obstacle_speed = state["max_obstacle_speed"]
        self._build_space(state["position"], state["velocity"], state["moving"])
        self._command = state["command"]
        self.time = state["time"]
        self.collided = state["collided"]
        self._clearance_bound = state["clearance_bound"]
