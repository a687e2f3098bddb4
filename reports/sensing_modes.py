"""``sensing_sweep.csv``: flight success of policies trained per sensing mode.

Drawn from ``python -m cosim.sweep`` folders that sweep ``world.sensing`` with a
``train_fly`` action (the bundled ``sensing-modes`` sweeps): each point trains a policy for
its mode (single: LiDAR; dual: LiDAR + vision; multi: LiDAR, vision, IMU and GPS) with its
seed, then flies it with that mode on the sweep's chip for ``episodes_flown`` episodes.
Rows are kept apart by the sensor preset the points trained and flew with (``sweep.csv``'s
``sensor_preset``; the bundled ``sensing-modes-realistic`` sweep sets ``realistic``) and, for
the realistic preset, by the GNSS receiver (``gnss``, ``policy_gnss``; from the swept
``sensors.gnss`` in folders written before those columns; ``sensing-modes-pose`` sweeps both
receivers). Per setup and mode, over the points whose status is ``ok``:

* success rate: mean over seeds of each seed's flown success ± the Student-t 95 % half-width
  over seeds (:func:`accel.stats.mean_ci95`; the seed is the unit that varies the trained
  policy), N seeds; and the exact Clopper–Pearson interval of the pooled episodes' success
  (:func:`accel.stats.binomial_ci95`), which treats every flown episode as an independent
  trial and so understates the spread between trained policies;
* training greedy success: the software policy's greedy success at the end of training,
  mean ± CI over seeds;
* path length [m]: mean over the seeds with a success of their mean successful path;
* inference energy per step [µJ]: modelled, mean over seeds.

This is the flight half of Table 3's claim: a mode's map quality (``nav.perception``) only
matters if it changes what the agent does. Failed or missing points are counted, not
averaged. The same point found in two folders is counted once
(:func:`reports.sweeps.unique_points`: its finished row, else the first folder's).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from accel.stats import binomial_ci95, mean_ci95
from nav.sensors import DEFAULT_GNSS, DEFAULT_SENSOR_PRESET, GNSS_RECEIVERS
from reports.figures import Figure, _plt, error_bars, save
from reports.sweeps import read_sweep_csv, unique_points
from reports.tables import Section

MODE = "world.sensing"
#: sweep.csv's columns of the sensor preset a point flew with and the one its policy was
#: trained with; a folder without the first flew the default, one without the second
#: trained on the preset it flew (train_fly's default).
PRESET = "sensor_preset"
POLICY_PRESET = "policy_sensor_preset"
#: sweep.csv's columns of the GNSS receiver a point flew with and its policy's (realistic preset
#: only; empty for table1), and the swept field that gives the first where the column is absent.
GNSS = "gnss"
POLICY_GNSS = "policy_gnss"
SWEPT_GNSS = "sensors.gnss"
#: sweep.csv's column of the sensor degradations a point flew under
#: (:meth:`cosim.scenario.SensorsSection.degradation_label`; empty, or absent in folders
#: written before it: clean). The policies train clean (a train_fly point's training has no
#: degradations), so a degraded row flies clean-trained policies under them.
DEGRADED = "degradations"
#: The flown and the training setup of a row: (preset, receiver, policy preset, its receiver,
#: degradations flown under).
SETUP = (PRESET, GNSS, POLICY_PRESET, POLICY_GNSS, DEGRADED)
#: Modes in the order of their sensors.
MODE_ORDER = ("single", "dual", "multi")
REQUIRED = (
    "seed",
    "status",
    MODE,
    "episodes_flown",
    "success_rate",
    "mean_path_m_success",
    "inference_energy_per_step_j",
    "train_greedy_success",
)
#: Per-seed metrics averaged over seeds: (column prefix, sweep.csv column, scale).
METRICS = (
    ("success_rate", "success_rate", 1.0),
    ("train_greedy_success", "train_greedy_success", 1.0),
    ("path_m_success", "mean_path_m_success", 1.0),
    ("collisions_per_episode", "collisions_per_episode", 1.0),
    ("inference_energy_per_step_uj", "inference_energy_per_step_j", 1e6),
)
#: Columns of ``sensing_sweep.csv`` -> what each holds.
SENSING_COLUMNS = {
    "sensing": "sensing mode the policy was trained and flown with",
    "sensor_preset": "sensor models it was flown with (nav.sensors presets)",
    "gnss": "GNSS receiver it was flown with (realistic preset; empty for table1)",
    "policy_sensor_preset": "sensor models it was trained with",
    "policy_gnss": "GNSS receiver it was trained with (realistic preset; empty for table1)",
    "degradations": "sensor degradations it was flown under (cosim scenario "
    "[[sensors.degradation]]: kind, first-last step, magnitude); empty: clean",
    "points": "sweep points (seeds) of this mode [-]",
    "points_not_ok": "of them failed or not run, left out [-]",
    "success_rate": "mean over seeds of the flown success [-]",
    "success_rate_ci95": "half-width of its 95 % Student-t interval over seeds [-]",
    "success_rate_n": "seeds averaged [-]",
    "episodes": "flown episodes pooled over the seeds [-]",
    "successes": "of them reaching the goal [-]",
    "episodes_lo95": "exact (Clopper–Pearson) 95 % interval of the pooled episodes' success, "
    "lower end (episodes taken as independent trials) [-]",
    "episodes_hi95": "its upper end [-]",
    "train_greedy_success": "greedy success of the software policy at the end of training, "
    "mean over seeds [-]",
    "train_greedy_success_ci95": "half-width of its 95 % Student-t interval [-]",
    "train_greedy_success_n": "seeds averaged [-]",
    "path_m_success": "mean successful path, mean over seeds with a success [m]",
    "path_m_success_ci95": "half-width of its 95 % Student-t interval [m]",
    "path_m_success_n": "seeds with a success [-]",
    "collisions_per_episode": "collisions per flown episode, mean over seeds [-]",
    "collisions_per_episode_ci95": "half-width of its 95 % Student-t interval [-]",
    "collisions_per_episode_n": "seeds averaged [-]",
    "inference_energy_per_step_uj": "modelled accelerator energy per inference [µJ]",
    "inference_energy_per_step_uj_ci95": "half-width of its 95 % Student-t interval [µJ]",
    "inference_energy_per_step_uj_n": "seeds averaged [-]",
}
SENSING_NOTE = (
    "Each point trains one policy for its sensing mode (its seed) and flies it with that "
    "mode; N seeds per row. The Student-t interval is over seeds, the unit that varies the "
    "policy; the Clopper–Pearson interval pools the flown episodes as independent trials "
    "and is narrower than the spread between policies warrants. With a few seeds per mode a "
    "difference between modes has to be large to show."
)
#: What each preset's rows can show.
PRESET_NOTES = {
    "table1": "Rows of preset table1 fly the paper's Table 1 sensors, under which the three "
    "modes map nearly the same voxels (nav.perception's common-mask study): they test whether "
    "the policies trained per mode fly differently, not whether the sensors see differently.",
    "realistic": "Rows of preset realistic fly the datasheet-sourced sensors "
    "(nav.sensors.realistic): the modes see different voxels (a LiDAR blind zone, a camera's "
    "field of view) and the pose is estimated, so a mode's sensors can change the flight.",
}
#: What each GNSS receiver of the realistic preset gives (nav.sensors.gnss_params).
GNSS_NOTES = {
    "consumer": "GNSS consumer: a u-blox NEO-M8N, 2.5 m CEP (white noise and a wandering "
    "multipath bias), metre-level on the 1 m cells.",
    "rtk": "GNSS rtk: a u-blox ZED-F9P with an RTK-fixed solution, 0.01 m CEP: the estimated "
    "voxel is the flown one.",
}


#: What a degraded row shows.
DEGRADED_NOTE = (
    "Degraded rows fly the clean-trained policies of their mode under the named sensor "
    "degradations (a vision occlusion blinds the camera of dual and multi; a GPS drift "
    "displaces the fix that multi fuses with the IMU and, on the realistic preset, that "
    "single and dual take as their pose; table1 hands those two the true pose)."
)


def overlap_note(frame: pd.DataFrame) -> str:
    """Whether the modes' pooled-episode intervals overlap, from the rows."""
    rows = frame.dropna(subset=["episodes_lo95", "episodes_hi95"])
    if len(rows) < 2:
        return "Fewer than two modes have flown episodes: no comparison between modes."
    lo, hi = rows["episodes_hi95"].min(), rows["episodes_lo95"].max()
    if hi <= lo:
        return (
            "The modes' pooled 95 % intervals all overlap (common range "
            f"{hi:.2f}–{lo:.2f}): no difference in success between modes is resolved at this N."
        )
    best = rows.loc[rows["episodes_lo95"].idxmax(), "sensing"]
    worst = rows.loc[rows["episodes_hi95"].idxmin(), "sensing"]
    return (
        f"{best}'s pooled 95 % interval lies above {worst}'s: their success differs at this N "
        "(pooled episodes; the t intervals over seeds are the stricter test)."
    )


def _setup_name(preset: str, gnss: str) -> str:
    return f"{preset} ({gnss} GNSS)" if gnss else preset


def _label(preset: str, gnss: str, policy_preset: str, policy_gnss: str, degraded: str) -> str:
    flown, trained = _setup_name(preset, gnss), _setup_name(policy_preset, policy_gnss)
    label = flown if flown == trained else f"{flown} (policies trained on {trained})"
    return f"{label}, degraded: {degraded}" if degraded else label


def _setups(frame: pd.DataFrame) -> list[tuple[str, ...]]:
    return sorted(set(zip(*(frame[c] for c in SETUP), strict=True)))


def _of_setup(frame: pd.DataFrame, setup: Sequence[str]) -> pd.DataFrame:
    keep = np.logical_and.reduce([frame[c] == v for c, v in zip(SETUP, setup, strict=True)])
    return frame[keep]


def section_notes(frame: pd.DataFrame) -> tuple[str, ...]:
    """The section's notes: how to read it, what each flown preset and receiver present can
    show, and per flown and training setup whether its modes' intervals overlap."""
    setups = _setups(frame)
    overlaps = []
    for setup in setups:
        plain = setup[0] == setup[2] and not any(setup[k] for k in (1, 3, 4))
        label = f"{_label(*setup)}: " if len(setups) > 1 or not plain else ""
        overlaps.append(label + overlap_note(_of_setup(frame, setup)))
    presets = sorted({s[0] for s in setups})
    receivers = sorted({g for s in setups for g in (s[1], s[3]) if g})
    degraded = (DEGRADED_NOTE,) if any(s[4] for s in setups) else ()
    return (
        SENSING_NOTE,
        *(PRESET_NOTES[p] for p in presets),
        *(GNSS_NOTES[g] for g in receivers),
        *degraded,
        *overlaps,
    )


def _receiver_column(table: pd.DataFrame, column: str, preset: str, fallback: pd.Series) -> None:
    """Fill ``table[column]`` (a receiver): given, else ``fallback``, else the default
    receiver; empty where ``table[preset]`` is not ``realistic``."""
    given = table.get(column, pd.Series(index=table.index, dtype=object))
    filled = given.where(given.notna(), fallback).fillna(DEFAULT_GNSS)
    table[column] = filled.where(table[preset] == "realistic", "").astype(str)


def read_sensing_sweeps(folders: Sequence[str | os.PathLike[str]]) -> pd.DataFrame:
    """The rows of every folder's ``sweep.csv`` (one line naming ``--sweep`` on a missing
    file or column, or on an unknown sensing mode)."""
    frames = [read_sweep_csv(folder, REQUIRED) for folder in folders]
    table = pd.concat(frames, ignore_index=True)
    # A train_fly point trains with the scenario's preset unless [train] sets another.
    table[PRESET] = table.get(PRESET, pd.Series(index=table.index, dtype=object))
    table[PRESET] = table[PRESET].fillna(DEFAULT_SENSOR_PRESET)
    table[POLICY_PRESET] = table.get(POLICY_PRESET, pd.Series(index=table.index, dtype=object))
    table[POLICY_PRESET] = table[POLICY_PRESET].fillna(table[PRESET])
    swept = table.get(SWEPT_GNSS, pd.Series(index=table.index, dtype=object))
    _receiver_column(table, GNSS, PRESET, swept)
    _receiver_column(table, POLICY_GNSS, POLICY_PRESET, table[GNSS].replace("", np.nan))
    degraded = table.get(DEGRADED, pd.Series(index=table.index, dtype=object)).astype(object)
    table[DEGRADED] = degraded.where(degraded.notna(), "").astype(str)
    flown = pd.to_numeric(table["episodes_flown"], errors="coerce")
    table["collisions_per_episode"] = pd.to_numeric(
        table.get("collisions", pd.Series(index=table.index, dtype=float)), errors="coerce"
    ) / flown.where(flown > 0)
    table = unique_points(table, key=[MODE, *SETUP])
    unknown = sorted(set(table[MODE].astype(str)) - set(MODE_ORDER))
    if unknown:
        raise ValueError(f"--sweep: {MODE}: unknown mode(s) {', '.join(unknown)}")
    for column in (PRESET, POLICY_PRESET):
        unknown = sorted(set(table[column].astype(str)) - set(PRESET_NOTES))
        if unknown:
            raise ValueError(f"--sweep: {column}: unknown preset(s) {', '.join(unknown)}")
    for column in (GNSS, POLICY_GNSS):
        unknown = sorted(set(table[column]) - {"", *GNSS_RECEIVERS})
        if unknown:
            raise ValueError(f"--sweep: {column}: unknown receiver(s) {', '.join(unknown)}")
    return table


def sensing_frame(table: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``sensing_sweep.csv`` (:data:`SENSING_COLUMNS`), one per flown setup
    (preset, receiver), training setup and mode present, the modes in :data:`MODE_ORDER`."""
    rows = []
    for setup, mode in itertools.product(_setups(table), MODE_ORDER):
        part = _of_setup(table, setup)
        part = part[part[MODE] == mode]
        if part.empty:
            continue
        ok = part[part["status"] == "ok"]
        row: dict[str, Any] = {
            "sensing": mode,
            **dict(zip(SETUP, setup, strict=True)),
            "points": len(part),
            "points_not_ok": int((part["status"] != "ok").sum()),
        }
        for prefix, column, scale in METRICS:
            m = mean_ci95(pd.to_numeric(ok[column], errors="coerce").dropna() * scale)
            row[prefix], row[f"{prefix}_ci95"], row[f"{prefix}_n"] = m.mean, m.ci95, m.n
        flown = pd.to_numeric(ok["episodes_flown"], errors="coerce").fillna(0).to_numpy(float)
        rate = pd.to_numeric(ok["success_rate"], errors="coerce").fillna(0).to_numpy(float)
        episodes, successes = int(flown.sum()), int(np.rint(flown * rate).sum())
        row["episodes"], row["successes"] = episodes, successes
        row["episodes_lo95"], row["episodes_hi95"] = (
            binomial_ci95(successes, episodes) if episodes else (np.nan, np.nan)
        )
        rows.append(row)
    return pd.DataFrame(rows, columns=list(SENSING_COLUMNS))


def _short_label(
    preset: str, gnss: str, policy_preset: str, policy_gnss: str, degraded: str
) -> str:
    """A figure tick's setup in lines: the flown preset and receiver, ``degraded`` when
    flown under degradations (the table names them), the training setup where it differs."""
    flown, trained = _setup_name(preset, gnss), _setup_name(policy_preset, policy_gnss)
    lines = [
        preset,
        *([f"{gnss} GNSS"] if gnss else []),
        *(["degraded"] if degraded else []),
        *([] if flown == trained else [f"trained: {trained}"]),
    ]
    return "\n".join(lines)


def sensing_figure(frame: pd.DataFrame, out_dir: Path | None) -> Figure:
    """``sensing_sweep``: flown and training success per mode, 95 % Student-t error bars
    over seeds, stopped at 0 and 1."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(5.6, 1.0 + 0.95 * len(frame)), 3.8))
    x = np.arange(len(frame))
    for offset, (prefix, label) in zip(
        (-0.17, 0.17),
        (("success_rate", "flown on the chip"), ("train_greedy_success", "greedy, software")),
        strict=True,
    ):
        yerr = error_bars(frame[prefix], frame[f"{prefix}_ci95"].to_numpy(float), (0.0, 1.0))
        ax.bar(x + offset, frame[prefix], width=0.34, yerr=yerr, capsize=3, label=label)
    pairs = list(zip(*(frame[c] for c in SETUP), strict=True))
    several = len(set(pairs)) > 1 or any(_label(*p) != p[0] for p in pairs)
    labels = []
    for mode, pair, n in zip(frame["sensing"], pairs, frame["success_rate_n"], strict=True):
        setup = f"\n{_short_label(*pair)}" if several else ""
        labels.append(f"{mode}{setup}\nN={n}")
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylabel("success rate [-]")
    ax.set_ylim(0.0, 1.05)
    ax.legend(fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2, frameon=False)
    fig.tight_layout()
    caption = (
        "Success of the policy trained for each sensing mode, flown on the chip and greedy in "
        "software at the end of training; mean over seeds ± 95 % Student-t interval (stopped "
        "at 0 and 1), N seeds."
    )
    return save(fig, "sensing_sweep", caption, out_dir)


def sensing_section(table: pd.DataFrame, out_dir: Path | None) -> tuple[Section, Figure]:
    """The report's section "Policies trained per sensing mode" and its figure."""
    frame = sensing_frame(table)
    section = Section(
        "sensing_sweep", "Policies trained per sensing mode", frame, SENSING_COLUMNS,
        section_notes(frame),
    )  # fmt: skip
    return section, sensing_figure(frame, out_dir)
