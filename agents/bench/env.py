"""``iapf-nav bench env``: the environment's speed against CartPole's, in one process.

Both envs are built with ``gym.make`` (so both carry the same wrappers) and driven by random
actions drawn up front from one seeded generator, so the sampling cost is in neither timing.
Runs alternate between the two envs and the medians are reported, which keeps a noisy, shared
machine from favouring one of them.

``--vector`` (:func:`bench_vector_env`) does the same for the vector envs, in one process and
one run: the native vector env (:class:`iapf_gym.vector.IAPFNavVectorEnv`) at N = 1, 16, 64 and
256 envs, ``gym.make_vec`` in sync mode over single envs, the single env, and CartPole's
single ``gym.make`` and its own ``CartPoleVectorEnv`` at the same N, as env-steps/s (every
env's steps count) and ratios. Each env keeps running across the alternating rounds (episodes
reset automatically), after an untimed warm-up, so that the timings include resets at about
their long-run rate.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import iapf_gym  # noqa: F401  (registers the envs)


def _steps_per_second(env: gym.Env[Any, Any], actions: np.ndarray, seed: int) -> float:
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def bench_env(env_id: str = "IAPF-Nav-v0", steps: int = 20_000, repeats: int = 5,
              n_beams: int = 32, seed: int = 0) -> dict[str, float]:
    """Median steps/s of ``env_id`` and of CartPole-v1 under random actions, and their ratio.

    :returns: ``env_steps_per_s``, ``cartpole_steps_per_s`` and ``ratio`` (CartPole's steps/s
        over the env's: how many times CartPole's time one env step costs).
    """
    if steps < 1 or repeats < 1:
        raise ValueError(f"steps and repeats: expected positive integers, got {steps}, {repeats}")
    rng = np.random.default_rng(seed)
    env = gym.make(env_id, n_beams=n_beams)
    cartpole = gym.make("CartPole-v1")
    env_actions = rng.uniform(-1.0, 1.0, size=(steps, 2)).astype(np.float32)
    cartpole_actions = rng.integers(0, 2, size=steps)
    env_rates, cartpole_rates = [], []
    _steps_per_second(env, env_actions[: steps // 10 + 1], seed)  # warm-up
    _steps_per_second(cartpole, cartpole_actions[: steps // 10 + 1], seed)
    for repeat in range(repeats):
        env_rates.append(_steps_per_second(env, env_actions, seed + repeat))
        cartpole_rates.append(_steps_per_second(cartpole, cartpole_actions, seed + repeat))
    env.close()
    cartpole.close()
    env_rate = statistics.median(env_rates)
    cartpole_rate = statistics.median(cartpole_rates)
    return {"env_id": env_id, "n_beams": n_beams, "steps": steps, "repeats": repeats,
            "env_steps_per_s": env_rate, "cartpole_steps_per_s": cartpole_rate,
            "ratio": cartpole_rate / env_rate}


VECTOR_SIZES = (1, 16, 64, 256)
MIN_VECTOR_STEPS = 100  # timed vector steps per run at least, however large N


def _vector_runner(env: Any, actions: np.ndarray, seed: int) -> Callable[[int], float]:
    """A timed run of ``count`` vector steps of ``env`` (reset once, then never again:
    the env resets finished episodes itself); returns env-steps/s."""
    env.reset(seed=seed)
    state = {"next": 0}

    def run(count: int) -> float:
        start = time.perf_counter()
        for _ in range(count):
            env.step(actions[state["next"] % len(actions)])
            state["next"] += 1
        return count * env.num_envs / (time.perf_counter() - start)

    return run


def _single_runner(env: gym.Env[Any, Any], actions: np.ndarray, seed: int
                   ) -> Callable[[int], float]:
    env.reset(seed=seed)
    state = {"next": 0}

    def run(count: int) -> float:
        start = time.perf_counter()
        for _ in range(count):
            _, _, terminated, truncated, _ = env.step(actions[state["next"] % len(actions)])
            state["next"] += 1
            if terminated or truncated:
                env.reset()
        return count / (time.perf_counter() - start)

    return run


def bench_vector_env(env_id: str = "IAPF-Nav-v0", num_envs: Sequence[int] = VECTOR_SIZES,
                     steps: int = 20_000, repeats: int = 5, seed: int = 0) -> dict[str, Any]:
    """Env-steps/s of the native vector env, of ``gym.make_vec`` sync and of the single env,
    against CartPole's single env and ``CartPoleVectorEnv``, in one run (medians over
    ``repeats`` alternating rounds of about ``steps`` env-steps each).

    :param num_envs: the vector sizes N (the sync vector env and CartPole's too).
    :returns: ``<kind>_<N>_steps_per_s`` for ``native``, ``sync`` and ``cartpole_vector``,
        ``single_steps_per_s``, ``cartpole_steps_per_s``, and the ratios
        ``native_<N>_over_cartpole`` (over CartPole's single env), ``native_<N>_over_single``,
        ``native_<N>_over_sync`` and ``native_<N>_over_cartpole_vector``.
    """
    sizes = tuple(num_envs)
    if steps < 1 or repeats < 1 or not sizes or min(sizes) < 1:
        raise ValueError(f"steps, repeats and num_envs: expected positive integers, got "
                         f"{steps}, {repeats}, {list(sizes)}")
    rng = np.random.default_rng(seed)
    runners: dict[str, tuple[Callable[[int], float], int, int]] = {}
    closers: list[Any] = []
    for size in sizes:
        count = max(math.ceil(steps / size), MIN_VECTOR_STEPS)
        actions = rng.uniform(-1.0, 1.0, size=(count, size, 2)).astype(np.float32)
        native = gym.make_vec(env_id, num_envs=size, vectorization_mode="vector_entry_point")
        sync = gym.make_vec(env_id, num_envs=size, vectorization_mode="sync")
        cartpole = gym.make_vec("CartPole-v1", num_envs=size,
                                vectorization_mode="vector_entry_point")
        cartpole_actions = rng.integers(0, 2, size=(count, size))
        closers += [native, sync, cartpole]
        warmup = max(count, 300)
        runners[f"native_{size}"] = (_vector_runner(native, actions, seed), count, warmup)
        runners[f"sync_{size}"] = (_vector_runner(sync, actions, seed), count, count)
        runners[f"cartpole_vector_{size}"] = (_vector_runner(cartpole, cartpole_actions, seed),
                                              count, warmup)
    single = gym.make(env_id)
    cartpole_single = gym.make("CartPole-v1")
    closers += [single, cartpole_single]
    single_actions = rng.uniform(-1.0, 1.0, size=(steps, 2)).astype(np.float32)
    runners["single"] = (_single_runner(single, single_actions, seed), steps, steps)
    runners["cartpole"] = (_single_runner(cartpole_single, rng.integers(0, 2, size=steps),
                                          seed), steps, steps)
    rates: dict[str, list[float]] = {name: [] for name in runners}
    for run, _, warmup in runners.values():
        run(warmup)
    for _ in range(repeats):
        for name, (run, count, _) in runners.items():
            rates[name].append(run(count))
    for env in closers:
        env.close()
    result: dict[str, Any] = {"env_id": env_id, "num_envs": list(sizes), "steps": steps,
                              "repeats": repeats}
    medians = {name: statistics.median(values) for name, values in rates.items()}
    for name, value in medians.items():
        result[f"{name}_steps_per_s"] = value
    for size in sizes:
        native = medians[f"native_{size}"]
        result[f"native_{size}_over_cartpole"] = native / medians["cartpole"]
        result[f"native_{size}_over_single"] = native / medians["single"]
        result[f"native_{size}_over_sync"] = native / medians[f"sync_{size}"]
        result[f"native_{size}_over_cartpole_vector"] = native / medians[
            f"cartpole_vector_{size}"]
    result["single_over_cartpole"] = medians["single"] / medians["cartpole"]
    return result


def _alternating_rates(env_id: str, num_envs: int, steps: int, repeats: int, seed: int,
                       settings: dict[str, dict[str, Any]]) -> dict[str, float]:
    """Median env-steps/s of one native vector env per setting (its ``make_vec`` kwargs),
    timed in alternating rounds of about ``steps`` env-steps each, after an untimed warm-up,
    on the same random actions: a busy spell of the machine hits every setting alike."""
    if steps < 1 or repeats < 1 or num_envs < 1:
        raise ValueError(f"steps, repeats and num_envs: expected positive integers, got "
                         f"{steps}, {repeats}, {num_envs}")
    rng = np.random.default_rng(seed)
    count = max(math.ceil(steps / num_envs), MIN_VECTOR_STEPS)
    actions = rng.uniform(-1.0, 1.0, size=(count, num_envs, 2)).astype(np.float32)
    runners: dict[str, Callable[[int], float]] = {}
    closers: list[Any] = []
    try:
        for name, kwargs in settings.items():
            env = gym.make_vec(env_id, num_envs=num_envs,
                               vectorization_mode="vector_entry_point", **kwargs)
            closers.append(env)
            runners[name] = _vector_runner(env, actions, seed)
        rates: dict[str, list[float]] = {name: [] for name in runners}
        for run in runners.values():
            run(max(count, 300))
        for _ in range(repeats):
            for name, run in runners.items():
                rates[name].append(run(count))
    finally:
        for env in closers:
            env.close()
    return {name: statistics.median(values) for name, values in rates.items()}


def bench_kinematics(env_id: str = "IAPF-Nav-v0", num_envs: int = 64, steps: int = 20_000,
                     repeats: int = 5, seed: int = 0) -> dict[str, Any]:
    """Env-steps/s of the native vector env with the holonomic and the diff robot (issue 19)
    under random actions, in one run: alternating rounds of about ``steps`` env-steps each
    after an untimed warm-up, medians, and ``diff_over_holonomic`` (target >= 0.8).

    :param env_id: the suite; the diff robot is the same id with ``kinematics="diff"``.
    """
    medians = _alternating_rates(env_id, num_envs, steps, repeats, seed,
                                 {kinematics: {"kinematics": kinematics}
                                  for kinematics in ("holonomic", "diff")})
    return {"env_id": env_id, "num_envs": num_envs, "steps": steps, "repeats": repeats,
            "holonomic_steps_per_s": medians["holonomic"], "diff_steps_per_s": medians["diff"],
            "diff_over_holonomic": medians["diff"] / medians["holonomic"]}


#: the noise the bench times against none (issue 20's target: at most 10% slower at 64 envs)
NOISE_SETTINGS: dict[str, dict[str, Any]] = {
    "sensor": {"sensor_noise": "realistic"},
    "sensor_actuation": {"sensor_noise": "realistic", "actuation_noise": "realistic"},
}


def bench_noise(env_id: str = "IAPF-Nav-v0", num_envs: int = 64, steps: int = 20_000,
                repeats: int = 5, seed: int = 0, preset: str = "realistic",
                env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Env-steps/s of the native vector env without noise, with ``sensor_noise=preset`` and
    with both noises at ``preset`` (issue 20), in one run: alternating rounds of about
    ``steps`` env-steps each after an untimed warm-up, the same actions, medians, and
    ``<setting>_over_none`` (the target: >= 1 / 1.1). Two controls, since whole-step ratios
    on a shared machine scatter by more than the target: ``none_again_over_none``, a second
    noise-free env timed the same way (its distance from 1 is the measurement's own scatter),
    and ``sensor_call_us``, the median time of the noise pass itself on one step's
    ``(num_envs, n_beams)`` scan, with ``sensor_call_share`` its share of a noise-free step.

    :param env_kwargs: further kwargs for every env (``kinematics="diff"``, ...).
    """
    base = dict(env_kwargs or {})
    settings = {"none": {}, "none_again": {}, **{name: {key: preset for key in kwargs}
                                                 for name, kwargs in NOISE_SETTINGS.items()}}
    medians = _alternating_rates(env_id, num_envs, steps, repeats, seed,
                                 {name: {**base, **kwargs} for name, kwargs in settings.items()})
    result: dict[str, Any] = {"env_id": env_id, "num_envs": num_envs, "steps": steps,
                              "repeats": repeats, "preset": preset, "env_kwargs": base}
    for name, value in medians.items():
        result[f"{name}_steps_per_s"] = value
    for name in ("none_again", *NOISE_SETTINGS):
        result[f"{name}_over_none"] = medians[name] / medians["none"]
    call_s = _noise_call_seconds(preset, num_envs, seed)
    result["sensor_call_us"] = call_s * 1e6
    result["sensor_call_share"] = call_s * medians["none"] / num_envs
    return result


def _noise_call_seconds(preset: str, num_envs: int, seed: int, calls: int = 2_000) -> float:
    """Median seconds of one :func:`iapf_gym.noise.apply_sensor_noise` pass over a
    ``(num_envs, 32)`` scan with ``preset`` (a quarter of the beams without a return)."""
    from iapf_gym.noise import SENSOR_PRESETS, apply_sensor_noise

    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.3, 5.0, size=(num_envs, 32))
    ranges[:, ::4] = 5.0
    keys = rng.integers(0, 2**63, size=num_envs, dtype=np.uint64)
    steps = np.zeros(num_envs, dtype=np.int64)
    out = np.empty_like(ranges)
    noise = SENSOR_PRESETS[preset]
    apply_sensor_noise(ranges, noise, keys, steps, 5.0, out=out)  # compile or load first
    times = []
    for _ in range(5):
        began = time.perf_counter()
        for _ in range(calls // 5):
            apply_sensor_noise(ranges, noise, keys, steps, 5.0, out=out)
        times.append((time.perf_counter() - began) / (calls // 5))
    return statistics.median(times)


if __name__ == "__main__":  # python -m agents.bench.env --kinematics [--num-envs 64]
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinematics", action="store_true",
                        help="the diff robot's env-steps/s against the holonomic one's")
    parser.add_argument("--env-id", default="IAPF-Nav-v0")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if args.kinematics:
        report = bench_kinematics(args.env_id, args.num_envs, args.steps, args.repeats)
    else:
        report = bench_env(args.env_id, args.steps, args.repeats)
    print(json.dumps(report, indent=2))
