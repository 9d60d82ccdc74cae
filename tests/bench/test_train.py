"""``iapf-nav bench train``: the default settings against the old ones and the env's own rate,
whole commands timed, in one run."""

from __future__ import annotations

import math

import pytest

from agents.bench.train import OLD_FLAGS, bench_train


def test_train_bench_times_defaults_old_defaults_and_the_env() -> None:
    # the machinery on small runs (the real defaults need 16,384 steps for one rollout)
    small = ("--n-envs", "4", "--set", "n_steps=16")
    old = ("--n-envs", "2", "--set", "n_steps=32", "--set", "batch_size=16", "--set",
           "n_epochs=2")
    result = bench_train(timesteps=64, defaults_flags=small, old_flags=old, n_envs=4)
    for key in ("defaults_steps_per_s", "old_steps_per_s", "defaults_train_steps_per_s",
                "old_train_steps_per_s", "env_steps_per_s"):
        assert isinstance(result[key], float) and math.isfinite(result[key]) and result[key] > 0
    assert result["speedup"] == result["defaults_steps_per_s"] / result["old_steps_per_s"]
    assert result["env_share"] == result["defaults_steps_per_s"] / result["env_steps_per_s"]
    assert result["train_speedup"] == (result["defaults_train_steps_per_s"]
                                       / result["old_train_steps_per_s"])
    # the training call alone is never slower than the whole command around it
    assert result["defaults_train_steps_per_s"] >= result["defaults_steps_per_s"]
    assert result["old_train_steps_per_s"] >= result["old_steps_per_s"]
    assert result["old_flags"] == " ".join(old) and result["defaults_flags"] == " ".join(small)
    assert OLD_FLAGS == ("--n-envs", "8", "--set", "n_steps=512", "--set", "batch_size=256",
                         "--set", "n_epochs=10")
    assert all(len(values) == 1 for values in result["rounds"].values())
    for key, value in result.items():
        print(f"{key:>28}: {value}")


def test_train_bench_checks_its_arguments() -> None:
    with pytest.raises(ValueError, match=r"timesteps: expected a positive integer"):
        bench_train(timesteps=0)
    with pytest.raises(ValueError, match=r"repeats: expected a positive integer"):
        bench_train(repeats=0)
