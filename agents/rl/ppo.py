"""PPO on IAPF-Nav: the facade of the modules that train, load and evaluate it.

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
direction and distance (:class:`agents.rl.features.GoalFeatures`), is computed inside the policy
network and saved with it, so ``PPO.load`` alone or :func:`agents.rl.loading.load_ppo` (as in
:func:`agents.evaluation.harness.learned_policy`) give the same actions at evaluation as in
training.

One job per module, each importable alone:

- :mod:`agents.rl.features`: :class:`GoalFeatures`, the policy's input (saved with the model).
- :mod:`agents.rl.shaping`: :class:`ProximityPenalty`, the training-time shaping of one env.
- :mod:`agents.rl.envs`: :func:`make_vec_env`, the seeded training envs (``VEC_ENV_KINDS``,
  ``EnvSpec``: an env id or a mixture).
- :mod:`agents.rl.model`: :func:`build_model`, a fresh PPO or RecurrentPPO from the config.
- :mod:`agents.rl.evaluate`: :func:`evaluate_model`, :func:`rates` and :func:`success_summary`,
  evaluation on fixed seeds (:class:`EpisodeOutcome` per episode).
- :mod:`agents.rl.callbacks`: :class:`SuccessRateCallback`, :class:`CurriculumLog`,
  :class:`HeldOutEval` and :class:`WallClockLimit`, the training callbacks.
- :mod:`agents.rl.record`: :class:`TrainResult`, :func:`write_training_record` and
  :func:`read_training_curve`, the training record.
- :mod:`agents.rl.loading`: :func:`load_ppo` and :class:`PPOPolicy`, a saved model and the
  policy interface around it. It imports neither this module nor :mod:`agents.rl.train`, so
  :mod:`agents.rl.guided` loads its models from it without an import circle.
- :mod:`agents.rl.train`: :func:`train_ppo`, which puts them together.

This module only re-exports those names, so ``from agents.rl.ppo import X`` keeps working; it
must keep ``GoalFeatures``, which the models saved before the split (the shipped ones in
``models/``) pickle as ``agents.rl.ppo.GoalFeatures``. It imports torch and stable-baselines3;
import it lazily (inside a command) so the rest of the project works without the ``rl`` extra.
"""

from __future__ import annotations

from agents.rl.callbacks import CurriculumLog, HeldOutEval, SuccessRateCallback, WallClockLimit
from agents.rl.envs import VEC_ENV_KINDS, EnvSpec, make_vec_env
from agents.rl.evaluate import EpisodeOutcome, evaluate_model, rates, success_summary
from agents.rl.features import GoalFeatures
from agents.rl.loading import PPOPolicy, load_ppo
from agents.rl.model import build_model
from agents.rl.record import TrainResult, read_training_curve, write_training_record
from agents.rl.shaping import ProximityPenalty
from agents.rl.train import train_ppo

__all__ = [
    "VEC_ENV_KINDS",
    "CurriculumLog",
    "EnvSpec",
    "EpisodeOutcome",
    "GoalFeatures",
    "HeldOutEval",
    "PPOPolicy",
    "ProximityPenalty",
    "SuccessRateCallback",
    "TrainResult",
    "WallClockLimit",
    "build_model",
    "evaluate_model",
    "load_ppo",
    "make_vec_env",
    "rates",
    "read_training_curve",
    "success_summary",
    "train_ppo",
    "write_training_record",
]
