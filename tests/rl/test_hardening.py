"""Issue 17's RL items: a model is never lost (the output path is checked before the first step,
the model and its record are written atomically, a record not of ours is never replaced), no
model zip can take the machine (project members read with a size cap, stable-baselines3's
members bounded before ``PPO.load``), and every bad input is one line: malformed or absurd
``iapf_guided.json``, a model whose spaces do not fit (found at load, not at the first
predict), bad ``--set`` values, a curriculum without a mixture, a foreign env or ``--init``
model, and mixture weights that overflow."""

from __future__ import annotations

import errno
import json
import os
import shutil
import tracemalloc
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
from stable_baselines3 import PPO

import iapf_gym  # noqa: F401  (registers the envs)
from agents.cli import main
from agents.evaluation.harness import check_policy_spec, make_policy
from agents.planners.global_layer import GlobalLayerParams
from agents.rl import loading, record
from agents.rl import train as train_module
from agents.rl.config import PPOConfig, allocate_envs, parse_env_mixture
from agents.rl.guided import (
    GUIDE_MEMBER,
    GuidedPPOPolicy,
    params_to_dict,
    read_guide,
    write_guide_meta,
)
from agents.rl.loading import PPOPolicy, load_ppo
from agents.rl.memory import POLICY_MEMBER, PolicyMeta, read_policy_meta, write_policy_meta
from agents.rl.train import train_ppo

ENV_ID = "IAPF-Nav-v0"
TINY = PPOConfig(n_steps=32, batch_size=64, n_epochs=1, eval_freq=10_000, eval_episodes=1,
                 net_arch=(8,))
CLI_TINY = ["--timesteps", "64", "--n-envs", "2", "--set", "n_steps=32", "--set", "batch_size=64",
            "--set", "n_epochs=1", "--no-eval", "--no-progress-bar", "--tensorboard-log", ""]


def _train(out: Path, **kwargs: Any) -> Path:
    options: dict[str, Any] = {"timesteps": 64, "n_envs": 2, "seed": 0, "config": TINY,
                               "progress_bar": False, "tensorboard_log": None,
                               "evaluate": False, **kwargs}
    train_ppo(ENV_ID, out=out, **options)
    return out


@pytest.fixture(scope="module")
def plain_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _train(tmp_path_factory.mktemp("plain") / "plain.zip", write_record=False)


@pytest.fixture(scope="module")
def cartpole_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cartpole") / "cartpole.zip"
    PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=32, batch_size=32, device="cpu",
        policy_kwargs={"net_arch": [8]}).save(path)
    return path


def _copy(source: Path, target: Path) -> Path:
    shutil.copyfile(source, target)
    return target


def _one_line_error(capsys: pytest.CaptureFixture[str], command: str = "train") -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"iapf-nav {command}: error: "), err
    return lines[0]


def _no_training(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any model built fails the test: a refusal must come before the first step."""

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("a model was built: the refusal came after training started")

    monkeypatch.setattr(train_module, "build_model", refuse)


# -- 1. the output path, checked first; atomic saves; a record not of ours ------------------------
@pytest.mark.parametrize("where", ["proc", "folder", "under_a_file"])
def test_an_unwritable_out_is_refused_before_the_first_step(
        where: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    _no_training(monkeypatch)
    if where == "proc":
        out = Path("/proc/x.zip")
    elif where == "folder":
        out = tmp_path / "folder.zip"
        out.mkdir()
    else:
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "m.zip"
    assert main(["train", *CLI_TINY, "--out", str(out)]) == 2
    line = _one_line_error(capsys)
    assert "out: expected" in line and "RecursionError" not in line


def test_a_markdown_file_not_of_ours_beside_out_is_refused(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# My project\n\nNotes that must survive.\n", encoding="utf-8")
    before = readme.read_bytes()
    with monkeypatch.context() as patch:
        _no_training(patch)
        assert main(["train", *CLI_TINY, "--out", str(tmp_path / "README.zip")]) == 2
    line = _one_line_error(capsys)
    assert str(readme) in line and "training record of ours" in line
    assert readme.read_bytes() == before and not (tmp_path / "README.zip").exists()
    # a record of ours is replaced by the next run
    out = tmp_path / "run.zip"
    assert main(["train", *CLI_TINY, "--out", str(out)]) == 0
    first = out.with_suffix(".md").read_text(encoding="utf-8")
    assert first.startswith("# PPO on ") and "## Training curve" in first
    assert main(["train", *CLI_TINY, "--seed", "1", "--out", str(out)]) == 0
    assert "--seed 1" in out.with_suffix(".md").read_text(encoding="utf-8")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["README.md", "run.md", "run.zip"]


def _full_disk(*args: Any, **kwargs: Any) -> None:
    """A save that writes part of a zip, then finds the disk full."""
    target = args[1] if len(args) > 1 else kwargs["path"]
    if hasattr(target, "write"):
        target.write(b"PK\x03\x04 half a zip")
    else:
        Path(target).write_bytes(b"PK\x03\x04 half a zip")
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_disk_keeps_the_old_model_and_says_so_in_one_line(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.zip"
    assert main(["train", *CLI_TINY, "--out", str(out)]) == 0
    model, notes = out.read_bytes(), out.with_suffix(".md").read_bytes()
    capsys.readouterr()
    monkeypatch.setattr(PPO, "save", _full_disk)
    assert main(["train", *CLI_TINY, "--seed", "2", "--out", str(out)]) == 1
    line = _one_line_error(capsys)
    assert "No space left on device" in line and "(None)" not in line
    assert "kept" in line and str(out) in line
    assert out.read_bytes() == model and out.with_suffix(".md").read_bytes() == notes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.md", "m.zip"]  # no temporaries
    monkeypatch.undo()
    assert read_policy_meta(out) == PolicyMeta() and load_ppo(out) is not None


def test_a_full_disk_while_writing_the_record_keeps_the_old_record(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.zip"
    assert main(["train", *CLI_TINY, "--out", str(out)]) == 0
    notes = out.with_suffix(".md").read_bytes()
    capsys.readouterr()
    real_fsync = os.fsync

    def fsync(descriptor: int) -> None:
        if os.readlink(f"/proc/self/fd/{descriptor}").endswith(f".md.{os.getpid()}.tmp"):
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(descriptor)

    monkeypatch.setattr(record.os, "fsync", fsync)
    assert main(["train", *CLI_TINY, "--seed", "3", "--out", str(out)]) == 1
    line = _one_line_error(capsys)
    assert "saved the model" in line and "No space left on device" in line
    assert "(None)" not in line
    assert out.with_suffix(".md").read_bytes() == notes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.md", "m.zip"]


def test_the_best_model_is_put_in_place_whole_and_a_failed_save_does_not_stop_training(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "m.zip"
    stacked = TINY.replace(frame_stack=2, eval_freq=64)
    _train(out, config=stacked, evaluate=True, vec_env="dummy")
    best = out.with_name("m_best.zip")
    assert read_policy_meta(best) == PolicyMeta(frame_stack=2)  # the records are in it
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "m.md", "m.zip", "m_best.zip", "m_curve.png"]
    old_best = best.read_bytes()
    real_save = PPO.save

    def save(self: Any, path: Any, *args: Any, **kwargs: Any) -> None:
        if not hasattr(path, "write"):  # the periodic evaluation's best model
            _full_disk(self, path)
        real_save(self, path, *args, **kwargs)

    monkeypatch.setattr(PPO, "save", save)
    with pytest.warns(UserWarning, match="could not save the best model"):
        _train(out, config=stacked, evaluate=True, vec_env="dummy", seed=4)
    assert best.read_bytes() == old_best
    assert read_policy_meta(out) == PolicyMeta(frame_stack=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "m.md", "m.zip", "m_best.zip", "m_curve.png"]


# -- 2. zip bombs ---------------------------------------------------------------------------------
def _with_member(source: Path, target: Path, name: str, data: bytes,
                 compression: int = zipfile.ZIP_DEFLATED) -> Path:
    shutil.copyfile(source, target)
    with zipfile.ZipFile(source) as original:
        members = {n: original.read(n) for n in original.namelist() if n != name}
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as archive:
        for member, content in members.items():
            archive.writestr(member, content)
        archive.writestr(name, data, compress_type=compression)
    return target


def test_an_inflating_policy_record_is_refused_in_bounded_memory(plain_model: Path,
                                                                 tmp_path: Path) -> None:
    # 64 MiB of spaces around a valid record (64 kB compressed): parsed whole before
    bomb = _with_member(plain_model, tmp_path / "bomb.zip", POLICY_MEMBER,
                        b" " * (64 << 20) + b'{"algo": "ppo", "frame_stack": 1}')
    assert bomb.stat().st_size < 1 << 20
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=f"bomb.zip: {POLICY_MEMBER}: expected a record "
                                             f"of at most"):
            read_policy_meta(bomb)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20
    with pytest.raises(ValueError, match=POLICY_MEMBER):
        check_policy_spec(f"ppo:{bomb}")


def test_an_inflating_guide_record_is_refused(plain_model: Path, tmp_path: Path) -> None:
    record_text = json.dumps({"layout_version": 1, "guide_size": 5,
                              "global_layer_params": {}}).encode()
    bomb = _with_member(plain_model, tmp_path / "gbomb.zip", GUIDE_MEMBER,
                        record_text + b" " * (8 << 20))
    with pytest.raises(ValueError, match=f"gbomb.zip: {GUIDE_MEMBER}: expected a record"):
        read_guide(bomb)


def test_stable_baselines3_members_are_bounded_before_load(plain_model: Path, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    big_data = _with_member(plain_model, tmp_path / "data.zip", "data",
                            b"{" + b" " * (65 << 20) + b"}")
    with pytest.raises(ValueError, match=r"data\.zip: data: expected stable-baselines3's "
                                         r"settings of at most"):
        load_ppo(big_data)
    monkeypatch.setattr(loading, "MAX_ZIP_BYTES", 1_000)  # the tiny model, as a bomb
    with pytest.raises(ValueError, match="expected a model zip that inflates to at most"):
        load_ppo(plain_model)


# -- 3. iapf_guided.json: malformed, absurd; spaces that do not fit -------------------------------
def _guided_zip(plain: Path, target: Path, text: str | bytes) -> Path:
    data = text.encode() if isinstance(text, str) else text
    return _with_member(plain, target, GUIDE_MEMBER, data, zipfile.ZIP_STORED)


def _record(**changes: Any) -> str:
    meta: dict[str, Any] = {"layout_version": 1, "guide_size": 5, "residual": False,
                            "shield": None,
                            "global_layer_params": params_to_dict(GlobalLayerParams())}
    params = changes.pop("params", {})
    meta["global_layer_params"].update(params)
    meta.update(changes)
    return json.dumps(meta)


def _without(key: str) -> str:
    meta = json.loads(_record())
    del meta[key]
    return json.dumps(meta)


@pytest.mark.parametrize(("text", "message"), [
    ("[]", "expected a JSON object, got \\[\\]"),
    ("null", "expected a JSON object, got None"),
    ("{not json", "expected a JSON record, got JSONDecodeError"),
    (_without("global_layer_params"), "expected 'global_layer_params'"),
    (_record(global_layer_params=5), "global_layer_params: expected an object, got 5"),
    (_record(params={"cost_model": 5}), "cost_model: expected a mapping"),
    (_record(params={"lookahead": 1e300}), "lookahead: expected a number in \\[0.05, 10\\]"),
    (_record(params={"resolution": 1e6}), "resolution: expected a number in \\[0.01, 1\\]"),
    (_record(params={"max_retries": 10**12}), "max_retries: expected a number in"),
    (_record(params={"cost_model": {"decay_length": 1e9}}), "decay_length: expected"),
    (_record(params={"lookahead": "far"}), "lookahead: expected a positive finite number"),
    (_record(params={"bogus": 1}), "unknown \\['bogus'\\]"),
])
def test_a_malformed_or_absurd_guide_record_is_one_line_naming_file_and_member(
        plain_model: Path, tmp_path: Path, text: str, message: str) -> None:
    path = _guided_zip(plain_model, tmp_path / "guided.zip", text)
    with pytest.raises(ValueError, match=message) as error:
        read_guide(path)
    assert f"{path}: {GUIDE_MEMBER}" in str(error.value)
    assert "\n" not in str(error.value)


def test_a_guide_record_with_a_crc_error_is_one_line(plain_model: Path, tmp_path: Path) -> None:
    path = _guided_zip(plain_model, tmp_path / "crc.zip", _record())
    content = bytearray(path.read_bytes())
    at = content.index(b'"lookahead": 0.8')
    content[at + len('"lookahead": 0.')] = ord("9")  # the stored bytes no longer match the CRC
    path.write_bytes(bytes(content))
    with pytest.raises(ValueError, match=f"readable {GUIDE_MEMBER}, got BadZipFile") as error:
        read_guide(path)
    assert str(path) in str(error.value)


def test_the_guide_record_is_checked_when_written_by_training(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="lookahead: expected a number in"):
        train_ppo(ENV_ID, timesteps=64, n_envs=2, out=tmp_path / "g.zip", vec_env="dummy",
                  config=TINY.replace(guided=True), guide_params=GlobalLayerParams(
                      lookahead=1e300), progress_bar=False, tensorboard_log=None,
                  evaluate=False)
    assert not list(tmp_path.iterdir())


def test_a_guided_zip_under_ppo_says_to_use_ppo_guided(plain_model: Path,
                                                       tmp_path: Path) -> None:
    # a plain network with the guide record: under ppo: the record names the right spec
    path = _copy(plain_model, tmp_path / "guided.zip")
    write_guide_meta(path, GlobalLayerParams())
    with pytest.raises(ValueError, match=f"use ppo-guided:{path}"):
        check_policy_spec(f"ppo:{path}")
    with pytest.raises(ValueError, match=f"use ppo-guided:{path}"):
        PPOPolicy(path)
    # and under ppo-guided: its network lacks the guide entries (41 expected, 36 found)
    with pytest.raises(ValueError, match="shape \\(41,\\)\\), got a model of observation "
                                         "shape \\(36,\\)"):
        check_policy_spec(f"ppo-guided:{path}")
    with pytest.raises(ValueError, match="observation shape"):
        GuidedPPOPolicy(path)


def test_a_frame_stack_the_network_lacks_is_found_at_load(plain_model: Path,
                                                         tmp_path: Path) -> None:
    path = _copy(plain_model, tmp_path / "stacked.zip")
    write_policy_meta(path, PolicyMeta(frame_stack=3))
    with pytest.raises(ValueError, match="frame stack of 3 its iapf_policy\\.json records: "
                                         "shape \\(108,\\)\\), got a model of observation "
                                         "shape \\(36,\\)") as error:
        make_policy(f"ppo:{path}")
    assert str(path) in str(error.value)


def test_a_model_of_another_env_is_found_at_load(cartpole_model: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match="got a model of observation shape \\(4,\\)"):
        check_policy_spec(f"ppo:{cartpole_model}")
    assert main(["evaluate", "--policy", f"ppo:{cartpole_model}", "--scenario", ENV_ID,
                 "--episodes", "1", "--no-progress"]) == 2
    assert str(cartpole_model) in _one_line_error(capsys, "evaluate")


def test_a_fitting_model_still_loads(plain_model: Path) -> None:
    policy = make_policy(f"ppo:{plain_model}")
    observation, info = gym.make(ENV_ID).reset(seed=0)
    policy.reset(info)
    assert policy.predict(observation)[0].shape == (2,)


# -- 4. training inputs: one line, exit 2, before any training ------------------------------------
@pytest.mark.parametrize(("argv", "message"), [
    (["--set", "net_arch=5"], "net_arch: expected a list of 1 to 16 layer widths"),
    (["--set", "net_arch=[0]"], "net_arch: expected"),
    (["--set", "net_arch=[1000000000]"], "net_arch: expected"),
    (["--set", "world_size=ab"], "world_size: expected two positive finite sizes"),
    (["--set", "world_size=5"], "world_size: expected two positive finite sizes"),
    (["--set", "world_size=[25, 20, 3]"], "world_size: expected two"),
    (["--set", "world_size=[25, Infinity]"], "world_size: expected two"),
    (["--set", "log_std_init=abc"], "log_std_init: expected a finite number, got 'abc'"),
    (["--set", "log_std_init=Infinity"], "log_std_init: expected a finite number, got inf"),
    (["--set", "log_std_init=1e300"], "log_std_init: expected a number in [-20, 20]"),
    (["--set", "learning_rate=Infinity"], "learning_rate: expected a finite number, got inf"),
    (["--set", "learning_rate=NaN"], "learning_rate: expected a finite number, got nan"),
    (["--set", "gamma=NaN"], "gamma: expected a finite number"),
    (["--set", "ent_coef=true"], "ent_coef: expected a finite number, got True"),
    (["--set", "normalize_reward=1"], "normalize_reward: expected a bool"),
    (["--set", "activation=[1]"], "activation: expected 'tanh' or 'relu'"),
    (["--set", "lstm_hidden_size=100000000"], "lstm_hidden_size: expected at most 4096"),
    (["--curriculum", "learnability"], "curriculum: expected a mixture of at least two env ids"),
    (["--env", "CartPole-v1", "--vec", "dummy"], "expected an IAPF-Nav env id"),
    (["--env", "CartPole-v1"], "expected an IAPF-Nav env id"),
    (["--env", "IAPF-Nav-v0:1e308,IAPF-Nav-Trap-v0:1e-308"], "too small beside the largest"),
])
def test_bad_training_inputs_are_one_line_before_any_training(
        argv: list[str], message: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    _no_training(monkeypatch)
    out = tmp_path / "m.zip"
    assert main(["train", *CLI_TINY, *argv, "--out", str(out)]) == 2
    assert message in _one_line_error(capsys)
    assert not out.exists()


def test_weights_whose_sum_overflows_are_normalised() -> None:
    mixture = parse_env_mixture(["A:1e308,B:1e308,C:5e307"])
    assert mixture == (("A", 0.4), ("B", 0.4), ("C", 0.2))
    assert allocate_envs(mixture, 5) == ["A", "A", "B", "B", "C"]
    assert allocate_envs((("A", 1e308), ("B", 1e308)), 2) == ["A", "B"]  # unnormalised


def test_a_mixture_of_huge_weights_trains(tmp_path: Path) -> None:
    out = tmp_path / "m.zip"
    assert main(["train", *CLI_TINY, "--env", "IAPF-Nav-v0:1e308,IAPF-Nav-Trap-v0:1e308",
                 "--out", str(out)]) == 0
    assert "IAPF-Nav-v0:0.5,IAPF-Nav-Trap-v0:0.5" in out.with_suffix(".md").read_text()


@pytest.mark.parametrize("foreign", ["cartpole", "stacked"])
def test_init_with_a_foreign_model_is_one_line(
        foreign: str, cartpole_model: Path, plain_model: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    init = cartpole_model
    if foreign == "stacked":  # the record says so: refused before any model is built
        init = _copy(plain_model, tmp_path / "stacked.zip")
        write_policy_meta(init, PolicyMeta(frame_stack=2))
    out = tmp_path / "m.zip"
    assert main(["train", *CLI_TINY, "--init", str(init), "--out", str(out)]) == 2
    line = _one_line_error(capsys)
    assert "init: expected" in line and str(init) in line and len(line) < 500
    assert not out.exists()


def test_each_config_float_must_be_finite() -> None:
    floats = ("learning_rate", "gamma", "gae_lambda", "clip_range", "ent_coef", "vf_coef",
              "max_grad_norm", "log_std_init", "collision_weight", "time_weight",
              "proximity_weight", "proximity_margin", "approach_weight", "approach_margin",
              "near_range", "robot_radius", "lidar_scale")
    for name in floats:
        for value in (float("inf"), float("-inf"), float("nan"), "1", None, True):
            with pytest.raises(ValueError, match=f"{name}: expected a finite number"):
                PPOConfig().replace(**{name: value})
