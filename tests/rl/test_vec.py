"""The stable-baselines3 adapter over the native vector env: what DummyVecEnv gives over
single envs, the VecEnv methods, the wrappers on top, and PPO training through it."""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

from agents.rl.config import PPOConfig
from agents.rl.envs import make_vec_env
from agents.rl.loading import load_ppo
from agents.rl.shaping import ProximityPenalty
from agents.rl.train import train_ppo
from agents.rl.vec import NativeVecEnv, VecProximityPenalty, approach_penalty
from iapf_gym.vector import IAPFNavVectorEnv

SAME = AutoresetMode.SAME_STEP  # stable-baselines3's autoreset, which NativeVecEnv needs

ENV_ID = "IAPF-Nav-v0"
TINY = PPOConfig(n_steps=128, batch_size=128, n_epochs=2, eval_freq=10_000, eval_episodes=2)


def _random_actions(steps: int, n_envs: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(steps, n_envs, 2)).astype(
        np.float32)


def _pair(n_envs: int, seed: int) -> tuple[NativeVecEnv, DummyVecEnv]:
    native = NativeVecEnv(IAPFNavVectorEnv(n_envs, autoreset_mode=SAME))
    dummy = DummyVecEnv([lambda: gym.make(ENV_ID) for _ in range(n_envs)])
    native.seed(seed)
    dummy.seed(seed)
    return native, dummy


def test_adapter_steps_like_dummy_vec_env_over_single_envs() -> None:
    n_envs = 3
    native, dummy = _pair(n_envs, seed=40)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    assert native.reset_infos[1]["scenario"] == dummy.reset_infos[1]["scenario"]
    done_count = truncated_count = 0
    for actions in _random_actions(1100, n_envs):
        mine = native.step(actions)
        theirs = dummy.step(actions)
        np.testing.assert_allclose(mine[0], theirs[0], rtol=0, atol=1e-9)
        assert mine[1].dtype == theirs[1].dtype == np.float32
        np.testing.assert_array_equal(mine[1], theirs[1])
        np.testing.assert_array_equal(mine[2], theirs[2])
        for index, (info, expected) in enumerate(zip(mine[3], theirs[3], strict=True)):
            for key in ("is_success", "collision", "TimeLimit.truncated"):
                assert info[key] == expected[key], (key, index)
            assert ("terminal_observation" in info) == ("terminal_observation" in expected)
            if "terminal_observation" in info:
                np.testing.assert_allclose(info["terminal_observation"],
                                           expected["terminal_observation"], atol=1e-9)
                done_count += 1
                truncated_count += info["TimeLimit.truncated"]
                assert native.reset_infos[index]["scenario"] == dummy.reset_infos[index][
                    "scenario"]
    assert done_count >= n_envs and truncated_count >= 1


def test_full_infos_hold_every_step_key() -> None:
    native = NativeVecEnv(IAPFNavVectorEnv(2, autoreset_mode=SAME), full_infos=True)
    native.seed(0)
    native.reset()
    _, _, _, infos = native.step(np.zeros((2, 2), dtype=np.float32))
    single = gym.make(ENV_ID)
    single.reset(seed=0)
    expected = single.step(np.zeros(2, dtype=np.float32))[4]
    assert set(infos[0]) == set(expected) | {"TimeLimit.truncated"}
    np.testing.assert_allclose(infos[0]["position"], expected["position"])
    assert infos[0]["reward_terms"] == pytest.approx(expected["reward_terms"])


def test_vec_env_methods() -> None:
    native = NativeVecEnv(IAPFNavVectorEnv(3, scenario="dynamic", autoreset_mode=SAME))
    assert native.seed(5) == [5, 6, 7]
    native.reset()
    assert native.get_attr("np_random_seed") == [5, 6, 7]
    scenarios = native.get_attr("scenario", indices=[2])
    assert len(scenarios) == 1 and scenarios[0] == native.vector_env.scenarios[2]
    assert native.get_attr("max_episode_steps") == [1000, 1000, 1000]
    assert native.get_attr("num_envs") == [3, 3, 3]
    obstacles = native.env_method("ground_truth_obstacles", indices=[0, 1])
    assert len(obstacles) == 2 and obstacles[0].shape[1] == 3
    assert native.env_is_wrapped(gym.Wrapper) == [False, False, False]
    native.set_attr("reward_weights", native.vector_env.reward_weights)
    with pytest.raises(ValueError, match=r"indices: expected all 3 envs"):
        native.set_attr("reward_weights", None, indices=[0])
    native.set_options({"scenario": "trap"})
    native.reset()
    assert all(s.name.startswith("trap") for s in native.get_attr("scenario"))
    with pytest.raises(ValueError, match=r"vector_env: expected an IAPFNavVectorEnv"):
        NativeVecEnv(gym.make_vec("CartPole-v1", num_envs=2))  # type: ignore[arg-type]


def test_vec_monitor_and_vec_normalize_work_on_top() -> None:
    venv = VecNormalize(VecMonitor(NativeVecEnv(IAPFNavVectorEnv(4, autoreset_mode=SAME))),
                        norm_obs=True, norm_reward=True)
    venv.seed(3)
    observations = venv.reset()
    assert observations.shape == (4, 36) and np.isfinite(observations).all()
    episodes = []
    for actions in _random_actions(1100, 4, seed=1):
        observations, rewards, dones, infos = venv.step(actions)
        assert np.isfinite(observations).all() and np.isfinite(rewards).all()
        episodes += [info["episode"] for info, done in zip(infos, dones, strict=True) if done]
    assert len(episodes) >= 4 and all(episode["l"] >= 1 for episode in episodes)
    assert all(episode["l"] <= 1000 for episode in episodes)


def _shaped_steps(weight: float, margin: float, steps: int = 600,
                  **approach: float) -> Iterator[tuple[dict, dict]]:
    """The shaping on the native vector env and on two single envs, seeded alike and stepped
    with the same random actions: the rewards asserted equal, each step's info pairs yielded
    (``approach``: the wrappers' approach_weight and approach_margin)."""
    native = VecProximityPenalty(NativeVecEnv(IAPFNavVectorEnv(2, autoreset_mode=SAME)),
                                 weight, margin, **approach)
    dummy = DummyVecEnv([lambda: ProximityPenalty(gym.make(ENV_ID), weight, margin, **approach)
                         for _ in range(2)])
    native.seed(8)
    dummy.seed(8)
    native.reset()
    dummy.reset()
    for actions in _random_actions(steps, 2, seed=2):
        mine, theirs = native.step(actions), dummy.step(actions)
        np.testing.assert_allclose(mine[1], theirs[1], rtol=0, atol=1e-6)
        yield from zip(mine[3], theirs[3], strict=True)


def test_vector_proximity_penalty_equals_the_single_env_wrapper() -> None:
    penalised = 0
    for info, expected in _shaped_steps(0.05, 0.3):
        assert info["proximity_penalty"] == pytest.approx(expected["proximity_penalty"],
                                                          abs=1e-12)
        penalised += expected["proximity_penalty"] > 0
    assert penalised > 0


def _holonomic(velocity: tuple[float, float], ranges: dict[int, float]) -> np.ndarray:
    """A holonomic observation: the velocity over top speed, 32 beams at 1 (no return) but
    ``ranges`` (beam -> metres)."""
    observation = np.ones((1, 36))
    observation[0, 2:4] = velocity
    for beam, metres in ranges.items():
        observation[0, 4 + beam] = metres / 5.0
    return observation


@pytest.mark.parametrize(("velocity", "ranges", "expected"), [
    ((1.0, 0.0), {0: 0.4}, 0.3 * (1 - 0.2 / 0.6)),  # full speed straight at it
    ((0.5, 0.0), {0: 0.4}, 0.15 * (1 - 0.2 / 0.6)),  # half the speed, half the charge
    ((0.0, 1.0), {0: 0.4}, 0.0),  # along the surface: a pass, not an approach
    ((-1.0, 0.0), {0: 0.4}, 0.0),  # moving away
    ((1.0, 0.0), {0: 0.9}, 0.0),  # clearance 0.7 m, beyond the margin
    ((0.0, 0.0), {0: 0.2}, 0.0),  # touching, at rest
    # beam 4 is at 45 degrees: the speed toward it is cos(45) of the speed
    ((1.0, 0.0), {4: 0.35}, 0.3 * np.cos(np.pi / 4) * (1 - 0.15 / 0.6)),
    # the worst beam counts, not the nearest: 0.3 m behind is harmless, 0.5 m ahead is not
    ((1.0, 0.0), {16: 0.3, 0: 0.5}, 0.3 * (1 - 0.3 / 0.6)),
])
def test_approach_penalty_charges_the_speed_toward_near_returns(
        velocity: tuple[float, float], ranges: dict[int, float], expected: float) -> None:
    value = approach_penalty(_holonomic(velocity, ranges), 4, 0.3, 0.6, 0.2, 5.0)
    assert value.shape == (1,)
    assert value[0] == pytest.approx(expected, abs=1e-9)


def test_approach_penalty_reads_the_diff_robots_forward_speed_only() -> None:
    observation = np.ones((1, 38))
    observation[0, 2:6] = [1.0, 0.9, 1.0, 0.0]  # v, w, cos, sin: w and heading do not count
    observation[0, 6 + 8] = 0.4 / 5.0  # beam 8: 90 degrees to the left, in the robot frame
    assert approach_penalty(observation, 6, 0.3, 0.6, 0.2, 5.0)[0] == pytest.approx(0.0)
    observation[0, 6 + 0] = 0.4 / 5.0  # beam 0: straight ahead
    assert approach_penalty(observation, 6, 0.3, 0.6, 0.2, 5.0)[0] == pytest.approx(0.2)


def test_vector_approach_penalty_equals_the_single_env_wrapper() -> None:
    charged = 0
    for info, expected in _shaped_steps(0.0, 0.3, approach_weight=0.3, approach_margin=0.6):
        assert info["approach_penalty"] == pytest.approx(expected["approach_penalty"],
                                                         abs=1e-12)
        # the proximity weight is 0: the whole penalty is the approach term
        assert info["proximity_penalty"] == info["approach_penalty"]
        charged += expected["approach_penalty"] > 0
    assert charged > 0


def test_the_approach_term_alone_turns_the_shaping_on_and_is_off_by_default() -> None:
    plain = make_vec_env(ENV_ID, 2, seed=0, config=PPOConfig(proximity_weight=0.0))
    assert isinstance(plain.venv, NativeVecEnv)
    shaped = make_vec_env(ENV_ID, 2, seed=0, config=PPOConfig(
        proximity_weight=0.0, approach_weight=0.3, approach_margin=0.8))
    assert isinstance(shaped.venv, VecProximityPenalty)
    assert (shaped.venv.approach_weight, shaped.venv.approach_margin) == (0.3, 0.8)
    default = make_vec_env(ENV_ID, 2, seed=0, config=PPOConfig())
    default.reset()
    _, _, _, infos = default.step(np.zeros((2, 2), dtype=np.float32))
    assert "approach_penalty" not in infos[0]  # off: the rewards are as before, bit for bit
    for bad in ({"approach_weight": -0.1}, {"approach_margin": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PPOConfig(**bad)
    with pytest.raises(ValueError, match="approach_margin > 0"):
        ProximityPenalty(gym.make(ENV_ID), 0.0, 0.3, approach_weight=0.3, approach_margin=-1)


def test_make_vec_env_native_is_the_default_and_refuses_other_envs() -> None:
    venv = make_vec_env(ENV_ID, 2, seed=0)
    assert isinstance(venv.venv, NativeVecEnv)
    shaped = make_vec_env(ENV_ID, 2, seed=0, config=PPOConfig())
    assert isinstance(shaped.venv, VecProximityPenalty)
    assert shaped.venv.venv.vector_env.reward_weights.collision == PPOConfig().collision_weight
    assert shaped.venv.venv.vector_env.reward_weights.time == -0.01  # the env's own
    hurried = make_vec_env(ENV_ID, 2, seed=0, config=PPOConfig(time_weight=-0.03))
    assert hurried.venv.venv.vector_env.reward_weights.time == -0.03
    rewards = []
    for venv in (shaped, hurried):
        venv.reset()
        rewards.append(venv.step(np.zeros((2, 2), dtype=np.float32))[1])
    np.testing.assert_allclose(rewards[1] - rewards[0], -0.02, atol=1e-6)  # at rest
    with pytest.raises(ValueError, match="time_weight: expected a number <= 0"):
        PPOConfig(time_weight=0.01)
    with pytest.raises(ValueError, match=r"native.*CartPole-v1"):
        make_vec_env("CartPole-v1", 2, seed=0, vec_env="native")


def test_ppo_trains_through_the_native_env_reproducibly(tmp_path) -> None:
    def train(name: str):
        return train_ppo(ENV_ID, timesteps=2048, n_envs=4, seed=1, out=tmp_path / name,
                         vec_env="native", config=TINY, progress_bar=False,
                         tensorboard_log=None, evaluate=False)

    first, second = train("a.zip"), train("b.zip")
    assert first.timesteps >= 2048 and first.vec_env == "native"
    assert "--vec native" in first.command
    observations = np.stack([gym.make(ENV_ID).reset(seed=seed)[0] for seed in range(4)])
    actions = [load_ppo(result.path).predict(observations, deterministic=True)[0]
               for result in (first, second)]
    np.testing.assert_array_equal(actions[0], actions[1])


def test_native_vec_env_refuses_a_next_step_vector_env() -> None:
    with pytest.raises(ValueError, match=r"expected autoreset_mode=AutoresetMode.SAME_STEP"):
        NativeVecEnv(IAPFNavVectorEnv(2))


def test_a_mixture_runs_on_one_native_vector_env() -> None:
    mixture = (("IAPF-Nav-v0", 0.5), ("IAPF-Nav-Trap-v0", 0.25), ("IAPF-Nav-Maze-v0", 0.25))
    venv = make_vec_env(mixture, 8, seed=0, vec_env="native", config=PPOConfig())
    venv.reset()
    names = [scenario.name for scenario in venv.get_attr("scenario")]
    dummy = make_vec_env(mixture, 8, seed=0, vec_env="dummy")
    dummy.reset()
    assert names == [scenario.name for scenario in dummy.get_attr("scenario")]
    assert len(set(names)) == 3, names
    for _ in range(3):
        venv.step(np.zeros((8, 2)))
    venv.close()
    dummy.close()
