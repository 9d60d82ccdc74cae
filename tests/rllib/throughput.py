"""RLlib PPO's throughput over the native vector env on a local Ray instance (issue 16's README
number): env steps per second of whole ``algo.train()`` iterations, of the env runner's sampling
alone, and of the native env alone with random actions, all at the same N.

    .venv-rllib/bin/python -m tests.rllib.throughput [--envs 64] [--iterations 4] \
        [--torch-threads 1]

The learner runs in this (the driver's) process, num_env_runners=0: on 2 loaded cores, torch's
default of one thread per core made each update 50x slower (threads spinning against other
processes), so the default here is one thread.

Not a test (pytest collects ``test_*.py`` only); ``make test-rllib`` builds the venv.
"""

from __future__ import annotations

import argparse
import time

import ray
import torch
from ray.rllib.algorithms.ppo import PPOConfig

import iapf_gym  # noqa: F401
from agents.bench.train import env_rate


def _native_rate(num_envs: int, steps: int) -> float:
    """The native env alone on RLlib's autoreset (NEXT_STEP), as ``bench train`` times it."""
    return env_rate("IAPF-Nav-v0", num_envs, steps * num_envs, seed=0,
                    autoreset_mode="NextStep", warm_up=False)


def _train_rate(config: PPOConfig, iterations: int) -> tuple[float, float]:
    """(env steps/s of train() iterations after a warm-up one, of sampling alone)."""
    algo = config.build_algo()
    try:
        algo.train()  # warm-up: the first iteration builds the learner's buffers
        steps, start = 0, time.perf_counter()
        for _ in range(iterations):
            result = algo.train()
            steps += int(result["env_runners"]["num_env_steps_sampled"])
        train = steps / (time.perf_counter() - start)
        runner = algo.env_runner
        sample_steps = 8 * runner.num_envs * 64
        start = time.perf_counter()
        episodes = runner.sample(num_timesteps=sample_steps, explore=True)
        sampled = sum(len(episode) for episode in episodes)
        return train, sampled / (time.perf_counter() - start)
    finally:
        algo.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--torch-threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.torch_threads)
    n = args.envs
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    base = (PPOConfig()
            .environment("IAPF-Nav-v0")
            .env_runners(num_env_runners=0, num_envs_per_env_runner=n,
                         gym_env_vectorize_mode="vector_entry_point")
            .debugging(seed=0))
    configs = {
        "RLlib's PPO defaults (batch 4,000, minibatch 128, 30 epochs)": base,
        "batch 128 x N, minibatch 2,048, 4 epochs": base.copy(copy_frozen=False).training(
            train_batch_size_per_learner=128 * n, minibatch_size=2048, num_epochs=4),
    }
    print(f"torch threads {torch.get_num_threads()}, {args.iterations} iterations each",
          flush=True)
    print(f"native env alone, random actions, N={n}: {_native_rate(n, 500):,.0f} env-steps/s",
          flush=True)
    for name, config in configs.items():
        train, sample = _train_rate(config, args.iterations)
        print(f"{name}, N={n}: train() {train:,.0f} env-steps/s, sampling alone "
              f"{sample:,.0f}", flush=True)
    ray.shutdown()


if __name__ == "__main__":
    main()
