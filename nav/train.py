"""``python -m nav.train``: train a DQN / Double DQN / M-DQN navigation policy.

One run = one scenario (``static`` → ``nav/UAVGrid-v0``, ``dynamic`` →
``nav/UAVGridDynamic-v0``, ``crossing`` → ``nav/UAVGridCrossing-v0``, ``crossing-random`` →
``nav/UAVGridCrossingRandom-v0``: movers redrawn each episode), one reward design of
:mod:`nav.rewards`, one algorithm, one seed.
It writes to ``--out DIR``:

- ``episodes.csv`` — one row per training episode (columns :data:`EPISODE_COLUMNS`), with the
  greedy evaluation's success rate and mean path length on the evaluation episodes;
- ``learning_curve.png`` — episode return and moving-window success;
- ``best.pt`` / ``last.pt`` (+ ``.json`` sidecars; ``last`` with its replay buffer and the
  training env's generator state, so that ``--resume DIR/last.pt`` continues as the
  uninterrupted run would: same episodes, same weights) — ``best`` is the policy of the greedy
  evaluation with the highest success, then the shortest path, then the latest. A resumed run
  takes the checkpoint's options; of those given again, only ``--episodes`` (how many more),
  ``--eval-every`` and ``--eval-episodes`` may differ from the checkpoint's;
- ``summary.json`` — ``greedy_success``, ``greedy_path_length`` (final evaluation),
  ``best_greedy_success``, ``best_greedy_path_length``, ``optimal_path_length``,
  ``convergence_episode``, ``first_greedy_success_episode``, ``episodes``, ``seed``,
  ``env_steps`` and ``env_steps_per_s`` (training steps, learning included, per second of
  training time), ``train_success_rate``, local-minimum figures, the spec and the command; for
  ``--algo mdqn`` also ``mdqn``: the ex-situ evaluation on the memristive network
  (:func:`nav.mdqn.ex_situ_evaluation`: success, path length, inference energy and latency per
  step from the ledger, programming energy, weight error) of the final policy, and
  ``mdqn_best``: the same for the best greedy evaluation's policy.

``--algo mdqn`` is Double DQN trained hardware-aware (:class:`nav.mdqn.HardwareAwareAgent`,
weight noise measured from the device model) and evaluated both in software and, at the end,
ex situ on :class:`accel.network.MemristiveMLP` (:class:`nav.mdqn.MDQNHardware` defaults).
``--stuck-on-rate R`` and ``--stuck-off-rate R`` (fractions in [0, 1], default 0) train it
with stuck-at faults injected, a new faulty chip per minibatch (:class:`nav.mdqn.NoiseModel`),
``--fault-aware`` for a chip whose pairs are programmed around their known stuck devices;
the ex-situ evaluation then runs on a chip with those faults. They go into the spec's
``mdqn`` (``{"hardware": {...}}``) and need ``--algo mdqn``.
Greedy evaluation: every ``--eval-every`` episodes and after the last, ``--eval-episodes``
episodes at ε = 0 on a separate env with the evaluation cap, sensor-noise seeds
``seed + 1000003 + k``. A progress bar (episodes, last return and success) is shown on a
terminal unless ``--quiet``.

Definitions
-----------
Success: the episode terminated at the goal. Path length: steps of a successful greedy episode
(the drone moves one voxel per step; a boundary bump counts as a step). Optimal path length:
A* on the static map (:func:`nav.planners.astar`), space-time A* around the known dynamic
obstacles (:func:`nav.planners.spacetime_astar`, waiting allowed) on the dynamic map.
Convergence episode (1-based): the first episode e such that the training success rate over
every window of ``convergence_window`` consecutive episodes ending at e or later is at least
``convergence_threshold``; ``None`` if that never holds.

Why the paper's designs do not learn the walls map
--------------------------------------------------
The default map has no walls: its optimal path is the 62-step Manhattan distance, as the paper
reports for its static map (Table 6: 62.00 steps for DQN and ICVTLBO). The bundled map
``walls`` (``--height-map walls``) adds two
full-height walls across the goal direction (y = 20 with a gap at x = 14..17, y = 10 with a
gap at x = 8..11), and the paper's designs do not learn it. Every Euclidean-distance design
(2–5) has a local minimum on the goal side of each wall's far end: greedy DQN with
``improved_apf`` learns to pass the first gap and then oscillates at (29, 11)–(29, 12) above
the second wall, 20 cells east of its gap. The virtual target cannot lead out
(:class:`nav.rewards.ImprovedAPF`: as printed it lies beyond the goal), and ε-greedy
exploration rarely makes the detour, so the +R_success reward seldom or never enters the
replay buffer (``benchmarks/bench_learning.py --height-map walls`` measures it). On the
default map (the same map without the walls) the same design, agent and hyperparameters do
learn: the reward and the learner work, the walls' traps are what they cannot solve.

Shaping by geodesic distance
----------------------------
ε-greedy rarely reaches the goal of the walls map with the paper's designs (above). The design
``geodesic`` (:class:`nav.rewards.GeodesicPotential`) is design (5) with Φ = −η·d_geo(q), d_geo the
6-connected shortest-path distance to the goal on the static map (breadth-first search,
:func:`nav.planners.bfs_distances`): potential-based, so it leaves the optimal policy unchanged
(Ng, Harada & Russell 1999), and it has no local minima on the static map. It uses the map only
in the reward; the policy sees the sensors' observation as every other design. The bundled
policies (:mod:`nav.policies`) are trained with it. Training episodes may be longer
(``--train-max-steps``) than the evaluation cap (128, the env's default).
"""

from __future__ import annotations

import argparse
import copy
import functools
import math
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

from memcosim.cli import (
    OneLineParser,
    finite_float,
    positive_float,
    positive_int,
    run_cli,
)
from memcosim.outputs import prepare_out_dir, write_csv, write_figure, write_json
from nav.agents import DQNAgent, DQNConfig, EpisodeStats, EpsilonSchedule, run_episode
from nav.agents.dqn import LossName
from nav.env import grid_env
from nav.rewards import REWARDS
from nav.sensors import SENSOR_PRESETS

#: Scenario name -> registered env id.
SCENARIOS = {
    "static": "nav/UAVGrid-v0",
    "dynamic": "nav/UAVGridDynamic-v0",
    "crossing": "nav/UAVGridCrossing-v0",
    "crossing-random": "nav/UAVGridCrossingRandom-v0",
}
#: Algorithms: DQN, Double DQN, M-DQN (Double DQN with hardware-aware noise injection,
#: evaluated ex situ on the memristive accelerator, :mod:`nav.mdqn`).
ALGOS = ("dqn", "ddqn", "mdqn")
#: Sensing modes the trainer accepts (the env's, without the sensor-less ``truth``).
SENSING = ("single", "dual", "multi")
#: Fusion wiring: ``data`` — the plain agent on the env's (data-level fused) observation;
#: ``multi_level`` — :class:`nav.multimodal.MultiModalAgent` (feature-level gate trained with
#: the network) acting by decision-level fusion of per-modality Q values
#: (:class:`nav.multimodal.DecisionFusionQ`) in greedy evaluation.
FUSION = ("data", "multi_level")
#: Reward designs the trainer accepts: :data:`nav.rewards.REWARDS`.
REWARD_DESIGNS = tuple(REWARDS)
#: Columns of ``episodes.csv``.
EPISODE_COLUMNS = (
    "episode",
    "return",
    "length",
    "success",
    "collision",
    "truncated",
    "epsilon",
    "mean_loss",
    "local_minima",
    "env_steps",
    "greedy_success",
    "greedy_path_length",
    "greedy_local_minimum_rate",
)


@dataclass(frozen=True)
class TrainSpec:
    """Everything that defines a training run (stored in ``summary.json`` and the sidecar).

    Attributes
    ----------
    scenario : str
        A name of :data:`SCENARIOS`.
    reward : str
        A design of :data:`REWARD_DESIGNS` (default ``"geodesic"``, see the module doc).
    algo : str
        One of :data:`ALGOS`.
    sensing : str
        One of :data:`SENSING` (default ``"multi"``, the env's default).
    fusion : str
        One of :data:`FUSION` (default ``"data"``).
    episodes : int
        Training episodes [-].
    seed : int
        Seeds the agent (initialisation, ε draws, replay) and the env's sensor noise [-].
    lr : float
        Adam learning rate [-]. Default 0.0005: ours; Table 2's 0.01 made the greedy policy
        oscillate in our trials on this map (the ``lr`` experiment of :mod:`nav.experiments`
        measures 0.001 / 0.01 / 0.1).
    epsilon_episodes : int
        ε decays linearly from 1.0 to 0.05 over this many episodes [episodes]. Ours: the first
        third of a 300-episode run (faster than 200 episodes in our trials on the static map).
    hidden : tuple of int
        Hidden-layer widths [-]. Ours: 64, 64 (the agents' default; wider nets learned no
        faster in our trials and make larger checkpoints).
    loss : str
        ``"huber"`` (ours: the ±100 terminal rewards make MSE gradients spiky) or ``"mse"``.
    train_max_steps : int
        Episode cap during training [steps]. Ours: 256, twice the evaluation cap, so that
        ε-greedy episodes run on to the goal instead of ending truncated in local minima
        (``benchmarks/bench_learning.py`` measures the effect on the learning target).
    eval_max_steps : int
        Episode cap of greedy evaluation [steps] (the env's default, 128).
    eval_every : int
        Greedy evaluation every this many episodes (and after the last) [episodes].
    eval_episodes : int
        Greedy episodes per evaluation (sensor-noise seeds differ) [-].
    convergence_window : int
        Window of the convergence definition [episodes].
    convergence_threshold : float
        Success rate the window must hold [-].
    height_map : str or None
        The env's height map: a bundled map name or a path to a map file (``None``: the
        env's default map, ``nav/maps/default.txt``).
    sensor_preset : str
        The env's sensor preset (:data:`nav.sensors.SENSOR_PRESETS`; default ``"table1"``, the
        bundled policies' sensors; ``"realistic"`` for :mod:`nav.sensors.realistic`).
    mdqn : dict
        Keyword arguments of :class:`nav.mdqn.NoiseModel` for ``algo="mdqn"`` (default: none,
        σ measured from :class:`nav.mdqn.MDQNHardware`'s defaults).
    """

    scenario: str = "static"
    reward: str = "geodesic"
    algo: str = "ddqn"
    sensing: str = "multi"
    fusion: str = "data"
    episodes: int = 300
    seed: int = 0
    lr: float = 5e-4
    epsilon_episodes: int = 100
    hidden: tuple[int, ...] = (64, 64)
    loss: LossName = "huber"
    train_max_steps: int = 256
    eval_max_steps: int = 128
    eval_every: int = 25
    eval_episodes: int = 3
    convergence_window: int = 20
    convergence_threshold: float = 0.9
    height_map: str | None = None
    sensor_preset: str = "table1"
    mdqn: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        choices = {
            "scenario": tuple(SCENARIOS),
            "reward": REWARD_DESIGNS,
            "algo": ALGOS,
            "sensing": SENSING,
            "fusion": FUSION,
            "loss": ("huber", "mse"),
            "sensor_preset": SENSOR_PRESETS,
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}"
                )
        for name in (
            "episodes",
            "epsilon_episodes",
            "train_max_steps",
            "eval_max_steps",
            "eval_every",
            "eval_episodes",
            "convergence_window",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.fusion == "multi_level" and self.algo == "mdqn":
            raise ValueError("fusion 'multi_level' cannot be combined with algo 'mdqn'")
        if self.fusion == "multi_level" and self.sensor_preset != "table1":
            raise ValueError("fusion 'multi_level' needs sensor_preset 'table1'")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be finite and > 0, got {self.lr}")
        if not 0.0 < self.convergence_threshold <= 1.0:
            raise ValueError(
                f"convergence_threshold must be in (0, 1], got {self.convergence_threshold}"
            )

    @property
    def env_id(self) -> str:
        """The registered gymnasium id of :attr:`scenario`."""
        return SCENARIOS[self.scenario]

    def dqn_config(self) -> DQNConfig:
        """The agent's hyperparameters: Table 2 where given, this spec's choices otherwise."""
        return DQNConfig(
            lr=self.lr,
            double=self.algo in ("ddqn", "mdqn"),
            hidden=self.hidden,
            loss=self.loss,
            epsilon=EpsilonSchedule(decay=self.epsilon_episodes, unit="episodes"),
        )

    def make_env(self, *, training: bool) -> gym.Env:
        """The env of this spec: with the exploration bonus and the training cap, or without
        (evaluation)."""
        import nav  # noqa: F401  (registers the ids)

        cap = self.train_max_steps if training else self.eval_max_steps
        return gym.make(
            self.env_id,
            sensing=self.sensing,
            reward=self.reward,
            max_episode_steps=cap,
            modality_states=self.fusion == "multi_level" and not training,
            height_map=self.height_map,
            sensor_preset=self.sensor_preset,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form. ``sensor_preset`` is left out at its default ``"table1"``, so that
        the specs recorded before the field existed (the bundled policies') still compare
        equal; reading them back gives ``"table1"``."""
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        if data["sensor_preset"] == "table1":
            del data["sensor_preset"]
        return data


def convergence_episode(success: Sequence[bool], window: int, threshold: float) -> int | None:
    """First 1-based episode e after which every ``window``-episode success rate ending at e or
    later is >= ``threshold`` (module doc); ``None`` if there is none.

    >>> convergence_episode([0, 1, 1, 0, 1, 1, 1, 1], window=2, threshold=0.9)
    6
    >>> convergence_episode([1, 1, 0], window=2, threshold=0.9) is None
    True
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    s = np.asarray(success, dtype=float)
    if len(s) < window:
        return None
    rates = np.convolve(s, np.ones(window) / window, mode="valid")  # rate of window ending k+w-1
    ok = rates >= threshold - 1e-12
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    first = 0 if len(bad) == 0 else int(bad[-1]) + 1
    return first + window


def optimal_path_length(env: gym.Env, max_time: int = 512) -> int | None:
    """Fewest steps from start to goal: A* (static) or space-time A* with waits around the
    dynamic obstacles' known trajectories (dynamic); ``None`` if unreachable."""
    from nav.planners import astar, path_length, spacetime_astar

    world = grid_env(env).world
    if len(world.dynamic_positions(0)) == 0:
        return path_length(astar(world.occupancy, world.start, world.goal))
    static = np.asarray(world.occupancy, dtype=bool)

    def dynamic(t: int) -> np.ndarray:
        return world.occupancy_at(t) & ~static

    path = spacetime_astar(static, world.start, world.goal, dynamic, max_time=max_time)
    return path_length(path)


@dataclass
class TrainResult:
    """What :func:`run_training` returns."""

    agent: DQNAgent
    episodes: pd.DataFrame
    summary: dict[str, Any]


@dataclass
class GreedyStats:
    """Greedy evaluation of an agent (:func:`greedy_stats`)."""

    success: float  # fraction of episodes that reached the goal
    path_length: float  # mean steps of the successful episodes [steps]; NaN if none
    local_minima: list[int]  # local minima the reward's monitor detected, per episode
    runs: list[EpisodeStats]

    @property
    def local_minimum_rate(self) -> float:
        """Fraction of episodes with at least one detected local minimum."""
        return float(np.mean([n > 0 for n in self.local_minima]))


def greedy_stats(
    env: gym.Env, agent: DQNAgent, episodes: int, seed: int, *, decision_fusion: bool = False
) -> GreedyStats:
    """``episodes`` greedy (ε = 0) runs without learning, episode k reset with ``seed + k``.

    With ``decision_fusion`` the agent acts on Σ_i w_i·Q(s^(i), ·) (:mod:`nav.multimodal`; the
    env must be made with ``modality_states=True``); its Q-function hook is restored after.
    """
    from nav.multimodal import DecisionFusionQ, modality_act_input

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    runs, minima = [], []
    previous = agent.q_function
    if decision_fusion:
        agent.q_function = DecisionFusionQ(agent.network_q)
    try:
        for k in range(episodes):
            runs.append(
                run_episode(
                    env,
                    agent,
                    learn=False,
                    epsilon=0.0,
                    seed=seed + k,
                    act_input=modality_act_input if decision_fusion else None,
                )
            )
            minima.append(int(getattr(grid_env(env).reward_fn, "local_minima", 0)))
    finally:
        agent.q_function = previous
    wins = [r.length for r in runs if r.info.get("events", {}).get("goal", False)]
    return GreedyStats(
        len(wins) / len(runs), float(np.mean(wins)) if wins else math.nan, minima, runs
    )


def agent_factory(spec: TrainSpec) -> Callable[..., DQNAgent]:
    """The agent class of ``spec``, called as ``(obs_dim, n_actions, config, seed=...)``:
    :class:`nav.mdqn.HardwareAwareAgent` (with ``spec.mdqn``'s noise model) for M-DQN,
    :class:`nav.multimodal.MultiModalAgent` for multi-level fusion, else :class:`DQNAgent`."""
    if spec.algo == "mdqn":
        from nav.mdqn import HardwareAwareAgent, NoiseModel

        return functools.partial(HardwareAwareAgent, noise=NoiseModel(**spec.mdqn))
    if spec.fusion == "multi_level":
        from nav.multimodal import MultiModalAgent

        return MultiModalAgent
    return DQNAgent


def make_agent(spec: TrainSpec, env: gym.Env) -> DQNAgent:
    """A fresh agent for ``spec`` and ``env`` (:func:`agent_factory`)."""
    from nav.agents import env_dims

    return agent_factory(spec)(*env_dims(env), spec.dqn_config(), seed=spec.seed)


def run_training(
    spec: TrainSpec,
    out: str | Path | None = None,
    *,
    resume: str | Path | None = None,
    progress: bool = False,
    command: str | None = None,
) -> TrainResult:
    """Train as ``spec`` says; with ``out`` write the files of the module doc.

    ``resume``: a checkpoint written by a run of the same spec (but for
    :data:`RESUMABLE_FIELDS`) to continue from (counters, ε, generators, optimizer and — if
    saved — replay restored); ``spec.episodes`` more episodes are run. Inputs are checked
    before ``out`` is created.
    """
    command = command if command is not None else shlex.join([sys.executable, *sys.argv])
    env = spec.make_env(training=True)
    eval_env = spec.make_env(training=False)
    agent = make_agent(spec, env) if resume is None else _load_for_resume(spec, resume, env)
    out_dir = prepare_out_dir(out) if out is not None else None  # once the inputs are valid
    rows: list[dict[str, Any]] = []
    best_key: tuple[float, float, int] | None = None
    best_eval = (0.0, math.nan)
    best_state: dict[str, Any] = {}
    eval_seed = spec.seed + 1_000_003  # sensor-noise seeds of evaluation, apart from training
    bar = _progress_bar(spec.episodes, progress)
    steps = 0
    t_train = 0.0
    for k in range(spec.episodes):
        t0 = time.perf_counter()
        stats = run_episode(
            env, agent, learn=True, seed=spec.seed if (k == 0 and resume is None) else None
        )
        t_train += time.perf_counter() - t0
        steps += stats.length
        events = stats.info.get("events", {})
        row = {
            "episode": agent.episodes,
            "return": stats.episode_return,
            "length": stats.length,
            "success": bool(events.get("goal", False)),
            "collision": bool(stats.info.get("collision", False)),
            "truncated": stats.truncated,
            "epsilon": stats.epsilon,
            "mean_loss": stats.mean_loss,
            "local_minima": int(getattr(grid_env(env).reward_fn, "local_minima", 0)),
            "env_steps": agent.env_steps,
            "greedy_success": math.nan,
            "greedy_path_length": math.nan,
            "greedy_local_minimum_rate": math.nan,
        }
        # on the run's episode count, so that a resumed run evaluates where the whole one would
        if agent.episodes % spec.eval_every == 0 or k + 1 == spec.episodes:
            g = greedy_stats(
                eval_env,
                agent,
                spec.eval_episodes,
                eval_seed,
                decision_fusion=spec.fusion == "multi_level",
            )
            rate, length = g.success, g.path_length
            row["greedy_success"], row["greedy_path_length"] = rate, length
            row["greedy_local_minimum_rate"] = g.local_minimum_rate
            key = (rate, -length if not math.isnan(length) else -math.inf, k)
            if best_key is None or key >= best_key:
                best_key, best_eval = key, (rate, length)
                best_state = copy.deepcopy(agent.online.state_dict())
                if out_dir is not None:
                    extra = _extra(spec, rate, env)
                    agent.save(out_dir / "best.pt", command=command, extra=extra)
        rows.append(row)
        if bar is not None:
            bar.set_postfix(ret=f"{stats.episode_return:.1f}", win=int(row["success"]))
            bar.update(1)
    if bar is not None:
        bar.close()
    frame = pd.DataFrame(rows, columns=list(EPISODE_COLUMNS))
    final_rate, final_len = frame["greedy_success"].iloc[-1], frame["greedy_path_length"].iloc[-1]
    summary = {
        "greedy_success": float(final_rate),
        "greedy_path_length": None if math.isnan(final_len) else float(final_len),
        "best_greedy_success": float(best_eval[0]),
        "best_greedy_path_length": None if math.isnan(best_eval[1]) else float(best_eval[1]),
        "optimal_path_length": optimal_path_length(eval_env),
        "convergence_episode": convergence_episode(
            frame["success"].tolist(), spec.convergence_window, spec.convergence_threshold
        ),
        "convergence_definition": (
            f"first episode after which every {spec.convergence_window}-episode training "
            f"success rate is >= {spec.convergence_threshold}"
        ),
        "episodes": len(frame),
        "seed": spec.seed,
        "env_steps": int(steps),
        "env_steps_per_s": steps / t_train if t_train > 0 else math.nan,
        "train_success_rate": float(frame["success"].mean()),
        "local_minima_per_episode": float(frame["local_minima"].mean()),
        "greedy_local_minimum_rate": float(frame["greedy_local_minimum_rate"].iloc[-1]),
        "first_greedy_success_episode": _first_full_success(frame),
        "spec": spec.to_dict(),
        "resumed_from": None if resume is None else str(resume),
        "command": command,
    }
    if spec.algo == "mdqn":
        from nav.mdqn import NoiseModel, ex_situ_evaluation

        hw = NoiseModel(**spec.mdqn).hardware  # the chip trained for
        summary["mdqn"] = ex_situ_evaluation(agent, eval_env, spec.eval_episodes, eval_seed, hw)
        best = DQNAgent(agent.obs_dim, agent.n_actions, agent.config, seed=agent.seed)
        best.online.load_state_dict(best_state)
        summary["mdqn_best"] = ex_situ_evaluation(best, eval_env, spec.eval_episodes, eval_seed, hw)
    if out_dir is not None:
        extra = _extra(spec, 0.0, env)
        agent.save(out_dir / "last.pt", command=command, save_replay=True, extra=extra)
        write_csv(out_dir / "episodes.csv", frame)
        write_figure(out_dir / "learning_curve.png", learning_curve_figure(frame, spec))
        write_json(out_dir / "summary.json", summary)
    return TrainResult(agent, frame, summary)


def _first_full_success(frame: pd.DataFrame) -> int | None:
    hits = frame.loc[frame["greedy_success"] >= 1.0, "episode"]
    return None if hits.empty else int(hits.iloc[0])


def _extra(spec: TrainSpec, greedy_success: float, env: gym.Env) -> dict[str, Any]:
    """The sidecar's ``extra`` of a run's checkpoint: the spec, the greedy success, and the
    training env's generator state (what a resumed run continues from)."""
    return {
        "train_spec": spec.to_dict(),
        "greedy_success": float(greedy_success),
        "env_rng": env.unwrapped.np_random.bit_generator.state,
    }


#: :class:`TrainSpec` fields a resumed run may change: how much longer it trains and how it
#: is evaluated. Every other field must be the checkpoint's.
RESUMABLE_FIELDS = ("episodes", "eval_every", "eval_episodes")
#: The :class:`TrainSpec` fields the command line sets (argparse ``dest`` = field name).
_CLI_FIELDS = (
    "scenario",
    "reward",
    "algo",
    "sensing",
    "fusion",
    "sensor_preset",
    "episodes",
    "lr",
    "seed",
    "epsilon_episodes",
    "hidden",
    "train_max_steps",
    "eval_every",
    "eval_episodes",
    "height_map",
)


def _option(name: str) -> str:
    """The command-line option of a :class:`TrainSpec` field (the field's name if none)."""
    if name not in _CLI_FIELDS:
        return name
    return "--env" if name == "scenario" else "--" + name.replace("_", "-")


def _recorded_run(path: str | Path) -> tuple[TrainSpec, dict[str, Any]]:
    """The :class:`TrainSpec` a ``nav.train`` checkpoint was trained with and its training env's
    generator state (the sidecar's ``extra``); raises
    :class:`~nav.agents.checkpoint.CheckpointError`."""
    from nav.agents.checkpoint import CheckpointError, read_sidecar

    extra = read_sidecar(path).get("extra") or {}
    recorded = extra.get("train_spec")
    if not isinstance(recorded, dict):
        raise CheckpointError(
            f"--resume: {str(path)!r} records no train spec (not a checkpoint of nav.train)"
        )
    if not isinstance(extra.get("env_rng"), dict):
        raise CheckpointError(
            f"--resume: {str(path)!r} was written before nav.train saved the training env's "
            "generator state, so it cannot be continued exactly: start a new run"
        )
    try:
        return TrainSpec(**recorded), extra["env_rng"]
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"--resume: {str(path)!r} has an invalid train spec: {exc}") from None


def resume_spec(path: str | Path, given: dict[str, Any]) -> TrainSpec:
    """The spec of a run resuming checkpoint ``path``: the checkpoint's, with the fields
    ``given`` (options set on the command line) replaced (:func:`run_training` refuses it if
    one outside :data:`RESUMABLE_FIELDS` then differs from the checkpoint's)."""
    return replace(_recorded_run(path)[0], **given)


def _load_for_resume(spec: TrainSpec, path: str | Path, env: gym.Env) -> DQNAgent:
    """The agent of checkpoint ``path``, after checking that it was trained with ``spec``
    (but for :data:`RESUMABLE_FIELDS`), and ``env``'s generator set to the saved state, so that
    the run continues as an uninterrupted one would."""
    from nav.agents import env_dims
    from nav.agents.checkpoint import CheckpointError

    recorded, env_rng = _recorded_run(path)
    mine, theirs = spec.to_dict(), recorded.to_dict()
    for name, value in mine.items():
        if name not in RESUMABLE_FIELDS and theirs[name] != value:
            raise ValueError(
                f"{_option(name)}: the checkpoint {str(path)!r} was trained with "
                f"{theirs[name]!r}, not {value!r}"
            )
    obs_dim, n_actions = env_dims(env)
    agent = DQNAgent.load(path, obs_dim=obs_dim, n_actions=n_actions, factory=agent_factory(spec))
    try:
        bit_generator = getattr(np.random, env_rng["bit_generator"])()
        bit_generator.state = env_rng
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(path)!r}: bad env_rng state: {exc}") from None
    env.unwrapped.np_random = np.random.Generator(bit_generator)
    return agent


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="ep", file=sys.stderr, disable=not sys.stderr.isatty())


def learning_curve_figure(frame: pd.DataFrame, spec: TrainSpec, window: int | None = None) -> Any:
    """Episode return (left) and moving-window training success with greedy success (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = window or spec.convergence_window
    fig, (ax_r, ax_s) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax_r.plot(frame["episode"], frame["return"], lw=0.8, color="0.6", label="episode")
    ax_r.plot(
        frame["episode"], frame["return"].rolling(w, min_periods=1).mean(), label=f"mean of {w}"
    )
    ax_r.set(xlabel="episode", ylabel="episode return", title="return")
    ax_r.legend()
    ax_s.plot(
        frame["episode"],
        frame["success"].astype(float).rolling(w, min_periods=1).mean(),
        label=f"training, window {w}",
    )
    ev = frame.dropna(subset=["greedy_success"])
    ax_s.plot(ev["episode"], ev["greedy_success"], "o-", label="greedy evaluation")
    ax_s.set(xlabel="episode", ylabel="success rate", ylim=(-0.05, 1.05), title="success")
    ax_s.legend()
    fig.suptitle(
        f"{spec.algo} · {spec.scenario} · {spec.reward} · {spec.sensing} · seed {spec.seed}"
    )
    fig.tight_layout()
    return fig


def build_parser(*, defaults: bool = True) -> OneLineParser:
    """The command-line interface (see the module doc); ``defaults=False`` leaves every option
    that is not given as ``None`` (how :func:`main` tells which ones a resumed run sets)."""
    p = OneLineParser(prog="python -m nav.train", description=__doc__.splitlines()[0])
    p.add_argument("--env", dest="scenario", choices=tuple(SCENARIOS))
    p.add_argument("--reward", choices=REWARD_DESIGNS)
    p.add_argument("--algo", choices=ALGOS)
    p.add_argument("--sensing", choices=SENSING)
    p.add_argument("--fusion", choices=FUSION)
    p.add_argument("--sensor-preset", dest="sensor_preset", choices=SENSOR_PRESETS)
    p.add_argument("--episodes", type=positive_int)
    p.add_argument("--lr", type=positive_float)
    p.add_argument("--seed", type=seed_type)
    p.add_argument("--hidden", type=_widths, help="e.g. 128,128")
    p.add_argument("--epsilon-episodes", type=positive_int)
    p.add_argument("--train-max-steps", type=positive_int)
    p.add_argument("--eval-every", type=positive_int)
    p.add_argument("--eval-episodes", type=positive_int)
    p.add_argument("--height-map", metavar="MAP", help="map name or file")
    p.add_argument("--stuck-on-rate", type=_rate, help="mdqn: devices stuck at 1/Ron [-]")
    p.add_argument("--stuck-off-rate", type=_rate, help="mdqn: devices stuck at 1/Roff [-]")
    p.add_argument(
        "--fault-aware",
        action="store_true",
        default=None,
        help="mdqn: pairs programmed around their stuck devices",
    )
    p.add_argument(
        "--resume", metavar="CKPT", help="continue this checkpoint (its options by default)"
    )
    p.add_argument("--out", metavar="DIR", required=True)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    if defaults:
        d = TrainSpec()
        p.set_defaults(**{name: getattr(d, name) for name in _CLI_FIELDS})
    return p


def _widths(text: str) -> tuple[int, ...]:
    try:
        return tuple(positive_int(part) for part in text.split(","))
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers >= 1, got {text!r}"
        ) from None


def _rate(text: str) -> float:
    value = finite_float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


#: Options of ``--algo mdqn``'s fault injection, as :class:`nav.mdqn.MDQNHardware` fields.
_FAULT_OPTIONS = ("stuck_on_rate", "stuck_off_rate", "fault_aware")


def _fault_hardware(args: argparse.Namespace) -> dict[str, Any]:
    """The ``hardware`` fields of the fault options given (empty if none); raises ValueError
    naming the option when they cannot be used."""
    given = {
        name: getattr(args, name) for name in _FAULT_OPTIONS if getattr(args, name) is not None
    }
    if not given:
        return {}
    option = "--" + next(iter(given)).replace("_", "-")
    if args.resume is not None:
        raise ValueError(f"{option}: not with --resume (the checkpoint's faults are used)")
    if args.algo != "mdqn":
        raise ValueError(f"{option}: needs --algo mdqn, got --algo {args.algo}")
    on, off = given.get("stuck_on_rate", 0.0), given.get("stuck_off_rate", 0.0)
    if on + off > 1.0:
        raise ValueError(f"--stuck-on-rate + --stuck-off-rate must be <= 1, got {on} + {off}")
    return given


def seed_type(text: str) -> int:
    """argparse type: an integer seed >= 0."""
    value = finite_float(text)
    if value != int(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return int(value)


def spec_from_args(args: argparse.Namespace) -> TrainSpec:
    """The :class:`TrainSpec` of parsed command-line arguments."""
    spec = replace(TrainSpec(), **{name: getattr(args, name) for name in _CLI_FIELDS})
    hardware = _fault_hardware(args)
    return replace(spec, mdqn={**spec.mdqn, "hardware": hardware}) if hardware else spec


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m nav.train``."""
    args = build_parser().parse_args(argv)
    _fault_hardware(args)  # rejects misplaced fault options before anything runs
    if args.resume is None:
        spec = spec_from_args(args)
    elif not Path(args.resume).exists():
        raise ValueError(f"--resume: checkpoint {args.resume!r} not found")
    else:
        given = vars(build_parser(defaults=False).parse_args(argv))
        spec = resume_spec(args.resume, {k: given[k] for k in _CLI_FIELDS if given[k] is not None})
    argv_list = list(sys.argv[1:] if argv is None else argv)
    command = shlex.join(["python", "-m", "nav.train", *argv_list])
    result = run_training(
        spec, args.out, resume=args.resume, progress=not args.quiet, command=command
    )
    s = result.summary
    print(
        f"greedy success {s['greedy_success']:.2f}, path {s['greedy_path_length']} "
        f"(A* {s['optimal_path_length']}), convergence episode {s['convergence_episode']}, "
        f"{s['env_steps_per_s']:.0f} env steps/s -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
