"""PPO baseline: training saves a loadable model, seeding is reproducible, the shipped model
navigates, and bad model files fail clearly."""

from __future__ import annotations

import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agents.cli import main
from agents.rl.config import (
    EVAL_SEED_START,
    TEST_SEEDS,
    PPOConfig,
    eval_seeds,
    parse_settings,
    training_seed,
)
from agents.rl.envs import make_vec_env
from agents.rl.evaluate import evaluate_model, rates
from agents.rl.guided import read_guide
from agents.rl.loading import PPOPolicy, load_ppo
from agents.rl.memory import PolicyMeta, read_policy_meta
from agents.rl.record import read_training_curve
from agents.rl.train import train_ppo

ROOT = Path(__file__).resolve().parents[2]
SHIPPED_MODEL = ROOT / "models" / "ppo_iapf_nav.zip"
ENV_ID = "IAPF-Nav-v0"
TINY = PPOConfig(n_steps=256, batch_size=128, n_epochs=2, eval_freq=1024, eval_episodes=2)


def _train(tmp_path: Path, name: str, timesteps: int, seed: int, evaluate: bool = False):
    return train_ppo(ENV_ID, timesteps=timesteps, n_envs=2, seed=seed, out=tmp_path / name,
                     vec_env="dummy", config=TINY, progress_bar=False, tensorboard_log=None,
                     evaluate=evaluate)


def _first_actions(path: Path) -> np.ndarray:
    model = load_ppo(path)
    env = gym.make(ENV_ID)
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(5)])
    env.close()
    actions, _ = model.predict(observations, deterministic=True)
    return actions


def test_short_training_saves_a_loadable_model(tmp_path: Path) -> None:
    result = _train(tmp_path, "model.zip", timesteps=2048, seed=0, evaluate=True)
    assert result.path.is_file() and zipfile.is_zipfile(result.path)
    assert result.timesteps >= 2048
    assert result.curve and result.curve[-1]["timesteps"] == result.timesteps
    curve = read_training_curve(tmp_path / "model.md")
    assert [row["timesteps"] for row in curve] == [p["timesteps"] for p in result.curve]
    assert curve[-1]["success_rate"] == pytest.approx(result.curve[-1]["success_rate"], abs=0.01)
    policy = PPOPolicy(result.path)
    observation, info = gym.make(ENV_ID).reset(seed=0)
    policy.reset(info)
    action, state = policy.predict(observation)
    assert action.shape == (2,) and action.dtype == np.float32 and state is None
    assert np.all(np.abs(action) <= 1.0)
    batched, _ = policy.predict(observation[None, :])
    assert batched.shape == (1, 2)


def test_same_seed_gives_the_same_first_actions(tmp_path: Path) -> None:
    first = _train(tmp_path, "a.zip", timesteps=512, seed=3)
    second = _train(tmp_path, "b.zip", timesteps=512, seed=3)
    other = _train(tmp_path, "c.zip", timesteps=512, seed=4)
    np.testing.assert_array_equal(_first_actions(first.path), _first_actions(second.path))
    assert not np.array_equal(_first_actions(first.path), _first_actions(other.path))


def test_shipped_model_reaches_80_percent_on_20_fixed_seeds() -> None:
    if not SHIPPED_MODEL.is_file():
        pytest.fail(f"expected the shipped model at {SHIPPED_MODEL}, got no file")
    summary = rates(evaluate_model(load_ppo(SHIPPED_MODEL), ENV_ID, TEST_SEEDS[:20]))
    assert summary["success_rate"] >= 0.8, summary


def test_shipped_model_runs_through_the_policy_interface() -> None:
    if not SHIPPED_MODEL.is_file():
        pytest.fail(f"expected the shipped model at {SHIPPED_MODEL}, got no file")
    policy = PPOPolicy(SHIPPED_MODEL)
    env = gym.make(ENV_ID)
    observation, info = env.reset(seed=int(TEST_SEEDS[0]))
    policy.reset(info)
    for _ in range(20):
        action, _ = policy.predict(observation, deterministic=True)
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.close()


def test_predict_before_reset_raises_as_the_interface_says() -> None:
    # agents.planners.policy: "predict raises RuntimeError if it [reset] never was".
    if not SHIPPED_MODEL.is_file():
        pytest.fail(f"expected the shipped model at {SHIPPED_MODEL}, got no file")
    policy = PPOPolicy(load_ppo(SHIPPED_MODEL))
    env = gym.make(ENV_ID)
    observation, info = env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match=r"predict: expected reset\(info\) after env.reset"):
        policy.predict(observation)
    policy.reset(info)
    action, _ = policy.predict(observation)
    assert action.shape == (2,)


def test_missing_model_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="expected a trained PPO model file, got no"):
        load_ppo(tmp_path / "absent.zip")
    with pytest.raises(FileNotFoundError, match="got no file"):
        PPOPolicy(tmp_path / "absent.zip")


@pytest.mark.parametrize("content", [b"not a zip at all", None])
def test_corrupt_model_file_is_a_clear_error(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "corrupt.zip"
    if content is None:  # a real zip without a model inside
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("data", "{not json")
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError, match="expected a stable-baselines3"):
        load_ppo(path)


def test_subproc_vec_env_starts_and_steps() -> None:
    venv = make_vec_env(ENV_ID, n_envs=2, seed=0, vec_env="subproc")
    try:
        observations = venv.reset()
        assert observations.shape == (2, 36)
        venv.step_async(np.zeros((2, 2), dtype=np.float32))
        observations, _, _, _ = venv.step_wait()
        assert observations.shape == (2, 36)
    finally:
        venv.close()


def test_seed_ranges_are_disjoint() -> None:
    train = {training_seed(seed, index) for seed in (0, 1, 999_999) for index in (0, 999)}
    evaluation = set(eval_seeds(1_000))
    test = set(TEST_SEEDS)
    assert not (train & evaluation) and not (train & test) and not (evaluation & test)
    assert min(evaluation) == EVAL_SEED_START
    with pytest.raises(ValueError, match="expected an integer in"):
        training_seed(1_000_000, 0)


def test_config_rejects_unknown_keys_and_bad_values() -> None:
    with pytest.raises(ValueError, match="unknown key"):
        PPOConfig().replace(learning_rat=1e-3)
    with pytest.raises(ValueError, match="gamma: expected"):
        PPOConfig(gamma=1.5)
    with pytest.raises(ValueError, match="vec_env: expected"):
        make_vec_env(ENV_ID, n_envs=1, seed=0, vec_env="threads")


@pytest.mark.parametrize(("changes", "message"), [
    ({"residual": True}, "residual: expected guided=True"),
    ({"guided": True, "residual": 1}, "residual: expected a bool, got 1"),
    ({"frame_stack": 0}, "frame_stack: expected an integer in \\[1, 64\\], got 0"),
    ({"frame_stack": 65}, "frame_stack: expected an integer in \\[1, 64\\], got 65"),
    ({"frame_stack": True}, "frame_stack: expected an integer in \\[1, 64\\], got True"),
    ({"algo": "a2c"}, "algo: expected 'ppo' or 'recurrent_ppo', got 'a2c'"),
    ({"lstm_hidden_size": 0}, "lstm_hidden_size: expected a positive integer, got 0"),
    ({"curriculum": "random"}, "curriculum: expected 'none' or 'learnability', got 'random'"),
])
def test_config_rejects_bad_memory_and_curriculum_settings(changes: dict[str, object],
                                                           message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PPOConfig().replace(**changes)


def test_config_accepts_the_new_settings() -> None:
    config = PPOConfig(guided=True, residual=True, frame_stack=64, algo="recurrent_ppo",
                       curriculum="learnability")
    assert config.to_dict()["frame_stack"] == 64 and config.residual


def test_settings_are_read_as_json_with_lists_as_tuples() -> None:
    settings = parse_settings(["log_std_init=-1.0", "net_arch=[256, 256]", "guided=true",
                               "activation=relu", 'algo="ppo"', "n_steps= 64",
                               "world_size=[25, 20.5]"])
    assert settings == {"log_std_init": -1.0, "net_arch": (256, 256), "guided": True,
                        "activation": "relu", "algo": "ppo", "n_steps": 64,
                        "world_size": (25, 20.5)}
    config = PPOConfig().replace(**settings)
    assert config.net_arch == (256, 256) and config.log_std_init == -1.0
    assert parse_settings([]) == {}
    assert parse_settings(["activation=a=b"]) == {"activation": "a=b"}


@pytest.mark.parametrize(("items", "message"), [
    (["n_steps"], "--set: expected KEY=VALUE, got 'n_steps'"),
    (["=64"], "--set: expected KEY=VALUE, got '=64'"),
    (["n_steps=64", "n_steps=128"], "--set: expected each key once, got 'n_steps' twice"),
])
def test_bad_settings_fail_clearly(items: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_settings(items)


@pytest.mark.parametrize(("argv", "message"), [
    (["--set", "bogus=1"], "unknown key(s) ['bogus']"),
    (["--set", "n_steps"], "--set: expected KEY=VALUE, got 'n_steps'"),
    (["--set", "frame_stack=0"], "frame_stack: expected an integer in [1, 64], got 0"),
    (["--recurrent", "--curriculum", "learnability", "--vec", "dummy"],
     "expected a mixture of at least two env ids"),
])
def test_train_cli_rejects_bad_settings_in_one_line(argv: list[str], message: str,
                                                    tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.zip"
    assert main(["train", *argv, "--timesteps", "64", "--out", str(out), "--no-eval",
                 "--no-progress-bar", "--tensorboard-log", ""]) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("iapf-nav train: error:")
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_train_cli_flags_reach_the_saved_model(tmp_path: Path) -> None:
    out = tmp_path / "cli.zip"
    assert main(["train", "--env", ENV_ID, "--residual", "--frame-stack", "2", "--vec", "dummy",
                 "--n-envs", "1", "--timesteps", "64", "--set", "n_steps=64",
                 "--set", "batch_size=32", "--set", "n_epochs=1", "--set", "net_arch=[16]",
                 "--out", str(out), "--no-eval", "--no-progress-bar",
                 "--tensorboard-log", ""]) == 0
    assert read_policy_meta(out) == PolicyMeta(algo="ppo", frame_stack=2)
    assert read_guide(out).residual  # --residual implies --guided
    record = out.with_suffix(".md").read_text()
    assert '"net_arch": [16]' in record and '"n_steps": 64' in record
    assert load_ppo(out).observation_space.shape == (2 * (36 + 5),)


def test_test_seeds_are_the_benchmark_seeds() -> None:
    from agents.evaluation.compare import BENCHMARK_SEED

    assert TEST_SEEDS[0] == BENCHMARK_SEED and len(TEST_SEEDS) == 200


def test_reading_a_curve_from_a_file_without_one_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "notes.md"
    path.write_text("# no table here\n", encoding="utf-8")
    with pytest.raises(ValueError, match="expected a training record"):
        read_training_curve(path)


def test_init_starts_from_the_given_model(tmp_path: Path) -> None:
    base = _train(tmp_path, "base.zip", timesteps=512, seed=3)
    continued = train_ppo(ENV_ID, timesteps=256, n_envs=2, seed=5, out=tmp_path / "next.zip",
                          vec_env="dummy", config=TINY.replace(learning_rate=1e-12),
                          progress_bar=False, tensorboard_log=None, evaluate=False,
                          init=base.path)
    fresh = train_ppo(ENV_ID, timesteps=256, n_envs=2, seed=5, out=tmp_path / "fresh.zip",
                      vec_env="dummy", config=TINY.replace(learning_rate=1e-12),
                      progress_bar=False, tensorboard_log=None, evaluate=False)
    # a vanishing learning rate: the continued model keeps the base model's network
    np.testing.assert_allclose(_first_actions(continued.path), _first_actions(base.path),
                               atol=1e-5)
    assert not np.allclose(_first_actions(fresh.path), _first_actions(base.path), atol=1e-3)
    assert f"--init {base.path}" in (tmp_path / "next.md").read_text()


def test_init_with_other_settings_is_a_clear_error(tmp_path: Path) -> None:
    base = _train(tmp_path, "base.zip", timesteps=256, seed=3)
    with pytest.raises(ValueError, match="frame stack 2"):
        train_ppo(ENV_ID, timesteps=256, n_envs=2, seed=5, out=tmp_path / "x.zip",
                  vec_env="dummy", config=TINY.replace(frame_stack=2), progress_bar=False,
                  tensorboard_log=None, evaluate=False, init=base.path)
    with pytest.raises(ValueError, match="does not fit"):
        train_ppo(ENV_ID, timesteps=256, n_envs=2, seed=5, out=tmp_path / "y.zip",
                  vec_env="dummy", config=TINY.replace(net_arch=(8,)), progress_bar=False,
                  tensorboard_log=None, evaluate=False, init=base.path)
    with pytest.raises(FileNotFoundError, match="no file"):
        train_ppo(ENV_ID, timesteps=256, n_envs=2, seed=5, out=tmp_path / "z.zip",
                  vec_env="dummy", config=TINY, progress_bar=False, tensorboard_log=None,
                  evaluate=False, init=tmp_path / "absent.zip")


def test_training_runs_torch_on_the_configs_threads() -> None:
    """Two by default: the native env idles while PPO updates, so the second core of a
    2-core machine serves the minibatches (docs/learned.md, training throughput)."""
    import torch

    from agents.rl.model import build_model

    assert PPOConfig().torch_threads == 2
    threads = torch.get_num_threads()
    try:
        for wanted in (1, 2):
            config = PPOConfig(n_envs=2, n_steps=8, batch_size=16, torch_threads=wanted)
            venv = make_vec_env(ENV_ID, 2, seed=0, config=config)
            try:
                build_model(venv, config, seed=0)
                assert torch.get_num_threads() == wanted
            finally:
                venv.close()
    finally:
        torch.set_num_threads(threads)
