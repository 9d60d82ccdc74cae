"""The differential-drive robot (issue 19): its kinematics and limits, its observation and
info, the diff ids against both env checkers, the native vector env against the single env bit
for bit, and the holonomic robot unchanged bit for bit."""

from __future__ import annotations

import hashlib
import math
import pickle
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from iapf_gym import DIFF_ENV_IDS, DriveLimits, Obstacle, Scenario
from iapf_gym.env import IAPFNavEnv
from iapf_gym.kinematics import accel_limit, diff_applied, wrap_angle
from iapf_gym.sensors import Lidar, LidarConfig, numba_available
from iapf_gym.vector import IAPFNavVectorEnv

LIMITS = DriveLimits()
DT = 0.1
#: an empty 40 m x 40 m world: nothing within reach of a robot that starts in the middle and
#: drives for a few seconds
OPEN = Scenario(name="open", size=(40.0, 40.0), robot_radius=0.2, start=(20.0, 20.0),
                goal=(38.0, 38.0))


def _open_env(**kwargs: Any) -> IAPFNavEnv:
    return IAPFNavEnv(scenario=OPEN, kinematics="diff", **kwargs)


def test_a_pure_turn_turns_in_place_by_the_rate_limited_turn_rate() -> None:
    env = _open_env()
    _, info = env.reset(seed=0)
    start, heading = info["position"].copy(), env._world.heading  # type: ignore[union-attr]
    assert heading == pytest.approx(math.atan2(18.0, 18.0))  # toward the goal
    previous_w = 0.0
    for step in range(1, 11):
        _, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
        w = min(step * LIMITS.max_angular_accel * DT, LIMITS.max_turn_rate)
        assert info["applied_command"][0] == 0.0
        assert info["applied_command"][1] == pytest.approx(w, abs=1e-12)
        np.testing.assert_allclose(info["position"], start, rtol=0, atol=1e-9)
        # the first physics_dt still turns at the previous rate (the actuation delay)
        expected = heading + previous_w * 0.005 + w * 0.095
        assert env._world.heading == pytest.approx(expected, abs=1e-12)  # type: ignore[union-attr]
        assert info["heading"] == pytest.approx(wrap_angle(expected), abs=1e-12)
        heading, previous_w = env._world.heading, w  # type: ignore[union-attr]
    assert previous_w == LIMITS.max_turn_rate  # reached the limit and stayed there


def test_a_forward_command_from_rest_accelerates_within_the_limit() -> None:
    env = _open_env()
    env.reset(seed=0)
    for step in range(1, 16):
        _, _, _, _, info = env.step(np.array([1.0, 0.0]))
        v = min(step * LIMITS.max_linear_accel * DT, LIMITS.max_forward_speed)
        assert info["applied_command"][0] == pytest.approx(v, abs=1e-12)
        # the body's speed at the end of the step is the applied v (it moved at the previous
        # step's v during the first physics_dt)
        assert float(np.hypot(*info["velocity"])) == pytest.approx(v, abs=1e-12)
    assert info["applied_command"][0] == LIMITS.max_forward_speed


def test_reverse_and_turn_rate_are_limited() -> None:
    env = _open_env()
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([-5.0, -5.0]))  # clipped to [-1, 1] first
    assert info["applied_command"][0] == -LIMITS.max_reverse_speed
    assert info["applied_command"][1] == -LIMITS.max_turn_rate
    observation, *_ = env.step(np.array([-1.0, -1.0]))
    assert observation[2] == np.float32(-LIMITS.max_reverse_speed / LIMITS.max_forward_speed)
    assert observation[3] == -1.0
    assert env.observation_space.contains(observation)


def test_velocity_stays_along_the_heading_and_rate_limits_hold_for_random_actions() -> None:
    env = _open_env()
    env.reset(seed=1)
    rng = np.random.default_rng(5)
    previous = np.zeros(2)
    for _ in range(150):
        _, _, terminated, _, info = env.step(rng.uniform(-1.5, 1.5, size=2))
        assert not terminated
        applied, heading = info["applied_command"], env._world.heading  # type: ignore[union-attr]
        assert abs(applied[0] - previous[0]) <= LIMITS.max_linear_accel * DT + 1e-12
        assert abs(applied[1] - previous[1]) <= LIMITS.max_angular_accel * DT + 1e-12
        assert -LIMITS.max_reverse_speed <= applied[0] <= LIMITS.max_forward_speed
        assert abs(applied[1]) <= LIMITS.max_turn_rate
        np.testing.assert_allclose(
            info["velocity"], applied[0] * np.array((math.cos(heading), math.sin(heading))),
            rtol=0, atol=1e-9)
        assert -math.pi <= info["heading"] < math.pi
        previous = applied


def test_command_mapping_on_floats_and_arrays_is_the_same() -> None:
    rng = np.random.default_rng(0)
    a_v, a_w = rng.uniform(-2, 2, 200), rng.uniform(-2, 2, 200)
    prev_v, prev_w = rng.uniform(-0.3, 1, 200), rng.uniform(-1.5, 1.5, 200)
    v, w = diff_applied(a_v, a_w, prev_v, prev_w, LIMITS, DT)
    for index in range(200):
        single = diff_applied(float(a_v[index]), float(a_w[index]), float(prev_v[index]),
                              float(prev_w[index]), LIMITS, DT)
        assert single == (v[index], w[index])
    x, y = accel_limit(a_v, a_w, prev_v, prev_w, 0.25)
    assert np.all(np.hypot(x - prev_v, y - prev_w) <= 0.25 + 1e-12)
    for index in range(200):
        assert accel_limit(float(a_v[index]), float(a_w[index]), float(prev_v[index]),
                           float(prev_w[index]), 0.25) == (x[index], y[index])


def test_observation_is_in_the_robot_frame() -> None:
    env = _open_env()
    observation, info = env.reset(seed=0)
    assert env.observation_space.shape == (6 + 32,)
    diagonal = math.hypot(40.0, 40.0)
    # the robot faces the goal: the goal is straight ahead
    assert observation[0] == pytest.approx(math.hypot(18.0, 18.0) / diagonal, abs=1e-6)
    assert observation[1] == pytest.approx(0.0, abs=1e-6)
    assert observation[4:6] == pytest.approx([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    np.testing.assert_array_equal(info["lidar_angles"], 2 * np.pi * np.arange(32) / 32)
    assert info["kinematics"] == "diff"
    assert info["drive_limits"] == LIMITS.to_dict()
    assert info["max_speed"] == LIMITS.max_forward_speed
    # beam 0 points along the heading: 20 m along the diagonal reaches no wall within 5 m
    # (the max range), while a robot facing a wall sees it in beam 0
    facing = Scenario(name="facing", size=(10.0, 10.0), robot_radius=0.2, start=(8.0, 5.0),
                      goal=(2.0, 5.0), start_heading=0.0)
    env = IAPFNavEnv(scenario=facing, kinematics="diff")
    observation, _ = env.reset(seed=0)
    assert observation[6] == pytest.approx(2.0 / 5.0)  # the wall at x = 10, 2 m ahead
    assert observation[6 + 16] == 1.0  # behind: the far wall is 8 m away, beyond range
    assert observation[0] < 0.0  # the goal is behind the robot
    assert observation[1] == pytest.approx(0.0, abs=1e-7)


def test_rotated_lidar_scan_and_batch_backends_agree_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    n_envs, n_circles = 16, 30
    origins = rng.uniform(1, 9, size=(n_envs, 2))
    circles = np.concatenate((rng.uniform(0, 10, size=(n_envs, n_circles, 2)),
                              rng.uniform(0.1, 0.6, size=(n_envs, n_circles, 1))), axis=2)
    counts = rng.integers(0, n_circles + 1, size=n_envs)
    sizes = np.full((n_envs, 2), 10.0)
    headings = rng.uniform(-10, 10, size=n_envs)
    headings[:4] = (0.0, math.pi / 2, -math.pi, math.pi)  # beams exactly along the axes
    rotations = np.column_stack((np.cos(headings), np.sin(headings)))
    numpy_lidar = Lidar(LidarConfig(), backend="numpy")
    batch = numpy_lidar.scan_batch(origins, circles, counts, sizes, rotations=rotations)
    for env in range(n_envs):
        single = numpy_lidar.scan(origins[env], circles[env, :counts[env]], (10.0, 10.0),
                                  (rotations[env, 0], rotations[env, 1]))
        np.testing.assert_array_equal(single, batch[env], strict=True)
    unrotated = numpy_lidar.scan_batch(origins, circles, counts, sizes)
    assert not np.array_equal(unrotated[4:], batch[4:])  # the rotation matters
    np.testing.assert_array_equal(  # heading 0 is the holonomic robot's beams
        numpy_lidar.scan_batch(origins, circles, counts, sizes,
                               rotations=np.tile([1.0, 0.0], (n_envs, 1))), unrotated)
    if numba_available():
        numba_batch = Lidar(LidarConfig(), backend="numba").scan_batch(
            origins, circles, counts, sizes, rotations=rotations)
        np.testing.assert_array_equal(numba_batch, batch, strict=True)


def _episode_bytes(env: gym.Env, seed: int, steps: int) -> bytes:
    rng = np.random.default_rng(seed)
    digest = hashlib.sha256()
    observation, _ = env.reset(seed=seed)
    digest.update(observation.tobytes())
    for _ in range(steps):
        observation, reward, terminated, truncated, info = env.step(
            rng.uniform(-1, 1, 2).astype(np.float32))
        digest.update(observation.tobytes())
        digest.update(np.float64(reward).tobytes())
        digest.update(bytes([terminated, truncated]))
        digest.update(np.asarray(info["position"], np.float64).tobytes())
        if terminated or truncated:
            observation, _ = env.reset()
            digest.update(observation.tobytes())
    return digest.digest()


@pytest.mark.parametrize("env_id", sorted(DIFF_ENV_IDS))
def test_same_seed_same_episode_bit_for_bit(env_id: str) -> None:
    assert _episode_bytes(gym.make(env_id), 4, 150) == _episode_bytes(gym.make(env_id), 4, 150)
    assert _episode_bytes(gym.make(env_id), 4, 150) != _episode_bytes(gym.make(env_id), 5, 150)


#: sha256 of 200 steps with random actions (seed 3; :func:`_episode_bytes` with hexdigest),
#: recorded from the commit before the diff robot existed (6f3fda2)
HOLONOMIC_GOLDEN = {
    "IAPF-Nav-v0": "5820b1d7241c768f73cb1bd2a285de32a4908a61d6577d7f7b808993467b8671",
    "IAPF-Nav-Dynamic-v0": "75ac627a99dbcb0f33b78f116a89a66702426ef8355f9629f209bf9ec514aee0",
}


@pytest.mark.parametrize("env_id", sorted(HOLONOMIC_GOLDEN))
def test_holonomic_robot_is_unchanged_bit_for_bit(env_id: str) -> None:
    assert _episode_bytes(gym.make(env_id), 3, 200).hex() == HOLONOMIC_GOLDEN[env_id]
    _, info = gym.make(env_id).reset(seed=0)
    assert info["kinematics"] == "holonomic"
    assert "heading" not in info and "drive_limits" not in info


class _NoKnownObstacles(gym.Wrapper):
    """``SyncVectorEnv`` cannot stack ``known_obstacles`` of different row counts (trap
    scenarios); it is compared in tests/env/test_autoreset.py, so drop it here."""

    def reset(self, **kwargs: Any) -> Any:
        observation, info = self.env.reset(**kwargs)
        info.pop("known_obstacles", None)
        return observation, info


def _ended_step(mine: tuple, theirs: tuple, where: str) -> np.ndarray:
    for part in range(4):
        np.testing.assert_array_equal(mine[part], theirs[part], err_msg=f"{where}[{part}]",
                                      strict=True)
    for key in ("heading", "applied_command", "position", "velocity"):
        np.testing.assert_array_equal(mine[4][key], theirs[4][key], err_msg=f"{where} {key}",
                                      strict=True)
    return mine[2] | mine[3]


@pytest.mark.parametrize("env_id", sorted(DIFF_ENV_IDS))
def test_vector_env_equals_single_envs_bit_for_bit_with_autoreset(env_id: str) -> None:
    n_envs, seed = 4, 21
    ours = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point")
    assert isinstance(ours, IAPFNavVectorEnv)
    sync = SyncVectorEnv([lambda: _NoKnownObstacles(gym.make(env_id)) for _ in range(n_envs)],
                         autoreset_mode=AutoresetMode.NEXT_STEP)
    mine, theirs = ours.reset(seed=seed), sync.reset(seed=seed)
    np.testing.assert_array_equal(mine[0], theirs[0], strict=True)
    rng = np.random.default_rng(seed)
    ended = 0
    held = rng.uniform(-1, 1, size=(n_envs, 2))
    for step in range(400):
        if step % 25 == 0:
            held = rng.uniform(-1, 1, size=(n_envs, 2))
            held[:, 0] = 0.5 + 0.5 * np.abs(held[:, 0])  # forward: the robots reach walls
            held[:, 1] *= 0.3
        done = _ended_step(ours.step(held), sync.step(held), f"{env_id} step {step}")
        ended += int(done.sum())
    assert ended >= 2  # episode ends and the automatic resets after them were covered


@pytest.mark.parametrize("env_id", sorted(DIFF_ENV_IDS))
def test_diff_ids_pass_both_env_checkers(env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env as gym_check_env

    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym.make(env_id).unwrapped, skip_render_check=True)
        sb3_checker.check_env(gym.make(env_id).unwrapped, warn=True)
    assert gym.spec(env_id).kwargs["kinematics"] == "diff"
    assert gym.spec(env_id).vector_entry_point == "iapf_gym.vector:IAPFNavVectorEnv"


def test_every_id_takes_the_diff_kwarg_and_scenario_keys() -> None:
    env = gym.make("IAPF-Nav-Narrow-v0", kinematics="diff")
    observation, info = env.reset(seed=0)
    assert observation.shape == (38,) and info["kinematics"] == "diff"
    scenario = Scenario.from_dict({**OPEN.to_dict(), "kinematics": "diff",
                                   "start_heading": 1.0})
    assert scenario.kinematics == "diff" and scenario.start_heading == 1.0
    assert Scenario.from_json(scenario.to_json()) == scenario
    assert "kinematics" not in OPEN.to_dict()
    env = IAPFNavEnv(scenario=scenario)  # the scenario's key chooses the robot
    _, info = env.reset(seed=0)
    assert info["kinematics"] == "diff" and info["heading"] == 1.0
    _, info = IAPFNavEnv(scenario=scenario, kinematics="holonomic").reset(seed=0)  # overrides
    assert info["kinematics"] == "holonomic"
    with pytest.raises(ValueError, match=r"scenario\.kinematics"):
        IAPFNavEnv(scenario="paper").reset(options={"scenario": scenario})


def test_holonomic_max_accel_limits_the_velocity_change() -> None:
    env = IAPFNavEnv(scenario=OPEN, max_accel=2.0)
    _, info = env.reset(seed=0)
    assert info["max_accel"] == 2.0
    rng = np.random.default_rng(2)
    previous = np.zeros(2)
    for _ in range(50):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, 2))
        applied = info["applied_command"]
        assert np.hypot(*(applied - previous)) <= 2.0 * DT + 1e-12
        np.testing.assert_allclose(info["velocity"], applied, rtol=0, atol=1e-12)
        previous = applied


def test_pickled_diff_env_continues_identically() -> None:
    env = gym.make("IAPF-Nav-Dynamic-Diff-v0")
    env.reset(seed=2)
    for _ in range(20):
        env.step(np.array([0.8, 0.4]))
    copy = pickle.loads(pickle.dumps(env))
    for _ in range(30):
        mine, theirs = env.step(np.array([0.5, -0.7])), copy.step(np.array([0.5, -0.7]))
        np.testing.assert_array_equal(mine[0], theirs[0], strict=True)
        assert mine[4]["heading"] == theirs[4]["heading"]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"kinematics": "ackermann"}, "kinematics: expected one of"),
    ({"kinematics": 1}, "kinematics: expected one of"),
    ({"kinematics": "diff", "drive_limits": {"max_turn_rate": -1.0}},
     "drive_limits.max_turn_rate: expected a positive"),
    ({"kinematics": "diff", "drive_limits": {"max_linear_accel": float("nan")}},
     r"drive_limits.max_linear_accel: expected a positive finite"),
    ({"kinematics": "diff", "drive_limits": {"max_reverse_speed": 2.0}},
     "drive_limits.max_reverse_speed: expected at most"),
    ({"kinematics": "diff", "drive_limits": {"max_speed": 2.0}}, "unknown key"),
    ({"kinematics": "diff", "drive_limits": [1.0]}, "drive_limits: expected DriveLimits"),
    ({"kinematics": "diff", "max_speed": 2.0}, "max_speed: expected None for the diff"),
    ({"kinematics": "diff", "max_accel": 1.0}, "max_accel: expected None for the diff"),
    ({"drive_limits": DriveLimits()}, "drive_limits: expected None for the holonomic"),
    ({"max_accel": 0.0}, "max_accel: expected a positive"),
    ({"max_accel": float("inf")}, "max_accel: expected a positive finite"),
])
def test_bad_arguments_raise_naming_the_problem(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        IAPFNavEnv(**kwargs)


@pytest.mark.parametrize(("extra", "match"), [
    ({"kinematics": "omni"}, "kinematics: expected one of"),
    ({"start_heading": float("nan")}, "start_heading: expected a finite"),
    ({"start_heading": "north"}, "start_heading: expected a number"),
])
def test_bad_scenario_keys_raise_naming_the_field(extra: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Scenario.from_dict({**OPEN.to_dict(), **extra})


def test_diff_action_nan_raises_and_vector_env_refuses_mixed_kinematics() -> None:
    env = _open_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    diff = Scenario.from_dict({**OPEN.to_dict(), "kinematics": "diff"})
    with pytest.raises(ValueError, match="mixed kinematics"):
        IAPFNavVectorEnv(num_envs=2, scenario=[OPEN, diff])
    vector = IAPFNavVectorEnv(num_envs=2, scenario=[OPEN, diff], kinematics="diff")
    observations, _ = vector.reset(seed=0)
    assert observations.shape == (2, 38)
    with pytest.raises(ValueError, match="actions\\[1\\]"):
        vector.step(np.array([[0.0, 0.0], [np.inf, 0.0]]))


def test_an_obstacle_ahead_ends_the_episode_as_a_collision() -> None:
    scenario = Scenario(name="ahead", size=(10.0, 10.0), robot_radius=0.2, start=(2.0, 5.0),
                        goal=(8.0, 5.0), obstacles=(Obstacle(center=(4.0, 5.0), radius=0.5),))
    env = IAPFNavEnv(scenario=scenario, kinematics="diff")
    env.reset(seed=0)
    for _ in range(60):
        _, _, terminated, _, info = env.step(np.array([1.0, 0.0]))
        if terminated:
            break
    assert terminated and info["collision"]
    assert 3.2 < info["position"][0] < 3.32 and info["position"][1] == pytest.approx(5.0)
