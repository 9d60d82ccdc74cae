"""Sampling the training suite for learnability (issue 12, item 1): the draw probabilities,
their validation, the worker that draws a suite per episode, and a short training run with
the curriculum."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.rl.config import PPOConfig
from agents.rl.curriculum import Curriculum, SuiteSampler
from agents.rl.envs import make_vec_env
from agents.rl.train import train_ppo

SUITES = ("IAPF-Nav-v0", "IAPF-Nav-Trap-v0")
MIXTURE = ((SUITES[0], 0.5), (SUITES[1], 0.5))
TINY = PPOConfig(n_steps=64, batch_size=64, n_epochs=1, eval_freq=10_000, eval_episodes=2,
                 net_arch=(32, 32), curriculum="learnability")


def _factories(steps: int = 3, **kwargs: object) -> list[Callable[[], gym.Env]]:
    """One short-episode env per suite (``steps`` steps, then truncated)."""
    return [lambda suite=suite: gym.make(suite, max_episode_steps=steps, **kwargs)
            for suite in SUITES]


def _learnability(p: float, floor: float = 0.05) -> float:
    return max(p * (1.0 - p), floor)


# -- the probabilities ----------------------------------------------------------------------------
def test_probabilities_are_the_base_weight_times_the_bernoulli_variance() -> None:
    curriculum = Curriculum(("a", "b", "c"), base_weights=(1.0, 1.0, 2.0), window=4,
                            min_episodes=2)
    np.testing.assert_allclose(curriculum.probabilities(), [0.25, 0.25, 0.5])  # all at 0.5
    for success in (True, True):  # a: mastered
        curriculum.record(0, success)
    for success in (True, False, False):  # b: 1 in 3
        curriculum.record(1, success)
    curriculum.record(2, False)  # c: one episode, under min_episodes: still 0.5
    np.testing.assert_allclose(curriculum.success_rates(), [1.0, 1 / 3, 0.5])
    score = np.array([0.25 * _learnability(1.0), 0.25 * _learnability(1 / 3),
                      0.5 * _learnability(0.5)])
    np.testing.assert_allclose(curriculum.probabilities(), score / score.sum())
    assert curriculum.probabilities()[0] > 0  # the floor keeps a mastered suite in the mix
    np.testing.assert_array_equal(curriculum.episodes, [2, 3, 1])


def test_the_rate_is_over_the_last_window_episodes() -> None:
    curriculum = Curriculum(("a", "b"), window=3, min_episodes=3, floor=0.01)
    for success in (True, True, True, False, False):
        curriculum.record(0, success)
    assert curriculum.success_rates()[0] == pytest.approx(1 / 3)  # (True, False, False)
    assert curriculum.episodes[0] == 5
    score = np.array([_learnability(1 / 3, 0.01), _learnability(0.5, 0.01)])
    np.testing.assert_allclose(curriculum.probabilities(), score / score.sum())
    for _ in range(3):
        curriculum.record(1, False)  # never succeeds: the floor
    score = np.array([_learnability(1 / 3, 0.01), 0.01])
    np.testing.assert_allclose(curriculum.probabilities(), score / score.sum())


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"suites": ()}, "suites: expected distinct env ids, got \\[\\]"),
    ({"suites": ("a", "a")}, "suites: expected distinct env ids"),
    ({"base_weights": (1.0,)}, "base_weights: expected 2 positive numbers, got \\(1.0,\\)"),
    ({"base_weights": (1.0, 0.0)}, "base_weights: expected 2 positive numbers"),
    ({"base_weights": (1.0, float("nan"))}, "base_weights: expected 2 positive numbers"),
    ({"window": 0}, "window: expected a positive integer, got 0"),
    ({"window": 2.5}, "window: expected a positive integer, got 2.5"),
    ({"floor": 0.0}, "floor: expected a number in \\(0, 0.25\\], got 0.0"),
    ({"floor": 0.3}, "floor: expected a number in \\(0, 0.25\\], got 0.3"),
    ({"min_episodes": 0}, "min_episodes: expected an integer in \\[1, window\\], got 0"),
    ({"min_episodes": 101}, "min_episodes: expected an integer in \\[1, window\\], got 101"),
])
def test_bad_curriculum_settings_fail_clearly(kwargs: dict[str, object], message: str) -> None:
    settings: dict[str, object] = {"suites": ("a", "b"), **kwargs}
    with pytest.raises(ValueError, match=message):
        Curriculum(**settings)  # type: ignore[arg-type]


# -- the worker -----------------------------------------------------------------------------------
def _suites_drawn(seed: int, resets: int) -> list[str]:
    sampler = SuiteSampler(Curriculum(SUITES), _factories())
    drawn = [sampler.reset(seed=seed)[1]["suite"]]
    drawn += [sampler.reset()[1]["suite"] for _ in range(resets - 1)]
    sampler.close()
    return drawn


def test_the_sampler_draws_the_same_suites_for_the_same_seed() -> None:
    first = _suites_drawn(seed=11, resets=16)
    assert first == _suites_drawn(seed=11, resets=16)
    assert first != _suites_drawn(seed=12, resets=16)
    assert set(first) == set(SUITES)


def test_the_sampler_draws_by_the_curricula_probabilities() -> None:
    curriculum = Curriculum(SUITES, min_episodes=1, window=1)
    curriculum.record(0, True)  # the paper suite mastered: weight 0.05 against 0.25
    sampler = SuiteSampler(curriculum, _factories())
    sampler.reset(seed=3)
    draws = [sampler.reset()[1]["suite"] for _ in range(240)]
    sampler.close()
    share = draws.count(SUITES[0]) / len(draws)
    assert curriculum.probabilities()[0] == pytest.approx(1 / 6)
    assert 0.08 < share < 0.26, share  # 1/6 expected (binomial sd 0.024)


def test_the_sampler_records_each_finished_episode_of_its_suite() -> None:
    curriculum = Curriculum(SUITES)
    sampler = SuiteSampler(curriculum, _factories(steps=3))
    observation, info = sampler.reset(seed=0)
    assert observation.shape == sampler.observation_space.shape == (36,)
    finished: list[str] = []
    for _ in range(12):
        suite = info["suite"]
        observation, _, terminated, truncated, info = sampler.step(np.zeros(2, np.float32))
        assert info["suite"] == suite and info["suite"] == SUITES[sampler.current]
        if terminated or truncated:
            finished.append(suite)
            observation, info = sampler.reset()
    assert len(finished) == 4  # truncated after 3 steps each
    np.testing.assert_array_equal(curriculum.episodes,
                                  [finished.count(suite) for suite in SUITES])
    # standing still for 3 steps reaches no goal: every recorded outcome is a failure
    assert all(not outcome for outcomes in curriculum.outcomes for outcome in outcomes)
    sampler.close()


def test_the_sampler_rejects_suites_with_other_spaces() -> None:
    factories = [lambda: gym.make(SUITES[0]), lambda: gym.make(SUITES[1], n_beams=16)]
    with pytest.raises(ValueError, match="IAPF-Nav-Trap-v0: expected the spaces of IAPF-Nav-v0"):
        SuiteSampler(Curriculum(SUITES), factories)
    with pytest.raises(ValueError, match="factories: expected 2 \\(one per suite\\), got 1"):
        SuiteSampler(Curriculum(SUITES), factories[:1])


# -- training -------------------------------------------------------------------------------------
def test_learnability_needs_a_mixture(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="expected a mixture of at least two env ids"):
        make_vec_env(SUITES[0], 2, seed=0, vec_env="dummy", config=TINY)
    with pytest.raises(ValueError, match="expected a mixture of at least two env ids"):
        train_ppo(SUITES[0], timesteps=64, n_envs=1, seed=0, out=tmp_path / "m.zip",
                  vec_env="dummy", config=TINY, progress_bar=False, tensorboard_log=None,
                  evaluate=False, write_record=False)
    assert not list(tmp_path.iterdir())


def test_every_worker_runs_every_suite_and_shares_the_statistics() -> None:
    venv = make_vec_env(MIXTURE, 3, seed=0, vec_env="dummy", config=TINY)
    workers = venv.venv.envs
    assert all(isinstance(worker, SuiteSampler) for worker in workers)
    assert all(worker.curriculum is workers[0].curriculum for worker in workers)
    assert [env.unwrapped.spec.id for env in workers[0].envs] == list(SUITES)
    venv.reset()
    venv.close()


def test_a_short_curriculum_training_writes_the_table_in_the_record(tmp_path: Path) -> None:
    out = tmp_path / "curriculum.zip"
    result = train_ppo(MIXTURE, timesteps=256, n_envs=2, seed=0, out=out, vec_env="dummy",
                       config=TINY, progress_bar=False, tensorboard_log=None, evaluate=False)
    assert out.is_file() and result.timesteps >= 256
    record = out.with_suffix(".md").read_text()
    assert "--curriculum learnability" in record
    lines = record.splitlines()
    start = lines.index("## Curriculum (learnability): draw probability per suite")
    assert lines[start + 2] == "| timesteps | paper | trap |"
    rows = [line for line in lines[start + 4:] if line.startswith("|")]
    assert len(rows) == 2  # two rollouts of 2 x 64 steps
    for row in rows:
        cells = [float(cell.replace(",", "")) for cell in row.strip("|").split("|")]
        assert cells[0] in (128, 256) and sum(cells[1:]) == pytest.approx(1.0, abs=0.011)
