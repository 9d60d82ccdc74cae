"""The Gymnasium environment: a thin orchestrator over scenario, world, sensor and reward."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np

from iapf_gym import episode, kinematics
from iapf_gym.generators import GENERATORS
from iapf_gym.kinematics import DriveLimits
from iapf_gym.noise import (
    ActuationNoise,
    SensorNoise,
    apply_sensor_noise,
    episode_key,
    parse_actuation_noise,
    parse_sensor_noise,
)
from iapf_gym.rewards import RewardWeights, zero_terms
from iapf_gym.scenario import Scenario
from iapf_gym.sensors import Lidar, LidarConfig
from iapf_gym.world import World, WorldConfig

ScenarioSource = str | Path | Scenario | Mapping[str, Any]


class ScenarioNotFoundError(FileNotFoundError, ValueError):
    """A scenario source that is neither a generator name nor an existing file: a missing file
    (``FileNotFoundError``) and bad input (``ValueError``) at once."""


def resolve_scenario(source: ScenarioSource) -> Scenario:
    """A Scenario from a Scenario, its JSON form (a dict) or the path of a scenario JSON file.

    A path is read whatever its name (``map.json``, ``map.txt``); the same rule holds for
    ``gym.make(..., scenario=...)`` and ``reset(options={"scenario": ...})``, where a generator
    name is also accepted (it is checked first, see :class:`IAPFNavEnv`).

    :raises ScenarioNotFoundError: for a path that is not a file.
    :raises ValueError: for anything else that is not a valid scenario.
    """
    if isinstance(source, Scenario):
        return source
    if isinstance(source, Mapping):
        return Scenario.from_dict(source)
    if isinstance(source, (str, Path)):
        if not Path(source).is_file():
            raise ScenarioNotFoundError(
                f"scenario: expected a generator name {sorted(GENERATORS)}, the path of a "
                f"scenario JSON file, a Scenario or a dict, got {str(source)!r} (no such file)")
        return Scenario.load(source)
    raise ValueError(f"scenario: expected a generator name, a JSON path, a Scenario or a dict, "
                     f"got {type(source).__name__}")


def _generator_or_scenario(source: ScenarioSource) -> tuple[str | None, Scenario | None]:
    """(generator name, None) for a generator name, else (None, the resolved scenario)."""
    if isinstance(source, str) and source in GENERATORS:
        return source, None
    return None, resolve_scenario(source)


def _positive_number(value: Any, name: str) -> float:
    """``value`` as a float: a positive finite Python or numpy number (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a positive number, got {type(value).__name__} "
                         f"{value!r}")
    number = float(value)
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"{name}: expected a positive finite number, got {number}")
    return number


def _positive_integer(value: Any, name: str) -> int:
    """``value`` as an int: a positive Python or numpy integer (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {type(value).__name__} "
                         f"{value!r}")
    return int(value)


def _kinematics(value: Any) -> str:
    return kinematics.check_kinematics(value)


def kinematics_max_accel(value: Any) -> float | None:
    """The holonomic ``max_accel`` kwarg checked (None: off)."""
    return kinematics.parse_max_accel(value)


def _checked_seed(seed: Any, name: str = "seed") -> int | None:
    """``seed`` as Gymnasium takes it: None or a non-negative int (numpy integers too).

    :param name: the field the error names (``"seed[3]"`` for one of a vector env's seeds), so
        that its message is ``<name>: expected ...`` once, never ``seed[3]: seed: ...``.
    """
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name}: expected None or a non-negative integer, got "
                         f"{type(seed).__name__} {seed!r}")
    return int(seed)


def check_scenario_kinematics(scenario: Scenario, config: WorldConfig, explicit: bool) -> None:
    """A scenario meant for another robot than the env's is an error, unless the env's
    ``kinematics`` kwarg was given (it overrides the scenario's key)."""
    if not explicit and scenario.kinematics is not None \
            and scenario.kinematics != config.kinematics:
        raise ValueError(f"scenario.kinematics: expected {config.kinematics!r} (the env's robot) "
                         f"or none, got {scenario.kinematics!r}; pass kinematics= to the env to "
                         f"override it")


def reset_source(options: Mapping[str, Any] | None, generator: str | None,
                 fixed: Scenario | None, config: WorldConfig, explicit: bool = True
                 ) -> tuple[str | None, Scenario | None, World | None]:
    """The next episode's source from ``reset``'s ``options``, checked, touching no state:
    ``(generator, None, None)`` for a generated scenario, else ``(None, scenario, its World)``.

    :param generator: the env's generator name (``None`` for a fixed scenario).
    :param fixed: the env's fixed scenario (``None`` for a generator).
    :param explicit: whether the env's kinematics was given as a kwarg (see
        :func:`check_scenario_kinematics`).
    """
    if options is None:
        options = {}
    if not isinstance(options, Mapping):
        raise ValueError(f"options: expected a dict or None, got {type(options).__name__}")
    unknown = set(options) - {"scenario"}
    if unknown:
        raise ValueError(f"options: unknown key(s) {sorted(unknown)}; allowed: ['scenario']")
    if "scenario" in options:
        generator, scenario = _generator_or_scenario(options["scenario"])
    else:
        generator, scenario = generator, fixed
    if scenario is not None:
        check_scenario_kinematics(scenario, config, explicit)
    world = None if scenario is None else World(scenario, config)
    return generator, scenario, world


def start_episode(generator: str | None, scenario: Scenario | None, world: World | None,
                  rng: np.random.Generator, config: WorldConfig) -> tuple[Scenario, World]:
    """The episode's scenario and World: ``reset_source``'s, or drawn by the generator."""
    if scenario is None:  # generated scenarios are valid by construction
        scenario = GENERATORS[generator or "paper"](rng)
    if world is None:
        world = World(scenario, config)
    return scenario, world


class IAPFNavEnv(gym.Env[np.ndarray, np.ndarray]):
    """Navigate a disk robot to a goal among circular obstacles, some unknown, some moving.

    ## Description
    The world of "Path planning algorithm based on Improved Artificial Potential Field"
    (section 5): a 25 m x 20 m rectangle with 26 obstacles of radius 0.5 m, a holonomic disk
    robot of radius 0.2 m (or, with ``kinematics="diff"``, a differential-drive one with
    acceleration limits), a start and a goal, simulated with pymunk. Variants add the
    situations that motivate the paper's method: U-shaped traps (local minima of potential
    fields), obstacles missing from the prior map, and moving obstacles.

    ## Action Space
    ``Box(-1, 1, (2,), float32)`` for both robots (``kinematics=``, see
    :mod:`iapf_gym.kinematics` and ``docs/kinematics.md``):

    | robot     | index | action               | maps to                                      |
    |-----------|-------|----------------------|----------------------------------------------|
    | holonomic | 0, 1  | velocity (vx, vy)    | times ``max_speed`` [m/s]                    |
    | diff      | 0     | a_v, speed (fwd +)   | times ``max_forward_speed`` (a_v >= 0) or    |
    |           |       |                      | ``max_reverse_speed`` (a_v < 0) [m/s]        |
    | diff      | 1     | a_w, turn (left +)   | times ``max_turn_rate`` [rad/s]              |

    Components outside [-1, 1] are clipped. Holonomic: the speed is then capped at
    ``max_speed``, and with ``max_accel`` the change of the commanded velocity per step is at
    most ``max_accel * dt`` (Euclidean). Diff: v and w are then rate-limited, each within
    ``max_linear_accel * dt`` and ``max_angular_accel * dt`` of the previous step's applied
    value (``info["applied_command"]``); the velocity is always ``v * (cos, sin)(heading)``.
    A NaN or infinite component, a shape other than (2,), anything but real numbers
    (complex, bool, strings, objects), or a numpy masked array (its mask would be ignored)
    raises ``ValueError`` and leaves the episode untouched. After :meth:`close`, ``step`` and
    ``reset`` raise ``RuntimeError``.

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

    The diff robot (``kinematics="diff"``): ``Box(float32)`` of shape ``(6 + n_beams,)``, in
    its own frame (x forward, y to the left):

    | index       | observation                                        | unit | min      | max |
    |-------------|----------------------------------------------------|------|----------|-----|
    | 0           | goal offset along the heading, over the diagonal   | 1    | -1       | 1   |
    | 1           | goal offset to the left, over the world's diagonal | 1    | -1       | 1   |
    | 2           | applied v, over ``max_forward_speed``              | 1    | -rev/fwd | 1   |
    | 3           | applied w, over ``max_turn_rate``                  | 1    | -1       | 1   |
    | 4           | cos(heading)                                       | 1    | -1       | 1   |
    | 5           | sin(heading)                                       | 1    | -1       | 1   |
    | 6 + i       | lidar range of beam i, over ``max_range``          | 1    | 0        | 1   |

    (``-rev/fwd`` is ``-max_reverse_speed / max_forward_speed``, -0.3 at the defaults.) Beam i
    points at the robot-frame angle ``2 pi i / n_beams`` (``info["lidar_angles"]``): beam 0
    straight ahead, at the world angle ``heading + 2 pi i / n_beams``.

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
    The robot rests at the scenario's start (the diff robot facing the scenario's
    ``start_heading``, else the goal; no random draw). The scenario is drawn by a generator from the
    env's ``np_random`` (``"paper"``, ``"trap"``, ``"unknown"``, ``"dynamic"``, ...: see
    :mod:`iapf_gym.generators`), fixed by the constructor, or chosen per episode with
    ``reset(options={"scenario": ...})``. Both take the same sources under one rule: a
    generator name (checked first), else a Scenario, its dict, or the path of a scenario JSON
    file whatever its name. Worlds are at most 1,000 m a side
    (:data:`iapf_gym.scenario.MAX_WORLD_SIDE`) with at most 10,000 obstacles.

    A ``reset`` that raises (a bad seed, bad options, an invalid scenario) changes nothing:
    everything is validated before any state is touched, so the running episode, its step
    count and ``np_random`` are as they were.

    ## Episode End
    1. Termination: the robot's centre is within ``goal_tolerance`` of the goal
       (``info["is_success"]``).
    2. Termination: the robot touches (a gap of 0 included) or overlaps an obstacle or a wall
       (``info["collision"]``).
    3. Truncation: the episode's step limit, ``info["max_episode_steps"]`` at reset, is
       reached. The env truncates by itself, since the limit is the scenario's (the ids are
       registered without ``max_episode_steps``): the scenario's ``max_steps`` when it sets
       one, else the rule of :meth:`iapf_gym.scenario.Scenario.max_episode_steps`, ``max(1000,
       ceil(3 * |goal - start| / (max_speed * dt)))``: 1,000 steps (100 s) for every paper-sized
       suite, and 4,050 for start and goal 135 m apart, so no solvable scenario is impossible
       by rule. ``truncated`` is true from that step on, as with Gymnasium's ``TimeLimit``.

    ## Info
    At every step: ``is_success``, ``collision``, ``position`` (m), ``velocity`` (m/s),
    ``distance_to_goal`` (m), ``reward_terms``. At reset also: ``scenario``,
    ``known_obstacles`` ((K, 3) x, y, radius of the static obstacles on the prior map, and no
    others), ``start``, ``goal``, ``world_size``, ``robot_radius``, ``goal_tolerance``,
    ``lidar_angles``, ``lidar_max_range``, ``max_speed``, ``dt``, ``max_episode_steps``
    (the step limit), ``kinematics`` (``"holonomic"`` or ``"diff"``), ``sensor_noise`` and
    ``actuation_noise`` (the episode's models as dicts, or None: exact).

    | key               | robot      | when        | value                                       |
    |-------------------|------------|-------------|---------------------------------------------|
    | heading           | diff       | every step  | body angle wrapped to [-pi, pi) [rad]       |
    | applied_command   | diff       | every step  | (v [m/s], w [rad/s]) applied after limits   |
    | applied_command   | holonomic  | every step, with ``max_accel`` | (vx, vy) [m/s] applied   |
    | drive_limits      | diff       | reset       | the five :class:`DriveLimits` as a dict     |
    | max_accel         | holonomic  | reset, with ``max_accel``      | [m/s^2]                  |

    For the diff robot ``lidar_angles`` are robot-frame angles and ``max_speed`` is
    ``max_forward_speed``; ``velocity`` stays the world-frame velocity. Planners see only this and
    the observation; ``scenario`` is there for logging and evaluation, since its obstacle list
    includes what the robot does not know.

    ## Arguments
    ```python
    gym.make("IAPF-Nav-v0", render_mode=None, scenario="paper", n_beams=32,
             max_range=5.0, max_speed=None, dt=0.1, physics_dt=0.005,
             reward_weights=RewardWeights(), kinematics=None, drive_limits=None,
             max_accel=None, sensor_noise=None, actuation_noise=None)
    ```
    - ``sensor_noise``: the lidar's range noise, dropout and spurious returns
      (:class:`iapf_gym.noise.SensorNoise`): a preset (``"realistic"``, ``"harsh"``), a dict of
      its fields, ``"none"`` (exact, overriding a scenario's key), or None (the default: the
      scenario's ``sensor_noise`` key, else exact, every number as before bit for bit). It
      corrupts the observed ranges only, never the dynamics; seeded by the env (a child of
      ``np_random``'s seed sequence, taken after the scenario is drawn). See ``docs/noise.md``.
    - ``actuation_noise``: a perturbation of the applied command in proportion to it
      (:class:`iapf_gym.noise.ActuationNoise`; the diff robot's (v, w), the holonomic (vx,
      vy)), held within the robot's limits; ``info["applied_command"]`` reports it where that
      key exists. Same values and rule as ``sensor_noise``; off by default.
    - ``kinematics``: ``"holonomic"`` or ``"diff"``; None: the fixed scenario's
      ``kinematics`` key, else holonomic. A scenario (fixed or from ``reset``'s options)
      whose key names the other robot is a ``ValueError`` unless ``kinematics`` was given.
    - ``drive_limits``: the diff robot's :class:`iapf_gym.kinematics.DriveLimits` or a dict of
      some of its fields (None: the defaults 1 m/s forward, 0.3 m/s reverse, 1.5 rad/s,
      1 m/s^2, 3 rad/s^2); holonomic: must be None.
    - ``max_accel`` [m/s^2]: the holonomic robot's acceleration limit (None: off, the
      original robot bit for bit); diff: must be None.
    - ``scenario``: a generator name, a scenario JSON path, a Scenario or its dict.
    - ``n_beams``, ``max_range`` [m]: the lidar.
    - ``max_speed`` [m/s] (holonomic; None: 1.0; diff: must be None), ``dt`` [s] (control
      step), ``physics_dt`` [s] (the physics sub-step, and the actuation delay; ``dt`` must
      be a whole multiple of it; near obstacles it is split further when the robot's and the
      fastest mover's speeds need it to keep overlaps below 0.01 m, see :mod:`iapf_gym.world`).
    - Numbers may be Python or numpy scalars (``np.float32(3.0)``), never bools.
    - ``render_mode``: ``"rgb_array"`` (headless frames) or ``"human"`` (a pygame window).

    Registered ids: ``IAPF-Nav-v0`` (paper), ``IAPF-Nav-Trap-v0``, ``IAPF-Nav-Unknown-v0``,
    ``IAPF-Nav-Dynamic-v0``; with the diff robot ``IAPF-Nav-Diff-v0``,
    ``IAPF-Nav-Trap-Diff-v0``, ``IAPF-Nav-Unknown-Diff-v0``, ``IAPF-Nav-Dynamic-Diff-v0``
    (:data:`iapf_gym.DIFF_ENV_IDS`); every id takes ``kinematics="diff"``.

    ## Version History
    - v0: initial version; the diff robot and ``max_accel`` added (issue 19), the holonomic
      robot unchanged bit for bit; ``sensor_noise`` and ``actuation_noise`` added (issue 20),
      off by default (the reset info gains their two keys, every other number unchanged).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, scenario: ScenarioSource = "paper",
                 n_beams: int = 32, max_range: float = 5.0, max_speed: float | None = None,
                 dt: float = 0.1, physics_dt: float = 0.005,
                 reward_weights: RewardWeights | None = None, kinematics: str | None = None,
                 drive_limits: DriveLimits | Mapping[str, Any] | None = None,
                 max_accel: float | None = None,
                 sensor_noise: str | SensorNoise | Mapping[str, Any] | None = None,
                 actuation_noise: str | ActuationNoise | Mapping[str, Any] | None = None
                 ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        self.render_mode = render_mode
        n_beams = _positive_integer(n_beams, "n_beams")
        max_range = _positive_number(max_range, "max_range")
        self._generator, self._fixed_scenario = _generator_or_scenario(scenario)
        self._kinematics_explicit = kinematics is not None
        if kinematics is None:
            fixed = self._fixed_scenario
            kinematics = fixed.kinematics if fixed is not None and fixed.kinematics else "holonomic"
        kinematics = _kinematics(kinematics)
        if kinematics == "diff":
            if max_speed is not None:
                raise ValueError(f"max_speed: expected None for the diff robot (its top speed is "
                                 f"drive_limits.max_forward_speed), got {max_speed!r}")
            limits: DriveLimits | None = DriveLimits.parse(drive_limits)
            assert limits is not None
            top_speed = limits.max_forward_speed
        else:
            if drive_limits is not None:
                raise ValueError(f"drive_limits: expected None for the holonomic robot (pass "
                                 f"kinematics='diff'), got {drive_limits!r}")
            limits = None
            top_speed = 1.0 if max_speed is None else _positive_number(max_speed, "max_speed")
        self.world_config = WorldConfig(max_speed=top_speed,
                                        control_dt=_positive_number(dt, "dt"),
                                        physics_dt=_positive_number(physics_dt, "physics_dt"),
                                        kinematics=kinematics, drive_limits=limits,
                                        max_accel=kinematics_max_accel(max_accel))
        self.lidar = Lidar(LidarConfig(n_beams=n_beams, max_range=max_range))
        # None: each scenario's key decides; else the model (all zeros: exact, given)
        self._sensor_setting: SensorNoise | None = episode.noise_setting(
            sensor_noise, parse_sensor_noise, SensorNoise)
        self._actuation_setting: ActuationNoise | None = episode.noise_setting(
            actuation_noise, parse_actuation_noise, ActuationNoise)
        self.reward_weights = reward_weights if reward_weights is not None else RewardWeights()
        if not isinstance(self.reward_weights, RewardWeights):
            raise ValueError(f"reward_weights: expected RewardWeights, got "
                             f"{type(self.reward_weights).__name__}")
        if self._fixed_scenario is not None:
            check_scenario_kinematics(self._fixed_scenario, self.world_config,
                                      self._kinematics_explicit)
            World(self._fixed_scenario, self.world_config)  # validate now, not at reset

        if self.world_config.diff:
            assert limits is not None
            self.observation_space = episode.diff_observation_space(n_beams, limits)
        else:
            self.observation_space = episode.observation_space(n_beams)
        self.action_space = episode.action_space()

        self._world: World | None = None
        self._scenario: Scenario | None = None
        self._elapsed_steps = 0
        self._max_episode_steps = 0
        self._ranges = np.full(n_beams, float(max_range))  # what the robot sees
        # the exact scan, for evaluation code only (never in info or the observation)
        self._true_ranges = self._ranges
        self._sensor_noise: SensorNoise | None = None  # the episode's models
        self._actuation_noise: ActuationNoise | None = None
        self._noise_key = np.zeros(1, dtype=np.uint64)
        self._trajectory: list[tuple[float, float]] = []
        self._renderer: Any = None
        self._closed = False

    # -- public read-only views ----------------------------------------------------------
    @property
    def scenario(self) -> Scenario:
        """The current episode's scenario."""
        if self._scenario is None:
            raise RuntimeError("no episode yet: call reset() first")
        return self._scenario

    @property
    def max_episode_steps(self) -> int | None:
        """The current episode's step limit (``info["max_episode_steps"]``), None before the
        first reset."""
        return None if self._world is None else self._max_episode_steps

    @property
    def elapsed_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._elapsed_steps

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
        # validate everything before touching any state: a rejected reset changes nothing
        self._require_open("reset")
        seed = _checked_seed(seed)
        source = reset_source(options, self._generator, self._fixed_scenario, self.world_config,
                              self._kinematics_explicit)
        super().reset(seed=seed)
        scenario, world = start_episode(*source, self.np_random, self.world_config)
        self._scenario, self._world = scenario, world
        self._sensor_noise, self._actuation_noise = episode.noise_models(
            scenario, self._sensor_setting, self._actuation_setting)
        if self._sensor_noise is not None or self._actuation_noise is not None:
            # after the scenario's draws, from a child seed sequence: the scenarios stay those
            # of the noise-free env
            self._noise_key = np.array([episode_key(self.np_random)], dtype=np.uint64)
        self._elapsed_steps = 0
        self._max_episode_steps = episode.step_limit(scenario, self.world_config)
        position = world.position
        self._distance = float(episode.goal_distance(*position, *scenario.goal))
        self._trajectory = [(float(position[0]), float(position[1]))]
        observation = self._observe(world, position, world.velocity)
        info = self._info(world, position, world.velocity, False, False, zero_terms())
        info.update(episode.reset_info(scenario, self.lidar, self.world_config,
                                       self._max_episode_steps, self._sensor_noise,
                                       self._actuation_noise))
        if self.render_mode == "human":
            self.render()
        return observation, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool,
                                                  dict[str, Any]]:
        self._require_open("step")
        world = self._require_world()
        command = self._velocity_command(action)
        if self._actuation_noise is not None:
            applied = episode.actuate(np.array([command], dtype=np.float64),
                                      self._actuation_noise, self._noise_key,
                                      np.array([self._elapsed_steps]), self.world_config)
            command = (float(applied[0, 0]), float(applied[0, 1]))
        world.step(command)
        self._elapsed_steps += 1
        position, velocity = world.position, world.velocity
        scenario = world.scenario
        distance = float(episode.goal_distance(*position, *scenario.goal))
        collided = world.collided
        reached, terminated = episode.outcome(distance, scenario.goal_tolerance, collided)
        terms = episode.reward_terms(self.reward_weights, self._distance - distance, reached,
                                     collided)
        self._distance = distance
        self._trajectory.append((float(position[0]), float(position[1])))
        observation = self._observe(world, position, velocity)
        info = self._info(world, position, velocity, reached, collided, terms)
        if self.render_mode == "human":
            self.render()
        truncated = episode.truncation(self._elapsed_steps, self._max_episode_steps)
        return observation, float(episode.total_reward(terms)), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to make()")
            return None
        if self._renderer is None:
            from iapf_gym.rendering import Renderer

            self._renderer = Renderer(self.render_mode, fps=self.metadata["render_fps"])
        world = self._require_world()
        angles = self.lidar.angles + world.heading if self.world_config.diff else self.lidar.angles
        return self._renderer.draw(
            scenario=self.scenario, obstacles=world.obstacles(), position=world.position,
            lidar_ranges=self._ranges, lidar_angles=angles,
            trajectory=self.trajectory)

    def close(self) -> None:
        """Close the renderer; ``step`` and ``reset`` raise ``RuntimeError`` from now on."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._closed = True

    # -- helpers -------------------------------------------------------------------------
    def _require_open(self, method: str) -> None:
        if getattr(self, "_closed", False):  # an env pickled before closing existed is open
            raise RuntimeError(f"{method}: expected an open env, got one that close() has "
                               f"closed; make a new one")

    def _require_world(self) -> World:
        if self._world is None:
            raise RuntimeError("no episode yet: call reset() before step() or render()")
        return self._world

    def _velocity_command(self, action: np.ndarray) -> tuple[float, float]:
        """Validate an action and map it to the command the world applies: a velocity [m/s]
        (clip, scale, cap the speed, then ``max_accel``), or the diff robot's rate-limited (v,
        w) (:func:`iapf_gym.kinematics.diff_applied`)."""
        if np.ma.isMaskedArray(action):
            raise ValueError("action: expected a plain array, got a numpy masked array (its "
                             "mask would be ignored); pass action.filled(value) instead")
        try:
            array = np.asarray(action)
        except (TypeError, ValueError):
            raise ValueError(f"action: expected 2 numbers, got {action!r}") from None
        if array.dtype.kind not in "fiu":  # complex would lose its imaginary part silently
            raise ValueError(f"action: expected 2 real numbers, got dtype {array.dtype} "
                             f"{action!r}")
        if array.shape != (2,):
            raise ValueError(f"action: expected shape (2,), got {array.shape}")
        x, y = float(array[0]), float(array[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"action: expected finite numbers, got {[x, y]}")
        config = self.world_config
        previous = self._require_world().command
        if config.drive_limits is not None:
            return kinematics.diff_applied(x, y, previous[0], previous[1], config.drive_limits,
                                           config.control_dt)
        command = episode.velocity_command(x, y, config.max_speed)
        if config.max_accel is not None:
            return kinematics.accel_limit(command[0], command[1], previous[0], previous[1],
                                          config.max_accel * config.control_dt)
        return command

    def _observe(self, world: World, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        scenario = world.scenario
        limits = self.world_config.drive_limits
        if limits is not None:
            heading = world.heading
            rotation = (math.cos(heading), math.sin(heading))
            self._ranges = self._sensed(
                self.lidar.scan(position, world.obstacles(), scenario.size, rotation))
            goal_x, goal_y = scenario.goal
            return episode.write_diff_observation(
                np.empty(self.observation_space.shape, dtype=np.float32),
                (goal_x - position[0], goal_y - position[1]), rotation, world.command,
                self._ranges, scenario.size, limits, self.lidar.max_range)
        self._ranges = self._sensed(self.lidar.scan(position, world.obstacles(), scenario.size))
        goal_x, goal_y = scenario.goal
        return episode.write_observation(
            np.empty(self.observation_space.shape, dtype=np.float32),
            (goal_x - position[0], goal_y - position[1]), (velocity[0], velocity[1]),
            self._ranges, scenario.size, self.world_config.max_speed, self.lidar.max_range)

    def _sensed(self, ranges: np.ndarray) -> np.ndarray:
        """The ranges the robot reads: the exact scan (kept in ``_true_ranges``) through the
        episode's sensor noise, the step's own numbers (its index: the elapsed steps)."""
        self._true_ranges = ranges
        if self._sensor_noise is None:
            return ranges
        return apply_sensor_noise(ranges[None, :], self._sensor_noise, self._noise_key,
                                  np.array([self._elapsed_steps]), self.lidar.max_range)[0]

    def _info(self, world: World, position: np.ndarray, velocity: np.ndarray, reached: bool,
              collided: bool, terms: dict[str, float]) -> dict[str, Any]:
        info = {"is_success": reached, "collision": collided, "position": position,
                "velocity": velocity, "distance_to_goal": self._distance, "reward_terms": terms}
        if self.world_config.diff:
            info.update(episode.diff_info(world.heading, world.command))
        elif self.world_config.max_accel is not None:
            info["applied_command"] = np.array(world.command, dtype=np.float64)
        return info

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # a pygame window does not travel
        return state
