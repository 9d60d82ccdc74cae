"""The training record: :class:`TrainResult` (what a training run did),
:func:`write_training_record` (the Markdown record beside the model, with the curve as a table
and a PNG) and :func:`read_training_curve` (the curve back from a record).

This module imports stable-baselines3 through :mod:`agents.rl.callbacks`; import it lazily (the
``rl`` extra).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.rl.callbacks import CurriculumLog
from agents.rl.config import eval_seeds, training_seed

__all__ = ["TrainResult", "check_record_path", "is_training_record", "read_training_curve",
           "temporary_path", "write_training_record"]


@dataclass
class TrainResult:
    """What :func:`agents.rl.train.train_ppo` did.

    :param path: the final model.
    :param best_path: the best model of the periodic evaluation (or ``None``).
    :param timesteps: env steps trained (less than asked if the wall-clock limit stopped it).
    :param wall_time_s: training wall time, evaluations included [s].
    :param curve: the periodic evaluation, one dict per evaluation.
    :param command: the command line (or call) that reproduces it.
    :param eval_suites: env ids the periodic evaluation ran (a mixture's suites), each on
        ``ceil(eval_episodes / eval_suites)`` seeds.
    :param env_kwargs: the kwargs every env got on top of its id's (``--env-kwarg``), as JSON.
    """

    path: Path
    best_path: Path | None
    env_id: str
    seed: int
    n_envs: int
    vec_env: str
    timesteps_requested: int
    timesteps: int
    wall_time_s: float
    stopped_by_wall_clock: bool
    config: dict[str, Any]
    curve: list[dict[str, float]] = field(default_factory=list)
    command: str = ""
    eval_suites: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        data = dict(self.__dict__)
        data["path"] = str(self.path)
        data["best_path"] = None if self.best_path is None else str(self.best_path)
        return data


def _curriculum_table(log: CurriculumLog, rows: int = 12) -> str:
    """The curriculum's draw probabilities at about ``rows`` evenly spaced rollouts."""
    history = log.history
    picks = sorted({round(i * (len(history) - 1) / max(rows - 1, 1)) for i in range(rows)})
    names = [suite.removeprefix("IAPF-Nav-").removesuffix("-v0").lower()
             for suite in log.suites]
    names = ["paper" if name == "v0" else name for name in names]
    lines = ["## Curriculum (learnability): draw probability per suite", "",
             "| timesteps | " + " | ".join(names) + " |",
             "|---:|" + "---:|" * len(names)]
    for index in picks:
        steps, probabilities = history[index]
        lines.append(f"| {steps:,} | " + " | ".join(f"{p:.2f}" for p in probabilities) + " |")
    return "\n".join(lines)


def write_training_record(result: TrainResult, path: Path, extra: str = "") -> None:
    """The training record beside the model: command, seed, timesteps, wall time, config and
    the curve (a table, and a PNG ``<stem>_curve.png`` if matplotlib is installed).

    Both files are written to temporary files in the same folder first and then put in place
    with ``os.replace``: a failure (a full disk) leaves the old record and curve as they were.

    :raises OSError: writing failed (the temporary files are removed).
    """
    first_train = training_seed(result.seed, 0)
    first_eval = eval_seeds(1)[0]
    per_suite = -(-int(result.config["eval_episodes"]) // result.eval_suites)
    suites = f" of each of the {result.eval_suites} suites" if result.eval_suites > 1 else ""
    lines = [f"# PPO on {result.env_id}: training record", "",
             f"- command: `{result.command}`",
             f"- seed: {result.seed} (training workers first reset with seeds "
             f"{first_train}..{first_train + result.n_envs - 1}; periodic evaluation on seeds "
             f"{first_eval}..{first_eval + per_suite - 1}{suites})",
             f"- timesteps: {result.timesteps:,} (asked {result.timesteps_requested:,}"
             + ("; stopped by the wall-clock limit" if result.stopped_by_wall_clock else "")
             + ")",
             f"- wall time: {result.wall_time_s / 60:.1f} min ({result.n_envs} envs, "
             f"{result.vec_env}), {result.timesteps / max(result.wall_time_s, 1e-9):,.0f} "
             f"env-steps/s including evaluations",
             f"- hyper-parameters: `{json.dumps(result.config)}`",
             f"- env kwargs: `{json.dumps(result.env_kwargs)}`"
             + (" (none: each id's own)" if not result.env_kwargs else ""), "",
             "## Training curve (periodic evaluation, deterministic policy)", "",
             "| timesteps | success rate | collision rate | mean reward | mean steps | "
             "wall time [min] |",
             "|---:|---:|---:|---:|---:|---:|"]
    for point in result.curve:
        lines.append(f"| {int(point['timesteps']):,} | {point['success_rate']:.2f} | "
                     f"{point['collision_rate']:.2f} | {point['mean_reward']:.2f} | "
                     f"{point['mean_steps']:.0f} | {point.get('wall_s', 0.0) / 60:.1f} |")
    png = path.with_name(path.stem + "_curve.png")
    png_temporary = temporary_path(png)
    written: list[tuple[Path, Path]] = []
    try:
        if result.curve and _plot_curve(result.curve, png_temporary):
            lines += ["", f"![training curve]({png.name})"]
            written.append((png_temporary, png))
        if extra:
            lines += ["", extra]
        md_temporary = temporary_path(path)
        written.append((md_temporary, path))
        with open(md_temporary, "w", encoding="utf-8") as stream:
            stream.write("\n".join(lines) + "\n")
            stream.flush()
            os.fsync(stream.fileno())
        for temporary, final in written:  # both written: now put them in place
            os.replace(temporary, final)
    finally:
        for temporary in (png_temporary, temporary_path(path)):  # left only by a failure
            temporary.unlink(missing_ok=True)


def temporary_path(path: Path) -> Path:
    """Where ``path`` is written before ``os.replace`` puts it in place: a hidden file in the
    same folder (the same file system), named after ``path`` and this process, ending in
    ``.tmp`` (not ``.zip``: the model listings never see it)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


#: how a training record written by :func:`write_training_record` begins, and a header it has
RECORD_START = "# PPO on "
RECORD_HEADER = "## Training curve"


def is_training_record(path: Path) -> bool:
    """Whether the file at ``path`` is a training record of ours (it begins with
    :data:`RECORD_START` and has the :data:`RECORD_HEADER` section): one that a new run may
    replace. Reads at most 1 MiB."""
    try:
        with open(path, "rb") as stream:
            head = stream.read(1 << 20).decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    return head.startswith(RECORD_START) and f"\n{RECORD_HEADER}" in head


def check_record_path(path: Path) -> None:
    """Refuse, before any training, to write the record to ``path`` (``<stem>.md`` beside the
    model) where that would replace anything but a record of ours (:func:`is_training_record`),
    e.g. ``--out README.zip`` beside a ``README.md``, or a record edited by hand.

    :raises ValueError: naming the file.
    """
    png = path.with_name(path.stem + "_curve.png")
    for target in (path, png):
        if target.is_dir():
            raise ValueError(f"out: expected {target} (the training record beside the model) "
                             f"to be a file or absent, got a folder")
    if path.exists() and not is_training_record(path):
        raise ValueError(f"out: expected {path} (where the training record goes) to be absent "
                         f"or a training record of ours (starting {RECORD_START!r}, with "
                         f"{RECORD_HEADER!r}), got another file: move it or choose another "
                         f"--out")


def read_training_curve(path: str | Path) -> list[dict[str, float]]:
    """The training curve table of a record written by :func:`write_training_record`.

    :returns: one dict per row: ``timesteps``, ``success_rate``, ``collision_rate``,
        ``mean_reward``, ``mean_steps``, and ``wall_s`` (training wall time [s] at the
        evaluation) where the record has that column (records from before it do not).
    :raises ValueError: the file has no such table.
    """
    keys: tuple[str, ...] = ("timesteps", "success_rate", "collision_rate", "mean_reward",
                             "mean_steps")
    rows: list[dict[str, float]] = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    header = "| timesteps | success rate |"
    if not any(line.startswith(header) for line in lines):
        raise ValueError(f"{path}: expected a training record with a '{header} ...' table, "
                         f"got none")
    inside = False
    for line in lines:
        if line.startswith(header):
            inside = True
            if "wall time [min]" in line:
                keys = (*keys, "wall_min")
            continue
        if inside and line.startswith("|---"):
            continue
        if inside and line.startswith("|"):
            cells = [cell.strip().replace(",", "") for cell in line.strip("|").split("|")]
            row = {key: float(cell) for key, cell in zip(keys, cells, strict=True)}
            if "wall_min" in row:
                row["wall_s"] = row.pop("wall_min") * 60
            rows.append(row)
        elif inside:
            break
    return rows


def _plot_curve(curve: Sequence[Mapping[str, float]], path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    timed = all("wall_s" in point for point in curve)
    figure, axes = plt.subplots(1, 2 if timed else 1, figsize=(10 if timed else 6, 3.2),
                                dpi=100, squeeze=False)
    abscissae = [("env steps", [point["timesteps"] for point in curve])]
    if timed:  # the same curve against the training's wall time
        abscissae.append(("wall time [min]", [point["wall_s"] / 60 for point in curve]))
    for axis, (label, xs) in zip(axes[0], abscissae, strict=True):
        axis.plot(xs, [p["success_rate"] for p in curve], marker="o", label="success")
        axis.plot(xs, [p["collision_rate"] for p in curve], marker="x", label="collision")
        axis.set_xlabel(label)
        axis.set_ylabel("rate on held-out seeds")
        axis.set_ylim(0, 1)
        axis.grid(alpha=0.3)
        axis.legend(loc="center right")
    figure.tight_layout()
    figure.savefig(path, format="png")  # by name: the temporary file's name ends in .tmp
    plt.close(figure)
    return True
