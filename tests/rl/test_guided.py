"""ppo-guided (issue 12, item 3) and training on a mixture of suites: the guide entries match
the global layer's own, a short training saves a model that loads with its layer, seeding is
reproducible, and the harness evaluates ``ppo-guided:PATH``."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.cli import main
from agents.evaluation.harness import (
    EpisodeTask,
    check_policy_spec,
    make_policy,
    model_spec,
    resolve_suite,
    run_episode,
)
from agents.planners.global_layer import GlobalLayer, GlobalLayerParams
from agents.planners.policy import EpisodeInfo, decode_observation
from agents.planners.safety import SafetyShield, ShieldParams
from agents.rl.config import PPOConfig, allocate_envs, mixture_label, parse_env_mixture
from agents.rl.envs import make_vec_env
from agents.rl.evaluate import evaluate_model
from agents.rl.guided import (
    GUIDE_MEMBER,
    GUIDE_SIZE,
    Guide,
    GuidedObservation,
    GuidedPPOPolicy,
    GuideMeta,
    params_from_dict,
    params_to_dict,
    pursuit_action,
    read_guide,
    read_guide_meta,
    residual_action,
    shielded_action,
    write_guide_meta,
)
from agents.rl.loading import load_ppo
from agents.rl.memory import PolicyMeta, read_policy_meta
from agents.rl.train import train_ppo

ROOT = Path(__file__).resolve().parents[2]
U_TRAP = ROOT / "tests" / "planners" / "fixtures" / "u_trap.json"
MIXTURE = (("IAPF-Nav-v0", 0.5), ("IAPF-Nav-Trap-v0", 0.5))
TINY = PPOConfig(n_steps=128, batch_size=128, n_epochs=2, eval_freq=512, eval_episodes=2,
                 guided=True)
LAYER = GlobalLayerParams(lookahead=1.0)  # not the default: the zip must carry it


def _train(path: Path, seed: int, evaluate: bool = False):
    return train_ppo(MIXTURE, timesteps=512, n_envs=2, seed=seed, out=path, vec_env="dummy",
                     config=TINY, guide_params=LAYER, progress_bar=False,
                     tensorboard_log=None, evaluate=evaluate)


@pytest.fixture(scope="module")
def guided_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("guided") / "guided.zip"
    _train(path, seed=4, evaluate=True)
    return path


def _first_actions(path: Path) -> np.ndarray:
    actions = []
    for seed in range(3):
        env = gym.make("IAPF-Nav-Trap-v0")
        observation, info = env.reset(seed=seed)
        policy = GuidedPPOPolicy(path)
        policy.reset(info)
        actions.append(policy.predict(observation)[0])
        env.close()
    return np.stack(actions)


# -- the guide entries ----------------------------------------------------------------------------
def test_guided_observation_carries_the_global_layers_lookahead_point() -> None:
    env = GuidedObservation(gym.make("IAPF-Nav-v0"), LAYER)
    observation, info = env.reset(seed=0, options={"scenario": str(U_TRAP)})
    episode = EpisodeInfo.from_info(info)
    reference = GlobalLayer(LAYER)  # the same layer, fed the raw observation by hand
    reference.reset(episode)
    base = episode.observation_size
    assert observation.shape == (base + GUIDE_SIZE,) == env.observation_space.shape
    detours = 0
    for step in range(150):
        raw = observation[:base]
        perception = decode_observation(episode, raw)
        expected = reference.update(perception.position, perception.ranges, step)
        guide = observation[base:]
        assert expected.target is not None and guide[3] == 0.0  # a path, no-path flag off
        np.testing.assert_allclose(perception.position + guide[:2] * LAYER.lookahead,
                                   expected.target, atol=1e-5)
        assert guide[4] == pytest.approx(expected.remaining / (expected.remaining + 5.0),
                                         abs=1e-6)
        assert 0.0 <= guide[2] < 1.0
        # steer at the lookahead point, as a local planner would
        direction = guide[:2] / max(float(np.linalg.norm(guide[:2])), 1e-9)
        detours += abs(float(direction[1])) > 0.3  # the U's way round is across, not straight
        observation, _, terminated, truncated, _ = env.step(direction.astype(np.float32))
        assert not (terminated or truncated)
    assert detours > 0
    env.close()


def test_no_path_sets_the_flag_and_zeroes_the_point() -> None:
    env = GuidedObservation(gym.make("IAPF-Nav-v0"))
    env.reset(seed=0, options={"scenario": str(U_TRAP)})
    env.guide.layer.stop("test: no path")
    observation, *_ = env.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_array_equal(observation[-GUIDE_SIZE:], [0.0, 0.0, 1.0, 1.0, 1.0])
    env.close()


def test_layer_params_round_trip_and_unknown_fields_fail() -> None:
    assert params_from_dict(json.loads(json.dumps(params_to_dict(LAYER)))) == LAYER
    with pytest.raises(ValueError, match="unknown \\['look_ahead'\\]"):
        params_from_dict({"look_ahead": 1.0})


# -- mixtures -------------------------------------------------------------------------------------
def test_env_mixture_parses_both_forms_and_splits_the_workers() -> None:
    assert parse_env_mixture(["A", "B"]) == (("A", 0.5), ("B", 0.5))
    assert parse_env_mixture(["A:3,B:1"]) == (("A", 0.75), ("B", 0.25))
    mixture = parse_env_mixture(["A:0.25,B:0.25", "C:0.5"])
    assert allocate_envs(mixture, 8) == ["A", "A", "B", "B", "C", "C", "C", "C"]
    assert allocate_envs(parse_env_mixture(["A", "B", "C"]), 4) == ["A", "A", "B", "C"]
    assert mixture_label((("A", 1.0),)) == "A"
    assert mixture_label(mixture) == "A:0.25,B:0.25,C:0.5"


@pytest.mark.parametrize(("values", "message"), [
    ([], "at least one env id"),
    (["A:0"], "positive weight for 'A'"),
    (["A:x"], "a number after ':'"),
    (["A,A"], "each id once"),
    (["A,,B"], "empty item"),
])
def test_bad_env_mixtures_fail_clearly(values: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_env_mixture(values)


def test_a_weight_too_small_for_one_env_fails() -> None:
    with pytest.raises(ValueError, match="got none for \\['B'\\]"):
        allocate_envs((("A", 0.95), ("B", 0.05)), 4)


def test_mixture_vec_env_runs_each_suite() -> None:
    venv = make_vec_env(MIXTURE, 4, seed=0, vec_env="dummy", config=TINY)
    ids = [env.unwrapped.spec.id for env in venv.venv.envs]
    assert ids == ["IAPF-Nav-v0", "IAPF-Nav-v0", "IAPF-Nav-Trap-v0", "IAPF-Nav-Trap-v0"]
    assert venv.reset().shape == (4, venv.observation_space.shape[0])
    venv.close()


@pytest.mark.parametrize("config", [
    TINY, TINY.replace(residual=True), TINY.replace(residual=True, shield=True)],
    ids=["plain", "residual", "residual+shield"])
def test_guided_native_vec_env_equals_guided_single_envs(config: PPOConfig) -> None:
    """One global layer per env behind the native adapter gives each env exactly the guide
    entries, actions, rewards and episode ends of GuidedObservation around single envs."""
    native = make_vec_env(MIXTURE, 4, seed=0, vec_env="native", config=config,
                          guide_params=LAYER)
    dummy = make_vec_env(MIXTURE, 4, seed=0, vec_env="dummy", config=config, guide_params=LAYER)
    assert native.observation_space == dummy.observation_space
    np.testing.assert_allclose(native.reset(), dummy.reset(), rtol=0, atol=1e-6)
    rng = np.random.default_rng(0)
    ended = 0
    for step in range(600):
        actions = rng.uniform(-1, 1, size=(4, 2)).astype(np.float32)
        mine, theirs = native.step(actions), dummy.step(actions)
        np.testing.assert_allclose(mine[0], theirs[0], rtol=0, atol=1e-6, err_msg=f"{step}")
        np.testing.assert_allclose(mine[1], theirs[1], rtol=1e-6, atol=1e-6, err_msg=f"{step}")
        np.testing.assert_array_equal(mine[2], theirs[2], err_msg=f"step {step}")
        for index in np.flatnonzero(mine[2]):
            np.testing.assert_allclose(mine[3][index]["terminal_observation"],
                                       theirs[3][index]["terminal_observation"], rtol=0,
                                       atol=1e-6)
            ended += 1
    assert ended >= 1  # an episode end, its terminal observation and the layer's restart
    native.close()
    dummy.close()
    with pytest.raises(ValueError, match="for a curriculum"):
        make_vec_env(MIXTURE, 4, seed=0, vec_env="native",
                     config=TINY.replace(curriculum="learnability"))


# -- training, loading, the harness ---------------------------------------------------------------
def test_short_guided_training_saves_a_model_that_loads_with_its_layer(
        guided_model: Path) -> None:
    with zipfile.ZipFile(guided_model) as archive:
        assert GUIDE_MEMBER in archive.namelist()
    assert read_guide_meta(guided_model) == LAYER
    model = load_ppo(guided_model)  # stable-baselines3 ignores the extra member
    assert model.observation_space.shape == (36 + GUIDE_SIZE,)
    best = guided_model.with_name("guided_best.zip")
    assert read_guide_meta(best) == LAYER
    record = guided_model.with_suffix(".md").read_text()
    assert "IAPF-Nav-v0:0.5,IAPF-Nav-Trap-v0:0.5" in record and '"lookahead": 1.0' in record
    assert "periodic evaluation on seeds 500000..500000 of each of the 2 suites" in record
    policy = GuidedPPOPolicy(guided_model)
    assert dataclasses.asdict(policy.guide.params) == params_to_dict(LAYER)
    env = gym.make("IAPF-Nav-v0")
    observation, info = env.reset(seed=0)
    with pytest.raises(RuntimeError, match="expected reset"):
        policy.predict(observation)
    policy.reset(info)
    action, _ = policy.predict(observation)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    assert policy.predict(observation[None, :])[0].shape == (1, 2)
    env.close()


def test_same_seed_gives_the_same_first_actions(guided_model: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.zip"
    _train(again, seed=4, evaluate=True)
    np.testing.assert_array_equal(_first_actions(guided_model), _first_actions(again))
    other = tmp_path / "other.zip"
    _train(other, seed=5)
    assert not np.array_equal(_first_actions(guided_model), _first_actions(other))


def test_harness_evaluates_ppo_guided(guided_model: Path) -> None:
    spec = f"ppo-guided:{guided_model}"
    check_policy_spec(spec)
    assert isinstance(make_policy(spec), GuidedPPOPolicy)
    suite = resolve_suite("IAPF-Nav-Trap-v0")[0]
    task = EpisodeTask(spec, suite, 10_000, keep_trajectory=True)
    first, second = run_episode(task), run_episode(task)
    assert first.record.policy == spec and first.record.steps > 0
    assert first.record.steps == second.record.steps  # deterministic, layer reset per episode
    assert first.record.success == second.record.success
    assert first.plans  # the layer's plans reach the harness like IAPF's


def test_ppo_guided_rejects_a_plain_ppo_model(tmp_path: Path) -> None:
    plain = tmp_path / "plain.zip"
    train_ppo("IAPF-Nav-v0", timesteps=128, n_envs=1, seed=0, out=plain, vec_env="dummy",
              config=TINY.replace(guided=False), progress_bar=False, tensorboard_log=None,
              evaluate=False, write_record=False)
    with pytest.raises(ValueError, match="use ppo:PATH"):
        check_policy_spec(f"ppo-guided:{plain}")
    with pytest.raises(FileNotFoundError, match="no file at"):
        make_policy(f"ppo-guided:{tmp_path / 'missing.zip'}")


@pytest.mark.parametrize(("argv", "message"), [
    (["--env", "IAPF-Nav-v0:x"], "expected a number after ':' in 'IAPF-Nav-v0:x'"),
    (["--env", "IAPF-Nav-v0", "--env", "No-Such-v0", "--vec", "dummy"],
     "unknown ['No-Such-v0']"),
    (["--env", "IAPF-Nav-v0,IAPF-Nav-Trap-v0", "--curriculum", "learnability"],
     "expected 'dummy' or 'subproc' for a curriculum"),
])
def test_train_cli_rejects_bad_mixtures(argv: list[str], message: str, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.zip"
    assert main(["train", *argv, "--timesteps", "64", "--out", str(out), "--no-eval",
                 "--no-progress-bar", "--tensorboard-log", ""]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


# -- the residual action -------------------------------------------------------------------------
RESIDUAL = TINY.replace(residual=True, n_steps=64, batch_size=64)


@pytest.fixture(scope="module")
def residual_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("residual") / "residual.zip"
    train_ppo("IAPF-Nav-v0", timesteps=1024, n_envs=2, seed=0, out=path, vec_env="dummy",
              config=RESIDUAL, guide_params=LAYER, progress_bar=False, tensorboard_log=None,
              evaluate=False)
    return path


class _ActionRecorder(gym.Wrapper):  # type: ignore[type-arg]
    """Records the action the env receives."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.actions: list[np.ndarray] = []

    def step(self, action: np.ndarray) -> tuple:  # type: ignore[type-arg]
        self.actions.append(np.array(action, copy=True))
        return self.env.step(action)


@pytest.mark.parametrize(("features", "expected"), [
    ([0.3, -0.4, 0.1, 0.0, 0.5], [0.3, -0.4]),  # inside the unit disc: as it is
    ([3.0, 4.0, 0.1, 0.0, 0.5], [0.6, 0.8]),  # the norm capped at 1, the direction kept
    ([-5.0, 0.0, 0.9, 0.0, 0.9], [-1.0, 0.0]),
    ([0.0, 0.0, 1.0, 1.0, 1.0], [0.0, 0.0]),  # no path: no pursuit
])
def test_pursuit_caps_the_lookahead_offset_at_unit_norm(features: list[float],
                                                        expected: list[float]) -> None:
    base = pursuit_action(np.asarray(features, dtype=np.float32))
    assert base.shape == (2,) and base.dtype == np.float32
    np.testing.assert_allclose(base, expected, atol=1e-6)


def test_residual_action_adds_the_pursuit_and_clips() -> None:
    features = np.array([3.0, 4.0, 0.1, 0.0, 0.5], dtype=np.float32)  # pursuit (0.6, 0.8)
    np.testing.assert_allclose(residual_action(features, np.array([0.1, -0.3])), [0.7, 0.5],
                               atol=1e-6)
    np.testing.assert_array_equal(residual_action(features, np.array([[0.9, 0.5]])), [1, 1])
    np.testing.assert_array_equal(residual_action(features, np.array([-2.0, -2.0])), [-1, -1])
    no_path = np.array([0.0, 0.0, 1.0, 1.0, 1.0], dtype=np.float32)
    np.testing.assert_allclose(residual_action(no_path, np.array([0.25, -0.5])), [0.25, -0.5])
    assert residual_action(features, np.zeros(2)).dtype == np.float32


def test_residual_observation_sends_the_clipped_sum_to_the_env() -> None:
    recorder = _ActionRecorder(gym.make("IAPF-Nav-v0"))
    env = GuidedObservation(recorder, LAYER, residual=True)
    observation, _ = env.reset(seed=0, options={"scenario": str(U_TRAP)})
    clipped = 0
    for step, action in enumerate(np.random.default_rng(0).uniform(-1, 1, (30, 2))):
        offset = observation[-GUIDE_SIZE:-GUIDE_SIZE + 2].astype(np.float64)
        base = offset / max(1.0, float(np.linalg.norm(offset)))
        assert np.linalg.norm(base) > 0.5  # a path to pursue on the U trap
        command = np.zeros(2) if step == 0 else action.astype(np.float32)
        observation, *_ = env.step(command)
        np.testing.assert_allclose(recorder.actions[-1], np.clip(base + command, -1, 1),
                                   atol=1e-6)
        clipped += int(np.any(np.abs(base + command) > 1.0))
    assert clipped > 0 and np.all(np.abs(np.stack(recorder.actions)) <= 1.0)
    env.close()
    plain = _ActionRecorder(gym.make("IAPF-Nav-v0"))
    direct = GuidedObservation(plain, LAYER)  # not a residual: the action as given
    direct.reset(seed=0, options={"scenario": str(U_TRAP)})
    direct.step(np.array([0.5, -0.25], dtype=np.float32))
    np.testing.assert_array_equal(plain.actions[-1], [0.5, -0.25])
    direct.close()


@pytest.mark.parametrize("action", [np.array([np.nan, 0.0]), np.array([0.0, np.inf]),
                                    np.array([0.1, 0.2, 0.3]), np.zeros((2, 1))])
def test_a_bad_residual_action_is_a_clear_error(action: np.ndarray) -> None:
    env = GuidedObservation(gym.make("IAPF-Nav-v0"), LAYER, residual=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action: expected 2 finite numbers, got"):
        env.step(action)
    env.close()


def _guide_zip(path: Path, **fields: object) -> Path:
    record = {"layout_version": 1, "guide_size": GUIDE_SIZE,
              "global_layer_params": params_to_dict(LAYER), **fields}
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", "{}")
        archive.writestr(GUIDE_MEMBER, json.dumps(record))
    return path


def test_the_residual_flag_round_trips_and_defaults_to_false(tmp_path: Path) -> None:
    assert read_guide(_guide_zip(tmp_path / "old.zip")) == GuideMeta(LAYER, residual=False)
    path = tmp_path / "new.zip"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", "{}")
    write_guide_meta(path, LAYER, residual=True)
    assert read_guide(path) == GuideMeta(LAYER, residual=True)
    with pytest.raises(ValueError, match="got one that has it already"):
        write_guide_meta(path, LAYER)


@pytest.mark.parametrize("value", [1, "true", None])
def test_a_non_bool_residual_flag_is_a_clear_error(tmp_path: Path, value: object) -> None:
    path = _guide_zip(tmp_path / "bad.zip", residual=value)
    with pytest.raises(ValueError, match="expected 'residual' true or false, got") as error:
        read_guide(path)
    assert str(path) in str(error.value)


def test_short_residual_training_records_it_and_runs_in_the_harness(
        residual_model: Path) -> None:
    assert read_guide(residual_model) == GuideMeta(LAYER, residual=True)
    assert read_policy_meta(residual_model) == PolicyMeta(algo="ppo", frame_stack=1)
    spec = model_spec(residual_model)
    assert spec == f"ppo-guided:{residual_model}"
    assert "--guided --residual" in residual_model.with_suffix(".md").read_text()
    policy = make_policy(spec)
    assert isinstance(policy, GuidedPPOPolicy) and policy.residual
    result = run_episode(EpisodeTask(spec, resolve_suite("IAPF-Nav-Trap-v0")[0], 0))
    assert result.record.policy == spec and result.record.steps > 0


def test_guided_policy_applies_the_residual_of_the_training_env(residual_model: Path) -> None:
    model = load_ppo(residual_model)
    policy = GuidedPPOPolicy(residual_model)
    recorder = _ActionRecorder(gym.make("IAPF-Nav-Trap-v0"))
    training = GuidedObservation(recorder, LAYER, residual=True)  # what PPO acted through
    augmented, _ = training.reset(seed=1)
    env = gym.make("IAPF-Nav-Trap-v0")
    observation, info = env.reset(seed=1)
    policy.reset(info)
    moved_by_pursuit = 0
    for _ in range(20):
        action, _ = policy.predict(observation)
        raw, _ = model.predict(augmented[None], deterministic=True)
        command = np.clip(raw[0], -1.0, 1.0)
        augmented, *_ = training.step(command)
        np.testing.assert_array_equal(action, recorder.actions[-1])
        moved_by_pursuit += int(not np.allclose(action, command, atol=1e-3))
        observation, _, terminated, truncated, _ = env.step(action)
        np.testing.assert_array_equal(np.concatenate([observation, augmented[-GUIDE_SIZE:]]),
                                      augmented)
        if terminated or truncated:
            break
    assert moved_by_pursuit > 0
    env.close()
    training.close()


# -- the shield -----------------------------------------------------------------------------------
SHIELD = ShieldParams(clearance=0.05, time=0.3, range=1.2)  # not the default: must round-trip


def _capped(action: np.ndarray) -> np.ndarray:
    """``action`` clipped to [-1, 1]^2 with its norm capped at 1: what the env would run."""
    clipped = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
    return clipped / max(1.0, float(np.linalg.norm(clipped)))


def test_the_shield_record_round_trips_and_defaults_to_none(tmp_path: Path) -> None:
    path = tmp_path / "shielded.zip"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", "{}")
    write_guide_meta(path, LAYER, residual=True, shield=SHIELD)
    assert read_guide(path) == GuideMeta(LAYER, residual=True, shield=SHIELD)
    with zipfile.ZipFile(path) as archive:
        record = json.loads(archive.read(GUIDE_MEMBER))["shield"]
    assert {key: record[key] for key in ("clearance", "time", "range")} == {
        "clearance": 0.05, "time": 0.3, "range": 1.2}
    assert record["prediction"] == dataclasses.asdict(SHIELD.prediction)
    # a record of before the predictive shield (the shipped ppo_guided.zip's) keeps the
    # reactive shield its model was trained with
    reactive = _guide_zip(tmp_path / "reactive.zip",
                          shield={"clearance": 0.05, "time": 0.3, "range": 1.2})
    assert read_guide(reactive).shield == ShieldParams(0.05, 0.3, 1.2, prediction=None)
    assert read_guide(_guide_zip(tmp_path / "old.zip")).shield is None  # predates the shield
    assert read_guide(_guide_zip(tmp_path / "null.zip", shield=None)).shield is None
    bare = tmp_path / "bare.zip"
    with zipfile.ZipFile(bare, "w") as archive:
        archive.writestr("data", "{}")
    write_guide_meta(bare, LAYER)
    with zipfile.ZipFile(bare) as archive:
        assert json.loads(archive.read(GUIDE_MEMBER))["shield"] is None


@pytest.mark.parametrize("value", [
    {"clearance": 0.03, "time": 0.25, "range": 1.0, "radius": 0.2},  # an unknown key
    [0.03, 0.25, 1.0],  # not an object
    "default",
    True,
    {"clearance": 0.03},  # keys missing
    {"clearance": -0.03, "time": 0.25, "range": 1.0},  # a bad value
])
def test_a_malformed_shield_record_is_a_clear_error(tmp_path: Path, value: object) -> None:
    path = _guide_zip(tmp_path / "bad.zip", shield=value)
    with pytest.raises(ValueError, match="shield") as error:
        read_guide(path)
    assert str(path) in str(error.value) and GUIDE_MEMBER in str(error.value)


def test_shielded_action_needs_the_guides_features() -> None:
    env = gym.make("IAPF-Nav-v0")
    _, info = env.reset(seed=0)
    env.close()
    guide, shield = Guide(LAYER), SafetyShield()
    guide.reset(info)
    assert guide.episode is not None
    shield.reset(guide.episode)
    with pytest.raises(RuntimeError, match="expected the guide's features of an observation"):
        shielded_action(guide, shield, np.zeros(2))


@pytest.mark.parametrize("residual", [False, True])
def test_shielded_observation_sends_the_shielded_action_to_the_env(residual: bool) -> None:
    recorder = _ActionRecorder(gym.make("IAPF-Nav-v0"))
    env = GuidedObservation(recorder, LAYER, residual=residual, shield=SHIELD)
    observation, info = env.reset(seed=0, options={"scenario": str(U_TRAP)})
    # the same layer and filter, driven by hand in lockstep
    guide, shield = Guide(LAYER), SafetyShield(SHIELD)
    guide.reset(info)
    assert guide.episode is not None
    shield.reset(guide.episode)
    base = guide.episode.observation_size
    rng = np.random.default_rng(0)
    engaged = 0
    for _ in range(150):
        features = guide.features(observation[:base])
        np.testing.assert_array_equal(features, observation[base:])
        # east at full speed, into the U's back (x = 11.3 for the robot), a little noise; as a
        # residual, the same less the pursuit (which would lead round the U)
        action = (np.array([1.0, 0.0]) + rng.uniform(-0.3, 0.3, 2)).astype(np.float32)
        if residual:
            action = action - pursuit_action(features)
        command = residual_action(features, action) if residual else action
        expected = shielded_action(guide, shield, command)
        observation, _, terminated, truncated, _ = env.step(action)
        np.testing.assert_array_equal(recorder.actions[-1], expected)
        engaged += int(not np.allclose(expected, _capped(command), atol=1e-6))
        assert not terminated
        if truncated:
            break
    assert engaged > 10  # the filter changed the action, not just the speed cap
    env.close()


def test_shield_needs_the_guided_layer() -> None:
    with pytest.raises(ValueError, match="shield: expected guided=True"):
        PPOConfig(shield=True)
    with pytest.raises(ValueError, match="shield: expected a bool, got 1"):
        PPOConfig(guided=True, shield=1)  # type: ignore[arg-type]
    assert PPOConfig(guided=True, shield=True).shield


SHIELDED = RESIDUAL.replace(shield=True)


@pytest.fixture(scope="module")
def shielded_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("shielded") / "shielded.zip"
    train_ppo("IAPF-Nav-v0", timesteps=1024, n_envs=2, seed=0, out=path, vec_env="dummy",
              config=SHIELDED, guide_params=LAYER, progress_bar=False, tensorboard_log=None,
              evaluate=False)
    return path


def test_short_shielded_training_records_it_and_runs_in_the_harness(
        shielded_model: Path) -> None:
    assert read_guide(shielded_model) == GuideMeta(LAYER, residual=True, shield=ShieldParams())
    record = shielded_model.with_suffix(".md").read_text()
    assert "--guided --residual --shield" in record and '"shield": true' in record
    spec = model_spec(shielded_model)
    policy = make_policy(spec)
    assert isinstance(policy, GuidedPPOPolicy) and policy.residual
    assert policy.shield is not None and policy.shield.params == ShieldParams()
    result = run_episode(EpisodeTask(spec, resolve_suite("IAPF-Nav-Unknown-v0")[0], 4))
    assert result.record.steps > 0
    # the batched evaluation of training runs the same episode through the same shield
    outcome, = evaluate_model(load_ppo(shielded_model), "IAPF-Nav-Unknown-v0", [4],
                              guide_params=LAYER, residual=True, shield=ShieldParams())
    assert (outcome.steps, outcome.success, outcome.collision) == (
        result.record.steps, result.record.success, result.record.collision)


def test_guided_policy_applies_the_shield_of_the_training_env(shielded_model: Path) -> None:
    model = load_ppo(shielded_model)
    policy = GuidedPPOPolicy(shielded_model)
    recorder = _ActionRecorder(gym.make("IAPF-Nav-Unknown-v0"))
    training = GuidedObservation(recorder, LAYER, residual=True, shield=ShieldParams())
    augmented, _ = training.reset(seed=4)
    env = gym.make("IAPF-Nav-Unknown-v0")
    observation, info = env.reset(seed=4)
    policy.reset(info)
    engaged = 0
    for _ in range(300):
        action, _ = policy.predict(observation)
        raw, _ = model.predict(augmented[None], deterministic=True)
        unshielded = residual_action(augmented[-GUIDE_SIZE:], np.clip(raw[0], -1.0, 1.0))
        augmented, *_ = training.step(np.clip(raw[0], -1.0, 1.0))
        np.testing.assert_array_equal(action, recorder.actions[-1])
        engaged += int(not np.allclose(action, _capped(unshielded), atol=1e-6))
        observation, _, terminated, truncated, _ = env.step(action)
        np.testing.assert_array_equal(np.concatenate([observation, augmented[-GUIDE_SIZE:]]),
                                      augmented)
        if terminated or truncated:
            break
    assert engaged > 0
    env.close()
    training.close()


def test_train_cli_shield_reaches_the_saved_model(tmp_path: Path) -> None:
    out = tmp_path / "cli.zip"
    assert main(["train", "--shield", "--env", "IAPF-Nav-v0", "--vec", "dummy", "--n-envs", "1",
                 "--timesteps", "64", "--set", "n_steps=64", "--set", "batch_size=32",
                 "--set", "n_epochs=1", "--set", "net_arch=[16]", "--out", str(out),
                 "--no-eval", "--no-progress-bar", "--tensorboard-log", ""]) == 0
    # --shield implies --guided, with the default layer and IAPF's filter
    assert read_guide(out) == GuideMeta(GlobalLayerParams(), residual=False,
                                        shield=ShieldParams())
    with zipfile.ZipFile(out) as archive:
        assert json.loads(archive.read(GUIDE_MEMBER))["shield"] == dataclasses.asdict(
            ShieldParams())
    command = next(line for line in out.with_suffix(".md").read_text().splitlines()
                   if line.startswith("- command:"))
    assert "iapf-nav train --shield" in command
