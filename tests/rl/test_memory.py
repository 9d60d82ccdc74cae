"""Learned policies with memory (issue 12, item 2): the policy record in the model zip, the
frame stack against stable-baselines3's ``VecFrameStack``, the recurrent state's reset, and
the same outcomes whether the harness runs the episodes one by one or ``evaluate_model``
batches them."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

import iapf_gym  # noqa: F401  (registers the envs)
from agents.evaluation.harness import (
    EpisodeTask,
    check_policy_spec,
    make_policy,
    model_spec,
    resolve_suite,
    run_episode,
)
from agents.rl.config import PPOConfig
from agents.rl.evaluate import evaluate_model
from agents.rl.features import GoalFeatures
from agents.rl.loading import PPOPolicy, load_ppo
from agents.rl.memory import (
    POLICY_MEMBER,
    FrameStack,
    ModelRunner,
    PolicyMeta,
    read_policy_meta,
    write_policy_meta,
)
from agents.rl.train import train_ppo

ENV_ID = "IAPF-Nav-v0"
OBS_SIZE = 36  # 4 + 32 lidar beams
TINY = PPOConfig(n_steps=64, batch_size=64, n_epochs=2, eval_freq=10_000, eval_episodes=2,
                 net_arch=(32, 32), lstm_hidden_size=16)
KINDS = {"plain": {}, "stacked": {"frame_stack": 3}, "recurrent": {"algo": "recurrent_ppo"}}
SPECS = {"plain": "ppo", "stacked": "ppo", "recurrent": "rppo"}


def _train(out: Path, kind: str, seed: int, timesteps: int = 1024,
           evaluate: bool = False) -> Path:
    train_ppo(ENV_ID, timesteps=timesteps, n_envs=2, seed=seed, out=out, vec_env="dummy",
              config=TINY.replace(**KINDS[kind]), progress_bar=False, tensorboard_log=None,
              evaluate=evaluate)
    return out


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread() -> Iterator[None]:
    # an LSTM step is ~30x slower with two threads on a busy two-core machine
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("memory")
    # the final held-out evaluation runs the model with its memory and saves a checkpoint
    return {kind: _train(folder / f"{kind}.zip", kind, seed=0, evaluate=kind != "plain")
            for kind in KINDS}


def _observation_sequence(seed: int = 0, steps: int = 8) -> tuple[dict[str, Any],
                                                                  list[np.ndarray]]:
    """The reset info and ``steps`` observations of one episode under fixed actions."""
    env = gym.make(ENV_ID)
    observation, info = env.reset(seed=seed)
    observations = [observation]
    for action in np.random.default_rng(seed).uniform(-1, 1, (steps - 1, 2)).astype(np.float32):
        observation, *_ = env.step(action)
        observations.append(observation)
    env.close()
    return info, observations


def _policy_actions(policy: Any, info: dict[str, Any], observations: list[np.ndarray]
                    ) -> np.ndarray:
    policy.reset(info)
    return np.stack([policy.predict(obs, deterministic=True)[0] for obs in observations])


def _run(policy: Any, seed: int, max_steps: int = 10_000) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """The harness's loop (:func:`agents.evaluation.harness.run_episode`) with ``policy``:
    observations, actions and positions."""
    env = gym.make(ENV_ID)
    observation, info = env.reset(seed=seed)
    policy.reset(info)
    observations, actions, positions = [], [], [np.asarray(info["position"])]
    for _ in range(max_steps):
        action, _ = policy.predict(observation, deterministic=True)
        observations.append(observation)
        actions.append(action)
        observation, _, terminated, truncated, info = env.step(action)
        positions.append(np.asarray(info["position"]))
        if terminated or truncated:
            break
    env.close()
    return np.stack(observations), np.stack(actions), np.stack(positions)


# -- the record in the zip ------------------------------------------------------------------------
@pytest.mark.parametrize(("changes", "message"), [
    ({"algo": "a2c"}, "algo: expected one of \\['ppo', 'recurrent_ppo'\\], got 'a2c'"),
    ({"frame_stack": 0}, "frame_stack: expected an integer in \\[1, 64\\], got 0"),
    ({"frame_stack": 65}, "got 65"),
    ({"frame_stack": True}, "got True"),
    ({"frame_stack": 2.0}, "got 2.0"),
])
def test_policy_meta_rejects_bad_fields(changes: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PolicyMeta(**changes)


def _zip(path: Path, members: dict[str, str]) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for name, text in members.items():
            archive.writestr(name, text)
    return path


def test_a_zip_without_the_record_is_plain_ppo(tmp_path: Path) -> None:
    path = _zip(tmp_path / "old.zip", {"data": "{}"})
    meta = read_policy_meta(path)
    assert meta == PolicyMeta() and meta.algo == "ppo" and meta.frame_stack == 1
    assert not meta.recurrent and PolicyMeta(algo="recurrent_ppo").recurrent


@pytest.mark.parametrize(("member", "message"), [
    ("{not json", "readable iapf_policy.json, got JSONDecodeError"),
    ("[1, 2]", "expected an object with 'algo' and 'frame_stack', got \\[1, 2\\]"),
    ('{"algo": "ppo", "stack": 2}', "expected an object with 'algo' and 'frame_stack'"),
    ('{"algo": "dqn", "frame_stack": 1}', "iapf_policy.json: algo: expected one of"),
    ('{"algo": "ppo", "frame_stack": 0}', "iapf_policy.json: frame_stack: expected"),
])
def test_a_malformed_record_names_the_file(tmp_path: Path, member: str, message: str) -> None:
    path = _zip(tmp_path / "bad.zip", {"data": "{}", POLICY_MEMBER: member})
    with pytest.raises(ValueError, match=message) as error:
        read_policy_meta(path)
    assert str(path) in str(error.value)


def test_a_file_that_is_not_a_zip_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "text.zip"
    path.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"text\.zip: expected a model zip"):
        read_policy_meta(path)


def test_write_policy_meta_replaces_the_record_and_keeps_the_rest(tmp_path: Path) -> None:
    path = _zip(tmp_path / "model.zip", {"data": '{"a": 1}', "policy.pth": "weights"})
    write_policy_meta(path, PolicyMeta(frame_stack=4))
    assert read_policy_meta(path) == PolicyMeta(frame_stack=4)
    write_policy_meta(path, PolicyMeta(algo="recurrent_ppo", frame_stack=2))
    assert read_policy_meta(path) == PolicyMeta(algo="recurrent_ppo", frame_stack=2)
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        assert names.count(POLICY_MEMBER) == 1
        assert sorted(names) == sorted(["data", "policy.pth", POLICY_MEMBER])
        assert archive.read("data") == b'{"a": 1}' and archive.read("policy.pth") == b"weights"
        assert json.loads(archive.read(POLICY_MEMBER)) == {"algo": "recurrent_ppo",
                                                            "frame_stack": 2}
    assert not path.with_name("model.zip.tmp").exists()


# -- the frame stack and the runner ---------------------------------------------------------------
def test_frame_stack_matches_vec_frame_stack_across_episode_ends() -> None:
    k, lengths = 3, (4, 5)  # the two envs end their episodes at different steps
    factories = [lambda n=n: gym.make(ENV_ID, max_episode_steps=n) for n in lengths]
    raw = DummyVecEnv(factories)
    stacked = VecFrameStack(DummyVecEnv(factories), n_stack=k)
    raw.seed(7)
    stacked.seed(7)
    frames = FrameStack(2, OBS_SIZE, k)
    observations = raw.reset()
    expected = stacked.reset()
    mine = np.stack([frames.reset(i, observations[i]) for i in range(2)])
    np.testing.assert_array_equal(mine, expected)
    assert mine.dtype == expected.dtype == np.float32
    ends = 0
    for action in np.random.default_rng(0).uniform(-1, 1, (13, 2, 2)).astype(np.float32):
        observations, _, dones, _ = raw.step(action)
        expected, _, stacked_dones, _ = stacked.step(action)
        np.testing.assert_array_equal(dones, stacked_dones)
        mine = np.stack([frames.reset(i, observations[i]) if dones[i]
                         else frames.push(i, observations[i]) for i in range(2)])
        np.testing.assert_array_equal(mine, expected)
        ends += int(dones.sum())
    assert ends >= 4  # both envs crossed episode ends (at steps 4, 8, 12 and 5, 10)
    raw.close()
    stacked.close()


class _RecordingModel:
    """``predict`` that records its inputs and returns zero actions."""

    def __init__(self) -> None:
        self.inputs: list[np.ndarray] = []
        self.starts: list[np.ndarray | None] = []
        self.states: list[Any] = []

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        self.inputs.append(np.array(observation))
        self.starts.append(None if episode_start is None else np.array(episode_start))
        self.states.append(state)
        return np.zeros((len(observation), 2), dtype=np.float32), len(self.inputs)


def test_model_runner_stacks_and_flags_each_episodes_start() -> None:
    model = _RecordingModel()
    runner = ModelRunner(model, PolicyMeta(algo="recurrent_ppo", frame_stack=2), size=3, n=2)
    a, b, c, d = (np.full(3, value, dtype=np.float32) for value in (1, 2, 3, 4))
    with pytest.raises(RuntimeError, match=r"expected start\(0, ...\) first"):
        runner.observe(0, a)
    runner.start(0, a)
    runner.start(1, b)
    assert runner.act().shape == (2, 2)
    runner.observe(0, c)
    runner.observe(1, d)
    runner.act()
    runner.start(1, a)  # a new episode in slot 1 only
    runner.observe(0, d)
    runner.act()
    np.testing.assert_array_equal(model.starts, [[1, 1], [0, 0], [0, 1]])
    assert model.states == [None, 1, 2]  # the recurrent state is carried between calls
    np.testing.assert_array_equal(model.inputs[0], [[0, 0, 0, 1, 1, 1], [0, 0, 0, 2, 2, 2]])
    np.testing.assert_array_equal(model.inputs[1], [[1, 1, 1, 3, 3, 3], [2, 2, 2, 4, 4, 4]])
    np.testing.assert_array_equal(model.inputs[2], [[3, 3, 3, 4, 4, 4], [0, 0, 0, 1, 1, 1]])


def test_a_feed_forward_runner_passes_no_state() -> None:
    model = _RecordingModel()
    runner = ModelRunner(model, PolicyMeta(), size=3)
    runner.start(0, np.ones(3))
    runner.act()
    assert model.starts == [None] and model.states == [None]
    np.testing.assert_array_equal(model.inputs[0], [[1, 1, 1]])


def test_goal_features_read_the_newest_frame() -> None:
    frame = OBS_SIZE
    space = gym.spaces.Box(-1.0, 1.0, (3 * frame,), dtype=np.float32)
    observation = torch.zeros((1, 3 * frame))
    observation[0, 0:2] = torch.tensor([0.4, 0.0])  # the oldest frame's goal: +x
    observation[0, 2 * frame:2 * frame + 2] = torch.tensor([0.0, -0.1])  # the newest: -y, 2 m
    stacked = GoalFeatures(space, frame_size=frame)(observation)
    np.testing.assert_allclose(stacked[0, -3:].numpy(), [0.0, -1.0, 2.0 / 3.0], atol=1e-6)
    legacy = GoalFeatures(space)(observation)  # a model saved before frame stacking
    np.testing.assert_allclose(legacy[0, -3:].numpy(), [1.0, 0.0, 10.0 / 11.0], atol=1e-6)
    with pytest.raises(ValueError, match="frame_size: expected a divisor of 108"):
        GoalFeatures(space, frame_size=50)


# -- trained models -------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", list(KINDS))
def test_each_kind_saves_a_model_that_loads_through_its_spec(models: dict[str, Path],
                                                             kind: str) -> None:
    path = models[kind]
    meta = read_policy_meta(path)
    config = TINY.replace(**KINDS[kind])
    assert meta == PolicyMeta(algo=config.algo, frame_stack=config.frame_stack)
    with zipfile.ZipFile(path) as archive:
        assert json.loads(archive.read(POLICY_MEMBER)) == {"algo": config.algo,
                                                            "frame_stack": config.frame_stack}
    best = path.with_name(f"{kind}_best.zip")
    assert kind == "plain" or read_policy_meta(best) == meta  # the checkpoint has it too
    model = load_ppo(path)
    assert type(model) is (RecurrentPPO if kind == "recurrent" else PPO)
    assert model.observation_space.shape == (OBS_SIZE * config.frame_stack,)
    if kind == "stacked":  # the goal features come from the newest frame
        assert model.policy.features_extractor.start == OBS_SIZE * 2
    spec = f"{SPECS[kind]}:{path}"
    assert model_spec(path) == f"ppo:{path}"
    check_policy_spec(spec)
    policy = make_policy(spec)
    assert isinstance(policy, PPOPolicy) and policy.meta == meta
    result = run_episode(EpisodeTask(spec, resolve_suite(ENV_ID)[0], 3))
    assert result.record.policy == spec and result.record.steps > 0
    assert result.record.success or result.record.collision or result.record.timeout


def test_rppo_refuses_a_model_without_recurrence(models: dict[str, Path]) -> None:
    for kind in ("plain", "stacked"):
        with pytest.raises(ValueError, match="expected a recurrent PPO model, got a ppo model"):
            check_policy_spec(f"rppo:{models[kind]}")
    assert make_policy(f"ppo:{models['recurrent']}").meta.recurrent  # ppo: reads the record


@pytest.mark.parametrize("kind", ["stacked", "recurrent"])
def test_same_seed_gives_the_same_first_actions(models: dict[str, Path], kind: str,
                                                tmp_path: Path) -> None:
    again = _train(tmp_path / "again.zip", kind, seed=0)
    other = _train(tmp_path / "other.zip", kind, seed=1)
    info, observations = _observation_sequence()
    first = _policy_actions(PPOPolicy(models[kind]), info, observations)
    assert first.shape == (len(observations), 2)
    np.testing.assert_array_equal(first, _policy_actions(PPOPolicy(again), info, observations))
    assert not np.array_equal(first, _policy_actions(PPOPolicy(other), info, observations))


def test_recurrent_state_is_reset_between_episodes(models: dict[str, Path]) -> None:
    path = models["recurrent"]
    spec = f"rppo:{path}"
    reused = make_policy(spec)
    observations_a, actions_a, _ = _run(reused, seed=1)
    observations_b, actions_b, positions_b = _run(reused, seed=2, max_steps=60)
    # a fresh policy on episode B, and the harness's own episode B, act the same
    _, fresh_b, _ = _run(make_policy(spec), seed=2, max_steps=60)
    np.testing.assert_array_equal(actions_b, fresh_b)
    harness = run_episode(EpisodeTask(spec, resolve_suite(ENV_ID)[0], 2, keep_trajectory=True))
    assert harness.positions is not None
    np.testing.assert_array_equal(harness.positions[:len(positions_b)], positions_b)
    # sb3-contrib's own loop on the same observations: the state reset at B's start gives
    # B's actions; carried over from A, the LSTM's state changes them
    model = load_ppo(path)

    def drive(observations: np.ndarray, state: Any, first_start: float) -> tuple[np.ndarray,
                                                                                  Any]:
        actions = []
        for index, observation in enumerate(observations):
            start = np.array([first_start if index == 0 else 0.0], dtype=np.float32)
            action, state = model.predict(observation[None], state=state, episode_start=start,
                                          deterministic=True)
            actions.append(np.clip(action[0], -1.0, 1.0))
        return np.stack(actions), state

    replay_a, state_after_a = drive(observations_a, None, 1.0)
    np.testing.assert_array_equal(replay_a, actions_a)
    reset_b, _ = drive(observations_b, state_after_a, 1.0)
    np.testing.assert_array_equal(reset_b, actions_b)
    carried_b, _ = drive(observations_b, state_after_a, 0.0)
    assert not np.allclose(carried_b, actions_b, atol=1e-4)


@pytest.mark.parametrize("kind", ["stacked", "recurrent"])
def test_batched_evaluation_matches_the_harness(models: dict[str, Path], kind: str) -> None:
    path, seeds = models[kind], [0, 1, 2]
    spec = f"{SPECS[kind]}:{path}"
    suite = resolve_suite(ENV_ID)[0]
    records = [run_episode(EpisodeTask(spec, suite, seed)).record for seed in seeds]
    # two slots for three seeds: one slot starts a second episode midway (its memory cleared)
    meta = read_policy_meta(path) if kind == "stacked" else None  # recurrent: inferred
    outcomes = evaluate_model(load_ppo(path), ENV_ID, seeds, n_parallel=2, meta=meta)
    assert [o.seed for o in outcomes] == seeds
    assert [(o.steps, o.success, o.collision) for o in outcomes] == [
        (r.steps, r.success, r.collision) for r in records]
