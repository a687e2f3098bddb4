"""Fault-injection distillation (``nav.train --objective distill``): a trained policy made
tolerant of a chip's defects before any chip is known.

Fine-tuning with TD learning and faults injected (``--algo mdqn --stuck-on-rate R``) fits a
moving target through a different faulty network every minibatch; at a measured chip's
stuck-at rates it has not yielded a policy that flies. This objective fits a fixed target
instead. The ``init`` checkpoint is the *teacher* (its fault-free policy reaches the goal); a
copy of it, the *student*, is trained so that on a freshly drawn faulty chip c per minibatch
its advantages match the teacher's:

    L(θ) = E_c E_s ‖A(s; F_c(θ) + σ·Z) − A(s; θ_T)‖²,   A(s; ·) = Q(s, ·) − mean_a Q(s, a)

with F_c the weights the pairs of chip c represent (its devices stuck at the spec's rates,
pairs fault-aware or not: :func:`nav.mdqn.stuck_pair_weights`), σ·Z the Gaussian
programming and read error of :class:`nav.mdqn.HardwareAwareAgent` and θ_T the teacher's
weights. The greedy action depends on the advantages only, so a student that matches them on
most chips acts as the teacher does on those chips. This is knowledge distillation (Hinton,
Vinyals and Dean, arXiv:1503.02531, 2015) with fault injection in the student's forward
pass, the chip-agnostic counterpart of the on-chip repair (:mod:`accel.repair`), which fits
one known chip.

States. A faulty chip drives the vehicle into states the teacher never visits, and those are
where the student's actions matter. So the data grow by DAgger (Ross, Gordon and Bagnell,
AISTATS 2011): the first round's states come from ``eval_every`` ε-greedy episodes of the
teacher (ε = :attr:`DistillConfig.teacher_epsilon`); then each of the spec's ``episodes``
episodes is flown by the current student on its own freshly drawn chip (ε =
:attr:`DistillConfig.student_epsilon`), every observation it acts on is added, and the
teacher labels all of them. After every ``eval_every`` student episodes (a round) the student
takes :attr:`DistillConfig.steps` Adam steps (learning rate ``lr``) on minibatches of
:attr:`DistillConfig.batch_size` drawn from all states so far, then is evaluated greedily on
``eval_episodes`` fresh chips (one episode each, sensor-noise seeds ``seed + 1000003 + k``).

A run writes what :mod:`nav.training.runner` writes (``episodes.csv`` with one row per student
episode, the greedy columns filled at the rounds' ends and ``mean_loss`` the round's mean
loss; ``learning_curve.png``; ``best.pt`` / ``last.pt`` without replay; ``summary.json``),
and ``summary.json`` adds ``distill``: the states fitted and each round's loss. Its ``mdqn``
and ``mdqn_best`` are the ex-situ evaluation on one programmed chip with the spec's faults
(:func:`nav.mdqn.ex_situ_evaluation`). A distillation cannot be resumed (``--resume``);
another one can start from its checkpoint with ``--init``.

Limits: the chips drawn here are the training noise model's (independent stuck devices,
nominal G_min/G_max, one lumped σ redrawn per forward pass), without spare columns or
permutation; the student's greedy evaluation uses the same model, and a real chip's
figures are the co-simulation's (``cosim.sweep``'s ``evaluate`` action).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from memcosim.outputs import prepare_out_dir, write_csv, write_figure, write_json
from nav.agents import DQNAgent, run_episode
from nav.env import grid_env
from nav.mdqn import HardwareAwareAgent
from nav.training.resume import sidecar_extra
from nav.training.spec import TrainSpec, make_agent


@dataclass(frozen=True)
class DistillConfig:
    """Options of a distillation run (``TrainSpec.distill``). Defaults: ours, chosen in a short
    trial on the bundled ``dynamic`` policy at a measured chip's stuck-at rates; what they gave
    there is in ``dynamic_fi``'s sidecar (:mod:`nav.policies`).

    Attributes
    ----------
    steps : int
        Adam steps per round [-].
    batch_size : int
        States per minibatch (one chip per minibatch) [-].
    teacher_epsilon : float
        ε of the teacher's episodes that seed the data [-].
    student_epsilon : float
        ε of the student's episodes on drawn chips [-].
    """

    steps: int = 600
    batch_size: int = 256
    teacher_epsilon: float = 0.2
    student_epsilon: float = 0.1

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"distill.{name} must be an integer >= 1, got {value!r}")
        for name in ("teacher_epsilon", "student_epsilon"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"distill.{name} must be in [0, 1], got {value!r}")


def advantages(q: torch.Tensor) -> torch.Tensor:
    """A = Q − mean over actions of Q, per row [the units of Q]."""
    return q - q.mean(dim=-1, keepdim=True)


def run_distillation(
    spec: TrainSpec, out: str | Path | None, *, command: str
) -> tuple[HardwareAwareAgent, pd.DataFrame, dict[str, Any]]:
    """Distil ``spec.init`` into a fault-tolerant student as the module doc says; with ``out``
    write its files. Returns the student, the episode table and the summary."""
    from nav.training.runner import (
        EPISODE_COLUMNS,
        BestPolicy,
        greedy_summary,
        learning_curve_figure,
        mdqn_summary,
    )

    config = DistillConfig(**spec.distill)
    env = spec.make_env(training=True)
    eval_env = spec.make_env(training=False)
    student = make_agent(spec, env)
    if not isinstance(student, HardwareAwareAgent):  # TrainSpec guarantees algo "mdqn"
        raise TypeError("distillation needs a HardwareAwareAgent")
    teacher = DQNAgent(student.obs_dim, student.n_actions, student.config, seed=spec.seed)
    teacher.online.load_state_dict(student.online.state_dict())
    out_dir = prepare_out_dir(out) if out is not None else None  # once the inputs are valid
    optimizer = torch.optim.Adam(student.online.parameters(), lr=spec.lr)
    batches = torch.Generator().manual_seed(spec.seed + 0xD15)
    states: list[np.ndarray] = []

    def collect(step: dict[str, Any]) -> None:
        states.append(np.asarray(step["obs"], dtype=np.float32))

    student.q_function = teacher.network_q
    for k in range(spec.eval_every):
        seed = spec.seed if k == 0 else None
        run_episode(
            env, student, learn=False, epsilon=config.teacher_epsilon, seed=seed, on_step=collect
        )
    rows: list[dict[str, Any]] = []
    round_losses: list[float] = []
    best = BestPolicy(spec, env, out_dir, command)
    eval_seed = spec.seed + 1_000_003
    env_steps, began = 0, time.perf_counter()
    for k in range(spec.episodes):
        student.q_function = student.chip_q_function(student.draw_chip())
        stats = run_episode(
            env, student, learn=False, epsilon=config.student_epsilon, on_step=collect
        )
        env_steps += stats.length
        row = {
            "episode": k + 1,
            "return": stats.episode_return,
            "length": stats.length,
            "success": bool(stats.info.get("events", {}).get("goal", False)),
            "collision": bool(stats.info.get("collision", False)),
            "truncated": stats.truncated,
            "epsilon": config.student_epsilon,
            "mean_loss": math.nan,
            "local_minima": int(getattr(grid_env(env).reward_fn, "local_minima", 0)),
            "env_steps": env_steps,
            "greedy_success": math.nan,
            "greedy_path_length": math.nan,
            "greedy_local_minimum_rate": math.nan,
        }
        if (k + 1) % spec.eval_every == 0 or k + 1 == spec.episodes:
            row["mean_loss"] = _fit(student, teacher, states, optimizer, batches, config)
            round_losses.append(row["mean_loss"])
            rate, length = greedy_on_chips(student, eval_env, spec.eval_episodes, eval_seed)
            row["greedy_success"], row["greedy_path_length"] = rate, length
            best.offer(student, rate, length, k)
        rows.append(row)
    student.q_function = None
    frame = pd.DataFrame(rows, columns=list(EPISODE_COLUMNS))
    summary: dict[str, Any] = {
        **greedy_summary(frame, best, eval_env, spec),
        "greedy_on": f"{spec.eval_episodes} chips drawn from the training noise model",
        "env_steps": int(env_steps),
        "env_steps_per_s": env_steps / (time.perf_counter() - began),
        "distill": {
            **asdict(config),
            "states": len(states),
            "round_losses": round_losses,
        },
        "spec": spec.to_dict(),
        "resumed_from": None,
        "command": command,
        **mdqn_summary(student, best.state, eval_env, spec, eval_seed),
    }
    if out_dir is not None:
        student.save(out_dir / "last.pt", command=command, extra=sidecar_extra(spec, 0.0, env))
        write_csv(out_dir / "episodes.csv", frame)
        write_figure(out_dir / "learning_curve.png", learning_curve_figure(frame, spec))
        write_json(out_dir / "summary.json", summary)
    return student, frame, summary


def _fit(
    student: HardwareAwareAgent,
    teacher: DQNAgent,
    states: list[np.ndarray],
    optimizer: torch.optim.Optimizer,
    batches: torch.Generator,
    config: DistillConfig,
) -> float:
    """``config.steps`` Adam steps of the module doc's loss on the states so far (the
    teacher's advantages computed once); returns the mean loss over the steps."""
    x = torch.from_numpy(np.stack(states))
    with torch.no_grad():
        target = advantages(torch.from_numpy(teacher.network_q(x.numpy())).float())
    total = 0.0
    for _ in range(config.steps):
        index = torch.randint(len(x), (config.batch_size,), generator=batches)
        with student.on_chip(student.draw_chip()):
            q = student.train_q(x[index])
        loss = torch.mean((advantages(q) - target[index]) ** 2)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        total += loss.item()
    return total / config.steps


def greedy_on_chips(
    student: HardwareAwareAgent, env: Any, chips: int, seed: int
) -> tuple[float, float]:
    """Greedy episodes of the student, episode k on its own freshly drawn chip with sensor
    seed ``seed + k``: the success rate and the mean steps of the successful ones (NaN if
    none)."""
    previous = student.q_function
    wins = []
    try:
        for k in range(chips):
            student.q_function = student.chip_q_function(student.draw_chip())
            stats = run_episode(env, student, learn=False, epsilon=0.0, seed=seed + k)
            if stats.info.get("events", {}).get("goal", False):
                wins.append(stats.length)
    finally:
        student.q_function = previous
    return len(wins) / chips, float(np.mean(wins)) if wins else math.nan
