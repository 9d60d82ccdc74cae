"""The training envs: :func:`make_vec_env` builds ``n_envs`` seeded copies of an env id or a
mixture of ids (with the learnability curriculum, :mod:`agents.rl.curriculum`) behind
``VecMonitor``, on the native vector env (:class:`agents.rl.vec.NativeVecEnv`) or on
``DummyVecEnv`` / ``SubprocVecEnv`` over single envs, with :class:`agents.rl.config.PPOConfig`'s
reward shaping (:class:`agents.rl.shaping.ProximityPenalty`) and, for a guided policy, the guide
entries (:class:`agents.rl.guided.GuidedObservation`).

This module imports stable-baselines3 at the top; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor

import iapf_gym  # registers the envs; RewardWeights for the training-time shaping
from agents.planners.global_layer import GlobalLayerParams
from agents.planners.safety import ShieldParams
from agents.rl.config import PPOConfig, allocate_envs, training_seed
from agents.rl.curriculum import Curriculum, SuiteSampler
from agents.rl.guided import GuidedObservation
from agents.rl.guided_vec import VecGuidedObservation
from agents.rl.shaping import ProximityPenalty
from agents.rl.vec import NativeVecEnv, VecProximityPenalty
from iapf_gym.vector import IAPFNavVectorEnv

__all__ = ["VEC_ENV_KINDS", "EnvSpec", "is_diff", "lidar_start", "make_vec_env"]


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


def _env_factory(env_id: str, config: PPOConfig | None = None,
                 guide_params: GlobalLayerParams | None = None,
                 env_kwargs: Mapping[str, Any] | None = None) -> Callable[[], gym.Env]:
    """A training env: ``env_id`` with ``env_kwargs`` and ``config``'s reward shaping (none if
    ``None``), and the guide entries outermost if ``config.guided`` (layer ``guide_params``)."""
    kwargs = dict(env_kwargs or {})

    def make() -> gym.Env:
        importlib.import_module("iapf_gym")  # a fresh worker process must register the envs
        if config is None:
            return gym.make(env_id, **kwargs)
        env = gym.make(env_id, **kwargs, reward_weights=iapf_gym.RewardWeights(
            collision=config.collision_weight, time=config.time_weight))
        if config.proximity_weight > 0 or config.approach_weight > 0:
            env = ProximityPenalty(env, config.proximity_weight, config.proximity_margin,
                                   config.robot_radius, config.lidar_scale,
                                   lidar_start(env.observation_space.shape[0],
                                               env.unwrapped.lidar.config.n_beams),
                                   config.approach_weight, config.approach_margin)
        if config.guided:
            env = GuidedObservation(env, guide_params, config.residual,
                                    ShieldParams() if config.shield else None)
        return env

    return make


def make_vec_env(env_id: EnvSpec, n_envs: int, seed: int, vec_env: str = "native",
                 config: PPOConfig | None = None,
                 guide_params: GlobalLayerParams | None = None,
                 env_kwargs: Mapping[str, Any] | None = None) -> VecEnv:
    """``n_envs`` copies of ``env_id`` behind ``VecMonitor``, seeded by the training scheme
    (env ``i`` first resets with :func:`agents.rl.config.training_seed` ``+ i``).

    ``env_id`` may be a mixture ``((id, weight), ...)``: each id then runs on its weight's
    share of the ``n_envs`` workers (:func:`agents.rl.config.allocate_envs`), on the native
    vector env too (one batched env, each env drawing from its own suite: ``scenario`` as a
    per-env list, :class:`iapf_gym.vector.IAPFNavVectorEnv`). The learnability curriculum,
    which moves workers between suites episode by episode, needs single envs (``vec_env``
    dummy or subproc). ``config.guided`` runs one global layer per env on either
    (:class:`agents.rl.guided_vec.VecGuidedObservation` on the native env).

    :param vec_env: ``"native"`` (the env's own vector env, one process, batched; IAPF-Nav
        ids only), ``"dummy"`` (single envs in this process) or ``"subproc"`` (a process per
        env).
    :param config: its reward shaping (``collision_weight``, ``time_weight``, ``proximity_*``,
        ``approach_*``) is applied to these training envs; ``None``: the unmodified env.
        Evaluation never uses it.
    :param env_kwargs: passed to every env, on top of each id's registered kwargs
        (``sensor_noise``, ``kinematics``, ...: ``iapf-nav train --env-kwarg``)."""
    if vec_env not in VEC_ENV_KINDS:
        raise ValueError(f"vec_env: expected one of {list(VEC_ENV_KINDS)}, got {vec_env!r}")
    if not isinstance(n_envs, int) or isinstance(n_envs, bool) or n_envs < 1:
        raise ValueError(f"n_envs: expected a positive integer, got {n_envs!r}")
    mixture = _as_mixture(env_id)
    unknown = [name for name, _ in mixture if name not in gym.registry]
    if unknown:
        raise ValueError(f"env_id: expected registered env ids, got unknown {unknown}")
    guided = config is not None and config.guided
    curriculum = config is not None and config.curriculum != "none"
    if vec_env == "native" and curriculum:
        raise ValueError(f"vec_env: expected 'dummy' or 'subproc' for a curriculum (one suite "
                         f"sampler per worker), got {vec_env!r}")
    venv: VecEnv
    if vec_env == "native":
        venv = _native_vec_env(allocate_envs(mixture, n_envs), config, env_kwargs)
        if guided:  # one global layer per env, behind the adapter
            assert config is not None
            venv = VecGuidedObservation(venv, guide_params, config.residual,
                                        ShieldParams() if config.shield else None)
    elif config is not None and config.curriculum == "learnability":
        if len(mixture) < 2:
            raise ValueError("curriculum: expected a mixture of at least two env ids for "
                             "'learnability', got one")
        curriculum = Curriculum([name for name, _ in mixture],
                                [weight for _, weight in mixture])
        suite_factories = [_env_factory(name, config, guide_params, env_kwargs)
                           for name, _ in mixture]
        factories = [functools.partial(SuiteSampler, curriculum, suite_factories)
                     for _ in range(n_envs)]
        venv = (SubprocVecEnv(factories) if vec_env == "subproc"
                else DummyVecEnv(factories))  # type: ignore[arg-type]
    else:
        factories = [_env_factory(name, config, guide_params, env_kwargs)
                     for name in allocate_envs(mixture, n_envs)]
        venv = (SubprocVecEnv(factories) if vec_env == "subproc"
                else DummyVecEnv(factories))  # type: ignore[arg-type]
    venv.seed(training_seed(seed, 0))  # env i gets training_seed(seed, 0) + i
    return VecMonitor(venv)


def is_diff(env_ids: Iterable[str], env_kwargs: Mapping[str, Any] | None = None) -> bool:
    """Whether the first of ``env_ids`` runs the differential-drive robot: ``env_kwargs``'
    ``kinematics`` where given, else its registered one (the ``-Diff`` ids'); a mixture shares
    one robot."""
    if env_kwargs and env_kwargs.get("kinematics") is not None:
        return env_kwargs["kinematics"] == "diff"
    for env_id in env_ids:
        return gym.spec(env_id).kwargs.get("kinematics") == "diff"
    return False


def lidar_start(observation_size: int, n_beams: int) -> int:
    """The observation entry where the lidar begins: after the 4 entries of the holonomic
    robot's observation, or the 6 of the differential-drive robot's (its heading as cos, sin)."""
    return int(observation_size) - int(n_beams)


def _native_vec_env(env_ids: Sequence[str], config: PPOConfig | None,
                    env_kwargs: Mapping[str, Any] | None = None) -> VecEnv:
    """One native vector env (``SAME_STEP``, stable-baselines3's autoreset) with env ``i`` on
    ``env_ids[i]``'s scenario source; every id must be an IAPF-Nav id with the same
    arguments but its scenario (``env_kwargs`` go on top, as ``gym.make``'s would)."""
    kwargs: dict[str, Any] = {}
    sources = []
    for env_id in dict.fromkeys(env_ids):
        spec = gym.spec(env_id)
        if spec.vector_entry_point != "iapf_gym.vector:IAPFNavVectorEnv":
            raise ValueError(f"vec_env 'native': expected an IAPF-Nav env id (with the native "
                             f"vector env), got {env_id!r}; use 'dummy' or 'subproc'")
        others = {key: value for key, value in spec.kwargs.items() if key != "scenario"}
        if sources and others != kwargs:
            raise ValueError(f"vec_env 'native': expected the mixture's ids to differ only in "
                             f"their scenario, got {env_id!r} with {others}")
        kwargs = others
        sources.append(env_id)
    by_id = {env_id: gym.spec(env_id).kwargs.get("scenario", "paper") for env_id in sources}
    scenario: Any = by_id[env_ids[0]] if len(by_id) == 1 else [by_id[i] for i in env_ids]
    kwargs.update(env_kwargs or {})
    if config is not None:
        kwargs["reward_weights"] = iapf_gym.RewardWeights(collision=config.collision_weight,
                                                          time=config.time_weight)
    vector = IAPFNavVectorEnv(len(env_ids), autoreset_mode=AutoresetMode.SAME_STEP,
                              **{**kwargs, "scenario": scenario})
    venv: VecEnv = NativeVecEnv(vector)
    if config is not None and (config.proximity_weight > 0 or config.approach_weight > 0):
        venv = VecProximityPenalty(venv, config.proximity_weight, config.proximity_margin,
                                   config.robot_radius, config.lidar_scale,
                                   lidar_start(vector.single_observation_space.shape[0],
                                               vector.lidar.config.n_beams),
                                   config.approach_weight, config.approach_margin)
    return venv
