"""Batched evaluation (:mod:`agents.evaluation.batched`) gives the records of one episode at a
time, bit for bit, but for the compute time: every kind of shipped model (plain, recurrent,
frame-stacked, guided) and the scripted planners, on suites with and without movers, episodes
that end at different steps included."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from agents.evaluation.batched import job_label, plan_jobs, run_batch, run_job
from agents.evaluation.harness import (
    EpisodeResult,
    EpisodeTask,
    Suite,
    evaluate,
    make_tasks,
    resolve_suite,
    run_episode,
)

MODELS = Path(__file__).resolve().parents[2] / "models"
SEED = 10_000  # the benchmark's seeds
needs_rl = pytest.mark.skipif(importlib.util.find_spec("sb3_contrib") is None,
                              reason="the rl extra (stable-baselines3, sb3-contrib)")

# one model of each kind the project ships
LEARNED = {
    "plain": f"ppo:{MODELS / 'ppo.zip'}",
    "recurrent": f"ppo:{MODELS / 'ppo_mixture_rppo.zip'}",
    "frame-stacked": f"ppo:{MODELS / 'ppo_mixture_fs4.zip'}",
    "guided": f"ppo-guided:{MODELS / 'ppo_guided.zip'}",
}


def _same(serial: EpisodeResult, batched: EpisodeResult) -> None:
    """Equal records (the compute time aside), trajectories and plans, bit for bit."""
    assert dataclasses.replace(batched.record, compute_ms_per_step=0.0) \
        == dataclasses.replace(serial.record, compute_ms_per_step=0.0)
    assert batched.smoothness == serial.smoothness
    assert batched.final_distance == serial.final_distance
    assert batched.record.compute_ms_per_step > 0.0
    if serial.positions is not None:
        assert batched.positions is not None
        assert np.array_equal(batched.positions, serial.positions)
        assert batched.scenario == serial.scenario
        assert len(batched.plans) == len(serial.plans)
        for ours, theirs in zip(batched.plans, serial.plans, strict=True):
            assert np.array_equal(ours, theirs)


def _check(spec: str, suite: Suite, seeds: int, keep: bool = False) -> list[int]:
    tasks = [EpisodeTask(spec, suite, SEED + index, keep) for index in range(seeds)]
    batched = run_batch(tasks)
    for task, result in zip(tasks, batched, strict=True):
        _same(run_episode(task), result)
    return [result.record.steps for result in batched]


@needs_rl
@pytest.mark.slow
@pytest.mark.parametrize("kind", list(LEARNED))
@pytest.mark.parametrize("suite", ["IAPF-Nav-Trap-v0", "IAPF-Nav-Dynamic-v0"])
def test_learned_batch_equals_one_at_a_time(kind: str, suite: str) -> None:
    steps = _check(LEARNED[kind], resolve_suite(suite)[0], seeds=4)
    assert len(set(steps)) > 1  # the episodes end at different steps: parking is exercised


@pytest.mark.parametrize("spec", ["apf", "iapf", "dwa", "apf-rw", "pursuit-shield"])
def test_scripted_batch_equals_one_at_a_time(spec: str) -> None:
    steps = _check(spec, resolve_suite("IAPF-Nav-Dynamic-v0")[0], seeds=3)
    assert len(set(steps)) > 1


@needs_rl
def test_pinned_scenario_and_trajectories(tmp_path: Path) -> None:
    """A scenario file (every env pinned to it), trajectories and plans kept (Figure 3's
    way), for a planner and for the guided model."""
    from agents.evaluation.compare import figure3_scenarios

    path = tmp_path / "start1.json"
    figure3_scenarios()[0].save(path)
    suite = resolve_suite(str(path))[0]
    for spec in ("iapf", LEARNED["guided"]):
        _check(spec, suite, seeds=2, keep=True)


@needs_rl
def test_evaluate_batched_equals_unbatched() -> None:
    """``evaluate`` with batches (the default) and without: the same records in task order."""
    suites = [s for name in ("IAPF-Nav-v0", "IAPF-Nav-Unknown-v0") for s in resolve_suite(name)]
    tasks = make_tasks(["astar", LEARNED["plain"]], suites, 3, seed=SEED)
    ours = evaluate(tasks, workers=1, progress=False)
    theirs = evaluate(tasks, workers=1, progress=False, batched=False)
    for serial, batched in zip(theirs, ours, strict=True):
        _same(serial, batched)


def test_plan_jobs() -> None:
    suites = [s for name in ("IAPF-Nav-v0", "IAPF-Nav-Trap-v0") for s in resolve_suite(name)]
    tasks = make_tasks(["apf", "iapf"], suites, 3, seed=5)
    jobs = plan_jobs(tasks)
    assert sorted(index for job in jobs for index in job) == list(range(len(tasks)))
    assert len(jobs) == 4  # one per policy and suite
    for job in jobs:
        assert len({(tasks[i].policy, tasks[i].suite) for i in job}) == 1
    assert job_label([tasks[i] for i in jobs[0]]) == "apf on IAPF-Nav-v0"
    assert [len(job) for job in plan_jobs(tasks, batched=False)] == [1] * len(tasks)
    # a one-task job runs alone, as the harness did
    assert run_job([tasks[0]])[0].record.seed == 5


def test_run_batch_refuses_mixed_tasks() -> None:
    suites = resolve_suite("IAPF-Nav-v0")
    tasks = make_tasks(["apf", "iapf"], suites, 1)
    with pytest.raises(ValueError, match="one policy, suite"):
        run_batch(tasks)


@needs_rl
def test_row_exact_linear_on_every_shipped_layer() -> None:
    """Under :func:`row_exact_linear` a batch of rows through every Linear of every shipped
    model gives each row's one-row result bit for bit."""
    import torch

    from agents.evaluation.batched import row_exact_linear
    from agents.rl.loading import load_ppo

    generator = torch.Generator().manual_seed(1)
    for path in sorted(MODELS.glob("*.zip")):
        model = load_ppo(path)
        for layer in model.policy.modules():
            if not isinstance(layer, torch.nn.Linear):
                continue
            with torch.no_grad():
                x = torch.randn(33, layer.in_features, generator=generator)
                one = torch.cat([layer(x[i:i + 1]) for i in range(len(x))])
                with row_exact_linear():
                    many = layer(x)
                assert torch.equal(many, one), (path.name, layer)
