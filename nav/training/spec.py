"""What a training run is: :class:`TrainSpec`, its allowed choices, and the agent it builds.

A run is one scenario (``static`` → ``nav/UAVGrid-v0``, ``dynamic`` → ``nav/UAVGridDynamic-v0``,
``crossing`` → ``nav/UAVGridCrossing-v0``, ``crossing-random`` →
``nav/UAVGridCrossingRandom-v0``: movers redrawn each episode), one reward design of
:mod:`nav.rewards`, one algorithm, one seed.

``algo="mdqn"`` is Double DQN trained hardware-aware (:class:`nav.mdqn.HardwareAwareAgent`,
weight noise measured from the device model) and evaluated both in software and, at the end,
ex situ on :class:`accel.network.MemristiveMLP` (:class:`nav.mdqn.MDQNHardware` defaults);
:attr:`TrainSpec.mdqn` carries the keyword arguments of its :class:`nav.mdqn.NoiseModel`
(stuck-at faults as ``{"hardware": {...}}``).

A spec with :attr:`TrainSpec.init` starts its networks from a trained checkpoint's weights
(a fine-tune, :mod:`nav.training.finetune`); everything else of the run is the spec's own.
``objective="distill"`` fine-tunes that checkpoint by fault-injection distillation instead of
TD learning (:mod:`nav.training.distill`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym

from nav.agents import DQNAgent, DQNConfig, EpsilonSchedule
from nav.agents.dqn import LossName
from nav.rewards import REWARDS
from nav.sensors import (
    DEFAULT_GNSS,
    DEFAULT_SENSOR_PRESET,
    GNSS_RECEIVERS,
    SENSOR_PRESETS,
    RealisticSensorConfig,
)
from nav.world import DEFAULT_STEP_S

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
#: Training objectives: TD learning (DQN's), or fault-injection distillation of the ``init``
#: checkpoint (:mod:`nav.training.distill`).
OBJECTIVES = ("td", "distill")
#: Sensing modes the trainer accepts (the env's, without the sensor-less ``truth``).
SENSING = ("single", "dual", "multi")
#: Fusion wiring: ``data`` — the plain agent on the env's (data-level fused) observation;
#: ``multi_level`` — :class:`nav.multimodal.MultiModalAgent` (feature-level gate trained with
#: the network) acting by decision-level fusion of per-modality Q values
#: (:class:`nav.multimodal.DecisionFusionQ`) in greedy evaluation.
FUSION = ("data", "multi_level")
#: Reward designs the trainer accepts: :data:`nav.rewards.REWARDS`.
REWARD_DESIGNS = tuple(REWARDS)
#: The :class:`TrainSpec` fields the command line (:mod:`nav.train`) sets; argparse ``dest``
#: = field name.
CLI_FIELDS = (
    "scenario",
    "reward",
    "algo",
    "sensing",
    "fusion",
    "sensor_preset",
    "gnss",
    "episodes",
    "lr",
    "seed",
    "epsilon_episodes",
    "hidden",
    "train_max_steps",
    "eval_every",
    "eval_episodes",
    "height_map",
    "step_s",
    "init",
    "objective",
)


def option_name(name: str) -> str:
    """How a message names :class:`TrainSpec` field ``name``: its command-line option, or the
    field's name if the command line does not set it.

    >>> option_name("scenario"), option_name("train_max_steps"), option_name("loss")
    ('--env', '--train-max-steps', 'loss')
    """
    if name not in CLI_FIELDS:
        return name
    return "--env" if name == "scenario" else "--" + name.replace("_", "-")


@dataclass(frozen=True)
class TrainSpec:
    """Everything that defines a training run (stored in ``summary.json`` and the sidecar).

    Attributes
    ----------
    scenario : str
        A name of :data:`SCENARIOS`.
    reward : str
        A design of :data:`REWARD_DESIGNS` (default ``"geodesic"``, see :mod:`nav.rewards`).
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
    step_s : float
        The env's control period [s] (default :data:`nav.world.DEFAULT_STEP_S`, 0.2 s). It sets
        the sensors' per-step noise and correlation (the IMU's dead reckoning; with the
        realistic preset the BMI088's per-step sigma, the GNSS bias's phi, the EKF's dt); the
        drone still moves one cell per step. A policy meant for a co-simulation is trained at
        its ``vehicle.decision_period_s`` to see the sensors it will fly with.
    gnss : str
        The realistic preset's GNSS receiver (:data:`nav.sensors.GNSS_RECEIVERS`; default
        ``"consumer"``; ``"rtk"`` needs ``sensor_preset="realistic"``).
    mdqn : dict
        Keyword arguments of :class:`nav.mdqn.NoiseModel` for ``algo="mdqn"`` (default: none,
        σ measured from :class:`nav.mdqn.MDQNHardware`'s defaults).
    init : str or None
        The checkpoint whose online weights the run's online and target networks start from:
        a bundled policy name (:data:`nav.policies.ALL_POLICIES`) or a path to a checkpoint,
        recorded as given (:mod:`nav.training.finetune`; its obs_dim, n_actions and hidden
        widths must be the run's). ``None`` (default): the seed's random initialisation.
    objective : str
        One of :data:`OBJECTIVES`: ``"td"`` (default), or ``"distill"``, which needs
        ``algo="mdqn"`` and ``init`` (the teacher) and runs :mod:`nav.training.distill`.
    distill : dict
        Keyword arguments of :class:`nav.training.distill.DistillConfig` for
        ``objective="distill"`` (default: none, its defaults).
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
    sensor_preset: str = DEFAULT_SENSOR_PRESET
    gnss: str = DEFAULT_GNSS
    step_s: float = DEFAULT_STEP_S
    mdqn: dict[str, Any] = field(default_factory=dict)
    init: str | None = None
    objective: str = "td"
    distill: dict[str, Any] = field(default_factory=dict)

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
            "gnss": GNSS_RECEIVERS,
            "objective": OBJECTIVES,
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
        if self.gnss != DEFAULT_GNSS and self.sensor_preset != "realistic":
            raise ValueError(f"gnss {self.gnss!r} needs sensor_preset 'realistic'")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.init is not None and not (isinstance(self.init, str) and self.init):
            raise ValueError(f"init must be a policy name or checkpoint path, got {self.init!r}")
        if self.objective == "distill" and (self.algo != "mdqn" or self.init is None):
            raise ValueError(
                "objective 'distill' needs algo 'mdqn' (its noise model) and init (the teacher)"
            )
        if self.distill and self.objective != "distill":
            raise ValueError("distill options need objective 'distill'")
        if self.distill:
            from nav.training.distill import DistillConfig

            DistillConfig(**self.distill)  # rejects bad options with its own message
        if not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ValueError(f"step_s must be finite and > 0 [s], got {self.step_s}")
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
        """The env of this spec: capped at :attr:`train_max_steps` for training, or at
        :attr:`eval_max_steps` (with per-modality states for multi-level fusion) for greedy
        evaluation."""
        import nav  # noqa: F401  (registers the ids)

        cap = self.train_max_steps if training else self.eval_max_steps
        sensors = None
        if self.sensor_preset == "realistic":
            sensors = RealisticSensorConfig.for_step(self.step_s, gnss=self.gnss)
        return gym.make(
            self.env_id,
            sensing=self.sensing,
            reward=self.reward,
            max_episode_steps=cap,
            modality_states=self.fusion == "multi_level" and not training,
            height_map=self.height_map,
            sensor_preset=self.sensor_preset,
            sensors=sensors,
            step_s=self.step_s,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form. ``sensor_preset``, ``gnss``, ``step_s``, ``init``, ``objective`` and
        ``distill`` are left out at their defaults (``"table1"``, ``"consumer"``, 0.2 s, ``None``,
        ``"td"``, ``{}``), so that the specs recorded before the fields existed (the bundled
        policies') still compare equal; reading them back gives the defaults."""
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        defaults: tuple[tuple[str, Any], ...] = (
            ("sensor_preset", DEFAULT_SENSOR_PRESET),
            ("gnss", DEFAULT_GNSS),
            ("step_s", DEFAULT_STEP_S),
            ("init", None),
            ("objective", "td"),
            ("distill", {}),
        )
        for name, default in defaults:
            if data[name] == default:
                del data[name]
        return data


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
    """A fresh agent for ``spec`` and ``env`` (:func:`agent_factory`), its networks started
    from ``spec.init``'s weights when given (:func:`nav.training.finetune.start_from`)."""
    from nav.agents import env_dims
    from nav.training.finetune import start_from

    agent = agent_factory(spec)(*env_dims(env), spec.dqn_config(), seed=spec.seed)
    if spec.init is not None:
        start_from(agent, spec.init)
    return agent
