"""Making the envs in a process that never imported iapf_gym (issue 16): a Ray or RLlib worker,
a spawned subprocess, a tool that takes an env id. Gymnasium 1.x has no env plugins (0.26's
``gymnasium.envs`` entry points were removed in 1.0, checked in 1.2.2 and 1.4.0), so the ids
are registered by importing the package, and the documented way is the ``iapf_gym:`` prefix,
with which Gymnasium imports it first."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium.envs.registration as registration

ROOT = Path(__file__).resolve().parents[2]


def _fresh(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


def test_gymnasium_has_no_env_plugin_hook() -> None:
    # if this fails, Gymnasium loads plugins again: add a [project.entry-points] hook
    assert not any("plugin" in name for name in dir(registration))


def test_a_fresh_process_needs_the_prefix_and_the_prefix_works() -> None:
    plain = _fresh("import gymnasium as gym; gym.make('IAPF-Nav-v0')")
    assert plain.returncode != 0 and "NameNotFound" in plain.stderr
    prefixed = _fresh(
        "import sys, gymnasium as gym\n"
        "assert 'iapf_gym' not in sys.modules\n"
        "env = gym.make('iapf_gym:IAPF-Nav-Trap-v0'); observation, _ = env.reset(seed=0)\n"
        "envs = gym.make_vec('iapf_gym:IAPF-Nav-v0', num_envs=2,\n"
        "                    vectorization_mode='vector_entry_point')\n"
        "observations, _ = envs.reset(seed=0)\n"
        "print(observation.shape, observations.shape, type(envs).__name__)")
    assert prefixed.returncode == 0, prefixed.stderr
    assert prefixed.stdout.split() == ["(36,)", "(2,", "36)", "IAPFNavVectorEnv"]
