"""Sweep folders of ``reports.build --sweep DIR``: reading their ``sweep.csv``, and which
section each one feeds.

A ``python -m cosim.sweep`` folder holds ``sweep.csv``, one row per point with a column per
swept field. The section a folder feeds is decided by its content, by the fields it sweeps
(:data:`SECTION_FIELDS`): the stuck-at rate, device spread, ADC resolution, read noise, line
resistance or a mitigation (:mod:`reports.faults`; a sweep of the mitigations alone, at one
chip's rates, is a faults study too), the decision period (:mod:`reports.deadlines`), the
sensing mode (:mod:`reports.sensing_modes`) or the training's learning rate
(:mod:`reports.lr_sweep`, Table 9). Each folder feeds one section.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

#: Section name -> the swept sweep.csv columns, any of which marks a folder as its input.
SECTION_FIELDS = {
    "faults": (
        "accelerator.stuck_on_rate",
        "accelerator.d2d",
        "accelerator.adc_bits",
        "accelerator.read_noise",
        "accelerator.r_line_ohm",
        "accelerator.fault_aware",
        "accelerator.spare_cols",
        "accelerator.permute_hidden",
        "accelerator.repair",
        "accelerator.ir_compensation_passes",
        "accelerator.weight_span",
    ),
    "deadlines": ("vehicle.decision_period_s",),
    "sensing": ("world.sensing",),
    "lr": ("train.lr",),
}


def read_sweep_csv(folder: str | os.PathLike[str], required: Sequence[str] = ()) -> pd.DataFrame:
    """``FOLDER/sweep.csv``, checked to hold the ``required`` columns.

    Raises
    ------
    ValueError
        One line naming ``--sweep`` and the folder: no ``sweep.csv``, unreadable, or a
        required column missing.
    """
    path = Path(folder) / "sweep.csv"
    if not path.is_file():
        raise ValueError(f"--sweep: {folder} has no sweep.csv (a cosim.sweep --out folder)")
    try:
        frame = pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise ValueError(f"--sweep: {path} is unreadable ({type(exc).__name__})") from None
    missing = [c for c in required if c not in frame.columns]
    if missing:
        raise ValueError(f"--sweep: {path} lacks column(s) {', '.join(missing)}")
    return frame


def unique_points(
    table: pd.DataFrame, key: Sequence[str] = (), ignore: Sequence[str] = ()
) -> pd.DataFrame:
    """``table`` with one row per point: rows that agree on the seed, on the columns ``key``
    and on every swept field (a column with a dot in its name) not in ``ignore`` are one
    point, kept from its finished (``status`` ``ok``) row if it has one, else its first."""
    swept = [c for c in table.columns if "." in c and c not in (*key, *ignore)]
    unfinished = (table["status"] != "ok").to_numpy()
    order = sorted(range(len(table)), key=lambda i: unfinished[i])  # stable: ok rows first
    kept = table.iloc[order].drop_duplicates(subset=["seed", *key, *swept])
    return kept.sort_index()


def sections_of(folders: Sequence[str | os.PathLike[str]]) -> dict[str, list[str]]:
    """The folders grouped by the section they feed (:data:`SECTION_FIELDS`), in order.

    Raises
    ------
    ValueError
        One line naming ``--sweep`` and the folder: unreadable (:func:`read_sweep_csv`), or
        sweeping none or more than one of the sections' fields.
    """
    grouped: dict[str, list[str]] = {}
    for folder in folders:
        columns = read_sweep_csv(folder).columns
        kinds = [k for k, fields in SECTION_FIELDS.items() if set(fields) & set(columns)]
        if len(kinds) != 1:
            fields = " or ".join(f for group in SECTION_FIELDS.values() for f in group)
            what = "sweeps none" if not kinds else "sweeps more than one"
            raise ValueError(f"--sweep: {folder} {what} of {fields} (one section per sweep)")
        grouped.setdefault(kinds[0], []).append(str(folder))
    return grouped
