"""The ``iapf-nav`` command line: argument parsing and dispatch only.

Each subcommand is a small ``add_<name>(subparsers)`` function that registers its parser and
sets ``handler``; the work itself lives in its wing (``agents.evaluation``, ``agents.rl``,
``agents.bench``), imported only when the command runs, and checks everything it is given
(policies, scenarios, output paths) before its first episode.

Errors end the command with one line on stderr, ``iapf-nav <command>: error: ...``, and exit
status 2 for what the user gave (a bad argument, policy, scenario or output path; a missing
extra, with the ``pip install`` that fixes it) or 1 for a failure while writing (a full disk).
Numbers are checked as they are parsed (seeds >= 0, counts >= 1, ...).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``iapf-nav <command>: error: ...``, exit
    status 2) instead of the usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _integer(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    return parse


def _positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


def _folder(text: str) -> Path:
    """An argparse type: an existing folder."""
    path = Path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(
            f"expected a folder, got {'a file' if path.exists() else 'no folder'} at {text!r}")
    return path


_SEED = _integer(0)
_COUNT = _integer(1)


def _env_kwarg(text: str) -> tuple[str, object]:
    """An argparse type: ``KEY=VALUE`` as ``(key, value)``, the value parsed as JSON where it
    parses, else the text (``sensor_noise=realistic`` and ``kinematics="diff"`` give strings);
    the names and values are checked when the command runs
    (:func:`iapf_gym.env_kwargs.check_env_kwargs`)."""
    key, separator, raw = text.partition("=")
    key = key.strip()
    if not separator or not key.isidentifier():
        raise argparse.ArgumentTypeError(
            f"expected KEY=VALUE (e.g. sensor_noise=realistic), got {text!r}")
    try:
        return key, json.loads(raw)
    except ValueError:
        return key, raw


def _add_env_kwarg(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--env-kwarg", action="append", type=_env_kwarg, default=None,
                        metavar="KEY=VALUE",
                        help=f"pass KEY=VALUE to {what} (the value JSON where it parses), e.g. "
                             f"sensor_noise=realistic, 'sensor_noise={{\"range_std\":0.05}}' "
                             f"or kinematics=diff; repeatable")


def _env_kwargs(args: argparse.Namespace) -> dict[str, object]:
    """The command's ``--env-kwarg`` pairs, checked (names, values: one env is built)."""
    from iapf_gym.env_kwargs import check_env_kwargs

    return check_env_kwargs(args.env_kwarg or [])


def _print_result(result: dict[str, object], as_json: bool) -> None:
    if as_json:
        print(json.dumps(result, indent=2))
        return
    for key, value in result.items():
        shown = f"{value:,.3f}" if isinstance(value, float) else str(value)
        print(f"{key:>28}: {shown}")


def _bench(args: argparse.Namespace) -> int:
    env_kwargs = _env_kwargs(args)
    if env_kwargs and not (args.target == "env" and args.noise):
        raise ValueError("--env-kwarg: expected it with 'env --noise' (the other benchmarks "
                         "time the default envs), got it without")
    if args.target == "env" and args.noise:
        from agents.bench.env import bench_noise

        result = bench_noise(env_id=args.env, num_envs=(args.num_envs or [64])[0],
                             steps=args.steps, repeats=args.repeats or 5, preset=args.noise,
                             env_kwargs=env_kwargs)
    elif args.target == "env" and args.vector:
        from agents.bench.env import VECTOR_SIZES, bench_vector_env

        result = bench_vector_env(num_envs=args.num_envs or VECTOR_SIZES, steps=args.steps,
                                  repeats=args.repeats or 5)
    elif args.target == "env":
        from agents.bench.env import bench_env

        result = bench_env(steps=args.steps, repeats=args.repeats or 5, n_beams=args.n_beams)
    elif args.target == "planners" and args.diff:
        from agents.bench.planners import bench_diff_steps

        result = bench_diff_steps(repeats=args.repeats or 3)
    elif args.target == "planners":
        from agents.bench.planners import run_planner_bench

        result = run_planner_bench()
    else:
        from agents.bench.train import bench_train

        result = bench_train(env_id=args.env, timesteps=args.timesteps,
                             repeats=args.repeats or 1, guided=args.guided)
    _print_result(result, args.json)
    return 0


def add_bench(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser("bench", help="speed benchmarks that print numbers")
    parser.add_argument("target", choices=["env", "planners", "train"])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--steps", type=_COUNT, default=20_000, help="env steps per run (env)")
    parser.add_argument("--repeats", type=_COUNT, default=None,
                        help="runs per env, medians reported (default: env 5, train 1, "
                             "planners --diff 3: the fastest run of each step)")
    parser.add_argument("--n-beams", type=_COUNT, default=32, help="lidar beams (env)")
    parser.add_argument("--env", default="IAPF-Nav-v0", help="env id (train; env --noise)")
    parser.add_argument("--timesteps", type=_COUNT, default=1_000_000,
                        help="env steps per training command and for the env alone (train)")
    parser.add_argument("--guided", action="store_true",
                        help="time --guided --residual --shield training (train)")
    parser.add_argument("--vector", action="store_true",
                        help="the vector envs: native, sync and CartPole's at each N (env)")
    parser.add_argument("--num-envs", type=_COUNT, nargs="+", default=None, metavar="N",
                        help="vector sizes (env --vector: 1 16 64 256; env --noise: 64)")
    parser.add_argument("--diff", action="store_true",
                        help="planners: IAPF's cost per step on the differential-drive robot "
                             "against the holonomic one (the four standard suites)")
    parser.add_argument("--noise", choices=["realistic", "harsh"], default=None,
                        help="env: the native vector env with sensor_noise (and both noises) "
                             "at this preset against none, on --env, --num-envs N")
    _add_env_kwarg(parser, "the envs of env --noise")
    parser.set_defaults(handler=_bench)


def _demo(args: argparse.Namespace) -> int:
    from agents.evaluation.demo import run_demo

    run_demo(Path(args.out), seed=args.seed)
    return 0


def add_demo(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser("demo", help="one episode drawn to results/episode.png")
    parser.add_argument("--out", default="results", help="output folder")
    parser.add_argument("--seed", type=_SEED, default=0)
    parser.set_defaults(handler=_demo)


_EXTRA_OF_MODULE = {"tqdm": "eval", "matplotlib": "eval", "imageio": "eval",
                    "imageio_ffmpeg": "video", "torch": "rl", "stable_baselines3": "rl",
                    "ray": "ray", "pygame": "render", "pyrvo": "crowd"}


def _missing_extra(error: ImportError) -> str:
    """The error, with the ``pip install`` of the extra that provides the missing module."""
    module = (getattr(error, "name", None) or "").split(".")[0]
    extra = _EXTRA_OF_MODULE.get(module)
    if extra is None or "pip install" in str(error):
        return str(error)
    return f"{error}; install it with: pip install 'iapf-gym[{extra}]'"


def _evaluate(args: argparse.Namespace) -> int:
    from agents.evaluation.harness import evaluate_command

    evaluate_command(args.policy, args.scenario, args.episodes, args.seed, args.workers,
                     args.backend, args.json, progress=not args.no_progress,
                     env_kwargs=_env_kwargs(args))
    return 0


def add_evaluate(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "evaluate", help="run policies on suites over seeds; summary table and JSON records")
    parser.add_argument("--policy", action="append", required=True,
                        help="apf, astar, iapf, dwa, apf-rw, pursuit, pursuit-shield, "
                             "ppo:PATH, rppo:PATH or ppo-guided:PATH (repeatable)")
    parser.add_argument("--scenario", action="append", required=True,
                        help="env id, generator name, scenario JSON file or folder (repeatable)")
    parser.add_argument("--episodes", type=_COUNT, default=20,
                        help="seeds per policy and scenario (at most 100,000 episodes in all)")
    parser.add_argument("--seed", type=_SEED, default=0, help="first seed (then seed+1, ...)")
    parser.add_argument("--workers", type=_COUNT, default=None,
                        help="processes (default and at most: all cores; --backend ray: any)")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--json", default=None, metavar="OUT.json",
                        help="write the records (checked before the first episode; atomic)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_env_kwarg(parser, "every env (gym.make)")
    parser.set_defaults(handler=_evaluate)


def _compare(args: argparse.Namespace) -> int:
    from agents.evaluation.compare import DEFAULT_MODELS, compare_command

    # the default folder is models/ for the holonomic robot, models/diff/ for the diff one
    models = None if args.no_learned else args.models or DEFAULT_MODELS
    return compare_command(args.out, args.episodes, args.seed, args.workers, args.backend,
                           args.policy, progress=not args.no_progress,
                           search=args.search_figure3, tier=args.tier, models=models,
                           env_kwargs=_env_kwargs(args), kinematics=args.kinematics)


def add_compare(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "compare", help="the main job: the paper's Figure 3 and the benchmark of every policy")
    parser.add_argument("--tier", choices=["standard", "hard", "all"], default="standard",
                        help="standard: Figure 3 and the four suites (benchmark.*, the "
                             "default); hard: the five hard suites (benchmark-hard.*) and "
                             "success-vs-difficulty.png; all: both")
    parser.add_argument("--kinematics", choices=["holonomic", "diff"], default="holonomic",
                        help="the robot: diff runs the tier on the differential-drive robot "
                             "(the -Diff ids; the hard suites with kinematics=diff), with the "
                             "models of models/diff, into OUT/diff/ and OUT/figure3-diff.png")
    parser.add_argument("--out", default="results",
                        help="output folder (written only when every episode ran)")
    parser.add_argument("--episodes", type=_COUNT, default=None,
                        help="benchmark seeds per suite and policy (default: 50)")
    parser.add_argument("--seed", type=_SEED, default=None,
                        help="first benchmark seed (default: 10000)")
    parser.add_argument("--workers", type=_COUNT, default=None,
                        help="processes (default: all cores)")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    chosen = parser.add_mutually_exclusive_group()
    chosen.add_argument("--policy", action="append", default=None,
                        help="benchmark only these, repeatable (default: apf, astar, iapf, dwa, "
                             "apf-rw and every learned model in --models)")
    chosen.add_argument("--models", type=_folder, default=None, metavar="DIR",
                        help="the learned models benchmarked: every model zip in DIR but "
                             "*_best.zip, as ppo-guided:PATH or ppo:PATH (default: models)")
    chosen.add_argument("--no-learned", action="store_true",
                        help="benchmark the scripted policies only")
    parser.add_argument("--search-figure3", action="store_true",
                        help="rerun the search for the Figure 3 setting and print it")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_env_kwarg(parser, "every env, Figure 3's too")
    parser.set_defaults(handler=_compare)


def _render(args: argparse.Namespace) -> int:
    from agents.evaluation.render import render_command

    render_command(args.policy, args.scenario, args.seed, args.out, args.potential,
                   env_kwargs=_env_kwargs(args))
    return 0


def add_render(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser(
        "render", help="one episode to a PNG, or a GIF / MP4 animation (by extension)")
    parser.add_argument("--policy", required=True,
                        help="apf, astar, iapf, dwa, apf-rw, pursuit, pursuit-shield, "
                             "ppo:PATH, rppo:PATH or ppo-guided:PATH")
    parser.add_argument("--scenario", default="IAPF-Nav-v0",
                        help="env id, generator name or scenario JSON file")
    parser.add_argument("--seed", type=_SEED, default=0)
    parser.add_argument("--out", required=True,
                        help="FILE.png, FILE.gif or FILE.mp4 (MP4: the video extra)")
    parser.add_argument("--potential", action="store_true",
                        help="draw the APF potential (eq. 9) as a heat map")
    _add_env_kwarg(parser, "the episode's env")
    parser.set_defaults(handler=_render)


def _train(args: argparse.Namespace) -> int:
    from agents.rl.config import PPOConfig, parse_env_mixture, parse_settings
    from agents.rl.train import train_ppo

    mixture = parse_env_mixture(args.env or ["IAPF-Nav-v0"])
    env_kwargs = _env_kwargs(args)
    config = PPOConfig(guided=args.guided or args.residual or args.shield,
                       residual=args.residual, shield=args.shield,
                       frame_stack=args.frame_stack,
                       algo="recurrent_ppo" if args.recurrent else "ppo",
                       curriculum=args.curriculum)
    config = config.replace(**parse_settings(args.set or []))
    try:
        result = train_ppo(
            env_id=mixture[0][0] if len(mixture) == 1 else mixture, timesteps=args.timesteps,
            config=config,
            n_envs=args.n_envs, seed=args.seed,
            out=Path(args.out), vec_env="dummy" if args.dummy else args.vec,
            progress_bar=not args.no_progress_bar,
            tensorboard_log=None if args.tensorboard_log == "" else args.tensorboard_log,
            evaluate=not args.no_eval, max_wall_s=args.max_wall_s, init=args.init,
            command=args.command_line, env_kwargs=env_kwargs)
    except (ValueError, FileNotFoundError) as error:  # a refusal: one line whatever it quotes
        return _fail("train", " ".join(str(error).split()), 2)
    except OSError as error:  # while writing (a full disk): the message says what was kept
        where = f" ({error.filename})" if error.filename else ""
        return _fail("train", f"{error.strerror or error}{where}", 1)
    print(f"saved {result.path} ({result.timesteps:,} steps, {result.wall_time_s / 60:.1f} min); "
          f"record {result.path.with_suffix('.md')}")
    return 0


def add_train(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = subparsers.add_parser("train", help="train a learned policy (PPO) on an env")
    parser.add_argument("--algo", choices=["ppo"], default="ppo")
    parser.add_argument("--env", action="append", default=None,
                        help="registered env id; repeat it or give ID:WEIGHT,ID:WEIGHT for a "
                             "mixture (workers split by weight; default IAPF-Nav-v0)")
    parser.add_argument("--guided", action="store_true",
                        help="ppo-guided: the policy also sees IAPF's global layer's lookahead "
                             "point (one global layer per env, on every --vec)")
    parser.add_argument("--residual", action="store_true",
                        help="with --guided (implied): the action is a residual on the pursuit "
                             "of the lookahead point")
    parser.add_argument("--shield", action="store_true",
                        help="with --guided (implied): the action passes through IAPF's safety "
                             "filter, in training and evaluation")
    parser.add_argument("--frame-stack", type=_COUNT, default=1, metavar="K",
                        help="the policy sees the last K observations (default 1: none)")
    parser.add_argument("--recurrent", action="store_true",
                        help="sb3-contrib RecurrentPPO (LSTM) instead of PPO")
    parser.add_argument("--curriculum", choices=["none", "learnability"], default="none",
                        help="with a mixture: draw each episode's suite by p(1-p) of its recent "
                             "success (default none)")
    parser.add_argument("--set", action="append", default=None, metavar="KEY=VALUE",
                        help="override a PPOConfig field (agents/rl/config.py), e.g. "
                             "log_std_init=-1.0 or net_arch=[256,256]; repeatable")
    parser.add_argument("--init", default=None, metavar="MODEL.zip",
                        help="start from this model's network and optimiser (same settings; "
                             "a continued run)")
    parser.add_argument("--timesteps", type=_COUNT, default=1_000_000,
                        help="env steps in total")
    parser.add_argument("--n-envs", type=_COUNT, default=None,
                        help="parallel envs (default: PPOConfig's, 256)")
    parser.add_argument("--seed", type=_SEED, default=0, help="in [0, 999999]")
    parser.add_argument("--out", default="models/ppo_iapf_nav.zip", help="model path (.zip)")
    parser.add_argument("--vec", choices=["native", "dummy", "subproc"], default="native",
                        help="vector env: the native batched one (default), DummyVecEnv or "
                             "SubprocVecEnv over single envs")
    parser.add_argument("--dummy", action="store_true", help="the same as --vec dummy")
    parser.add_argument("--tensorboard-log", default="runs",
                        help="TensorBoard folder ('' for none)")
    parser.add_argument("--no-eval", action="store_true",
                        help="skip the periodic held-out evaluation")
    parser.add_argument("--no-progress-bar", action="store_true")
    parser.add_argument("--max-wall-s", type=_positive_float, default=None,
                        help="stop after this many seconds of wall time")
    _add_env_kwarg(parser, "every training and evaluation env")
    parser.set_defaults(handler=_train)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="iapf-nav", description="iapf-gym: APF, A*, IAPF and PPO on one benchmark")
    subparsers = parser.add_subparsers(dest="command", required=True)
    add_bench(subparsers)
    add_demo(subparsers)
    add_evaluate(subparsers)
    add_compare(subparsers)
    add_render(subparsers)
    add_train(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``iapf-nav`` console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help, or a parse error already printed on one line
        return done.code if isinstance(done.code, int) else 2
    args.command_line = " ".join(["iapf-nav", *(sys.argv[1:] if argv is None else argv)])
    try:
        return int(args.handler(args))
    except (ValueError, FileNotFoundError) as error:
        return _fail(args.command, str(error), 2)
    except ImportError as error:
        return _fail(args.command, _missing_extra(error), 2)
    except OSError as error:  # while writing (the paths were checked before any work)
        return _fail(args.command, f"{error.strerror or error} ({error.filename})", 1)


def _fail(command: str, message: str, status: int) -> int:
    print(f"iapf-nav {command}: error: {message}", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
