"""``iapf-nav bench env``: the single-env and the vector-env figures are there and consistent."""

from __future__ import annotations

import json
import math

import pytest

from agents.bench.env import bench_env, bench_vector_env
from agents.cli import main


def test_single_env_bench_reports_its_ratio() -> None:
    result = bench_env(steps=200, repeats=1)
    assert result["ratio"] == result["cartpole_steps_per_s"] / result["env_steps_per_s"]


def test_vector_bench_reports_every_kind_at_every_size() -> None:
    result = bench_vector_env(num_envs=(1, 4), steps=200, repeats=2)
    for size in (1, 4):
        for kind in ("native", "sync", "cartpole_vector"):
            rate = result[f"{kind}_{size}_steps_per_s"]
            assert isinstance(rate, float) and math.isfinite(rate) and rate > 0
        native = result[f"native_{size}_steps_per_s"]
        assert result[f"native_{size}_over_cartpole"] == native / result["cartpole_steps_per_s"]
        assert result[f"native_{size}_over_single"] == native / result["single_steps_per_s"]
        assert result[f"native_{size}_over_sync"] == native / result[f"sync_{size}_steps_per_s"]
    with pytest.raises(ValueError, match=r"num_envs"):
        bench_vector_env(num_envs=(0,), steps=10, repeats=1)


def test_cli_bench_env_vector_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "env", "--vector", "--num-envs", "2", "--steps", "50",
                 "--repeats", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["num_envs"] == [2] and result["native_2_steps_per_s"] > 0


def test_noise_bench_reports_ratios_and_its_controls() -> None:
    from agents.bench.env import bench_noise

    result = bench_noise(num_envs=4, steps=200, repeats=1)
    for name in ("none_again", "sensor", "sensor_actuation"):
        assert result[f"{name}_over_none"] == (result[f"{name}_steps_per_s"]
                                               / result["none_steps_per_s"])
    assert 0.0 < result["sensor_call_us"] < 1e5
    assert result["sensor_call_share"] == pytest.approx(
        result["sensor_call_us"] * 1e-6 * result["none_steps_per_s"] / 4)
    with pytest.raises(ValueError, match="positive"):
        bench_noise(num_envs=0)


def test_kinematics_bench_reports_both_robots_and_their_ratio() -> None:
    from agents.bench.env import bench_kinematics

    result = bench_kinematics(num_envs=4, steps=200, repeats=1)
    assert result["diff_over_holonomic"] == (result["diff_steps_per_s"]
                                             / result["holonomic_steps_per_s"])
    assert result["holonomic_steps_per_s"] > 0 and result["diff_steps_per_s"] > 0
    with pytest.raises(ValueError, match="positive"):
        bench_kinematics(repeats=0)
