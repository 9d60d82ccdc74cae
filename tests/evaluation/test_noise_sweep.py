"""The noise sweep: its settings, its tasks, its rates and its plot."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agents.evaluation.noise_sweep import DROPOUTS, RANGE_STDS, main, sweep_settings, sweep_tasks

PNG = b"\x89PNG\r\n\x1a\n"


def test_exact_sensing_is_one_setting_and_each_value_passes_as_sensor_noise() -> None:
    settings = sweep_settings()
    assert settings[0] == ("none", 0.0, "exact")
    assert len(settings) == 1 + (len(RANGE_STDS) - 1) + (len(DROPOUTS) - 1)
    tasks, labels = sweep_tasks(2, ["iapf", "dwa"], ["IAPF-Nav-v0"], seed=10_000)
    assert len(tasks) == len(labels) == 2 * 2 * len(settings)
    for task, (env_id, sweep, value) in zip(tasks, labels, strict=True):
        kwargs = task.suite.make_kwargs()
        assert task.suite.env_id == env_id == "IAPF-Nav-v0"
        if sweep == "none":
            assert "sensor_noise" not in kwargs
        else:
            assert kwargs["sensor_noise"] == {sweep: value}
    # the policies meet the same seeds at every setting
    assert [t.seed for t in tasks[:4]] == [10_000, 10_001, 10_000, 10_001]
    with pytest.raises(ValueError, match="episodes: expected >= 1"):
        sweep_tasks(0)


def test_the_sweep_command_writes_the_plot_and_the_rates(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    assert main(["--episodes", "1", "--policy", "astar", "--scenario", "IAPF-Nav-v0",
                 "--out", str(tmp_path), "--workers", "1", "--no-progress"]) == 0
    assert (tmp_path / "noise-sweep.png").read_bytes()[:8] == PNG
    data = json.loads((tmp_path / "noise-sweep.json").read_text())
    assert len(data["rates"]) == len(sweep_settings())
    assert len(data["episodes"]) == len(data["rates"])
    assert {row["sweep"] for row in data["rates"]} == {"none", "range_std", "dropout"}
    for row in data["rates"]:
        assert row["policy"] == "astar" and row["episodes"] == 1
        assert row["success"]["rate"] + row["collision"]["rate"] <= 1.0
    assert "| IAPF-Nav-v0 | dropout=0.2 | astar |" in capsys.readouterr().out
