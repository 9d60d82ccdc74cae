"""The density and speed sweep: its settings, its rates and its plot."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from agents.evaluation.crowd_sweep import CROSSING_SPEEDS, DENSITY_MOVERS, main, sweep_tasks
from iapf_gym import Scenario

PNG = b"\x89PNG\r\n\x1a\n"


def test_sweep_tasks_pin_one_scenario_per_setting_and_seed() -> None:
    tasks, settings = sweep_tasks(2, ["iapf", "dwa"], seed=10_000)
    assert len(tasks) == 2 * 2 * (len(DENSITY_MOVERS) + len(CROSSING_SPEEDS))
    assert settings["dense_crowd-n80"] == ("density", 80.0)
    assert settings["crossing-v1.5"] == ("speed", 1.5)
    for task in tasks:
        scenario = Scenario.from_json(task.suite.scenario_json)
        movers = [o for o in scenario.obstacles if o.moving]
        sweep, value = settings[scenario.name]
        if sweep == "density":
            assert len(movers) == value
        else:
            assert all(math.isclose(math.hypot(*o.velocity), value) for o in movers)
    # both policies meet the same scenario
    assert tasks[0].suite == tasks[1].suite and tasks[0].policy != tasks[1].policy
    with pytest.raises(ValueError, match="episodes: expected >= 1"):
        sweep_tasks(0)


def test_the_sweep_command_writes_the_plot_and_the_rates(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    assert main(["--episodes", "1", "--policy", "astar", "--out", str(tmp_path),
                 "--workers", "1", "--no-progress"]) == 0
    assert (tmp_path / "crowd-sweep.png").read_bytes()[:8] == PNG
    data = json.loads((tmp_path / "crowd-sweep.json").read_text())
    assert len(data["rates"]) == len(DENSITY_MOVERS) + len(CROSSING_SPEEDS)
    assert len(data["episodes"]) == len(data["rates"])
    for row in data["rates"]:
        assert row["policy"] == "astar" and row["episodes"] == 1
        assert row["success"]["rate"] in (0.0, 1.0)
        assert row["success"]["rate"] + row["collision"]["rate"] <= 1.0
    assert "dense_crowd-n10" in capsys.readouterr().out
