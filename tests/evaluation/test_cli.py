"""``iapf-nav`` from the command line: outputs, and clear errors before any episode runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from agents.cli import main
from agents.evaluation import compare
from iapf_gym.scenario import Obstacle, Scenario


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def test_evaluate_writes_records(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "records.json"
    status, stdout, _ = run(
        ["evaluate", "--policy", "astar", "--scenario", "paper", "--episodes", "2",
         "--seed", "7", "--workers", "1", "--json", str(out), "--no-progress"], capsys)
    assert status == 0
    assert "success % [95% CI]" in stdout
    records = json.loads(out.read_text())["episodes"]
    assert [(r["policy"], r["scenario"], r["seed"]) for r in records] == [
        ("astar", "paper", 7), ("astar", "paper", 8)]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--policy", "dqn", "--scenario", "paper"],
         "iapf-nav evaluate: error: expected a policy in"),
        (["evaluate", "--policy", "apf", "--scenario", "nowhere.json"],
         "iapf-nav evaluate: error: scenario file not found: nowhere.json"),
        (["evaluate", "--policy", "apf", "--scenario", "labyrinth"],
         "iapf-nav evaluate: error: expected a registered env id"),
        (["evaluate", "--policy", "ppo:missing.zip", "--scenario", "paper"],
         "iapf-nav evaluate: error: expected a trained model file"),
        (["evaluate", "--policy", "apf", "--scenario", "paper", "--episodes", "0"],
         "iapf-nav evaluate: error: argument --episodes: expected an integer >= 1, got 0"),
        (["render", "--policy", "apf", "--out", "picture.bmp"],
         "iapf-nav render: error: expected an output ending in .png, .gif, .mp4"),
        (["render", "--policy", "potential-field", "--out", "picture.png"],
         "iapf-nav render: error: expected a policy in"),
        (["compare", "--policy", "dqn", "--out", "unused"],
         "iapf-nav compare: error: expected a policy in"),
    ],
)
def test_errors_exit_non_zero_with_a_clear_message(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    status, _, stderr = run(argv, capsys)
    assert status == 2
    assert message in stderr
    assert "Traceback" not in stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{broken", "malformed JSON"),
        ('{"name": "x"}', "missing required key(s)"),
        (json.dumps({"name": "x", "size": [10, 10], "robot_radius": 0.2, "start": [1, 1],
                     "goal": [9, 9], "obstacles": [{"center": [1, 1], "radius": 0.5}]}),
         "start: expected a point clear of every obstacle"),
        (json.dumps({"name": "x", "size": [10, 10], "robot_radius": 0.2, "start": [1, 1],
                     "goal": [9, 9], "obstacles": [], "colour": "red"}),
         "unknown key(s) ['colour']"),
    ],
)
def test_malformed_scenario_files(
    tmp_path: Path, text: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "scenario.json"
    path.write_text(text)
    status, _, stderr = run(["evaluate", "--policy", "apf", "--scenario", str(path)], capsys)
    assert status == 2
    assert message in stderr
    assert str(path) in stderr


def test_render_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = Scenario(name="room", size=(8.0, 6.0), robot_radius=0.2, start=(1.0, 3.0),
                        goal=(7.0, 3.0), obstacles=(Obstacle((4.0, 3.3), 0.6),))
    scenario.save(tmp_path / "room.json")
    out = tmp_path / "episode.png"
    status, stdout, _ = run(["render", "--policy", "iapf", "--scenario",
                             str(tmp_path / "room.json"), "--out", str(out), "--potential"],
                            capsys)
    assert status == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {out}" in stdout


def no_episodes(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any episode that starts (every env goes through gym.make) fail the test."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("an episode started before the error was reported")

    monkeypatch.setattr(gym, "make", refuse)


def assert_one_line_error(status: int, stderr: str, command: str, message: str) -> None:
    assert status == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"iapf-nav {command}: error: ")
    assert message in lines[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--policy", "apf", "--scenario", "paper", "--seed", "-5"],
         "argument --seed: expected an integer >= 0, got -5"),
        (["evaluate", "--policy", "apf", "--scenario", "paper", "--seed", "1.5"],
         "argument --seed: expected an integer, got '1.5'"),
        (["evaluate", "--policy", "apf", "--scenario", "paper", "--workers", "0"],
         "argument --workers: expected an integer >= 1, got 0"),
        (["compare", "--seed", "-1"], "argument --seed: expected an integer >= 0, got -1"),
        (["compare", "--episodes", "-3"], "argument --episodes: expected an integer >= 1"),
        (["compare", "--workers", "0"], "argument --workers: expected an integer >= 1"),
        (["compare", "--models", "nowhere"],
         "argument --models: expected a folder, got no folder at 'nowhere'"),
        (["compare", "--models", "pyproject.toml"],
         "argument --models: expected a folder, got a file at 'pyproject.toml'"),
        (["compare", "--models", "models", "--no-learned"],
         "argument --no-learned: not allowed with argument --models"),
        (["compare", "--policy", "apf", "--no-learned"],
         "argument --no-learned: not allowed with argument --policy"),
        (["render", "--policy", "apf", "--out", "x.png", "--seed", "-5"],
         "argument --seed: expected an integer >= 0, got -5"),
        (["demo", "--seed", "-2"], "argument --seed: expected an integer >= 0, got -2"),
        (["train", "--seed", "-1"], "argument --seed: expected an integer >= 0, got -1"),
        (["train", "--timesteps", "0"], "argument --timesteps: expected an integer >= 1"),
        (["train", "--n-envs", "0"], "argument --n-envs: expected an integer >= 1"),
        (["train", "--max-wall-s", "-1"], "argument --max-wall-s: expected a finite number > 0"),
        (["train", "--max-wall-s", "nan"], "argument --max-wall-s: expected a finite number > 0"),
        (["bench", "env", "--steps", "0"], "argument --steps: expected an integer >= 1"),
        (["bench", "env", "--repeats", "-1"], "argument --repeats: expected an integer >= 1"),
        (["bench", "train", "--timesteps", "0"],
         "argument --timesteps: expected an integer >= 1"),
        (["evaluate", "--scenario", "paper"], "the following arguments are required: --policy"),
    ],
)
def test_bad_numbers_are_one_line_errors(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    no_episodes(monkeypatch)
    status, _, stderr = run(argv, capsys)
    assert_one_line_error(status, stderr, argv[0], message)


def test_negative_seed_from_the_console_script_is_one_line() -> None:
    # The report, as a user runs it: a gymnasium traceback before.
    done = subprocess.run(
        [sys.executable, "-m", "agents.cli", "evaluate", "--policy", "apf", "--scenario",
         "paper", "--seed", "-5", "--episodes", "1", "--workers", "1", "--no-progress"],
        capture_output=True, text=True, timeout=120,
    )
    assert_one_line_error(done.returncode, done.stderr, "evaluate",
                          "argument --seed: expected an integer >= 0, got -5")


def output_cases(tmp_path: Path) -> dict[str, Path]:
    """Output paths that cannot be written, as root too: a folder, paths under a regular file,
    and a folder the kernel refuses files in."""
    regular = tmp_path / "regular-file"
    regular.write_text("not a folder")
    folder = tmp_path / "a-folder.json"
    folder.mkdir()
    return {"folder": folder, "under a file": regular / "records.json",
            "deep under a file": regular / "sub" / "records.json",
            "unwritable": Path("/sys/iapf-gym-test/records.json")}


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("folder", "expected a file path, got"),
        ("under a file", "which is a file, not a folder"),
        ("deep under a file", "which is a file, not a folder"),
        ("unwritable", "expected a writable folder for"),
    ],
)
def test_evaluate_refuses_a_bad_json_path_before_any_episode(
    case: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = output_cases(tmp_path)[case]
    no_episodes(monkeypatch)
    status, _, stderr = run(
        ["evaluate", "--policy", "astar", "--scenario", "paper", "--episodes", "3",
         "--workers", "1", "--json", str(out), "--no-progress"], capsys)
    assert_one_line_error(status, stderr, "evaluate", message)
    assert "error: --json: expected " in stderr


@pytest.mark.parametrize(
    ("case", "name", "message"),
    [
        ("folder", None, "expected a file path, got"),
        ("under a file", "episode.png", "which is a file, not a folder"),
        ("unwritable", "episode.gif", "expected a writable folder for"),
    ],
)
def test_render_refuses_a_bad_out_before_the_episode(
    case: str, name: str | None, message: str, tmp_path: Path,
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = output_cases(tmp_path)[case]
    if name is not None:
        out = out.parent / name
    else:
        out = tmp_path / "folder.png"
        out.mkdir()
    no_episodes(monkeypatch)
    status, _, stderr = run(["render", "--policy", "iapf", "--out", str(out)], capsys)
    assert_one_line_error(status, stderr, "render", message)
    assert "error: --out: expected " in stderr


@pytest.mark.parametrize(
    ("command", "case", "message"),
    [
        ("compare", "deep under a file", "which is a file, not a folder"),
        ("compare", "unwritable", "expected a writable folder for"),
        ("demo", "deep under a file", "which is a file, not a folder"),
    ],
)
def test_folders_are_refused_before_any_episode(
    command: str, case: str, message: str, tmp_path: Path,
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = output_cases(tmp_path)[case].parent
    no_episodes(monkeypatch)
    extra = ["--policy", "apf", "--workers", "1", "--no-progress"] if command == "compare" else []
    status, _, stderr = run([command, "--out", str(out), *extra], capsys)
    assert_one_line_error(status, stderr, command, message)
    assert "error: --out: expected " in stderr


def test_compare_refuses_a_file_as_its_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
) -> None:
    regular = tmp_path / "results"
    regular.write_text("a file")
    no_episodes(monkeypatch)
    status, _, stderr = run(["compare", "--out", str(regular), "--policy", "apf",
                             "--workers", "1"], capsys)
    assert_one_line_error(status, stderr, "compare", "--out: expected a folder, got")


@pytest.fixture
def corrupt_model(tmp_path: Path) -> Path:
    """A zip that is no stable-baselines3 model."""
    import zipfile

    path = tmp_path / "corrupt.zip"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", "not a model")
    return path


def test_a_corrupt_model_beside_other_policies_fails_first(
    corrupt_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    no_episodes(monkeypatch)
    out = tmp_path / "records.json"
    status, _, stderr = run(
        ["evaluate", "--policy", "apf", "--policy", "iapf", "--policy", f"ppo:{corrupt_model}",
         "--scenario", "paper", "--episodes", "2", "--workers", "1", "--json", str(out),
         "--no-progress"], capsys)
    assert_one_line_error(status, stderr, "evaluate",
                          f"expected a stable-baselines3 PPO model at {corrupt_model}")
    assert not out.exists()


def test_compare_with_a_corrupt_model_writes_nothing(
    corrupt_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    no_episodes(monkeypatch)
    out = tmp_path / "results"
    status, _, stderr = run(["compare", "--out", str(out), "--policy", "apf", "--policy",
                             f"ppo:{corrupt_model}", "--workers", "1", "--no-progress"], capsys)
    assert_one_line_error(status, stderr, "compare", "expected a stable-baselines3 PPO model")
    assert not out.exists() or list(out.iterdir()) == []


def test_compare_passes_the_models_folder_on(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[tuple[object, object]] = []

    def record(*args: object, **kwargs: object) -> int:
        seen.append((args[5], kwargs["models"]))  # the --policy list, the models folder
        return 0

    monkeypatch.setattr(compare, "compare_command", record)
    for extra in ([], ["--models", str(tmp_path)], ["--no-learned"],
                  ["--policy", "apf", "--policy", "iapf"]):
        assert main(["compare", *extra]) == 0
    assert seen == [(None, Path("models")), (None, tmp_path), (None, None),
                    (["apf", "iapf"], Path("models"))]


def test_compare_with_an_unloadable_shipped_model_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
) -> None:
    import zipfile

    no_episodes(monkeypatch)
    models = tmp_path / "models"
    models.mkdir()
    with zipfile.ZipFile(models / "guided.zip", "w") as archive:
        archive.writestr("iapf_guided.json", "{}")  # guided by its members, no model in it
    out = tmp_path / "results"
    status, _, stderr = run(["compare", "--out", str(out), "--models", str(models),
                             "--workers", "1", "--no-progress"], capsys)
    assert_one_line_error(status, stderr, "compare", str(models / "guided.zip"))
    assert not out.exists() or list(out.iterdir()) == []


def test_compare_writes_nothing_when_the_benchmark_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Figure 3 is done when the benchmark fails: no figure3.* may be left alone in the folder.
    from matplotlib.figure import Figure

    monkeypatch.setattr(compare, "compute_figure3", lambda **_: compare.Figure3Run(
        compare.FIGURE3, Figure(), []))

    def failing_benchmark(*args: object, **kwargs: object) -> None:
        raise ValueError("expected the benchmark to run, got a failure in an episode")

    monkeypatch.setattr(compare, "run_benchmark", failing_benchmark)
    out = tmp_path / "results"
    status, _, stderr = run(["compare", "--out", str(out), "--policy", "apf", "--workers", "1",
                             "--no-progress"], capsys)
    assert_one_line_error(status, stderr, "compare", "got a failure in an episode")
    assert list(out.iterdir()) == []


def test_a_failed_write_keeps_the_old_json_and_leaves_no_temporary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = tmp_path / "records.json"
    out.write_text('{"old": true}\n')
    from agents.evaluation import outputs

    real_replace = outputs.os.replace

    def full_disk(source: str, target: str) -> None:
        raise OSError(28, "No space left on device", str(target))

    monkeypatch.setattr(outputs.os, "replace", full_disk)
    status, _, stderr = run(
        ["evaluate", "--policy", "astar", "--scenario", "paper", "--episodes", "1",
         "--workers", "1", "--json", str(out), "--no-progress"], capsys)
    monkeypatch.setattr(outputs.os, "replace", real_replace)
    assert status == 1
    assert stderr.strip().splitlines() == [
        f"iapf-nav evaluate: error: No space left on device ({out})"]
    assert out.read_text() == '{"old": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["records.json"]


# -- issue 17: no input can take the machine --------------------------------------------------
def test_evaluate_refuses_more_episodes_than_the_limit_before_building_any(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """``--episodes 100000000000`` built the whole task list first (2.7 GB, then MemoryError)."""
    from agents.evaluation import harness

    built: list[object] = []
    monkeypatch.setattr(harness, "EpisodeTask", lambda *args: built.append(args))
    status, stdout, stderr = run(["evaluate", "--policy", "apf", "--policy", "iapf", "--scenario",
                                  "paper", "--episodes", "100000000000", "--no-progress"], capsys)
    assert status == 2 and stdout == "" and built == []
    assert stderr == ("iapf-nav evaluate: error: expected at most MAX_EPISODES=100,000 episodes "
                      "in all (policies x suites x episodes), got 2 x 1 x 100,000,000,000 = "
                      "200,000,000,000\n")
    status, _, stderr = run(["evaluate", "--policy", "apf", "--policy", "iapf", "--scenario",
                             "paper", "--episodes", "50001", "--no-progress"], capsys)
    assert status == 2 and "MAX_EPISODES=100,000" in stderr and built == []


def test_evaluate_caps_local_workers_at_the_cores_with_one_warning(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """``--workers 1000`` started one interpreter per task; now at most one per core, said in one
    line. The Ray backend's count is left alone."""
    from agents.evaluation import harness, parallel

    monkeypatch.setattr(parallel, "available_cores", lambda: 2)
    asked: list[tuple[int | None, str]] = []

    def fake_evaluate(tasks: object, workers: int | None = None, backend: str = "local",
                      progress: bool = True) -> list[object]:
        asked.append((workers, backend))
        return []

    monkeypatch.setattr(harness, "evaluate", fake_evaluate)
    monkeypatch.setattr(harness, "markdown_table", lambda summaries: "")
    status, _, stderr = run(["evaluate", "--policy", "apf", "--scenario", "paper", "--episodes",
                             "24", "--workers", "1000", "--no-progress"], capsys)
    assert status == 0 and asked == [(2, "local")]
    assert stderr == ("warning: 1000 workers asked, 2 cores available: starting 2 (local "
                      "processes are capped at the cores; --backend ray is not)\n")
    status, _, stderr = run(["evaluate", "--policy", "apf", "--scenario", "paper", "--episodes",
                             "2", "--workers", "1000", "--backend", "ray", "--no-progress"],
                            capsys)
    assert status == 0 and asked[-1] == (1000, "ray") and stderr == ""
    status, _, stderr = run(["evaluate", "--policy", "apf", "--scenario", "paper", "--episodes",
                             "2", "--no-progress"], capsys)  # the default: all cores, no warning
    assert status == 0 and asked[-1] == (2, "local") and stderr == ""


def test_parallel_map_never_starts_more_local_workers_than_cores(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from agents.evaluation import parallel

    monkeypatch.setattr(parallel, "available_cores", lambda: 1)
    # capped at 1 core, the jobs run in this process (a lambda could not be pickled to a worker)
    assert parallel.parallel_map(lambda job: job * 2, [1, 2, 3], workers=50,
                                 progress=False) == [2, 4, 6]
