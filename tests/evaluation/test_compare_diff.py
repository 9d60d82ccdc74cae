"""``iapf-nav compare --kinematics diff``: the diff robot's benchmark and Figure 3, written
beside the holonomic files, with the diff robot's models only."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest

from agents.cli import main
from agents.evaluation.compare import (
    DIFF_MODELS,
    DIFF_SUITES,
    compare_command,
    default_policies,
)
from agents.evaluation.harness import RECORD_KEYS, shipped_models
from iapf_gym import DIFF_ENV_IDS

PNG = b"\x89PNG\r\n\x1a\n"


def test_the_diff_tier_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "benchmark.md").write_text("the holonomic table\n")
    status = main(["compare", "--kinematics", "diff", "--out", str(tmp_path), "--episodes", "1",
                   "--workers", "2", "--policy", "apf", "--policy", "iapf", "--no-progress"])
    assert status == 0
    # beside the holonomic files, never over them
    assert (tmp_path / "benchmark.md").read_text() == "the holonomic table\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["benchmark.md", "diff",
                                                          "figure3-diff.png"]
    assert (tmp_path / "figure3-diff.png").read_bytes()[:8] == PNG
    assert sorted(p.name for p in (tmp_path / "diff").iterdir()) == [
        "benchmark.csv", "benchmark.json", "benchmark.md", "figure3.json"]
    # the paper's claim on the diff robot: APF trapped from both starts, IAPF arrives
    figure = json.loads((tmp_path / "diff" / "figure3.json").read_text())
    apf_1, iapf_1, apf_2, iapf_2 = figure["episodes"]
    for apf in (apf_1, apf_2):
        assert apf["policy"] == "apf" and apf["timeout"] and not apf["collision"]
    for iapf in (iapf_1, iapf_2):
        assert iapf["policy"] == "iapf" and iapf["success"]
    data = json.loads((tmp_path / "diff" / "benchmark.json").read_text())
    assert data["config"]["kinematics"] == "diff"
    assert data["config"]["suites"] == list(DIFF_SUITES) == list(DIFF_ENV_IDS)
    assert [(r["scenario"], r["policy"]) for r in data["episodes"]] == [
        (name, policy) for name in ("paper", "trap", "unknown", "dynamic")
        for policy in ("apf", "iapf")]
    assert all(tuple(record) == RECORD_KEYS for record in data["episodes"])
    table = (tmp_path / "diff" / "benchmark.md").read_text()
    assert table.startswith("Benchmark of the differential-drive robot: 1 episodes")
    assert "`paper` = IAPF-Nav-Diff-v0" in table
    assert "diff" in capsys.readouterr().out


def _fake_model(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", "{}")
    return path


def test_the_holonomic_tier_never_picks_up_the_diff_models(tmp_path: Path) -> None:
    holonomic = _fake_model(tmp_path / "ppo.zip")
    diff = _fake_model(tmp_path / "diff" / "ppo.zip")
    assert shipped_models(tmp_path) == [holonomic]
    assert shipped_models(tmp_path / "diff") == [diff]
    assert default_policies(tmp_path)[-1] == f"ppo:{holonomic}"
    assert f"ppo:{diff}" not in default_policies(tmp_path)
    assert default_policies(tmp_path / "diff")[-1] == f"ppo:{diff}"
    assert DIFF_MODELS == Path("models") / "diff"


def test_the_diff_tier_takes_models_diff_by_default(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import agents.evaluation.compare as compare

    seen: list[object] = []

    def stop(models: object) -> list[str]:
        seen.append(models)
        raise RuntimeError("stop before any episode")

    monkeypatch.setattr(compare, "default_policies", stop)
    for kinematics in ("holonomic", "diff"):
        with pytest.raises(RuntimeError, match="stop"):
            compare_command(str(tmp_path), episodes=1, kinematics=kinematics)
    assert seen == [Path("models"), Path("models") / "diff"]


def test_a_holonomic_model_is_refused_on_the_diff_robot_before_any_episode(
        tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3")
    model = Path("models/ppo.zip")
    if not model.is_file():
        pytest.skip("no shipped holonomic model")
    with pytest.raises(ValueError, match="only the robot it was trained on"):
        compare_command(str(tmp_path / "out"), episodes=1, policies=[f"ppo:{model}"],
                        kinematics="diff", progress=False)
    assert not (tmp_path / "out" / "diff" / "benchmark.md").exists()


def test_a_wrong_robot_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="kinematics"):
        compare_command(str(tmp_path), kinematics="ackermann")
    with pytest.raises(ValueError, match="env_kwarg 'kinematics'"):
        compare_command(str(tmp_path), kinematics="diff",
                        env_kwargs={"kinematics": "holonomic"})
