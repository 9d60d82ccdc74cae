"""PPO on IAPF-Nav: training, loading, held-out evaluation, and the policy wrapper.

Training (``iapf-nav train --algo ppo``) is stable-baselines3 PPO (Schulman et al. 2017,
"Proximal Policy Optimization Algorithms"), or sb3-contrib's ``RecurrentPPO`` (``--recurrent``),
optionally over stacked observations (``--frame-stack``; both recorded in the zip,
:mod:`agents.rl.memory`), on a mixture of suites (with a learnability curriculum,
:mod:`agents.rl.curriculum`) or under IAPF's global layer (:mod:`agents.rl.guided`), on the
native vector env
(:class:`iapf_gym.vector.IAPFNavVectorEnv` through :class:`agents.rl.vec.NativeVecEnv`; or
``DummyVecEnv`` / ``SubprocVecEnv`` over single envs, ``--vec``) behind ``VecMonitor`` and,
for the rewards only, ``VecNormalize``. Every
hyper-parameter, and the seed scheme that keeps training, periodic evaluation and the test
seeds apart, is in :mod:`agents.rl.config`.

The saved model acts on the env's raw observation: the only addition to it, the goal's
direction and distance (:class:`GoalFeatures`), is computed inside the policy network and
saved with it, so ``PPO.load`` alone or :func:`load_ppo` (as in
:func:`agents.evaluation.harness.learned_policy`) give the same actions at evaluation as in
training.

This module imports torch and stable-baselines3 at the top; import it lazily (inside a
command) so the rest of the project works without the ``rl`` extra.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
import json
import time
import warnings
import zipfile
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecEnv,
    VecFrameStack,
    VecMonitor,
    VecNormalize,
)

import iapf_gym  # registers the envs; RewardWeights for the training-time shaping
from agents.planners.global_layer import GlobalLayerParams
from agents.planners.safety import ShieldParams
from agents.rl.config import (
    PPOConfig,
    allocate_envs,
    eval_seeds,
    mixture_label,
    training_seed,
)
from agents.rl.curriculum import Curriculum, SuiteSampler
from agents.rl.guided import GuidedObservation, write_guide_meta
from agents.rl.memory import (
    EpisodeRunner,
    ModelRunner,
    PolicyMeta,
    read_policy_meta,
    single_observation,
    write_policy_meta,
)
from agents.rl.vec import (
    NativeVecEnv,
    VecProximityPenalty,
    check_proximity_args,
    proximity_penalty,
)

__all__ = [
    "EpisodeOutcome",
    "GoalFeatures",
    "HeldOutEval",
    "PPOPolicy",
    "ProximityPenalty",
    "SuccessRateCallback",
    "TrainResult",
    "build_model",
    "evaluate_model",
    "load_ppo",
    "make_vec_env",
    "rates",
    "read_training_curve",
    "train_ppo",
    "write_training_record",
]

VEC_ENV_KINDS = ("native", "dummy", "subproc")
#: an env id, or a mixture ``((env_id, weight), ...)`` (:func:`agents.rl.config.parse_env_mixture`)
EnvSpec = str | Sequence[tuple[str, float]]


def _as_mixture(env_id: EnvSpec) -> tuple[tuple[str, float], ...]:
    if isinstance(env_id, str):
        return ((env_id, 1.0),)
    mixture = tuple((str(name), float(weight)) for name, weight in env_id)
    if not mixture:
        raise ValueError("env_id: expected an env id or a non-empty mixture, got none")
    return mixture


# -- the policy's input ---------------------------------------------------------------------
class GoalFeatures(BaseFeaturesExtractor):
    """The observation plus the goal's unit direction and a distance feature.

    The observation's first two entries are the goal offset over the world's size; this
    turns them back into metres (``world_size``), and appends ``offset / |offset|`` (2) and
    ``d / (1 + d)`` for the distance ``d`` [m], which resolves the last metre before the goal
    that the raw offset (0.3 m is 0.012) hardly shows. No parameters: it is saved with the
    model and costs a few tensor operations.

    :param observation_space: the env's ``Box`` of shape ``(4 + n_beams,)``, or ``k`` of them
        stacked (``frame_size``).
    :param world_size: [m] width and height the offset was divided by.
    :param frame_size: entries of one frame when ``k`` observations are stacked oldest first
        (:mod:`agents.rl.memory`): the goal offset is read from the newest frame. ``None``: one
        frame (the models saved before frame stacking).
    """

    def __init__(self, observation_space: gym.spaces.Box,
                 world_size: Sequence[float] = (25.0, 20.0),
                 frame_size: int | None = None) -> None:
        shape = observation_space.shape
        if shape is None or len(shape) != 1 or shape[0] < 4:
            raise ValueError(f"observation_space: expected a 1-D Box with at least 4 entries "
                             f"(goal offset, velocity, ...), got shape {shape}")
        size = int(shape[0]) if frame_size is None else frame_size
        if not isinstance(size, int) or not 4 <= size <= shape[0] or shape[0] % size:
            raise ValueError(f"frame_size: expected a divisor of {shape[0]} of at least 4, got "
                             f"{frame_size!r}")
        super().__init__(observation_space, features_dim=int(shape[0]) + 3)
        self.start = int(shape[0]) - size  # the newest frame's first entry
        self.register_buffer("scale", torch.as_tensor(tuple(world_size), dtype=torch.float32))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        offset = observations[:, self.start:self.start + 2] * self.scale
        distance = torch.linalg.vector_norm(offset, dim=1, keepdim=True)
        direction = offset / distance.clamp_min(1e-6)
        return torch.cat((observations, direction, distance / (1.0 + distance)), dim=1)


# -- environments ---------------------------------------------------------------------------
class ProximityPenalty(gym.Wrapper):
    """Training-time shaping: subtract ``weight * (1 - clearance / margin)`` from the reward
    of every step that ends with the clearance under ``margin``.

    The clearance is the nearest lidar range (``observation[4:] * lidar_scale`` [m]) minus
    ``robot_radius``. The penalty is also reported as ``info["proximity_penalty"]``;
    ``info["is_success"]`` and ``info["collision"]`` pass through unchanged.
    """

    def __init__(self, env: gym.Env, weight: float, margin: float = 0.3,
                 robot_radius: float = 0.2, lidar_scale: float = 5.0) -> None:
        super().__init__(env)
        check_proximity_args("ProximityPenalty", weight, margin, lidar_scale)
        self.weight = float(weight)
        self.margin = float(margin)
        self.robot_radius = float(robot_radius)
        self.lidar_scale = float(lidar_scale)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        penalty = float(proximity_penalty(float(np.min(observation[4:])), self.weight,
                                          self.margin, self.robot_radius, self.lidar_scale))
        info = {**info, "proximity_penalty": penalty}
        return observation, float(reward) - penalty, terminated, truncated, info


def _env_factory(env_id: str, config: PPOConfig | None = None,
                 guide_params: GlobalLayerParams | None = None) -> Callable[[], gym.Env]:
    """A training env: ``env_id`` with ``config``'s reward shaping (none if ``None``), and the
    guide entries outermost if ``config.guided`` (layer ``guide_params``)."""

    def make() -> gym.Env:
        importlib.import_module("iapf_gym")  # a fresh worker process must register the envs
        if config is None:
            return gym.make(env_id)
        env = gym.make(env_id, reward_weights=iapf_gym.RewardWeights(
            collision=config.collision_weight))
        if config.proximity_weight > 0:
            env = ProximityPenalty(env, config.proximity_weight, config.proximity_margin,
                                   config.robot_radius, config.lidar_scale)
        if config.guided:
            env = GuidedObservation(env, guide_params, config.residual,
                                    ShieldParams() if config.shield else None)
        return env

    return make


def make_vec_env(env_id: EnvSpec, n_envs: int, seed: int, vec_env: str = "native",
                 config: PPOConfig | None = None,
                 guide_params: GlobalLayerParams | None = None) -> VecEnv:
    """``n_envs`` copies of ``env_id`` behind ``VecMonitor``, seeded by the training scheme
    (env ``i`` first resets with :func:`agents.rl.config.training_seed` ``+ i``).

    ``env_id`` may be a mixture ``((id, weight), ...)``: each id then runs on its weight's
    share of the ``n_envs`` workers (:func:`agents.rl.config.allocate_envs`); a mixture, and
    ``config.guided``, need single envs (``vec_env`` dummy or subproc).

    :param vec_env: ``"native"`` (the env's own vector env, one process, batched; IAPF-Nav
        ids only), ``"dummy"`` (single envs in this process) or ``"subproc"`` (a process per
        env).
    :param config: its reward shaping (``collision_weight``, ``proximity_*``) is applied to
        these training envs; ``None``: the unmodified env. Evaluation never uses it."""
    if vec_env not in VEC_ENV_KINDS:
        raise ValueError(f"vec_env: expected one of {list(VEC_ENV_KINDS)}, got {vec_env!r}")
    if not isinstance(n_envs, int) or isinstance(n_envs, bool) or n_envs < 1:
        raise ValueError(f"n_envs: expected a positive integer, got {n_envs!r}")
    mixture = _as_mixture(env_id)
    unknown = [name for name, _ in mixture if name not in gym.registry]
    if unknown:
        raise ValueError(f"env_id: expected registered env ids, got unknown {unknown}")
    guided = config is not None and config.guided
    if vec_env == "native" and (len(mixture) > 1 or guided):
        raise ValueError(f"vec_env: expected 'dummy' or 'subproc' for a mixture of envs or a "
                         f"guided policy (one env, one global layer per worker), got "
                         f"{vec_env!r}")
    venv: VecEnv
    if vec_env == "native":
        venv = _native_vec_env(mixture[0][0], n_envs, config)
    elif config is not None and config.curriculum == "learnability":
        if len(mixture) < 2:
            raise ValueError("curriculum: expected a mixture of at least two env ids for "
                             "'learnability', got one")
        curriculum = Curriculum([name for name, _ in mixture],
                                [weight for _, weight in mixture])
        suite_factories = [_env_factory(name, config, guide_params) for name, _ in mixture]
        factories = [functools.partial(SuiteSampler, curriculum, suite_factories)
                     for _ in range(n_envs)]
        venv = (SubprocVecEnv(factories) if vec_env == "subproc"
                else DummyVecEnv(factories))  # type: ignore[arg-type]
    else:
        factories = [_env_factory(name, config, guide_params)
                     for name in allocate_envs(mixture, n_envs)]
        venv = (SubprocVecEnv(factories) if vec_env == "subproc"
                else DummyVecEnv(factories))  # type: ignore[arg-type]
    venv.seed(training_seed(seed, 0))  # env i gets training_seed(seed, 0) + i
    return VecMonitor(venv)


def _native_vec_env(env_id: str, n_envs: int, config: PPOConfig | None) -> VecEnv:
    spec = gym.spec(env_id)
    if spec.vector_entry_point != "iapf_gym.vector:IAPFNavVectorEnv":
        raise ValueError(f"vec_env 'native': expected an IAPF-Nav env id (with the native "
                         f"vector env), got {env_id!r}; use 'dummy' or 'subproc'")
    kwargs: dict[str, Any] = {}
    if config is not None:
        kwargs["reward_weights"] = iapf_gym.RewardWeights(collision=config.collision_weight)
    venv: VecEnv = NativeVecEnv(gym.make_vec(env_id, num_envs=n_envs,
                                             vectorization_mode="vector_entry_point", **kwargs))
    if config is not None and config.proximity_weight > 0:
        venv = VecProximityPenalty(venv, config.proximity_weight, config.proximity_margin,
                                   config.robot_radius, config.lidar_scale)
    return venv


def build_model(env: VecEnv, config: PPOConfig, seed: int,
                tensorboard_log: str | None = None, verbose: int = 0) -> Any:
    """A fresh PPO (or sb3-contrib ``RecurrentPPO``, ``config.algo``) on ``env`` with
    ``config``; the env's training seeds are kept."""
    torch.set_num_threads(config.torch_threads)
    activation = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[config.activation]
    policy_kwargs: dict[str, Any] = {
        "net_arch": {"pi": list(config.net_arch), "vf": list(config.net_arch)},
        "activation_fn": activation,
        "log_std_init": config.log_std_init,
    }
    if config.goal_features:
        policy_kwargs["features_extractor_class"] = GoalFeatures
        policy_kwargs["features_extractor_kwargs"] = {"world_size": list(config.world_size)}
        if config.frame_stack > 1:  # the goal features of the newest frame
            policy_kwargs["features_extractor_kwargs"]["frame_size"] = int(
                env.observation_space.shape[0]) // config.frame_stack
    # PPO(seed=...) re-seeds the env with seed + i, which would put the workers on the test
    # seeds; remember the training seeds and put them back
    seeds = list(getattr(_base_venv(env), "_seeds", []))
    algo: Any = PPO
    policy = "MlpPolicy"
    if config.algo == "recurrent_ppo":
        from sb3_contrib import RecurrentPPO  # the rl extra

        algo, policy = RecurrentPPO, "MlpLstmPolicy"
        policy_kwargs["lstm_hidden_size"] = config.lstm_hidden_size
    model = algo(policy, env, n_steps=config.n_steps, batch_size=config.batch_size,
                n_epochs=config.n_epochs, learning_rate=config.learning_rate,
                gamma=config.gamma, gae_lambda=config.gae_lambda, clip_range=config.clip_range,
                ent_coef=config.ent_coef, vf_coef=config.vf_coef,
                max_grad_norm=config.max_grad_norm, policy_kwargs=policy_kwargs,
                tensorboard_log=tensorboard_log, seed=seed, device="cpu", verbose=verbose)
    if seeds and seeds[0] is not None:
        env.seed(int(seeds[0]))
    return model


def _base_venv(env: VecEnv) -> VecEnv:
    while hasattr(env, "venv"):
        env = env.venv
    return env


# -- evaluation on fixed seeds --------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeOutcome:
    """One evaluation episode: its seed, outcome, return and length [steps]."""

    seed: int
    success: bool
    collision: bool
    episode_return: float
    steps: int


def evaluate_model(model: Any, env_id: str, seeds: Sequence[int], n_parallel: int = 8,
                   guide_params: GlobalLayerParams | None = None, residual: bool = False,
                   meta: PolicyMeta | None = None,
                   shield: ShieldParams | None = None) -> list[EpisodeOutcome]:
    """Run ``model.predict(..., deterministic=True)`` for one episode per seed.

    Each episode is ``gym.make(env_id)`` reset with its seed, the loop of
    :mod:`agents.evaluation.harness`; ``n_parallel`` episodes advance together so that one batched
    forward pass serves them all (only the batching differs from the harness). The model's
    memory (:class:`agents.rl.memory.ModelRunner`) is cleared at each episode's start.

    :param guide_params: a guided model: the envs get the guide entries of this layer
        (:class:`agents.rl.guided.GuidedObservation`; reward and outcome unchanged).
    :param residual: a guided model whose action is a residual on the pursuit.
    :param shield: a guided model whose action passes through IAPF's safety filter.
    :param meta: frame stack and algorithm; by default a ``RecurrentPPO`` model is recurrent
        and nothing is stacked.
    :returns: one outcome per seed, in the order of ``seeds``.
    """
    if not seeds:
        raise ValueError("seeds: expected at least one seed, got none")
    if meta is None:
        meta = PolicyMeta(algo="recurrent_ppo" if _is_recurrent(model) else "ppo")
    queue = deque(int(seed) for seed in seeds)
    slots = min(max(1, n_parallel), len(queue))
    envs: list[gym.Env] = [gym.make(env_id) for _ in range(slots)]
    if guide_params is not None:
        envs = [GuidedObservation(env, guide_params, residual, shield) for env in envs]
    size = int(envs[0].observation_space.shape[0])
    runner = ModelRunner(model, meta, size, slots)
    running: list[list[Any] | None] = [None] * slots  # [seed, return, steps]
    outcomes: dict[int, EpisodeOutcome] = {}

    def start(slot: int) -> None:
        if queue:
            seed = queue.popleft()
            observation, _ = envs[slot].reset(seed=seed)
            runner.start(slot, observation)
            running[slot] = [seed, 0.0, 0]
        else:
            running[slot] = None

    try:
        for slot in range(slots):
            start(slot)
        while any(entry is not None for entry in running):
            actions = runner.act(deterministic=True)
            for slot in range(slots):
                entry = running[slot]
                if entry is None:
                    continue
                observation, reward, terminated, truncated, info = envs[slot].step(
                    np.clip(actions[slot], -1.0, 1.0))
                entry[1] += float(reward)
                entry[2] += 1
                if terminated or truncated:
                    outcomes[entry[0]] = EpisodeOutcome(
                        entry[0], bool(info["is_success"]), bool(info["collision"]),
                        entry[1], entry[2])
                    start(slot)
                else:
                    runner.observe(slot, observation)
    finally:
        for env in envs:
            env.close()
    return [outcomes[int(seed)] for seed in seeds]


def _is_recurrent(model: Any) -> bool:
    return type(model).__name__ == "RecurrentPPO"


def rates(outcomes: Sequence[EpisodeOutcome]) -> dict[str, float]:
    """Success, collision and timeout rates, mean return and mean length of ``outcomes``."""
    count = len(outcomes)
    if count == 0:
        raise ValueError("outcomes: expected at least one episode, got none")
    success = sum(o.success for o in outcomes) / count
    collision = sum(o.collision for o in outcomes) / count
    return {"episodes": count, "success_rate": success, "collision_rate": collision,
            "timeout_rate": 1.0 - success - collision,
            "mean_reward": float(np.mean([o.episode_return for o in outcomes])),
            "mean_steps": float(np.mean([o.steps for o in outcomes]))}


# -- callbacks ------------------------------------------------------------------------------
class SuccessRateCallback(BaseCallback):
    """Logs ``rollout/success_rate`` and ``rollout/collision_rate`` over the last ``window``
    finished training episodes, from ``info["is_success"]`` and ``info["collision"]`` (PPO
    logs neither by itself)."""

    def __init__(self, window: int = 100) -> None:
        super().__init__()
        self.successes: deque[bool] = deque(maxlen=window)
        self.collisions: deque[bool] = deque(maxlen=window)

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
            if done:
                self.successes.append(bool(info.get("is_success", False)))
                self.collisions.append(bool(info.get("collision", False)))
        return True

    def _on_rollout_end(self) -> None:
        if self.successes:
            self.logger.record("rollout/success_rate", float(np.mean(self.successes)))
            self.logger.record("rollout/collision_rate", float(np.mean(self.collisions)))


class CurriculumLog(BaseCallback):
    """With ``--curriculum learnability``: logs ``curriculum/p_<suite>`` (the draw
    probabilities) at each rollout's end and keeps them (``history``: timesteps, then one
    probability per suite) for the training record."""

    def __init__(self) -> None:
        super().__init__()
        self.history: list[tuple[int, list[float]]] = []
        self.suites: tuple[str, ...] = ()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        curriculum = self.training_env.get_attr("curriculum", [0])[0]
        self.suites = curriculum.suites
        probabilities = [float(p) for p in curriculum.probabilities()]
        for suite, probability in zip(self.suites, probabilities, strict=True):
            self.logger.record(f"curriculum/p_{suite}", probability)
        self.history.append((int(self.num_timesteps), probabilities))


class HeldOutEval(BaseCallback):
    """Every ``eval_freq`` env steps (and at the end), evaluate the deterministic policy on
    fixed held-out seeds (:func:`agents.rl.config.eval_seeds`), log ``eval/*``, keep the
    curve, and save the best model (by success rate, then fewer collisions) to
    ``best_path``.

    ``env_id`` may be several ids (a mixture's suites): each is evaluated on ``seeds`` and the
    rates are over all those episodes. ``guide_params``: a guided model's layer."""

    def __init__(self, env_id: str | Sequence[str], seeds: Sequence[int], eval_freq: int,
                 best_path: Path | None = None,
                 guide_params: GlobalLayerParams | None = None, residual: bool = False,
                 meta: PolicyMeta | None = None, shield: ShieldParams | None = None) -> None:
        super().__init__()
        self.shield = shield
        self.env_ids = (env_id,) if isinstance(env_id, str) else tuple(env_id)
        self.guide_params = guide_params
        self.residual = residual
        self.meta = meta
        self.seeds = tuple(seeds)
        self.eval_freq = eval_freq
        self.best_path = best_path
        self.curve: list[dict[str, float]] = []
        self.best: tuple[float, float] | None = None
        self._last = 0

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last >= self.eval_freq:
            self._last = self.num_timesteps
            self.run_eval()
        return True

    def _on_training_end(self) -> None:
        if not self.curve or self.curve[-1]["timesteps"] != self.num_timesteps:
            self.run_eval()

    def run_eval(self) -> dict[str, float]:
        start = time.perf_counter()
        outcomes = [outcome for env_id in self.env_ids for outcome in evaluate_model(
            self.model, env_id, self.seeds, guide_params=self.guide_params,
            residual=self.residual, meta=self.meta, shield=self.shield)]
        summary = rates(outcomes)
        summary = {"timesteps": int(self.num_timesteps), **summary,
                   "eval_wall_s": time.perf_counter() - start}
        self.curve.append(summary)
        for key in ("success_rate", "collision_rate", "mean_reward", "mean_steps"):
            self.logger.record(f"eval/{key}", summary[key])
        self.logger.dump(self.num_timesteps)
        score = (summary["success_rate"], -summary["collision_rate"])
        if self.best_path is not None and (self.best is None or score > self.best):
            self.best = score
            self.model.save(self.best_path)
        return summary


class WallClockLimit(BaseCallback):
    """Stops training once ``seconds`` of wall time have passed (a time box, reported)."""

    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds
        self.stopped = False
        self._start = 0.0

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        if time.perf_counter() - self._start > self.seconds:
            self.stopped = True
            return False
        return True


# -- training -------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What :func:`train_ppo` did.

    :param path: the final model.
    :param best_path: the best model of the periodic evaluation (or ``None``).
    :param timesteps: env steps trained (less than asked if the wall-clock limit stopped it).
    :param wall_time_s: training wall time, evaluations included [s].
    :param curve: the periodic evaluation, one dict per evaluation.
    :param command: the command line (or call) that reproduces it.
    :param eval_suites: env ids the periodic evaluation ran (a mixture's suites), each on
        ``ceil(eval_episodes / eval_suites)`` seeds.
    """

    path: Path
    best_path: Path | None
    env_id: str
    seed: int
    n_envs: int
    vec_env: str
    timesteps_requested: int
    timesteps: int
    wall_time_s: float
    stopped_by_wall_clock: bool
    config: dict[str, Any]
    curve: list[dict[str, float]] = field(default_factory=list)
    command: str = ""
    eval_suites: int = 1

    def to_dict(self) -> dict[str, Any]:
        data = dict(self.__dict__)
        data["path"] = str(self.path)
        data["best_path"] = None if self.best_path is None else str(self.best_path)
        return data


def train_ppo(env_id: EnvSpec = "IAPF-Nav-v0", timesteps: int = 1_000_000, n_envs: int = 8,
              seed: int = 0, out: str | Path = "models/ppo_iapf_nav.zip",
              vec_env: str = "native", config: PPOConfig | None = None,
              guide_params: GlobalLayerParams | None = None,
              progress_bar: bool = True, tensorboard_log: str | None = "runs",
              evaluate: bool = True, max_wall_s: float | None = None,
              init: str | Path | None = None,
              write_record: bool = True, command: str = "", verbose: int = 0) -> TrainResult:
    """Train PPO on ``env_id`` and save it to ``out`` (a ``.zip``).

    Same ``seed`` and settings, same model (env seeds, torch and action-space seeds are all
    derived from it; see :mod:`agents.rl.config`).

    :param env_id: a registered env (``IAPF-Nav-v0`` ...), or a mixture ``((id, weight),
        ...)``: workers split by weight; the periodic evaluation runs every id on
        ``ceil(eval_episodes / len(mixture))`` seeds each.
    :param timesteps: env steps in total (over all envs).
    :param n_envs: parallel envs; overrides ``config.n_envs``.
    :param seed: in [0, 999999].
    :param out: the model path; the best periodic-evaluation model goes beside it as
        ``<stem>_best.zip``, the training record as ``<stem>.md`` (with ``write_record``).
    :param vec_env: ``"native"`` (the batched vector env, one process), ``"dummy"`` (single
        envs in process) or ``"subproc"`` (one process per env).
    :param config: hyper-parameters; :class:`agents.rl.config.PPOConfig` by default.
        ``config.guided``: a ``ppo-guided`` model; the layer's parameters (``guide_params``,
        ``GlobalLayerParams()`` by default) are appended to the saved zips.
    :param progress_bar: show SB3's progress bar (needs tqdm and rich).
    :param tensorboard_log: TensorBoard folder (``runs/`` is git-ignored), or ``None``.
    :param evaluate: run the periodic held-out evaluation (and keep the best model).
    :param max_wall_s: stop after this much wall time [s] even if ``timesteps`` is not done.
    :param write_record: write ``<stem>.md`` (and ``<stem>_curve.png`` if matplotlib is
        installed) beside the model.
    :param command: the command line to put in the record.
    :param init: a model zip saved by this function with the same settings to start from: its
        network and optimiser state are loaded into the fresh model (a continued run; the
        record says so). The env steps are counted anew.
    """
    config = (config or PPOConfig()).replace(n_envs=n_envs)
    if init is not None:
        init = Path(init)
        if not init.is_file():
            raise FileNotFoundError(f"init: expected a model zip to start from, got no file at "
                                    f"{init}")
        init_meta = read_policy_meta(init)
        if (init_meta.algo, init_meta.frame_stack) != (config.algo, config.frame_stack):
            raise ValueError(f"init: expected a {config.algo} model with frame stack "
                             f"{config.frame_stack}, got {init_meta.algo} with "
                             f"{init_meta.frame_stack} at {init}")
    if not isinstance(timesteps, int) or timesteps < 1:
        raise ValueError(f"timesteps: expected a positive integer, got {timesteps!r}")
    out_path = Path(out)
    if out_path.suffix != ".zip":
        raise ValueError(f"out: expected a path ending in .zip, got {str(out_path)!r}")
    if (config.n_steps * n_envs) % config.batch_size:
        raise ValueError(f"batch_size: expected a divisor of n_steps * n_envs = "
                         f"{config.n_steps * n_envs}, got {config.batch_size}")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    best_path = out_path.with_name(out_path.stem + "_best.zip") if evaluate else None
    if progress_bar and not _progress_bar_available():
        warnings.warn("progress_bar: expected tqdm and rich (pip install 'iapf-gym[rl]'), got "
                      "them missing; training without a progress bar", stacklevel=2)
        progress_bar = False

    mixture = _as_mixture(env_id)
    label = mixture_label(mixture)
    if config.guided and guide_params is None:
        guide_params = GlobalLayerParams()
    if not config.guided:
        guide_params = None
    venv: VecEnv = make_vec_env(mixture, n_envs, seed, vec_env, config, guide_params)
    if config.frame_stack > 1:
        venv = VecFrameStack(venv, n_stack=config.frame_stack)
    meta = PolicyMeta(algo=config.algo, frame_stack=config.frame_stack)
    if config.normalize_reward:
        venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=config.gamma)
    callbacks: list[BaseCallback] = [SuccessRateCallback()]
    curriculum_log = CurriculumLog() if config.curriculum == "learnability" else None
    if curriculum_log is not None:
        callbacks.append(curriculum_log)
    evaluation = None
    if evaluate:
        per_suite = -(-config.eval_episodes // len(mixture))
        evaluation = HeldOutEval([name for name, _ in mixture], eval_seeds(per_suite),
                                 config.eval_freq, best_path, guide_params, config.residual,
                                 meta, ShieldParams() if config.shield else None)
        callbacks.append(evaluation)
    limit = WallClockLimit(max_wall_s) if max_wall_s is not None else None
    if limit is not None:
        callbacks.append(limit)
    start = time.perf_counter()
    try:
        model = build_model(venv, config, seed, tensorboard_log, verbose)
        if init is not None:
            try:
                model.set_parameters(str(init), exact_match=True, device="cpu")
            except Exception as error:  # a different network fails in many ways
                raise ValueError(f"init: expected a model with this run's network, got "
                                 f"{init} that does not fit ({type(error).__name__}: "
                                 f"{error})") from None
        model.learn(total_timesteps=timesteps, callback=CallbackList(callbacks),
                    progress_bar=progress_bar, tb_log_name=out_path.stem)
        model.save(out_path)
    finally:
        venv.close()
    for saved in (out_path, best_path):
        if saved is not None and saved.is_file():
            write_policy_meta(saved, meta)
            if guide_params is not None:
                write_guide_meta(saved, guide_params, config.residual,
                                 ShieldParams() if config.shield else None)
    result = TrainResult(
        path=out_path, best_path=best_path, env_id=label, seed=seed, n_envs=n_envs,
        vec_env=vec_env, timesteps_requested=timesteps, timesteps=int(model.num_timesteps),
        wall_time_s=time.perf_counter() - start,
        stopped_by_wall_clock=bool(limit is not None and limit.stopped),
        config=config.to_dict(), curve=list(evaluation.curve) if evaluation else [],
        eval_suites=len(mixture),
        command=command or (f"iapf-nav train --algo ppo --env {label} --timesteps {timesteps}"
                            f" --n-envs {n_envs} --seed {seed} --out {out_path}"
                            + f" --vec {vec_env}" + (" --guided" if config.guided else "")
                            + (" --residual" if config.residual else "")
                            + (" --shield" if config.shield else "")
                            + (f" --frame-stack {config.frame_stack}"
                               if config.frame_stack > 1 else "")
                            + (" --recurrent" if config.algo == "recurrent_ppo" else "")
                            + (f" --curriculum {config.curriculum}"
                               if config.curriculum != "none" else "")
                            + (f" --init {init}" if init is not None else "")))
    if write_record:
        extra = ""
        if curriculum_log is not None and curriculum_log.history:
            extra = _curriculum_table(curriculum_log) + "\n\n"
        if guide_params is not None:
            from agents.rl.guided import GUIDE_LAYOUT_VERSION, params_to_dict

            shield = json.dumps(dataclasses.asdict(ShieldParams())) if config.shield else "none"
            extra += (f"Guided (`ppo-guided`, observation layout version {GUIDE_LAYOUT_VERSION}"
                      f", residual {str(config.residual).lower()}, shield `{shield}`)"
                      f"; global layer parameters (also stored in the zip): "
                      f"`{json.dumps(params_to_dict(guide_params))}`")
        write_training_record(result, out_path.with_suffix(".md"), extra)
    return result


def _curriculum_table(log: CurriculumLog, rows: int = 12) -> str:
    """The curriculum's draw probabilities at about ``rows`` evenly spaced rollouts."""
    history = log.history
    picks = sorted({round(i * (len(history) - 1) / max(rows - 1, 1)) for i in range(rows)})
    names = [suite.removeprefix("IAPF-Nav-").removesuffix("-v0").lower()
             for suite in log.suites]
    names = ["paper" if name == "v0" else name for name in names]
    lines = ["## Curriculum (learnability): draw probability per suite", "",
             "| timesteps | " + " | ".join(names) + " |",
             "|---:|" + "---:|" * len(names)]
    for index in picks:
        steps, probabilities = history[index]
        lines.append(f"| {steps:,} | " + " | ".join(f"{p:.2f}" for p in probabilities) + " |")
    return "\n".join(lines)


def _progress_bar_available() -> bool:
    return all(importlib.util.find_spec(name) is not None for name in ("tqdm", "rich"))


def write_training_record(result: TrainResult, path: Path, extra: str = "") -> None:
    """The training record beside the model: command, seed, timesteps, wall time, config and
    the curve (a table, and a PNG if matplotlib is installed)."""
    first_train = training_seed(result.seed, 0)
    first_eval = eval_seeds(1)[0]
    per_suite = -(-int(result.config["eval_episodes"]) // result.eval_suites)
    suites = f" of each of the {result.eval_suites} suites" if result.eval_suites > 1 else ""
    lines = [f"# PPO on {result.env_id}: training record", "",
             f"- command: `{result.command}`",
             f"- seed: {result.seed} (training workers first reset with seeds "
             f"{first_train}..{first_train + result.n_envs - 1}; periodic evaluation on seeds "
             f"{first_eval}..{first_eval + per_suite - 1}{suites})",
             f"- timesteps: {result.timesteps:,} (asked {result.timesteps_requested:,}"
             + ("; stopped by the wall-clock limit" if result.stopped_by_wall_clock else "")
             + ")",
             f"- wall time: {result.wall_time_s / 60:.1f} min ({result.n_envs} envs, "
             f"{result.vec_env}), {result.timesteps / max(result.wall_time_s, 1e-9):,.0f} "
             f"env-steps/s including evaluations",
             f"- hyper-parameters: `{json.dumps(result.config)}`", "",
             "## Training curve (periodic evaluation, deterministic policy)", "",
             "| timesteps | success rate | collision rate | mean reward | mean steps |",
             "|---:|---:|---:|---:|---:|"]
    for point in result.curve:
        lines.append(f"| {int(point['timesteps']):,} | {point['success_rate']:.2f} | "
                     f"{point['collision_rate']:.2f} | {point['mean_reward']:.2f} | "
                     f"{point['mean_steps']:.0f} |")
    png = path.with_name(path.stem + "_curve.png")
    if result.curve and _plot_curve(result.curve, png):
        lines += ["", f"![training curve]({png.name})"]
    if extra:
        lines += ["", extra]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_training_curve(path: str | Path) -> list[dict[str, float]]:
    """The training curve table of a record written by :func:`write_training_record`.

    :returns: one dict per row: ``timesteps``, ``success_rate``, ``collision_rate``,
        ``mean_reward``, ``mean_steps``.
    :raises ValueError: the file has no such table.
    """
    keys = ("timesteps", "success_rate", "collision_rate", "mean_reward", "mean_steps")
    rows: list[dict[str, float]] = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    header = "| timesteps | success rate |"
    if not any(line.startswith(header) for line in lines):
        raise ValueError(f"{path}: expected a training record with a '{header} ...' table, "
                         f"got none")
    inside = False
    for line in lines:
        if line.startswith(header):
            inside = True
            continue
        if inside and line.startswith("|---"):
            continue
        if inside and line.startswith("|"):
            cells = [cell.strip().replace(",", "") for cell in line.strip("|").split("|")]
            rows.append({key: float(cell) for key, cell in zip(keys, cells, strict=True)})
        elif inside:
            break
    return rows


def _plot_curve(curve: Sequence[Mapping[str, float]], path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    steps = [point["timesteps"] for point in curve]
    figure, axis = plt.subplots(figsize=(6, 3.2), dpi=100)
    axis.plot(steps, [p["success_rate"] for p in curve], marker="o", label="success")
    axis.plot(steps, [p["collision_rate"] for p in curve], marker="x", label="collision")
    axis.set_xlabel("env steps")
    axis.set_ylabel("rate on held-out seeds")
    axis.set_ylim(0, 1)
    axis.grid(alpha=0.3)
    axis.legend(loc="center right")
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)
    return True


# -- loading and the policy wrapper ---------------------------------------------------------
def load_ppo(path: str | Path) -> Any:
    """Load a model saved by :func:`train_ppo` (on the CPU): a ``PPO``, or an sb3-contrib
    ``RecurrentPPO`` where the zip's :mod:`agents.rl.memory` record says so.

    :raises FileNotFoundError: no file at ``path``.
    :raises ValueError: the file is not a loadable stable-baselines3 PPO zip.
    """
    model_path = Path(path)
    if not model_path.is_file():
        raise FileNotFoundError(f"expected a trained PPO model file, got no file at "
                                f"{model_path}")
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"expected a stable-baselines3 PPO model zip at {model_path}, got a "
                         f"file that is not a zip archive ({model_path.stat().st_size} bytes)")
    meta = read_policy_meta(model_path)
    algo: Any = PPO
    if meta.recurrent:
        from sb3_contrib import RecurrentPPO  # the rl extra

        algo = RecurrentPPO
    try:
        return algo.load(model_path, device="cpu")
    except Exception as error:  # a damaged zip fails in many ways
        raise ValueError(f"expected a stable-baselines3 PPO model at {model_path}, got one "
                         f"that does not load ({type(error).__name__}: {error})") from None


class PPOPolicy:
    """A PPO (or recurrent PPO) model behind the project's policy interface
    (:mod:`agents.planners.policy`). Its memory (frame stack, recurrent state;
    :mod:`agents.rl.memory`) is carried across the steps of an episode and cleared by
    :meth:`reset`.

    :param model: a model path (loaded with :func:`load_ppo`, its record read) or a loaded
        model.
    :param meta: how the model runs; read from the zip for a path, else by default a
        ``RecurrentPPO`` is recurrent and nothing is stacked.
    """

    def __init__(self, model: str | Path | Any, meta: PolicyMeta | None = None) -> None:
        if isinstance(model, (str, Path)):
            loaded = load_ppo(model)  # raises for a missing or broken file
            meta = meta or read_policy_meta(model)
            model = loaded
        self.model = model
        self.meta = meta or PolicyMeta(algo="recurrent_ppo" if _is_recurrent(model) else "ppo")
        self._reset_called = False
        self._runner = EpisodeRunner(self.model, self.meta)

    def reset(self, info: Mapping[str, Any]) -> None:
        """Episode start: the memory is cleared (``predict`` before the first ``reset``
        raises, as for every policy)."""
        self._reset_called = True
        self._runner.clear()

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action in [-1, 1]^2 (shape (2,), or (1, 2) for a (1, n) observation).

        :raises RuntimeError: if :meth:`reset` was never called, as for every policy
            (:mod:`agents.planners.policy`).
        """
        if not self._reset_called:
            raise RuntimeError("predict: expected reset(info) after env.reset, got no episode")
        flat, batched = single_observation(observation)
        action = self._runner.act(flat, deterministic)
        return (action.reshape(1, -1) if batched else action.reshape(-1)), None


def success_summary(path: str | Path, env_id: str, seeds: Sequence[int]) -> dict[str, Any]:
    """Load ``path`` and evaluate it on ``seeds`` as its zip records it (frame stack, and for a
    ``ppo-guided`` model the layer, residual and shield): :func:`rates` plus the seeds."""
    from agents.rl.guided import GUIDE_MEMBER, read_guide

    with zipfile.ZipFile(path) as archive:
        guide = read_guide(path) if GUIDE_MEMBER in archive.namelist() else None
    outcomes = evaluate_model(load_ppo(path), env_id, seeds, meta=read_policy_meta(path),
                              guide_params=guide.params if guide else None,
                              residual=guide.residual if guide else False,
                              shield=guide.shield if guide else None)
    return {"env_id": env_id, "seeds": [int(s) for s in seeds], **rates(outcomes),
            "failures": [{"seed": o.seed, "collision": o.collision} for o in outcomes
                         if not o.success]}

