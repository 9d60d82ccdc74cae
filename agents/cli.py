"""The ``iapf-nav`` command line.

Each subcommand is a small ``add_<name>(subparsers)`` function that registers its parser and
sets ``handler``; the work itself lives in its own module, imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path


def _print_result(result: dict[str, object], as_json: bool) -> None:
    if as_json:
        print(json.dumps(result, indent=2))
        return
    for key, value in result.items():
        shown = f"{value:,.3f}" if isinstance(value, float) else str(value)
        print(f"{key:>28}: {shown}")


def _bench(args: argparse.Namespace) -> int:
    if args.target == "env":
        from agents.bench_env import bench_env

        result = bench_env(steps=args.steps, repeats=args.repeats, n_beams=args.n_beams)
    else:
        from agents.bench_planners import run_planner_bench

        result = run_planner_bench()
    _print_result(result, args.json)
    return 0


def add_bench(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser("bench", help="speed benchmarks that print numbers")
    parser.add_argument("target", choices=["env", "planners"])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per run (env)")
    parser.add_argument("--repeats", type=int, default=5, help="runs per env; medians (env)")
    parser.add_argument("--n-beams", type=int, default=32, help="lidar beams (env)")
    parser.set_defaults(handler=_bench)


def _demo(args: argparse.Namespace) -> int:
    from agents.demo import run_demo

    run_demo(Path(args.out), seed=args.seed)
    return 0


def add_demo(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser("demo", help="one episode drawn to results/episode.png")
    parser.add_argument("--out", default="results", help="output folder")
    parser.add_argument("--seed", type=int, default=0)
    parser.set_defaults(handler=_demo)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iapf-nav", description="iapf-gym: APF, A*, IAPF and PPO on one benchmark")
    subparsers = parser.add_subparsers(dest="command", required=True)
    add_bench(subparsers)
    add_demo(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``iapf-nav`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except (ValueError, FileNotFoundError) as error:
        print(f"iapf-nav {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
