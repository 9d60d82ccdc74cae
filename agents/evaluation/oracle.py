"""How often a collision with a mover is unavoidable: two oracles that know the movers' future.

A scenario whose movers do not see the robot (every suite but ``crowd_sees_robot``) fixes the
movers' whole future: :func:`mover_tracks` computes it without a robot (the linear movers'
reflections and the ORCA crowd, :class:`iapf_gym.crowd.Crowd`, exactly as the world steps
them). Against that future, two bounds on what any planner could do:

* :func:`cornered_at`, a *lower* bound on unavoidable collisions: the robot's reachable set at
  time t lies in the disk of radius ``max_speed * t`` about its start; if one mover's disk
  (grown by the robot's radius) covers that whole disk at some sample, every trajectory meets it
  there. Sound, and weak: a mover's disk covers the reachable disk only while that is smaller
  than the mover, i.e. in the first ``(r_robot + r_mover) / max_speed`` seconds (about 0.5 s),
  which :func:`iapf_gym.generators.movers_clear_of_start` rules out for every crowd suite. The
  crowd suites therefore have no cornered episode by construction, and this bound says so.
* :func:`space_time_search`, an *upper* bound: a breadth-first search over time of every cell of
  a lattice the robot can be in at each control step without touching anything, from the start
  until some cell is within the goal tolerance (the robot reaches the goal) or none is left
  (no lattice trajectory survives), within the episode's step limit. The lattice's cells are
  ``h = max_speed * dt / sqrt(2)`` apart with the start on a node, so each of the 8 moves to a
  neighbour (or staying) is a constant velocity of at most ``max_speed`` for one step. A cell is
  free at step k when its centre clears every static obstacle and wall by the robot radius plus
  ``max_speed * dt / 2`` and every mover j, at its sampled position, by the sum of the radii plus
  ``(max_speed + s_j) * dt / 2`` (s_j its top speed), each plus :data:`ACTUATION_SLACK`: with both
  ends of a move free, the whole move is (the two approach each other at most at
  ``max_speed + s_j``, so in each half of the step the gap shrinks by less than that margin).
  A path found is therefore a collision-free trajectory the env's robot can drive (the
  actuation delay of one physics step moves it at most 0.01 m off the lattice, inside the
  slack; ``tests/evaluation/test_oracle.py`` replays such paths in the env); an episode where
  the search finds none is *possibly* unwinnable, an upper bound on the truly unwinnable ones.

The robot modelled is the holonomic one without an acceleration limit (the env's default).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from iapf_gym.scenario import Scenario

__all__ = [
    "ACTUATION_SLACK",
    "MoverFuture",
    "SearchResult",
    "cornered_at",
    "main",
    "mover_speeds",
    "mover_tracks",
    "oracle_rates",
    "oracle_summary",
    "space_time_search",
]

ACTUATION_SLACK = 0.02  # [m] kept beyond the margins: the actuation delay moves the robot 0.01 m
FloatArray = NDArray[np.float64]


def _movers(scenario: Scenario) -> list:
    return [o for o in scenario.obstacles if o.moving]


def mover_speeds(scenario: Scenario) -> FloatArray:
    """Each mover's top speed [m/s], (K,): ``|velocity|`` for linear and ORCA movers alike."""
    return np.array([math.hypot(*o.velocity) for o in _movers(scenario)], dtype=np.float64)


class MoverFuture:
    """The movers' future one control step at a time, computed without a robot: linear movers
    mirrored off the walls (as :meth:`iapf_gym.world.World._reflect_moving` does), crowd movers
    steered by ORCA (:class:`iapf_gym.crowd.Crowd`, told the robot stands at its start, which
    it ignores when it does not see the robot).

    :raises ValueError: if the movers see the robot (their future then depends on it).
    """

    def __init__(self, scenario: Scenario, dt: float = 0.1) -> None:
        if scenario.crowd is not None and scenario.crowd.sees_robot:
            raise ValueError("scenario: expected movers that do not see the robot "
                             "(crowd.sees_robot false), got sees_robot true: their future "
                             "depends on the robot")
        movers = _movers(scenario)
        self.dt = float(dt)
        self.start = np.asarray(scenario.start, dtype=np.float64)
        self.positions = np.array([o.center for o in movers], dtype=np.float64).reshape(-1, 2)
        self.velocities = np.array([o.velocity for o in movers], dtype=np.float64).reshape(-1, 2)
        radii = np.array([o.radius for o in movers], dtype=np.float64)
        self.low = radii[:, None]
        self.high = np.asarray(scenario.size)[None, :] - radii[:, None]
        self.crowd = None
        if any(o.goals for o in movers):
            from iapf_gym.crowd import Crowd

            self.crowd = Crowd(scenario, dt)
        #: the centres at every step so far, (K, 2) each; [0] is the start
        self.samples: list[FloatArray] = [self.positions.copy()]

    def at(self, step: int) -> FloatArray:
        """The movers' centres after ``step`` control steps, (K, 2) [m]."""
        while len(self.samples) <= step:
            if self.crowd is not None:
                self.velocities = self.crowd.velocities(self.positions, self.velocities,
                                                        self.start, np.zeros(2))
            moved = self.positions + self.velocities * self.dt
            below, above = moved < self.low, moved > self.high
            self.positions = np.where(below, 2.0 * self.low - moved,
                                      np.where(above, 2.0 * self.high - moved, moved))
            self.velocities = np.where(below | above, -self.velocities, self.velocities)
            self.samples.append(self.positions.copy())
        return self.samples[step]

    def tracks(self, steps: int) -> FloatArray:
        """The centres at steps ``0 .. steps``, (steps + 1, K, 2) [m]."""
        self.at(steps)
        return np.stack(self.samples[:steps + 1])


def mover_tracks(scenario: Scenario, steps: int, dt: float = 0.1) -> FloatArray:
    """The movers' centres at times ``0, dt, ..., steps * dt``, (steps + 1, K, 2) [m]
    (:class:`MoverFuture`).

    :raises ValueError: if the movers see the robot, or for ``steps < 0``.
    """
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    return MoverFuture(scenario, dt).tracks(steps)


def cornered_at(scenario: Scenario, tracks: FloatArray, dt: float = 0.1, max_speed: float = 1.0
                ) -> float | None:
    """The first time [s] at which one mover's disk, grown by the robot's radius, covers the
    robot's whole reachable disk (radius ``max_speed * t`` about the start): from then on a
    collision is unavoidable. None if that never happens within ``tracks``.

    :param tracks: (T+1, K, 2) the movers' centres at times ``k * dt`` (:func:`mover_tracks`).
    """
    if tracks.shape[1] == 0:
        return None
    radii = np.array([o.radius for o in _movers(scenario)], dtype=np.float64)
    times = np.arange(len(tracks)) * dt
    distance = np.hypot(*(tracks - np.asarray(scenario.start)).transpose(2, 0, 1))  # (T+1, K)
    covered = distance + max_speed * times[:, None] <= radii[None, :] + scenario.robot_radius
    hits = np.flatnonzero(covered.any(axis=1))
    return float(times[hits[0]]) if len(hits) else None


@dataclass(frozen=True)
class SearchResult:
    """What :func:`space_time_search` found.

    :param reaches_goal: a collision-free lattice trajectory reaches the goal in the limit.
    :param steps: the control steps it takes (the fewest), or None.
    :param survives: some collision-free lattice trajectory lasts until the goal or the limit.
    :param last_step: the last step searched (the goal's, the limit, or where none was left).
    :param path: the trajectory's lattice points (steps + 1, 2) [m] when asked for, else None.
    :param tracks: the movers' centres the search met, (last_step + 1, K, 2) [m].
    """

    reaches_goal: bool
    steps: int | None
    survives: bool
    last_step: int
    path: FloatArray | None = None
    tracks: FloatArray | None = None


def _axis(start: float, extent: float, margin: float, cell: float) -> FloatArray:
    """Lattice coordinates along one axis: ``start + cell * i`` within (margin, extent - margin)."""
    first = -math.floor((start - margin) / cell)
    last = math.floor((extent - margin - start) / cell)
    values = start + cell * np.arange(first, last + 1)
    return values[(values > margin) & (values < extent - margin)]


def _stamp(mask: np.ndarray, xs: FloatArray, ys: FloatArray, x: float, y: float, reach: float
           ) -> None:
    """Clear the cells of ``mask`` (rows y, columns x) within ``reach`` of (x, y)."""
    cell = xs[1] - xs[0] if len(xs) > 1 else 1.0
    c0 = max(int(np.searchsorted(xs, x - reach - cell)), 0)
    c1 = int(np.searchsorted(xs, x + reach + cell))
    r0 = max(int(np.searchsorted(ys, y - reach - cell)), 0)
    r1 = int(np.searchsorted(ys, y + reach + cell))
    if c0 >= c1 or r0 >= r1:
        return
    dx = xs[c0:c1][None, :] - x
    dy = ys[r0:r1][:, None] - y
    mask[r0:r1, c0:c1] &= dx * dx + dy * dy > reach * reach


def _grow(front: np.ndarray) -> np.ndarray:
    """Every cell within one 8-connected move of the front (staying included)."""
    grown = front.copy()
    grown[1:, :] |= front[:-1, :]
    grown[:-1, :] |= front[1:, :]
    rows = grown.copy()
    grown[:, 1:] |= rows[:, :-1]
    grown[:, :-1] |= rows[:, 1:]
    return grown


def space_time_search(scenario: Scenario, dt: float = 0.1, max_speed: float = 1.0,
                      max_steps: int | None = None, keep_path: bool = False,
                      tracks: FloatArray | None = None) -> SearchResult:
    """Breadth-first search over time on the lattice of the module docstring.

    :param max_steps: the limit; default the scenario's own (``max_episode_steps``).
    :param keep_path: also return one shortest-time trajectory (keeps every step's front).
    :param tracks: the movers' future (:func:`mover_tracks`), at least ``max_steps + 1`` samples;
        default: computed here, only as far as the search goes.
    """
    limit = scenario.max_episode_steps(max_speed, dt) if max_steps is None else int(max_steps)
    cell = max_speed * dt / math.sqrt(2.0) * (1.0 - 1e-9)  # a diagonal move: max_speed, never more
    half_move = max_speed * dt / 2.0
    robot = scenario.robot_radius
    margin = robot + half_move + ACTUATION_SLACK
    width, height = scenario.size
    sx, sy = scenario.start
    xs, ys = _axis(sx, width, margin, cell), _axis(sy, height, margin, cell)
    free_static = np.ones((len(ys), len(xs)), dtype=bool)
    for x, y, radius in scenario.obstacle_array(moving=False):
        _stamp(free_static, xs, ys, x, y, radius + margin)
    radii = np.array([o.radius for o in _movers(scenario)], dtype=np.float64)
    reach = radii + robot + (max_speed + mover_speeds(scenario)) * dt / 2.0 + ACTUATION_SLACK
    goal_near = ((xs[None, :] - scenario.goal[0]) ** 2 + (ys[:, None] - scenario.goal[1]) ** 2
                 <= (scenario.goal_tolerance - 1e-6) ** 2)
    future = MoverFuture(scenario, dt) if tracks is None else None

    def free_at(step: int) -> np.ndarray:
        mask = free_static.copy()
        if len(radii):
            centres = tracks[step] if future is None else future.at(step)
            for (x, y), r in zip(centres, reach, strict=True):
                _stamp(mask, xs, ys, float(x), float(y), float(r))
        return mask

    column = int(np.argmin(np.abs(xs - sx))) if len(xs) else 0
    row = int(np.argmin(np.abs(ys - sy))) if len(ys) else 0
    front = np.zeros_like(free_static)
    if len(xs) and len(ys) and abs(xs[column] - sx) < 1e-9 and abs(ys[row] - sy) < 1e-9:
        front[row, column] = True
    front &= free_at(0)
    fronts = [np.packbits(front)] if keep_path else []
    step = 0
    while front.any() and not (front & goal_near).any() and step < limit:
        step += 1
        front = _grow(front) & free_at(step)
        if keep_path:
            fronts.append(np.packbits(front))
    reached = bool((front & goal_near).any())
    path = None
    if reached and keep_path:
        shape = front.shape
        here = tuple(int(v) for v in np.argwhere(front & goal_near)[0])
        cells = [here]
        for back in range(step - 1, -1, -1):
            earlier = np.unpackbits(fronts[back], count=front.size).reshape(shape).astype(bool)
            r, c = cells[-1]
            window = earlier[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2]
            dr, dc = (int(v) for v in np.argwhere(window)[0])
            cells.append((max(r - 1, 0) + dr, max(c - 1, 0) + dc))
        cells.reverse()
        path = np.array([(xs[c], ys[r]) for r, c in cells], dtype=np.float64)
    if future is not None:
        tracks = future.tracks(step)
    return SearchResult(reaches_goal=reached, steps=step if reached else None,
                        survives=reached or bool(front.any()), last_step=step, path=path,
                        tracks=tracks[:step + 1] if tracks is not None else None)


def oracle_summary(scenario: Scenario, dt: float = 0.1, max_speed: float = 1.0
                   ) -> dict[str, float | bool | None]:
    """Both oracles on one scenario: ``cornered_at_s`` (lower bound, None: never),
    ``reachable`` and ``steps`` (upper bound: whether, and in how many steps, a collision-free
    lattice trajectory reaches the goal) and ``survivable``."""
    result = space_time_search(scenario, dt, max_speed)
    radii = [o.radius for o in _movers(scenario)]
    # a mover covers the reachable disk only while it is the smaller: within this many steps
    window = math.ceil((max(radii, default=0.0) + scenario.robot_radius) / (max_speed * dt)) + 1
    tracks = result.tracks
    if tracks is None or len(tracks) <= window:
        tracks = mover_tracks(scenario, window, dt)
    return {"cornered_at_s": cornered_at(scenario, tracks, dt, max_speed),
            "reachable": result.reaches_goal, "steps": result.steps,
            "survivable": result.survives}


def oracle_rates(generator: str, episodes: int, seed: int = 10_000, dt: float = 0.1,
                 max_speed: float = 1.0) -> dict[str, Any]:
    """Both oracles over the scenarios of ``generator`` drawn from seeds ``seed .. seed +
    episodes - 1`` (``numpy.random.default_rng(seed)``, as the env's ``reset(seed=...)`` draws
    them): how many are cornered (collision unavoidable, lower bound), how many have no
    collision-free lattice trajectory to the goal (upper bound on the unwinnable) and to the
    limit, and the seeds of each."""
    from iapf_gym.generators import GENERATORS

    if generator not in GENERATORS:
        raise ValueError(f"generator: expected one of {sorted(GENERATORS)}, got {generator!r}")
    cornered, unreached, unsurvivable = [], [], []
    for index in range(episodes):
        scenario = GENERATORS[generator](np.random.default_rng(seed + index))
        summary = oracle_summary(scenario, dt, max_speed)
        if summary["cornered_at_s"] is not None:
            cornered.append(seed + index)
        if not summary["reachable"]:
            unreached.append(seed + index)
        if not summary["survivable"]:
            unsurvivable.append(seed + index)
    return {"generator": generator, "episodes": episodes, "seed": seed,
            "cornered": len(cornered), "no_path_to_goal": len(unreached),
            "no_surviving_path": len(unsurvivable), "cornered_seeds": cornered,
            "no_path_seeds": unreached, "no_surviving_seeds": unsurvivable}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.evaluation.oracle [GENERATOR ...] [--episodes N] [--seed S]``: the
    oracle rates as JSON lines, one per generator (default: the two crowd suites)."""
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="python -m agents.evaluation.oracle",
                                     description=oracle_rates.__doc__)
    parser.add_argument("generators", nargs="*", default=["dense_crowd", "crossing"])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=10_000)
    args = parser.parse_args(argv)
    for name in args.generators:
        print(json.dumps(oracle_rates(name, args.episodes, args.seed)), flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
