"""A native vector env: N IAPF-Nav episodes stepped together, their state in arrays.

The fast environments of the field (Gymnasium's ``CartPoleVectorEnv``, EnvPool, gymnax, VMAS)
keep the state of all N environments in arrays and step them by batched operations. This one
does the same around pymunk, which stays the physics that decides contacts:

- Every env has its own :class:`iapf_gym.world.World` (its pymunk space), scenario and random
  generator; the robots' positions, velocities and commands, the moving obstacles, the
  clearance bounds, step counts and distances live in arrays over envs.
- A control step in which a robot cannot reach anything (the world's clearance bound exceeds
  the largest possible approach, exactly :meth:`World.step`'s test) needs no contact solver:
  it is the world's free motion, a delay sub-step and one long sub-step, integrated for all
  such envs at once with pymunk's own arithmetic (``p + v * dt``). Only the other envs (near an
  obstacle, or with an ORCA crowd to steer) have their state written into their World, call
  :meth:`World.step` (pymunk), and are read back.
- The lidar (:meth:`iapf_gym.sensors.Lidar.scan_batch`: circles beyond range culled, a numba
  kernel when numba is installed), observations, goal and collision checks, rewards, step
  limits and infos are computed for all envs at once by the functions of
  :mod:`iapf_gym.episode` that the single env uses too.

Env ``i`` of a vector env reset with ``seed=s`` runs, step for step, the episodes of
``gym.make(id)`` reset with seed ``s + i`` (or with ``seed[i]`` for a list), to 1e-9 in every
observation, reward, flag and info value, automatic resets included (tested for every
registered suite).

Autoreset (``autoreset_mode=``, also as a ``gym.make_vec(..., autoreset_mode=...)`` kwarg;
recorded in ``metadata["autoreset_mode"]``), each equal step for step, bit for bit, to
``SyncVectorEnv`` over single envs with the same mode (tested for every registered suite):

- ``NEXT_STEP`` (the default, Gymnasium's own, which its vector wrappers and RLlib assume): the
  ``step`` that ends an episode returns its last observation; the next ``step`` ignores that
  env's action and resets it, returning the new episode's first observation and reset info
  with reward 0 and both flags false.
- ``SAME_STEP`` (stable-baselines3's convention; :class:`agents.rl.vec.NativeVecEnv` asks for
  it): an env whose episode ends is reset inside the same ``step``: the returned observation
  and top-level info values are its new episode's first, ``info["final_obs"]`` (an object
  array, ``None`` where no episode ended) holds the last observation and ``info["final_info"]``
  the last step's info, each with its ``_``-prefixed mask.
- ``DISABLED``: nothing is reset by ``step``; reset the ended envs with
  ``reset(options={"reset_mask": ended})``. Stepping an env whose episode ended raises.

The reset-only info keys (``scenario``, ``start``, ``goal``, ``max_episode_steps``, ...) appear
with a mask that is true for the envs that started an episode in that call;
``known_obstacles``, whose row count differs between scenarios, is an object array.

Kinematics: one robot per vector env (the ``kinematics`` kwarg, ``"holonomic"`` or
``"diff"``, as for the single env); per-env sources that would mix the two are refused. For
the diff robot the headings and turn rates are arrays too, and the free motion integrates them
as pymunk does (a sub-step moves and turns the robot with the previous velocities, then sets
``v * (cos, sin)`` of the new angle, with libm's cos and sin as pymunk's ``velocity_func``).

Per-env suites: ``scenario`` may be a list of ``num_envs`` sources (generator names or
scenarios), env ``i`` drawing every episode from its own: one batched vector env over a
mixture of suites (the training mixtures of :mod:`agents.rl.envs`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from iapf_gym import episode, kinematics
from iapf_gym.env import IAPFNavEnv, _checked_seed, reset_source, start_episode
from iapf_gym.noise import apply_sensor_noise, episode_key
from iapf_gym.rewards import zero_terms
from iapf_gym.scenario import Scenario
from iapf_gym.sensors import Lidar
from iapf_gym.world import World

PAD_CENTRE = 1e7  # [m] where unused circle slots sit: beyond every lidar range and clearance
MAX_NUM_ENVS = 1 << 20  # envs per vector env: far above what fits in memory, far below overflow
#: the obstacle arrays are cut back to what the current scenarios need when they hold more than
#: this many times as many circle slots (plus a few): one huge scenario does not slow every
#: later step of every env, and alternating sizes do not reallocate at every reset
SHRINK_FACTOR = 2
SHRINK_SLACK = 16
RAGGED_INFO_KEYS = ("known_obstacles",)  # reset info arrays whose shape varies by scenario
_VECTOR_OPTIONS = ("scenario", "reset_mask")


class IAPFNavVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """``num_envs`` IAPF-Nav envs as one :class:`gymnasium.vector.VectorEnv`.

    Made by ``gym.make_vec("IAPF-Nav-v0", num_envs=N, vectorization_mode="vector_entry_point")``
    (the registered ``vector_entry_point`` of every id), or directly.

    :param num_envs: the number of envs.
    :param max_episode_steps: an extra step limit on top of every scenario's own
        (``info["max_episode_steps"]``), as a ``TimeLimit`` around the single env would add;
        ``None``: the scenario's alone.
    :param lidar_backend: ``"auto"`` (numba when installed), ``"numba"`` or ``"numpy"``; every
        backend gives the same ranges, bit for bit.
    :param render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` returns one frame per env).
    :param autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default), ``SAME_STEP`` or
        ``DISABLED``, or its value as text (``"NextStep"``, ``"SameStep"``, ``"Disabled"``);
        see the module docstring.
    :param env_kwargs: every argument of :class:`iapf_gym.env.IAPFNavEnv` (``scenario``,
        ``n_beams``, ``max_range``, ``max_speed``, ``dt``, ``physics_dt``, ``reward_weights``,
        ``kinematics``, ``drive_limits``, ``max_accel``, ``sensor_noise``, ``actuation_noise``),
        checked by it. With noise, env ``i`` takes its episode keys from its own generator at
        the same points as the single env, so it still equals ``gym.make(id)`` seeded ``s + i``
        bit for bit. ``scenario`` may also be a list of ``num_envs`` sources, one per env.

    ``reset(seed=..., options=...)``: ``seed`` is ``None``, an int (env ``i`` gets ``seed +
    i``) or a list of ``num_envs`` ints or ``None``; ``options["scenario"]`` pins the scenario
    as in the single env, one source for every env or a list of ``num_envs`` (``None`` for an
    env left to its generator); ``options["reset_mask"]``, a bool array ``(num_envs,)``, resets
    only those envs. A reset that raises changes nothing.

    ``step(actions)``: ``actions`` of shape ``(num_envs, 2)``; a NaN or infinite entry, a
    complex or non-numeric array or another shape raises ``ValueError`` naming the env, and
    no env's state changes.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10,
                                          "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None,
                 lidar_backend: str = "auto", render_mode: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 **env_kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
                or not 1 <= num_envs <= MAX_NUM_ENVS:
            raise ValueError(f"num_envs: expected an integer in [1, {MAX_NUM_ENVS}], got "
                             f"{num_envs!r}")
        mode = _autoreset_mode(autoreset_mode)
        if max_episode_steps is not None and (
                isinstance(max_episode_steps, bool)
                or not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps: expected a positive integer or None, got "
                             f"{max_episode_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        sources = env_kwargs.get("scenario")
        per_env = isinstance(sources, (list, tuple))
        if per_env and len(sources) != num_envs:
            raise ValueError(f"scenario: expected one source or a list of num_envs={num_envs}, "
                             f"got a list of {len(sources)}")
        if per_env:  # the single env checks every argument, and each distinct source
            prototypes: dict[int, IAPFNavEnv] = {}
            for index, source in enumerate(sources):
                if id(source) not in prototypes:
                    try:
                        prototypes[id(source)] = IAPFNavEnv(**{**env_kwargs,
                                                                "scenario": source})
                    except ValueError as error:
                        raise ValueError(f"scenario[{index}]: {error}") from None
            envs = [prototypes[id(source)] for source in sources]
        else:
            envs = [IAPFNavEnv(**env_kwargs)] * int(num_envs)
        prototype = envs[0]
        for index, env in enumerate(envs):
            if env.world_config != prototype.world_config:
                raise ValueError(f"scenario[{index}]: expected the same robot in every env "
                                 f"({prototype.world_config.kinematics!r}), got "
                                 f"{env.world_config.kinematics!r}; mixed kinematics are not "
                                 f"supported, pass kinematics= to choose one")
        self._kinematics_explicit = prototype._kinematics_explicit
        self._sensor_setting = prototype._sensor_setting
        self._actuation_setting = prototype._actuation_setting
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.render_mode = render_mode
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.world_config = prototype.world_config
        self.reward_weights = prototype.reward_weights
        # each env's scenario source: a generator name, or a fixed scenario
        self._generators: list[str | None] = [env._generator for env in envs]
        self._fixed_scenarios: list[Scenario | None] = [env._fixed_scenario for env in envs]
        self.lidar = Lidar(prototype.lidar.config, backend=lidar_backend)
        self.single_observation_space = prototype.observation_space
        self.single_action_space = prototype.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

        n = self.num_envs
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._rng_seeds: list[int | None] = [None] * n
        self._worlds: list[World | None] = [None] * n
        self._scenarios: list[Scenario | None] = [None] * n
        self._started = np.zeros(n, dtype=bool)
        self._ended = np.zeros(n, dtype=bool)  # episode over, not reset yet (NEXT_STEP, DISABLED)
        # robot and episode state
        self._position = np.zeros((n, 2))
        self._velocity = np.zeros((n, 2))
        self._command = np.zeros((n, 2))  # the previous step's command [m/s], diff: (v, w)
        self._heading = np.zeros(n)  # the diff robot's body angles [rad], unwrapped
        self._turn = np.zeros(n)  # and angular velocities [rad/s]
        self._cos = np.ones(n)  # math.cos and math.sin of the headings (kept with them)
        self._sin = np.zeros(n)
        self._distance = np.zeros(n)
        self._clearance_bound = np.full(n, -math.inf)
        self._clearance_exact = np.zeros(n, dtype=bool)
        self._time = np.zeros(n)
        self._collided = np.zeros(n, dtype=bool)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._limit = np.ones(n, dtype=np.int64)
        # per-episode constants
        self._goal = np.zeros((n, 2))
        self._size = np.ones((n, 2))
        self._robot_radius = np.zeros(n)
        self._goal_tolerance = np.zeros(n)
        self._obstacle_speed = np.zeros(n)
        self._plain = np.zeros(n, dtype=bool)  # free motion may be integrated here (no crowd)
        self._synced = np.zeros(n, dtype=bool)  # whether the World holds the arrays' state
        # obstacles: moving ones in the first slots (centres updated in place), then static
        self._circles = np.zeros((n, 0, 3))
        self._moving_slots = 0
        self._moving_mask = np.zeros((n, 0), dtype=bool)
        self._moving_velocity = np.zeros((n, 0, 2))
        self._n_moving = np.zeros(n, dtype=np.int64)  # circles each env's scenario needs
        self._n_static = np.zeros(n, dtype=np.int64)
        self._observations = np.zeros((n, *self.single_observation_space.shape), np.float32)
        self._ranges = np.zeros((n, self.lidar.config.n_beams))  # what the robots see
        # the exact scans, for evaluation code only (never in info or the observations)
        self._true_ranges = np.zeros((n, self.lidar.config.n_beams))
        # each episode's noise: an index into the tables of distinct models (0: none, exact),
        # so that the batch finds its groups with array operations, and its key
        self._sensor_table: list[Any] = [None]
        self._actuation_table: list[Any] = [None]
        self._sensor_ids = np.zeros(n, dtype=np.int64)
        self._actuation_ids = np.zeros(n, dtype=np.int64)
        self._sensor_common = 0  # the id every env shares (0: none has noise), -1: they differ
        self._actuation_common = 0
        self._noise_keys = np.zeros(n, dtype=np.uint64)
        self._slot_counts = np.zeros(0, dtype=np.int64)
        self._renderers: list[Any] = [None] * n

    # -- views -------------------------------------------------------------------------------
    @property
    def scenarios(self) -> list[Scenario]:
        """The current episode's scenario of every env."""
        self._require_started()
        return list(self._scenarios)  # type: ignore[arg-type]

    @property
    def np_random_seeds(self) -> list[int | None]:
        """The seed each env's generator was last seeded with (``None``: from entropy)."""
        return list(self._rng_seeds)

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Steps taken in every env's current episode, (num_envs,)."""
        return self._elapsed.copy()

    @property
    def episode_step_limits(self) -> np.ndarray:
        """Every env's step limit for its current episode, (num_envs,)."""
        return self._limit.copy()

    @property
    def positions(self) -> np.ndarray:
        """Robot centres [m], (num_envs, 2)."""
        return self._position.copy()

    def ground_truth_obstacles(self, index: int) -> np.ndarray:
        """Env ``index``'s obstacles now, (M, 3) x, y, radius: static, then moving.

        For evaluation and rendering only, as :meth:`IAPFNavEnv.ground_truth_obstacles`.
        """
        self._require_started()
        index = self._env_index(index)
        moving = self._circles[index, :self._moving_slots][self._moving_mask[index]]
        world = self._worlds[index]
        assert world is not None  # started
        static = world._static
        return np.concatenate((static, moving)) if len(moving) else static.copy()

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: Mapping[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = self._reset_seeds(seed)
        options = {} if options is None else options
        if not isinstance(options, Mapping):
            raise ValueError(f"options: expected a dict or None, got {type(options).__name__}")
        unknown = set(options) - set(_VECTOR_OPTIONS)
        if unknown:
            raise ValueError(f"options: unknown key(s) {sorted(unknown)}; allowed: "
                             f"{list(_VECTOR_OPTIONS)}")
        mask = self._reset_mask(options.get("reset_mask"))
        indices = np.flatnonzero(mask)
        pins = self._pins(options.get("scenario"))
        # validate everything before touching any state: a rejected reset changes nothing
        sources: dict[int, tuple[str | None, Scenario | None, World | None]] = {}
        for index in indices:
            single_options = None if pins[index] is None else {"scenario": pins[index]}
            try:
                sources[int(index)] = reset_source(single_options, self._generators[index],
                                                   self._fixed_scenarios[index],
                                                   self.world_config,
                                                   self._kinematics_explicit)
            except ValueError as error:
                raise type(error)(f"env {index}: {error}") from None
        if seed is not None:
            VectorEnv.reset(self, seed=seed if isinstance(seed, int) else None)
        for index, (generator, scenario, world) in sources.items():
            if seeds[index] is not None:
                self._rngs[index], self._rng_seeds[index] = seeding.np_random(seeds[index])
            self._start(index, generator, scenario, world)
        self._started |= mask
        self._ended &= ~mask
        self._fit_obstacle_arrays()
        observations = self._observe(indices)
        infos = self._start_infos(indices, {})
        return observations.copy(), infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                 dict[str, Any]]:
        self._require_started(every=True)
        commands = self._velocity_commands(actions)  # checked before any state changes
        mode = self.autoreset_mode
        resetting = None
        if self._ended.any():
            if mode is AutoresetMode.DISABLED:
                raise RuntimeError(f"step: expected the envs whose episode ended to be reset "
                                   f"first (autoreset DISABLED), got envs "
                                   f"{np.flatnonzero(self._ended).tolist()} ended; call "
                                   f"reset(options={{'reset_mask': ...}})")
            resetting = np.flatnonzero(self._ended)  # NEXT_STEP: these reset, their actions
            for index in resetting:                  # ignored
                self._start(int(index), self._generators[index], self._fixed_scenarios[index],
                            None)
            self._fit_obstacle_arrays()
            self._ended[:] = False
        if self._actuation_common:
            commands = self._actuated(commands)
        distance_before = self._distance
        active = None
        if resetting is not None:
            active = np.ones(self.num_envs, dtype=bool)
            active[resetting] = False
        self._advance(commands, active)
        if active is None:
            self._elapsed += 1
        else:
            self._elapsed[active] += 1
        position, goal = self._position, self._goal
        distance = episode.goal_distance(position[:, 0], position[:, 1], goal[:, 0], goal[:, 1])
        reached, terminated = episode.outcome(distance, self._goal_tolerance, self._collided)
        terms = episode.reward_terms(self.reward_weights, distance_before - distance, reached,
                                     self._collided)
        rewards = episode.total_reward(terms)
        truncated = episode.truncation(self._elapsed, self._limit)
        self._distance = distance
        observations = self._observe(None)
        infos = _with_masks({**episode.step_info(
            self._position.copy(), self._velocity.copy(), distance.copy(), reached,
            self._collided.copy(), terms), **self._robot_info(slice(None))}, self.num_envs)
        if resetting is not None:  # a reset env's step is its reset: reward 0, no flags
            rewards[resetting] = 0.0
            terminated[resetting] = False
            truncated[resetting] = False
            infos = self._start_infos(resetting, infos)
        done = terminated | truncated
        if mode is not AutoresetMode.SAME_STEP:
            self._ended = done.copy()
        elif done.any():
            ended = np.flatnonzero(done)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for index in ended:
                final_obs[index] = observations[index].copy()
            final_info = _masked(infos, done)
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            infos["final_info"], infos["_final_info"] = final_info, done.copy()
            for index in ended:
                self._start(int(index), self._generators[index], self._fixed_scenarios[index],
                            None)
            self._fit_obstacle_arrays()
            observations = self._observe(ended)
            infos = self._start_infos(ended, infos)
        return observations.copy(), rewards, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One ``rgb_array`` frame per env (the trajectory drawn is the robot's position)."""
        if self.render_mode is None:
            from gymnasium import logger

            logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        self._require_started()
        from iapf_gym.rendering import Renderer

        frames = []
        for index in range(self.num_envs):
            if self._renderers[index] is None:
                self._renderers[index] = Renderer(self.render_mode,
                                                  fps=self.metadata["render_fps"])
            scenario = self._scenarios[index]
            assert scenario is not None  # started
            angles = self.lidar.angles
            if self.world_config.diff:
                angles = angles + self._heading[index]
            frames.append(self._renderers[index].draw(
                scenario=scenario, obstacles=self.ground_truth_obstacles(index),
                position=self._position[index].copy(), lidar_ranges=self._ranges[index].copy(),
                lidar_angles=angles, trajectory=self._position[index:index + 1].copy()))
        return tuple(frames)

    def close_extras(self, **kwargs: Any) -> None:
        for renderer in self._renderers:
            if renderer is not None:
                renderer.close()
        self._renderers = [None] * self.num_envs

    def __getstate__(self) -> dict[str, Any]:
        for index in np.flatnonzero(self._started & ~self._synced):
            self._push(int(index))  # the worlds pickle their own pymunk state
        state = self.__dict__.copy()
        state["_renderers"] = [None] * self.num_envs
        return state

    # -- reset -------------------------------------------------------------------------------
    def _reset_seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            first = _checked_seed(seed)
            assert first is not None
            return [first + index for index in range(self.num_envs)]
        if isinstance(seed, (str, bytes)) or not isinstance(seed, (Sequence, np.ndarray)):
            raise ValueError(f"seed: expected None, an int or a list of {self.num_envs} ints, "
                             f"got {type(seed).__name__} {seed!r}")
        if len(seed) != self.num_envs:
            raise ValueError(f"seed: expected a list of num_envs={self.num_envs} seeds, got "
                             f"{len(seed)}")
        seeds = []
        for index, value in enumerate(seed):
            seeds.append(_checked_seed(value, f"seed[{index}]"))
        return seeds

    def _reset_mask(self, mask: Any) -> np.ndarray:
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ \
                or mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask']: expected a bool array of shape "
                             f"({self.num_envs},), got {mask!r}")
        if not mask.any():
            raise ValueError("options['reset_mask']: expected at least one true entry, got none")
        if not (self._started | mask).all():
            raise ValueError(f"options['reset_mask']: expected every env to have started, got "
                             f"envs {np.flatnonzero(~(self._started | mask)).tolist()} never "
                             f"reset")
        return mask.copy()

    def _pins(self, pinned: Any) -> list[Any]:
        """One scenario source (or None) per env from ``options["scenario"]``."""
        if isinstance(pinned, (list, tuple)):
            if len(pinned) != self.num_envs:
                raise ValueError(f"options['scenario']: expected one source or a list of "
                                 f"num_envs={self.num_envs}, got a list of {len(pinned)}")
            return list(pinned)
        return [pinned] * self.num_envs

    def _start(self, index: int, generator: str | None, scenario: Scenario | None,
               world: World | None) -> None:
        """Begin env ``index``'s next episode (its arrays from its new World)."""
        if self._rngs[index] is None:
            self._rngs[index], self._rng_seeds[index] = seeding.np_random(None)
        rng = self._rngs[index]
        assert rng is not None
        scenario, world = start_episode(generator, scenario, world, rng, self.world_config)
        self._scenarios[index], self._worlds[index] = scenario, world
        sensor, actuation = episode.noise_models(scenario, self._sensor_setting,
                                                 self._actuation_setting)
        self._sensor_ids[index] = _table_index(self._sensor_table, sensor)
        self._actuation_ids[index] = _table_index(self._actuation_table, actuation)
        self._sensor_common = _common(self._sensor_ids)
        self._actuation_common = _common(self._actuation_ids)
        if sensor is not None or actuation is not None:  # as the single env, after the draws
            self._noise_keys[index] = episode_key(rng)
        moving = [o for o in scenario.obstacles if o.moving]
        static = world._static
        self._reserve(len(moving), len(static))
        self._n_moving[index], self._n_static[index] = len(moving), len(static)
        slots = self._moving_slots
        circles = self._circles[index]
        circles[:, 0:2] = PAD_CENTRE
        circles[:, 2] = 0.0
        circles[slots:slots + len(static)] = static
        self._moving_mask[index] = False
        self._moving_mask[index, :len(moving)] = True
        self._moving_velocity[index] = 0.0
        circles[:len(moving), 2] = world._moving_radii
        self._pull(index)  # positions, velocities and the physics' bookkeeping
        self._elapsed[index] = 0
        limit = episode.step_limit(scenario, self.world_config)
        if self.max_episode_steps is not None:
            limit = min(limit, self.max_episode_steps)
        self._limit[index] = limit
        self._goal[index] = scenario.goal
        self._size[index] = scenario.size
        self._robot_radius[index] = scenario.robot_radius
        self._goal_tolerance[index] = scenario.goal_tolerance
        self._obstacle_speed[index] = world._max_obstacle_speed
        self._plain[index] = world._crowd is None
        self._synced[index] = True
        self._distance[index] = episode.goal_distance(*self._position[index],
                                                      *self._goal[index])

    def _reserve(self, moving: int, static: int) -> None:
        """Grow the obstacle arrays to hold ``moving`` + ``static`` circles per env."""
        slots = self._moving_slots
        total = self._circles.shape[1]
        new_slots = max(slots, moving)
        new_total = new_slots + max(total - slots, static)
        if new_slots == slots and new_total == total:
            return
        n = self.num_envs
        circles = np.zeros((n, new_total, 3))
        circles[:, :, 0:2] = PAD_CENTRE
        circles[:, :slots] = self._circles[:, :slots]
        circles[:, new_slots:new_slots + total - slots] = self._circles[:, slots:]
        mask = np.zeros((n, new_slots), dtype=bool)
        mask[:, :slots] = self._moving_mask
        velocity = np.zeros((n, new_slots, 2))
        velocity[:, :slots] = self._moving_velocity
        self._circles, self._moving_mask, self._moving_velocity = circles, mask, velocity
        self._moving_slots = new_slots

    def _fit_obstacle_arrays(self) -> None:
        """Cut the obstacle arrays back to the circles the current scenarios need, when they
        hold more than :data:`SHRINK_FACTOR` times that (see there); every value is kept."""
        moving = int(self._n_moving.max(initial=0))  # envs never started need none
        static = int(self._n_static.max(initial=0))
        slots, total = self._moving_slots, self._circles.shape[1]
        if total <= SHRINK_FACTOR * (moving + static) + SHRINK_SLACK:
            return
        keep = np.r_[0:moving, slots:slots + static]
        self._circles = np.ascontiguousarray(self._circles[:, keep])
        self._moving_mask = np.ascontiguousarray(self._moving_mask[:, :moving])
        self._moving_velocity = np.ascontiguousarray(self._moving_velocity[:, :moving])
        self._moving_slots = moving

    def _start_infos(self, indices: np.ndarray, infos: dict[str, Any]) -> dict[str, Any]:
        """``infos`` with the first-step values and the reset-only keys of envs ``indices``."""
        n = self.num_envs
        first = _with_masks({**episode.step_info(
            self._position[indices].copy(), self._velocity[indices].copy(),
            self._distance[indices].copy(), np.zeros(len(indices), dtype=bool),
            np.zeros(len(indices), dtype=bool),
            {name: np.full(len(indices), value) for name, value in zero_terms().items()}),
            **self._robot_info(indices)}, len(indices))
        _scatter(infos, first, indices, n)
        constants: dict[str, list[Any]] = {}
        for index in indices:
            scenario = self._scenarios[index]
            assert scenario is not None
            values = episode.reset_info(scenario, self.lidar, self.world_config,
                                        int(self._limit[index]),
                                        self._sensor_table[self._sensor_ids[index]],
                                        self._actuation_table[self._actuation_ids[index]])
            for key, value in values.items():
                constants.setdefault(key, []).append(value)
        mask = np.zeros(n, dtype=bool)
        mask[indices] = True
        for key, values in constants.items():
            if all(isinstance(value, dict) for value in values):  # as SyncVectorEnv: a dict
                # of batched values (dicts mixed with None, the noise, are an object array)
                nested: dict[str, Any] = {}
                for name in values[0]:
                    nested[name] = _batch(name, [value[name] for value in values], indices, n)
                    nested[f"_{name}"] = mask.copy()
                infos[key] = nested
            else:
                infos[key] = _batch(key, values, indices, n)
            infos[f"_{key}"] = mask.copy()
        return infos

    def _robot_info(self, rows: slice | np.ndarray) -> dict[str, Any]:
        """The robot's extra per-step info of envs ``rows``: the diff robot's heading and
        applied (v, w), the holonomic robot's applied command when ``max_accel`` is set."""
        config = self.world_config
        if config.diff:
            return episode.diff_info(self._heading[rows].copy(),
                                     (self._command[rows, 0], self._command[rows, 1]))
        if config.max_accel is not None:
            return {"applied_command": self._command[rows].copy()}
        return {}

    # -- step --------------------------------------------------------------------------------
    def _velocity_commands(self, actions: Any) -> np.ndarray:
        """Check ``actions`` (num_envs, 2) and map them to velocity commands [m/s]."""
        if isinstance(actions, np.ma.MaskedArray):
            raise ValueError("actions: expected a plain array, got a numpy masked array (its "
                             "mask would be ignored)")
        try:
            array = np.asarray(actions)
        except (TypeError, ValueError):
            raise ValueError(f"actions: expected {self.num_envs} x 2 numbers, got "
                             f"{actions!r}") from None
        if array.shape != (self.num_envs, 2):
            raise ValueError(f"actions: expected shape ({self.num_envs}, 2), got {array.shape}")
        if array.dtype.kind not in "fiu":  # complex would lose its imaginary part silently
            raise ValueError(f"actions: expected real numbers, got dtype {array.dtype}")
        array = array.astype(np.float64)
        finite = np.isfinite(array).all(axis=1)
        if not finite.all():
            index = int(np.flatnonzero(~finite)[0])
            raise ValueError(f"actions[{index}] (env {index}): expected finite numbers, got "
                             f"{array[index].tolist()}")
        config = self.world_config
        previous = self._command
        if config.drive_limits is not None:
            v, w = kinematics.diff_applied(array[:, 0], array[:, 1], previous[:, 0],
                                           previous[:, 1], config.drive_limits,
                                           config.control_dt)
            return np.column_stack((v, w))
        x, y = episode.velocity_command(array[:, 0], array[:, 1], config.max_speed)
        if config.max_accel is not None:
            x, y = kinematics.accel_limit(x, y, previous[:, 0], previous[:, 1],
                                          config.max_accel * config.control_dt)
        return np.column_stack((x, y))

    def _advance(self, commands: np.ndarray, active: np.ndarray | None = None) -> None:
        """One control step of physics for every env (see the module docstring), or for the
        envs of the bool mask ``active`` (the others stay as they are)."""
        config = self.world_config
        previous = self._command
        if config.diff:
            robot_speed = np.maximum(np.abs(previous[:, 0]), np.abs(commands[:, 0]))
        else:
            robot_speed = np.maximum(np.hypot(previous[:, 0], previous[:, 1]),
                                     np.hypot(commands[:, 0], commands[:, 1]))
        reach = (robot_speed + self._obstacle_speed) * config.control_dt
        needed = reach + config.max_overlap
        plain = self._plain if active is None else self._plain & active
        recompute = plain & (self._clearance_bound <= needed) & ~self._clearance_exact
        if recompute.any():
            rows = np.flatnonzero(recompute)
            self._clearance_bound[rows] = self._clearances(rows)
        free = plain & (self._clearance_bound > needed)
        if free.all():
            self._free_motion(slice(None), commands, reach)
        else:
            rows = np.flatnonzero(free)
            if len(rows):
                self._free_motion(rows, commands[rows], reach[rows])
            stepped = ~free if active is None else ~free & active
            for index in np.flatnonzero(stepped):
                self._world_step(int(index), commands[index])

    def _free_motion(self, rows: slice | np.ndarray, commands: np.ndarray, reach: np.ndarray
                     ) -> None:
        """:meth:`World.step` where nothing is reachable: pymunk's two sub-steps, batched."""
        config = self.world_config
        delay, rest = config.physics_dt, config.control_dt - config.physics_dt
        # the first sub-step still moves at the previous velocity; the command then takes over
        if config.diff:
            self._free_turn(rows, commands, delay, rest)
        else:
            self._position[rows] = self._position[rows] + self._velocity[rows] * delay
            self._position[rows] = self._position[rows] + commands * rest
            self._velocity[rows] = commands
        self._command[rows] = commands
        if self._moving_slots:
            centres = self._circles[rows, :self._moving_slots, 0:2]
            velocity = self._moving_velocity[rows]
            mask = self._moving_mask[rows]
            radii = self._circles[rows, :self._moving_slots, 2]
            sizes = self._size[rows]
            for dt in (delay, rest):
                centres = centres + velocity * dt
                centres, velocity = _reflect(centres, velocity, radii, sizes, mask)
            self._circles[rows, :self._moving_slots, 0:2] = centres
            self._moving_velocity[rows] = velocity
        self._clearance_bound[rows] -= reach
        self._clearance_exact[rows] = False
        self._time[rows] += config.control_dt
        self._synced[rows] = False

    def _free_turn(self, rows: slice | np.ndarray, commands: np.ndarray, delay: float,
                   rest: float) -> None:
        """The diff robot's free motion: per sub-step, Chipmunk's ``p += v * dt`` and ``a += w
        * dt`` with the previous velocities, then ``velocity_func``'s ``v = speed * (cos a,
        sin a)`` and ``w = turn rate``."""
        speed, turn_rate = commands[:, 0], commands[:, 1]
        position = self._position[rows] + self._velocity[rows] * delay
        heading = self._heading[rows] + self._turn[rows] * delay
        cos, sin = kinematics.cos_sin(heading)
        position[:, 0] += speed * cos * rest  # p + v * dt, each component, as pymunk
        position[:, 1] += speed * sin * rest
        heading = heading + turn_rate * rest
        cos, sin = kinematics.cos_sin(heading)
        self._position[rows] = position
        self._velocity[rows, 0] = speed * cos
        self._velocity[rows, 1] = speed * sin
        self._heading[rows], self._turn[rows] = heading, turn_rate
        self._cos[rows], self._sin[rows] = cos, sin

    def _world_step(self, index: int, command: np.ndarray) -> None:
        """Env ``index``'s control step by its World (pymunk), its state read back."""
        if not self._synced[index]:
            self._push(index)
        world = self._worlds[index]
        assert world is not None
        world.step(command)
        self._pull(index)

    def _push(self, index: int) -> None:
        """Write env ``index``'s array state into its World's pymunk bodies."""
        world = self._worlds[index]
        assert world is not None
        world._robot.position = (float(self._position[index, 0]), float(self._position[index, 1]))
        world._robot.velocity = (float(self._velocity[index, 0]), float(self._velocity[index, 1]))
        world._command = (float(self._command[index, 0]), float(self._command[index, 1]))
        if self.world_config.diff:
            world._robot.angle = float(self._heading[index])
            world._robot.angular_velocity = float(self._turn[index])
        centres = self._circles[index, :self._moving_slots, 0:2]
        for slot, body in enumerate(world._moving_bodies):
            body.position = (float(centres[slot, 0]), float(centres[slot, 1]))
            body.velocity = (float(self._moving_velocity[index, slot, 0]),
                             float(self._moving_velocity[index, slot, 1]))
        world._clearance_bound = float(self._clearance_bound[index])
        world._clearance_exact = bool(self._clearance_exact[index])
        world.time = float(self._time[index])
        world.collided = bool(self._collided[index])
        self._synced[index] = True

    def _pull(self, index: int) -> None:
        """Read env ``index``'s state back from its World."""
        world = self._worlds[index]
        assert world is not None
        self._position[index] = world.position
        self._velocity[index] = world.velocity
        self._command[index] = world._command
        if self.world_config.diff:
            heading = world._robot.angle
            self._heading[index] = heading
            self._turn[index] = world._robot.angular_velocity
            self._cos[index], self._sin[index] = math.cos(heading), math.sin(heading)
        for slot, body in enumerate(world._moving_bodies):
            self._circles[index, slot, 0:2] = tuple(body.position)
            self._moving_velocity[index, slot] = tuple(body.velocity)
        self._clearance_bound[index] = world._clearance_bound
        self._clearance_exact[index] = world._clearance_exact
        self._time[index] = world.time
        self._collided[index] = world.collided

    def _clearances(self, rows: np.ndarray) -> np.ndarray:
        """:meth:`World.clearance` of envs ``rows``: robot surface to the nearest surface [m]."""
        position = self._position[rows]
        size = self._size[rows]
        wall = np.minimum(np.minimum(position[:, 0], size[:, 0] - position[:, 0]),
                          np.minimum(position[:, 1], size[:, 1] - position[:, 1]))
        circles = self._circles[rows]
        if circles.shape[1]:
            offset_x = circles[:, :, 0] - position[:, 0:1]
            offset_y = circles[:, :, 1] - position[:, 1:2]
            gaps = np.sqrt(offset_x * offset_x + offset_y * offset_y) - circles[:, :, 2]
            wall = np.minimum(wall, gaps.min(axis=1))
        return wall - self._robot_radius[rows]

    def _observe(self, indices: np.ndarray | None) -> np.ndarray:
        """Scan and build the observations of envs ``indices`` (all for None)."""
        limits = self.world_config.drive_limits
        rows = slice(None) if indices is None else indices
        rotations = None
        if limits is not None:
            rotations = np.column_stack((self._cos[rows], self._sin[rows]))
        if indices is None:  # every env: write straight into the buffers
            position, goal, size = self._position, self._goal, self._size
            velocity, out = self._velocity, self._observations
            ranges = self.lidar.scan_batch(position, self._circles, self._counts(), size,
                                           out=self._true_ranges, rotations=rotations)
            ranges = self._sensed(ranges, None)
            if ranges is not self._ranges:
                np.copyto(self._ranges, ranges)
        else:
            position, goal, size = (self._position[indices], self._goal[indices],
                                    self._size[indices])
            velocity = self._velocity[indices]
            out = np.empty((len(indices), self._observations.shape[1]), dtype=np.float32)
            ranges = self.lidar.scan_batch(position, self._circles[indices],
                                           self._counts()[indices], size, rotations=rotations)
            self._true_ranges[indices] = ranges
            ranges = self._sensed(ranges, indices)
            self._ranges[indices] = ranges
        offset = (goal[:, 0] - position[:, 0], goal[:, 1] - position[:, 1])
        if limits is not None:
            assert rotations is not None
            command = self._command[rows]
            episode.write_diff_observation(
                out, offset, (rotations[:, 0], rotations[:, 1]), (command[:, 0], command[:, 1]),
                ranges, (size[:, 0], size[:, 1]), limits, self.lidar.max_range)
        else:
            episode.write_observation(
                out, offset, (velocity[:, 0], velocity[:, 1]), ranges, (size[:, 0], size[:, 1]),
                self.world_config.max_speed, self.lidar.max_range)
        if indices is not None:
            self._observations[indices] = out
        return self._observations

    def _sensed(self, ranges: np.ndarray, indices: np.ndarray | None) -> np.ndarray:
        """The ranges the robots of ``indices`` (all for None) read: ``ranges`` itself where
        no episode has sensor noise, else the noisy ranges (written straight into
        ``_ranges`` when every env shares one model), each env's rows by its own model, key
        and step (row by row the single env's numbers, whatever the batch)."""
        max_range = self.lidar.max_range
        if indices is None and self._sensor_common >= 0:  # one model (or none) for all
            if not self._sensor_common:
                return ranges
            return apply_sensor_noise(ranges, self._sensor_table[self._sensor_common],
                                      self._noise_keys, self._elapsed, max_range,
                                      out=self._ranges)
        ids = self._sensor_ids if indices is None else self._sensor_ids[indices]
        if not ids.any():
            return ranges
        keys = self._noise_keys if indices is None else self._noise_keys[indices]
        steps = self._elapsed if indices is None else self._elapsed[indices]
        out = ranges.copy()
        for model_id in np.unique(ids[ids > 0]):
            rows = np.flatnonzero(ids == model_id)
            out[rows] = apply_sensor_noise(ranges[rows], self._sensor_table[model_id],
                                           keys[rows], steps[rows], max_range)
        return out

    def _actuated(self, commands: np.ndarray) -> np.ndarray:
        """The commands the robots get: each env's through its actuation noise (step index:
        its elapsed steps), the others' unchanged (see :func:`iapf_gym.episode.actuate`)."""
        if self._actuation_common > 0:  # one model for the batch: one call
            return episode.actuate(commands, self._actuation_table[self._actuation_common],
                                   self._noise_keys, self._elapsed, self.world_config)
        ids = self._actuation_ids
        out = commands.copy()
        for model_id in np.unique(ids[ids > 0]):
            rows = np.flatnonzero(ids == model_id)
            out[rows] = episode.actuate(commands[rows], self._actuation_table[model_id],
                                        self._noise_keys[rows], self._elapsed[rows],
                                        self.world_config)
        return out

    def _counts(self) -> np.ndarray:
        """Circle slots per env for the lidar: all of them (unused ones are padded far away)."""
        if len(self._slot_counts) != self.num_envs or (
                self.num_envs and self._slot_counts[0] != self._circles.shape[1]):
            self._slot_counts = np.full(self.num_envs, self._circles.shape[1], dtype=np.int64)
        return self._slot_counts

    # -- helpers -----------------------------------------------------------------------------
    def _require_started(self, every: bool = False) -> None:
        if self.closed:
            raise RuntimeError("the vector env is closed: make a new one")
        if not self._started.any() or (every and not self._started.all()):
            raise RuntimeError("no episode yet: call reset() before step() or render()")

    def _env_index(self, index: Any) -> int:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not (
                0 <= index < self.num_envs):
            raise ValueError(f"index: expected an env index in [0, {self.num_envs - 1}], got "
                             f"{index!r}")
        return int(index)


def _common(ids: np.ndarray) -> int:
    """The id every env has, or -1 when they differ."""
    first = int(ids[0])
    return first if (ids == first).all() else -1


def _table_index(table: list[Any], model: Any) -> int:
    """The index of ``model`` in ``table`` (0: None), appended when new."""
    for index, known in enumerate(table):
        if known == model:
            return index
    table.append(model)
    return len(table) - 1


def _autoreset_mode(mode: Any) -> AutoresetMode:
    """``mode`` as an :class:`AutoresetMode` (the enum or its value, ``"NextStep"``, ...)."""
    if isinstance(mode, AutoresetMode):
        return mode
    try:
        return AutoresetMode(mode)
    except ValueError:
        raise ValueError(f"autoreset_mode: expected one of "
                         f"{[m.value for m in AutoresetMode]} (or AutoresetMode), got "
                         f"{mode!r}") from None


def _reflect(centres: np.ndarray, velocity: np.ndarray, radii: np.ndarray, sizes: np.ndarray,
             mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`World._reflect_moving` for (R, K) movers: mirror the ones past a wall inside."""
    for axis in (0, 1):
        low = radii
        high = sizes[:, axis:axis + 1] - radii
        coordinate = centres[:, :, axis]
        below = (coordinate < low) & mask
        above = (coordinate > high) & mask
        if below.any() or above.any():
            centres = centres.copy()
            velocity = velocity.copy()
            centres[:, :, axis] = np.where(below, 2 * low - coordinate,
                                           np.where(above, 2 * high - coordinate, coordinate))
            velocity[:, :, axis] = np.where(below | above, -velocity[:, :, axis],
                                            velocity[:, :, axis])
    return centres, velocity


def _with_masks(info: dict[str, Any], n: int) -> dict[str, Any]:
    """Batched info values with an all-true ``_key`` mask beside each (nested dicts too)."""
    out: dict[str, Any] = {}
    every = np.ones(n, dtype=bool)
    for key, value in info.items():
        out[key] = _with_masks(value, n) if isinstance(value, dict) else value
        out[f"_{key}"] = every.copy()
    return out


def _masked(info: Mapping[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """A copy of the batched ``info`` holding only the envs of ``mask`` (zeros elsewhere)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            out[key] = _masked(value, mask)
        else:
            array = np.zeros_like(value)
            array[mask] = value[mask]
            out[key] = array
        out[f"_{key}"] = mask.copy()
    return out


def _scatter(infos: dict[str, Any], values: Mapping[str, Any], indices: np.ndarray,
             n: int) -> None:
    """Write batched ``values`` of envs ``indices`` into ``infos`` (created if missing)."""
    for key, value in values.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            target = infos.setdefault(key, {})
            _scatter(target, value, indices, n)
        else:
            if key not in infos:
                infos[key] = np.zeros((n, *value.shape[1:]), dtype=value.dtype)
            infos[key][indices] = value
        mask = infos.setdefault(f"_{key}", np.zeros(n, dtype=bool))
        mask[indices] = True


def _batch(key: str, values: list[Any], indices: np.ndarray, n: int) -> np.ndarray:
    """Per-env reset values as one array over envs, as ``SyncVectorEnv`` lays them out."""
    first = values[0]
    if key in RAGGED_INFO_KEYS or not isinstance(
            first, (bool, int, float, np.number, np.ndarray)):
        array = np.full(n, None, dtype=object)
        for index, value in zip(indices, values, strict=True):
            array[index] = value
        return array
    if isinstance(first, np.ndarray):
        array = np.zeros((n, *first.shape), dtype=first.dtype)
    else:
        array = np.zeros(n, dtype=type(first))
    array[indices] = values
    return array
