"""Hostile input to the env (issue 8): one rule for scenario sources in make and reset, numpy
scalars wherever a number is taken, and errors that leave the env as it was."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym
from iapf_gym.env import ScenarioNotFoundError

SCENARIO: dict[str, Any] = {
    "name": "corridor", "size": [12.0, 6.0], "robot_radius": 0.2, "start": [1.0, 3.0],
    "goal": [11.0, 3.0], "obstacles": [{"center": [6.0, 4.5], "radius": 0.5}]}


@pytest.mark.parametrize("name", ["map.txt", "map.json", "map"])
def test_make_and_reset_take_a_scenario_file_by_the_same_rule(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    path.write_text(json.dumps(SCENARIO), encoding="utf-8")
    expected = iapf_gym.Scenario.from_dict(SCENARIO)
    for source in (str(path), path):
        assert gym.make("IAPF-Nav-v0", scenario=source).reset(seed=0)[1]["scenario"] == expected
        env = gym.make("IAPF-Nav-v0")
        assert env.reset(seed=0, options={"scenario": source})[1]["scenario"] == expected


@pytest.mark.parametrize("source", ["missing.txt", "missing.json", "no-such-generator"])
def test_make_and_reset_refuse_a_missing_source_alike(tmp_path: Path, source: str) -> None:
    """A missing file is a FileNotFoundError and a ValueError at once, in both places."""
    missing = str(tmp_path / source) if "." in source else source
    with pytest.raises(ScenarioNotFoundError, match="generator name") as made:
        gym.make("IAPF-Nav-v0", scenario=missing)
    env = gym.make("IAPF-Nav-v0")
    env.reset(seed=0)
    with pytest.raises(ScenarioNotFoundError, match="generator name") as reset:
        env.reset(options={"scenario": missing})
    assert str(made.value) == str(reset.value)
    assert isinstance(made.value, FileNotFoundError) and isinstance(made.value, ValueError)


def test_an_invalid_scenario_file_names_the_file_in_make_and_reset(tmp_path: Path) -> None:
    path = tmp_path / "nested.txt"
    path.write_text('{"name": ' + "[" * 100_000 + "]" * 100_000 + "}", encoding="utf-8")
    with pytest.raises(ValueError, match=r"nested\.txt: .*nested too deeply"):
        gym.make("IAPF-Nav-v0", scenario=str(path))
    with pytest.raises(ValueError, match=r"nested\.txt: .*nested too deeply"):
        gym.make("IAPF-Nav-v0").reset(options={"scenario": path})


def test_numpy_scalars_are_accepted_for_every_numeric_argument() -> None:
    env = gym.make("IAPF-Nav-v0", max_range=np.float32(3.0), n_beams=np.int64(16),
                   max_speed=np.float64(1.0), dt=np.float32(0.1), physics_dt=np.float32(0.005),
                   reward_weights=iapf_gym.RewardWeights(goal=np.float32(5.0),
                                                         time=np.float64(-0.01)))
    observation, info = env.reset(seed=0)
    assert observation.shape == (20,) and info["lidar_max_range"] == 3.0
    assert type(info["max_speed"]) is float
    reference = gym.make("IAPF-Nav-v0", max_range=3.0, n_beams=16)
    expected, _ = reference.reset(seed=0)
    assert observation.tobytes() == expected.tobytes()


@pytest.mark.parametrize(("kwargs", "named"), [
    ({"max_range": True}, "max_range"),
    ({"max_range": np.float32(np.nan)}, "max_range"),
    ({"n_beams": np.float64(16.0)}, "n_beams"),
    ({"n_beams": True}, "n_beams"),
    ({"max_speed": np.bool_(True)}, "max_speed"),
    ({"dt": "0.1"}, "dt"),
    ({"physics_dt": -0.005}, "physics_dt"),
])
def test_bad_numeric_arguments_are_value_errors_naming_them(kwargs: dict[str, Any],
                                                            named: str) -> None:
    with pytest.raises(ValueError, match=named):
        gym.make("IAPF-Nav-v0", **kwargs)


def test_reward_weights_take_numpy_numbers_and_refuse_bools() -> None:
    weights = iapf_gym.RewardWeights(progress=np.float32(2.0), collision=np.int64(-5))
    assert type(weights.progress) is float and weights.collision == -5.0
    with pytest.raises(ValueError, match="goal"):
        iapf_gym.RewardWeights(goal=np.bool_(True))


def test_a_1000_m_world_runs_and_a_larger_one_is_refused() -> None:
    big = {**SCENARIO, "size": [1000.0, 1000.0], "goal": [990.0, 990.0]}
    env = gym.make("IAPF-Nav-v0", scenario=big)
    _, info = env.reset(seed=0)
    assert info["max_episode_steps"] == 41_918  # 3 x 1,397.3 m at 1 m/s, in 0.1 s steps
    env.step(np.array([1.0, 1.0], np.float32))
    with pytest.raises(ValueError, match="size: expected each side at most"):
        gym.make("IAPF-Nav-v0", scenario={**big, "size": [1001.0, 1000.0]})


# -- issue 17, low items ------------------------------------------------------------------------
def test_a_seed_error_names_its_field_once() -> None:
    """The message is ``<field>: expected ...``, so a vector env's ``seed[i]`` is not followed by a
    second ``seed:`` (it read ``seed[0]: seed: expected ...``)."""
    from iapf_gym.env import _checked_seed

    with pytest.raises(ValueError, match=r"^seed\[2\]: expected None or a non-negative integer, "
                                         r"got int -1$"):
        _checked_seed(-1, "seed[2]")
    env = gym.make("IAPF-Nav-v0")
    with pytest.raises(ValueError, match=r"^seed: expected None or a non-negative integer"):
        env.reset(seed=-1)


def test_a_masked_action_is_refused_not_unmasked() -> None:
    env = gym.make("IAPF-Nav-v0")
    env.reset(seed=0)
    before = env.unwrapped.trajectory.copy()
    masked = np.ma.masked_array([1.0, 0.5], mask=[True, False], dtype=np.float32)
    with pytest.raises(ValueError, match="action: expected a plain array, got a numpy masked "
                                         "array"):
        env.step(masked)
    assert np.array_equal(env.unwrapped.trajectory, before)  # the episode is untouched
    assert env.unwrapped.elapsed_steps == 0


def test_step_and_reset_after_close_raise() -> None:
    env = gym.make("IAPF-Nav-v0")
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="step: expected an open env, got one that close"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(RuntimeError, match="reset: expected an open env"):
        env.reset(seed=0)
    env.close()  # closing twice is fine
