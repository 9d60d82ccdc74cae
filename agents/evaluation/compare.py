"""``iapf-nav compare``: the paper's Figure 3 reproduced, then the benchmark of every policy.

Tiers (``--tier``): ``standard`` (the default, what ``make demo`` runs) is Figure 3 and the
benchmark on the four standard suites; ``hard`` is the benchmark on the hard suites (issue
10's five and issue 21's two crowd suites) with the success-against-difficulty plot; ``all`` is
both. Every table has the BARN score; one with movers in some suite also has the social metrics
(:data:`agents.evaluation.harness.SOCIAL_COLUMNS`).

Figure 3
--------
The paper's section 5: the 25 m x 20 m world with 26 random obstacles of radius 0.5 m, robot
radius 0.2 m, one goal and two start points; traditional APF is trapped in a local minimum from
both starts (panels a, c) and IAPF reaches the goal from both (b, d). The paper does not publish
its map, so the setting is chosen the way it was: a random ``paper`` map on which APF meets a
local minimum from two different starts. :func:`search_figure3` does this, deterministically:

1. for seed = 0, 1, 2, ...: the map and the goal are those of the ``paper`` generator drawn from
   ``numpy.random.default_rng(seed)``;
2. ``candidates`` start points are drawn from ``default_rng([seed, 1])``, uniformly over the
   world, each at least ``START_CLEARANCE`` from every obstacle surface (plus the robot
   radius) and at least 15 m from the goal, as the generator's starts are;
3. APF runs from each start; a start *traps* APF when the episode times out without a collision
   with the robot at least ``TRAP_MIN_GOAL_DISTANCE`` from the goal (a local minimum among the
   obstacles, not the different failure of a goal next to an obstacle);
4. IAPF runs from each trapping start; the first seed with two trapping starts at least
   ``MIN_START_SEPARATION`` apart from which IAPF reaches the goal wins; its two starts are the
   first such pair in draw order.

``iapf-nav compare --search-figure3`` reruns it and prints the setting; the result is fixed
below as :data:`FIGURE3` so that the figure does not depend on a search at every run.

Benchmark
---------
Every policy (:func:`default_policies`: APF, A*, IAPF, DWA, APF-RW, then every learned model
shipped in ``models/``, ``ppo-guided:PATH`` or ``ppo:PATH`` by its zip; ``--models DIR`` picks
another folder, ``--no-learned`` none, ``--policy`` exactly the policies named; Figure 3 is
APF and IAPF only) on the four standard suites (:data:`SUITES`) for ``episodes`` seeds each
(:data:`DEFAULT_EPISODES`), starting at :data:`BENCHMARK_SEED` (seeds that training runs, which
start at 0, are unlikely to have seen), the same seeds for every policy. Written to
``benchmark.md``, ``.csv`` and ``.json``.

The hard tier runs the same policies on the same seeds on the hard suites
(:data:`HARD_SUITES`: clutter, narrow, maze, crowd, large, and issue 21's dense_crowd and
crossing; the crowd and dense_crowd need the ``crowd`` extra), :data:`HARD_DEFAULT_EPISODES`
seeds each by default (as many as the standard tier: a hard episode costs about twice a
standard one, about 9 CPU-minutes in all for the first five suites with the five scripted
policies and one model, more with each further model, so it is not part of ``make demo``),
written to ``benchmark-hard.md``, ``.csv``
and ``.json``, and draws ``success-vs-difficulty.png``: each policy's success rate in
equal-count bins of the difficulty metrics in
:data:`agents.evaluation.stats.DIFFICULTY_AXES` (every record carries its scenario's
``difficulty``); ``benchmark-hard.json`` also holds those bins (``success_vs_difficulty``).

The diff robot
--------------
``kinematics="diff"`` (``--kinematics diff``) runs the same tiers on the differential-drive
robot (:mod:`iapf_gym.kinematics`): the standard tier on :data:`DIFF_SUITES` (the ``-Diff`` ids:
the four standard suites with ``kinematics="diff"``) with Figure 3 from the same two starts on
the diff robot, the hard tier on :data:`HARD_SUITES` with ``kinematics="diff"``; the learned
models are those of ``models/diff/`` (:data:`DIFF_MODELS`) by default, never those of
``models/`` (which the holonomic tier's folder glob does not descend into). Written beside the
holonomic files, never over them: ``<out>/figure3-diff.png`` and everything else in
``<out>/diff/`` (:data:`DIFF_FOLDER`: ``benchmark.*``, ``benchmark-hard.*``, ``figure3.json``,
``success-vs-difficulty.png``). A learned model drives only the robot it was trained on
(:func:`agents.rl.loading.check_env_fits`): each is tried on the tier's first suite before any
episode, so a holonomic model in a diff run (or the reverse) is refused up front.

Outputs
-------
:func:`compare_command` checks the policies (learned models loaded) and the output folder
before the first episode, and writes nothing until every episode of both parts has run; then
each file is written atomically (:mod:`agents.evaluation.outputs`), so a failed run writes no
file (at most it creates the folder). With ``--tier all`` nothing is written until both tiers
have run.
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import io
import json
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluation.harness import (
    SCRIPTED_POLICIES,
    EpisodeResult,
    EpisodeTask,
    Suite,
    evaluate,
    make_tasks,
    markdown_table,
    model_spec,
    resolve_suite,
    shipped_models,
    summarize,
    write_json,
)
from agents.evaluation.outputs import atomic_write, atomic_write_text, check_output_dir
from agents.evaluation.parallel import check_workers
from agents.evaluation.social import SOCIAL_KEYS
from agents.evaluation.stats import DIFFICULTY_AXES, success_by_difficulty
from iapf_gym import DIFF_ENV_IDS, ENV_IDS, GENERATORS, HARD_ENV_IDS
from iapf_gym.env_kwargs import check_env_kwargs, env_kwargs_json
from iapf_gym.scenario import Scenario

__all__ = [
    "BASELINES",
    "BENCHMARK_SEED",
    "DEFAULT_EPISODES",
    "DEFAULT_MODELS",
    "DIFFICULTY_PLOT",
    "DIFF_FOLDER",
    "DIFF_MODELS",
    "DIFF_SUITES",
    "FIGURE3",
    "HARD_DEFAULT_EPISODES",
    "HARD_SUITES",
    "KINEMATICS",
    "SCRIPTED",
    "SUITES",
    "TIERS",
    "Figure3Run",
    "Figure3Setting",
    "compare_command",
    "compute_figure3",
    "default_policies",
    "difficulty_bins",
    "difficulty_figure",
    "figure3_scenarios",
    "paper_map",
    "run_benchmark",
    "run_figure3",
    "search_figure3",
    "write_benchmark",
    "write_difficulty_plot",
    "write_figure3",
]

SUITES = tuple(ENV_IDS)  # IAPF-Nav-v0, -Trap-v0, -Unknown-v0, -Dynamic-v0
HARD_SUITES = tuple(HARD_ENV_IDS)  # Clutter, Narrow, Maze, Crowd, Large, DenseCrowd, Crossing
TIERS = ("standard", "hard", "all")
SCRIPTED = ("apf", "astar", "iapf")  # the paper's planners
BASELINES = ("dwa", "apf-rw")  # the field's baselines (issue 11), where the harness has them
DEFAULT_MODELS = Path("models")  # the shipped learned models (the benchmark runs every one)
DIFF_SUITES = tuple(DIFF_ENV_IDS)  # IAPF-Nav-Diff-v0, -Trap-Diff-v0, -Unknown-, -Dynamic-
DIFF_MODELS = DEFAULT_MODELS / "diff"  # the diff robot's learned models (--kinematics diff)
DIFF_FOLDER = "diff"  # <out>/diff/: the diff robot's files (Figure 3: <out>/figure3-diff.png)
KINEMATICS = ("holonomic", "diff")
BENCHMARK_SEED = 10_000
DEFAULT_EPISODES = 50  # per suite and policy: one batch each (agents.evaluation.batched)
HARD_DEFAULT_EPISODES = 50  # per hard suite and policy: see the module docstring
DIFFICULTY_PLOT = "success-vs-difficulty.png"
DIFFICULTY_BINS = 5  # equal-count bins per difficulty metric
SOCIAL_SUMMARY_KEYS = (*SOCIAL_KEYS, "min_distance_worst")  # Summary.social, CSV order

START_CLEARANCE = 0.5  # [m] gap from a start to every obstacle surface, beyond the robot radius
MIN_START_GOAL_DISTANCE = 15.0  # [m]
TRAP_MIN_GOAL_DISTANCE = 2.0  # [m]
MIN_START_SEPARATION = 5.0  # [m]


@dataclass(frozen=True)
class Figure3Setting:
    """A ``paper`` map (by seed), its goal, and the two start points of Figure 3 [m]."""

    seed: int
    starts: tuple[tuple[float, float], tuple[float, float]]
    goal: tuple[float, float]


#: Found by ``search_figure3()`` (``iapf-nav compare --search-figure3``), see the module docstring.
FIGURE3 = Figure3Setting(
    seed=8,
    starts=((1.899750947999275, 5.833958081659595), (8.873030339056665, 0.9876867353333884)),
    goal=(11.97568459034479, 18.693057764189664),
)


def paper_map(seed: int) -> Scenario:
    """The ``paper`` generator's scenario for ``seed``."""
    return GENERATORS["paper"](np.random.default_rng(seed))


def _with_start(scenario: Scenario, start: Sequence[float], name: str) -> Scenario:
    return dataclasses.replace(scenario, name=name, start=(float(start[0]), float(start[1])))


def figure3_scenarios(setting: Figure3Setting = FIGURE3) -> tuple[Scenario, Scenario]:
    """The two scenarios of Figure 3: the same map and goal, start 1 and start 2."""
    base = dataclasses.replace(paper_map(setting.seed), goal=setting.goal)
    return (
        _with_start(base, setting.starts[0], "figure3-start1"),
        _with_start(base, setting.starts[1], "figure3-start2"),
    )


def _candidate_starts(scenario: Scenario, seed: int, count: int) -> list[tuple[float, float]]:
    rng = np.random.default_rng([seed, 1])
    circles = scenario.obstacle_array()
    margin = scenario.robot_radius + START_CLEARANCE
    width, height = scenario.size
    starts: list[tuple[float, float]] = []
    for _ in range(1000 * count):
        if len(starts) == count:
            break
        point = rng.uniform((margin, margin), (width - margin, height - margin))
        gaps = np.hypot(*(circles[:, :2] - point).T) - circles[:, 2]
        far = math.dist(point, scenario.goal) >= MIN_START_GOAL_DISTANCE
        if far and (len(gaps) == 0 or gaps.min() >= margin):
            starts.append((float(point[0]), float(point[1])))
    return starts


def _pinned(scenario: Scenario) -> Suite:
    return Suite(label=scenario.name, env_id="IAPF-Nav-v0", scenario_json=scenario.to_json())


def search_figure3(
    seeds: Iterable[int] = range(100),
    candidates: int = 12,
    workers: int | None = None,
    progress: bool = True,
) -> Figure3Setting:
    """Find the Figure 3 setting (the procedure of the module docstring).

    :raises RuntimeError: when no seed qualifies.
    """
    for seed in seeds:
        base = paper_map(seed)
        starts = _candidate_starts(base, seed, candidates)
        scenarios = [_with_start(base, start, f"search-{seed}-{i}")
                     for i, start in enumerate(starts)]
        apf = evaluate([EpisodeTask("apf", _pinned(s), 0) for s in scenarios], workers,
                       progress=progress)
        trapped = [
            index for index, result in enumerate(apf)
            if result.record.timeout and result.final_distance >= TRAP_MIN_GOAL_DISTANCE
        ]
        if len(trapped) < 2:
            continue
        iapf = evaluate([EpisodeTask("iapf", _pinned(scenarios[i]), 0) for i in trapped],
                        workers, progress=progress)
        good = [i for i, result in zip(trapped, iapf, strict=True) if result.record.success]
        for first_pos, first in enumerate(good):
            for second in good[first_pos + 1:]:
                if math.dist(starts[first], starts[second]) >= MIN_START_SEPARATION:
                    return Figure3Setting(seed, (starts[first], starts[second]), base.goal)
    raise RuntimeError("expected a seed where APF is trapped from two starts, got none")


@dataclass(frozen=True)
class Figure3Run:
    """Figure 3 computed but not yet written: the drawn figure and the four episodes."""

    setting: Figure3Setting
    figure: Any  # matplotlib Figure
    results: list[EpisodeResult]


def compute_figure3(
    setting: Figure3Setting = FIGURE3, workers: int | None = None, progress: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
) -> Figure3Run:
    """Run APF and IAPF from both starts and draw the four panels; writes nothing.
    ``env_kwargs``: for every env (``--env-kwarg``, checked by the caller)."""
    from agents.evaluation.plotting import Panel, figure3

    first, second = figure3_scenarios(setting)
    tasks = [
        EpisodeTask(policy, _pinned(scenario).with_env_kwargs(env_kwargs), setting.seed,
                    keep_trajectory=True)
        for scenario in (first, second)
        for policy in ("apf", "iapf")
    ]
    results = evaluate(tasks, workers, progress=progress)
    titles = ["APF, start 1", "IAPF, start 1", "APF, start 2", "IAPF, start 2"]
    panels = [
        Panel(title, result.scenario, result.positions, result.plans, _outcome(result))
        for title, result in zip(titles, results, strict=True)
        if result.scenario is not None and result.positions is not None
    ]
    figure = figure3(panels)
    figure.suptitle(
        f"Figure 3 reproduced: paper map seed {setting.seed}, 26 obstacles, robot radius 0.2 m"
    )
    return Figure3Run(setting, figure, results)


def write_figure3(run: Figure3Run, out_dir: Path, png_name: str = "figure3.png",
                  data_dir: Path | None = None) -> list[Path]:
    """``out_dir/<png_name>`` and ``figure3.json`` (the four records; in ``data_dir``, by
    default ``out_dir``), each atomically."""
    png = atomic_write(out_dir / png_name, lambda path: run.figure.savefig(path, dpi=100))
    data = write_json((out_dir if data_dir is None else data_dir) / "figure3.json",
                      run.results, {"setting": dataclasses.asdict(run.setting)})
    return [png, data]


def run_figure3(
    out_dir: Path, setting: Figure3Setting = FIGURE3, workers: int | None = None,
    progress: bool = True,
) -> tuple[Path, list[EpisodeResult]]:
    """Run APF and IAPF from both starts; draw ``out_dir/figure3.png`` and write the four
    episode records to ``out_dir/figure3.json``."""
    check_output_dir(out_dir, "out_dir")
    run = compute_figure3(setting, workers, progress)
    png, _ = write_figure3(run, out_dir)
    return png, run.results


def _outcome(result: EpisodeResult) -> str:
    record = result.record
    if record.success:
        return f"goal in {record.time_s:.1f} s, {record.path_length:.1f} m"
    if record.collision:
        return f"collision after {record.time_s:.1f} s"
    return f"trapped, {result.final_distance:.1f} m from the goal"


def default_policies(models: str | Path | None = DEFAULT_MODELS) -> list[str]:
    """APF, A*, IAPF, DWA and APF-RW (the baselines where the harness registers them), then
    one spec per model zip in the folder ``models``, by file name
    (:func:`~agents.evaluation.harness.shipped_models`: the ``*_best.zip`` checkpoints left
    out), as :func:`~agents.evaluation.harness.model_spec` names it: ``ppo-guided:PATH`` for a
    guided model, else ``ppo:PATH`` (recurrent and frame-stacked models included). A folder
    that does not exist (a checkout without trained models), or ``None``, adds none.

    :raises ValueError: ``models`` is a file, or holds a ``*.zip`` that is not a zip archive.
    """
    policies = [spec for spec in (*SCRIPTED, *BASELINES) if spec in SCRIPTED_POLICIES]
    if models is None:
        return policies
    folder = Path(models)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"models: expected a folder of model zips, got the file {folder}")
    return policies + [model_spec(path) for path in shipped_models(folder)]


def run_benchmark(
    episodes: int = DEFAULT_EPISODES,
    policies: Sequence[str] | None = None,
    suites: Sequence[str] = SUITES,
    seed: int = BENCHMARK_SEED,
    workers: int | None = None,
    backend: str = "local",
    progress: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
) -> list[EpisodeResult]:
    """Every policy on every suite, ``episodes`` seeds each from ``seed``; ``policies``
    defaults to :func:`default_policies` (every model in :data:`DEFAULT_MODELS`);
    ``env_kwargs`` for every env (``--env-kwarg``, checked by the caller)."""
    resolved = [suite for name in suites for suite in resolve_suite(name, env_kwargs)]
    chosen = default_policies() if policies is None else list(policies)
    tasks = make_tasks(chosen, resolved, episodes, seed)
    return evaluate(tasks, workers=workers, backend=backend, progress=progress)


def difficulty_bins(
    results: Sequence[EpisodeResult], bins: int = DIFFICULTY_BINS
) -> dict[str, list[dict[str, Any]]]:
    """Success per policy in equal-count bins of each metric of
    :data:`~agents.evaluation.stats.DIFFICULTY_AXES` (JSON-ready; what the plot draws)."""
    records = [result.record.to_dict() for result in results]
    return {key: [item.to_dict() for item in success_by_difficulty(records, key, bins)]
            for key in DIFFICULTY_AXES}


def difficulty_figure(results: Sequence[EpisodeResult], bins: int = DIFFICULTY_BINS) -> Any:
    """The success-against-difficulty figure of the results
    (:func:`agents.evaluation.plotting.success_vs_difficulty`); writes nothing."""
    from agents.evaluation.plotting import success_vs_difficulty

    return success_vs_difficulty([result.record.to_dict() for result in results], bins=bins)


def write_difficulty_plot(figure: Any, out_dir: Path) -> Path:
    """``out_dir/success-vs-difficulty.png`` (a :func:`difficulty_figure`), atomically."""
    return atomic_write(out_dir / DIFFICULTY_PLOT, lambda path: figure.savefig(path, dpi=100))


def write_benchmark(
    results: Sequence[EpisodeResult], out_dir: Path, config: dict[str, object],
    name: str = "benchmark", extra: dict[str, object] | None = None,
) -> list[Path]:
    """``<name>.md`` (the table), ``<name>.csv`` (its rows, numbers unrounded) and
    ``<name>.json`` (config, summaries, every episode record, and ``extra``), each atomically.

    The table's heading names the suites of ``config["suites"]`` (env ids).
    """
    summaries = summarize(results)
    generators = {**ENV_IDS, **HARD_ENV_IDS, **DIFF_ENV_IDS}
    listed = config.get("suites", SUITES)
    suite_ids = [str(env_id) for env_id in (listed if isinstance(listed, list | tuple)
                                            else SUITES)]
    suites = ", ".join(f"`{generators.get(env_id, env_id)}` = {env_id}" for env_id in suite_ids)
    kind = "Hard benchmark" if name.endswith("-hard") else "Benchmark"
    if config.get("kinematics") == "diff":
        kind += " of the differential-drive robot"
    markdown = atomic_write_text(
        out_dir / f"{name}.md",
        f"{kind}: {config.get('episodes')} episodes per suite and policy, seeds from "
        f"{config.get('seed')} ({suites})"
        + (f", env kwargs `{json.dumps(config['env_kwargs'])}`" if config.get("env_kwargs")
           else "")
        + ". Rates with 95% Wilson intervals; path length, "
        "path / shortest, time to goal and smoothness over successful episodes; clearance "
        "over all episodes (negative: overlap at a collision).\n\n"
        + markdown_table(summaries) + "\n",
    )
    rows = io.StringIO(newline="")
    writer = csv.writer(rows)
    header = ["scenario", "policy", "episodes"]
    for rate in ("success", "collision", "timeout"):
        header += [rate, f"{rate}_low", f"{rate}_high"]
    header += ["path_length", "path_ratio", "time_to_goal_s", "smoothness",
               "min_clearance", "min_clearance_worst", "compute_ms_per_step"]
    # issue 21: every row's BARN score; the social metrics where the suite has movers
    header += ["barn_score", *(f"social_{key}" for key in SOCIAL_SUMMARY_KEYS)]
    writer.writerow(header)
    for s in summaries:
        row: list[object] = [s.scenario, s.policy, s.episodes]
        for rate in (s.success, s.collision, s.timeout):
            row += [rate.rate, rate.low, rate.high]
        row += [s.path_length, s.path_ratio, s.time_to_goal_s, s.smoothness,
                s.min_clearance, s.min_clearance_worst, s.compute_ms_per_step]
        row += [s.barn_score, *(math.nan if s.social is None else s.social[key]
                                for key in SOCIAL_SUMMARY_KEYS)]
        writer.writerow(["" if isinstance(v, float) and not math.isfinite(v) else v
                         for v in row])
    table = atomic_write(out_dir / f"{name}.csv",
                         lambda path: path.write_bytes(rows.getvalue().encode("utf-8")))
    data = write_json(out_dir / f"{name}.json", results, {"config": config, **(extra or {})})
    return [markdown, table, data]


def _check_crowd(suites: Sequence[str]) -> None:
    """The crowd suites' ORCA movers need pyrvo (the ``crowd`` extra): refuse before any
    episode."""
    crowd = [suite for suite in suites if HARD_ENV_IDS.get(suite) in ("crowd", "dense_crowd")]
    if crowd and importlib.util.find_spec("pyrvo") is None:
        raise ImportError(f"{crowd[0]} (the hard tier) needs pyrvo: "
                          "pip install 'iapf-gym[crowd]'", name="pyrvo")


def _check_models_fit(policies: Sequence[str], env_id: str,
                      env_kwargs: Mapping[str, Any]) -> None:
    """Each learned policy (a spec with a model path) starts an episode of ``env_id``: a model
    trained on the other robot refuses it here (:func:`agents.rl.loading.check_env_fits`),
    before any episode of the benchmark.

    :raises ValueError: naming the model and the suite."""
    learned = [spec for spec in policies if ":" in spec]
    if not learned:
        return
    import gymnasium as gym

    from agents.evaluation.harness import make_policy

    env = gym.make(env_id, **env_kwargs)
    try:
        _, info = env.reset(seed=0)
        for spec in learned:
            try:
                make_policy(spec).reset(info)
            except ValueError as error:
                raise ValueError(f"{spec} on {env_id}: {error}") from None
    finally:
        env.close()


def compare_command(
    out: str = "results",
    episodes: int | None = None,
    seed: int | None = None,
    workers: int | None = None,
    backend: str = "local",
    policies: Sequence[str] | None = None,
    progress: bool = True,
    search: bool = False,
    tier: str = "standard",
    models: str | Path | None = DEFAULT_MODELS,
    env_kwargs: Mapping[str, Any] | None = None,
    kinematics: str = "holonomic",
) -> int:
    """The main job; prints the tables and where files went.

    ``tier="standard"``: Figure 3, then the benchmark on :data:`SUITES`; ``"hard"``: the
    benchmark on :data:`HARD_SUITES` and the success-against-difficulty plot; ``"all"``: both.
    ``episodes`` defaults to :data:`DEFAULT_EPISODES` (standard) and
    :data:`HARD_DEFAULT_EPISODES` (hard); given, it serves both. ``seed`` defaults to
    :data:`BENCHMARK_SEED`. ``policies`` defaults to :func:`default_policies` of ``models``
    (every learned model shipped in that folder; ``None``: the scripted policies only).

    ``env_kwargs`` (``--env-kwarg``) go to every env, Figure 3's too, and into each JSON's
    ``config`` and each table's heading.

    ``kinematics="diff"``: the diff robot's benchmark (module docstring, "The diff robot"):
    :data:`DIFF_SUITES` and the hard suites with ``kinematics="diff"``, the models of
    :data:`DIFF_MODELS` when ``models`` is the default folder, the files in
    ``out/diff/`` and ``out/figure3-diff.png``.

    :raises ValueError: for an unknown tier or robot, an ``env_kwargs`` robot other than
        ``kinematics``, a learned model trained on the other robot, and whatever the checks
        before the first episode refuse (see the module docstring).
    :raises ImportError: for the hard tier without pyrvo (the ``crowd`` extra), or without
        matplotlib.
    """
    if tier not in TIERS:
        raise ValueError(f"tier: expected one of {list(TIERS)}, got {tier!r}")
    if kinematics not in KINEMATICS:
        raise ValueError(f"kinematics: expected one of {list(KINEMATICS)}, got {kinematics!r}")
    diff = kinematics == "diff"
    if diff and (env_kwargs or {}).get("kinematics", "diff") != "diff":
        raise ValueError(f"env_kwarg 'kinematics': expected 'diff' with kinematics 'diff', got "
                         f"{dict(env_kwargs or {})['kinematics']!r}")
    if diff and models is not None and Path(models) == DEFAULT_MODELS:
        models = DIFF_MODELS  # the diff robot's models, never the holonomic ones
    seed = BENCHMARK_SEED if seed is None else seed
    if search:
        setting = search_figure3(workers=workers, progress=progress)
        print(json.dumps(dataclasses.asdict(setting)))
        return 0
    standard, hard = tier in ("standard", "all"), tier in ("hard", "all")
    standard_episodes = DEFAULT_EPISODES if episodes is None else episodes
    hard_episodes = HARD_DEFAULT_EPISODES if episodes is None else episodes
    chosen = default_policies(models) if policies is None else list(policies)
    # Everything that can be refused is refused before the first episode: the numbers, the
    # policies (ppo: models loaded), the extras the suites and plots need, the output folder.
    check_workers(workers)
    env_kwargs = check_env_kwargs(env_kwargs)
    make_tasks(chosen, [], standard_episodes if standard else hard_episodes, seed)
    suites = DIFF_SUITES if diff else SUITES
    # the hard suites (and Figure 3's pinned maps) take the robot as a kwarg
    robot_kwargs = {**env_kwargs, "kinematics": "diff"} if diff else env_kwargs
    _check_models_fit(chosen, suites[0] if standard else HARD_SUITES[0],
                      env_kwargs if standard else robot_kwargs)
    if hard:
        _check_crowd(HARD_SUITES)
    import agents.evaluation.plotting  # noqa: F401  (matplotlib, the eval extra)

    out_dir = check_output_dir(out, "--out")
    bench_dir = check_output_dir(out_dir / DIFF_FOLDER, "--out") if diff else out_dir
    began = time.perf_counter()
    writes: list[Callable[[], list[Path]]] = []
    tables: list[tuple[str, list[EpisodeResult]]] = []
    if standard:
        figure = compute_figure3(workers=workers, progress=progress, env_kwargs=robot_kwargs)
        if diff:
            figure.figure.suptitle(f"Figure 3 on the differential-drive robot: paper map seed "
                                   f"{figure.setting.seed}, the same two starts")
        results = run_benchmark(standard_episodes, chosen, suites, seed=seed, workers=workers,
                                backend=backend, progress=progress, env_kwargs=env_kwargs)
        config = {"tier": "standard", "kinematics": kinematics,
                  "episodes": standard_episodes, "seed": seed,
                  "policies": chosen, "suites": list(suites), "workers": workers,
                  "env_kwargs": env_kwargs_json(env_kwargs),
                  "backend": backend, "wall_s": round(time.perf_counter() - began, 1)}
        figure_name = "figure3-diff.png" if diff else "figure3.png"
        writes.append(lambda: write_figure3(figure, out_dir, figure_name, bench_dir)
                      + write_benchmark(results, bench_dir, config))
        tables.append(("standard suites", results))
    if hard:
        hard_began = time.perf_counter()
        hard_results = run_benchmark(hard_episodes, chosen, HARD_SUITES, seed=seed,
                                     workers=workers, backend=backend, progress=progress,
                                     env_kwargs=robot_kwargs)
        hard_config = {"tier": "hard", "kinematics": kinematics,
                       "episodes": hard_episodes, "seed": seed,
                       "policies": chosen, "suites": list(HARD_SUITES), "workers": workers,
                       "env_kwargs": env_kwargs_json(robot_kwargs),
                       "backend": backend,
                       "wall_s": round(time.perf_counter() - hard_began, 1)}
        bins = {"success_vs_difficulty": difficulty_bins(hard_results)}
        plot = difficulty_figure(hard_results)
        writes.append(lambda: [*write_benchmark(hard_results, bench_dir, hard_config,
                                                "benchmark-hard", bins),
                               write_difficulty_plot(plot, bench_dir)])
        tables.append(("hard suites", hard_results))
    # Written only now that every episode ran, each file atomically.
    paths = [path for write in writes for path in write()]
    for heading, part in tables:
        if len(tables) > 1:
            print(f"\n{heading}:")
        print(markdown_table(summarize(part)))
    print("wrote " + ", ".join(str(p) for p in paths)
          + f" in {time.perf_counter() - began:.0f} s")
    return 0
