"""Learned policies evaluated in batches: every episode of a policy and suite in one native
vector env, one forward pass per step for all of them.

:func:`run_batch` runs the :class:`~agents.evaluation.harness.EpisodeTask` s of one learned
policy (``ppo:``, ``rppo:``, ``ppo-guided:``) on one suite as the envs of one
:class:`iapf_gym.vector.IAPFNavVectorEnv` (``autoreset_mode=DISABLED``): env ``i`` is reset
with task ``i``'s seed (and pinned scenario), which makes it, step for step, the episode of
``gym.make(suite)`` reset with that seed; at each step the model sees the latest observation of
every episode still running, as one batch. Each episode gives the same
:class:`~agents.evaluation.harness.EpisodeRecord`, bit for bit, as
:func:`~agents.evaluation.harness.run_episode` (tested for every kind of shipped model), except
``compute_ms_per_step``, which is a wall time.

Exactly the same records
------------------------
A batched forward pass is not, in general, the same arithmetic as N forward passes of one
observation: torch runs a ``Linear`` on one row as a matrix-vector product (BLAS ``gemv``) and on
N rows as a matrix product (``gemm``), which sums in another order, so the actions differ in
their last bits and the trajectories drift apart. While a batch is evaluated,
:func:`row_exact_linear` (a ``TorchFunctionMode``) computes every ``torch.nn.functional.linear``
of N rows as N independent one-row products in one batched call (``torch.baddbmm`` of
``(N, 1, in)`` by the weight broadcast to ``(N, in, out)``), which torch and its BLAS compute
with the one-row kernel; a layer for which that does not reproduce the one-row result bit for
bit (checked once per layer on random rows: the small action head, whose one-row product torch
runs through another kernel) is computed one row at a time. The LSTM of a recurrent model is
already row-exact in a batch (torch's own kernel; tested), and so is every elementwise step.
The frame stack, the recurrent state (each episode's rows of the LSTM state, with
``episode_start`` set at its first step) and the guided policy's global layer and shield (one
:class:`agents.rl.guided.Guide` and :class:`agents.planners.safety.SafetyShield` per episode)
are kept per episode exactly as the one-episode policies keep them.

Episodes that have ended are *parked*: reset to :data:`PARKED`, an empty world in which the
robot, commanded to stand still, touches nothing, so it costs the vector env almost nothing
until the batch's last episode ends. Their rows take no part in the forward pass.

Compute time
------------
``compute_ms_per_step`` of a batched episode is its share of the policy's wall time: every
batched step (the frame stack, the forward pass, the clipping) is divided equally among the
episodes that step served, and what is done for one episode alone (the guided policy's layer
and shield, its reset hook) is counted to that episode; over the episode's steps, as for one
episode at a time. It is therefore much smaller than one at a time, where every step pays the
whole of a forward pass and stable-baselines3's per-call overhead; it is the cost per step of
a batched deployment, not of a single robot.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from agents.evaluation.harness import (
    EpisodeResult,
    EpisodeTask,
    Suite,
    episode_result,
)
from iapf_gym.scenario import Scenario

__all__ = [
    "LEARNED_PREFIXES",
    "MAX_BATCH",
    "PARKED",
    "BatchedModel",
    "BatchedPolicy",
    "is_learned",
    "job_label",
    "plan_jobs",
    "row_exact_linear",
    "run_batch",
    "run_job",
]

LEARNED_PREFIXES = ("ppo:", "rppo:", "ppo-guided:")
#: episodes per vector env at most: a policy and suite with more run in several batches
MAX_BATCH = 256
#: where an ended episode's env waits for the batch's last one: no obstacle, a goal out of
#: reach of a robot that stands still, and a step limit no batch reaches
PARKED = Scenario(name="parked", size=(20.0, 20.0), robot_radius=0.2, start=(10.0, 10.0),
                  goal=(18.0, 18.0), max_steps=10**9)


def is_learned(spec: str) -> bool:
    """Whether ``spec`` names a learned model (evaluated in batches by :func:`run_batch`)."""
    return spec.startswith(LEARNED_PREFIXES)


# -- a forward pass of N rows with the arithmetic of N passes of one row -----------------------
_BATCHED_EXACT: dict[int, tuple[weakref.ref[Any], bool]] = {}
_CHECK_ROWS = (2, 5, 64, MAX_BATCH)


def _one_row_each(x: Any, weight: Any, bias: Any) -> Any:
    import torch
    import torch.nn.functional as F

    return torch.cat([F.linear(x[index:index + 1], weight, bias) for index in range(len(x))])


def _batched_rows(x: Any, weight: Any, bias: Any) -> Any:
    import torch

    rows = x.unsqueeze(1)
    weights = weight.t().expand(len(x), -1, -1)
    if bias is None:
        return torch.bmm(rows, weights).squeeze(1)
    return torch.baddbmm(bias.expand(len(x), 1, -1), rows, weights).squeeze(1)


def _batched_is_exact(weight: Any, bias: Any) -> bool:
    """Whether :func:`_batched_rows` gives :func:`_one_row_each`'s bits for this layer, on
    random rows of several batch sizes (cached per weight tensor)."""
    import torch

    cached = _BATCHED_EXACT.get(id(weight))
    if cached is not None and cached[0]() is weight:
        return cached[1]
    generator = torch.Generator().manual_seed(0)
    exact = True
    with torch.no_grad():
        for count in _CHECK_ROWS:
            x = torch.randn(count, weight.shape[1], generator=generator, dtype=weight.dtype)
            if not torch.equal(_batched_rows(x, weight, bias), _one_row_each(x, weight, bias)):
                exact = False
                break
    _BATCHED_EXACT[id(weight)] = (weakref.ref(weight), exact)
    return exact


def _row_exact_linear(x: Any, weight: Any, bias: Any = None) -> Any:
    if _batched_is_exact(weight, bias):
        return _batched_rows(x, weight, bias)
    return _one_row_each(x, weight, bias)


_MODE: type | None = None


def row_exact_linear() -> Any:
    """A context (a ``TorchFunctionMode``) in which every ``torch.nn.functional.linear`` of a
    2-D input of several rows computes each row as a one-row input would (see the module
    docstring)."""
    global _MODE
    if _MODE is None:
        import torch
        from torch.overrides import TorchFunctionMode

        linear = torch.nn.functional.linear

        class RowExactLinear(TorchFunctionMode):
            def __torch_function__(self, func: Callable[..., Any], types: Any,
                                   args: Sequence[Any] = (),
                                   kwargs: Mapping[str, Any] | None = None) -> Any:
                kwargs = dict(kwargs or {})
                if func is linear and args and args[0].dim() == 2 and args[0].shape[0] > 1:
                    weight = args[1] if len(args) > 1 else kwargs.pop("weight")
                    bias = args[2] if len(args) > 2 else kwargs.pop("bias", None)
                    return _row_exact_linear(args[0], weight, bias)
                return func(*args, **kwargs)

        _MODE = RowExactLinear
    return _MODE()


# -- learned policies on many episodes at once ------------------------------------------------
class BatchedModel:
    """A PPO or recurrent PPO model acting on ``n`` episodes, each with its own frame stack and
    recurrent state, as :class:`agents.rl.memory.EpisodeRunner` keeps them for one.

    :param model: the loaded model.
    :param meta: how it runs (:class:`agents.rl.memory.PolicyMeta`).
    :param size: entries of one (un-stacked) model input.
    :param n: episodes.
    """

    def __init__(self, model: Any, meta: Any, size: int, n: int) -> None:
        from agents.rl.memory import FrameStack

        self.model = model
        self.meta = meta
        self.stack = FrameStack(n, size, meta.frame_stack)
        self.begun = np.zeros(n, dtype=bool)  # the episode's first input has been fed
        self.fresh = np.ones(n, dtype=bool)  # its next forward pass is its first
        self.state: tuple[np.ndarray, np.ndarray] | None = None
        if meta.recurrent:
            layers, _, hidden = model.policy.lstm_hidden_state_shape
            self.state = (np.zeros((layers, n, hidden), np.float32),
                          np.zeros((layers, n, hidden), np.float32))

    def start(self, index: int) -> None:
        """Episode ``index`` starts: its memory is cleared at its first :meth:`feed`."""
        self.begun[index] = False
        self.fresh[index] = True
        if self.state is not None:
            self.state[0][:, index] = 0.0
            self.state[1][:, index] = 0.0

    def feed(self, index: int, observation: np.ndarray) -> None:
        """Episode ``index``'s next model input (its first after :meth:`start` begins the
        stack, older frames zero)."""
        if self.begun[index]:
            self.stack.push(index, np.asarray(observation, np.float32))
        else:
            self.stack.reset(index, np.asarray(observation, np.float32))
            self.begun[index] = True

    def act(self, rows: np.ndarray) -> np.ndarray:
        """Actions (len(rows), 2), float32 in [-1, 1], for the episodes ``rows``: one forward
        pass (:func:`row_exact_linear`); advances their recurrent state."""
        inputs = self.stack.buffer[rows]
        with row_exact_linear():
            if self.state is None:
                action, _ = self.model.predict(inputs, deterministic=True)
            else:
                state = (self.state[0][:, rows], self.state[1][:, rows])
                action, state = self.model.predict(
                    inputs, state=state, episode_start=self.fresh[rows].astype(np.float32),
                    deterministic=True)
                self.state[0][:, rows] = state[0]
                self.state[1][:, rows] = state[1]
                self.fresh[rows] = False
        return np.clip(np.asarray(action, dtype=np.float32).reshape(len(rows), -1), -1.0, 1.0)


class BatchedPolicy:
    """``ppo:PATH``, ``rppo:PATH`` or ``ppo-guided:PATH`` on ``n`` episodes: what
    :class:`agents.rl.loading.PPOPolicy` and :class:`agents.rl.guided.GuidedPPOPolicy` do for
    one, with one batched forward pass per step.

    :param spec: the policy spec.
    :param n: episodes.
    :param size: entries of one env observation.
    """

    def __init__(self, spec: str, n: int, size: int) -> None:
        from agents.evaluation.harness import make_policy

        single = make_policy(spec)  # the loaded (cached) model and its record, checked
        self.guided = spec.startswith("ppo-guided:")
        self.n = n
        self.guides: list[Any] = []
        self.shields: list[Any] | None = None
        self.residual = False
        extra = 0
        if self.guided:
            from agents.planners.safety import SafetyShield
            from agents.rl.guided import GUIDE_SIZE, Guide

            params = single.guide.params
            self.guides = [Guide(params) for _ in range(n)]
            self.residual = single.residual
            if single.shield is not None:
                self.shields = [SafetyShield(single.shield.params) for _ in range(n)]
            extra = GUIDE_SIZE
        self.runner = BatchedModel(single.model, single.meta, size + extra, n)
        self._features: list[np.ndarray | None] = [None] * n

    def reset(self, index: int, info: Mapping[str, Any]) -> None:
        """Episode ``index`` starts (``policy.reset(info)``)."""
        if self.guided:
            guide = self.guides[index]
            guide.reset(info)
            if self.shields is not None and guide.episode is not None:
                self.shields[index].reset(guide.episode)
        self.runner.start(index)

    def act(self, rows: np.ndarray, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Actions (len(rows), 2) for the episodes ``rows`` at their ``observations``, and the
        wall time [ns] each episode is charged (see the module docstring)."""
        own = np.zeros(len(rows), dtype=np.int64)
        if self.guided:
            for position, (index, observation) in enumerate(zip(rows.tolist(), observations,
                                                                strict=True)):
                began = time.perf_counter_ns()
                flat = np.asarray(observation, dtype=np.float32).reshape(-1)
                features = self.guides[index].features(flat)
                self._features[index] = features
                self.runner.feed(index, np.concatenate([flat, features]))
                own[position] += time.perf_counter_ns() - began
            began = time.perf_counter_ns()
            actions = self.runner.act(rows)
            shared = time.perf_counter_ns() - began
            out = np.empty((len(rows), 2), dtype=np.float64)
            for position, index in enumerate(rows.tolist()):
                began = time.perf_counter_ns()
                action: np.ndarray = actions[position]
                if self.residual:
                    from agents.rl.guided import residual_action

                    action = residual_action(self._features[index], action)
                if self.shields is not None:
                    from agents.rl.guided import shielded_action

                    action = shielded_action(self.guides[index], self.shields[index], action)
                out[position] = np.asarray(action).reshape(2)
                own[position] += time.perf_counter_ns() - began
        else:
            began = time.perf_counter_ns()
            for index, observation in zip(rows.tolist(), observations, strict=True):
                self.runner.feed(index, np.asarray(observation, dtype=np.float32).reshape(-1))
            out = self.runner.act(rows).astype(np.float64)
            shared = time.perf_counter_ns() - began
        return out, own + shared // len(rows)

    def plans(self, index: int) -> tuple[np.ndarray, ...]:
        """Waypoints of every plan episode ``index``'s global layer made (guided only)."""
        if not self.guided:
            return ()
        return tuple(np.asarray(plan.waypoints).reshape(-1, 2)
                     for plan in self.guides[index].layer.plans if plan.found)


class ScriptedBatch:
    """A scripted policy (``apf``, ``iapf``, ...) on ``n`` episodes: a fresh policy object per
    episode, each stepped on its own observation, as one at a time; only the env is batched.

    :param spec: the policy spec.
    :param n: episodes.
    """

    def __init__(self, spec: str, n: int) -> None:
        from agents.evaluation.harness import make_policy

        self.policies = [make_policy(spec) for _ in range(n)]

    def reset(self, index: int, info: Mapping[str, Any]) -> None:
        """Episode ``index`` starts (``policy.reset(info)``)."""
        self.policies[index].reset(info)

    def act(self, rows: np.ndarray, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each episode's ``predict`` at its observation, and the wall time [ns] of each."""
        out = np.empty((len(rows), 2), dtype=np.float64)
        own = np.zeros(len(rows), dtype=np.int64)
        for position, index in enumerate(rows.tolist()):
            began = time.perf_counter_ns()
            action, _ = self.policies[index].predict(observations[position], deterministic=True)
            own[position] = time.perf_counter_ns() - began
            out[position] = np.asarray(action).reshape(2)
        return out, own

    def plans(self, index: int) -> tuple[np.ndarray, ...]:
        """Waypoints of every plan episode ``index``'s policy made (planning policies only)."""
        return tuple(np.asarray(plan.waypoints).reshape(-1, 2)
                     for plan in getattr(self.policies[index], "plans", ()) if plan.found)


# -- the batch ---------------------------------------------------------------------------------
def _env_info(infos: Mapping[str, Any], index: int) -> dict[str, Any]:
    """Env ``index``'s entries of a batched info (those its masks mark), as a single env's."""
    row: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_") or not infos[f"_{key}"][index]:
            continue
        if isinstance(value, Mapping):
            row[key] = _env_info(value, index)
        else:
            item = value[index]
            row[key] = item.item() if isinstance(item, np.generic) else item
    return row


def _make_vector_env(suite: Suite, n: int) -> Any:
    from gymnasium.vector import AutoresetMode

    return gym.make_vec(suite.env_id, num_envs=n, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.DISABLED, **suite.make_kwargs())


def run_batch(tasks: Sequence[EpisodeTask]) -> list[EpisodeResult]:
    """Run the tasks, which share one learned policy, suite and ``keep_trajectory``, as one
    batch (see the module docstring); the results in task order, each equal to
    :func:`~agents.evaluation.harness.run_episode`'s but for ``compute_ms_per_step``. A
    module-level function, so worker processes can run it.

    :raises ValueError: tasks that do not share a learned policy, suite and
        ``keep_trajectory``, or more than :data:`MAX_BATCH` of them.
    """
    if not tasks:
        return []
    first = tasks[0]
    if any((t.policy, t.suite, t.keep_trajectory)
           != (first.policy, first.suite, first.keep_trajectory) for t in tasks):
        raise ValueError("tasks: expected one policy, suite and keep_trajectory, got several")
    if len(tasks) > MAX_BATCH:
        raise ValueError(f"tasks: expected at most {MAX_BATCH}, got {len(tasks)}")
    n = len(tasks)
    env = _make_vector_env(first.suite, n)
    try:
        options = None
        if first.suite.scenario_json is not None:
            options = {"scenario": Scenario.from_json(first.suite.scenario_json)}
        observations, infos = env.reset(seed=[t.seed for t in tasks], options=options)
        size = int(env.single_observation_space.shape[0])
        policy: BatchedPolicy | ScriptedBatch = (
            BatchedPolicy(first.policy, n, size) if is_learned(first.policy)
            else ScriptedBatch(first.policy, n))
        scenarios: list[Scenario] = list(infos["scenario"])
        dt = [float(value) for value in infos["dt"]]
        max_speed = [float(value) for value in infos["max_speed"]]
        compute_ns = np.zeros(n, dtype=np.int64)
        positions: list[list[np.ndarray]] = []
        movers: list[list[np.ndarray]] = []
        static_counts = [len(s.obstacle_array(moving=False)) for s in scenarios]
        has_movers = [count < len(s.obstacles) for count, s in zip(static_counts, scenarios,
                                                                   strict=True)]
        for index in range(n):
            info = _env_info(infos, index)
            began = time.perf_counter_ns()
            policy.reset(index, info)
            compute_ns[index] = time.perf_counter_ns() - began
            positions.append([np.asarray(info["position"], dtype=np.float64)])
            movers.append([env.ground_truth_obstacles(index)[static_counts[index]:, :2]]
                          if has_movers[index] else [])
        running = np.ones(n, dtype=bool)
        final: list[dict[str, Any]] = [{} for _ in range(n)]
        actions = np.zeros((n, 2), dtype=np.float64)
        while running.any():
            rows = np.flatnonzero(running)
            chosen, charged = policy.act(rows, observations[rows])
            compute_ns[rows] += charged
            actions[:] = 0.0
            actions[rows] = chosen
            observations, _, terminated, truncated, infos = env.step(actions)
            for index in rows.tolist():
                positions[index].append(np.asarray(infos["position"][index], dtype=np.float64))
                if has_movers[index]:
                    movers[index].append(
                        env.ground_truth_obstacles(index)[static_counts[index]:, :2])
            done = (terminated | truncated) & running
            parked = terminated | truncated  # ended now, or a parked env's (unreachable) limit
            for index in np.flatnonzero(done).tolist():
                final[index] = {"is_success": bool(infos["is_success"][index]),
                                "collision": bool(infos["collision"][index]),
                                "distance_to_goal": float(infos["distance_to_goal"][index])}
            running &= ~done
            if parked.any() and running.any():
                observations, _ = env.reset(options={
                    "scenario": [PARKED if ended else None for ended in parked.tolist()],
                    "reset_mask": parked})
    finally:
        env.close()
    return [episode_result(task, scenarios[index], dt[index], positions[index], movers[index],
                    has_movers[index], final[index], int(compute_ns[index]),
                    policy.plans(index), max_speed[index])
            for index, task in enumerate(tasks)]


# -- jobs for the workers ----------------------------------------------------------------------
def plan_jobs(tasks: Sequence[EpisodeTask], batched: bool = True) -> list[list[int]]:
    """The tasks (by index) cut into the jobs :func:`run_job` runs.

    ``batched``: the tasks of each policy on each suite (and ``keep_trajectory``) as batches
    of at most :data:`MAX_BATCH`, the learned policies' first and then suite by suite (so that
    a worker's next batch mostly meets scenarios it has already measured). Without it, every
    task is its own job, grouped by scenario (suite, then seed), as the harness ran them
    before batching.
    """
    suite_rank: dict[Suite, int] = {}
    for task in tasks:
        suite_rank.setdefault(task.suite, len(suite_rank))
    if not batched:
        order = sorted(range(len(tasks)),
                       key=lambda index: (suite_rank[tasks[index].suite], tasks[index].seed))
        return [[index] for index in order]
    groups: dict[tuple[str, Suite, bool], list[int]] = {}
    for index, task in enumerate(tasks):
        groups.setdefault((task.policy, task.suite, task.keep_trajectory), []).append(index)
    keys = sorted(groups, key=lambda key: (not is_learned(key[0]), suite_rank[key[1]]))
    return [groups[key][start:start + MAX_BATCH] for key in keys
            for start in range(0, len(groups[key]), MAX_BATCH)]


def run_job(job: Sequence[EpisodeTask]) -> list[EpisodeResult]:
    """One job of :func:`plan_jobs`: a batch (:func:`run_batch`), or one episode alone
    (:func:`~agents.evaluation.harness.run_episode`)."""
    from agents.evaluation.harness import run_episode

    if len(job) > 1:
        return run_batch(job)
    return [run_episode(task) for task in job]


def job_label(job: Sequence[EpisodeTask]) -> str:
    """What a job runs, for the progress bar: ``policy on suite``."""
    policies = sorted({task.policy for task in job})
    suites = sorted({task.suite.label for task in job})
    return f"{', '.join(policies)} on {', '.join(suites)}"
