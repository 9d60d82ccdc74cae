"""Success and collisions against mover density and speed: a sweep over the crowd generators.

Two sweeps, each a few settings of one generator parameter with the others at the registered
suite's values (:mod:`iapf_gym.generators`):

* density: :func:`~iapf_gym.generators.dense_crowd` with exactly ``n`` movers for each ``n`` of
  :data:`DENSITY_MOVERS` (half ORCA, half linear, 0.3-1.0 m/s);
* speed: :func:`~iapf_gym.generators.crossing` with every mover at exactly ``s`` m/s for each
  ``s`` of :data:`CROSSING_SPEEDS` (8-12 crossers).

Every setting draws its scenarios from the same seeds (``numpy.random.default_rng(seed)``), and
every policy meets the same scenarios, pinned through the harness
(:func:`agents.evaluation.harness.evaluate`); the scenario's name says the setting
(``dense_crowd-n40``, ``crossing-v1.5``), so :func:`~agents.evaluation.harness.summarize`
groups by it.

``python -m agents.evaluation.crowd_sweep --episodes 20 --out results`` writes
``crowd-sweep.png`` (success and collision rates with 95% Wilson intervals, per policy) and
``crowd-sweep.json`` (the rates and every episode record).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluation.harness import EpisodeResult, EpisodeTask, Suite, evaluate, summarize
from agents.evaluation.outputs import atomic_write, atomic_write_text, check_output_dir
from agents.evaluation.sweep_rates import plot_rate_curves, rate_entries
from iapf_gym.generators import crossing, dense_crowd

__all__ = [
    "CROSSING_SPEEDS",
    "DENSITY_MOVERS",
    "SWEEP_PLOT",
    "SWEEP_POLICIES",
    "main",
    "sweep_figure",
    "sweep_rates",
    "sweep_tasks",
]

DENSITY_MOVERS = (10, 20, 40, 60, 80)  # movers in the 25 m x 20 m world (DenseCrowd: 40-60)
CROSSING_SPEEDS = (0.5, 1.0, 1.5, 2.0)  # [m/s] every crosser's speed (Crossing: 0.8-1.5)
SWEEP_POLICIES = ("iapf", "dwa")
SWEEP_SEED = 10_000
SWEEP_PLOT = "crowd-sweep.png"


def _setting_scenarios(seed: int, episodes: int) -> list[tuple[str, float, Any]]:
    """(sweep, value, scenario) for every setting and seed, density first."""
    out = []
    for count in DENSITY_MOVERS:
        for index in range(episodes):
            scenario = dense_crowd(np.random.default_rng(seed + index), movers=(count, count))
            out.append(("density", float(count),
                        dataclasses.replace(scenario, name=f"dense_crowd-n{count}")))
    for speed in CROSSING_SPEEDS:
        for index in range(episodes):
            scenario = crossing(np.random.default_rng(seed + index), speed=(speed, speed))
            out.append(("speed", speed, dataclasses.replace(scenario, name=f"crossing-v{speed:g}")))
    return out


def sweep_tasks(episodes: int, policies: Sequence[str] = SWEEP_POLICIES, seed: int = SWEEP_SEED
                ) -> tuple[list[EpisodeTask], dict[str, tuple[str, float]]]:
    """The sweep's episodes (every policy on every setting's scenarios, each pinned) and, per
    scenario name, its sweep and value.

    :raises ValueError: for ``episodes < 1``.
    """
    if episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    tasks, settings = [], {}
    for sweep, value, scenario in _setting_scenarios(seed, episodes):
        settings[scenario.name] = (sweep, value)
        suite = Suite(label=scenario.name, env_id="IAPF-Nav-v0",
                      scenario_json=scenario.to_json())
        tasks += [EpisodeTask(policy, suite, seed) for policy in policies]
    return tasks, settings


def sweep_rates(results: Sequence[EpisodeResult], settings: dict[str, tuple[str, float]]
                ) -> list[dict[str, Any]]:
    """Per (policy, setting): the sweep, the value, the episodes and the success and collision
    rates with their 95% Wilson intervals (JSON-ready)."""
    rows = []
    for summary in summarize(results):
        sweep, value = settings[summary.scenario]
        rows.append({"policy": summary.policy, "sweep": sweep, "value": value,
                     "scenario": summary.scenario, "episodes": summary.episodes,
                     **rate_entries(summary)})
    return rows


def sweep_figure(rates: Sequence[dict[str, Any]]) -> Any:
    """Two panels, density and speed: each policy's success (solid) and collision (dashed) rate
    against the setting, with 95% intervals as bars. Returns the matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    titles = {"density": ("DenseCrowd: movers in 25 m x 20 m (half ORCA, 0.3-1.0 m/s)",
                          "movers"),
              "speed": ("Crossing: every crosser's speed (8-12 crossers)", "mover speed [m/s]")}
    policies = list(dict.fromkeys(row["policy"] for row in rates))
    colours = dict(zip(policies, plt.rcParams["axes.prop_cycle"].by_key()["color"],
                       strict=False))
    for axis, (sweep, (title, label)) in zip(axes, titles.items(), strict=True):
        for policy in policies:
            rows = sorted((row for row in rates if row["sweep"] == sweep
                           and row["policy"] == policy), key=lambda row: row["value"])
            if not rows:
                continue
            plot_rate_curves(axis, rows, colours[policy], policy)
        axis.set_title(title, fontsize=9)
        axis.set_xlabel(label)
        axis.set_ylim(-3, 103)
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("% of episodes (95% Wilson interval)")
    axes[1].legend(fontsize=8, loc="center right")
    episodes = max((row["episodes"] for row in rates), default=0)
    figure.suptitle(f"Success and collisions against mover density and speed, {episodes} "
                    "seeds per setting", fontsize=10)
    figure.tight_layout()
    return figure


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.evaluation.crowd_sweep``: run the sweep, write the plot and JSON."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m agents.evaluation.crowd_sweep",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="seeds per setting")
    parser.add_argument("--seed", type=int, default=SWEEP_SEED)
    parser.add_argument("--policy", action="append", help="repeatable; default iapf and dwa")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--out", default="results")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    out_dir = check_output_dir(args.out, "--out")
    policies = args.policy or list(SWEEP_POLICIES)
    tasks, settings = sweep_tasks(args.episodes, policies, args.seed)
    results = evaluate(tasks, workers=args.workers, progress=not args.no_progress)
    rates = sweep_rates(results, settings)
    figure = sweep_figure(rates)
    png = atomic_write(out_dir / SWEEP_PLOT, lambda path: figure.savefig(path, dpi=100))
    payload = {"config": {"episodes": args.episodes, "seed": args.seed, "policies": policies,
                          "density_movers": list(DENSITY_MOVERS),
                          "crossing_speeds": list(CROSSING_SPEEDS)},
               "rates": rates,
               "episodes": [result.record.to_dict() for result in results]}
    data = atomic_write_text(Path(out_dir) / "crowd-sweep.json",
                             json.dumps(payload, indent=1, allow_nan=False) + "\n")
    for row in rates:
        print(f"{row['scenario']:>18} {row['policy']:>5}: success "
              f"{100 * row['success']['rate']:5.1f}%  collision "
              f"{100 * row['collision']['rate']:5.1f}%")
    print(f"wrote {png}, {data}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
