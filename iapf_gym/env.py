"""The Gymnasium environment: a thin orchestrator over scenario, world, sensor and reward."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from iapf_gym.generators import GENERATORS
from iapf_gym.rewards import RewardWeights, zero_terms
from iapf_gym.scenario import Scenario
from iapf_gym.sensors import Lidar, LidarConfig
from iapf_gym.world import World, WorldConfig

ScenarioSource = str | Path | Scenario | Mapping[str, Any]
_OBSERVATION_HEAD = 4  # goal offset (2) and velocity (2) come before the lidar ranges


def resolve_scenario(source: ScenarioSource) -> Scenario:
    """A Scenario from a Scenario, its JSON form (a dict) or the path of a JSON file."""
    if isinstance(source, Scenario):
        return source
    if isinstance(source, Mapping):
        return Scenario.from_dict(source)
    if isinstance(source, (str, Path)):
        return Scenario.load(source)
    raise ValueError(f"scenario: expected a Scenario, a dict or a JSON path, got "
                     f"{type(source).__name__}")


class IAPFNavEnv(gym.Env[np.ndarray, np.ndarray]):
    """Navigate a disk robot to a goal among circular obstacles, some unknown, some moving.

    ## Description
    The world of "Path planning algorithm based on Improved Artificial Potential Field"
    (section 5): a 25 m x 20 m rectangle with 26 obstacles of radius 0.5 m, a holonomic disk
    robot of radius 0.2 m, a start and a goal, simulated with pymunk. Variants add the
    situations that motivate the paper's method: U-shaped traps (local minima of potential
    fields), obstacles missing from the prior map, and moving obstacles.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``: a velocity command (vx, vy) in units of ``max_speed``.
    Components outside [-1, 1] are clipped, then the speed is capped at ``max_speed``.
    A NaN or infinite component or a shape other than (2,) raises ``ValueError`` and leaves
    the episode untouched.

    ## Observation Space
    ``Box(float32)`` of shape ``(4 + n_beams,)``:

    | index       | observation                                  | unit        | min | max |
    |-------------|----------------------------------------------|-------------|-----|-----|
    | 0           | goal x - robot x, over the world's width     | 1           | -1  | 1   |
    | 1           | goal y - robot y, over the world's height    | 1           | -1  | 1   |
    | 2           | robot velocity x, over ``max_speed``         | 1           | -1  | 1   |
    | 3           | robot velocity y, over ``max_speed``         | 1           | -1  | 1   |
    | 4 + i       | lidar range of beam i, over ``max_range``    | 1           | 0   | 1   |

    Beam i starts at the robot's centre and points at the world-frame angle ``2 pi i /
    n_beams`` (``info["lidar_angles"]``); 1 means no return within ``max_range``. The lidar
    sees every obstacle, known, unknown and moving.

    ## Rewards
    The sum of named, weighted terms, each returned in ``info["reward_terms"]``
    (weights: :class:`iapf_gym.rewards.RewardWeights`):

    | term        | per step                                          | default weight |
    |-------------|---------------------------------------------------|----------------|
    | progress    | metres gained toward the goal                     | 1.0            |
    | goal        | 1 when the goal is reached                        | 10.0           |
    | collision   | 1 when the robot touches an obstacle or a wall    | -10.0          |
    | time        | 1                                                 | -0.01          |

    ## Starting State
    The robot rests at the scenario's start. The scenario is drawn by a generator from the
    env's ``np_random`` (``"paper"``, ``"trap"``, ``"unknown"``, ``"dynamic"``: see
    :mod:`iapf_gym.generators`), fixed by the constructor, or pinned per episode with
    ``reset(options={"scenario": ...})`` (a Scenario, its dict, or a JSON path).

    ## Episode End
    1. Termination: the robot's centre is within ``goal_tolerance`` of the goal
       (``info["is_success"]``).
    2. Termination: the robot touches an obstacle or a wall (``info["collision"]``).
    3. Truncation: the registered ``max_episode_steps`` (1000 steps, 100 s) runs out.

    ## Info
    At every step: ``is_success``, ``collision``, ``position`` (m), ``velocity`` (m/s),
    ``distance_to_goal`` (m), ``reward_terms``. At reset also: ``scenario``,
    ``known_obstacles`` ((K, 3) x, y, radius of the static obstacles on the prior map, and no
    others), ``start``, ``goal``, ``world_size``, ``robot_radius``, ``goal_tolerance``,
    ``lidar_angles``, ``lidar_max_range``, ``max_speed``, ``dt``. Planners see only this and
    the observation; ``scenario`` is there for logging and evaluation, since its obstacle list
    includes what the robot does not know.

    ## Arguments
    ```python
    gym.make("IAPF-Nav-v0", render_mode=None, scenario="paper", n_beams=32,
             max_range=5.0, max_speed=1.0, dt=0.1, physics_dt=0.005,
             reward_weights=RewardWeights())
    ```
    - ``scenario``: a generator name, a scenario JSON path, a Scenario or its dict.
    - ``n_beams``, ``max_range`` [m]: the lidar.
    - ``max_speed`` [m/s], ``dt`` [s] (control step), ``physics_dt`` [s] (fine sub-step;
      ``dt`` must be a whole multiple of it).
    - ``render_mode``: ``"rgb_array"`` (headless frames) or ``"human"`` (a pygame window).

    Registered ids: ``IAPF-Nav-v0`` (paper), ``IAPF-Nav-Trap-v0``, ``IAPF-Nav-Unknown-v0``,
    ``IAPF-Nav-Dynamic-v0``.

    ## Version History
    - v0: initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, scenario: ScenarioSource = "paper",
                 n_beams: int = 32, max_range: float = 5.0, max_speed: float = 1.0,
                 dt: float = 0.1, physics_dt: float = 0.005,
                 reward_weights: RewardWeights | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        self.render_mode = render_mode
        self.world_config = WorldConfig(max_speed=max_speed, control_dt=dt, physics_dt=physics_dt)
        self.lidar = Lidar(LidarConfig(n_beams=n_beams, max_range=max_range))
        self.reward_weights = reward_weights if reward_weights is not None else RewardWeights()
        if not isinstance(self.reward_weights, RewardWeights):
            raise ValueError(f"reward_weights: expected RewardWeights, got "
                             f"{type(self.reward_weights).__name__}")
        if isinstance(scenario, str) and scenario in GENERATORS:
            self._generator: str | None = scenario
            self._fixed_scenario: Scenario | None = None
        elif isinstance(scenario, str) and not scenario.endswith(".json"):
            raise ValueError(f"scenario: expected a generator name {sorted(GENERATORS)}, a JSON "
                             f"path, a Scenario or a dict, got {scenario!r}")
        else:
            self._generator = None
            self._fixed_scenario = resolve_scenario(scenario)
            World(self._fixed_scenario, self.world_config)  # validate now, not at reset

        low = np.concatenate((np.full(_OBSERVATION_HEAD, -1.0), np.zeros(n_beams)))
        self.observation_space = spaces.Box(low.astype(np.float32), np.ones_like(low, np.float32),
                                            dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

        self._world: World | None = None
        self._scenario: Scenario | None = None
        self._ranges = np.full(n_beams, float(max_range))
        self._trajectory: list[tuple[float, float]] = []
        self._renderer: Any = None

    # -- public read-only views ----------------------------------------------------------
    @property
    def scenario(self) -> Scenario:
        """The current episode's scenario."""
        if self._scenario is None:
            raise RuntimeError("no episode yet: call reset() first")
        return self._scenario

    @property
    def trajectory(self) -> np.ndarray:
        """Robot centres since reset, (T + 1, 2) [m]."""
        return np.array(self._trajectory, dtype=np.float64).reshape(-1, 2)

    def ground_truth_obstacles(self) -> np.ndarray:
        """Every obstacle as it is now, (M, 3) x, y, radius: static (known or not), then moving.

        For evaluation and rendering only. A planner must not call this: it reveals what the
        robot has not sensed.
        """
        return self._require_world().obstacles()

    # -- Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = {} if options is None else options
        unknown = set(options) - {"scenario"}
        if unknown:
            raise ValueError(f"options: unknown key(s) {sorted(unknown)}; allowed: ['scenario']")
        if "scenario" in options:
            scenario = resolve_scenario(options["scenario"])
        elif self._fixed_scenario is not None:
            scenario = self._fixed_scenario
        else:
            scenario = GENERATORS[self._generator or "paper"](self.np_random)
        world = World(scenario, self.world_config)  # may raise: nothing assigned yet
        self._scenario, self._world = scenario, world
        position = world.position
        self._distance = float(math.dist(position, scenario.goal))
        self._trajectory = [(float(position[0]), float(position[1]))]
        observation = self._observe(world, position, world.velocity)
        info = self._info(position, world.velocity, False, False, zero_terms())
        info.update(
            scenario=scenario,
            known_obstacles=scenario.known_static_obstacles(),
            start=np.array(scenario.start),
            goal=np.array(scenario.goal),
            world_size=np.array(scenario.size),
            robot_radius=scenario.robot_radius,
            goal_tolerance=scenario.goal_tolerance,
            lidar_angles=self.lidar.angles.copy(),
            lidar_max_range=self.lidar.max_range,
            max_speed=self.world_config.max_speed,
            dt=self.world_config.control_dt,
        )
        if self.render_mode == "human":
            self.render()
        return observation, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool,
                                                  dict[str, Any]]:
        world = self._require_world()
        command = self._velocity_command(action)
        world.step(command)
        position, velocity = world.position, world.velocity
        distance = float(math.dist(position, world.scenario.goal))
        collided = world.collided
        reached = not collided and distance <= world.scenario.goal_tolerance
        terms = self.reward_weights.terms(self._distance - distance, reached, collided)
        self._distance = distance
        self._trajectory.append((float(position[0]), float(position[1])))
        observation = self._observe(world, position, velocity)
        info = self._info(position, velocity, reached, collided, terms)
        if self.render_mode == "human":
            self.render()
        return observation, float(sum(terms.values())), reached or collided, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to make()")
            return None
        if self._renderer is None:
            from iapf_gym.rendering import Renderer

            self._renderer = Renderer(self.render_mode, fps=self.metadata["render_fps"])
        world = self._require_world()
        return self._renderer.draw(
            scenario=self.scenario, obstacles=world.obstacles(), position=world.position,
            lidar_ranges=self._ranges, lidar_angles=self.lidar.angles,
            trajectory=self.trajectory)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- helpers -------------------------------------------------------------------------
    def _require_world(self) -> World:
        if self._world is None:
            raise RuntimeError("no episode yet: call reset() before step() or render()")
        return self._world

    def _velocity_command(self, action: np.ndarray) -> tuple[float, float]:
        """Validate an action and map it to a velocity [m/s] (clip, scale, cap the speed)."""
        try:
            array = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action: expected 2 numbers, got {action!r}") from None
        if array.shape != (2,):
            raise ValueError(f"action: expected shape (2,), got {array.shape}")
        x, y = float(array[0]), float(array[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"action: expected finite numbers, got {[x, y]}")
        max_speed = self.world_config.max_speed
        x = min(1.0, max(-1.0, x)) * max_speed
        y = min(1.0, max(-1.0, y)) * max_speed
        speed = math.hypot(x, y)
        if speed > max_speed:
            x, y = x * (max_speed / speed), y * (max_speed / speed)
        return x, y

    def _observe(self, world: World, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        scenario = world.scenario
        self._ranges = self.lidar.scan(position, world.obstacles(), scenario.size)
        max_speed = self.world_config.max_speed
        observation = np.empty(self.observation_space.shape, dtype=np.float32)
        observation[0] = (scenario.goal[0] - position[0]) / scenario.size[0]
        observation[1] = (scenario.goal[1] - position[1]) / scenario.size[1]
        # the velocity only ever exceeds max_speed in a contact's last sub-step
        observation[2] = min(1.0, max(-1.0, velocity[0] / max_speed))
        observation[3] = min(1.0, max(-1.0, velocity[1] / max_speed))
        observation[_OBSERVATION_HEAD:] = self._ranges / self.lidar.max_range
        return observation

    def _info(self, position: np.ndarray, velocity: np.ndarray, reached: bool, collided: bool,
              terms: dict[str, float]) -> dict[str, Any]:
        return {"is_success": reached, "collision": collided, "position": position,
                "velocity": velocity, "distance_to_goal": self._distance, "reward_terms": terms}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # a pygame window does not travel
        return state
