"""Matplotlib drawings of scenarios, trajectories and planner overlays.

Figures are built with matplotlib's object API on the Agg canvas (no pyplot, no global backend
state), so they render headless and never open a window.

:func:`success_vs_difficulty` draws the benchmark's success rates against binned difficulty
metrics (:func:`agents.evaluation.stats.success_by_difficulty`).

Colours follow the paper's Figure 3 where it has them (red obstacles); what the paper does not
show gets its own colour: obstacles missing from the prior map (orange, hatched) and moving ones
(blue, drawn where they are at the frame's time, with a velocity arrow).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from agents.evaluation.metrics import moving_obstacle_centers
from agents.evaluation.outputs import atomic_write
from agents.evaluation.stats import DIFFICULTY_AXES, success_by_difficulty
from iapf_gym.scenario import Scenario

__all__ = [
    "COLORS",
    "POLICY_STYLES",
    "POTENTIAL_CHUNK",
    "Panel",
    "draw_episode",
    "draw_moving_trails",
    "draw_path",
    "draw_plans",
    "draw_potential",
    "draw_scenario",
    "draw_trajectory",
    "episode_frames",
    "figure3",
    "policy_label",
    "potential_grid",
    "require_mp4_writer",
    "save_animation",
    "success_vs_difficulty",
]

COLORS = {
    "known": "#d62728",
    "unknown": "#ff7f0e",
    "moving": "#1f77b4",
    "trajectory": "#2ca02c",
    "plan": "#222222",
    "start": "#2ca02c",
    "goal": "#9467bd",
    "robot": "#17becf",
}


#: colour and marker of each policy in comparison plots (others cycle through the spare ones)
POLICY_STYLES: dict[str, tuple[str, str]] = {
    "apf": ("#1f77b4", "o"),
    "astar": ("#ff7f0e", "s"),
    "iapf": ("#2ca02c", "D"),
    "dwa": ("#9467bd", "^"),
    "apf-rw": ("#8c564b", "v"),
    "ppo": ("#e377c2", "P"),
}
_SPARE_STYLES = (("#7f7f7f", "X"), ("#bcbd22", "*"), ("#17becf", "h"), ("#d62728", "p"))


_LEARNED_KINDS = ("ppo", "rppo", "ppo-guided")  # the spec prefixes of learned models


def _learned_kind(spec: str) -> str | None:
    kind, _, path = spec.partition(":")
    return kind if kind in _LEARNED_KINDS and path else None


def policy_label(spec: str) -> str:
    """A policy spec as a legend shows it: a learned model's ``KIND:models/x.zip`` becomes
    ``KIND (x.zip)`` (``ppo``, ``rppo`` or ``ppo-guided``)."""
    kind = _learned_kind(spec)
    if kind is not None:
        return f"{kind} ({Path(spec.partition(':')[2]).name})"
    return spec


def _policy_styles(policies: Sequence[str]) -> list[tuple[str, str]]:
    """Colour and marker per policy: the scripted ones' own, the first learned model
    ``ppo``'s, every other policy a spare one by its index (so several models differ)."""
    styles = []
    first_learned = True
    for index, spec in enumerate(policies):
        if _learned_kind(spec) is not None and first_learned:
            styles.append(POLICY_STYLES["ppo"])
            first_learned = False
        elif _learned_kind(spec) is None and spec in POLICY_STYLES:
            styles.append(POLICY_STYLES[spec])
        else:
            styles.append(_SPARE_STYLES[index % len(_SPARE_STYLES)])
    return styles


def _range_labels(ranges: Sequence[tuple[float, float]]) -> list[str]:
    """``"low-high"`` per bin (one number where they are equal), with the fewest decimals
    (0 to 4, the same for every bin) that keep apart the bins' lows, their highs, and each
    bin's low from its high."""
    lows = [low for low, _ in ranges]
    highs = [high for _, high in ranges]

    def distinct(decimals: int) -> bool:
        def text(value: float) -> str:
            return f"{value:.{decimals}f}"

        return (len({text(v) for v in lows}) == len(set(lows))
                and len({text(v) for v in highs}) == len(set(highs))
                and all(text(low) != text(high) for low, high in ranges if low != high))

    decimals = next((candidate for candidate in range(5) if distinct(candidate)), 4)
    labels = []
    for low, high in ranges:
        first, last = f"{low:.{decimals}f}", f"{high:.{decimals}f}"
        labels.append(first if low == high else f"{first}-{last}")
    return labels


def success_vs_difficulty(
    records: Sequence[Mapping[str, Any]],
    axes: Mapping[str, str] = DIFFICULTY_AXES,
    bins: int = 5,
    title: str | None = None,
) -> Figure:
    """Success rate per policy against binned difficulty, one panel per metric.

    Each panel splits the scenarios into at most ``bins`` equal-count bins of one metric
    (:func:`agents.evaluation.stats.success_by_difficulty`); the x axis lists the bins, each
    labelled with its range of the metric and its number of scenarios, and every policy's
    success rate is drawn with its 95% Wilson interval, the policies side by side in a bin.

    :param records: episode records in their JSON form, each with its ``difficulty``.
    :param axes: ``difficulty`` key -> axis label, one panel each (three per row).
    :param bins: bins per panel at most.
    :param title: the figure's title.
    :raises ValueError: for no axes, or records without a metric (see
        :func:`~agents.evaluation.stats.success_by_difficulty`).
    """
    if not axes:
        raise ValueError("axes: expected at least one difficulty metric, got none")
    policies = list(dict.fromkeys(str(record["policy"]) for record in records))
    columns = min(3, len(axes))
    rows = -(-len(axes) // columns)
    figure = Figure(figsize=(5.0 * columns, 3.9 * rows + 0.8), layout="constrained")
    FigureCanvasAgg(figure)
    grid = np.atleast_1d(figure.subplots(rows, columns, squeeze=False)).ravel()
    spread = 0.7 / max(len(policies), 1)
    styles = _policy_styles(policies)
    for ax, (key, label) in zip(grid, axes.items(), strict=False):
        binned = success_by_difficulty(records, key, bins)
        positions = np.arange(len(binned), dtype=np.float64)
        for index, policy in enumerate(policies):
            color, marker = styles[index]
            offset = (index - (len(policies) - 1) / 2) * spread
            shown = [(position, item.success[policy]) for position, item in
                     zip(positions, binned, strict=True) if policy in item.success]
            if not shown:
                continue
            xs = np.array([position for position, _ in shown]) + offset
            rate = np.array([100 * p.rate for _, p in shown])
            below = rate - np.array([100 * p.low for _, p in shown])
            above = np.array([100 * p.high for _, p in shown]) - rate
            ax.errorbar(xs, rate, yerr=[below, above], color=color, marker=marker, ms=6,
                        lw=1.4, capsize=2.5, elinewidth=0.9, label=policy_label(policy))
        ranges = _range_labels([(item.low, item.high) for item in binned])
        ax.set_xticks(positions, [f"{text}\n({item.scenarios})"
                                  for text, item in zip(ranges, binned, strict=True)], fontsize=8)
        ax.set_xlim(-0.5, len(binned) - 0.5)
        ax.set_ylim(-3, 103)
        ax.set_xlabel(label, fontsize=9)
        ax.set_ylabel("success [%]")
        ax.grid(axis="y", alpha=0.3)
    for ax in grid[len(axes):]:
        ax.set_visible(False)
    legend: dict[str, Any] = {}
    for ax in grid:
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(name, handle)
    labels = list(legend)
    figure.legend(list(legend.values()), labels, loc="outside lower center",
                  ncols=min(len(labels), 6), fontsize=10, frameon=False)
    figure.suptitle(title or "Success against difficulty: equal-count bins of scenarios (range "
                    "of the metric, scenarios per bin), 95% Wilson intervals", fontsize=11)
    return figure


def draw_scenario(ax: Axes, scenario: Scenario, time_s: float = 0.0) -> None:
    """Walls, obstacles (known, unknown, moving at ``time_s``), start and goal."""
    width, height = scenario.size
    ax.add_patch(Rectangle((0, 0), width, height, fill=False, lw=1.5, ec="black"))
    moving_index = 0
    centers = moving_obstacle_centers(scenario, [time_s])[0]
    for obstacle in scenario.obstacles:
        if obstacle.moving:
            center = centers[moving_index]
            moving_index += 1
            ax.add_patch(Circle(center, obstacle.radius, fc=COLORS["moving"], ec="none",
                                alpha=0.8))
            ax.arrow(*center, *obstacle.velocity, width=0.03, head_width=0.25,
                     color=COLORS["moving"], length_includes_head=True)
        elif obstacle.known:
            ax.add_patch(Circle(obstacle.center, obstacle.radius, fc=COLORS["known"], ec="none"))
        else:
            ax.add_patch(Circle(obstacle.center, obstacle.radius, fc="none",
                                ec=COLORS["unknown"], hatch="////", lw=1.2))
    ax.plot(*scenario.start, "o", ms=8, color=COLORS["start"], mec="black", zorder=5)
    ax.plot(*scenario.goal, "*", ms=14, color=COLORS["goal"], mec="black", zorder=5)
    ax.set_xlim(-0.3, width + 0.3)
    ax.set_ylim(-0.3, height + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def draw_trajectory(ax: Axes, positions: np.ndarray, label: str | None = None,
                    color: str = COLORS["trajectory"]) -> None:
    """The robot's centre over time."""
    ax.plot(positions[:, 0], positions[:, 1], "-", lw=2.0, color=color, label=label, zorder=4)


def draw_path(ax: Axes, waypoints: np.ndarray, label: str | None = "A* path",
              alpha: float = 1.0) -> None:
    """A planner's global path (dashed, with its waypoints)."""
    ax.plot(waypoints[:, 0], waypoints[:, 1], "--", lw=1.2, color=COLORS["plan"], label=label,
            marker=".", ms=5, zorder=5, alpha=alpha)


def draw_plans(ax: Axes, plans: Sequence[np.ndarray]) -> None:
    """The first global path, and fainter, any replans."""
    for index, waypoints in enumerate(plans):
        if len(waypoints) == 0:
            continue
        if index == 0:
            draw_path(ax, waypoints)
        else:
            draw_path(ax, waypoints, label="replans" if index == 1 else None, alpha=0.4)


#: (grid point, obstacle) pairs per block of :func:`potential_grid`: the field's temporaries take
#: about 50 bytes a pair, so a block about 50 MB whatever the obstacle count (all at once, 2,000
#: obstacles took 4.9 GB and 5,000 a MemoryError)
POTENTIAL_CHUNK = 1 << 20


def potential_grid(scenario: Scenario, cells: int = 200) -> np.ndarray:
    """The traditional APF potential, eq. (9), on the known map, sampled on a grid of ``cells``
    columns over the world (rows in proportion), (rows, cells), row 0 at y = 0.

    The field is :class:`agents.planners.apf.PotentialField` with its default gains, evaluated
    in blocks of rows of at most :data:`POTENTIAL_CHUNK` (point, obstacle) pairs: each point's
    value is computed by itself (its own sum over the obstacles), so the blocks give the same
    numbers, bit for bit, as one call on the whole grid, in bounded memory.
    """
    from agents.planners.apf import APFParams, PotentialField

    field = PotentialField(np.asarray(scenario.goal), scenario.known_static_obstacles(),
                           scenario.robot_radius, APFParams(), np.asarray(scenario.size))
    width, height = scenario.size
    xs = np.linspace(0.0, width, cells)
    ys = np.linspace(0.0, height, max(2, int(cells * height / width)))
    grid = np.stack(np.meshgrid(xs, ys), axis=-1)
    values = np.empty(grid.shape[:-1])
    per_point = len(field.circles) + 4  # the circles and the four walls
    rows = max(1, POTENTIAL_CHUNK // (per_point * grid.shape[1]))
    for begin in range(0, grid.shape[0], rows):
        values[begin:begin + rows] = field.potential(grid[begin:begin + rows])
    return values


def draw_potential(ax: Axes, scenario: Scenario, cells: int = 200) -> None:
    """Heat map of the traditional APF potential, eq. (9), on the known map (log-scaled):
    :func:`potential_grid`.

    Repulsive peaks are capped at the attractive bowl's largest value in the world, so that they
    do not wash out the bowl.
    """
    from agents.planners.apf import APFParams, attractive_potential

    width, height = scenario.size
    xs = np.linspace(0.0, width, cells)
    ys = np.linspace(0.0, height, max(2, int(cells * height / width)))
    grid = np.stack(np.meshgrid(xs, ys), axis=-1)
    bowl = attractive_potential(grid, np.asarray(scenario.goal), APFParams().attraction_gain)
    values = np.minimum(potential_grid(scenario, cells), bowl.max())
    ax.imshow(np.log1p(values - values.min()), origin="lower", extent=(0, width, 0, height),
              cmap="viridis", alpha=0.55, zorder=0)


@dataclass(frozen=True)
class Panel:
    """One panel of a figure: a scenario, a trajectory, and optional overlays."""

    title: str
    scenario: Scenario
    positions: np.ndarray
    plans: tuple[np.ndarray, ...] = ()
    outcome: str = ""
    dt: float = 0.1  # [s] between positions, to place moving obstacles


def draw_moving_trails(ax: Axes, scenario: Scenario, times: np.ndarray) -> None:
    """The paths of the moving obstacles' centres over ``times`` [s] (thin, dotted)."""
    centers = moving_obstacle_centers(scenario, times)
    for index in range(centers.shape[1]):
        ax.plot(centers[:, index, 0], centers[:, index, 1], ":", lw=1.0,
                color=COLORS["moving"], zorder=2)


def draw_episode(ax: Axes, panel: Panel, potential: bool = False) -> None:
    """A whole episode on one axes: the map, with moving obstacles where they are at the
    episode's end and their trails, the trajectory, the plans and, with ``potential``, the APF
    heat map."""
    if potential:
        draw_potential(ax, panel.scenario)
    end = (len(panel.positions) - 1) * panel.dt
    draw_scenario(ax, panel.scenario, time_s=end)
    if any(o.moving for o in panel.scenario.obstacles):
        draw_moving_trails(ax, panel.scenario, np.linspace(0.0, end, 200))
    draw_plans(ax, panel.plans)
    draw_trajectory(ax, panel.positions, label="trajectory")
    title = panel.title if not panel.outcome else f"{panel.title}: {panel.outcome}"
    ax.set_title(title, fontsize=10)


def figure3(panels: Sequence[Panel]) -> Figure:
    """The paper's Figure 3 layout: 2 x 2 panels (a) (b) / (c) (d)."""
    if len(panels) != 4:
        raise ValueError(f"expected 4 panels, got {len(panels)}")
    figure = Figure(figsize=(12, 10), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(2, 2)
    for ax, panel, letter in zip(axes.flat, panels, "abcd", strict=True):
        draw_episode(ax, panel)
        ax.set_title(f"({letter}) {ax.get_title()}", fontsize=10)
    axes.flat[1].legend(loc="upper right", fontsize=8)
    return figure


def episode_frames(panel: Panel, dt: float, max_frames: int = 120,
                   potential: bool = False) -> list[np.ndarray]:
    """RGB frames (H, W, 3) uint8 of the episode, at most ``max_frames`` evenly spaced."""
    steps = len(panel.positions)
    indices = np.unique(np.linspace(0, steps - 1, min(max_frames, steps)).round().astype(int))
    figure = Figure(figsize=(7.5, 6), dpi=80)
    canvas = FigureCanvasAgg(figure)
    ax = figure.subplots()
    frames = []
    for index in indices:
        ax.clear()
        if potential:
            draw_potential(ax, panel.scenario, cells=120)
        draw_scenario(ax, panel.scenario, time_s=index * dt)
        draw_plans(ax, panel.plans)
        draw_trajectory(ax, panel.positions[: index + 1])
        ax.add_patch(Circle(panel.positions[index], panel.scenario.robot_radius,
                            fc=COLORS["robot"], ec="black", zorder=6))
        ax.set_title(f"{panel.title}  t = {index * dt:.1f} s", fontsize=10)
        canvas.draw()
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    return frames


def require_mp4_writer() -> None:
    """Check that MP4 can be written (imageio's ffmpeg plugin, the ``video`` extra).

    :raises ImportError: naming what to install.
    """
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError as error:
        raise ImportError("expected imageio-ffmpeg for .mp4 output, got none installed: "
                          "pip install 'iapf-gym[video]', or write a .gif",
                          name="imageio_ffmpeg") from error


def save_animation(frames: Sequence[np.ndarray], path: Path, fps: int = 10) -> Path:
    """Write frames as a GIF or an MP4 (by the extension) with imageio, atomically
    (:func:`agents.evaluation.outputs.atomic_write`).

    :raises ValueError: for another extension.
    :raises ImportError: for MP4 without the imageio-ffmpeg plugin.
    """
    import imageio.v2 as imageio

    suffix = path.suffix.lower()
    if suffix == ".gif":
        return atomic_write(path, lambda temporary: imageio.mimsave(
            temporary, list(frames), duration=1000.0 / fps, loop=0))
    if suffix == ".mp4":
        require_mp4_writer()
        # H.264 wants even sides (imageio's default rounds them up to 16, resizing the frames)
        return atomic_write(path, lambda temporary: imageio.mimsave(
            temporary, list(frames), fps=fps, macro_block_size=2))
    raise ValueError(f"expected an output ending in .png, .gif or .mp4, got {path.name}")
