"""The build's figures, from the producers' own outputs (matplotlib, Agg).

Every figure is written as ``figures/<name>.png`` and ``figures/<name>.svg`` beside the
tables and embedded in report.html as base64 PNG (:class:`Figure`). Error bars and bands are
95 % Student-t intervals (:func:`accel.stats.mean_ci95`).

==========================  ==============================================================
figure                      from
==========================  ==============================================================
``<table>_bars``            the table's ours ± CI beside the paper (:data:`BARS`)
``table3_iou_episodes``     ``nav.perception``'s ``episodes.csv``: IoU per episode and mode
``<table>_energy``          ``cosim.run``'s ``ledger.csv``: energy per inference by
                            component, memristive beside the digital platform, ± CI over
                            chip instances
``<table>_flight``          ``cosim.run``'s ``steps.csv`` (chip 0, episode 0 of each
                            mode): top view of setpoints and flown track, altitude, tracking
                            error over time
``<table>_learning``        a producer's per-episode training history (``episodes.csv``
                            with ``episode`` and ``greedy_success`` / ``success``), when it
                            writes one
==========================  ==============================================================
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from accel.stats import mean_ci95
from reports.tables import Outcome, Table


@dataclass(frozen=True)
class Figure:
    """One figure of the page: its file stem, caption and inlined PNG (base64)."""

    name: str
    caption: str
    png_base64: str


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, name: str, caption: str, out_dir: Path | None) -> Figure:
    """Write ``fig`` as PNG and SVG into ``out_dir/figures/`` (when given) and return it
    inlined."""
    plt = _plt()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    if out_dir is not None:
        folder = out_dir / "figures"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{name}.png").write_bytes(buffer.getvalue())
        fig.savefig(folder / f"{name}.svg", format="svg")
    plt.close(fig)
    return Figure(name, caption, base64.b64encode(buffer.getvalue()).decode("ascii"))


#: Per table: the (ours, paper, title) panels of its bar figure and whether the axis is log.
BARS: dict[str, tuple[tuple[tuple[str, str, str], ...], bool]] = {
    "table3_perception": ((("ours_iou_mean", "paper_iou_mean", "Average IoU [-]"),), False),
    "table4_ablation": (
        (
            ("ours_success_rate_pct", "paper_success_rate_pct", "Success rate [%]"),
            ("ours_path_length_cells", "paper_path_length_cells", "Path length [steps]"),
        ),
        False,
    ),
    "table6_static": (
        (
            (
                "ours_inference_energy_per_step_uj_modelled",
                "paper_per_step_energy_uj",
                "Energy per step [µJ] (ours: inference, modelled)",
            ),
            (
                "ours_inference_latency_per_step_ms_modelled",
                "paper_realtime_ms",
                "Inference time per step [ms] (ours: modelled)",
            ),
        ),
        True,
    ),
    "table8_dynamic": (
        (
            (
                "ours_inference_energy_per_episode_uj_modelled",
                "paper_energy_per_episode_uj",
                "Energy per episode [µJ] (ours: inference, modelled)",
            ),
            (
                "ours_inference_latency_per_step_ms_modelled",
                "paper_realtime_ms",
                "Inference time per step [ms] (ours: modelled)",
            ),
        ),
        True,
    ),
    "table9_learning_rate": (
        (("ours_success_rate_pct", "paper_success_rate_pct", "Success rate [%]"),),
        False,
    ),
    "table9_lr_sweep": (
        (("ours_success_rate_pct", "paper_success_rate_pct", "Success rate [%] (ours: flown)"),),
        False,
    ),
}


#: Columns (by suffix) of quantities bounded to [0, 100] %: their error bars stop at the
#: bounds (a Student-t interval of a rate over a few seeds can reach past them).
PERCENT_BOUNDED = ("success_rate_pct",)


def error_bars(
    mean: ArrayLike, ci95: ArrayLike | None, bounds: tuple[float, float] | None = None
) -> np.ndarray | None:
    """The (2, n) lower and upper error-bar lengths of ``mean`` ± ``ci95`` (NaN half-widths
    drawn as 0), cut at ``bounds`` (lo, hi) when given: a rate's interval ends at 0 and 1.

    >>> error_bars([90.0, 10.0], [20.0, 5.0], (0.0, 100.0)).tolist()
    [[20.0, 5.0], [10.0, 5.0]]
    """
    if ci95 is None:
        return None
    m = np.asarray(mean, dtype=float)
    half = np.nan_to_num(np.asarray(ci95, dtype=float))
    if bounds is None:
        return np.vstack([half, half])
    lo, hi = bounds
    return np.vstack(
        [np.minimum(half, np.maximum(m - lo, 0.0)), np.minimum(half, np.maximum(hi - m, 0.0))]
    )


def bars(table: Table, out_dir: Path | None) -> Figure | None:
    """Grouped bars, ours (95 % CI error bars) beside the paper, one panel per quantity."""
    if table.slug not in BARS or not table.available:
        return None
    pairs, log = BARS[table.slug]
    plt = _plt()
    frame = table.frame
    labels = [
        label or str(key) for key, label in zip(frame.iloc[:, 0], frame["paper_label"], strict=True)
    ]
    x = np.arange(len(frame))
    fig, axes = plt.subplots(1, len(pairs), figsize=(5.2 * len(pairs), 3.8), squeeze=False)
    for ax, (ours, paper, title) in zip(axes[0], pairs, strict=True):
        ci = frame.get(f"{ours}_ci95")
        bounds = (0.0, 100.0) if ours.endswith(PERCENT_BOUNDED) else None
        yerr = error_bars(frame[ours], None if ci is None else ci.to_numpy(float), bounds)
        ax.bar(
            x - 0.2,
            frame[ours].to_numpy(float),
            0.4,
            yerr=yerr,
            capsize=3,
            color="tab:green",
            label="ours ± 95 % CI",
        )
        ax.bar(x + 0.2, frame[paper].to_numpy(float), 0.4, color="tab:purple", label="paper")
        ax.set_xticks(x, labels, rotation=25, ha="right", fontsize=8)
        ax.set_title(title, fontsize=9)
        if log:
            ax.set_yscale("log")
        ax.legend(fontsize=7)
    fig.tight_layout()
    caption = "Ours (mean ± 95 % CI; a success rate's bars stop at 0 and 100 %) beside the paper."
    return save(fig, f"{table.slug}_bars", caption, out_dir)


def iou_episodes(outcome: Outcome, out_dir: Path | None) -> Figure | None:
    """IoU per episode for each sensing scheme, with each scheme's mean ± 95 % CI."""
    path = outcome.out_dir / "episodes.csv"
    if not outcome.ok or not path.is_file():
        return None
    frame = pd.read_csv(path)
    plt = _plt()
    fig, (left, right) = plt.subplots(
        1, 2, figsize=(10, 3.6), gridspec_kw={"width_ratios": [3, 1]}, layout="constrained"
    )
    runs = list(dict.fromkeys(frame["run"]))
    for i, (run, group) in enumerate(frame.groupby("run", sort=False)):
        left.plot(group["episode"], group["iou"], "o-", ms=3, lw=1, label=str(run))
        m = mean_ci95(group["iou"])
        right.bar(i, m.mean, yerr=0 if np.isnan(m.ci95) else m.ci95, capsize=4)
    left.set(xlabel="episode", ylabel="episode IoU [-]", title="IoU per episode")
    left.legend(fontsize=8, loc="lower right")
    right.set_xticks(range(len(runs)), runs)
    right.set(ylabel="mean IoU [-]", title="mean ± 95 % CI")
    return save(
        fig,
        "table3_iou_episodes",
        "IoU of every episode, per sensing scheme (nav.perception episodes.csv).",
        out_dir,
    )


def _per_inference(ledger: pd.DataFrame, hardware: str) -> pd.Series:
    rows = ledger[(ledger["hardware"] == hardware) & (ledger["component"] != "total")]
    return rows.set_index("component")["energy_per_inference_j"].astype(float).fillna(0.0)


def energy_components(
    slug: str, runs: Mapping[str, Sequence[Outcome]], out_dir: Path | None
) -> Figure | None:
    """Stacked energy per inference by component: the memristive ledger beside the digital
    platform's (from the memristive runs' ``ledger.csv``), error bars over chip instances."""
    ledgers = []
    for outcome in runs.get("memristive", ()):
        path = outcome.out_dir / "ledger.csv"
        if outcome.ok and path.is_file():
            ledgers.append(pd.read_csv(path))
    if not ledgers:
        return None
    plt = _plt()
    platform = (
        str(ledgers[0].loc[ledgers[0]["hardware"] == "digital_baseline", "platform"].iloc[0])
        if (ledgers[0]["hardware"] == "digital_baseline").any()
        else ""
    )
    bars_of = {"memristive crossbar": "memristive", f"digital: {platform}": "digital_baseline"}
    hardware_name = {"memristive": "memristive", "digital_baseline": "digital"}
    colours = plt.get_cmap("tab10").colors
    fig, ax = plt.subplots(figsize=(9, 3.8), layout="constrained")
    for i, (_label, hardware) in enumerate(bars_of.items()):
        parts = [_per_inference(ledger, hardware) for ledger in ledgers]
        mean = pd.concat(parts, axis=1).mean(axis=1)
        bottom = 0.0
        for component, value in mean.items():
            if value <= 0:
                continue
            ax.bar(
                i,
                1e9 * value,
                0.5,
                bottom=bottom,
                label=f"{component} ({hardware_name[hardware]})",
                color=colours[len(ax.patches) % len(colours)],
            )
            bottom += 1e9 * value
        totals = mean_ci95([1e9 * p.sum() for p in parts])
        if np.isfinite(totals.ci95):
            ax.errorbar(i, totals.mean, yerr=totals.ci95, color="k", capsize=5)
    ax.set_xticks(range(len(bars_of)), list(bars_of), fontsize=8)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set(
        ylabel="energy per inference [nJ], modelled",
        title="Energy per inference by component (error bar: total, 95 % CI over chips)",
    )
    ax.title.set_fontsize(9)
    return save(
        fig,
        f"{slug}_energy",
        "Energy per inference by component, both modelled (ledger.csv of the memristive runs).",
        out_dir,
    )


def flight(slug: str, runs: Mapping[str, Sequence[Outcome]], out_dir: Path | None) -> Figure | None:
    """Setpoints and flown track (top view), altitude and tracking error over time, for
    episode 0 of chip instance 0 of each mode."""
    flown, movers = {}, None
    for mode, outcomes in runs.items():
        for outcome in outcomes[:1]:
            path = outcome.out_dir / "steps.csv"
            if outcome.ok and path.is_file():
                steps = pd.read_csv(path)
                episode = steps["episode"].min()
                flown[mode] = steps[steps["episode"] == episode]
                if movers is None:
                    movers = _movers(outcome.out_dir, episode)
    if not flown:
        return None
    plt = _plt()
    fig, (top, alt, err) = plt.subplots(1, 3, figsize=(13, 4), layout="constrained")
    if movers is not None:
        for k, (_, track) in enumerate(movers.groupby("mover")):
            top.plot(track["east_m"], track["north_m"], "-", lw=4, color="0.8", zorder=0,
                     label="moving obstacles' tracks" if k == 0 else None)  # fmt: skip
    for mode, steps in flown.items():
        line = top.plot(steps["flown_e_m"], steps["flown_n_m"], lw=1.5, label=f"{mode}: flown")
        top.plot(
            steps["setpoint_e_m"],
            steps["setpoint_n_m"],
            "x",
            ms=3,
            color=line[0].get_color(),
            alpha=0.6,
            label=f"{mode}: setpoints",
        )
        alt.plot(steps["t_s"], -steps["flown_d_m"], label=f"{mode}: flown")
        alt.plot(steps["t_s"], -steps["setpoint_d_m"], "--", lw=0.8, label=f"{mode}: setpoint")
        err.plot(steps["t_s"], steps["tracking_error_m"], label=mode)
    top.set(xlabel="east [m]", ylabel="north [m]", title="top view (chip 0, episode 0)")
    top.set_aspect("equal", adjustable="datalim")
    alt.set(xlabel="simulated time [s]", ylabel="altitude [m]", title="altitude")
    err.set(xlabel="simulated time [s]", ylabel="tracking error [m]", title="tracking error")
    for ax in (top, alt, err):
        ax.legend(fontsize=7)
    return save(
        fig,
        f"{slug}_flight",
        "Flown track against the setpoints with the moving obstacles' tracks (grey), altitude "
        "and tracking error (steps.csv, movers.csv).",
        out_dir,
    )


def _movers(out_dir: Path, episode: int) -> pd.DataFrame | None:
    """An episode's moving-obstacle cells from a run's ``movers.csv`` with their centres in
    metres (``east_m``, ``north_m``; the cell size from ``summary.json``), or None."""
    path = out_dir / "movers.csv"
    if not path.is_file():
        return None
    movers = pd.read_csv(path)
    movers = movers[movers["episode"] == episode]
    if movers.empty:
        return None
    summary = json.loads((out_dir / "summary.json").read_text())
    cell = summary.get("scenario_config", {}).get("vehicle", {}).get("cell_size_m", 1.0)
    return movers.assign(east_m=(movers["x"] + 0.5) * cell, north_m=(movers["y"] + 0.5) * cell)


def learning(slug: str, outcome: Outcome, out_dir: Path | None) -> Figure | None:
    """Success over training episodes, mean ± 95 % CI over seeds, per configuration, from a
    per-episode history ``episodes.csv`` in the producer's folder (None when absent)."""
    path = outcome.out_dir / "episodes.csv"
    if not outcome.ok or not path.is_file():
        return None
    frame = pd.read_csv(path)
    value = next((c for c in ("greedy_success", "success") if c in frame), None)
    if value is None or "episode" not in frame:
        return None
    keys = [c for c in ("design", "scenario", "lr") if c in frame]
    frame = frame.dropna(subset=[value])  # greedy success exists on evaluation episodes only
    if frame.empty:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.6), layout="constrained")
    for key, group in frame.groupby(keys) if keys else [("all", frame)]:
        stats = group.groupby("episode")[value].apply(lambda s: mean_ci95(s))
        x = stats.index.to_numpy(float)
        mean = np.array([s.mean for s in stats])
        ci = np.nan_to_num(np.array([s.ci95 for s in stats]))
        line = ax.plot(x, mean, label=str(key))
        ax.fill_between(x, mean - ci, mean + ci, alpha=0.2, color=line[0].get_color())
    ax.set(xlabel="training episode", ylabel=f"{value.replace('_', ' ')} [-]", ylim=(-0.05, 1.05))
    ax.legend(fontsize=7)
    return save(fig, f"{slug}_learning", "Learning curve, mean ± 95 % CI over seeds.", out_dir)
