"""Every shipped learned model loads, acts through its harness spec, and reaches issue 12's
targets less ten points on 20 of the test seeds (10000-10019) where it meets them (a regression
floor where it misses by more), through the batched evaluation the training used
(:func:`agents.rl.evaluate.evaluate_model`, its record and memory read from the zip)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from agents.evaluation.harness import make_policy, model_spec, shipped_models  # noqa: E402
from agents.rl.evaluate import evaluate_model, rates  # noqa: E402
from agents.rl.guided import read_guide  # noqa: E402
from agents.rl.loading import load_ppo  # noqa: E402
from agents.rl.memory import read_policy_meta  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
MODELS = ROOT / "models"
SEEDS = range(10_000, 10_020)
# the success targets [%] less 10 points, on the 20 seeds: issue 12's for ppo-guided on the four
# suites, the first PPO (paper suite only) had 90% as its target, issue 16's for ppo.zip
FLOORS: dict[str, dict[str, float]] = {
    "ppo_guided.zip": {"IAPF-Nav-v0": 87.0, "IAPF-Nav-Trap-v0": 85.0,
                       "IAPF-Nav-Unknown-v0": 83.0, "IAPF-Nav-Dynamic-v0": 80.0},
    "ppo_iapf_nav.zip": {"IAPF-Nav-v0": 80.0},
    # issue 16's plain PPO on the mixture: paper >= 95%, trap >= 85%, unknown >= 90%, dynamic
    # >= 90%, clutter >= 85%, less 10 (on these 20 seeds when shipped: 100, 85, 100, 95, 80)
    "ppo.zip": {"IAPF-Nav-v0": 85.0, "IAPF-Nav-Trap-v0": 75.0, "IAPF-Nav-Unknown-v0": 80.0,
                "IAPF-Nav-Dynamic-v0": 80.0, "IAPF-Nav-Clutter-v0": 75.0},
}
# the PPO models on the mixture miss their target (paper >= 93%) by more than 10 points (see the
# README): what is asserted for them is a regression floor instead, their success on these 20
# seeds when they were shipped less 10 points (fs4: 70%, recurrent: 75%)
REGRESSION_FLOORS: dict[str, dict[str, float]] = {
    "ppo_mixture_fs4.zip": {"IAPF-Nav-v0": 60.0},
    "ppo_mixture_rppo.zip": {"IAPF-Nav-v0": 65.0},
}


def test_the_expected_models_are_shipped() -> None:
    names = {path.name for path in shipped_models(MODELS)}
    assert set(FLOORS) | set(REGRESSION_FLOORS) <= names, names
    for path in shipped_models(MODELS):
        assert path.with_suffix(".md").is_file(), f"{path} has no training record"


@pytest.mark.parametrize("name", sorted(FLOORS) + sorted(REGRESSION_FLOORS))
def test_shipped_model_reaches_its_floor(name: str) -> None:
    floors = FLOORS.get(name) or REGRESSION_FLOORS[name]
    path = MODELS / name
    model, meta = load_ppo(path), read_policy_meta(path)
    guide = read_guide(path) if model_spec(path).startswith("ppo-guided:") else None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        measured = {env_id: 100.0 * rates(evaluate_model(
            model, env_id, SEEDS, guide_params=guide.params if guide else None,
            residual=guide.residual if guide else False, meta=meta,
            shield=guide.shield if guide else None))["success_rate"]
            for env_id in floors}
    finally:
        torch.set_num_threads(threads)
    assert all(measured[env_id] >= floor for env_id, floor in floors.items()), measured


# the differential-drive robot's PPO (issue 19, models/diff/, where the holonomic benchmark's
# glob never looks): its success on these 20 seeds when shipped (100, 95, 100, 100) less 10
DIFF_FLOORS: dict[str, float] = {"IAPF-Nav-Diff-v0": 90.0, "IAPF-Nav-Trap-Diff-v0": 85.0,
                                 "IAPF-Nav-Unknown-Diff-v0": 90.0,
                                 "IAPF-Nav-Dynamic-Diff-v0": 90.0}


def test_the_diff_model_is_shipped_apart_and_reaches_its_floor() -> None:
    path = MODELS / "diff" / "ppo.zip"
    assert path.with_suffix(".md").is_file()
    assert path not in shipped_models(MODELS)  # the holonomic tier never pairs it
    model, meta = load_ppo(path), read_policy_meta(path)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        measured = {env_id: 100.0 * rates(evaluate_model(model, env_id, SEEDS, meta=meta))[
            "success_rate"] for env_id in DIFF_FLOORS}
    finally:
        torch.set_num_threads(threads)
    assert all(measured[env_id] >= floor for env_id, floor in DIFF_FLOORS.items()), measured


@pytest.mark.parametrize("path", shipped_models(MODELS), ids=lambda path: path.name)
def test_every_shipped_model_acts_through_its_harness_spec(path: Path) -> None:
    policy = make_policy(model_spec(path))
    env = gym.make("IAPF-Nav-Trap-v0")
    observation, info = env.reset(seed=SEEDS[0])
    policy.reset(info)
    for _ in range(30):
        action, _ = policy.predict(observation, deterministic=True)
        assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.close()


def test_success_summary_evaluates_a_guided_zip_with_its_shield() -> None:
    from agents.rl.evaluate import success_summary

    path = MODELS / "ppo_guided.zip"
    guide = read_guide(path)
    assert guide.shield is not None
    seeds = list(range(10_000, 10_006))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        summary = success_summary(path, "IAPF-Nav-Dynamic-v0", seeds)
        shielded = rates(evaluate_model(load_ppo(path), "IAPF-Nav-Dynamic-v0", seeds,
                                        guide_params=guide.params, residual=guide.residual,
                                        meta=read_policy_meta(path), shield=guide.shield))
    finally:
        torch.set_num_threads(threads)
    assert summary["success_rate"] == shielded["success_rate"]
    assert summary["mean_steps"] == shielded["mean_steps"]
