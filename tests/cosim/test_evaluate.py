"""The sweep's evaluate action: the chip a flight programs, run in the environment alone."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from cosim import master, sweep
from cosim.evaluate import EPISODE_COLUMNS, weight_error
from cosim.scenario import load_scenario
from cosim.sweepfile import apply_settings

#: A small faulty chip with every step of the programming flow on: faults known and
#: compensated, spare columns, hidden-unit permutation, on-chip repair, ADC calibration.
CHIP = {
    "max_steps": 4,
    "episodes": 2,
    "accelerator.d2d": 0.05,
    "accelerator.read_noise": 0.02,
    "accelerator.stuck_on_rate": 0.05,
    "accelerator.stuck_off_rate": 0.01,
    "accelerator.fault_aware": True,
    "accelerator.spare_cols": 2,
    "accelerator.permute_hidden": True,
    "accelerator.repair": "distill",
    "accelerator.repair_steps": 2,
    "accelerator.repair_rounds": 1,
    "accelerator.repair_observations": 40,
    "accelerator.adc_range": "percentile",
    "accelerator.adc_calibration_steps": 16,
}


def _conductances(engine: Any) -> list[np.ndarray]:
    return [
        g
        for layer in engine.mlp.layers
        for row in layer.tiles
        for tile in row
        for g in (tile.g_pos, tile.g_neg)
    ]


def _run(action: str, seed: int, folder: Path, monkeypatch: pytest.MonkeyPatch) -> Any:
    """Run one sweep point with ``action``; the chip it programmed and its done-record."""
    programmed: list[Any] = []
    original = master.program_engine

    def recording(*args: Any) -> Any:
        programmed.append(original(*args))
        return programmed[-1]

    monkeypatch.setattr(master, "program_engine", recording)
    scenario = apply_settings(load_scenario("ideal"), seed, CHIP)
    task = sweep.PointTask("p", scenario, str(folder), "test", True, None, action)
    record = sweep.run_point(task)
    assert record["status"] == "ok", record
    (engine,) = programmed
    return engine


@pytest.mark.slow  # three chips programmed and repaired, one flown: ~30 s on a loaded host
@pytest.mark.needs_gcc
def test_an_evaluate_point_programs_the_chip_a_fly_point_programs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    flown = _run("fly", 3, tmp_path / "fly", monkeypatch)
    evaluated = _run("evaluate", 3, tmp_path / "evaluate", monkeypatch)
    other = _run("evaluate", 4, tmp_path / "other", monkeypatch)
    assert flown.repair_result is not None and evaluated.repair_result is not None
    pairs = list(zip(_conductances(flown), _conductances(evaluated), strict=True))
    assert pairs and all(np.array_equal(a, b) for a, b in pairs)
    assert not all(  # another seed is another chip: the comparison can fail
        np.array_equal(a, b)
        for a, b in zip(_conductances(flown), _conductances(other), strict=True)
    )
    fly = json.loads((tmp_path / "fly" / "summary.json").read_text())
    ours = json.loads((tmp_path / "evaluate" / "summary.json").read_text())
    assert ours["programming_energy_j"] == fly["programming_energy_j"]
    for key in ("stuck_on_detected", "stuck_off_detected", "pulses"):
        assert ours["programming"][key] == fly["programming"][key]


def test_evaluate_point_outputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    engine = _run("evaluate", 1, tmp_path / "p", monkeypatch)
    episodes = pd.read_csv(tmp_path / "p" / "episodes.csv")
    summary = json.loads((tmp_path / "p" / "summary.json").read_text())
    assert list(episodes.columns) == list(EPISODE_COLUMNS) and len(episodes) == 2
    assert (episodes["steps"] <= 4).all() and (episodes["path_cells"] <= episodes["steps"]).all()
    assert summary["steps"] == episodes["steps"].sum() > 0
    # the decisions' energy is what the ledger charged for them (calibration reads before)
    total = summary["energy_j"]["inference_energy_j"]
    assert total == pytest.approx(episodes["inference_energy_j"].sum())
    assert 0 < total <= engine.ledger.inference_energy_j
    assert summary["per_step"]["inference_energy_j"] == pytest.approx(total / summary["steps"])
    assert summary["success_rate"] == episodes["success"].mean()
    assert summary["weight_error"]["all"] > 0 and summary["action"] == "evaluate"
    assert summary["accelerator"] == "memristive" and summary["policy_sensor_preset"] == "table1"
    assert summary["gnss"] is None  # table1 sensors carry no receiver
    # the bundled static policy was trained hardware-aware, without stuck-at faults
    assert (summary["policy_stuck_on_rate"], summary["policy_stuck_off_rate"]) == (0.0, 0.0)


def test_the_policy_s_training_faults_are_read_from_its_sidecar(tmp_path: Path) -> None:
    from cosim.policy import policy_fault_injection
    from cosim.scenario import parse
    from nav.agents import DQNAgent

    checkpoint = tmp_path / "fi.pt"
    hardware = {"stuck_on_rate": 0.0904, "stuck_off_rate": 0.0175, "fault_aware": True}
    spec = {"algo": "mdqn", "mdqn": {"hardware": hardware}}
    DQNAgent(4, 6, seed=0).save(checkpoint, extra={"train_spec": spec})
    scenario = parse(f'[policy]\nname = "auto"\ncheckpoint = "{checkpoint}"\n')
    assert policy_fault_injection(scenario) == {
        "policy_stuck_on_rate": 0.0904,
        "policy_stuck_off_rate": 0.0175,
    }
    bundled = policy_fault_injection(load_scenario("dynamic"))
    assert bundled == {"policy_stuck_on_rate": 0.0, "policy_stuck_off_rate": 0.0}


class _Agent:
    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]]) -> None:
        self.layers = layers

    def linear_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return self.layers


class _Chip:
    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray | None]]) -> None:
        self.mlp = self
        self.layers = layers

    def effective_weights(self) -> list[tuple[np.ndarray, np.ndarray | None]]:
        return self.layers

    def weight_error_by_pair_class(self) -> dict[str, float]:
        return {"healthy": 0.25, "one_stuck": 0.5, "both_stuck": 0.25}


def test_weight_error_is_the_relative_frobenius_error_over_all_layers() -> None:
    w1, w2 = np.array([[3.0, 0.0]]), np.array([[0.0], [4.0]])  # ‖W‖ = 5
    b1, b2 = np.array([1.0]), np.array([0.0, 0.0])
    agent = _Agent([(w1, b1), (w2, b2)])
    dw1, dw2 = np.array([[0.0, 3.0]]), np.array([[4.0], [0.0]])  # ‖ΔW‖ = 5
    chip = _Chip([(w1 + dw1, b1 * 2), (w2 + dw2, None)])
    error = weight_error(agent, chip)
    assert error["all"] == pytest.approx(1.0)
    assert error["layers"] == pytest.approx([1.0, 1.0])
    assert error["bias"] == pytest.approx(1.0)  # only the layer whose bias is on the chip
    assert error["squared_by_pair_class"] == chip.weight_error_by_pair_class()  # the chip's own
    assert weight_error(agent, _Chip(agent.layers))["all"] == 0.0
