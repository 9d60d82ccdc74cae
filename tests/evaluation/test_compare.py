"""``iapf-nav compare``: Figure 3 reproduces the paper's claim; the whole command runs."""

from __future__ import annotations

import csv
import importlib.util
import json
import zipfile
from pathlib import Path

import gymnasium as gym
import pytest

from agents.cli import main
from agents.evaluation.compare import (
    DIFFICULTY_PLOT,
    FIGURE3,
    HARD_SUITES,
    SUITES,
    compare_command,
    default_policies,
    figure3_scenarios,
    search_figure3,
)
from agents.evaluation.harness import RECORD_KEYS, shipped_models
from agents.evaluation.stats import DIFFICULTY_AXES
from agents.rl.guided import GUIDE_MEMBER
from iapf_gym import HARD_ENV_IDS

PNG = b"\x89PNG\r\n\x1a\n"


def test_figure3_setting_is_the_papers_experiment() -> None:
    first, second = figure3_scenarios()
    for scenario in (first, second):
        assert scenario.size == (25.0, 20.0)
        assert scenario.robot_radius == 0.2
        assert len(scenario.obstacles) == 26
        assert {o.radius for o in scenario.obstacles} == {0.5}
        assert all(o.known and not o.moving for o in scenario.obstacles)
    assert first.goal == second.goal and first.obstacles == second.obstacles
    assert first.start != second.start


def test_compare_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status = main(["compare", "--out", str(tmp_path), "--episodes", "1", "--workers", "2",
                   "--policy", "apf", "--policy", "astar", "--policy", "iapf", "--no-progress"])
    assert status == 0
    assert (tmp_path / "figure3.png").read_bytes()[:4] == b"\x89PNG"
    # The paper's claim: APF trapped (no collision) from both starts, IAPF arrives from both.
    figure = json.loads((tmp_path / "figure3.json").read_text())
    apf_1, iapf_1, apf_2, iapf_2 = figure["episodes"]
    for apf in (apf_1, apf_2):
        assert apf["policy"] == "apf" and apf["timeout"] and not apf["collision"]
    for iapf in (iapf_1, iapf_2):
        assert iapf["policy"] == "iapf" and iapf["success"]
    assert figure["setting"]["seed"] == FIGURE3.seed
    data = json.loads((tmp_path / "benchmark.json").read_text())
    assert len(data["episodes"]) == 3 * len(SUITES)
    assert all(tuple(record) == RECORD_KEYS for record in data["episodes"])
    with (tmp_path / "benchmark.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 3 * len(SUITES)
    assert {row["scenario"] for row in rows} == {"paper", "trap", "unknown", "dynamic"}
    table = (tmp_path / "benchmark.md").read_text()
    assert table.count("\n| ") == 1 + 3 * len(SUITES)  # header and one row per pair
    assert "stall/timeout % [95% CI]" in capsys.readouterr().out


@pytest.mark.slow
def test_the_search_reproduces_the_fixed_setting() -> None:
    assert search_figure3(seeds=[FIGURE3.seed], workers=2, progress=False) == FIGURE3


SCRIPTED_DEFAULT = ["apf", "astar", "iapf", "dwa", "apf-rw"]


def fake_model(path: Path, guided: bool) -> Path:
    """A zip that :func:`~agents.evaluation.harness.model_spec` reads (it is never loaded)."""
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", "{}")
        if guided:
            archive.writestr(GUIDE_MEMBER, "{}")
    return path


def test_the_default_policies_are_every_planner_and_every_shipped_model(tmp_path: Path
                                                                        ) -> None:
    models = tmp_path / "models"
    models.mkdir()
    plain = fake_model(models / "plain.zip", guided=False)
    guided = fake_model(models / "guided.zip", guided=True)
    fake_model(models / "guided_best.zip", guided=True)  # training's checkpoint: left out
    (models / "plain.md").write_text("model card")
    policies = default_policies(models)
    # one entry per shipped model, by file name, its kind read from the zip
    assert policies == [*SCRIPTED_DEFAULT, f"ppo-guided:{guided}", f"ppo:{plain}"]
    assert default_policies(str(models)) == policies


def test_no_shipped_model_gives_the_scripted_policies_only(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    fake_model(empty / "ppo_best.zip", guided=False)  # a checkpoint alone is no model
    assert default_policies(empty) == SCRIPTED_DEFAULT
    assert default_policies(tmp_path / "missing") == SCRIPTED_DEFAULT  # a checkout without
    assert default_policies(None) == SCRIPTED_DEFAULT


def test_a_models_folder_that_is_a_file_or_holds_no_zip_is_refused(tmp_path: Path) -> None:
    model = fake_model(tmp_path / "model.zip", guided=False)
    with pytest.raises(ValueError, match="models: expected a folder of model zips, got the "
                                         "file"):
        default_policies(model)
    (tmp_path / "broken.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"broken\.zip, got a file that is not a zip archive"):
        default_policies(tmp_path)


def test_the_default_benchmark_has_every_model_in_models() -> None:
    # the real folder: whatever the lead ships there, each model once, none lost to _best
    learned = [spec for spec in default_policies() if spec not in SCRIPTED_DEFAULT]
    assert sorted(spec.split(":", 1)[1] for spec in learned) == sorted(
        str(path) for path in shipped_models("models"))
    for spec in learned:
        with zipfile.ZipFile(spec.split(":", 1)[1]) as archive:
            guided = GUIDE_MEMBER in archive.namelist()
        assert spec.startswith("ppo-guided:" if guided else "ppo:")
    if Path("models/ppo_guided.zip").is_file():
        assert "ppo-guided:models/ppo_guided.zip" in learned


def test_the_hard_tier_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # every default policy (every model shipped in models/ too) on the five hard suites
    status = main(["compare", "--tier", "hard", "--out", str(tmp_path), "--episodes", "1",
                   "--workers", "2", "--no-progress"])
    assert status == 0
    policies = default_policies()
    assert policies[:5] == SCRIPTED_DEFAULT
    assert len(policies) == 5 + len(shipped_models("models"))
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "benchmark-hard.csv", "benchmark-hard.json", "benchmark-hard.md", DIFFICULTY_PLOT]
    assert (tmp_path / DIFFICULTY_PLOT).read_bytes()[:8] == PNG
    data = json.loads((tmp_path / "benchmark-hard.json").read_text())
    assert data["config"]["suites"] == list(HARD_SUITES) == list(HARD_ENV_IDS)
    assert data["config"]["tier"] == "hard" and data["config"]["policies"] == policies
    episodes = data["episodes"]
    assert [(r["scenario"], r["policy"]) for r in episodes] == [
        (name, policy) for name in HARD_ENV_IDS.values() for policy in policies]
    assert {r["seed"] for r in episodes} == {10_000}
    for record in episodes:
        assert tuple(record) == RECORD_KEYS
        assert set(DIFFICULTY_AXES) <= set(record["difficulty"])
        same = [r for r in episodes if r["scenario"] == record["scenario"]]
        assert all(r["difficulty"] == record["difficulty"] for r in same)
    crowd = next(r for r in episodes if r["scenario"] == "crowd")["difficulty"]
    assert crowd["mover_count"] >= 10
    # the plot's numbers: every metric, every policy, five scenarios in all per metric
    bins = data["success_vs_difficulty"]
    assert list(bins) == list(DIFFICULTY_AXES)
    for per_metric in bins.values():
        assert sum(item["scenarios"] for item in per_metric) == len(HARD_SUITES)
        for policy in policies:
            assert sum(item["success"][policy]["episodes"] for item in per_metric
                       if policy in item["success"]) == len(HARD_SUITES)
    with (tmp_path / "benchmark-hard.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [(row["scenario"], row["policy"]) for row in rows] == [
        (name, policy) for name in HARD_ENV_IDS.values() for policy in policies]
    table = (tmp_path / "benchmark-hard.md").read_text()
    assert table.startswith("Hard benchmark: 1 episodes per suite and policy, seeds from 10000")
    assert "`maze` = IAPF-Nav-Maze-v0" in table
    assert table.count("\n| ") == 1 + len(HARD_SUITES) * len(policies)
    out = capsys.readouterr().out
    assert "| large       | dwa" in out  # the column is as wide as dense_crowd
    # the crowd suites' rows carry the social metrics, the static ones '-' there
    assert "discomfort % (< 0.25 m)" in out and "BARN score" in out
    rows = {(row["scenario"], row["policy"]): row for row in rows}
    assert rows[("crossing", "iapf")]["social_min_ttc_s"] != ""
    assert rows[("clutter", "iapf")]["social_min_ttc_s"] == ""
    assert rows[("clutter", "iapf")]["barn_score"] != ""


def test_the_all_tier_writes_both_tiers(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    status = main(["compare", "--tier", "all", "--out", str(tmp_path), "--episodes", "1",
                   "--workers", "2", "--policy", "astar", "--no-progress"])
    assert status == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([
        "figure3.png", "figure3.json", "benchmark.md", "benchmark.csv", "benchmark.json",
        "benchmark-hard.md", "benchmark-hard.csv", "benchmark-hard.json", DIFFICULTY_PLOT])
    standard = json.loads((tmp_path / "benchmark.json").read_text())
    hard = json.loads((tmp_path / "benchmark-hard.json").read_text())
    assert [r["scenario"] for r in standard["episodes"]] == ["paper", "trap", "unknown",
                                                              "dynamic"]
    assert [r["scenario"] for r in hard["episodes"]] == list(HARD_ENV_IDS.values())
    assert "success_vs_difficulty" not in standard
    out = capsys.readouterr().out
    assert "standard suites:" in out and "hard suites:" in out


def test_an_unknown_tier_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match=r"tier: expected one of \['standard', 'hard', 'all'\], "
                                         r"got 'easy'"):
        compare_command(tier="easy")
    assert main(["compare", "--tier", "easy"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("iapf-nav compare: error: argument --tier: invalid choice: 'easy'")


def test_the_hard_tier_without_pyrvo_fails_before_any_episode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = importlib.util.find_spec

    def no_pyrvo(name: str, *args: object, **kwargs: object) -> object:
        return None if name == "pyrvo" else real(name, *args, **kwargs)  # type: ignore[arg-type]

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("an episode started before the error was reported")

    monkeypatch.setattr(importlib.util, "find_spec", no_pyrvo)
    monkeypatch.setattr(gym, "make", refuse)
    status = main(["compare", "--tier", "hard", "--out", str(tmp_path / "out"),
                   "--policy", "apf", "--workers", "1", "--no-progress"])
    stderr = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert stderr == ["iapf-nav compare: error: IAPF-Nav-Crowd-v0 (the hard tier) needs pyrvo: "
                      "pip install 'iapf-gym[crowd]'"]
    assert not (tmp_path / "out").exists()
