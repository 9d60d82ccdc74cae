"""Sensor and actuation noise in the envs: the statistics of the scans, seeding, the single and
the vector env bit for bit, unchanged dynamics, the scenario keys, bad input, presets."""

from __future__ import annotations

import hashlib
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from iapf_gym import Obstacle, Scenario
from iapf_gym.env import IAPFNavEnv
from iapf_gym.kinematics import DriveLimits, diff_applied
from iapf_gym.noise import ACTUATION_PRESETS, SENSOR_PRESETS, ActuationNoise, SensorNoise
from iapf_gym.vector import IAPFNavVectorEnv

MAX_RANGE = 5.0
NOISE_IDS = ("IAPF-Nav-v0", "IAPF-Nav-Dynamic-v0", "IAPF-Nav-Diff-v0")
SCENARIO = Scenario(name="room", size=(12.0, 8.0), robot_radius=0.2, start=(1.0, 4.0),
                    goal=(11.0, 4.0), obstacles=(Obstacle((6.0, 4.0), 0.8),
                                                 Obstacle((4.0, 2.0), 0.5, known=False)))


def _lidar(observations: np.ndarray, n_beams: int) -> np.ndarray:
    return observations[..., -n_beams:].astype(np.float64) * MAX_RANGE


def _scans(sensor_noise: Any, steps: int = 60, n_envs: int = 16
           ) -> tuple[np.ndarray, np.ndarray]:
    """(true, read) ranges [m] of a vector env driven by random actions, (steps, N, beams)."""
    env = IAPFNavVectorEnv(n_envs, autoreset_mode=AutoresetMode.SAME_STEP,
                           sensor_noise=sensor_noise)
    observations, _ = env.reset(seed=100)
    rng = np.random.default_rng(0)
    truth, read = [], []
    for _ in range(steps):
        truth.append(env._true_ranges.copy())
        read.append(_lidar(observations, env.lidar.config.n_beams))
        observations, *_ = env.step(rng.uniform(-0.5, 0.5, size=(n_envs, 2)))
    return np.array(truth), np.array(read)


def test_range_std_on_env_scans_has_the_asked_spread_and_no_bias() -> None:
    truth, read = _scans({"range_std": 0.05})
    inner = (truth > 0.3) & (truth < MAX_RANGE - 0.3)  # returns away from the clips
    assert inner.sum() > 2000
    error = (read - truth)[inner]
    assert abs(error.std() - 0.05) <= 0.005  # within 10%
    assert abs(error.mean()) <= 0.003
    assert np.all(read[truth >= MAX_RANGE] == MAX_RANGE)  # no dropout, no spurious: none
    assert read.min() >= 0.0 and read.max() <= MAX_RANGE


def test_dropout_on_env_scans_turns_ten_percent_of_returns_into_no_return() -> None:
    truth, read = _scans({"dropout": 0.1})
    returns = truth < MAX_RANGE - 1e-3  # float32 observations: clear of the 1.0 they round to
    assert returns.sum() > 2000
    share = (read[returns] == MAX_RANGE).mean()
    assert 0.08 <= share <= 0.12
    kept = returns & (read < MAX_RANGE)
    np.testing.assert_allclose(read[kept], truth[kept], rtol=0, atol=1e-5)  # float32 only


def _episode_digest(env_id: str, seed: int, steps: int = 120, **kwargs: Any) -> str:
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed)
    digest = hashlib.sha256()
    observation, _ = env.reset(seed=seed)
    digest.update(observation.tobytes())
    for _ in range(steps):
        observation, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2))
        digest.update(observation.tobytes())
        digest.update(np.float64(reward).tobytes())
        digest.update(np.asarray(info["position"], np.float64).tobytes())
        if terminated or truncated:
            observation, _ = env.reset()
            digest.update(observation.tobytes())
    return digest.hexdigest()


@pytest.mark.parametrize("env_id", ["IAPF-Nav-v0", "IAPF-Nav-Diff-v0"])
def test_same_seed_same_noisy_episode_and_another_seed_another(env_id: str) -> None:
    noisy = {"sensor_noise": "harsh", "actuation_noise": "realistic"}
    first = _episode_digest(env_id, 3, **noisy)
    assert _episode_digest(env_id, 3, **noisy) == first
    assert _episode_digest(env_id, 4, **noisy) != first
    assert _episode_digest(env_id, 3) != first  # the noise is there


def _assert_same_step(mine: tuple, theirs: tuple, index: int, where: str) -> None:
    observation, reward, terminated, truncated, info = theirs
    assert mine[1][index] == reward, where
    assert mine[2][index] == terminated and mine[3][index] == truncated, where
    source = mine[4]["final_info"] if terminated or truncated else mine[4]
    for key in ("position", "velocity", "applied_command", "heading"):
        if key in info:
            np.testing.assert_array_equal(source[key][index], info[key], err_msg=where,
                                          strict=True)
    final = mine[4]["final_obs"][index] if terminated or truncated else mine[0][index]
    np.testing.assert_array_equal(final, observation, err_msg=where, strict=True)


@pytest.mark.parametrize("env_id", NOISE_IDS)
@pytest.mark.parametrize("noise", [{"sensor_noise": "harsh"}, {"actuation_noise": "harsh"}],
                         ids=["sensor", "actuation"])
def test_vector_env_equals_single_envs_bit_for_bit_with_autoreset(
        env_id: str, noise: dict[str, str]) -> None:
    """Env i of the native vector env is the single env seeded s + i, automatic resets
    included: its episode keys are taken from its own generator in the same order."""
    n_envs, seed = 3, 40
    kwargs = {"max_accel": 2.0, **noise} if env_id == "IAPF-Nav-v0" else noise  # applied_command
    vector = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                          autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    singles = [gym.make(env_id, **kwargs) for _ in range(n_envs)]
    observations, infos = vector.reset(seed=seed)
    for index, env in enumerate(singles):
        observation, info = env.reset(seed=seed + index)
        np.testing.assert_array_equal(observations[index], observation, strict=True)
        for key in ("sensor_noise", "actuation_noise"):
            expected = info[key]
            batched = infos[key]
            got = None if not isinstance(batched, dict) else {
                name: batched[name][index] for name in expected}
            assert got == expected
    rng = np.random.default_rng(seed)
    held = rng.uniform(-1, 1, size=(n_envs, 2))
    ended = 0
    for step in range(300):
        if step % 20 == 0:
            held = rng.uniform(-1, 1, size=(n_envs, 2))
            held[:, 0] = 0.5 + 0.5 * np.abs(held[:, 0])  # both robots drive into things
        mine = vector.step(held)
        for index, env in enumerate(singles):
            theirs = env.step(held[index])
            _assert_same_step(mine, theirs, index, f"{env_id} step {step} env {index}")
            if theirs[2] or theirs[3]:
                ended += 1
                env.reset()
    assert ended >= 2  # automatic resets were covered


@pytest.mark.parametrize("env_id", NOISE_IDS)
def test_sensor_noise_never_changes_the_dynamics(env_id: str) -> None:
    """Same actions, same robot path and scenarios bit for bit; only the lidar entries differ,
    and the exact scan is the noise-free observation's."""
    exact, noisy = gym.make(env_id), gym.make(env_id, sensor_noise="harsh")
    rng = np.random.default_rng(1)
    n_beams = exact.unwrapped.lidar.config.n_beams
    (exact_obs, exact_info), (noisy_obs, noisy_info) = (exact.reset(seed=9),
                                                        noisy.reset(seed=9))
    differs = 0
    for _ in range(250):
        assert exact_info["position"].tobytes() == noisy_info["position"].tobytes()
        np.testing.assert_array_equal(exact_obs[:-n_beams], noisy_obs[:-n_beams], strict=True)
        np.testing.assert_array_equal(noisy.unwrapped._true_ranges, exact.unwrapped._ranges,
                                      strict=True)
        differs += int(not np.array_equal(exact_obs, noisy_obs))
        action = rng.uniform(-1, 1, 2)
        exact_obs, _, exact_done, exact_cut, exact_info = exact.step(action)
        noisy_obs, _, noisy_done, noisy_cut, noisy_info = noisy.step(action)
        assert (exact_done, exact_cut) == (noisy_done, noisy_cut)
        if exact_done or exact_cut:
            (exact_obs, exact_info), (noisy_obs, noisy_info) = exact.reset(), noisy.reset()
            assert exact_info["scenario"] == noisy_info["scenario"]  # draws unchanged
    assert differs > 200


def test_actuation_noise_perturbs_the_applied_command_within_the_limits() -> None:
    noisy = gym.make("IAPF-Nav-Diff-v0", actuation_noise={"linear": 0.1, "angular": 0.1})
    _, info = noisy.reset(seed=2)
    assert info["actuation_noise"] == {"linear": 0.1, "angular": 0.1}
    limits = info["drive_limits"]
    relative = []
    for _ in range(40):
        action = np.array([0.6, 0.4])
        previous = noisy.unwrapped._world.command
        clean = np.array(diff_applied(0.6, 0.4, *previous, DriveLimits(), 0.1))
        applied = noisy.step(action)[4]["applied_command"]
        assert -limits["max_reverse_speed"] <= applied[0] <= limits["max_forward_speed"]
        assert abs(applied[1]) <= limits["max_turn_rate"]
        relative.append(applied / clean - 1.0)
    spread = np.std(relative, axis=0)
    assert np.all((spread > 0.05) & (spread < 0.15))  # 10% of the command, about
    # the holonomic robot at top speed: perturbed, never faster than max_speed
    env = gym.make("IAPF-Nav-v0", actuation_noise="harsh", max_accel=100.0)
    env.reset(seed=0)
    speeds = [np.hypot(*env.step(np.array([1.0, 0.0]))[4]["applied_command"])
              for _ in range(20)]
    assert max(speeds) <= 1.0 and min(speeds) < 0.999


def test_noise_is_off_by_default_and_the_reset_info_names_the_models() -> None:
    env = gym.make("IAPF-Nav-v0")
    observation, info = env.reset(seed=0)
    assert info["sensor_noise"] is None and info["actuation_noise"] is None
    np.testing.assert_array_equal(observation[4:], (env.unwrapped._true_ranges / MAX_RANGE)
                                  .astype(np.float32), strict=True)
    noisy = gym.make("IAPF-Nav-v0", sensor_noise="realistic", actuation_noise="realistic")
    _, info = noisy.reset(seed=0)
    assert info["sensor_noise"] == SENSOR_PRESETS["realistic"].to_dict()
    assert info["actuation_noise"] == ACTUATION_PRESETS["realistic"].to_dict()
    _, _, _, _, step_info = noisy.step(np.zeros(2))
    assert set(step_info) == set(env.step(np.zeros(2))[4])  # no true ranges, no extra keys


def test_presets_follow_their_anchors_and_harsh_is_harsher() -> None:
    realistic, harsh = SENSOR_PRESETS["realistic"], SENSOR_PRESETS["harsh"]
    assert 0.01 < realistic.range_std < 0.2  # between TurtleBot3's LDS and IR-SIM's default
    assert 0.005 <= realistic.dropout <= 0.02 and 0.002 <= realistic.spurious <= 0.005
    assert harsh.range_std == 0.2  # IR-SIM's
    assert all(getattr(harsh, name) > getattr(realistic, name)
               for name in ("range_std", "dropout", "spurious"))
    assert ACTUATION_PRESETS["realistic"] == ActuationNoise(0.03, 0.03)  # IR-SIM's alpha
    for preset in ("realistic", "harsh"):
        _, info = gym.make("IAPF-Nav-Unknown-v0", sensor_noise=preset).reset(seed=0)
        assert info["sensor_noise"] == SENSOR_PRESETS[preset].to_dict()


def test_scenario_keys_round_trip_and_the_kwarg_overrides_them() -> None:
    noisy = Scenario(**{**SCENARIO.__dict__, "sensor_noise": "realistic",
                        "actuation_noise": {"linear": 0.05}})
    assert noisy.actuation_noise == ActuationNoise(linear=0.05)
    data = noisy.to_dict()
    assert data["sensor_noise"] == "realistic"
    assert data["actuation_noise"] == {"linear": 0.05, "angular": 0.0}
    assert Scenario.from_json(noisy.to_json()) == noisy
    assert "sensor_noise" not in SCENARIO.to_dict()  # absent when unset: old files unchanged

    _, info = gym.make("IAPF-Nav-v0", scenario=data).reset(seed=0)
    assert info["sensor_noise"] == SENSOR_PRESETS["realistic"].to_dict()
    assert info["actuation_noise"] == {"linear": 0.05, "angular": 0.0}
    _, info = gym.make("IAPF-Nav-v0", scenario=data, sensor_noise="none",
                       actuation_noise="harsh").reset(seed=0)
    assert info["sensor_noise"] is None  # the kwarg overrides, "none" included
    assert info["actuation_noise"] == ACTUATION_PRESETS["harsh"].to_dict()
    _, info = gym.make("IAPF-Nav-v0", scenario=data,
                       sensor_noise={"range_std": 0.07}).reset(seed=0)
    assert info["sensor_noise"] == SensorNoise(range_std=0.07).to_dict()
    # a scenario given at reset brings its noise for that episode only
    env = gym.make("IAPF-Nav-v0")
    assert env.reset(seed=0, options={"scenario": noisy})[1]["sensor_noise"] is not None
    assert env.reset()[1]["sensor_noise"] is None
    vector = IAPFNavVectorEnv(2, scenario=[SCENARIO, noisy])
    _, infos = vector.reset(seed=0)
    assert infos["sensor_noise"][0] is None
    assert infos["sensor_noise"][1] == SENSOR_PRESETS["realistic"].to_dict()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"sensor_noise": "loud"}, r"sensor_noise: expected None, 'none', a preset"),
    ({"sensor_noise": {"range_sd": 0.1}}, r"sensor_noise: unknown key\(s\) \['range_sd'\]"),
    ({"sensor_noise": {"dropout": 1.5}}, r"sensor_noise.dropout: expected a probability"),
    ({"sensor_noise": {"range_std": -0.1}}, r"sensor_noise.range_std: expected a finite"),
    ({"sensor_noise": 0.05}, r"sensor_noise: expected None, a preset .* or a dict, got float"),
    ({"actuation_noise": {"linear": 2.0}}, r"actuation_noise.linear: expected at most 1"),
    ({"actuation_noise": "gentle"}, r"actuation_noise: expected None, 'none', a preset"),
])
def test_bad_noise_arguments_raise_naming_the_problem(kwargs: dict[str, Any], match: str
                                                      ) -> None:
    with pytest.raises(ValueError, match=match):
        IAPFNavEnv(**kwargs)
    with pytest.raises(ValueError, match=match):
        IAPFNavVectorEnv(2, **kwargs)


@pytest.mark.parametrize(("extra", "match"), [
    ({"sensor_noise": "loud"}, r"sensor_noise: expected None"),
    ({"actuation_noise": {"angle": 0.1}}, r"actuation_noise: unknown key"),
    ({"sensor_noise": [0.1]}, r"sensor_noise: expected None, a preset"),
])
def test_bad_scenario_noise_keys_raise_naming_the_key(extra: dict[str, Any], match: str
                                                      ) -> None:
    with pytest.raises(ValueError, match=match):
        Scenario.from_dict({**SCENARIO.to_dict(), **extra})
