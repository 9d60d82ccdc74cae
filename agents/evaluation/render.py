"""``iapf-nav render``: one episode drawn to a PNG, or animated to a GIF / MP4.

The output's extension chooses: ``.png`` draws the whole episode (obstacles, start, goal,
trajectory, the planner's A* path and replans); ``.gif`` and ``.mp4`` animate it (moving
obstacles where they were at each frame; MP4 needs the ``video`` extra, imageio-ffmpeg).
``potential=True`` adds the traditional APF's potential (eq. 9, on the known map) as a heat map
beneath. The output is written atomically (:mod:`agents.evaluation.outputs`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from agents.evaluation.harness import (
    EpisodeResult,
    EpisodeTask,
    check_policy_spec,
    check_seed,
    resolve_suite,
    run_episode,
)
from agents.evaluation.outputs import atomic_write, check_output_file
from iapf_gym.env_kwargs import check_env_kwargs

__all__ = ["render_command", "render_episode"]

SUFFIXES = (".png", ".gif", ".mp4")


def render_episode(result: EpisodeResult, out: Path, potential: bool = False,
                   fps: int = 10, max_frames: int = 120) -> Path:
    """Draw a kept episode (``EpisodeTask(keep_trajectory=True)``) to ``out``: a PNG, or a GIF /
    MP4 of at most ``max_frames`` frames played at ``fps``."""
    from agents.evaluation.plotting import Panel, draw_episode, episode_frames, save_animation

    if result.positions is None or result.scenario is None:
        raise ValueError("expected an episode run with keep_trajectory=True, got no trajectory")
    record = result.record
    outcome = ("goal" if record.success else "collision" if record.collision else "timeout")
    dt = record.time_s / record.steps if record.steps else 0.1
    panel = Panel(f"{record.policy} on {record.scenario} (seed {record.seed})", result.scenario,
                  result.positions, result.plans, f"{outcome} after {record.time_s:.1f} s", dt)
    if out.suffix.lower() == ".png":
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        figure = Figure(figsize=(8, 6.6), layout="constrained")
        FigureCanvasAgg(figure)
        ax = figure.subplots()
        draw_episode(ax, panel, potential=potential)
        ax.legend(loc="upper right", fontsize=8)
        return atomic_write(out, lambda path: figure.savefig(path, dpi=110))
    return save_animation(episode_frames(panel, dt, max_frames, potential), out, fps)


def render_command(policy: str, scenario: str, seed: int, out: str,
                   potential: bool = False, env_kwargs: Mapping[str, Any] | None = None
                   ) -> Path:
    """Run one episode of ``policy`` on ``scenario`` (env id, generator or JSON file) with
    ``seed`` and draw it to ``out``; prints the outcome.

    Everything (the output path and what its format needs, the policy, the scenario, the
    seed, the env kwargs ``--env-kwarg`` for its env) is checked before the episode runs; the
    file is written atomically.
    """
    path = Path(out)
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"expected an output ending in {', '.join(SUFFIXES)}, got {path.name}")
    if path.suffix.lower() == ".mp4":
        from agents.evaluation.plotting import require_mp4_writer

        require_mp4_writer()
    seed = check_seed(seed)
    check_policy_spec(policy)
    suites = resolve_suite(scenario, check_env_kwargs(env_kwargs))
    if len(suites) != 1:
        raise ValueError(f"expected one scenario to render, got {len(suites)} from {scenario}")
    check_output_file(path, "--out", SUFFIXES)
    result = run_episode(EpisodeTask(policy, suites[0], seed, keep_trajectory=True))
    render_episode(result, path, potential=potential)
    print(f"{result.record.to_dict()}\nwrote {path}")
    return path
