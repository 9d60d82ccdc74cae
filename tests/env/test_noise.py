"""The noise models of :mod:`iapf_gym.noise`: statistics, reproducibility, validation."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils import seeding

from iapf_gym.noise import (
    ACTUATION_PRESETS,
    SENSOR_PRESETS,
    ActuationNoise,
    SensorNoise,
    apply_actuation_noise,
    apply_sensor_noise,
    episode_key,
    parse_actuation_noise,
    parse_sensor_noise,
)

MAX_RANGE = 5.0


def _scans(n_envs: int = 64, n_beams: int = 32, steps: int = 40) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.3, MAX_RANGE, size=(n_envs, n_beams))
    ranges[:, ::4] = MAX_RANGE  # a quarter of the beams without a return
    keys = np.array([episode_key(seeding.np_random(s)[0]) for s in range(n_envs)])
    return ranges, keys, np.arange(steps)


def _noisy(noise: SensorNoise, steps: int = 40) -> tuple[np.ndarray, np.ndarray]:
    ranges, keys, step_ids = _scans(steps=steps)
    out = np.stack([apply_sensor_noise(ranges, noise, keys, np.full(len(keys), s), MAX_RANGE)
                    for s in step_ids])
    return np.broadcast_to(ranges, out.shape), out


def test_range_std_has_the_asked_spread_and_no_bias() -> None:
    truth, noisy = _noisy(SensorNoise(range_std=0.05))
    inner = (truth < MAX_RANGE - 0.5) & (truth > 0.5)  # away from the clips
    error = (noisy - truth)[inner]
    assert abs(error.std() - 0.05) < 0.005
    assert abs(error.mean()) < 0.002
    assert np.all(noisy[truth >= MAX_RANGE] == MAX_RANGE)  # no return stays no return
    assert noisy.min() >= 0.0 and noisy.max() <= MAX_RANGE


def test_dropout_turns_its_share_of_returns_into_no_return() -> None:
    truth, noisy = _noisy(SensorNoise(dropout=0.1))
    returns = truth < MAX_RANGE
    dropped = (noisy == MAX_RANGE) & returns
    assert 0.08 <= dropped.sum() / returns.sum() <= 0.12
    assert np.array_equal(noisy[returns & ~dropped], truth[returns & ~dropped])


def test_spurious_returns_are_shorter_than_the_truth() -> None:
    truth, noisy = _noisy(SensorNoise(spurious=0.05))
    changed = noisy != truth
    assert 0.04 <= changed.mean() <= 0.06
    assert np.all(noisy[changed] < truth[changed])


def test_same_key_same_noise_any_batch_shape() -> None:
    ranges, keys, _ = _scans()
    noise = SENSOR_PRESETS["harsh"]
    steps = np.arange(len(keys))
    batch = apply_sensor_noise(ranges, noise, keys, steps, MAX_RANGE)
    for i in (0, 17, 63):
        one = apply_sensor_noise(ranges[i:i + 1], noise, keys[i:i + 1], steps[i:i + 1],
                                 MAX_RANGE)
        assert np.array_equal(one[0], batch[i])
    other = apply_sensor_noise(ranges, noise, keys, steps + 1, MAX_RANGE)
    assert not np.array_equal(other, batch)  # another step, other numbers


def test_episode_key_leaves_the_generator_stream_alone() -> None:
    drawn, _ = seeding.np_random(7)
    keyed, _ = seeding.np_random(7)
    first, second = episode_key(keyed), episode_key(keyed)
    assert first != second  # a new key per episode
    assert np.array_equal(drawn.random(5), keyed.random(5))
    again, _ = seeding.np_random(7)
    assert episode_key(again) == first


def test_actuation_noise_is_proportional_to_the_command() -> None:
    keys = np.array([episode_key(seeding.np_random(s)[0]) for s in range(2000)])
    commands = np.tile([[0.8, 0.5]], (2000, 1))
    noisy = apply_actuation_noise(commands, ActuationNoise(0.03, 0.1), keys,
                                  np.zeros(2000, dtype=np.int64), diff=True)
    relative = (noisy - commands) / commands
    assert abs(relative[:, 0].std() - 0.03) < 0.003
    assert abs(relative[:, 1].std() - 0.1) < 0.01
    still = apply_actuation_noise(np.zeros((3, 2)), ACTUATION_PRESETS["harsh"], keys[:3],
                                  np.zeros(3, dtype=np.int64), diff=False)
    assert np.array_equal(still, np.zeros((3, 2)))  # a robot at rest stays at rest


@pytest.mark.parametrize(("value", "message"), [
    ("loud", "preset"), ({"range_sd": 0.1}, "unknown key"), ({"range_std": -1.0}, ">= 0"),
    ({"dropout": 1.0}, "probability"), ({"spurious": float("nan")}, "finite"),
    ({"range_std": True}, "number"), (3, "expected None"),
])
def test_bad_sensor_noise_is_named(value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_sensor_noise(value)


def test_parse_presets_dicts_and_off() -> None:
    assert parse_sensor_noise("realistic") == SENSOR_PRESETS["realistic"]
    assert parse_sensor_noise({"range_std": 0.05}) == SensorNoise(range_std=0.05)
    assert parse_sensor_noise({"range_std": 0}) is None
    assert parse_sensor_noise(None) is None
    assert parse_actuation_noise("realistic") == ActuationNoise(0.03, 0.03)
    with pytest.raises(ValueError, match="at most 1"):
        parse_actuation_noise({"linear": 2.0})


@pytest.mark.parametrize("noise", [SENSOR_PRESETS["realistic"], SENSOR_PRESETS["harsh"],
                                   SensorNoise(range_std=3.0, dropout=0.5, spurious=0.5),
                                   SensorNoise(spurious=0.2)], ids=str)
def test_numba_and_numpy_backends_give_the_same_bits(noise: SensorNoise) -> None:
    pytest.importorskip("numba")
    rng = np.random.default_rng(5)
    ranges = rng.uniform(0.0, 6.0, size=(37, 19))  # beyond max_range too: no return
    ranges[0, 0] = 0.0
    keys = rng.integers(0, 2**63, size=37, dtype=np.uint64) * np.uint64(2)
    steps = rng.integers(0, 10**7, size=37)
    sensed = [apply_sensor_noise(ranges, noise, keys, steps, MAX_RANGE, backend=backend)
              for backend in ("numpy", "numba")]
    assert sensed[0].tobytes() == sensed[1].tobytes()
    commands = rng.uniform(-2.0, 2.0, size=(37, 2))
    for diff in (False, True):
        applied = [apply_actuation_noise(commands, ActuationNoise(0.1, 0.3), keys, steps, diff,
                                         backend=backend) for backend in ("numpy", "numba")]
        assert applied[0].tobytes() == applied[1].tobytes()
        assert not np.array_equal(applied[0], commands)


def test_off_and_unknown_backends() -> None:
    assert parse_sensor_noise("none") is None and parse_actuation_noise("none") is None
    with pytest.raises(ValueError, match="backend: expected one of"):
        apply_sensor_noise(np.ones((1, 2)), SENSOR_PRESETS["harsh"], np.zeros(1, np.uint64),
                           np.zeros(1), MAX_RANGE, backend="cuda")
