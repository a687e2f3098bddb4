"""The training loop of a run and the files it writes (:func:`run_training`).

With an output directory a run writes:

- ``episodes.csv`` — one row per training episode (columns :data:`EPISODE_COLUMNS`), with the
  greedy evaluation's success rate and mean path length on the evaluation episodes;
- ``learning_curve.png`` — episode return and moving-window success
  (:func:`learning_curve_figure`);
- ``best.pt`` / ``last.pt`` (+ ``.json`` sidecars, :mod:`nav.training.resume`; ``last`` with
  its replay buffer, so that a run can continue from it) — ``best`` is the policy of the
  greedy evaluation with the highest success, then the shortest path, then the latest;
- ``summary.json`` — ``greedy_success``, ``greedy_path_length`` (final evaluation),
  ``best_greedy_success``, ``best_greedy_path_length``, ``optimal_path_length``,
  ``convergence_episode``, ``first_greedy_success_episode``, ``episodes``, ``seed``,
  ``env_steps`` and ``env_steps_per_s`` (training steps, learning included, per second of
  training time), ``train_success_rate``, local-minimum figures, the spec and the command; for
  ``algo="mdqn"`` also ``mdqn``: the ex-situ evaluation on the memristive network
  (:func:`nav.mdqn.ex_situ_evaluation`: success, path length, inference energy and latency per
  step from the ledger, programming energy, weight error) of the final policy, and
  ``mdqn_best``: the same for the best greedy evaluation's policy.

A spec with ``objective="distill"`` runs :func:`nav.training.distill.run_distillation`
instead, which writes the same files (its module doc says what they hold).

Greedy evaluation (:func:`nav.training.metrics.greedy_stats`): every ``eval_every`` episodes
and after the last, ``eval_episodes`` episodes at ε = 0 on a separate env with the evaluation
cap, sensor-noise seeds ``seed + 1000003 + k``. The figures' definitions are
:mod:`nav.training.metrics`'.
"""

from __future__ import annotations

import copy
import math
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from memcosim.outputs import prepare_out_dir, write_csv, write_figure, write_json
from nav.agents import DQNAgent, run_episode
from nav.env import grid_env
from nav.training.metrics import (
    convergence_episode,
    first_full_success_episode,
    greedy_stats,
    optimal_path_length,
)
from nav.training.resume import load_for_resume, sidecar_extra
from nav.training.spec import TrainSpec, make_agent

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


@dataclass
class TrainResult:
    """What :func:`run_training` returns."""

    agent: DQNAgent
    episodes: pd.DataFrame
    summary: dict[str, Any]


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
    :data:`nav.training.resume.RESUMABLE_FIELDS`) to continue from (counters, ε, generators,
    optimizer and — if saved — replay restored); ``spec.episodes`` more episodes are run.
    Inputs are checked before ``out`` is created.
    """
    command = command if command is not None else shlex.join([sys.executable, *sys.argv])
    if spec.objective == "distill":
        from nav.training.distill import run_distillation

        if resume is not None:
            raise ValueError("--resume: a distillation cannot be continued; --init a new one")
        return TrainResult(*run_distillation(spec, out, command=command))
    env = spec.make_env(training=True)
    eval_env = spec.make_env(training=False)
    agent = make_agent(spec, env) if resume is None else load_for_resume(spec, resume, env)
    out_dir = prepare_out_dir(out) if out is not None else None  # once the inputs are valid
    rows: list[dict[str, Any]] = []
    best = BestPolicy(spec, env, out_dir, command)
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
            best.offer(agent, rate, length, k)
        rows.append(row)
        if bar is not None:
            bar.set_postfix(ret=f"{stats.episode_return:.1f}", win=int(row["success"]))
            bar.update(1)
    if bar is not None:
        bar.close()
    frame = pd.DataFrame(rows, columns=list(EPISODE_COLUMNS))
    summary = {
        **greedy_summary(frame, best, eval_env, spec),
        "env_steps": int(steps),
        "env_steps_per_s": steps / t_train if t_train > 0 else math.nan,
        "local_minima_per_episode": float(frame["local_minima"].mean()),
        "greedy_local_minimum_rate": float(frame["greedy_local_minimum_rate"].iloc[-1]),
        "first_greedy_success_episode": first_full_success_episode(frame),
        "spec": spec.to_dict(),
        "resumed_from": None if resume is None else str(resume),
        "command": command,
    }
    summary.update(mdqn_summary(agent, best.state, eval_env, spec, eval_seed))
    if out_dir is not None:
        extra = sidecar_extra(spec, 0.0, env)
        agent.save(out_dir / "last.pt", command=command, save_replay=True, extra=extra)
        write_csv(out_dir / "episodes.csv", frame)
        write_figure(out_dir / "learning_curve.png", learning_curve_figure(frame, spec))
        write_json(out_dir / "summary.json", summary)
    return TrainResult(agent, frame, summary)


class BestPolicy:
    """The best greedy evaluation of a run so far: the highest success, then the shortest
    path, then the latest; its weights, and (with an output folder) its ``best.pt``."""

    def __init__(self, spec: TrainSpec, env: Any, out_dir: Path | None, command: str) -> None:
        self.spec, self.env, self.out_dir, self.command = spec, env, out_dir, command
        self.key: tuple[float, float, int] | None = None
        self.success, self.path_length = 0.0, math.nan
        self.state: dict[str, Any] = {}

    def offer(self, agent: DQNAgent, success: float, path_length: float, episode: int) -> None:
        """Keep ``agent``'s online weights if this evaluation (success rate, mean path of the
        successful episodes [steps], NaN if none) is at least as good as the best so far."""
        key = (success, -path_length if not math.isnan(path_length) else -math.inf, episode)
        if self.key is not None and key < self.key:
            return
        self.key, self.success, self.path_length = key, success, path_length
        self.state = copy.deepcopy(agent.online.state_dict())
        if self.out_dir is not None:
            extra = sidecar_extra(self.spec, success, self.env)
            agent.save(self.out_dir / "best.pt", command=self.command, extra=extra)


def greedy_summary(
    frame: pd.DataFrame, best: BestPolicy, eval_env: Any, spec: TrainSpec
) -> dict[str, Any]:
    """The summary's fields every run has, from its ``episodes.csv`` frame: the final and the
    best greedy evaluation, the optimum, convergence, episodes, seed, training success."""
    final_rate, final_len = frame["greedy_success"].iloc[-1], frame["greedy_path_length"].iloc[-1]
    return {
        "greedy_success": float(final_rate),
        "greedy_path_length": None if math.isnan(final_len) else float(final_len),
        "best_greedy_success": float(best.success),
        "best_greedy_path_length": None if math.isnan(best.path_length) else best.path_length,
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
        "train_success_rate": float(frame["success"].mean()),
    }


def mdqn_summary(
    agent: DQNAgent, best_state: dict[str, Any], eval_env: Any, spec: TrainSpec, eval_seed: int
) -> dict[str, Any]:
    """For ``algo="mdqn"``, the summary's ``mdqn`` and ``mdqn_best``: the ex-situ evaluation
    (:func:`nav.mdqn.ex_situ_evaluation`) of the final network and of the weights
    ``best_state`` on a chip with the spec's noise model's hardware; {} for other algos."""
    if spec.algo != "mdqn":
        return {}
    from nav.mdqn import NoiseModel, ex_situ_evaluation

    hw = NoiseModel(**spec.mdqn).hardware  # the chip trained for
    final = ex_situ_evaluation(agent, eval_env, spec.eval_episodes, eval_seed, hw)
    best = DQNAgent(agent.obs_dim, agent.n_actions, agent.config, seed=agent.seed)
    best.online.load_state_dict(best_state)
    return {
        "mdqn": final,
        "mdqn_best": ex_situ_evaluation(best, eval_env, spec.eval_episodes, eval_seed, hw),
    }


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
