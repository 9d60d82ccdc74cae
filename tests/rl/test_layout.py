"""The layout of the PPO modules: :mod:`agents.rl.ppo` re-exports the names of their one-job
homes, and neither :mod:`agents.rl.guided` nor :mod:`agents.rl.loading` imports the facade or
the training loop (no import circle)."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytest.importorskip("stable_baselines3")


def _imported_after(module: str) -> set[str]:
    code = (f"import sys, {module}; print(' '.join(name for name in sys.modules "
            f"if name.startswith('agents.rl')))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    return set(out.split())


@pytest.mark.parametrize("module", ["agents.rl.guided", "agents.rl.loading"])
def test_guided_and_loading_import_neither_the_facade_nor_training(module: str) -> None:
    imported = _imported_after(module)
    assert module in imported
    assert not imported & {"agents.rl.ppo", "agents.rl.train"}


def test_the_facade_re_exports_each_name_from_its_home() -> None:
    import importlib

    from agents.rl import ppo

    homes = {"GoalFeatures": "features", "ProximityPenalty": "shaping",
             "make_vec_env": "envs", "VEC_ENV_KINDS": "envs", "build_model": "model",
             "EpisodeOutcome": "evaluate", "evaluate_model": "evaluate", "rates": "evaluate",
             "success_summary": "evaluate", "SuccessRateCallback": "callbacks",
             "CurriculumLog": "callbacks", "HeldOutEval": "callbacks",
             "WallClockLimit": "callbacks", "TrainResult": "record",
             "write_training_record": "record", "read_training_curve": "record",
             "load_ppo": "loading", "PPOPolicy": "loading", "train_ppo": "train"}
    for name, home in homes.items():
        assert name in ppo.__all__
        assert getattr(ppo, name) is getattr(importlib.import_module(f"agents.rl.{home}"), name)
