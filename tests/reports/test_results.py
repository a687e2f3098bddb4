"""The kept study tables of ``results/`` are what the project's tools make of their sweeps:
each folder's ``faults_sweep.csv`` (the chip studies), ``table9_lr_sweep.csv`` (Table 9) or
``sensing_sweep.csv`` (per-sensing-mode training) is recomputed from the ``sweep.csv`` files
it joins (``results/README.md`` names them) and must equal the stored one."""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd
import pytest

from reports.faults import faults_frame, read_sweeps
from reports.lr_sweep import lr_sweep_table, read_lr_sweeps
from reports.sensing_modes import read_sensing_sweeps, sensing_frame

RESULTS = Path(__file__).resolve().parents[2] / "results"
#: Folder -> the folders its faults_sweep.csv joins, in the order README.md gives them.
JOINED = {
    "mdqn-stuck-at-chips": ["mdqn-stuck-at-chips"],
    "mdqn-stuck-at-chips-repair": ["mdqn-stuck-at-chips", "mdqn-stuck-at-chips-repair"],
    "mdqn-stuck-at-chips-fi": [
        "mdqn-stuck-at-chips",
        "mdqn-stuck-at-chips-repair",
        "mdqn-stuck-at-chips-fi",
    ],
    "mdqn-spread-adc-chips": ["mdqn-spread-adc-chips"],
    "mdqn-spread-adc-chips-fi": ["mdqn-spread-adc-chips", "mdqn-spread-adc-chips-fi"],
    "mdqn-spread-adc-chips-repair": ["mdqn-spread-adc-chips", "mdqn-spread-adc-chips-repair"],
    "mdqn-spread-adc-chips-rungs": [
        "mdqn-spread-adc-chips",
        "mdqn-spread-adc-chips-repair",
        "mdqn-spread-adc-chips-rungs",
    ],
    "mdqn-ir-drop-chips": ["mdqn-ir-drop-chips"],
    "mdqn-ir-comp-chips": ["mdqn-ir-drop-chips", "mdqn-ir-comp-chips"],
    "mdqn-ir-repair-chips": [
        "mdqn-ir-drop-chips",
        "mdqn-ir-comp-chips",
        "mdqn-ir-repair-chips",
    ],
    "mdqn-read-noise-chips": ["mdqn-read-noise-chips"],
    "faults-flown": ["faults-flown"],
}


def test_every_kept_folder_with_a_faults_table_is_checked_here():
    kept = {p.parent.name for p in RESULTS.glob("*/faults_sweep.csv")}
    assert kept == set(JOINED)


@pytest.mark.parametrize("folder", sorted(JOINED))
def test_the_kept_faults_table_is_recomputed_from_its_sweeps(folder):
    stored = pd.read_csv(RESULTS / folder / "faults_sweep.csv")
    again = faults_frame(read_sweeps([RESULTS / name for name in JOINED[folder]]))
    again = pd.read_csv(io.StringIO(again.to_csv(index=False)))  # as written
    pd.testing.assert_frame_equal(again, stored, check_exact=False, rtol=1e-9)


def _table9(folders: list[Path]) -> pd.DataFrame:
    return lr_sweep_table(read_lr_sweeps(folders)).frame


def _sensing(folders: list[Path]) -> pd.DataFrame:
    return sensing_frame(read_sensing_sweeps(folders))


#: Folder -> (its table's file, the folders it joins, how reports.build computes the table).
TRAINED = {
    "table9-lr": ("table9_lr_sweep.csv", ["table9-lr"], _table9),
    "sensing-modes": ("sensing_sweep.csv", ["sensing-modes"], _sensing),
    "sensing-modes-pose": ("sensing_sweep.csv", ["sensing-modes-pose"], _sensing),
    "sensing-modes-degraded": (
        "sensing_sweep.csv",
        ["sensing-modes-pose", "sensing-modes-degraded"],
        _sensing,
    ),
}


def test_every_kept_folder_with_a_training_table_is_checked_here():
    kept = {
        p.parent.name
        for name in ("table9_lr_sweep.csv", "sensing_sweep.csv")
        for p in RESULTS.glob(f"*/{name}")
    }
    assert kept == set(TRAINED)


@pytest.mark.parametrize("folder", sorted(TRAINED))
def test_the_kept_training_table_is_recomputed_from_its_sweeps(folder):
    name, joined, compute = TRAINED[folder]
    stored = pd.read_csv(RESULTS / folder / name)
    again = compute([RESULTS / j for j in joined])
    again = pd.read_csv(io.StringIO(again.to_csv(index=False)))  # as written
    pd.testing.assert_frame_equal(again, stored, check_exact=False, rtol=1e-9)
