"""``--env-kwarg KEY=VALUE``: parsed on every command that makes envs, checked before any episode
or training step, passed to every env (single, batched, training) and kept in the records."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from agents.cli import build_parser, main
from agents.evaluation.batched import _make_vector_env
from agents.evaluation.harness import Suite, _make_env, freeze_env_kwargs, resolve_suite
from iapf_gym.env_kwargs import check_env_kwargs, env_kwargs_json
from iapf_gym.noise import SENSOR_PRESETS, SensorNoise


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.mark.parametrize(("text", "expected"), [
    ("sensor_noise=realistic", ("sensor_noise", "realistic")),
    ('sensor_noise={"range_std":0.05}', ("sensor_noise", {"range_std": 0.05})),
    ('kinematics="diff"', ("kinematics", "diff")),
    ("kinematics=diff", ("kinematics", "diff")),
    ("n_beams=16", ("n_beams", 16)),
    ("max_accel=null", ("max_accel", None)),
])
@pytest.mark.parametrize("command", [
    ["evaluate", "--policy", "apf", "--scenario", "paper"],
    ["compare"], ["render", "--policy", "apf", "--out", "x.png"], ["train"],
    ["bench", "env", "--noise", "realistic"],
])
def test_values_parse_as_json_where_they_parse(text: str, expected: tuple[str, Any],
                                               command: list[str]) -> None:
    args = build_parser().parse_args([*command, "--env-kwarg", text, "--env-kwarg", "dt=0.1"])
    assert args.env_kwarg == [expected, ("dt", 0.1)]


@pytest.mark.parametrize(("kwarg", "message"), [
    ("sensor_noise", "argument --env-kwarg: expected KEY=VALUE (e.g. sensor_noise=realistic), "
                     "got 'sensor_noise'"),
    ("=3", "argument --env-kwarg: expected KEY=VALUE"),
    ("sensor_nosie=harsh", "env_kwarg 'sensor_nosie': expected one of ['n_beams'"),
    ("scenario=trap", "env_kwarg 'scenario': expected one of"),
    ("sensor_noise=loud", "env_kwarg 'sensor_noise': sensor_noise: expected None, 'none', a "
                          "preset ['harsh', 'realistic']"),
    ("kinematics=tank", "env_kwarg 'kinematics': kinematics: expected one of ['holonomic', "
                        "'diff'], got 'tank'"),
])
@pytest.mark.parametrize("command", [
    ["evaluate", "--policy", "apf", "--scenario", "paper"],
    ["compare", "--no-learned"],
    ["render", "--policy", "apf"],
    ["train", "--timesteps", "64"],
])
def test_bad_env_kwargs_are_one_line_errors_before_any_work(
        kwarg: str, message: str, command: list[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = {"compare": ["--out", str(tmp_path / "results")],
           "render": ["--out", str(tmp_path / "x.png")],
           "train": ["--out", str(tmp_path / "m.zip")]}.get(command[0], [])
    status, stdout, stderr = run([*command, *out, "--env-kwarg", kwarg], capsys)
    assert stdout == ""
    assert status == 2
    assert message in stderr and stderr.count("\n") == 1, stderr
    assert stderr.startswith(f"iapf-nav {command[0]}: error: ")
    assert list(tmp_path.iterdir()) == []  # nothing written, nothing trained


def test_a_name_given_twice_is_refused() -> None:
    with pytest.raises(ValueError, match="env_kwarg 'dt': expected each name once"):
        check_env_kwargs([("dt", 0.1), ("dt", 0.2)])


def test_suites_keep_the_kwargs_hashable_and_make_every_env_with_them() -> None:
    kwargs = check_env_kwargs({"sensor_noise": {"range_std": 0.05}, "kinematics": "diff"})
    suite, = resolve_suite("IAPF-Nav-Clutter-v0", kwargs)
    assert suite.env_kwargs == freeze_env_kwargs(kwargs) != ()
    assert hash(suite) != hash(resolve_suite("IAPF-Nav-Clutter-v0")[0])
    generator, = resolve_suite("trap", kwargs)
    assert generator.make_kwargs() == {**kwargs, "scenario": "trap"}
    env = _make_env(suite)
    _, info = env.reset(seed=0)
    assert info["kinematics"] == "diff"
    assert info["sensor_noise"] == SensorNoise(range_std=0.05).to_dict()
    vector = _make_vector_env(suite, 2)  # the batched path (learned policies)
    _, infos = vector.reset(seed=0)
    assert vector.world_config.kinematics == "diff"
    assert infos["sensor_noise"]["range_std"].tolist() == [0.05, 0.05]
    assert env_kwargs_json({"sensor_noise": SENSOR_PRESETS["harsh"]}) == {
        "sensor_noise": SENSOR_PRESETS["harsh"].to_dict()}


def _records(path: Path) -> list[dict[str, Any]]:
    records = json.loads(path.read_text())["episodes"]
    for record in records:
        record.pop("compute_ms_per_step")
    return records


def test_kinematics_diff_on_a_holonomic_id_is_the_diff_id_end_to_end(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    common = ["evaluate", "--policy", "iapf", "--episodes", "2", "--seed", "3", "--workers", "1",
              "--no-progress"]
    given = tmp_path / "given.json"
    status, _, _ = run([*common, "--scenario", "IAPF-Nav-v0", "--env-kwarg", "kinematics=diff",
                        "--json", str(given)], capsys)
    assert status == 0
    registered = tmp_path / "registered.json"
    assert run([*common, "--scenario", "IAPF-Nav-Diff-v0", "--json", str(registered)],
               capsys)[0] == 0
    assert _records(given) == _records(registered)
    assert json.loads(given.read_text())["config"]["env_kwargs"] == {"kinematics": "diff"}
    holonomic = tmp_path / "holonomic.json"
    assert run([*common, "--scenario", "IAPF-Nav-v0", "--json", str(holonomic)], capsys)[0] == 0
    assert _records(holonomic) != _records(given)
    assert json.loads(holonomic.read_text())["config"]["env_kwargs"] == {}


def test_sensor_noise_reaches_the_episodes_of_evaluate(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    common = ["evaluate", "--policy", "dwa", "--scenario", "IAPF-Nav-Unknown-v0", "--episodes",
              "1", "--seed", "10000", "--workers", "1", "--no-progress", "--json"]
    exact, noisy = tmp_path / "exact.json", tmp_path / "noisy.json"
    assert run([*common, str(exact)], capsys)[0] == 0
    assert run([*common, str(noisy), "--env-kwarg", 'sensor_noise={"range_std":0.2}'],
               capsys)[0] == 0
    assert _records(exact) != _records(noisy)  # the planner read other ranges
    assert json.loads(noisy.read_text())["config"]["env_kwargs"] == {
        "sensor_noise": {"range_std": 0.2}}


def test_training_envs_and_record_carry_the_kwargs(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    from agents.rl.config import PPOConfig
    from agents.rl.envs import is_diff, make_vec_env
    from agents.rl.train import train_ppo

    assert is_diff(["IAPF-Nav-v0"], {"kinematics": "diff"})
    assert not is_diff(["IAPF-Nav-Diff-v0"], {"kinematics": "holonomic"})
    kwargs = {"sensor_noise": "harsh", "kinematics": "diff"}
    native = make_vec_env("IAPF-Nav-v0", 2, seed=0, env_kwargs=kwargs)
    vector = native.venv.vector_env
    assert vector.world_config.kinematics == "diff"
    assert vector._sensor_setting == SENSOR_PRESETS["harsh"]
    dummy = make_vec_env("IAPF-Nav-v0", 2, seed=0, vec_env="dummy", env_kwargs=kwargs)
    assert dummy.reset().shape == native.reset().shape == (2, 6 + 32)  # the diff observation
    native.close()
    dummy.close()
    tiny = PPOConfig(n_steps=64, batch_size=64, n_epochs=1, eval_freq=10_000, eval_episodes=1)
    result = train_ppo("IAPF-Nav-v0", timesteps=128, n_envs=2, seed=0,
                       out=tmp_path / "noisy.zip", config=tiny, progress_bar=False,
                       tensorboard_log=None, evaluate=True, env_kwargs=kwargs)
    assert result.env_kwargs == kwargs
    assert "--env-kwarg 'sensor_noise=\"harsh\"'" in result.command
    record = (tmp_path / "noisy.md").read_text()
    assert '- env kwargs: `{"sensor_noise": "harsh", "kinematics": "diff"}`' in record
    with pytest.raises(ValueError, match="env_kwarg 'max_speed'"):
        train_ppo("IAPF-Nav-v0", timesteps=128, n_envs=2, out=tmp_path / "bad.zip",
                  env_kwargs={"max_speed": -1.0})
    assert not (tmp_path / "bad.zip").exists()


def test_suite_without_kwargs_makes_the_env_as_before() -> None:
    assert Suite(label="x", env_id="IAPF-Nav-v0", generator="trap").make_kwargs() == {
        "scenario": "trap"}
    assert Suite(label="x", env_id="IAPF-Nav-v0").make_kwargs() == {}
