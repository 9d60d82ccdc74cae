"""``iapf-nav bench train``: PPO's env-steps/s on IAPF-Nav-v0 against CartPole-v1, one run.

Both envs are trained by the same PPO settings (:class:`agents.rl.config.PPOConfig`: the same
rollout, minibatch, epochs, network, vector env and worker count, and the same torch threads);
only the goal features, which need IAPF-Nav's observation, are left out for CartPole. Each env
gets one untimed warm-up rollout (worker start-up, first allocations), then
``rollouts`` timed rollouts and their updates; the runs alternate between the envs for
``repeats`` rounds and the medians are reported, so a busy, shared machine favours neither.

Beside the comparison on ``vec_env`` (``DummyVecEnv`` or ``SubprocVecEnv`` over single envs,
for both envs), IAPF-Nav is also trained through its native vector env
(:class:`agents.rl.vec.NativeVecEnv`) at each of ``native_envs`` (16 and 64 by default),
against CartPole with the same settings and the same number of envs on ``DummyVecEnv``
(stable-baselines3's in-process vector env; CartPole has no batched env with the
same-step resets PPO needs).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence
from typing import Any

from agents.rl.config import PPOConfig

NATIVE_ENVS = (16, 64)


def _ppo_steps_per_second(env_id: str, config: PPOConfig, vec_env: str, rollouts: int,
                          seed: int) -> float:
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.rl.envs import make_vec_env
    from agents.rl.model import build_model

    venv: Any = make_vec_env(env_id, config.n_envs, seed, vec_env)
    if config.normalize_reward:
        venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=config.gamma)
    try:
        model = build_model(venv, config, seed)
        per_rollout = config.n_steps * config.n_envs
        model.learn(total_timesteps=per_rollout)  # warm-up
        start = time.perf_counter()
        model.learn(total_timesteps=rollouts * per_rollout, reset_num_timesteps=False)
        elapsed = time.perf_counter() - start
    finally:
        venv.close()
    return rollouts * per_rollout / elapsed


def bench_train(env_id: str = "IAPF-Nav-v0", rollouts: int = 2, repeats: int = 1,
                n_envs: int | None = None, vec_env: str = "subproc",
                torch_threads: int | None = None, seed: int = 0,
                native_envs: Sequence[int] = NATIVE_ENVS, n_steps: int | None = None
                ) -> dict[str, Any]:
    """PPO training throughput on ``env_id`` and on CartPole-v1 with the same settings.

    :param rollouts: timed rollouts (each ``n_steps * n_envs`` env steps plus its update).
    :param repeats: alternating rounds; medians are reported.
    :param n_envs: vector envs (default: the config's).
    :param vec_env: ``"subproc"``, ``"dummy"`` or ``"native"`` for the main comparison
        (CartPole runs on ``"dummy"`` when it is ``"native"``).
    :param torch_threads: torch threads in the training process (default: the config's).
    :param native_envs: env counts for the native-vector-env rows (none: skip them).
    :param n_steps: rollout length per env (default: the config's 512).
    :returns: ``ppo_steps_per_s``, ``cartpole_ppo_steps_per_s`` and ``ratio`` (the first over
        the second: the share of PPO's CartPole throughput left on ``env_id``), and for each N
        of ``native_envs`` ``native_<N>_ppo_steps_per_s``, ``cartpole_<N>_ppo_steps_per_s`` and
        ``native_<N>_ratio`` (target >= 0.95 at N = 16) with ``native_<N>_round_ratios`` (each
        round's ratio), and the settings used.
    """
    if rollouts < 1 or repeats < 1:
        raise ValueError(f"rollouts and repeats: expected positive integers, got {rollouts}, "
                         f"{repeats}")
    if any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in native_envs):
        raise ValueError(f"native_envs: expected positive integers, got {list(native_envs)}")
    import torch

    config = PPOConfig()
    changes: dict[str, Any] = {}
    if n_envs is not None:
        changes["n_envs"] = n_envs
    if torch_threads is not None:
        changes["torch_threads"] = torch_threads
    if n_steps is not None:
        changes["n_steps"] = n_steps
        changes["batch_size"] = min(config.batch_size, n_steps)
    config = config.replace(**changes)
    torch.set_num_threads(config.torch_threads)
    cartpole_vec = "dummy" if vec_env == "native" else vec_env
    # (name, env id, config, vec env) of every measurement, run in alternating rounds
    runs = [("env", env_id, config, vec_env),
            ("cartpole", "CartPole-v1", config.replace(goal_features=False), cartpole_vec)]
    for size in native_envs:
        sized = config.replace(n_envs=size)
        runs += [(f"native_{size}", env_id, sized, "native"),
                 (f"cartpole_{size}", "CartPole-v1", sized.replace(goal_features=False),
                  "dummy")]
    rates: dict[str, list[float]] = {name: [] for name, *_ in runs}
    for repeat in range(repeats):
        for name, run_env, run_config, run_vec in runs:
            rates[name].append(_ppo_steps_per_second(run_env, run_config, run_vec, rollouts,
                                                     seed + repeat))
    medians = {name: statistics.median(values) for name, values in rates.items()}
    result: dict[str, Any] = {
        "env_id": env_id, "vec_env": vec_env, "cartpole_vec_env": cartpole_vec,
        "n_envs": config.n_envs, "n_steps": config.n_steps, "batch_size": config.batch_size,
        "n_epochs": config.n_epochs, "torch_threads": config.torch_threads,
        "timed_steps": rollouts * config.n_steps * config.n_envs, "repeats": repeats,
        "ppo_steps_per_s": medians["env"], "cartpole_ppo_steps_per_s": medians["cartpole"],
        "ratio": medians["env"] / medians["cartpole"]}
    for size in native_envs:
        result[f"native_{size}_ppo_steps_per_s"] = medians[f"native_{size}"]
        result[f"cartpole_{size}_ppo_steps_per_s"] = medians[f"cartpole_{size}"]
        result[f"native_{size}_ratio"] = medians[f"native_{size}"] / medians[f"cartpole_{size}"]
        # each round's own ratio (its two runs were back to back): steadier under a varying load
        result[f"native_{size}_round_ratios"] = [
            mine / theirs for mine, theirs in zip(rates[f"native_{size}"],
                                                  rates[f"cartpole_{size}"], strict=True)]
    return result
