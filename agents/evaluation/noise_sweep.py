"""Success and collisions against the lidar's noise: a sweep over ``sensor_noise``.

Two sweeps, each a few values of one :class:`iapf_gym.noise.SensorNoise` field with the others
zero, on every suite of :data:`SWEEP_SUITES`:

* range noise: ``range_std`` [m] in :data:`RANGE_STDS` (Gaussian error of every return);
* dropout: ``dropout`` in :data:`DROPOUTS` (a beam with a return reads "no return").

The value 0 of both is exact sensing, run once and drawn in both panels. Every setting runs on
the same seeds (the env's noise comes from its own seeded counter-based hash, so a seed meets
the same scenario at every setting), every policy on the same episodes; the setting is passed as
the ``sensor_noise`` env kwarg, through the harness's :class:`~agents.evaluation.harness.Suite`,
exactly as ``iapf-nav evaluate --env-kwarg sensor_noise=...`` would.

``python -m agents.evaluation.noise_sweep --episodes 20 --out results`` writes
``noise-sweep.png`` (success and collision rates with 95% Wilson intervals, one panel per suite
and sweep) and ``noise-sweep.json`` (the rates and every episode record), and prints the table.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.evaluation.harness import EpisodeResult, EpisodeTask, Suite, evaluate, summarize
from agents.evaluation.outputs import atomic_write, atomic_write_text, check_output_dir
from agents.evaluation.sweep_rates import plot_rate_curves, rate_entries

__all__ = [
    "DROPOUTS",
    "RANGE_STDS",
    "SWEEP_PLOT",
    "SWEEP_POLICIES",
    "SWEEP_SUITES",
    "main",
    "sweep_figure",
    "sweep_rates",
    "sweep_settings",
    "sweep_tasks",
]

RANGE_STDS = (0.0, 0.02, 0.05, 0.1, 0.2)  # [m]
DROPOUTS = (0.0, 0.02, 0.05, 0.1, 0.2)
SWEEP_POLICIES = ("iapf", "dwa")
SWEEP_SUITES = ("IAPF-Nav-Unknown-v0", "IAPF-Nav-Dynamic-v0")
SWEEP_SEED = 10_000
SWEEP_PLOT = "noise-sweep.png"
_FIELDS = {"range_std": RANGE_STDS, "dropout": DROPOUTS}


def sweep_settings(range_stds: Sequence[float] = RANGE_STDS,
                   dropouts: Sequence[float] = DROPOUTS) -> list[tuple[str, float, str]]:
    """``(sweep, value, name)`` of every distinct setting: exact sensing once (``"exact"``,
    sweep ``"none"``), then each non-zero value of each sweep (``"range_std=0.05"``)."""
    settings = [("none", 0.0, "exact")]
    for sweep, values in (("range_std", range_stds), ("dropout", dropouts)):
        settings += [(sweep, float(value), f"{sweep}={value:g}") for value in values if value]
    return settings


def _suite(env_id: str, sweep: str, value: float, name: str) -> Suite:
    noise = None if sweep == "none" else {sweep: value}
    return Suite(label=f"{env_id} {name}", env_id=env_id).with_env_kwargs(
        {"sensor_noise": noise} if noise is not None else None)


def sweep_tasks(episodes: int, policies: Sequence[str] = SWEEP_POLICIES,
                suites: Sequence[str] = SWEEP_SUITES, seed: int = SWEEP_SEED,
                range_stds: Sequence[float] = RANGE_STDS, dropouts: Sequence[float] = DROPOUTS
                ) -> tuple[list[EpisodeTask], list[tuple[str, str, float]]]:
    """The sweep's episodes and, per task, its (suite, sweep, value).

    :raises ValueError: for ``episodes < 1`` or no suite or policy.
    """
    if episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    if not suites or not policies:
        raise ValueError(f"expected at least one suite and one policy, got {list(suites)} and "
                         f"{list(policies)}")
    tasks, labels = [], []
    for env_id in suites:
        for sweep, value, name in sweep_settings(range_stds, dropouts):
            suite = _suite(env_id, sweep, value, name)
            for policy in policies:
                for index in range(episodes):
                    tasks.append(EpisodeTask(policy, suite, seed + index))
                    labels.append((env_id, sweep, value))
    return tasks, labels


def sweep_rates(results: Sequence[EpisodeResult], labels: Sequence[tuple[str, str, float]]
                ) -> list[dict[str, Any]]:
    """Per (policy, suite, setting): the sweep, the value, the episodes and the success and
    collision rates with their 95% Wilson intervals (JSON-ready). Exact sensing is listed once
    with sweep ``"none"`` (the value 0 of both sweeps)."""
    if len(results) != len(labels):
        raise ValueError(f"expected one label per result, got {len(labels)} for "
                         f"{len(results)}")
    named = []
    for result, (env_id, sweep, value) in zip(results, labels, strict=True):
        key = json.dumps([env_id, sweep, value])
        named.append(dataclasses.replace(result, record=dataclasses.replace(
            result.record, scenario=key)))
    rows = []
    for summary in summarize(named):
        env_id, sweep, value = json.loads(summary.scenario)
        rows.append({"policy": summary.policy, "suite": env_id, "sweep": sweep,
                     "value": value, "episodes": summary.episodes,
                     **rate_entries(summary)})
    return rows


def sweep_figure(rates: Sequence[dict[str, Any]]) -> Any:
    """One row per suite, one column per sweep (``range_std``, ``dropout``): each policy's
    success (solid) and collision (dashed) rate against the value, with 95% intervals as
    bars, exact sensing at 0 in both. Returns the matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suites = list(dict.fromkeys(row["suite"] for row in rates))
    policies = list(dict.fromkeys(row["policy"] for row in rates))
    colours = dict(zip(policies, plt.rcParams["axes.prop_cycle"].by_key()["color"],
                       strict=False))
    figure, axes = plt.subplots(len(suites), 2, figsize=(11, 3.6 * len(suites)),
                                sharey=True, squeeze=False)
    labels = {"range_std": "range_std [m] (Gaussian range error)",
              "dropout": "dropout (share of returns read as no return)"}
    for row_axes, suite in zip(axes, suites, strict=True):
        for axis, sweep in zip(row_axes, _FIELDS, strict=True):
            for policy in policies:
                rows = sorted((row for row in rates if row["suite"] == suite
                               and row["policy"] == policy
                               and row["sweep"] in (sweep, "none")),
                              key=lambda row: row["value"])
                if not rows:
                    continue
                plot_rate_curves(axis, rows, colours[policy], policy)
            axis.set_title(suite, fontsize=9)
            axis.set_xlabel(labels[sweep])
            axis.set_ylim(-3, 103)
            axis.grid(alpha=0.3)
        row_axes[0].set_ylabel("% of episodes (95% Wilson)")
    axes[0][1].legend(fontsize=8, loc="center right")
    episodes = max((row["episodes"] for row in rates), default=0)
    figure.suptitle(f"Success and collisions against lidar noise, {episodes} seeds per point",
                    fontsize=10)
    figure.tight_layout()
    return figure


def format_table(rates: Sequence[dict[str, Any]]) -> str:
    """The rates as a markdown table (suite, setting, policy, success, collision)."""
    lines = ["| suite | sensor_noise | policy | episodes | success % [95% CI] | collision % |",
             "|---|---|---|---|---|---|"]
    for row in rates:
        setting = "exact" if row["sweep"] == "none" else f"{row['sweep']}={row['value']:g}"
        success = row["success"]
        lines.append(f"| {row['suite']} | {setting} | {row['policy']} | {row['episodes']} | "
                     f"{100 * success['rate']:.1f} [{100 * success['low']:.1f}, "
                     f"{100 * success['high']:.1f}] | {100 * row['collision']['rate']:.1f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.evaluation.noise_sweep``: run the sweep, write the plot and JSON."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m agents.evaluation.noise_sweep",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="seeds per point")
    parser.add_argument("--seed", type=int, default=SWEEP_SEED)
    parser.add_argument("--policy", action="append", help="repeatable; default iapf and dwa")
    parser.add_argument("--scenario", action="append",
                        help=f"env id, repeatable; default {' and '.join(SWEEP_SUITES)}")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--out", default="results")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    out_dir = check_output_dir(args.out, "--out")
    policies = args.policy or list(SWEEP_POLICIES)
    suites = args.scenario or list(SWEEP_SUITES)
    tasks, labels = sweep_tasks(args.episodes, policies, suites, args.seed)
    results = evaluate(tasks, workers=args.workers, progress=not args.no_progress)
    rates = sweep_rates(results, labels)
    figure = sweep_figure(rates)
    png = atomic_write(out_dir / SWEEP_PLOT, lambda path: figure.savefig(path, dpi=100))
    payload = {"config": {"episodes": args.episodes, "seed": args.seed, "policies": policies,
                          "suites": suites, "range_stds": list(RANGE_STDS),
                          "dropouts": list(DROPOUTS)},
               "rates": rates,
               "episodes": [result.record.to_dict() for result in results]}
    data = atomic_write_text(Path(out_dir) / "noise-sweep.json",
                             json.dumps(payload, indent=1, allow_nan=False) + "\n")
    print(format_table(rates))
    print(f"wrote {png}, {data}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
