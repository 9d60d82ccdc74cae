"""The evaluation harness: every policy, measured by the same code on the same seeds.

An *episode* is one (policy, suite, seed). The suite is where its scenario comes from:

* a registered env id (``IAPF-Nav-v0``, ``IAPF-Nav-Trap-v0``, ...): the env's own generator,
  seeded by ``env.reset(seed=seed)``;
* a generator name (``paper``, ``trap``, ``unknown``, ``dynamic``): the same through
  ``IAPF-Nav-v0``;
* a scenario JSON file: that fixed scenario, pinned with ``reset(options={"scenario": ...})``
  (the seed then only seeds the env).

The loop is the one :mod:`agents.planners.policy` documents: ``policy.reset(info)`` after
``env.reset``, then ``policy.predict(observation, deterministic=True)`` until the episode
ends. A fresh policy object serves every episode, so nothing carries over between episodes and
the results do not depend on how episodes are spread over workers.

Each episode gives one :class:`EpisodeRecord`, whose JSON form has exactly these keys:

==========================  =====================================================================
``policy``                  the policy spec, e.g. ``"iapf"`` or ``"ppo:models/ppo.zip"``
``scenario``                the scenario's ``name``
``seed``                    the seed passed to ``env.reset``
``success``                 the robot reached the goal (``info["is_success"]``)
``collision``               it touched an obstacle or a wall
``timeout``                 neither, when the time limit ran out (stalls and clean stops too)
``steps``                   control steps taken
``path_length``             length of the robot's trajectory [m]
``reference_length``        the shortest collision-free path among all static obstacles, known
                            or not [m] (:mod:`agents.evaluation.reference`); ``null`` if unreachable
``time_s``                  simulated time, ``steps * dt`` [s]
``min_clearance``           smallest gap to any obstacle (moving ones included) or wall over the
                            trajectory [m]; negative on a collision
                            (:mod:`agents.evaluation.metrics`)
``compute_ms_per_step``     the policy's wall time (``reset`` hook plus every ``predict``) over
                            ``steps`` [ms]; the only field that varies from run to run (for a
                            learned policy run in a batch, its share of the batch's time:
                            :mod:`agents.evaluation.batched`)
``difficulty``              the scenario's difficulty metrics, :func:`iapf_gym.difficulty` (a
                            dict: ``tortuosity``, ``narrowest_passage``, ``obstacle_density``,
                            ``unknown_blocked_share``, ``mover_density``, ...; its path keys
                            ``null`` when the goal is unreachable), computed once per scenario
                            and process (:func:`scenario_difficulty`)
``social``                  for a scenario with movers, the social metrics of
                            :func:`agents.evaluation.social.social_metrics` against the movers'
                            ground truth (a dict of finite numbers: ``min_distance``,
                            ``discomfort_share``, ``intimate_share``, ``personal_share``,
                            ``min_ttc_s``, ``path_irregularity``); ``null`` without movers
``barn_score``              the BARN score, :func:`agents.evaluation.social.barn_score`: success x
                            optimal time / clip(``time_s``, 2x, 8x optimal time), the optimal
                            time being ``reference_length`` over the robot's top speed; in
                            [0, 0.5], 0 on a failure
==========================  =====================================================================

Records written before these two keys existed (issue 21) read back with ``social`` ``None``
and ``barn_score`` NaN (unknown).

:func:`summarize` aggregates records per policy and scenario: success, collision and timeout
rates with 95% Wilson intervals, and means of the other measures (see :class:`Summary`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import time
import zipfile
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import iapf_gym
from agents.evaluation.metrics import min_clearance, path_length, smoothness
from agents.evaluation.outputs import atomic_write_text, check_output_file
from agents.evaluation.parallel import check_workers, local_workers, parallel_map
from agents.evaluation.reference import ReferencePath, reference_path
from agents.evaluation.social import SOCIAL_KEYS, barn_score, social_metrics
from agents.evaluation.stats import Proportion, proportion
from agents.rl.guided import GUIDE_MEMBER  # a constant: no torch
from iapf_gym.env_kwargs import check_env_kwargs, env_kwargs_json
from iapf_gym.scenario import Scenario

__all__ = [
    "MAX_EPISODES",
    "RECORD_KEYS",
    "SOCIAL_COLUMNS",
    "TABLE_COLUMNS",
    "EpisodeRecord",
    "EpisodeResult",
    "EpisodeTask",
    "Suite",
    "Summary",
    "check_policy_spec",
    "check_seed",
    "episode_result",
    "evaluate",
    "evaluate_command",
    "exact_reference",
    "freeze_env_kwargs",
    "learned_policy",
    "make_policy",
    "make_tasks",
    "markdown_table",
    "resolve_suite",
    "run_episode",
    "scenario_difficulty",
    "social_and_barn",
    "summarize",
    "table_columns",
    "table_rows",
    "write_json",
]

RECORD_KEYS = (
    "policy",
    "scenario",
    "seed",
    "success",
    "collision",
    "timeout",
    "steps",
    "path_length",
    "reference_length",
    "time_s",
    "min_clearance",
    "compute_ms_per_step",
    "difficulty",
    "social",
    "barn_score",
)
#: the keys records had before ``social`` and ``barn_score`` (issue 21); still read
_OLD_RECORD_KEYS = frozenset(RECORD_KEYS) - {"social", "barn_score"}
SCRIPTED_POLICIES = ("apf", "astar", "iapf", "apf-rw", "dwa", "pursuit", "pursuit-shield")
DEFAULT_ENV_ID = "IAPF-Nav-v0"
#: episodes of one run at most (policies x suites x episodes): every task and every result is
#: held in memory (a result about 2 kB), and 100,000 episodes already take hours to days
MAX_EPISODES = 100_000


# -- policies ---------------------------------------------------------------------------------
def learned_policy(path: str | Path, recurrent: bool = False) -> Any:
    """An :class:`agents.rl.loading.PPOPolicy` for the model at ``path``, loaded once per process:
    a PPO or recurrent PPO, with the frame stack its zip records (:mod:`agents.rl.memory`).
    ``recurrent``: the ``rppo:`` spec, which insists on a recurrent model.

    The loaded model is cached (keyed by the file's path, size and modification time):
    ``predict`` does not change it, so every episode still starts from the same model.

    :raises FileNotFoundError: no file at ``path``.
    :raises ValueError: the file is not a loadable PPO model (:func:`agents.rl.loading.load_ppo`).
    """
    model_path = Path(path)
    if not model_path.is_file():
        raise FileNotFoundError(f"expected a trained model file, got no file at {model_path}")
    from agents.rl.loading import PPOPolicy, check_model_fits  # torch and stable-baselines3
    from agents.rl.memory import read_policy_meta

    stat = model_path.stat()
    model = _cached_model(str(model_path.resolve()), stat.st_size, stat.st_mtime_ns)
    meta = read_policy_meta(model_path)
    if recurrent and not meta.recurrent:
        raise ValueError(f"rppo:{model_path}: expected a recurrent PPO model, got a "
                         f"{meta.algo} model (use ppo:PATH)")
    # the spaces at load (a guided zip, a frame stack the network lacks, another env's model)
    check_model_fits(model, model_path, meta, spec="rppo" if recurrent else "ppo")
    return PPOPolicy(model, meta)


def guided_policy(path: str | Path) -> Any:
    """An :class:`agents.rl.guided.GuidedPPOPolicy` (``ppo-guided:PATH``): the model (cached as
    for :func:`learned_policy`) and a fresh global layer with the parameters stored in its zip.

    :raises FileNotFoundError: no file at ``path``.
    :raises ValueError: not a ``ppo-guided`` model zip.
    """
    model_path = Path(path)
    if not model_path.is_file():
        raise FileNotFoundError(f"expected a trained model file, got no file at {model_path}")
    from agents.rl.guided import GuidedPPOPolicy  # torch and stable-baselines3

    stat = model_path.stat()
    return GuidedPPOPolicy(model_path, _cached_model(str(model_path.resolve()), stat.st_size,
                                                     stat.st_mtime_ns))


@functools.lru_cache(maxsize=8)
def _cached_model(path: str, size: int, mtime_ns: int) -> Any:
    """:func:`agents.rl.loading.load_ppo` once per file version (``size`` and ``mtime_ns`` key the
    cache)."""
    import torch

    from agents.rl.loading import load_ppo

    # the harness runs one observation at a time: on these small networks torch's intra-op
    # threads only add overhead (a recurrent policy took 35 ms a step with 2 threads on the
    # busy 2-core machine, 1.1 ms with 1)
    torch.set_num_threads(1)
    return load_ppo(path)


def model_spec(path: str | Path) -> str:
    """The policy spec of a saved model: ``ppo-guided:PATH`` for a zip with the guide record
    (:data:`agents.rl.guided.GUIDE_MEMBER`), else ``ppo:PATH`` (the loader reads whether it is
    recurrent or frame-stacked). Reads the zip's member list only (no torch).

    :raises FileNotFoundError: no file at ``path``.
    :raises ValueError: not a zip archive.
    """
    model_path = Path(path)
    if not model_path.is_file():
        raise FileNotFoundError(f"expected a trained model file, got no file at {model_path}")
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"expected a model zip at {model_path}, got a file that is not a zip "
                         f"archive")
    with zipfile.ZipFile(model_path) as archive:
        guided = GUIDE_MEMBER in archive.namelist()
    return f"{'ppo-guided' if guided else 'ppo'}:{model_path}"


def shipped_models(folder: str | Path = "models") -> list[Path]:
    """The model zips in ``folder`` (sorted by name), without the ``*_best.zip`` checkpoints
    that training leaves beside them."""
    return sorted(path for path in Path(folder).glob("*.zip")
                  if not path.name.endswith("_best.zip"))


def make_policy(spec: str) -> Any:
    """A fresh policy for a spec: ``apf``, ``astar``, ``iapf``, ``apf-rw``, ``dwa``,
    ``pursuit``, ``pursuit-shield``, ``ppo:PATH``, ``rppo:PATH`` or ``ppo-guided:PATH``.

    :raises ValueError: for an unknown spec.
    :raises FileNotFoundError: for a ``ppo:`` model file that does not exist.
    """
    if spec == "apf":
        from agents.planners.apf import APFPolicy

        return APFPolicy()
    if spec == "astar":
        from agents.planners.astar import AStarPolicy

        return AStarPolicy()
    if spec == "iapf":
        from agents.planners.iapf import IAPFPolicy

        return IAPFPolicy()
    if spec == "apf-rw":
        from agents.planners.apf_rw import APFRandomWalkPolicy

        return APFRandomWalkPolicy()
    if spec == "dwa":
        from agents.planners.dwa import DWAPolicy

        return DWAPolicy()
    if spec in ("pursuit", "pursuit-shield"):
        from agents.planners.pursuit import PursuitPolicy

        return PursuitPolicy(shield=spec == "pursuit-shield")
    if spec.startswith("ppo-guided:") and len(spec) > 11:
        return guided_policy(spec[11:])
    if spec.startswith("ppo:") and len(spec) > 4:
        return learned_policy(spec[4:])
    if spec.startswith("rppo:") and len(spec) > 5:
        return learned_policy(spec[5:], recurrent=True)
    raise ValueError(f"expected a policy in {list(SCRIPTED_POLICIES)} or ppo:PATH, "
                     f"rppo:PATH or ppo-guided:PATH, got {spec!r}")


def check_policy_spec(spec: str) -> None:
    """Fail fast (before any episode runs) on a spec :func:`make_policy` would reject: an
    unknown name, or a ``ppo:`` model that is missing or does not load (it is loaded here,
    into the per-process cache that the episodes then use).

    :raises ValueError: an unknown spec, or a model file that is not a loadable PPO model.
    :raises FileNotFoundError: a ``ppo:`` model file that does not exist.
    :raises ImportError: a ``ppo:`` spec without the ``rl`` extra installed.
    """
    if spec in SCRIPTED_POLICIES:
        return
    if spec.startswith("ppo-guided:") and len(spec) > 11:
        guided_policy(spec[11:])
        return
    if spec.startswith("ppo:") and len(spec) > 4:
        learned_policy(spec[4:])
        return
    if spec.startswith("rppo:") and len(spec) > 5:
        learned_policy(spec[5:], recurrent=True)
        return
    raise ValueError(f"expected a policy in {list(SCRIPTED_POLICIES)} or ppo:PATH, "
                     f"rppo:PATH or ppo-guided:PATH, got {spec!r}")


def check_seed(seed: int, what: str = "seed") -> int:
    """A seed as ``env.reset`` takes it: an integer >= 0.

    :raises ValueError: naming ``what`` otherwise.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{what}: expected an integer >= 0, got {seed!r}")
    return int(seed)


# -- suites -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Suite:
    """Where episodes' scenarios come from (see the module docstring).

    :param label: what the user named (env id, generator name or file path).
    :param env_id: the registered env to make.
    :param generator: a generator name passed to the env as ``scenario=``, or ``None``.
    :param scenario_json: a pinned scenario's JSON text, or ``None``.
    :param env_kwargs: further ``gym.make`` kwargs (``--env-kwarg``) as sorted ``(name, JSON
        text)`` pairs, so that a suite stays hashable (:func:`freeze_env_kwargs`).
    """

    label: str
    env_id: str
    generator: str | None = None
    scenario_json: str | None = None
    env_kwargs: tuple[tuple[str, str], ...] = ()

    def make_kwargs(self) -> dict[str, Any]:
        """The kwargs of ``gym.make(self.env_id, ...)`` (and of its native vector env)."""
        kwargs = {name: json.loads(text) for name, text in self.env_kwargs}
        if self.generator:
            kwargs["scenario"] = self.generator
        return kwargs

    def with_env_kwargs(self, env_kwargs: Mapping[str, Any] | None) -> Suite:
        """This suite with ``env_kwargs`` (checked before, :func:`iapf_gym.env_kwargs.
        check_env_kwargs`) for every env it makes."""
        return dataclasses.replace(self, env_kwargs=freeze_env_kwargs(env_kwargs))


def freeze_env_kwargs(env_kwargs: Mapping[str, Any] | None) -> tuple[tuple[str, str], ...]:
    """Env kwargs as sorted ``(name, JSON text)`` pairs (a model such as ``SensorNoise`` as its
    dict), the form :class:`Suite` keeps."""
    return tuple(sorted((name, json.dumps(value, sort_keys=True))
                        for name, value in env_kwargs_json(env_kwargs or {}).items()))


def resolve_suite(source: str, env_kwargs: Mapping[str, Any] | None = None) -> list[Suite]:
    """The suites a ``--scenario`` argument names: an env id, a generator, a JSON file or a folder
    of JSON files (one suite per file, sorted by name); ``env_kwargs`` (checked by the caller)
    go to every env they make.

    :raises FileNotFoundError: for a path that does not exist.
    :raises ValueError: for a malformed scenario file or a name that is none of the above.
    """
    if env_kwargs:
        return [suite.with_env_kwargs(env_kwargs) for suite in resolve_suite(source)]
    env_id = source.split(":", 1)[1] if source.startswith("iapf_gym:") else source
    if env_id in iapf_gym.ENV_IDS or (env_id in gym.registry and env_id.startswith("IAPF-")):
        return [Suite(label=env_id, env_id=env_id)]
    if source in iapf_gym.GENERATORS:
        return [Suite(label=source, env_id=DEFAULT_ENV_ID, generator=source)]
    path = Path(source)
    if path.is_dir():
        files = sorted(path.glob("*.json"))
        if not files:
            raise FileNotFoundError(f"expected scenario JSON files in {path}, got none")
        return [suite for file in files for suite in resolve_suite(str(file))]
    if path.is_file():
        scenario = Scenario.load(path)  # ValueError names the file and the field
        return [Suite(label=str(path), env_id=DEFAULT_ENV_ID, scenario_json=scenario.to_json())]
    if path.suffix == ".json" or "/" in source:
        raise FileNotFoundError(f"scenario file not found: {path}")
    raise ValueError(
        f"expected a registered env id {sorted(iapf_gym.ENV_IDS)}, a generator name "
        f"{sorted(iapf_gym.GENERATORS)} or a scenario JSON file, got {source!r}"
    )


# -- episodes ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run; small and picklable, so it travels to worker processes."""

    policy: str
    suite: Suite
    seed: int
    keep_trajectory: bool = False


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode's outcome; :meth:`to_dict` gives exactly :data:`RECORD_KEYS`."""

    policy: str
    scenario: str
    seed: int
    success: bool
    collision: bool
    timeout: bool
    steps: int
    path_length: float
    reference_length: float
    time_s: float
    min_clearance: float
    compute_ms_per_step: float
    difficulty: Mapping[str, Any]  # iapf_gym.difficulty of the episode's scenario
    social: Mapping[str, float] | None = None  # None: a scenario without movers
    barn_score: float = math.nan  # NaN: unknown (a record from before issue 21)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: non-finite numbers become ``None`` (JSON has no inf or NaN), inside
        ``difficulty`` too."""
        data = {key: _finite_or_none(getattr(self, key)) for key in RECORD_KEYS}
        data["difficulty"] = {key: _finite_or_none(value)
                              for key, value in self.difficulty.items()}
        if self.social is not None:
            data["social"] = dict(self.social)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeRecord:
        """Inverse of :meth:`to_dict` (``None`` back to ``inf`` at the top level; the
        ``difficulty`` dict is kept as it is, its ``None`` meaning "no path").

        :raises ValueError: for other keys than :data:`RECORD_KEYS`, or a ``difficulty`` that
            is not a dict.
        """
        keys = set(data)
        if keys == _OLD_RECORD_KEYS:  # written before issue 21
            data = {**data, "social": None, "barn_score": math.nan}
        elif keys != set(RECORD_KEYS):
            raise ValueError(f"expected record keys {list(RECORD_KEYS)}, got {sorted(keys)}")
        if not isinstance(data["difficulty"], Mapping):
            raise ValueError(f"difficulty: expected a dict, got "
                             f"{type(data['difficulty']).__name__}")
        if data["social"] is not None and not isinstance(data["social"], Mapping):
            raise ValueError(f"social: expected a dict or null, got "
                             f"{type(data['social']).__name__}")
        values = {key: math.inf if data[key] is None else data[key] for key in RECORD_KEYS}
        values["difficulty"] = dict(data["difficulty"])
        values["social"] = None if data["social"] is None else dict(data["social"])
        if data["barn_score"] is None:
            values["barn_score"] = math.nan
        return cls(**values)


@dataclass(frozen=True)
class EpisodeResult:
    """A record plus what the record's schema leaves out: smoothness, and optionally the
    trajectory and the scenario (for plots)."""

    record: EpisodeRecord
    smoothness: float  # [rad/m]
    final_distance: float  # [m] from the robot's last position to the goal
    positions: np.ndarray | None = None  # (T + 1, 2) [m]
    scenario: Scenario | None = None
    plans: tuple[np.ndarray, ...] = ()  # the planner's global paths, first to last, (M, 2) [m]


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


#: scenario JSON -> its difficulty dict, least recently used first (see scenario_difficulty)
_DIFFICULTY_CACHE: OrderedDict[str, dict[str, Any]] = OrderedDict()
DIFFICULTY_CACHE_SIZE = 256  # scenarios; a Large one's JSON is about 40 kB


#: hash of a reference problem -> its exact shortest path, least recently used first
_REFERENCE_CACHE: OrderedDict[str, ReferencePath] = OrderedDict()
REFERENCE_CACHE_SIZE = 256  # problems; a path is a few hundred points


def exact_reference(scenario: Scenario, known_only: bool = False) -> ReferencePath:
    """The exact shortest path (:func:`agents.evaluation.reference.reference_path`) among the
    static obstacles (the known ones, with ``known_only``) of ``scenario``, solved once per
    problem and process: a pinned scenario's episodes (every seed, every policy) share one
    solve, which on a large world is most of an episode's cost (5,000 obstacles in a 1,000 m
    world: tens of CPU seconds each). The cache, :data:`REFERENCE_CACHE_SIZE` entries, is keyed
    by a SHA-256 of exactly what the solver reads (start, goal, robot radius, world size and the
    obstacle circles), so equal keys are equal problems with the same answer.
    """
    circles = scenario.obstacle_array(known=True if known_only else None, moving=False)
    digest = hashlib.sha256()
    digest.update(np.array([*scenario.start, *scenario.goal, scenario.robot_radius,
                            *scenario.size], dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(circles, dtype=np.float64).tobytes())
    key = digest.hexdigest()
    cached = _REFERENCE_CACHE.get(key)
    if cached is None:
        cached = reference_path(scenario.start, scenario.goal, circles, scenario.robot_radius,
                                scenario.size)
        _REFERENCE_CACHE[key] = cached
        if len(_REFERENCE_CACHE) > REFERENCE_CACHE_SIZE:
            _REFERENCE_CACHE.popitem(last=False)
    else:
        _REFERENCE_CACHE.move_to_end(key)
    return cached


def _exact_path(scenario: Scenario, known_only: bool) -> np.ndarray:
    """The exact shortest path among the static (known, with ``known_only``) obstacles; empty
    when the goal is unreachable."""
    return exact_reference(scenario, known_only).points


def scenario_difficulty(scenario: Scenario) -> dict[str, Any]:
    """:func:`iapf_gym.difficulty` of ``scenario``, computed once per scenario and process.

    The shortest paths it needs (among every static obstacle, and among the known ones when
    some are unknown) are the exact ones of :func:`agents.evaluation.reference.reference_path`,
    a few milliseconds on a paper map where the environment's own fine-grid search costs about
    0.1 s (its lengths agree within about 3%). Every policy meets the same scenario, so the
    result is also kept in a least-recently-used cache of
    :data:`DIFFICULTY_CACHE_SIZE` entries keyed by the scenario's JSON (the scenario exactly,
    whatever suite or seed produced it). :func:`evaluate` runs the episodes of one scenario
    next to each other, so that they meet in the same worker's cache. A copy is returned.
    """
    key = scenario.to_json()
    cached = _DIFFICULTY_CACHE.get(key)
    if cached is None:
        cached = iapf_gym.difficulty(
            scenario, shortest_path=_exact_path(scenario, known_only=False),
            known_shortest_path=(_exact_path(scenario, known_only=True)
                                 if any(not o.known and not o.moving for o in scenario.obstacles)
                                 else None))
        _DIFFICULTY_CACHE[key] = cached
        if len(_DIFFICULTY_CACHE) > DIFFICULTY_CACHE_SIZE:
            _DIFFICULTY_CACHE.popitem(last=False)
    else:
        _DIFFICULTY_CACHE.move_to_end(key)
    return dict(cached)


def social_and_barn(scenario: Scenario, trajectory: np.ndarray, movers: Sequence[np.ndarray],
                    dt: float, max_speed: float, success: bool
                    ) -> tuple[dict[str, float] | None, float]:
    """An episode's ``social`` (None without movers) and ``barn_score`` (see the record keys).

    :param trajectory: the robot's centres (T + 1, 2) [m].
    :param movers: the movers' ground-truth centres at each of those samples, (K, 2) each.
    :param max_speed: the robot's top speed [m/s] (the reset info's ``max_speed``).
    """
    social = None
    if len(movers):
        radii = [o.radius for o in scenario.obstacles if o.moving]
        social = social_metrics(trajectory, np.asarray(movers), radii, scenario.robot_radius,
                                dt, scenario.goal)
    steps = len(trajectory) - 1
    return social, barn_score(success, round(steps * dt, 9), exact_reference(scenario).length,
                              max_speed)


def _make_env(suite: Suite) -> gym.Env:
    return gym.make(suite.env_id, **suite.make_kwargs())


def run_episode(task: EpisodeTask) -> EpisodeResult:
    """Run one episode (a module-level function, so worker processes can run it)."""
    env = _make_env(task.suite)
    try:
        options = None
        if task.suite.scenario_json is not None:
            options = {"scenario": Scenario.from_json(task.suite.scenario_json)}
        observation, info = env.reset(seed=task.seed, options=options)
        scenario: Scenario = info["scenario"]
        dt = float(info["dt"])
        max_speed = float(info["max_speed"])
        policy = make_policy(task.policy)
        began = time.perf_counter_ns()
        policy.reset(info)
        compute_ns = time.perf_counter_ns() - began
        positions = [np.asarray(info["position"], dtype=np.float64)]
        # ground truth for the evaluation only (policies never see it): where the moving
        # obstacles really are, which on a collision's last step is not where dt would put them
        static_count = len(scenario.obstacle_array(moving=False))
        has_movers = static_count < len(scenario.obstacles)
        movers = [env.unwrapped.ground_truth_obstacles()[static_count:, :2]] if has_movers else []
        terminated = truncated = False
        while not (terminated or truncated):
            began = time.perf_counter_ns()
            action, _ = policy.predict(observation, deterministic=True)
            compute_ns += time.perf_counter_ns() - began
            observation, _, terminated, truncated, info = env.step(action)
            positions.append(np.asarray(info["position"], dtype=np.float64))
            if has_movers:
                movers.append(env.unwrapped.ground_truth_obstacles()[static_count:, :2])
    finally:
        env.close()
    plans = _plans(policy) if task.keep_trajectory else ()
    return episode_result(task, scenario, dt, positions, movers, has_movers, info,
                          compute_ns, plans, max_speed)


def episode_result(task: EpisodeTask, scenario: Scenario, dt: float,
                   positions: list[np.ndarray], movers: list[np.ndarray], has_movers: bool,
                   final: Mapping[str, Any], compute_ns: int, plans: tuple[np.ndarray, ...],
                   max_speed: float) -> EpisodeResult:
    """An episode's result from what its run gathered: the record (its metrics computed
    from the trajectory, the movers' ground truth and the last step's ``final`` info) and,
    with ``task.keep_trajectory``, the positions, scenario and ``plans``. One function for
    :func:`run_episode` and the batched path (:mod:`agents.evaluation.batched`), so that
    their records agree by construction."""
    trajectory = np.asarray(positions)
    steps = len(trajectory) - 1
    success, collision = bool(final["is_success"]), bool(final["collision"])
    social, barn = social_and_barn(scenario, trajectory, movers, dt, max_speed, success)
    record = EpisodeRecord(
        policy=task.policy,
        scenario=scenario.name,
        seed=int(task.seed),
        success=success,
        collision=collision,
        timeout=not (success or collision),
        steps=steps,
        path_length=path_length(trajectory),
        reference_length=exact_reference(scenario).length,
        time_s=round(steps * dt, 9),
        min_clearance=min_clearance(trajectory, scenario, dt,
                                    np.asarray(movers) if has_movers else None),
        compute_ms_per_step=compute_ns * 1e-6 / max(steps, 1),
        difficulty=scenario_difficulty(scenario),
        social=social,
        barn_score=barn,
    )
    keep = task.keep_trajectory
    return EpisodeResult(
        record=record,
        smoothness=smoothness(trajectory),
        final_distance=float(final["distance_to_goal"]),
        positions=trajectory if keep else None,
        scenario=scenario if keep else None,
        plans=plans if keep else (),
    )


def _plans(policy: Any) -> tuple[np.ndarray, ...]:
    """Waypoints of every plan a planning policy made (``policy.plans``); none for others."""
    return tuple(
        np.asarray(plan.waypoints).reshape(-1, 2)
        for plan in getattr(policy, "plans", ())
        if plan.found
    )


def make_tasks(
    policies: Sequence[str],
    suites: Sequence[Suite],
    episodes: int,
    seed: int = 0,
    keep_trajectory: bool = False,
) -> list[EpisodeTask]:
    """Every policy on every suite for seeds ``seed, seed + 1, ..., seed + episodes - 1``.

    The same seeds serve every policy, so policies meet the same scenarios.

    :raises ValueError: for episodes < 1, a bad seed or policy, no policy, or more than
        :data:`MAX_EPISODES` episodes in all (checked before any task is built).
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"expected episodes >= 1, got {episodes!r}")
    seed = check_seed(seed)
    if not policies:
        raise ValueError("expected at least one policy, got none")
    total = len(policies) * len(suites) * episodes
    if episodes > MAX_EPISODES or total > MAX_EPISODES:
        raise ValueError(f"expected at most MAX_EPISODES={MAX_EPISODES:,} episodes in all "
                         f"(policies x suites x episodes), got {len(policies)} x {len(suites)} "
                         f"x {episodes:,} = {total:,}")
    for spec in policies:
        check_policy_spec(spec)
    return [
        EpisodeTask(policy, suite, seed + index, keep_trajectory)
        for suite in suites
        for policy in policies
        for index in range(episodes)
    ]


def evaluate(
    tasks: Iterable[EpisodeTask],
    workers: int | None = None,
    backend: str = "local",
    progress: bool = True,
    batched: bool = True,
) -> list[EpisodeResult]:
    """Run the tasks (in parallel, see :func:`agents.evaluation.parallel.parallel_map`); the
    results come back in task order.

    With ``batched`` (the default) the episodes of one policy on one suite run as one batch in
    a native vector env (:mod:`agents.evaluation.batched`), a learned policy with one forward
    pass per step for all of them: the same records, bit for bit, as one at a time, except
    ``compute_ms_per_step`` (a learned batch's time is shared out among its episodes).
    ``batched=False`` runs every episode alone in its own env, grouped by scenario (suite,
    then seed). The progress bar names the policy and suite of the job it waits on. Episodes
    are independent, so the order in which they run changes no record.
    """
    # batched builds on this module's records: imported here, not at the top
    from agents.evaluation.batched import job_label, plan_jobs, run_job

    items = list(tasks)
    jobs = plan_jobs(items, batched)
    ran = parallel_map(run_job, [[items[index] for index in job] for job in jobs], workers,
                       backend, progress, "episodes", sizes=len, label=job_label,
                       chunksize=1 if batched else None)
    by_position = {index: result for job, results in zip(jobs, ran, strict=True)
                   for index, result in zip(job, results, strict=True)}
    return [by_position[index] for index in range(len(items))]


# -- summaries --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Summary:
    """Aggregate of one policy on one scenario.

    Rates carry 95% Wilson intervals. Over the successful episodes (``nan`` when there are
    none): the mean path length; the mean *path ratio*, (path length + the last straight bit to
    the goal) / ``reference_length``, which completes the path inside the goal tolerance so that
    the ratio is >= 1; the mean time to goal; the mean smoothness. Over all episodes: the mean
    of each episode's minimum clearance, the smallest of them (``min_clearance_worst``), the
    mean compute per step and the mean BARN score (NaN when no record has one). ``social``: over
    the episodes with movers, the mean of each of their social metrics and the smallest
    ``min_distance`` (``min_distance_worst``); None when no episode had movers.
    """

    policy: str
    scenario: str
    episodes: int
    success: Proportion
    collision: Proportion
    timeout: Proportion
    path_length: float
    path_ratio: float
    time_to_goal_s: float
    smoothness: float
    min_clearance: float
    min_clearance_worst: float
    compute_ms_per_step: float
    barn_score: float = math.nan
    social: Mapping[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, Proportion):
                value = {"rate": value.rate, "low": value.low, "high": value.high,
                         "count": value.successes}
            data[field.name] = _finite_or_none(value)
        return data


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def summarize(results: Sequence[EpisodeResult]) -> list[Summary]:
    """One :class:`Summary` per (policy, scenario), in order of first appearance."""
    groups: dict[tuple[str, str], list[EpisodeResult]] = {}
    for result in results:
        key = (result.record.policy, result.record.scenario)
        groups.setdefault(key, []).append(result)
    summaries = []
    for (policy, scenario), items in groups.items():
        records = [item.record for item in items]
        wins = [item for item in items if item.record.success]
        count = len(records)
        summaries.append(
            Summary(
                policy=policy,
                scenario=scenario,
                episodes=count,
                success=proportion(len(wins), count),
                collision=proportion(sum(r.collision for r in records), count),
                timeout=proportion(sum(r.timeout for r in records), count),
                path_length=_mean([w.record.path_length for w in wins]),
                path_ratio=_mean([(w.record.path_length + w.final_distance)
                                  / w.record.reference_length
                                  for w in wins if w.record.reference_length > 0]),
                time_to_goal_s=_mean([w.record.time_s for w in wins]),
                smoothness=_mean([w.smoothness for w in wins]),
                min_clearance=_mean([r.min_clearance for r in records]),
                min_clearance_worst=float(min(r.min_clearance for r in records)),
                compute_ms_per_step=_mean([r.compute_ms_per_step for r in records]),
                barn_score=_mean([r.barn_score for r in records]),
                social=_social_summary([r.social for r in records if r.social is not None]),
            )
        )
    return summaries


def _social_summary(socials: Sequence[Mapping[str, float]]) -> dict[str, float] | None:
    """Means of the social metrics, and the smallest minimum distance; None without any."""
    if not socials:
        return None
    summary = {key: _mean([social[key] for social in socials]) for key in SOCIAL_KEYS}
    summary["min_distance_worst"] = float(min(social["min_distance"] for social in socials))
    return summary


def write_json(
    path: str | Path,
    results: Sequence[EpisodeResult],
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``{"episodes": [...records], "summary": [...], **extra}`` to ``path``, atomically
    (:func:`agents.evaluation.outputs.atomic_write`: the whole file or none of it)."""
    payload: dict[str, Any] = dict(extra or {})
    payload["episodes"] = [result.record.to_dict() for result in results]
    payload["summary"] = [summary.to_dict() for summary in summarize(results)]
    return atomic_write_text(path, json.dumps(payload, indent=1, allow_nan=False) + "\n")


# -- tables -----------------------------------------------------------------------------------
TABLE_COLUMNS = (
    "scenario",
    "policy",
    "episodes",
    "success % [95% CI]",
    "collision % [95% CI]",
    "stall/timeout % [95% CI]",
    "path length [m]",
    "path / shortest",
    "time to goal [s]",
    "smoothness [rad/m]",
    "min clearance [m] (worst)",
    "compute [ms/step]",
    "BARN score",
)
#: the columns a table gains when one of its rows has movers (:class:`Summary` ``social``)
SOCIAL_COLUMNS = (
    "min distance to movers [m] (worst)",
    "discomfort % (< 0.25 m)",
    "intimate / personal %",
    "min TTC [s]",
    "path irregularity [rad/m]",
)


def _number(value: float, digits: int) -> str:
    return "-" if not math.isfinite(value) else f"{value:.{digits}f}"


def _social_cells(social: Mapping[str, float] | None) -> list[str]:
    if social is None:
        return ["-"] * len(SOCIAL_COLUMNS)
    return [
        f"{_number(social['min_distance'], 3)} ({_number(social['min_distance_worst'], 3)})",
        _number(100.0 * social["discomfort_share"], 1),
        f"{_number(100.0 * social['intimate_share'], 1)} / "
        f"{_number(100.0 * social['personal_share'], 1)}",
        _number(social["min_ttc_s"], 2),
        _number(social["path_irregularity"], 2),
    ]


def table_columns(summaries: Sequence[Summary]) -> tuple[str, ...]:
    """:data:`TABLE_COLUMNS`, and :data:`SOCIAL_COLUMNS` when some summary has movers."""
    if any(summary.social is not None for summary in summaries):
        return TABLE_COLUMNS + SOCIAL_COLUMNS
    return TABLE_COLUMNS


def table_rows(summaries: Sequence[Summary]) -> list[list[str]]:
    """The cells of :func:`table_columns` for each summary."""
    social = len(table_columns(summaries)) > len(TABLE_COLUMNS)
    return [row + (_social_cells(summary.social) if social else [])
            for row, summary in zip(_base_rows(summaries), summaries, strict=True)]


def _base_rows(summaries: Sequence[Summary]) -> list[list[str]]:
    """The cells of :data:`TABLE_COLUMNS` for each summary."""
    return [
        [
            summary.scenario,
            summary.policy,
            str(summary.episodes),
            summary.success.as_percent(),
            summary.collision.as_percent(),
            summary.timeout.as_percent(),
            _number(summary.path_length, 1),
            _number(summary.path_ratio, 3),
            _number(summary.time_to_goal_s, 1),
            _number(summary.smoothness, 3),
            f"{_number(summary.min_clearance, 3)} ({_number(summary.min_clearance_worst, 3)})",
            _number(summary.compute_ms_per_step, 3),
            _number(summary.barn_score, 3),
        ]
        for summary in summaries
    ]


def markdown_table(summaries: Sequence[Summary]) -> str:
    """A GitHub-flavoured markdown table of the summaries (see :class:`Summary`)."""
    columns = table_columns(summaries)
    rows = [list(columns), *table_rows(summaries)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(columns))]
    lines = ["| " + " | ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)) + " |"
             for row in rows]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(lines)


# -- command line -----------------------------------------------------------------------------
def evaluate_command(
    policies: Sequence[str],
    scenarios: Sequence[str],
    episodes: int,
    seed: int = 0,
    workers: int | None = None,
    backend: str = "local",
    json_path: str | None = None,
    progress: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
) -> list[EpisodeResult]:
    """``iapf-nav evaluate``: run, print the summary table, optionally write the JSON.

    Everything is validated before the first episode runs: the scenario sources, the env
    kwargs (``--env-kwarg``, for every env), the policies (``ppo:`` models loaded), the
    numbers, and the JSON path (:mod:`agents.evaluation.outputs`), which is then written
    atomically; its ``config`` names the env kwargs.
    """
    env_kwargs = check_env_kwargs(env_kwargs)
    suites = [suite for source in scenarios for suite in resolve_suite(source, env_kwargs)]
    if not suites:
        raise ValueError("expected at least one --scenario, got none")
    check_workers(workers)
    tasks = make_tasks(policies, suites, episodes, seed)
    if json_path is not None:
        check_output_file(json_path, "--json")
    # local workers: at most one per core, said in a one-line warning before the first episode
    workers = local_workers(workers, backend)
    results = evaluate(tasks, workers=workers, backend=backend, progress=progress)
    print(markdown_table(summarize(results)))
    if json_path is not None:
        config = {"policies": list(policies), "scenarios": list(scenarios),
                  "episodes": episodes, "seed": seed, "env_kwargs": env_kwargs_json(env_kwargs)}
        out = write_json(json_path, results, {"config": config})
        print(f"wrote {len(results)} episode records to {out}")
    return results
