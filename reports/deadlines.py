"""``deadlines_sweep.csv``: deadline misses and success against the decision period, per
inference hardware.

Drawn from one or more ``python -m cosim.sweep`` folders that sweep
``vehicle.decision_period_s`` (``--sweep DIR`` of ``reports.build``; the bundled sweep
``decision-period``), each holding ``sweep.csv`` with one row per point (a seed flying one
episode, or several). A point's hardware option is

=======================  ================================  ==================================
``accelerator.mode``     ``accelerator.digital_platform``  hardware
=======================  ================================  ==================================
``"memristive"``         any (the comparison only)         ``memristive``
``"digital"``            a key of ``accel.digital``'s      that key (``npu_int8``,
                         ``PLATFORMS``                     ``mcu_fp32``, ``fp32_dram``)
=======================  ================================  ==================================

Rows are grouped by hardware and decision period T; other fields are pooled. Per point (its
``summary.json`` figures as ``cosim.sweep`` copies them) the modelled decision latency
L = sensing + fusion + inference + link (:mod:`cosim.master`) is the mean over its steps; the
fixed part L − inference (sensing, fusion and setpoint link) is the same for every option of
one sensing mode. Per group, over the points whose status is ``ok``, with
:func:`cosim.sweepreport.grouped`:

* deadline-miss rate: a point's misses / decisions, mean over points ± Student-t 95 %
  half-width (:func:`accel.stats.mean_ci95`), N points;
* success rate: mean ± t half-width, and, when every point flew one episode, the exact
  Clopper–Pearson interval (:func:`accel.stats.binomial_ci95`) the figure draws;
* tracking-violation rate: steps whose flown position ends more than half a cell from the
  setpoint / decisions — the vehicle's own lag, which changes with T whatever the deadlines
  do, shown so that the two effects can be told apart;
* flight time to the goal [s]: decisions of the successful episodes × T.

The crossover of an option is where T falls below its L: the notes give L per option, the
largest swept period at which it missed and the smallest at which it did not, and how far
below the shortest swept period its inference latency alone lies. Points that failed or
are missing are counted (``points_not_ok``), not averaged. The same point (seed, period,
hardware and any other swept field) found in two folders is counted once
(:func:`reports.sweeps.unique_points`: its finished row, else the first folder's).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from accel.stats import binomial_ci95
from cosim.sweepreport import grouped
from reports.figures import Figure, _plt, save
from reports.sweeps import read_sweep_csv, unique_points
from reports.tables import Section

#: sweep.csv columns read here.
PERIOD = "vehicle.decision_period_s"
MODE = "accelerator.mode"
PLATFORM = "accelerator.digital_platform"
REQUIRED = (
    "seed",
    "status",
    PERIOD,
    MODE,
    "episodes_flown",
    "success_rate",
    "steps",
    "mean_steps_success",
    "deadline_misses",
    "tracking_violations",
    "decision_latency_per_step_s",
    "setpoint_delay_per_step_s",
    "inference_latency_per_step_s",
)
#: Per-point metrics of the table: (column prefix, how a point's value is computed).
METRICS = {
    "deadline_miss_rate": lambda t: t["deadline_misses"] / t["steps"],
    "success_rate": lambda t: t["success_rate"],
    "tracking_violation_rate": lambda t: t["tracking_violations"] / t["steps"],
    "flight_time_s_success": lambda t: t["mean_steps_success"] * t[PERIOD],
}
#: Modelled latencies of the table: (column, sweep.csv column, scale to the column's unit).
LATENCIES = (
    ("decision_latency_ms", "decision_latency_per_step_s", 1e3),
    ("fixed_latency_ms", "fixed_latency_s", 1e3),
    ("inference_latency_us", "inference_latency_per_step_s", 1e6),
    ("setpoint_delay_ms", "setpoint_delay_per_step_s", 1e3),
)
#: Columns of ``deadlines_sweep.csv`` -> what each holds.
DEADLINES_COLUMNS = {
    "hardware": "memristive, or the digital platform flown (accel.digital.PLATFORMS)",
    "decision_period_s": "decision period T [s]",
    "points": "sweep points of this group [-]",
    "points_not_ok": "of them failed or not run, left out [-]",
    "decision_latency_ms": "modelled decision latency L (sensing + fusion + inference + "
    "link), mean over points [ms]",
    "fixed_latency_ms": "its sensing, fusion and link part, L − inference [ms]",
    "inference_latency_us": "its inference part on this hardware (modelled) [µs]",
    "setpoint_delay_ms": "time from the period's start to the stream tick the setpoint "
    "leaves on, mean [ms]",
    "period_over_latency": "T / L: below 1 every decision misses its deadline [-]",
    "deadline_miss_rate": "decisions whose latency exceeds T / decisions, mean over points [-]",
    "deadline_miss_rate_ci95": "half-width of its 95 % Student-t interval [-]",
    "deadline_miss_rate_n": "points averaged [-]",
    "success_rate": "mean success over points [-]",
    "success_rate_ci95": "half-width of its 95 % Student-t interval [-]",
    "success_rate_n": "points averaged [-]",
    "success_rate_lo95": "exact (Clopper–Pearson) 95 % interval of the success probability, "
    "lower end, when every point flew one episode [-]",
    "success_rate_hi95": "its upper end [-]",
    "tracking_violation_rate": "steps ending more than half a cell from the setpoint / "
    "decisions, mean over points [-]",
    "tracking_violation_rate_ci95": "half-width of its 95 % Student-t interval [-]",
    "tracking_violation_rate_n": "points averaged [-]",
    "flight_time_s_success": "decisions to the goal × T of the successful points [s]",
    "flight_time_s_success_ci95": "half-width of its 95 % Student-t interval [s]",
    "flight_time_s_success_n": "successful points [-]",
}
#: Sentences under the section, before the ones drawn from the data (:func:`crossover_notes`).
DEADLINES_NOTES = (
    "Each point is one seed (sensor noise, the episode's randomness) flying the sweep's "
    "scenario at one decision period on one hardware option; N points per row. Latencies "
    "are modelled (sensor frame times and the fusion assumption of [sensors], the hardware's "
    "per-operation model, the setpoint's UART time), not measured.",
    "The deciding assumption of L is its sensing term: one frame time of the slowest sensor "
    "the sensing mode waits for ([sensors] *_latency_s, datasheet frame rates), the "
    "pipelines running in parallel. A decision made on a partial scan or a predicted pose "
    "would shorten it; the inference term is the hardware's modelled latency.",
    "The period changes the flight as well as the deadlines: the tracking-violation rate is "
    "the vehicle's lag behind one cell per period, and where it rises success can fall with "
    "no deadline missed. Hardware options also differ in their numerics (int8 or fp32 "
    "digital, analog tiles), so their flights can differ at the same period.",
)


def hardware(mode: Any, platform: Any) -> str:
    """A point's hardware option (the module doc's table)."""
    return "memristive" if str(mode) == "memristive" else str(platform)


def read_deadline_sweeps(folders: Sequence[str | os.PathLike[str]]) -> pd.DataFrame:
    """The rows of every folder's ``sweep.csv``, with ``hardware`` and ``fixed_latency_s``.

    Raises
    ------
    ValueError
        One line naming ``--sweep`` and the folder: no ``sweep.csv``, unreadable, a column
        missing (a digital point also needs ``accelerator.digital_platform``).
    """
    frames = []
    for folder in folders:
        frame = read_sweep_csv(folder, REQUIRED)
        if PLATFORM not in frame.columns:
            if (frame[MODE] != "memristive").any():
                raise ValueError(
                    f"--sweep: {Path(folder) / 'sweep.csv'} lacks column {PLATFORM} "
                    "(which digital platform flew)"
                )
            frame[PLATFORM] = ""
        frames.append(frame)
    table = pd.concat(frames, ignore_index=True)
    table["hardware"] = [hardware(m, p) for m, p in zip(table[MODE], table[PLATFORM], strict=True)]
    # a memristive point's digital_platform is only its comparison: one flight whatever it is
    table = unique_points(table, key=["hardware", PERIOD], ignore=[MODE, PLATFORM])
    numeric = [c for c in REQUIRED if c not in ("seed", "status", MODE)]
    table[numeric] = table[numeric].apply(pd.to_numeric, errors="coerce")
    table["fixed_latency_s"] = (
        table["decision_latency_per_step_s"] - table["inference_latency_per_step_s"]
    )
    return table.reset_index(drop=True)


def deadlines_frame(table: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``deadlines_sweep.csv`` (:data:`DEADLINES_COLUMNS`) from
    :func:`read_deadline_sweeps`'s table, ordered by hardware and decreasing period."""
    values = table.assign(**{name: make(table) for name, make in METRICS.items()})
    rows = []
    for name, part in values.groupby("hardware", sort=True):
        counts = part.groupby(PERIOD)["status"].agg(
            points="size", points_not_ok=lambda s: int((s != "ok").sum())
        )
        stats = {m: grouped(part, PERIOD, [], m).set_index("value") for m in METRICS}
        ok = part[part["status"] == "ok"]
        for period in sorted(part[PERIOD].unique(), reverse=True):
            here = ok[ok[PERIOD] == period]
            row: dict[str, Any] = {
                "hardware": name,
                "decision_period_s": float(period),
                "points": int(counts.loc[period, "points"]),
                "points_not_ok": int(counts.loc[period, "points_not_ok"]),
            }
            for column, source, scale in LATENCIES:
                row[column] = float(here[source].mean()) * scale if len(here) else np.nan
            row["period_over_latency"] = float(period) / (row["decision_latency_ms"] / 1e3)
            for metric in METRICS:
                got = stats[metric]
                have = period in got.index
                row[metric] = float(got.loc[period, "mean"]) if have else np.nan
                row[f"{metric}_ci95"] = float(got.loc[period, "ci95"]) if have else np.nan
                row[f"{metric}_n"] = int(got.loc[period, "n"]) if have else 0
            row["success_rate_lo95"], row["success_rate_hi95"] = _binomial(here)
            rows.append(row)
    return pd.DataFrame(rows, columns=list(DEADLINES_COLUMNS))


def _binomial(ok: pd.DataFrame) -> tuple[float, float]:
    """The Clopper–Pearson interval of the ok points' success when each is one episode's
    outcome (0 or 1); NaNs otherwise."""
    if ok.empty or not (ok["episodes_flown"] == 1).all():
        return np.nan, np.nan
    success = ok["success_rate"].dropna().to_numpy(float)
    if success.size == 0 or not np.isin(success, (0.0, 1.0)).all():
        return np.nan, np.nan
    return binomial_ci95(int(success.sum()), int(success.size))


def crossover_notes(frame: pd.DataFrame) -> tuple[str, ...]:
    """Sentences drawn from :func:`deadlines_frame`'s rows that have ok points: per option its
    modelled L split into sensing, fusion and link and inference (with inference's share),
    where it starts to miss among the swept periods, and the factor between the shortest
    swept period and its inference latency alone."""
    notes = []
    flown = frame[frame["deadline_miss_rate"].notna()]  # rows with ok points
    if flown.empty:
        return ("No point of the sweep finished: no crossover to state.",)
    shortest = float(flown["decision_period_s"].min())
    for name, rows in flown.groupby("hardware", sort=True):
        latency_ms = float(rows["decision_latency_ms"].mean())
        fixed_ms = float(rows["fixed_latency_ms"].mean())
        inference_us = float(rows["inference_latency_us"].mean())
        share = 100.0 * inference_us * 1e-3 / latency_ms
        missed = rows.loc[rows["deadline_miss_rate"] > 0, "decision_period_s"]
        clean = rows.loc[rows["deadline_miss_rate"] == 0, "decision_period_s"]
        if missed.empty:
            where = f"no deadline missed down to {clean.min():g} s"
        elif clean.empty:
            where = f"deadlines missed at every swept period (up to {missed.max():g} s)"
        else:
            where = (
                f"deadlines missed from {missed.max():g} s down, none at {clean.min():g} s "
                "and above" if clean.min() > missed.max() else
                f"deadlines missed at {', '.join(f'{v:g}' for v in sorted(missed))} s"
            )  # fmt: skip
        notes.append(
            f"{name}: L = {latency_ms:.3f} ms = sensing, fusion and link {fixed_ms:.3f} ms + "
            f"inference {inference_us:.3g} µs ({share:.2g} % of L); {where}. Inference alone "
            f"would miss only below T = {inference_us:.3g} µs, "
            f"{shortest / (inference_us * 1e-6):,.0f}× shorter than the shortest swept period "
            f"({shortest:g} s)."
        )
    return tuple(notes)


def deadlines_figure(frame: pd.DataFrame, out_dir: Path | None) -> Figure:
    """``deadlines_sweep``: deadline-miss rate, success and tracking-violation rate against
    the decision period (ticks at the swept periods), one line per hardware option, each
    option's L a dashed line."""
    plt = _plt()
    panels = (
        ("deadline_miss_rate", "deadline-miss rate [-]"),
        ("success_rate", "success rate [-]"),
        ("tracking_violation_rate", "tracking-violation rate [-]"),
    )
    fig, axes = plt.subplots(1, 3, figsize=(12.0, 3.6))
    names = sorted(frame["hardware"].unique())
    markers = dict(zip(names, "osD^vP*X", strict=False))
    for ax, (prefix, label) in zip(axes, panels, strict=True):
        for k, name in enumerate(names):
            rows = frame[frame["hardware"] == name]
            yerr = rows[f"{prefix}_ci95"].fillna(0.0).to_numpy()
            if prefix == "success_rate" and rows["success_rate_lo95"].notna().all():
                yerr = np.vstack([rows[prefix] - rows["success_rate_lo95"],
                                  rows["success_rate_hi95"] - rows[prefix]])  # fmt: skip
            lo, hi = int(rows[f"{prefix}_n"].min()), int(rows[f"{prefix}_n"].max())
            line = ax.errorbar(
                rows["decision_period_s"],
                rows[prefix],
                yerr=yerr,
                marker=markers.get(name, "o"),
                capsize=3,
                alpha=0.8,
                label=f"{name} (N={lo})" if lo == hi else f"{name} (N={lo}–{hi})",
            )
            latency_s = float(rows["decision_latency_ms"].mean()) / 1e3
            ax.axvline(latency_s, color=line.lines[0].get_color(), ls="--", lw=0.8,
                       dashes=(2 + k, 2 + k))  # fmt: skip
        periods = sorted(frame["decision_period_s"].unique())
        ax.set_xticks(periods, [f"{v:g}" for v in periods], fontsize=7)
        ax.set_xlabel("decision period T [s] (dashed: modelled latency L)")
        ax.set_ylabel(label)
        ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=7)
    fig.tight_layout()
    caption = (
        "Against the decision period, per hardware option (N points per line, range over its "
        "periods): deadline-miss rate and tracking-violation rate, mean ± 95 % Student-t "
        "interval; success with its exact Clopper–Pearson 95 % interval when every point flew "
        "one episode (else the Student-t one). Dashed: each option's modelled decision "
        "latency L (the lines coincide when sensing dominates L)."
    )
    return save(fig, "deadlines_sweep", caption, out_dir)


def deadlines_section(table: pd.DataFrame, out_dir: Path | None) -> tuple[Section, Figure]:
    """The report's section "Deadlines against the decision period" and its figure."""
    frame = deadlines_frame(table)
    notes = (*DEADLINES_NOTES, *crossover_notes(frame))
    section = Section(
        "deadlines_sweep",
        "Deadlines and success against the decision period",
        frame,
        DEADLINES_COLUMNS,
        notes,
    )
    return section, deadlines_figure(frame, out_dir)
