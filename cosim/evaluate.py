"""A policy on one programmed chip in the navigation environment alone (the sweep's
``evaluate`` action): the chip without the vehicle.

:func:`evaluate` programs the scenario's chip for its seed exactly as a flight does
(:func:`cosim.master.program_engine`: the same programming flow, faults, spare columns,
hidden-unit permutation, on-chip repair and ADC calibration, so the same seed gives the same
conductances), then runs ``scenario.episodes`` greedy episodes of the policy in the
scenario's environment (:func:`cosim.master.make_env`: its map, moving obstacles, sensing
mode and sensor preset) with every Q value read through the memristive forward
(:meth:`cosim.inference.QEngine.infer`: DAC/ADC quantisation, read noise, the ledger's energy
per read). The first episode's environment is seeded with the scenario's seed and the
next ones continue its stream, as in a flight.

What it models of the chip is what a flight models of it. What it leaves out:

* the vehicle: each action moves the agent exactly one voxel (:meth:`nav.env.UAVGridEnv.step`),
  where a flight moves it to wherever the FMU's dynamics flew it
  (:meth:`nav.env.UAVGridEnv.step_flown`); no tracking violations, no crash inside a
  static obstacle between voxels, and the path length is the voxel centres' path
  (moves × ``vehicle.cell_size_m``), not the flown one;
* the link (MAVLink, loss, latency) and the decision-latency chain (sensing, inference and
  link latency, deadline misses): a decision acts in its own step;
* motion and sensing energy: only the chip's (inference and programming) is counted.

Outputs in the point's folder: ``episodes.csv`` (:data:`EPISODE_COLUMNS`) and
``summary.json`` (the keys of a flight's summary that apply, under the same names, and
``weight_error``).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from accel.network import relative_error
from cosim.scenario import Scenario
from memcosim.outputs import write_csv, write_json

#: Columns of an evaluate point's ``episodes.csv``: success (goal reached), steps, moves
#: between voxels, path [m] (moves × cell size), collisions and boundary pushes, the chip's
#: inference energy over the episode [J], and the measured host time of the episode [s].
EPISODE_COLUMNS = (
    "episode",
    "success",
    "steps",
    "path_cells",
    "path_m",
    "collisions",
    "boundary_violations",
    "inference_energy_j",
    "host_time_s",
)


def weight_error(agent: Any, engine: Any) -> dict[str, Any]:
    """‖W_eff − W‖/‖W‖ of the programmed chip against the trained network (Frobenius norms):
    over all layers' weights together (``all``) and per layer (``layers``); biases apart
    (``bias``, over all layers); the squared error of weights and biases together split by
    how many devices of each pair are stuck (``squared_by_pair_class``,
    :meth:`accel.network.MemristiveMLP.weight_error_by_pair_class`). W_eff is what the
    stored conductances implement (:meth:`accel.network.MemristiveMLP.effective_weights`:
    variation, faults and their compensation, without the read path's quantisation and
    noise)."""
    trained = agent.linear_layers()
    programmed = engine.mlp.effective_weights()
    pairs = list(zip(trained, programmed, strict=True))
    weights = [(w, we) for (w, _), (we, _) in pairs]
    biases = [(b, be) for (_, b), (_, be) in pairs if be is not None]

    def joint(items: list[tuple[np.ndarray, np.ndarray]]) -> float:
        target, got = (np.concatenate([np.ravel(x[k]) for x in items]) for k in (0, 1))
        return relative_error(got, target)

    return {
        "all": joint(weights),
        "layers": [relative_error(we, w) for w, we in weights],
        "bias": joint(biases) if biases else None,
        "squared_by_pair_class": engine.mlp.weight_error_by_pair_class(),
        "modelled": True,
    }


def run_episodes(scenario: Scenario, engine: Any, reward: str) -> list[dict[str, Any]]:
    """``scenario.episodes`` greedy episodes on ``engine``'s chip (rows of ``episodes.csv``)."""
    from cosim.master import make_env

    env = make_env(scenario, reward)
    cell_m = scenario.vehicle.cell_size_m
    rows = []
    for episode in range(scenario.episodes):
        began = time.perf_counter()
        obs, info = env.reset(seed=scenario.seed if episode == 0 else None)
        pose, moves = info["pose"], 0
        steps = collisions = boundary = 0
        energy_j, goal = 0.0, False
        for _ in range(scenario.max_steps):
            inference = engine.infer(obs)
            energy_j += inference.energy_j
            obs, _, terminated, truncated, info = env.step(int(np.argmax(inference.q)))
            events = info["events"]
            steps += 1
            moves += info["pose"] != pose
            pose = info["pose"]
            collisions += bool(events["collision"])
            boundary += bool(events["boundary"])
            goal = bool(events["goal"])
            if terminated or truncated:
                break
        rows.append(
            {
                "episode": episode,
                "success": goal,
                "steps": steps,
                "path_cells": moves,
                "path_m": moves * cell_m,
                "collisions": collisions,
                "boundary_violations": boundary,
                "inference_energy_j": energy_j,
                "host_time_s": time.perf_counter() - began,
            }
        )
    env.close()
    return rows


def evaluate(scenario: Scenario, out: Path, command: str) -> int:
    """Program the scenario's chip for its seed, run its episodes in the environment alone,
    write ``episodes.csv`` and ``summary.json`` into the existing folder ``out``; exit status
    0 (or 2: the scenario is not memristive, or its policy is unavailable)."""
    import sys

    from cosim.master import program_engine
    from cosim.policy import (
        load_policy,
        policy_fault_injection,
        policy_gnss,
        policy_name,
        policy_reward,
        policy_sensor_preset,
    )
    from cosim.run import programming_summary

    if scenario.accelerator.mode != "memristive":
        sys.stderr.write("error: accelerator.mode: evaluate programs a chip; needs 'memristive'\n")
        return 2
    began = time.perf_counter()
    try:
        agent = load_policy(scenario)
    except ValueError as exc:  # PolicyUnavailable
        sys.stderr.write(f"error: {exc}\n")
        return 2
    reward = policy_reward(scenario)
    engine = program_engine(scenario, agent, reward)
    programmed_s = time.perf_counter() - began
    rows = run_episodes(scenario, engine, reward)
    episodes = pd.DataFrame(rows, columns=list(EPISODE_COLUMNS))
    ok = episodes[episodes["success"]]
    ledger = engine.ledger
    steps = int(episodes["steps"].sum())
    energy_j = float(episodes["inference_energy_j"].sum())

    def mean(frame: pd.DataFrame, column: str) -> float | None:
        return float(frame[column].mean()) if len(frame) else None

    repair = dataclasses.asdict(engine.repair_result) if engine.repair_result else None
    summary = {
        "action": "evaluate",
        "scenario": scenario.name,
        "policy": policy_name(scenario) or scenario.policy.checkpoint,
        "reward": reward,
        "sensor_preset": scenario.sensors.preset,
        "policy_sensor_preset": policy_sensor_preset(scenario),
        "gnss": scenario.sensors.gnss if scenario.sensors.preset == "realistic" else None,
        "policy_gnss": policy_gnss(scenario),
        "degradations": scenario.sensors.degradation_label(),
        **policy_fault_injection(scenario),
        "accelerator": scenario.accelerator.mode,
        "seed": scenario.seed,
        "episodes": len(episodes),
        "steps": steps,
        "success_rate": mean(episodes, "success"),
        "mean_path_cells_success": mean(ok, "path_cells"),
        "mean_path_m_success": mean(ok, "path_m"),
        "mean_steps_success": mean(ok, "steps"),
        "collisions": int(episodes["collisions"].sum()),
        "boundary_violations": int(episodes["boundary_violations"].sum()),
        "energy_j": {"inference_energy_j": energy_j},
        "per_step": {"inference_energy_j": energy_j / steps if steps else None},
        "programming": programming_summary(ledger, repair),
        "programming_energy_j": ledger.energy_j["programming"],
        "weight_error": weight_error(agent, engine),
        "host_time_s_measured": {
            "programming": programmed_s,
            "episodes": float(episodes["host_time_s"].sum()),
        },
        "leaves_out": ["vehicle dynamics", "link", "decision latency", "motion/sensing energy"],
        "scenario_config": dataclasses.asdict(scenario),
        "command": command,
    }
    write_csv(out / "episodes.csv", episodes)
    write_json(out / "summary.json", summary)
    return 0
