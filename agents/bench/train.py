"""``iapf-nav bench train``: how fast ``iapf-nav train`` learns, against the env's own speed and
against the old defaults, in one run.

Three measurements, alternating over ``repeats`` rounds (medians reported), so that a busy,
shared machine favours none of them:

- **defaults**: the whole command ``iapf-nav train --env ENV --timesteps T --no-eval`` with
  :class:`agents.rl.config.PPOConfig`'s defaults (the native vector env at 256 envs, 64 steps
  per env per update, minibatch 4096, 3 epochs), run as a subprocess and timed from start to
  exit (interpreter start, imports, env building and the save included);
- **old defaults**: the same command with the settings it had before (8 envs, 512 steps per
  env, minibatch 256, 10 epochs: ``--n-envs 8 --set n_steps=512 --set batch_size=256 --set
  n_epochs=10``), whole command timed too;
- **env**: the native vector env alone at the defaults' N (``AutoresetMode.SAME_STEP``, what
  training runs), driven by random actions for T env steps: the simulator's ceiling.

Reported: env-steps/s of each whole command (T over its wall time) and, from its training
record, of its training call alone (``train_ppo``'s wall time, imports and interpreter start
left out); ``speedup`` (defaults over old defaults, whole commands; target >= 6) and
``env_share`` (the defaults' whole-command rate over the env's, target >= 0.12), with the same
two ratios for the training calls alone.

``guided=True`` measures ``--guided --residual --shield`` the same way: its defaults (the native
vector env, the global layer beside it, :class:`agents.rl.guided_vec.VecGuidedObservation`)
against the old command (``--vec dummy`` with the old settings; target >= 4x).
"""

from __future__ import annotations

import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.rl.config import PPOConfig

#: the settings ``iapf-nav train`` had before issue 16, as command-line flags
OLD_FLAGS = ("--n-envs", "8", "--set", "n_steps=512", "--set", "batch_size=256", "--set",
             "n_epochs=10")
GUIDED_FLAGS = ("--guided", "--residual", "--shield")
_RATE = re.compile(r"\), ([0-9,]+) env-steps/s including evaluations")


def _train_command(env_id: str, timesteps: int, out: Path, extra: tuple[str, ...]
                   ) -> list[str]:
    return [sys.executable, "-m", "agents.cli", "train", "--env", env_id, "--timesteps",
            str(timesteps), "--no-eval", "--no-progress-bar", "--tensorboard-log", "",
            "--out", str(out), *extra]


def _run_train(command: list[str], record: Path, timesteps: int) -> tuple[float, float]:
    """(whole-command env-steps/s, training-call env-steps/s from the record)."""
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"bench train: the command {' '.join(command)} failed with exit "
                           f"code {done.returncode}: {done.stderr.strip()[-500:]}")
    match = _RATE.search(record.read_text(encoding="utf-8"))
    if match is None:
        raise RuntimeError(f"bench train: expected the env-steps/s line in {record}, got none")
    trained = int(re.search(r"- timesteps: ([0-9,]+)", record.read_text(encoding="utf-8")
                            ).group(1).replace(",", ""))  # type: ignore[union-attr]
    return max(trained, timesteps) / wall, float(match.group(1).replace(",", ""))


def env_rate(env_id: str, n_envs: int, timesteps: int, seed: int,
             autoreset_mode: str = "SameStep", warm_up: bool = True) -> float:
    """The native vector env's env-steps/s at ``n_envs`` under random actions, over
    ``timesteps // n_envs`` batched steps (after a tenth as many untimed ones with
    ``warm_up``: first allocations, compiled kernels). ``autoreset_mode``: ``"SameStep"``, what
    stable-baselines3 training runs, or ``"NextStep"``, what RLlib's env runner runs."""
    import gymnasium as gym

    import iapf_gym  # noqa: F401  (registers the envs)

    env = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                       autoreset_mode=autoreset_mode)
    steps = max(1, timesteps // n_envs)
    actions = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps, n_envs, 2))
    env.reset(seed=seed)
    for action in actions[: max(1, steps // 10)] if warm_up else ():
        env.step(action)
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    elapsed = time.perf_counter() - start
    env.close()
    return steps * n_envs / elapsed


def bench_train(env_id: str = "IAPF-Nav-v0", timesteps: int = 1_000_000, repeats: int = 1,
                guided: bool = False, seed: int = 0, defaults_flags: Sequence[str] = (),
                old_flags: Sequence[str] = OLD_FLAGS, n_envs: int | None = None
                ) -> dict[str, Any]:
    """Training throughput of the default settings, of the old ones, and the env's own rate.

    :param timesteps: env steps per training command (and for the env alone).
    :param repeats: alternating rounds; medians are reported.
    :param guided: measure ``--guided --residual --shield`` (old: ``--vec dummy``).
    :param defaults_flags: flags added to the defaults' command (none: the defaults
        themselves; the tests use a small run).
    :param old_flags: the old settings' flags (:data:`OLD_FLAGS`).
    :param n_envs: the env-alone measurement's N (``None``: ``PPOConfig``'s, the defaults').
    :returns: ``defaults_steps_per_s``, ``old_steps_per_s`` (whole commands),
        ``defaults_train_steps_per_s``, ``old_train_steps_per_s`` (training calls),
        ``env_steps_per_s``, ``speedup`` and ``env_share`` (whole commands),
        ``train_speedup`` and ``train_env_share`` (training calls), each round's values, and
        the settings.
    """
    if isinstance(timesteps, bool) or not isinstance(timesteps, int) or timesteps < 1:
        raise ValueError(f"timesteps: expected a positive integer, got {timesteps!r}")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats: expected a positive integer, got {repeats!r}")
    config = PPOConfig()
    n_envs = config.n_envs if n_envs is None else n_envs
    extra = (*(GUIDED_FLAGS if guided else ()), *defaults_flags)
    old_extra = (*(GUIDED_FLAGS if guided else ()), *old_flags,
                 *(("--vec", "dummy") if guided else ()))
    rounds: dict[str, list[float]] = {key: [] for key in (
        "defaults", "defaults_train", "old", "old_train", "env")}
    with tempfile.TemporaryDirectory(prefix="iapf-bench-train-") as folder:
        for repeat in range(repeats):
            for name, flags in (("defaults", extra), ("old", old_extra)):
                out = Path(folder) / f"{name}.zip"
                whole, trained = _run_train(
                    _train_command(env_id, timesteps, out, (*flags, "--seed", str(seed))),
                    out.with_suffix(".md"), timesteps)
                rounds[name].append(whole)
                rounds[f"{name}_train"].append(trained)
            rounds["env"].append(env_rate(env_id, n_envs, timesteps, seed + repeat))
    medians = {key: statistics.median(values) for key, values in rounds.items()}
    return {
        "env_id": env_id, "guided": guided, "timesteps": timesteps, "repeats": repeats,
        "n_envs": n_envs, "n_steps": config.n_steps, "batch_size": config.batch_size,
        "n_epochs": config.n_epochs, "defaults_flags": " ".join(extra),
        "old_flags": " ".join(old_extra),
        "defaults_steps_per_s": medians["defaults"], "old_steps_per_s": medians["old"],
        "defaults_train_steps_per_s": medians["defaults_train"],
        "old_train_steps_per_s": medians["old_train"],
        "env_steps_per_s": medians["env"],
        "speedup": medians["defaults"] / medians["old"],
        "env_share": medians["defaults"] / medians["env"],
        "train_speedup": medians["defaults_train"] / medians["old_train"],
        "train_env_share": medians["defaults_train"] / medians["env"],
        "rounds": rounds,
    }
