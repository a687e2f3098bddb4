"""The kept study tables of ``results/`` are what the project's tools make of their sweeps:
each folder's ``faults_sweep.csv`` is recomputed from the ``sweep.csv`` files it joins
(``results/README.md`` names them) and must equal the stored one."""

from __future__ import annotations

import io
from pathlib import Path

import pandas as pd
import pytest

from reports.faults import faults_frame, read_sweeps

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
    "mdqn-ir-drop-chips": ["mdqn-ir-drop-chips"],
    "mdqn-ir-comp-chips": ["mdqn-ir-drop-chips", "mdqn-ir-comp-chips"],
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
