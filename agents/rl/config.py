"""Every PPO hyper-parameter and the seed scheme, in one place, with the reason for each value.

Nothing here imports torch or stable-baselines3, so the CLI can build its parser (and the rest
of the project can import ``agents``) without the ``rl`` extra.

Seed scheme
-----------
Three disjoint seed ranges, so that no scenario used to judge the model was trained on:

- test (``iapf-nav compare``, the tests, the README): ``10_000 .. 10_199``
  (:data:`TEST_SEEDS`, the benchmark's seeds from ``agents.evaluation.compare.BENCHMARK_SEED``);
- periodic evaluation during training: ``500_000 .. 500_000 + eval_episodes - 1``
  (:func:`eval_seeds`, :class:`agents.rl.callbacks.HeldOutEval`);
- training, worker ``i`` of a run seeded ``seed``: ``1_000_000 + 1_000 * seed + i`` at its first
  ``reset`` (:func:`training_seed`).

A training worker is reset with its seed once; its later episodes' scenarios continue that
worker's ``np_random`` stream and so never repeat the scenario of a seeded ``reset`` of another
range. ``seed`` must lie in ``[0, 999_999]`` and ``n_envs`` in ``[1, 1_000]`` for the ranges to
stay disjoint; :func:`training_seed` checks it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

# the benchmark's seeds (agents.evaluation.compare.BENCHMARK_SEED onwards), so the scripted
# planners and PPO meet the same scenarios; 200 of them for PPO's own test
TEST_SEEDS: tuple[int, ...] = tuple(range(10_000, 10_200))
EVAL_SEED_START = 500_000
TRAIN_SEED_START = 1_000_000
TRAIN_SEED_STRIDE = 1_000  # seeds per training run: n_envs may not exceed it
#: the network's bounds (PPOConfig's net_arch and lstm_hidden_size): a layer of 10^9 units
#: would take the machine's memory; 4096 x 4096 is 64 MiB of weights
MAX_WIDTH = 4096
MAX_LAYERS = 16
#: PPOConfig.action_head's values
ACTION_HEADS = ("auto", "box", "disk")
#: |log_std_init| at most: exp(20) is already 5e8 times the action range
MAX_LOG_STD = 20.0


def _finite(value: Any) -> bool:
    """A real number (int or float, not a bool) that is finite."""
    return (not isinstance(value, bool) and isinstance(value, (int, float))
            and math.isfinite(value))


def training_seed(seed: int, env_index: int) -> int:
    """The first-reset seed of training worker ``env_index`` in a run seeded ``seed``."""
    if not 0 <= seed < 1_000_000:
        raise ValueError(f"seed: expected an integer in [0, 999999], got {seed}")
    if not 0 <= env_index < TRAIN_SEED_STRIDE:
        raise ValueError(f"env_index: expected an integer in [0, {TRAIN_SEED_STRIDE - 1}], "
                         f"got {env_index}")
    return TRAIN_SEED_START + TRAIN_SEED_STRIDE * seed + env_index


def eval_seeds(count: int) -> tuple[int, ...]:
    """The periodic evaluation's seeds: ``count`` of them, disjoint from test and training."""
    if count < 1:
        raise ValueError(f"count: expected a positive integer, got {count}")
    return tuple(range(EVAL_SEED_START, EVAL_SEED_START + count))


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings for IAPF-Nav (stable-baselines3 names; see ``stable_baselines3.PPO``).

    :param n_steps: rollout length per env. 64 x 256 envs = 16,384 samples per update: the
        native vector env steps 256 envs in one batched call, so the per-call costs of the env,
        of the policy's forward pass and of stable-baselines3's bookkeeping are shared by 256
        samples (``iapf-nav bench train``: 6-8x the old 8 envs x 512 in one run). The value
        function bootstraps the unfinished episodes; 64 steps is 6.4 s of driving.
    :param batch_size: minibatch. 4096: four minibatches per epoch, large enough that a
        gradient step costs little per sample on 2 CPU cores.
    :param n_epochs: passes over each rollout. 3: the update is most of the time left per
        sample once the env is batched; 3 epochs of 4 minibatches (12 gradient steps per
        16k samples) learned as fast per wall-clock second as 10 epochs of 16 in our runs.
    :param learning_rate: Adam step, SB3's default for continuous control.
    :param gamma: discount. 0.99 (a 100-step, 10 s, ~10 m horizon): the dense progress term
        carries the signal over longer distances, so a longer horizon only adds variance.
    :param gae_lambda: SB3's default.
    :param clip_range: SB3's default.
    :param ent_coef: 0: the Gaussian's learned log-std already explores; an entropy bonus
        on a 2-D action keeps it too wide near obstacles, where precision matters.
    :param vf_coef: SB3's default.
    :param max_grad_norm: SB3's default.
    :param log_std_init: initial log-std of the action Gaussian. -0.5 (std 0.6): actions are
        clipped to [-1, 1], and std 1 saturates them half of the time.
    :param net_arch: hidden layers of the policy and of the value net (separate). 128 x 128
        fits 32 lidar ranges plus goal features comfortably and costs little on CPU.
    :param activation: ``"tanh"`` (SB3's default for PPO, smooth actions) or ``"relu"``.
    :param normalize_reward: scale rewards by a running estimate of the return's std
        (``VecNormalize(norm_obs=False)``): the goal (+10) and collision (-10) terms dwarf the
        per-step terms (about 0.1), which makes the value targets badly scaled otherwise.
        Observations are already in [-1, 1] and are not normalised, so the saved model alone
        acts on raw env observations (no statistics file to carry).
    :param goal_features: add the goal's direction (unit vector) and distance to the
        observation inside the policy (:class:`agents.rl.features.GoalFeatures`): the raw goal
        offset is divided by the world's size, so 0.3 m of goal tolerance is 0.012 in
        observation units, too small for an MLP to resolve the direction near the goal.
    :param near_range: [m] with a positive value (and ``goal_features``), the policy also sees
        each beam's nearness ``max(0, 1 - clearance / near_range)``
        (:class:`agents.rl.features.GoalFeatures`): the raw ranges are over 5 m and show the
        last 0.3 m before a touch as 0.06 of an input. 0 (the default): off. ``--init`` from a
        model without them keeps its function: the new inputs' first-layer weights start at 0
        (:func:`agents.rl.graft.graft_parameters`).
    :param world_size: [m] the world size the features extractor assumes to turn the
        observation's goal offset back into metres (the paper's 25 x 20).
    :param torch_threads: torch intra-op threads in the training process. 2: the native vector
        env steps in this process and is idle while PPO updates, so the second core of a
        2-core machine serves the 4096-sample minibatches (training 36,100-38,600 env-steps/s
        against 29,600-31,100 with 1 thread, 400k steps, alternating runs). Use 1 for
        ``vec_env="subproc"`` or two runs side by side on 2 cores.
    :param n_envs: parallel envs (the native vector env's batch, or single-env workers).
        256: where the native env's per-call cost stops mattering (``bench train``).
    :param eval_freq: env steps between periodic evaluations (total over envs). 2M: about two
        minutes of training at the default rate; an evaluation takes a few seconds.
    :param eval_episodes: episodes per periodic evaluation, on :func:`eval_seeds`.
    :param collision_weight: the collision term of the *training* envs' reward
        (``gym.make(env_id, reward_weights=RewardWeights(collision=...))``; the env's own is
        -10). -30: with -10 the first model (1.9M steps) collided in 6.5% of the test
        episodes; a collision then cost hardly more than the goal gains, so cutting corners
        paid. Training only: every evaluation uses the unmodified env and its reward.
    :param time_weight: the time term of the *training* envs' reward (per step; the env's own
        is -0.01). With gamma 0.995 a step's -0.01 is worth -2 over the horizon, a fifth of the
        goal: a memoryless policy circling in a pocket of Clutter loses little by it, while a
        tight gap costs proximity penalties, so it learns to circle. Training only.
    :param proximity_weight: a per-step penalty ``proximity_weight * (1 - clearance /
        proximity_margin)`` while the clearance (nearest lidar range minus
        ``robot_radius``) is under ``proximity_margin``
        (:class:`agents.rl.shaping.ProximityPenalty`), 0 to turn it off. 0.05: about half of
        a step's progress reward at full speed, so passing an obstacle closely costs something
        before it costs a collision, without making narrow gaps unattractive. Training only,
        like ``collision_weight``.
    :param proximity_margin: [m] the clearance below which the proximity penalty applies.
    :param approach_weight: a per-step penalty on the speed toward near returns,
        ``approach_weight * max_i(max(0, v . u_i) * (1 - clearance_i / approach_margin))``
        over the beams ``i`` (velocity ``v`` over the top speed, beam direction ``u_i``;
        :func:`agents.rl.vec.approach_penalty`), 0 (the default) to turn it off. The
        proximity term charges a close pass the same at any speed; this one charges driving
        at an obstacle, the way the trained policy's remaining Clutter collisions happen (at
        full speed, the nearest return closing for several steps). Training only.
    :param approach_margin: [m] the clearance below which the approach penalty applies.
    :param robot_radius: [m] the robot's radius (IAPF-Nav's 0.2), subtracted from the lidar
        range to give the clearance.
    :param lidar_scale: [m] the lidar range per observation unit (IAPF-Nav's ``obs[4:]`` is
        the range over 5 m).
    :param guided: ``ppo-guided`` (:mod:`agents.rl.guided`): the policy also sees IAPF's global
        layer's lookahead point, distance to the path, no-path flag and path length left; the
        layer's parameters are stored in the model zip. Needs single envs (``vec_env`` dummy
        or subproc), one layer per env.
    :param residual: with ``guided``: the action is a residual added to the pursuit of the
        lookahead point (:func:`agents.rl.guided.residual_action`), so the untrained policy
        already follows the global path and PPO learns the local deviations.
    :param shield: with ``guided``: the action passes through IAPF's safety filter
        (:class:`agents.planners.safety.SafetyShield`, default parameters, recorded in the zip)
        in training and evaluation.
    :param frame_stack: the policy sees the last ``frame_stack`` observations
        (``VecFrameStack``; 1: none). Recorded in the zip (:mod:`agents.rl.memory`).
    :param algo: ``"ppo"`` or ``"recurrent_ppo"`` (sb3-contrib ``RecurrentPPO``, an LSTM of
        ``lstm_hidden_size`` units in the actor and in the critic, after the ``net_arch``
        features).
    :param lstm_hidden_size: the recurrent policy's LSTM width.
    :param action_head: ``"box"`` (stable-baselines3's ``MlpPolicy``: an unbounded Gaussian
        mean, each component clipped into [-1, 1] when acting), ``"disk"``
        (:class:`agents.rl.policies.DiskPolicy`: the mean squashed into the unit disk, keeping
        its direction; plain PPO on the holonomic robot only) or ``"auto"``, the default:
        ``"disk"`` where it applies, else ``"box"`` (:meth:`resolve_action_head`; training
        records the head it used). The disk head keeps the direction that the box head's clip
        loses once the mean leaves the box (why, and what it measured: :mod:`agents.rl.policies`).
    :param curriculum: ``"none"`` (each worker keeps its suite) or ``"learnability"``: every
        worker draws the suite of each episode with weight ``p (1 - p)`` (plus a floor), ``p``
        the suite's recent training success (:class:`agents.rl.curriculum.Curriculum`; a
        mixture only).
    """

    n_steps: int = 64
    batch_size: int = 4096
    n_epochs: int = 3
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    log_std_init: float = -0.5
    net_arch: tuple[int, ...] = (128, 128)
    activation: str = "tanh"
    normalize_reward: bool = True
    goal_features: bool = True
    near_range: float = 0.0
    world_size: tuple[float, float] = (25.0, 20.0)
    torch_threads: int = 2
    n_envs: int = 256
    eval_freq: int = 2_000_000
    eval_episodes: int = 50
    collision_weight: float = -30.0
    time_weight: float = -0.01
    proximity_weight: float = 0.05
    proximity_margin: float = 0.3
    approach_weight: float = 0.0
    approach_margin: float = 0.6
    robot_radius: float = 0.2
    lidar_scale: float = 5.0
    guided: bool = False
    residual: bool = False
    shield: bool = False
    frame_stack: int = 1
    algo: str = "ppo"
    lstm_hidden_size: int = 128
    curriculum: str = "none"
    action_head: str = "auto"

    def __post_init__(self) -> None:
        # types first (``--set`` gives whatever JSON it reads, or text), then ranges; every
        # float is finite: an inf learning rate or log-std passed here and ended in NaNs
        positive_ints = ("n_steps", "batch_size", "n_epochs", "torch_threads", "n_envs",
                         "eval_freq", "eval_episodes")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        floats = ("learning_rate", "gamma", "gae_lambda", "clip_range", "ent_coef", "vf_coef",
                  "max_grad_norm", "log_std_init", "collision_weight", "time_weight",
                  "proximity_weight", "proximity_margin", "approach_weight", "approach_margin",
                  "near_range", "robot_radius", "lidar_scale")
        for name in floats:
            if not _finite(getattr(self, name)):
                raise ValueError(f"{name}: expected a finite number, got "
                                 f"{getattr(self, name)!r}")
        for name in ("learning_rate", "clip_range", "vf_coef", "max_grad_norm"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"{name}: expected a positive number, got {value!r}")
        if self.learning_rate > 1:
            raise ValueError(f"learning_rate: expected a number in (0, 1], got "
                             f"{self.learning_rate!r}")
        if not abs(self.log_std_init) <= MAX_LOG_STD:
            raise ValueError(f"log_std_init: expected a number in [-{MAX_LOG_STD:g}, "
                             f"{MAX_LOG_STD:g}], got {self.log_std_init!r}")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not 0 < value <= 1:
                raise ValueError(f"{name}: expected a number in (0, 1], got {value!r}")
        if not self.ent_coef >= 0:
            raise ValueError(f"ent_coef: expected a non-negative number, got {self.ent_coef!r}")
        if self.time_weight > 0:
            raise ValueError(f"time_weight: expected a number <= 0 (a reward for time would pay "
                             f"for stalling), got {self.time_weight!r}")
        if self.near_range > 0 and not self.goal_features:
            raise ValueError("near_range: expected goal_features=True (the nearness is part of "
                             "its features extractor), got goal_features=False")
        for name in ("proximity_weight", "approach_weight", "near_range"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected a non-negative number, got "
                                 f"{getattr(self, name)!r}")
        for name in ("proximity_margin", "approach_margin", "lidar_scale"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected a positive number, got "
                                 f"{getattr(self, name)!r}")
        if self.robot_radius < 0:
            raise ValueError(f"robot_radius: expected a non-negative number, got "
                             f"{self.robot_radius!r}")
        widths = self.net_arch
        if (not isinstance(widths, (tuple, list)) or not 1 <= len(widths) <= MAX_LAYERS
                or any(isinstance(w, bool) or not isinstance(w, int) or not 1 <= w <= MAX_WIDTH
                       for w in widths)):
            raise ValueError(f"net_arch: expected a list of 1 to {MAX_LAYERS} layer widths, "
                             f"each an integer in [1, {MAX_WIDTH}], got {widths!r}")
        if not isinstance(self.activation, str) or self.activation not in ("tanh", "relu"):
            raise ValueError(f"activation: expected 'tanh' or 'relu', got {self.activation!r}")
        size = self.world_size
        if (not isinstance(size, (tuple, list)) or len(size) != 2
                or not all(_finite(v) and v > 0 for v in size)):
            raise ValueError(f"world_size: expected two positive finite sizes [m], e.g. "
                             f"[25, 20], got {size!r}")
        for name in ("normalize_reward", "goal_features"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected a bool, got {getattr(self, name)!r}")
        for name in ("guided", "residual", "shield"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected a bool, got {getattr(self, name)!r}")
        if self.residual and not self.guided:
            raise ValueError("residual: expected guided=True (the residual is added to the "
                             "global layer's pursuit), got guided=False")
        if self.shield and not self.guided:
            raise ValueError("shield: expected guided=True (the shield reads the global "
                             "layer's classification of the returns), got guided=False")
        if (not isinstance(self.frame_stack, int) or isinstance(self.frame_stack, bool)
                or not 1 <= self.frame_stack <= 64):
            raise ValueError(f"frame_stack: expected an integer in [1, 64], got "
                             f"{self.frame_stack!r}")
        if not isinstance(self.algo, str) or self.algo not in ("ppo", "recurrent_ppo"):
            raise ValueError(f"algo: expected 'ppo' or 'recurrent_ppo', got {self.algo!r}")
        if (not isinstance(self.lstm_hidden_size, int) or isinstance(self.lstm_hidden_size, bool)
                or self.lstm_hidden_size < 1):
            raise ValueError(f"lstm_hidden_size: expected a positive integer, got "
                             f"{self.lstm_hidden_size!r}")
        if self.lstm_hidden_size > MAX_WIDTH:
            raise ValueError(f"lstm_hidden_size: expected at most {MAX_WIDTH} units, got "
                             f"{self.lstm_hidden_size!r}")
        if not isinstance(self.curriculum, str) or self.curriculum not in ("none",
                                                                             "learnability"):
            raise ValueError(f"curriculum: expected 'none' or 'learnability', got "
                             f"{self.curriculum!r}")
        if not isinstance(self.action_head, str) or self.action_head not in ACTION_HEADS:
            raise ValueError(f"action_head: expected 'auto', 'box' or 'disk', got "
                             f"{self.action_head!r}")
        if self.action_head == "disk" and (self.algo != "ppo" or self.guided):
            raise ValueError(f"action_head: expected 'disk' with algo='ppo' and guided=False "
                             f"(the plain PPO policy), got algo={self.algo!r}, "
                             f"guided={self.guided!r}")
        if self.n_envs > TRAIN_SEED_STRIDE:
            raise ValueError(f"n_envs: expected at most {TRAIN_SEED_STRIDE}, got {self.n_envs}")

    def resolve_action_head(self, diff: bool = False) -> PPOConfig:
        """This config with ``action_head`` ``"auto"`` made concrete: ``"disk"`` for plain
        PPO (``algo="ppo"``, not guided) on the holonomic robot, else ``"box"``.

        :param diff: the run's envs have the differential-drive robot, whose (v, w) action
            is a box, not a disk.
        :raises ValueError: ``"disk"`` asked for the differential-drive robot.
        """
        if self.action_head == "disk" and diff:
            raise ValueError("action_head: expected 'box' or 'auto' for the differential-drive "
                             "robot (its (v, w) action is a box, not a disk), got 'disk'")
        if self.action_head != "auto":
            return self
        plain = self.algo == "ppo" and not self.guided and not diff
        return self.replace(action_head="disk" if plain else "box")

    def replace(self, **changes: Any) -> PPOConfig:
        """A copy with ``changes``; an unknown key is an error that names it."""
        known = {field.name for field in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ValueError(f"PPOConfig: unknown key(s) {unknown}; expected some of "
                             f"{sorted(known)}")
        changes = {key: tuple(value) if isinstance(value, list) else value
                   for key, value in changes.items()}
        return PPOConfig(**{**asdict(self), **changes})

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly form (tuples become lists)."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in asdict(self).items()}


def parse_settings(values: Sequence[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` items to ``{key: value}``; each value is read as JSON (numbers,
    ``true``, lists) and otherwise kept as text. Keys are checked by
    :meth:`PPOConfig.replace`; lists become tuples.

    :raises ValueError: an item without ``=``, or a key given twice.
    """
    settings: dict[str, Any] = {}
    for item in values:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        if key == "n_envs":
            raise ValueError("--set: expected n_envs through --n-envs, got it in --set")
        if key in settings:
            raise ValueError(f"--set: expected each key once, got {key!r} twice")
        try:
            value: Any = json.loads(text)
        except json.JSONDecodeError:
            value = text
        settings[key] = tuple(value) if isinstance(value, list) else value
    return settings


# -- a mixture of suites ----------------------------------------------------------------------
def parse_env_mixture(values: Sequence[str]) -> tuple[tuple[str, float], ...]:
    """``--env`` values to ``((env_id, weight), ...)``, weights summing to 1.

    Each value is ``ID``, ``ID:WEIGHT`` or a comma-separated list of them (``A:0.5,B:0.5``);
    an ID without a weight weighs 1 before the normalisation. Ids are not checked against the
    registry here (the env factory does that).

    :raises ValueError: no id, a repeated id, or a weight that is not a positive number.
    """
    pairs: list[tuple[str, float]] = []
    for value in values:
        for item in str(value).split(","):
            item = item.strip()
            if not item:
                raise ValueError(f"--env: expected ID or ID:WEIGHT items, got an empty item in "
                                 f"{value!r}")
            name, sep, weight_text = item.partition(":")
            try:
                weight = float(weight_text) if sep else 1.0
            except ValueError:
                raise ValueError(f"--env: expected a number after ':' in {item!r}, got "
                                 f"{weight_text!r}") from None
            if not (math.isfinite(weight) and weight > 0):
                raise ValueError(f"--env: expected a positive weight for {name!r}, got {weight}")
            if any(name == known for known, _ in pairs):
                raise ValueError(f"--env: expected each id once, got {name!r} twice")
            pairs.append((name, weight))
    if not pairs:
        raise ValueError("--env: expected at least one env id, got none")
    # over the largest weight first: the sum of 1e308 and 1e308 overflows to inf (which gave
    # every weight 0 and then a ZeroDivisionError); scaled, each lies in (0, 1] and their sum
    # in [1, len(pairs)]
    largest = max(weight for _, weight in pairs)
    scaled = [(name, weight / largest) for name, weight in pairs]
    total = math.fsum(weight for _, weight in scaled)
    weights = [(name, weight / total) for name, weight in scaled]
    small = [name for name, weight in weights if not weight > 0]
    if small:
        raise ValueError(f"--env: expected weights within about 1e300 of each other, got "
                         f"{small} too small beside the largest, {largest:g}")
    return tuple(weights)


def allocate_envs(mixture: Sequence[tuple[str, float]], n_envs: int) -> list[str]:
    """The env id of each of ``n_envs`` workers: each id's share of the workers is its weight
    (largest remainder; ties to the id listed first), ids grouped in their listed order.

    :raises ValueError: a weight too small to get one of the ``n_envs`` workers.
    """
    largest = max(weight for _, weight in mixture)  # first: a sum of 1e308s is inf
    total = math.fsum(weight / largest for _, weight in mixture)
    quotas = [weight / largest / total * n_envs for _, weight in mixture]
    counts = [math.floor(q) for q in quotas]
    order = sorted(range(len(quotas)), key=lambda i: (-(quotas[i] - counts[i]), i))
    for i in order[: n_envs - sum(counts)]:
        counts[i] += 1
    empty = [mixture[i][0] for i, count in enumerate(counts) if count == 0]
    if empty:
        raise ValueError(f"--env: expected each id to get at least one of the {n_envs} envs, "
                         f"got none for {empty} (raise its weight or --n-envs)")
    return [name for (name, _), count in zip(mixture, counts, strict=True)
            for _ in range(count)]


def mixture_label(mixture: Sequence[tuple[str, float]]) -> str:
    """``ID`` for a single env, else ``A:0.25,B:0.75`` (the ``--env`` form)."""
    if len(mixture) == 1:
        return mixture[0][0]
    return ",".join(f"{name}:{weight:g}" for name, weight in mixture)
