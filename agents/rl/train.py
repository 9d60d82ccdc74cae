"""Training: :func:`train_ppo` builds the training envs (:mod:`agents.rl.envs`), the model
(:mod:`agents.rl.model`) and the callbacks (:mod:`agents.rl.callbacks`), trains, saves the model
with its records (:mod:`agents.rl.memory`, :mod:`agents.rl.guided`) and writes the training
record (:mod:`agents.rl.record`).

This module imports torch and stable-baselines3 at the top; import it lazily (inside a command)
so the rest of the project works without the ``rl`` extra.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import json
import os
import tempfile
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecEnv, VecFrameStack, VecNormalize

from agents.planners.global_layer import GlobalLayerParams
from agents.planners.safety import ShieldParams
from agents.rl.callbacks import CurriculumLog, HeldOutEval, SuccessRateCallback, WallClockLimit
from agents.rl.config import PPOConfig, eval_seeds, mixture_label
from agents.rl.envs import EnvSpec, _as_mixture, is_diff, make_vec_env
from agents.rl.guided import check_guide_params, write_guide_meta
from agents.rl.loading import _check_sizes
from agents.rl.memory import PolicyMeta, read_policy_meta, write_policy_meta
from agents.rl.model import build_model
from agents.rl.record import (
    TrainResult,
    _curriculum_table,
    check_record_path,
    temporary_path,
    write_training_record,
)
from iapf_gym.env import IAPFNavEnv
from iapf_gym.env_kwargs import check_env_kwargs, env_kwargs_json

__all__ = ["train_ppo"]


def train_ppo(env_id: EnvSpec = "IAPF-Nav-v0", timesteps: int = 1_000_000,
              n_envs: int | None = None,
              seed: int = 0, out: str | Path = "models/ppo_iapf_nav.zip",
              vec_env: str = "native", config: PPOConfig | None = None,
              guide_params: GlobalLayerParams | None = None,
              progress_bar: bool = True, tensorboard_log: str | None = "runs",
              evaluate: bool = True, max_wall_s: float | None = None,
              init: str | Path | None = None,
              write_record: bool = True, command: str = "", verbose: int = 0,
              env_kwargs: Mapping[str, Any] | None = None) -> TrainResult:
    """Train PPO on ``env_id`` and save it to ``out`` (a ``.zip``).

    Same ``seed`` and settings, same model (env seeds, torch and action-space seeds are all
    derived from it; see :mod:`agents.rl.config`).

    :param env_id: a registered env (``IAPF-Nav-v0`` ...), or a mixture ``((id, weight),
        ...)``: workers split by weight; the periodic evaluation runs every id on
        ``ceil(eval_episodes / len(mixture))`` seeds each.
    :param timesteps: env steps in total (over all envs).
    :param n_envs: parallel envs; overrides ``config.n_envs`` (``None``: the config's). With
        fewer envs than the minibatch needs (``n_steps * n_envs < batch_size``) the minibatch
        is the whole rollout.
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
    :param env_kwargs: passed to every training and evaluation env (``gym.make`` and the
        native vector env), checked first (:func:`iapf_gym.env_kwargs.check_env_kwargs`):
        ``{"sensor_noise": "realistic"}``, ``{"kinematics": "diff"}``; kept in the record.
    """
    # everything is checked before the first step: the settings, the envs, the output paths
    # (a model trained for an hour and then not saved is lost) and the run to start from
    config = config or PPOConfig()
    n_envs = config.n_envs if n_envs is None else n_envs
    config = config.replace(n_envs=n_envs)
    if not isinstance(timesteps, int) or isinstance(timesteps, bool) or timesteps < 1:
        raise ValueError(f"timesteps: expected a positive integer, got {timesteps!r}")
    mixture = _as_mixture(env_id)
    _check_env_ids(mixture)
    env_kwargs = check_env_kwargs(env_kwargs)
    if config.curriculum == "learnability" and len(mixture) < 2:
        raise ValueError("curriculum: expected a mixture of at least two env ids for "
                         "'learnability' (--env A,B), got one")
    if config.guided and guide_params is None:
        guide_params = GlobalLayerParams()
    if not config.guided:
        guide_params = None
    if guide_params is not None:
        check_guide_params(guide_params)  # what read_guide would refuse at load
    shield = ShieldParams() if config.shield else None
    out_path = Path(out)
    if out_path.suffix != ".zip":
        raise ValueError(f"out: expected a path ending in .zip, got {str(out_path)!r}")
    best_path = out_path.with_name(out_path.stem + "_best.zip") if evaluate else None
    if init is not None:
        init = Path(init)
        if not init.is_file():
            raise FileNotFoundError(f"init: expected a model zip to start from, got no file at "
                                    f"{init}")
        _check_sizes(init)  # set_parameters reads the whole zip
        init_meta = read_policy_meta(init)
        if (init_meta.algo, init_meta.frame_stack) != (config.algo, config.frame_stack):
            raise ValueError(f"init: expected a {config.algo} model with frame stack "
                             f"{config.frame_stack}, got {init_meta.algo} with "
                             f"{init_meta.frame_stack} at {init}")
    if config.batch_size > config.n_steps * n_envs:  # a small run: one minibatch per epoch
        config = config.replace(batch_size=config.n_steps * n_envs)
    if (config.n_steps * n_envs) % config.batch_size:
        raise ValueError(f"batch_size: expected a divisor of n_steps * n_envs = "
                         f"{config.n_steps * n_envs}, got {config.batch_size}")
    _check_out(out_path, best_path, write_record)  # last: it creates the folder
    if progress_bar and not _progress_bar_available():
        warnings.warn("progress_bar: expected tqdm and rich (pip install 'iapf-gym[rl]'), got "
                      "them missing; training without a progress bar", stacklevel=2)
        progress_bar = False

    diff = is_diff((name for name, _ in mixture), env_kwargs)
    # the record names the head used, not "auto"
    config = config.resolve_action_head(diff)
    label = mixture_label(mixture)
    venv: VecEnv = make_vec_env(mixture, n_envs, seed, vec_env, config, guide_params,
                                env_kwargs)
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
        assert best_path is not None
        evaluation = _AtomicBestEval(
            best_path, functools.partial(_finish_zip, meta=meta, guide_params=guide_params,
                                         residual=config.residual, shield=shield),
            [name for name, _ in mixture], eval_seeds(per_suite), config.eval_freq,
            temporary_path(best_path), guide_params, config.residual, meta, shield,
            env_kwargs)
        callbacks.append(evaluation)
    limit = WallClockLimit(max_wall_s) if max_wall_s is not None else None
    if limit is not None:
        callbacks.append(limit)
    start = time.perf_counter()
    try:
        model = build_model(venv, config, seed, tensorboard_log, verbose, diff=diff)
        if init is not None:
            try:
                _load_init(model, init, config.near_range)
            except Exception as error:  # a different network fails in many ways
                raise ValueError(f"init: expected a model with this run's network, got "
                                 f"{init} that does not fit ({type(error).__name__}: "
                                 f"{_first_line(error)})") from None
        model.learn(total_timesteps=timesteps, callback=CallbackList(callbacks),
                    progress_bar=progress_bar, tb_log_name=out_path.stem)
    finally:
        venv.close()
        if evaluation is not None:
            evaluation.discard()
    _save_model(model, out_path, functools.partial(
        _finish_zip, meta=meta, guide_params=guide_params, residual=config.residual,
        shield=shield))
    result = TrainResult(
        path=out_path, best_path=best_path, env_id=label, seed=seed, n_envs=n_envs,
        vec_env=vec_env, timesteps_requested=timesteps, timesteps=int(model.num_timesteps),
        wall_time_s=time.perf_counter() - start,
        stopped_by_wall_clock=bool(limit is not None and limit.stopped),
        config=config.to_dict(), curve=list(evaluation.curve) if evaluation else [],
        eval_suites=len(mixture), env_kwargs=env_kwargs_json(env_kwargs),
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
                            + (f" --init {init}" if init is not None else "")
                            + "".join(f" --env-kwarg '{key}={json.dumps(value)}'"
                                      for key, value in env_kwargs_json(env_kwargs).items())))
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
        record = out_path.with_suffix(".md")
        try:
            write_training_record(result, record, extra)
        except OSError as error:
            raise OSError(error.errno, f"saved the model to {out_path}, but could not write its "
                                       f"training record {record} ({error.strerror or error}); "
                                       f"the old record, if any, is kept") from None
    return result


def _load_init(model: Any, init: Path, near_range: float) -> None:
    """``init``'s weights (and optimiser) into ``model``, the zip read once; a model without
    the near-range features starting a run with them is grafted
    (:func:`agents.rl.graft.graft_parameters`)."""
    from stable_baselines3.common.save_util import load_from_zip_file

    from agents.rl.graft import graft_parameters, saved_near_range

    data, params, _ = load_from_zip_file(str(init), device="cpu")
    saved = saved_near_range(data)
    if near_range > 0 and saved == 0:
        graft_parameters(model, params)
        return
    if saved != near_range:
        raise ValueError(f"near_range {near_range:g}: expected a model with the same near "
                         f"features, got one with near_range {saved:g}")
    model.set_parameters(params, exact_match=True, device="cpu")


def _first_line(error: BaseException, limit: int = 200) -> str:
    """An exception's message on one line, cut to about ``limit`` characters (a state dict
    that does not fit lists every key, over a dozen lines)."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    text = " ".join(" ".join(lines).split())
    return text if len(text) <= limit else text[:limit] + "..."


def _check_env_ids(mixture: tuple[tuple[str, float], ...]) -> None:
    """Every id registered and an IAPF-Nav env (its entry point an
    :class:`iapf_gym.env.IAPFNavEnv`): the policy, the shaping and the evaluation read the
    IAPF-Nav observation layout (goal offset, velocity, lidar ranges) and send its 2-D action.

    :raises ValueError: naming the ids."""
    unknown = [name for name, _ in mixture if name not in gym.registry]
    if unknown:
        raise ValueError(f"env_id: expected registered env ids, got unknown {unknown}")
    for name, _ in mixture:
        entry_point = gym.spec(name).entry_point
        try:
            creator = load_env_creator(entry_point) if isinstance(entry_point, str) \
                else entry_point
        except Exception:  # an entry point that does not import is not IAPF-Nav's either
            creator = None
        if not (isinstance(creator, type) and issubclass(creator, IAPFNavEnv)):
            raise ValueError(f"env_id: expected an IAPF-Nav env id (the IAPF-Nav observation "
                             f"layout: goal offset, velocity, lidar; e.g. IAPF-Nav-v0), got "
                             f"{name!r} (entry point {entry_point!r})")


def _check_out(out_path: Path, best_path: Path | None, write_record: bool) -> None:
    """Before the first step: the model (and best-model) path is no folder, its folder can be
    created and written (a file is created there and removed), and the training record would
    replace nothing but a record of ours (:func:`agents.rl.record.check_record_path`).

    :raises ValueError: naming the path."""
    for target in (out_path, best_path):
        if target is not None and target.is_dir():
            raise ValueError(f"out: expected a model file path, got a folder at {target}")
    folder = out_path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=f".{out_path.name}.",
                                         suffix=".tmp"):
            pass
    except OSError as error:
        raise ValueError(f"out: expected a folder where the model can be written, got "
                         f"{folder} ({error.strerror or type(error).__name__})") from None
    if write_record:
        check_record_path(out_path.with_suffix(".md"))


def _finish_zip(path: Path, meta: PolicyMeta, guide_params: GlobalLayerParams | None,
                residual: bool, shield: ShieldParams | None) -> None:
    """Add the project's records to the model zip at ``path`` (a temporary file)."""
    write_policy_meta(path, meta)
    if guide_params is not None:
        write_guide_meta(path, guide_params, residual, shield)


def _save_model(model: Any, path: Path, finish: Callable[[Path], None]) -> None:
    """Save ``model`` to ``path`` atomically: to a temporary file in the same folder (through
    a file object, so stable-baselines3's own path handling, which renames a folder to
    ``<path>_2`` and recursed on a missing one, never runs), then ``finish`` it (the project's
    records) and ``os.replace`` it into place.

    :raises OSError: on one line (no "(None)"), saying the old file is kept; the temporary
        file is removed."""
    temporary = temporary_path(path)
    try:
        with open(temporary, "wb") as stream:
            model.save(stream)
        finish(temporary)
        with open(temporary, "rb+") as stream:
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except OSError as error:
        kept = f"the model already at {path} is kept as it was" if path.exists() else \
            "nothing was written there"
        raise OSError(error.errno, f"could not save the model to {path} "
                                   f"({error.strerror or error}); {kept}") from None
    finally:
        temporary.unlink(missing_ok=True)


class _AtomicBestEval(HeldOutEval):
    """:class:`agents.rl.callbacks.HeldOutEval` whose best model is saved to a temporary file
    (its ``best_path``), given the project's records (``finish``) and put in place at
    ``final`` with ``os.replace``: ``<stem>_best.zip`` is always a whole model with its records,
    also while training runs. A failure to write it (a full disk) warns and keeps the old best
    model; training goes on."""

    def __init__(self, final: Path, finish: Callable[[Path], None], *args: Any,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.final = final
        self.finish = finish

    def run_eval(self) -> dict[str, float]:
        before = self.best
        temporary = self.best_path
        try:
            summary = super().run_eval()
            if self.best != before and temporary is not None and temporary.is_file():
                self.finish(temporary)
                os.replace(temporary, self.final)
        except OSError as error:
            self.best = before  # not saved: a later model as good may take its place
            warnings.warn(f"could not save the best model to {self.final} "
                          f"({error.strerror or error}); the one there is kept", stacklevel=2)
            summary = self.curve[-1]
        finally:
            if temporary is not None:
                temporary.unlink(missing_ok=True)
        return summary

    def discard(self) -> None:
        """Remove the temporary file a failure may have left."""
        if self.best_path is not None:
            self.best_path.unlink(missing_ok=True)


def _progress_bar_available() -> bool:
    return all(importlib.util.find_spec(name) is not None for name in ("tqdm", "rich"))
