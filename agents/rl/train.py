"""Training: :func:`train_ppo` builds the training envs (:mod:`agents.rl.envs`), the model
(:mod:`agents.rl.model`) and the callbacks (:mod:`agents.rl.callbacks`), trains, saves the model
with its records (:mod:`agents.rl.memory`, :mod:`agents.rl.guided`) and writes the training
record (:mod:`agents.rl.record`).

This module imports torch and stable-baselines3 at the top; import it lazily (inside a command)
so the rest of the project works without the ``rl`` extra.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import time
import warnings
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecEnv, VecFrameStack, VecNormalize

from agents.planners.global_layer import GlobalLayerParams
from agents.planners.safety import ShieldParams
from agents.rl.callbacks import CurriculumLog, HeldOutEval, SuccessRateCallback, WallClockLimit
from agents.rl.config import PPOConfig, eval_seeds, mixture_label
from agents.rl.envs import EnvSpec, _as_mixture, make_vec_env
from agents.rl.guided import write_guide_meta
from agents.rl.memory import PolicyMeta, read_policy_meta, write_policy_meta
from agents.rl.model import build_model
from agents.rl.record import TrainResult, _curriculum_table, write_training_record

__all__ = ["train_ppo"]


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


def _progress_bar_available() -> bool:
    return all(importlib.util.find_spec(name) is not None for name in ("tqdm", "rich"))
