"""The evaluation harness: record schema, summaries, scenario sources, workers, backends."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import zipfile
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import iapf_gym
from agents.evaluation import harness
from agents.evaluation.harness import (
    RECORD_KEYS,
    SCRIPTED_POLICIES,
    EpisodeRecord,
    EpisodeResult,
    EpisodeTask,
    Suite,
    check_policy_spec,
    evaluate,
    evaluate_command,
    make_policy,
    make_tasks,
    markdown_table,
    resolve_suite,
    run_episode,
    scenario_difficulty,
    summarize,
)
from agents.evaluation.reference import reference_path
from iapf_gym.scenario import Obstacle, Scenario

RECORD_TYPES = {
    "policy": str, "scenario": str, "seed": int, "success": bool, "collision": bool,
    "timeout": bool, "steps": int, "path_length": float, "reference_length": float,
    "time_s": float, "min_clearance": float, "compute_ms_per_step": float, "difficulty": dict,
    "barn_score": float,
}
DIFFICULTY_KEYS = {
    "straight_line", "shortest_path", "tortuosity", "narrowest_passage", "obstacle_count",
    "obstacle_density", "known_shortest_path", "unknown_blocked_share", "mover_count",
    "mover_density", "mover_speed_mean", "mover_speed_max",
}
SUMMARY_KEYS = {
    "policy", "scenario", "episodes", "success", "collision", "timeout", "path_length",
    "path_ratio", "time_to_goal_s", "smoothness", "min_clearance", "min_clearance_worst",
    "compute_ms_per_step", "barn_score", "social",
}


def small_scenario(name: str = "corridor") -> Scenario:
    """A 10 x 6 m room with two obstacles between start and goal (a short episode)."""
    return Scenario(
        name=name, size=(10.0, 6.0), robot_radius=0.2, start=(1.0, 3.0), goal=(9.0, 3.0),
        obstacles=(Obstacle((5.0, 3.2), 0.5), Obstacle((7.0, 2.0), 0.5, known=False)),
    )


def without_timing(record: EpisodeRecord) -> EpisodeRecord:
    return dataclasses.replace(record, compute_ms_per_step=0.0)


def strict_json(path: Path) -> dict:
    def reject(constant: str) -> None:
        raise ValueError(f"expected strict JSON, got {constant}")

    return json.loads(path.read_text(), parse_constant=reject)


def test_json_schema(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.json"
    evaluate_command(["iapf", "apf"], ["IAPF-Nav-v0"], episodes=2, seed=5, workers=1,
                     json_path=str(out), progress=False)
    data = strict_json(out)
    assert set(data) == {"config", "episodes", "summary"}
    assert len(data["episodes"]) == 4
    for record in data["episodes"]:
        assert tuple(record) == RECORD_KEYS
        for key, kind in RECORD_TYPES.items():
            assert isinstance(record[key], kind), key
        assert record["success"] + record["collision"] + record["timeout"] == 1
        assert record["time_s"] == pytest.approx(record["steps"] * 0.1)
        assert record["reference_length"] > 0
        assert set(record["difficulty"]) == DIFFICULTY_KEYS
        assert record["difficulty"]["tortuosity"] >= 1.0
        assert record["social"] is None  # the paper's map has no movers
        assert 0.0 <= record["barn_score"] <= 0.5
    # in task order, though they ran grouped by scenario (seed 5 for both, then seed 6)
    assert [r["seed"] for r in data["episodes"]] == [5, 6, 5, 6]
    assert [r["policy"] for r in data["episodes"]] == ["iapf", "iapf", "apf", "apf"]
    # the same scenario, the same difficulty, whichever policy ran it
    assert data["episodes"][0]["difficulty"] == data["episodes"][2]["difficulty"]
    assert data["episodes"][0]["difficulty"] != data["episodes"][1]["difficulty"]
    assert {(s["policy"], s["scenario"]) for s in data["summary"]} == {
        ("iapf", "paper"), ("apf", "paper")}
    for summary in data["summary"]:
        assert set(summary) == SUMMARY_KEYS
        assert set(summary["success"]) == {"rate", "low", "high", "count"}
    assert "| paper    | iapf" in capsys.readouterr().out


def test_scenario_json_files_and_folders(tmp_path: Path) -> None:
    folder = tmp_path / "maps"
    folder.mkdir()
    small_scenario("b-room").save(folder / "b.json")
    small_scenario("a-room").save(folder / "a.json")
    suites = resolve_suite(str(folder))
    assert [s.label for s in suites] == [str(folder / "a.json"), str(folder / "b.json")]
    results = evaluate(make_tasks(["astar"], suites[:1], episodes=2, seed=3), workers=1,
                       progress=False)
    assert [(r.record.scenario, r.record.seed) for r in results] == [("a-room", 3), ("a-room", 4)]
    # A pinned scenario does not depend on the seed.
    assert without_timing(dataclasses.replace(results[0].record, seed=0)) == without_timing(
        dataclasses.replace(results[1].record, seed=0))
    # The exact shortest path: around the known disk's top, as the reference computes it.
    assert results[0].record.reference_length == pytest.approx(8.0, abs=0.3)


def test_astar_collides_with_the_unknown_obstacle_and_clearance_says_so() -> None:
    scenario = small_scenario()
    suite = resolve_suite_from(scenario)
    result = run_episode(EpisodeTask("astar", suite, 0, keep_trajectory=True))
    record = result.record
    assert record.collision
    assert record.min_clearance <= 0.0
    assert result.positions is not None and len(result.positions) == record.steps + 1
    assert result.plans and result.plans[0].shape[1] == 2


def test_a_head_on_collision_with_a_moving_obstacle_is_measured_where_it_happened() -> None:
    """The world stops sub-stepping at a contact, so on that step the moving obstacle is short
    of where ``t * velocity`` puts it: the clearance must use where it really is."""
    scenario = Scenario(name="head-on", size=(10.0, 8.0), robot_radius=0.2, start=(1.0, 4.0),
                        goal=(9.0, 4.0), obstacles=(
                            Obstacle(center=(6.0, 4.0), radius=0.5, velocity=(-0.5, 0.0)),))
    record = run_episode(EpisodeTask("astar", resolve_suite_from(scenario), 0)).record
    assert record.collision
    assert -0.01 < record.min_clearance <= 0.0  # the world's overlap bound, seen by the metric


def resolve_suite_from(scenario: Scenario) -> Suite:
    return Suite(label=scenario.name, env_id="IAPF-Nav-v0", scenario_json=scenario.to_json())


def test_workers_do_not_change_the_records() -> None:
    suites = resolve_suite("IAPF-Nav-v0") + resolve_suite("IAPF-Nav-Dynamic-v0")
    tasks = make_tasks(["iapf", "apf"], suites, episodes=2, seed=11)
    alone = evaluate(tasks, workers=1, progress=False)
    shared = evaluate(tasks, workers=2, progress=False)
    assert [without_timing(r.record) for r in alone] == [without_timing(r.record) for r in shared]
    assert [r.smoothness for r in alone] == [r.smoothness for r in shared]


@pytest.mark.slow
def test_ray_backend_gives_the_same_records() -> None:
    import ray

    tasks = make_tasks(["iapf"], resolve_suite("IAPF-Nav-v0"), episodes=3, seed=2)
    local = evaluate(tasks, workers=1, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = evaluate(tasks, workers=2, backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert [without_timing(r.record) for r in local] == [without_timing(r.record) for r in remote]


def fake(policy: str, success: bool, collision: bool, path: float, reference: float,
         clearance: float, smooth: float = 0.5, final: float = 0.2) -> EpisodeResult:
    record = EpisodeRecord(policy, "paper", 0, success, collision, not (success or collision),
                           100, path, reference, 10.0, clearance, 0.25, {})
    return EpisodeResult(record, smooth, final)


def test_summary_arithmetic() -> None:
    results = [
        fake("x", True, False, 10.0, 9.8, 0.3, smooth=0.2, final=0.2),
        fake("x", True, False, 12.0, 11.8, 0.1, smooth=0.4, final=0.0),
        fake("x", False, True, 3.0, 9.0, -0.01),
        fake("x", False, False, 50.0, 9.0, 0.2),
    ]
    (summary,) = summarize(results)
    assert summary.episodes == 4
    assert summary.success.rate == 0.5
    assert summary.collision.rate == 0.25
    assert summary.timeout.rate == 0.25
    assert summary.success.low == pytest.approx(0.1500, abs=1e-4)  # Wilson 2 / 4
    assert summary.path_length == pytest.approx(11.0)
    assert summary.path_ratio == pytest.approx(0.5 * (10.2 / 9.8 + 12.0 / 11.8))
    assert summary.smoothness == pytest.approx(0.3)
    assert summary.min_clearance == pytest.approx((0.3 + 0.1 - 0.01 + 0.2) / 4)
    assert summary.min_clearance_worst == pytest.approx(-0.01)
    table = markdown_table([summary])
    assert "50.0 [15.0, 85.0]" in table


def test_summary_without_successes_has_no_path_statistics() -> None:
    (summary,) = summarize([fake("x", False, False, 50.0, 9.0, 0.2)])
    assert math.isnan(summary.path_length) and math.isnan(summary.path_ratio)
    assert summary.to_dict()["path_length"] is None
    assert "| -" in markdown_table([summary])


def test_records_round_trip_and_unreachable_reference_is_null() -> None:
    unreachable = {"tortuosity": None, "straight_line": 4.0, "obstacle_count": 3}
    record = EpisodeRecord("iapf", "x", 1, False, False, True, 5, 1.0, math.inf, 0.5, 0.3, 0.1,
                           unreachable)
    data = record.to_dict()
    assert data["reference_length"] is None
    assert data["difficulty"] == unreachable  # its None stays None ("no path")
    assert json.loads(json.dumps(data, allow_nan=False)) == data
    assert EpisodeRecord.from_dict(data) == record
    with pytest.raises(ValueError, match="expected record keys"):
        EpisodeRecord.from_dict({**data, "extra": 1})
    with pytest.raises(ValueError, match="difficulty: expected a dict, got list"):
        EpisodeRecord.from_dict({**data, "difficulty": [1.0]})
    infinite = dataclasses.replace(record, difficulty={"shortest_path": math.inf})
    assert infinite.to_dict()["difficulty"] == {"shortest_path": None}


@pytest.mark.parametrize("source", ["IAPF-Nav-Trap-v0", "IAPF-Nav-Dynamic-v0", "pinned"])
def test_records_carry_the_difficulty_of_their_scenario(source: str) -> None:
    (suite,) = ([resolve_suite_from(small_scenario())] if source == "pinned"
                else resolve_suite(source))
    result = run_episode(EpisodeTask("astar", suite, 4, keep_trajectory=True))
    assert result.scenario is not None
    scenario = result.scenario
    static = scenario.obstacle_array(moving=False)
    known = scenario.obstacle_array(known=True, moving=False)
    exact = reference_path(scenario.start, scenario.goal, static, scenario.robot_radius,
                           scenario.size).points
    known_exact = reference_path(scenario.start, scenario.goal, known, scenario.robot_radius,
                                 scenario.size).points
    # the environment's metrics, fed the exact shortest paths of agents.evaluation.reference
    assert result.record.difficulty == iapf_gym.difficulty(
        scenario, shortest_path=exact, known_shortest_path=known_exact)
    assert set(result.record.difficulty) == DIFFICULTY_KEYS
    # and within the grid search's stated accuracy of what the environment finds alone
    on_grid = iapf_gym.difficulty(scenario)
    assert on_grid["shortest_path"] == pytest.approx(
        result.record.difficulty["shortest_path"], rel=0.03)
    assert on_grid["shortest_path"] >= result.record.difficulty["shortest_path"] - 1e-9


def test_difficulty_is_computed_once_per_scenario(monkeypatch: pytest.MonkeyPatch) -> None:
    computed: list[str] = []
    real = iapf_gym.difficulty

    def counting(scenario: Scenario, **paths: object) -> dict:
        computed.append(scenario.name)
        return real(scenario, **paths)

    monkeypatch.setattr(iapf_gym, "difficulty", counting)
    monkeypatch.setattr(harness, "_DIFFICULTY_CACHE", OrderedDict())
    tasks = make_tasks(["apf", "astar", "iapf"], resolve_suite("IAPF-Nav-v0"), episodes=2,
                       seed=7)
    results = evaluate(tasks, workers=1, progress=False)
    assert computed == ["paper", "paper"]  # two seeds, two scenarios; three policies each
    by_seed = {r.record.seed: r.record.difficulty for r in results if r.record.policy == "apf"}
    assert all(r.record.difficulty == by_seed[r.record.seed] for r in results)


def test_the_difficulty_cache_is_bounded_and_hands_out_copies(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(harness, "_DIFFICULTY_CACHE", OrderedDict())
    monkeypatch.setattr(harness, "DIFFICULTY_CACHE_SIZE", 2)
    first, second, third = (small_scenario(name) for name in ("a", "b", "c"))
    value = scenario_difficulty(first)
    expected = dict(value)
    value["tortuosity"] = -1.0  # the caller's copy: the cache is untouched
    assert scenario_difficulty(first) == expected
    scenario_difficulty(second)
    scenario_difficulty(first)  # used last: "b" is now the least recently used
    scenario_difficulty(third)
    assert [Scenario.from_json(key).name for key in harness._DIFFICULTY_CACHE] == ["a", "c"]


@pytest.mark.parametrize(
    ("spec", "error", "message"),
    [
        ("dqn", ValueError,
         r"expected a policy in \['apf', 'astar', 'iapf', 'apf-rw', 'dwa', 'pursuit', "
         r"'pursuit-shield'\] or ppo:PATH"),
        ("ppo:", ValueError, "expected a policy in"),
        ("ppo:/no/such/model.zip", FileNotFoundError, "expected a trained model file"),
    ],
)
def test_bad_policy_specs(spec: str, error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=message):
        make_tasks([spec], resolve_suite("paper"), episodes=1)
    with pytest.raises(error, match=message):
        make_policy(spec)


def test_pursuit_specs_run_the_pursuit_with_and_without_the_shield() -> None:
    from agents.planners.pursuit import PursuitPolicy

    for spec, shielded in (("pursuit", False), ("pursuit-shield", True)):
        assert spec in SCRIPTED_POLICIES
        check_policy_spec(spec)
        policy = make_policy(spec)
        assert isinstance(policy, PursuitPolicy) and (policy.shield is not None) == shielded
    tasks = make_tasks(["pursuit", "pursuit-shield"], [resolve_suite_from(small_scenario())],
                       episodes=1)
    bare, shielded_result = (result.record for result in evaluate(tasks, workers=1,
                                                                   progress=False))
    assert (bare.policy, shielded_result.policy) == ("pursuit", "pursuit-shield")
    assert bare.steps > 0 and shielded_result.steps > 0
    assert not shielded_result.collision and shielded_result.min_clearance >= 0.0


@pytest.mark.parametrize(
    ("source", "error", "message"),
    [
        ("no-such-suite", ValueError, "expected a registered env id"),
        ("missing.json", FileNotFoundError, "scenario file not found"),
        ("some/dir/missing", FileNotFoundError, "scenario file not found"),
    ],
)
def test_bad_scenario_sources(source: str, error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=message):
        resolve_suite(source)


def test_malformed_scenario_file_names_the_field(tmp_path: Path) -> None:
    data = small_scenario().to_dict()
    data["obstacles"][0]["radius"] = -1.0
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"obstacles\[0\]\.radius"):
        resolve_suite(str(path))
    path.write_text("{not json")
    with pytest.raises(ValueError, match="malformed JSON"):
        resolve_suite(str(path))


def test_episode_count_is_validated() -> None:
    with pytest.raises(ValueError, match="expected episodes >= 1, got 0"):
        make_tasks(["apf"], resolve_suite("paper"), episodes=0)
    with pytest.raises(ValueError, match="expected workers >= 1, got 0"):
        evaluate(make_tasks(["apf"], resolve_suite("paper"), episodes=1), workers=0)


@pytest.mark.parametrize("seed", [-5, 1.5, True, "3"])
def test_seeds_are_validated_before_any_episode(seed: object) -> None:
    # A negative seed used to reach env.reset in a worker: a gymnasium traceback.
    with pytest.raises(ValueError, match="seed: expected an integer >= 0, got"):
        make_tasks(["apf"], resolve_suite("paper"), episodes=1, seed=seed)  # type: ignore[arg-type]


def test_evaluate_command_checks_workers_and_json_before_running(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="expected workers >= 1, got 0"):
        evaluate_command(["apf"], ["paper"], 1, workers=0, json_path=str(tmp_path / "r.json"))
    with pytest.raises(ValueError, match="--json: expected a file path, got"):
        evaluate_command(["apf"], ["paper"], 1, workers=1, json_path=str(tmp_path))


@pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None,
                    reason="stable-baselines3 is not installed")
def test_ppo_policy_runs_through_the_same_harness(tmp_path: Path) -> None:
    import gymnasium as gym
    from stable_baselines3 import PPO

    env = gym.make("IAPF-Nav-v0")
    model_path = tmp_path / "ppo.zip"
    PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu").save(model_path)
    env.close()
    scenario = small_scenario()
    task = EpisodeTask(f"ppo:{model_path}", resolve_suite_from(scenario), 0)
    first, second = run_episode(task), run_episode(task)
    assert first.record.policy == f"ppo:{model_path}"
    assert without_timing(first.record) == without_timing(second.record)  # deterministic
    (tmp_path / "corrupt.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="expected a stable-baselines3 PPO model"):
        make_policy(f"ppo:{tmp_path / 'corrupt.zip'}")


def test_trajectories_are_kept_only_on_request() -> None:
    suite = resolve_suite_from(small_scenario())
    lean = run_episode(EpisodeTask("iapf", suite, 0))
    assert lean.positions is None and lean.scenario is None and lean.plans == ()
    kept = run_episode(EpisodeTask("iapf", suite, 0, keep_trajectory=True))
    assert kept.record.success
    assert isinstance(kept.positions, np.ndarray)
    np.testing.assert_allclose(kept.positions[0], (1.0, 3.0))


def test_model_spec_reads_the_guide_record_and_shipped_models_skip_checkpoints(
        tmp_path: Path) -> None:
    from agents.rl.guided import GUIDE_MEMBER

    plain, guided = tmp_path / "a.zip", tmp_path / "b.zip"
    for path, members in ((plain, ["data"]), (guided, ["data", GUIDE_MEMBER])):
        with zipfile.ZipFile(path, "w") as archive:
            for name in members:
                archive.writestr(name, "{}")
    assert harness.model_spec(plain) == f"ppo:{plain}"
    assert harness.model_spec(guided) == f"ppo-guided:{guided}"
    with pytest.raises(FileNotFoundError, match="expected a trained model file, got no file"):
        harness.model_spec(tmp_path / "missing.zip")
    (tmp_path / "text.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="got a file that is not a zip archive"):
        harness.model_spec(tmp_path / "text.zip")
    (tmp_path / "a_best.zip").write_bytes(b"")
    (tmp_path / "a.md").write_text("record")
    assert harness.shipped_models(tmp_path) == [plain, guided, tmp_path / "text.zip"]
    assert harness.shipped_models(tmp_path / "none") == []


@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """One torch thread: an LSTM step is ~30x slower with two on a busy two-core machine."""
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.skipif(importlib.util.find_spec("sb3_contrib") is None,
                    reason="sb3-contrib is not installed")
def test_rppo_spec_runs_a_recurrent_model_and_refuses_others(tmp_path: Path,
                                                             one_torch_thread: None) -> None:
    import gymnasium as gym
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    from agents.rl.memory import PolicyMeta, write_policy_meta

    env = gym.make("IAPF-Nav-v0")
    recurrent, plain = tmp_path / "rppo.zip", tmp_path / "ppo.zip"
    RecurrentPPO("MlpLstmPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu",
                 policy_kwargs={"lstm_hidden_size": 8}).save(recurrent)
    write_policy_meta(recurrent, PolicyMeta(algo="recurrent_ppo"))
    PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu").save(plain)
    env.close()
    task = EpisodeTask(f"rppo:{recurrent}", resolve_suite_from(small_scenario()), 0)
    first, second = run_episode(task), run_episode(task)
    assert first.record.policy == f"rppo:{recurrent}" and first.record.steps > 0
    assert without_timing(first.record) == without_timing(second.record)  # memory reset
    assert make_policy(f"ppo:{recurrent}").meta.recurrent  # ppo: reads the record too
    with pytest.raises(ValueError, match="expected a recurrent PPO model, got a ppo model"):
        make_tasks([f"rppo:{plain}"], resolve_suite("paper"), episodes=1)
    with pytest.raises(ValueError, match="or ppo:PATH, rppo:PATH or ppo-guided:PATH, got"):
        make_policy("rppo:")
    with pytest.raises(FileNotFoundError, match="expected a trained model file"):
        make_policy(f"rppo:{tmp_path / 'missing.zip'}")


# -- issue 17: the exact reference once per scenario ------------------------------------------
def test_a_pinned_scenarios_reference_is_solved_once_per_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Six episodes of one pinned scenario (two policies, three seeds) solved the exact reference
    seven times; now once (one more for the known map when some obstacles are unknown), with the
    same lengths as solving it every time."""
    from agents.evaluation import harness
    from agents.evaluation.reference import reference_length

    scenario = Scenario.from_dict({
        "name": "pinned", "size": [20.0, 12.0], "robot_radius": 0.2, "start": [2.0, 6.0],
        "goal": [18.0, 6.0], "obstacles": [{"center": [10.0, 6.0], "radius": 1.5},
                                           {"center": [14.0, 8.0], "radius": 0.5,
                                            "known": False}]})
    path = tmp_path / "pinned.json"
    scenario.save(path)
    monkeypatch.setattr(harness, "_REFERENCE_CACHE", type(harness._REFERENCE_CACHE)())
    monkeypatch.setattr(harness, "_DIFFICULTY_CACHE", type(harness._DIFFICULTY_CACHE)())
    solves: list[int] = []
    solve = harness.reference_path

    def counted(*args: object, **kwargs: object) -> object:
        solves.append(len(args[2]))  # type: ignore[arg-type]
        return solve(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(harness, "reference_path", counted)
    tasks = make_tasks(["apf", "astar"], resolve_suite(str(path)), episodes=3)
    results = evaluate(tasks, workers=1, progress=False)
    assert len(results) == 6
    assert sorted(solves) == [1, 2]  # the known map, and every static obstacle: once each
    expected = reference_length(scenario.start, scenario.goal,
                                scenario.obstacle_array(moving=False), 0.2, scenario.size)
    assert {result.record.reference_length for result in results} == {expected}


def test_records_with_movers_carry_the_social_metrics_and_every_record_the_barn_score() -> None:
    from agents.evaluation.social import SOCIAL_KEYS, barn_score, social_metrics

    (suite,) = resolve_suite("IAPF-Nav-Dynamic-v0")
    result = run_episode(EpisodeTask("iapf", suite, 3, keep_trajectory=True))
    record = result.record
    assert record.social is not None and list(record.social) == list(SOCIAL_KEYS)
    assert all(math.isfinite(value) for value in record.social.values())
    # the same numbers from the trajectory and the movers as the metrics module computes them
    # (the movers placed by the scenario's rule: exact but on a collision's last step)
    assert result.positions is not None and result.scenario is not None
    from agents.evaluation.metrics import moving_obstacle_centers

    times = np.arange(len(result.positions)) * 0.1
    radii = [o.radius for o in result.scenario.obstacles if o.moving]
    expected = social_metrics(result.positions, moving_obstacle_centers(result.scenario, times),
                              radii, 0.2, 0.1, result.scenario.goal)
    if not record.collision:
        for key in SOCIAL_KEYS:
            assert record.social[key] == pytest.approx(expected[key], abs=1e-9), key
    assert record.barn_score == pytest.approx(
        barn_score(record.success, record.time_s, record.reference_length, 1.0))
    assert (record.barn_score > 0.0) == record.success
    # the JSON form: a dict of finite numbers, and back
    data = record.to_dict()
    assert json.loads(json.dumps(data, allow_nan=False)) == data
    assert EpisodeRecord.from_dict(data) == record
    # the table of a suite with movers gains the social columns; one without does not
    (summary,) = summarize([result])
    assert summary.social is not None
    assert summary.social["min_distance_worst"] == record.social["min_distance"]
    table = markdown_table([summary])
    assert "discomfort % (< 0.25 m)" in table and "BARN score" in table
    plain = summarize([fake("x", True, False, 10.0, 9.8, 0.3)])
    assert "discomfort" not in markdown_table(plain) and "BARN score" in markdown_table(plain)


def test_records_from_before_the_social_keys_still_read() -> None:
    record = EpisodeRecord("iapf", "x", 1, True, False, False, 5, 1.0, 1.0, 0.5, 0.3, 0.1, {})
    old = {key: value for key, value in record.to_dict().items()
           if key not in ("social", "barn_score")}
    back = EpisodeRecord.from_dict(old)
    assert back.social is None and math.isnan(back.barn_score)
    assert back.to_dict()["barn_score"] is None
    with pytest.raises(ValueError, match="social: expected a dict or null, got list"):
        EpisodeRecord.from_dict({**record.to_dict(), "social": [1.0]})
