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
  and fine sub-steps otherwise. The fine sub-step adapts to the scenario: it is ``physics_dt /
  k`` with the smallest whole ``k`` such that ``(max_speed + fastest obstacle speed) *
  physics_dt / k <= max_overlap`` (``k = 1``, sub-steps of ``physics_dt``, up to a relative
  speed of 2 m/s at the defaults), so the robot overlaps an obstacle or a wall by at most
  ``max_overlap`` when a contact is detected, and sub-stepping stops there. With ``k > 1`` the
  previous command is kept for the first ``k`` fine sub-steps, so the actuation delay stays
  ``physics_dt`` and the dynamics still do not depend on the split. A control step takes at most
  ``MAX_SUBSTEPS`` fine sub-steps (a relative speed of 100 m/s at the defaults); faster is
  refused. The clearance is tracked as a lower bound (it shrinks by at most the largest approach
  per step) and computed exactly only when the bound gets small.
- Static obstacles and walls live on the space's static body; moving obstacles are kinematic
  bodies that reflect off the walls (mirrored exactly, so their paths do not depend on the
  sub-steps either). A fresh ``Space`` is built for every episode: pymunk caches contact
  impulses, which would break replay.
- Touching is a collision, for obstacles and walls alike: pymunk detects every overlap
  during the sub-steps, and a robot left exactly touching (a gap of 0, e.g. sliding along a
  wall; pymunk reports only overlaps) is caught by an exact clearance check at the end of the
  control step, made only when the clearance bound allows a touch (no cost in open space).
- The diff-drive robot (``kinematics="diff"``, :mod:`iapf_gym.kinematics`): the body's angle is
  the heading (state; the body's moment is infinite, so contacts never turn it) and its command
  is (v, w). ``velocity_func`` sets ``angular_velocity = w`` and ``velocity = v * (cos angle,
  sin angle)`` with the angle pymunk has just integrated (Chipmunk updates a body's position and
  angle from the previous velocities, then calls ``velocity_func``), so the velocity is along the
  heading and a pure turn (v = 0) turns in place. The actuation delay is the same: the first
  ``physics_dt`` of a step moves and turns the robot with the previous step's velocities (with a
  split ``k > 1`` the previous (v, w) is re-applied along the turning heading in those fine
  sub-steps, a difference from the coarse path only where fast obstacles force ``k > 1``).
- Crowd movers (moving obstacles with ``goals``) get their velocity for each control step from
  :class:`iapf_gym.crowd.Crowd` (ORCA), set on their kinematic bodies before the sub-steps; the
  crowd keeps them clear of the static obstacles, which kinematic bodies would pass through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk

from iapf_gym.crowd import Crowd
from iapf_gym.kinematics import DIFF, DriveLimits, check_kinematics, parse_max_accel, start_heading
from iapf_gym.scenario import Scenario

ROBOT, OBSTACLE, WALL = 1, 2, 3  # pymunk collision types
ROBOT_MASS = 1.0  # [kg]; the robot is velocity-driven, so the mass does not matter
MAX_SUBSTEPS = 1000  # fine physics sub-steps per control step at most: bounds a step's cost


@dataclass(frozen=True)
class WorldConfig:
    """Physical parameters of the world.

    :param max_speed: the robot's top speed [m/s].
    :param control_dt: duration of one control step [s].
    :param physics_dt: the physics sub-step [s] (the actuation delay, and the fine sub-step
        unless fast motion needs a finer one: see :attr:`World.fine_dt`); ``control_dt`` must be
        a whole multiple (to a relative 1e-6, so that float32 values pass; it is then set to
        exactly ``control_dt / substeps``).
    :param max_overlap: the largest overlap with an obstacle or wall that the sub-stepping
        allows when a contact is detected [m].
    :param kinematics: ``"holonomic"`` (commands are velocities (vx, vy)) or ``"diff"``
        (commands are (v, w); see :mod:`iapf_gym.kinematics`).
    :param drive_limits: the diff robot's limits (None: the defaults; holonomic: must be None);
        ``max_speed`` must equal its ``max_forward_speed``.
    :param max_accel: the holonomic robot's acceleration limit [m/s^2], or None (off).
    """

    max_speed: float = 1.0  # [m/s]
    control_dt: float = 0.1  # [s]
    physics_dt: float = 0.005  # [s]
    max_overlap: float = 0.01  # [m]
    kinematics: str = "holonomic"
    drive_limits: DriveLimits | None = None
    max_accel: float | None = None  # [m/s^2]

    def __post_init__(self) -> None:
        check_kinematics(self.kinematics)
        object.__setattr__(self, "max_accel", parse_max_accel(self.max_accel))
        if self.kinematics == DIFF:
            limits = DriveLimits.parse(self.drive_limits)
            object.__setattr__(self, "drive_limits", limits)
            if self.max_accel is not None:
                raise ValueError("max_accel: expected None for the diff robot (its limits are "
                                 "drive_limits.max_linear_accel and max_angular_accel), got "
                                 f"{self.max_accel}")
            if float(self.max_speed) != limits.max_forward_speed:
                raise ValueError(f"max_speed: expected the diff robot's max_forward_speed="
                                 f"{limits.max_forward_speed}, got {self.max_speed!r}")
        elif self.drive_limits is not None:
            raise ValueError("drive_limits: expected None for the holonomic robot (its limits "
                             "are max_speed and max_accel), got "
                             f"{self.drive_limits!r}")
        for name in ("max_speed", "control_dt", "physics_dt", "max_overlap"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(
                    value, (int, float, np.integer, np.floating)) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 2:
            raise ValueError(
                f"control_dt: expected a whole multiple (>= 2) of physics_dt={self.physics_dt}, "
                f"got {self.control_dt}")
        if self.control_dt / round(ratio) != self.physics_dt:  # e.g. float32 0.1 and 0.005
            object.__setattr__(self, "physics_dt", self.control_dt / round(ratio))
        self.fine_split(0.0)  # the robot alone must fit MAX_SUBSTEPS

    @property
    def diff(self) -> bool:
        """Whether the robot is the diff-drive one (its commands are (v, w))."""
        return self.kinematics == DIFF

    @property
    def substeps(self) -> int:
        """Sub-steps of ``physics_dt`` per control step."""
        return round(self.control_dt / self.physics_dt)

    def fine_split(self, obstacle_speed: float) -> int:
        """How many fine sub-steps each ``physics_dt`` is split into: the smallest ``k`` with
        ``(max_speed + obstacle_speed) * physics_dt / k <= max_overlap``.

        :param obstacle_speed: the fastest obstacle's speed [m/s].
        :raises ValueError: if a control step would take more than ``MAX_SUBSTEPS`` sub-steps.
        """
        relative_speed = self.max_speed + obstacle_speed
        split = max(1, math.ceil(relative_speed * self.physics_dt / self.max_overlap - 1e-9))
        if split * self.substeps > MAX_SUBSTEPS:
            fastest = self.max_overlap * MAX_SUBSTEPS / self.control_dt
            named = "obstacle velocity" if obstacle_speed > 0.0 else "max_speed"
            raise ValueError(
                f"{named}: expected max_speed + the fastest obstacle's speed <= "
                f"{fastest:g} m/s (at most MAX_SUBSTEPS={MAX_SUBSTEPS} sub-steps of a control "
                f"step keep overlaps below max_overlap={self.max_overlap} m), got "
                f"{self.max_speed:g} + {obstacle_speed:g} m/s")
        return split


class World:
    """pymunk simulation of one scenario.

    :param scenario: the episode's scenario.
    :param config: physical parameters.
    :raises ValueError: if a moving obstacle starts outside the world, or is so fast that a
        control step would need more than ``MAX_SUBSTEPS`` sub-steps.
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
        self._split = config.fine_split(self._max_obstacle_speed)
        self._static = scenario.obstacle_array(moving=False)
        self._moving_radii = np.array([o.radius for o in moving], dtype=np.float64)
        self._crowd = Crowd(scenario, config.control_dt) if any(o.goals for o in moving) else None
        heading = (start_heading(scenario.start, scenario.goal, scenario.start_heading)
                   if config.diff else 0.0)
        self._build_space(position=scenario.start, velocity=(0.0, 0.0),
                          moving_state=[(o.center, o.velocity) for o in moving],
                          heading=heading, turn_rate=0.0)
        self.time = 0.0
        self.collided = False

    # -- construction ------------------------------------------------------------------------
    def _build_space(self, position: tuple[float, float], velocity: tuple[float, float],
                     moving_state: list[tuple[tuple[float, float], tuple[float, float]]],
                     heading: float = 0.0, turn_rate: float = 0.0) -> None:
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
        if self.config.diff:
            robot.angle = heading
            robot.angular_velocity = turn_rate
            robot.velocity_func = self._drive_diff
        else:
            robot.velocity_func = self._drive
        robot_shape = pymunk.Circle(robot, scenario.robot_radius)
        robot_shape.collision_type = ROBOT
        space.add(robot, robot_shape)
        space.on_collision(ROBOT, OBSTACLE, begin=self._on_contact)
        space.on_collision(ROBOT, WALL, begin=self._on_contact)
        self._space = space
        self._robot = robot
        self._command = (math.sqrt(velocity[0] * velocity[0] + velocity[1] * velocity[1]),
                         turn_rate) if self.config.diff else velocity
        self._clearance_bound = -math.inf  # unknown: compute on the first step
        self._clearance_exact = False  # whether the bound is the exact clearance now

    def _drive(self, body: pymunk.Body, gravity: Any, damping: float, dt: float) -> None:
        body.velocity = self._command

    def _drive_diff(self, body: pymunk.Body, gravity: Any, damping: float, dt: float) -> None:
        speed, turn_rate = self._command
        angle = body.angle  # already integrated for this sub-step
        body.velocity = (speed * math.cos(angle), speed * math.sin(angle))
        body.angular_velocity = turn_rate

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self.collided = True

    # -- state -------------------------------------------------------------------------------
    @property
    def fine_dt(self) -> float:
        """The fine physics sub-step [s]: ``physics_dt`` split for the fastest motion."""
        return self.config.physics_dt / self._split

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

    @property
    def heading(self) -> float:
        """The robot's heading [rad], unwrapped (the body's angle; 0 for the holonomic robot)."""
        return float(self._robot.angle)

    @property
    def command(self) -> tuple[float, float]:
        """The command applied in the last control step: (vx, vy) [m/s], or the diff robot's
        (v [m/s], w [rad/s])."""
        return self._command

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
        """Advance one control step with the robot commanded at ``velocity_command`` [m/s]
        (the diff robot: (v [m/s], w [rad/s])).

        The command must already be finite and within the limits (the env checks it).
        Sub-stepping stops at the first contact; ``collided`` then stays true.
        """
        config = self.config
        if self._crowd is not None:
            self._steer_crowd(self._crowd)
        command = (float(velocity_command[0]), float(velocity_command[1]))
        if config.diff:
            robot_speed = max(abs(self._command[0]), abs(command[0]))
        else:
            robot_speed = max(math.hypot(*self._command), math.hypot(*command))
        reach = (robot_speed + self._max_obstacle_speed) * config.control_dt
        needed = reach + config.max_overlap
        if self._clearance_bound <= needed and not self._clearance_exact:
            self._clearance_bound = self.clearance()
        coarse = self._clearance_bound > needed
        self._clearance_bound -= reach
        self._clearance_exact = False
        if coarse:  # nothing can be reached: no contact, one long sub-step after the delay
            self._command = command
            for dt in (config.physics_dt, config.control_dt - config.physics_dt):
                self._space.step(dt)
                if self._moving_bodies:
                    self._reflect_moving()
                if self.collided:
                    break
        else:
            # the command takes over for the position update after the first physics_dt: the
            # velocity set in fine sub-step i moves the robot in sub-step i + 1
            fine, switch = self.fine_dt, self._split - 1
            for index in range(config.substeps * self._split):
                if index == switch:
                    self._command = command
                self._space.step(fine)
                if self._moving_bodies:
                    self._reflect_moving()
                if self.collided:
                    break
            self._command = command
            if not self.collided and self._clearance_bound <= 0.0:
                # pymunk reports overlaps only: a robot left exactly touching is caught here
                self._clearance_bound = self.clearance()
                self._clearance_exact = True
                if self._clearance_bound <= 0.0:
                    self.collided = True
        self.time += config.control_dt

    def _steer_crowd(self, crowd: Crowd) -> None:
        """Give the moving obstacles their velocities for this control step (ORCA)."""
        bodies = self._moving_bodies
        positions = np.array([body.position for body in bodies], dtype=np.float64)
        velocities = np.array([body.velocity for body in bodies], dtype=np.float64)
        steered = crowd.velocities(positions, velocities, self.position, self.velocity)
        for body, velocity in zip(bodies, steered, strict=True):
            body.velocity = (float(velocity[0]), float(velocity[1]))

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
            "heading": float(self._robot.angle),
            "turn_rate": float(self._robot.angular_velocity),
            "moving": [(tuple(b.position), tuple(b.velocity)) for b in self._moving_bodies],
            "clearance_bound": self._clearance_bound, "static": self._static,
            "clearance_exact": self._clearance_exact,
            "moving_radii": self._moving_radii,
            "max_obstacle_speed": self._max_obstacle_speed, "crowd": self._crowd,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.scenario = state["scenario"]
        self.config = state["config"]
        self._static = state["static"]
        self._moving_radii = state["moving_radii"]
        self._max_obstacle_speed = state["max_obstacle_speed"]
        self._split = self.config.fine_split(self._max_obstacle_speed)
        self._crowd = state["crowd"]
        self._build_space(state["position"], state["velocity"], state["moving"],
                          state.get("heading", 0.0), state.get("turn_rate", 0.0))
        self._command = state["command"]
        self.time = state["time"]
        self.collided = state["collided"]
        self._clearance_bound = state["clearance_bound"]
        self._clearance_exact = state["clearance_exact"]
