"""``faults_sweep.csv``: M-DQN success, path length and inference energy against stuck-at rate.

Drawn from one or more ``python -m cosim.sweep`` folders (``--sweep DIR`` of
``reports.build``; the bundled ``mdqn-stuck-at*`` and ``mdqn-spread-adc*`` sweeps and
``mdqn-mitigations-small``), each holding ``sweep.csv`` with one row per point (a seed = one
chip instance and its world, one episode). A sweep at fixed stuck-at rates (one that
sweeps the spread, the ADC bits or the read noise) has no rate columns: its rates are read
from a finished point's summary.json, like a mitigation field (below). A point's mitigation
is named from its fields

===================================  ==========================  ===========================
``accelerator.fault_aware``          ``accelerator.repair``      mitigation
===================================  ==========================  ===========================
false                                ``"none"``                  ``naive``
true                                 ``"none"``                  ``fault-aware``
true                                 ``"distill"``               ``fault-aware + repair``
false                                ``"distill"``               ``repair (naive pairs)``
===================================  ==========================  ===========================

(another repair method is named ``+ <method>``). The defect-avoiding mappings add to the name
in order: ``accelerator.spare_cols`` > 0 adds `` + spares``, ``accelerator.permute_hidden``
adds `` + permutation`` (both presuppose fault-aware pairs), before the repair: e.g.
``fault-aware + spares + permutation``; ``accelerator.ir_compensation_passes`` > 0 adds
`` + IR compensation ×N`` and ``accelerator.weight_span`` < 1 `` + headroom H %`` (H = 100·(1 −
span)). Sweeps without these columns (older ones) count as 0 spares, no permutation, no IR
compensation and the full span. When a sweep varies the programming spread
(``accelerator.d2d``), the ADC resolution (``accelerator.adc_bits``) or the read noise
(``accelerator.read_noise``), those values are kept apart as columns of the table and lines
of the figure (empty where not swept: the sweep
scenario's value); the figure's x axis is the stuck-at rate where it varies, else the
swept one of them, else the line resistance (:func:`figure_axis`). Rows are grouped by
mitigation, spread, ADC bits, read noise, line resistance and stuck-at rate
(``accelerator.stuck_on_rate``; ``accelerator.stuck_off_rate`` must move with it, as in the
bundled sweeps, which scale both rates of one measured chip together). Per group, over the
points whose status is ``ok``, with :func:`cosim.sweepreport.grouped` (the sweep
summary page's own grouping):

* success rate: mean of the per-chip success (0 or 1 with one episode) ± the Student-t 95 %
  half-width t_{0.975, n−1}·s/√n over chips (:func:`accel.stats.mean_ci95`), N chips, and —
  when every chip flew one episode — the exact Clopper–Pearson interval of the success
  probability (:func:`accel.stats.binomial_ci95`), which the figure draws: the t half-width
  is 0 whenever every chip agrees and then bounds nothing;
* path length [m]: mean over the chips that reached the goal of their path, ± CI, N;
* inference energy per step [µJ]: the accelerator's modelled energy per Q-network
  inference, mean over chips ± CI, N.

A sweep with ``action = "evaluate"`` (``cosim/evaluate.py``; its sweep.csv has
``episodes_run`` where a flight's has ``episodes_flown``) ran each chip in the navigation
environment alone: no vehicle dynamics (each action moves one voxel, and its path is the
voxel path), no link and no decision latency. Its rows are kept apart in the ``run`` column
(``evaluated``, against ``flown``) and the section says what they leave out
(:data:`EVALUATE_NOTE`). Its ``weight_error`` (‖W_eff − W‖/‖W‖ of the programmed chip) is
averaged like the energy where the table has it.

The crossbars' line resistance ``accelerator.r_line_ohm`` [Ω per wire segment] (a column of
sweep.csv when swept, else read like a mitigation field from a finished point's
summary.json; empty when neither has it) is the ``r_line_ohm`` column and keeps rows apart;
when it is 0 (``mdqn-stuck-at-chips`` sets it so) the chips have no IR drop, which the
section says (:data:`IR_DROP_NOTE`) and the figure's line names ("no IR drop").

Points that failed or are missing are counted (``points_not_ok``), not averaged. The same
point (seed and swept settings) found in two folders is counted once
(:func:`reports.sweeps.unique_points`: its finished row, else the first folder's).
"""

from __future__ import annotations

import json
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
RATE_ON = "accelerator.stuck_on_rate"
RATE_OFF = "accelerator.stuck_off_rate"
FAULT_AWARE = "accelerator.fault_aware"
REPAIR = "accelerator.repair"
SPARES = "accelerator.spare_cols"
PERMUTE = "accelerator.permute_hidden"
IR_PASSES = "accelerator.ir_compensation_passes"
WEIGHT_SPAN = "accelerator.weight_span"
SPREAD = "accelerator.d2d"
ADC_BITS = "accelerator.adc_bits"
READ_NOISE = "accelerator.read_noise"
LINE_R = "accelerator.r_line_ohm"
#: The stuck-at rates the flown policy was trained with (fault-injection training; 0: none).
POLICY_RATE_ON = "policy_stuck_on_rate"
#: The flown policy's name, a column of sweep.csv when the sweep varies it.
POLICY_NAME = "policy.name"
#: The mitigation's fields. One a sweep does not vary is not a column of its sweep.csv: its
#: value (the same for every point) is read from a finished point's summary.json
#: (``scenario_config``), else the default here (None: required).
MITIGATION_FIELDS = {
    FAULT_AWARE: None,
    REPAIR: None,
    SPARES: 0,
    PERMUTE: False,
    IR_PASSES: 0,
    WEIGHT_SPAN: 1.0,
}
#: Optional swept axes kept apart: sweep.csv column -> the table's column.
AXES = {SPREAD: "programming_spread", ADC_BITS: "adc_bits", READ_NOISE: "read_noise"}
#: The crossbar's line resistance per wire segment (0: no IR drop), read like a mitigation
#: field (empty when neither sweep.csv nor a summary.json has it) and kept apart.
LINE_R_COLUMN = "r_line_ohm"
#: The table's column of the policy's training stuck-at-Ron rate [%] (0: trained without
#: faults; sweeps older than the sweep.csv column count as 0).
POLICY_RATE_COLUMN = "policy_stuck_on_rate_pct"
REQUIRED = (
    "seed",
    "status",
    "success_rate",
    "mean_path_m_success",
    "inference_energy_per_step_j",
)
#: Metrics of the table: (column prefix, sweep.csv column, scale to the column's unit);
#: a column a sweep lacks (``weight_error`` of a flight) is left empty.
METRICS = (
    ("success_rate", "success_rate", 1.0),
    ("path_m_success", "mean_path_m_success", 1.0),
    ("inference_energy_per_step_uj", "inference_energy_per_step_j", 1e6),
    ("weight_error", "weight_error", 1.0),
)
#: sweep.csv's episode-count column of an ``evaluate`` sweep, and of a flying one.
EPISODES_RUN, EPISODES_FLOWN = "episodes_run", "episodes_flown"
#: Columns of ``faults_sweep.csv`` -> what each holds.
FAULTS_COLUMNS = {
    "run": "flown (the co-simulation with the vehicle) or evaluated (the chip in the "
    "navigation environment alone: no vehicle dynamics, link or decision latency)",
    "mitigation": "naive, fault-aware, + spares, + permutation, + fault-injection training, "
    "+ IR compensation, + headroom, + repair (from fault_aware, spare_cols, permute_hidden, "
    "the policy's training faults, ir_compensation_passes, weight_span and repair)",
    "policy_stuck_on_rate_pct": "stuck-at-Ron rate the policy was trained with by "
    "fault-injection training [%] (0: trained without faults)",
    "programming_spread": "device-to-device spread accelerator.d2d when swept [-] (empty: the "
    "sweep scenario's)",
    "adc_bits": "ADC resolution accelerator.adc_bits when swept [bits] (empty: the sweep "
    "scenario's)",
    "read_noise": "relative read noise σ per read accelerator.read_noise when swept [-] "
    "(empty: the sweep scenario's)",
    "r_line_ohm": "line resistance per wire segment accelerator.r_line_ohm [Ω] (0: no IR "
    "drop; empty: not recorded)",
    "stuck_on_rate_pct": "devices stuck at Ron [%]",
    "stuck_off_rate_pct": "devices stuck at Roff [%]",
    "points": "sweep points of this group (chip instances) [-]",
    "points_not_ok": "of them failed or not run, left out [-]",
    "success_rate": "mean success over chips (one episode each) [-]",
    "success_rate_ci95": "half-width of its 95 % Student-t interval over chips [-]",
    "success_rate_n": "chips averaged [-]",
    "success_rate_lo95": "exact (Clopper–Pearson) 95 % interval of the success probability, "
    "lower end, when every chip flew one episode (success 0 or 1) [-]",
    "success_rate_hi95": "its upper end [-]",
    "path_m_success": "mean path of the chips that reached the goal (flown path; voxel path "
    "when evaluated) [m]",
    "path_m_success_ci95": "half-width of its 95 % Student-t interval [m]",
    "path_m_success_n": "chips that reached the goal [-]",
    "inference_energy_per_step_uj": "modelled accelerator energy per inference [µJ]",
    "inference_energy_per_step_uj_ci95": "half-width of its 95 % Student-t interval [µJ]",
    "inference_energy_per_step_uj_n": "chips averaged [-]",
    "weight_error": "‖W_eff − W‖/‖W‖ of the programmed weights over all layers, mean over "
    "chips (evaluated runs; empty for flights) [-]",
    "weight_error_ci95": "half-width of its 95 % Student-t interval [-]",
    "weight_error_n": "chips averaged [-]",
}
#: What a line of the table and the figure is, beside the stuck-at rate.
GROUPS = ("run", "mitigation", POLICY_RATE_COLUMN, *AXES.values(), LINE_R_COLUMN)
#: Sentences under the section.
FAULTS_NOTES = (
    "Each point is one chip instance (its seed: programming spread, stuck devices, read "
    "noise) running one episode of the sweep's scenario; N chips per row. Success rates carry "
    "the exact (Clopper–Pearson) 95 % interval of the success probability (the figure's error "
    "bars; the t half-width beside it is 0 when every chip agrees and bounds nothing then); "
    "path and energy carry Student-t 95 % half-widths over chips. With few chips per point the "
    "intervals are wide.",
    "Energies are modelled (ledger of the accelerator's per-operation figures); path length "
    "counts only chips that reached the goal.",
)
#: The sentence added when some rows were evaluated rather than flown.
EVALUATE_NOTE = (
    "Rows with run = evaluated ran each chip in the navigation environment alone "
    "(cosim.evaluate: the same programming, faults, spares, permutation and repair as a "
    "flight, so the same conductances): they leave out the vehicle's dynamics (each action "
    "moves exactly one voxel; path length is the voxel path), the MAVLink link and the "
    "decision latency, and count only the chip's energy. Their success is the policy's on "
    "that chip, not a flight's."
)
#: The sentence added when some rows' chips had no line resistance.
IR_DROP_NOTE = (
    "Rows with r_line_ohm = 0 have no IR drop: their crossbars' wires are ideal (no voltage "
    "lost along the lines), so their weights and energies leave out the IR-drop error of a "
    "real array."
)


def _true(value: Any) -> bool:
    return str(value).strip().lower() in ("true", "1", "1.0")


def mitigation(
    fault_aware: Any,
    repair: Any,
    spare_cols: Any = 0,
    permute: Any = False,
    policy_stuck_on_rate: Any = 0.0,
    ir_passes: Any = 0,
    weight_span: Any = 1.0,
) -> str:
    """The mitigation's name of a point (the module doc's table and additions)."""
    method = str(repair).strip()
    base = "fault-aware" if _true(fault_aware) else "naive"
    if float(spare_cols) > 0:
        base += " + spares"
    if _true(permute):
        base += " + permutation"
    if float(ir_passes) > 0:
        base += f" + IR compensation ×{int(float(ir_passes))}"
    if float(weight_span) < 1:
        base += f" + headroom {100 * (1 - float(weight_span)):.0f} %"
    if float(policy_stuck_on_rate) > 0:
        base += " + fault-injection training"
    if method == "none":
        return base
    if method == "distill":
        return "repair (naive pairs)" if base == "naive" else f"{base} + repair"
    return f"{base} + {method}"


def read_sweeps(folders: Sequence[str | os.PathLike[str]]) -> pd.DataFrame:
    """The rows of every folder's ``sweep.csv``, with a ``mitigation`` column.

    Raises
    ------
    ValueError
        One line naming ``--sweep`` and the folder: no ``sweep.csv``, unreadable, a column
        missing, or a stuck-off rate that does not move with the stuck-on rate.
    """
    frames = []
    for folder in folders:
        frame = read_sweep_csv(folder, REQUIRED)
        frame["run"] = "evaluated" if EPISODES_RUN in frame else "flown"
        for column in (RATE_ON, RATE_OFF):  # a spread or ADC sweep at fixed stuck-at rates
            if column not in frame:
                frame[column] = float(_fixed_value(Path(folder), frame, column, None))
        if LINE_R not in frame:
            frame[LINE_R] = _fixed_value(Path(folder), frame, LINE_R, np.nan)
        for column, default in MITIGATION_FIELDS.items():
            if column not in frame:
                frame[column] = _fixed_value(Path(folder), frame, column, default)
            elif default is not None:
                frame[column] = frame[column].fillna(default)
        frame[POLICY_RATE_ON] = _policy_rate(frame)
        frames.append(frame)
    table = pd.concat(frames, ignore_index=True)
    table = unique_points(
        table, key=["run", RATE_ON, RATE_OFF, FAULT_AWARE, REPAIR, POLICY_RATE_ON]
    )
    fields = (FAULT_AWARE, REPAIR, SPARES, PERMUTE, POLICY_RATE_ON, IR_PASSES, WEIGHT_SPAN)
    table["mitigation"] = [
        mitigation(*point) for point in zip(*(table[c] for c in fields), strict=True)
    ]
    for column, name in AXES.items():
        table[name] = pd.to_numeric(table[column]) if column in table else np.nan
    table[LINE_R_COLUMN] = pd.to_numeric(table[LINE_R], errors="coerce")
    table[POLICY_RATE_COLUMN] = 100.0 * table[POLICY_RATE_ON]
    pairs = table.groupby([*GROUPS, RATE_ON], dropna=False)[RATE_OFF].nunique()
    if (pairs > 1).any():
        raise ValueError(
            f"--sweep: {RATE_OFF} varies at a fixed {RATE_ON}; this section needs both rates "
            "scaled together (as in the bundled mdqn-stuck-at sweeps)"
        )
    return table


def _policy_rate(frame: pd.DataFrame) -> pd.Series:
    """Each point's :data:`POLICY_RATE_ON` (a sweep output, empty for a point not run): where
    the sweep varies ``policy.name``, a point without it takes the value of the finished
    points flying the same policy, so that a missing point is counted in its own row; 0 where
    nothing gives it (a folder older than the column)."""
    empty = pd.Series(np.nan, frame.index)
    rate = pd.to_numeric(frame.get(POLICY_RATE_ON, empty), errors="coerce")
    if POLICY_NAME in frame:
        known = rate.groupby(frame[POLICY_NAME]).first()
        rate = rate.fillna(frame[POLICY_NAME].map(known))
    return rate.fillna(0.0)


def _fixed_value(folder: Path, frame: pd.DataFrame, column: str, default: Any) -> Any:
    """The value of a field the sweep in ``folder`` did not vary: from the first finished
    point's ``summary.json`` (``scenario_config``), else ``default``; a one-line
    ``ValueError`` naming ``--sweep`` when neither gives it."""
    *tables, key = column.split(".")
    for point in frame.loc[frame["status"] == "ok", "id"] if "id" in frame else []:
        try:
            config = json.loads((folder / "points" / str(point) / "summary.json").read_text())
        except (OSError, ValueError):
            continue
        value: Any = config.get("scenario_config", {})
        for name in tables:
            value = value.get(name, {}) if isinstance(value, dict) else {}
        if isinstance(value, dict) and key in value:
            return value[key]
    if default is None:
        raise ValueError(
            f"--sweep: {folder}: {column} is neither a column of sweep.csv nor in a finished "
            "point's summary.json"
        )
    return default


def faults_frame(table: pd.DataFrame) -> pd.DataFrame:
    """The rows of ``faults_sweep.csv`` (:data:`FAULTS_COLUMNS`) from :func:`read_sweeps`'s
    table, ordered by mitigation and stuck-at rate."""
    rows = []
    for key, part in table.groupby(list(GROUPS), sort=True, dropna=False):
        off = part.groupby(RATE_ON)[RATE_OFF].first()
        counts = part.groupby(RATE_ON)["status"].agg(
            points="size", points_not_ok=lambda s: int((s != "ok").sum())
        )
        stats = {}
        for prefix, column, scale in METRICS:
            values = part[column] if column in part else pd.Series(np.nan, index=part.index)
            scaled = part.assign(**{column: pd.to_numeric(values, errors="coerce") * scale})
            stats[prefix] = grouped(scaled, RATE_ON, [], column).set_index("value")
        for rate in sorted(part[RATE_ON].unique()):
            row: dict[str, Any] = {
                **dict(zip(GROUPS, key, strict=True)),
                "stuck_on_rate_pct": 100.0 * float(rate),
                "stuck_off_rate_pct": 100.0 * float(off[rate]),
                "points": int(counts.loc[rate, "points"]),
                "points_not_ok": int(counts.loc[rate, "points_not_ok"]),
            }
            for prefix, _, _ in METRICS:
                got = stats[prefix]
                have = rate in got.index
                row[prefix] = float(got.loc[rate, "mean"]) if have else np.nan
                row[f"{prefix}_ci95"] = float(got.loc[rate, "ci95"]) if have else np.nan
                row[f"{prefix}_n"] = int(got.loc[rate, "n"]) if have else 0
            row["success_rate_lo95"], row["success_rate_hi95"] = _binomial(part, rate)
            rows.append(row)
    return pd.DataFrame(rows, columns=list(FAULTS_COLUMNS))


def _binomial(part: pd.DataFrame, rate: float) -> tuple[float, float]:
    """The Clopper–Pearson interval of the ok points' success at ``rate`` when each is one
    episode's outcome (0 or 1); NaNs otherwise (a chip's mean over several episodes is not a
    Bernoulli trial)."""
    ok = part[(part[RATE_ON] == rate) & (part["status"] == "ok")]
    # ``part`` is one run kind: its own episode column (the other one is empty after joining
    # flown and evaluated folders); a sweep without it (older ones) ran one episode per point
    name = EPISODES_RUN if (part["run"] == "evaluated").all() else EPISODES_FLOWN
    episodes = pd.to_numeric(ok.get(name, pd.Series(dtype=float)), errors="coerce").dropna()
    if not (episodes == 1).all():
        return np.nan, np.nan  # a chip's success over several episodes is not one trial
    success = pd.to_numeric(ok["success_rate"], errors="coerce").dropna().to_numpy(float)
    if success.size == 0 or not np.isin(success, (0.0, 1.0)).all():
        return np.nan, np.nan
    return binomial_ci95(int(success.sum()), int(success.size))


def faults_figure(frame: pd.DataFrame, out_dir: Path | None) -> Figure:
    """``faults_sweep``: the three metrics against the stuck-at-Ron rate, one line per
    mitigation, error bars the 95 % intervals; one legend for the three panels, below them,
    naming what tells the lines apart (what they all share is the figure's title, with the
    stuck-at rates when the x axis is another), with N the chips of the line's points (range
    over them)."""
    plt = _plt()
    panels = (
        ("success_rate", "success rate [-]"),
        ("path_m_success", "path length, successful chips [m]"),
        ("inference_energy_per_step_uj", "inference energy per step [µJ] (modelled)"),
    )
    x_column, x_label, x_scale = figure_axis(frame)
    lines = [g for g in GROUPS if g != x_column]
    groups = list(frame.groupby(lines, sort=True, dropna=False))
    parts = [_line_parts(dict(zip(lines, key, strict=True))) for key, _ in groups]
    shared = [p for p in parts[0][1:] if all(p in other for other in parts)] if parts else []
    if x_column != "stuck_on_rate_pct":  # the rates, then, are one pair: say which
        on, off = frame["stuck_on_rate_pct"].iloc[0], frame["stuck_off_rate_pct"].iloc[0]
        shared.insert(0, f"{on:g} % stuck at Ron, {off:g} % at Roff")
    names = [", ".join([n[0], *(p for p in n[1:] if p not in shared)]) for n in parts]
    # two legend columns fit the figure's width for names up to ~75 characters
    wide = max(map(len, names), default=0) > 75
    columns = 1 if wide else 2 if len(groups) > 3 else max(len(groups), 1)
    legend_in = 0.2 * -(-len(groups) // columns) + 0.1  # the legend's rows below the panels
    height_in = 3.4 + legend_in
    fig, axes = plt.subplots(1, 3, figsize=(12.0, height_in))
    # matplotlib's default cycle repeats after 10 colours; tab20 keeps up to 20 lines apart
    tab20 = plt.get_cmap("tab20").colors
    colours = [tab20[i % 20] if len(groups) > 10 else None for i in range(len(groups))]
    for ax, (prefix, label) in zip(axes, panels, strict=True):
        for (_, rows), name, colour in zip(groups, names, colours, strict=True):
            rows = rows.sort_values(x_column)
            lo, hi = int(rows["success_rate_n"].min()), int(rows["success_rate_n"].max())
            yerr = rows[f"{prefix}_ci95"].fillna(0.0).to_numpy()
            if prefix == "success_rate" and rows["success_rate_lo95"].notna().all():
                yerr = np.vstack([rows[prefix] - rows["success_rate_lo95"],
                                  rows["success_rate_hi95"] - rows[prefix]])  # fmt: skip
            ax.errorbar(
                x_scale * rows[x_column],
                rows[prefix],
                yerr=yerr,
                marker="o",
                capsize=3,
                color=colour,
                label=f"{name} (N={lo})" if lo == hi else f"{name} (N={lo}–{hi})",
            )
        ax.set_xlabel(x_label)
        ax.set_ylabel(label)
        if frame[x_column].nunique() == 1:  # one rate (a study of the mitigations alone)
            ax.set_xticks(x_scale * frame[x_column].unique())
    axes[0].set_ylim(-0.05, 1.05)
    handles, labels = axes[0].get_legend_handles_labels()
    if shared:
        fig.suptitle(", ".join(shared), fontsize=9)
    fig.legend(handles, labels, loc="lower center", ncol=columns, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0.0, legend_in / height_in, 1.0, 1.0))
    caption = (
        f"M-DQN against {x_label.split(' [')[0]} over chip instances, N chips per line (range "
        "over its points; the path panel averages only the chips that reached the goal: its N "
        "is the table's path_m_success_n): "
        "success with its exact Clopper–Pearson 95 % interval when every chip flew one episode "
        "(else the Student-t one); path and energy, mean ± 95 % Student-t interval."
    )
    return save(fig, "faults_sweep", caption, out_dir)


#: The figure's x axis, the first of these the frame varies: (column, label, scale).
FIGURE_AXES = (
    ("stuck_on_rate_pct", "stuck at Ron [%] (stuck at Roff scaled with it)", 1.0),
    (AXES[SPREAD], "device-to-device spread [%]", 100.0),
    (AXES[ADC_BITS], "ADC resolution [bits]", 1.0),
    (AXES[READ_NOISE], "read noise σ per read [%]", 100.0),
    (LINE_R_COLUMN, "line resistance per wire segment [Ω]", 1.0),
)


def figure_axis(frame: pd.DataFrame) -> tuple[str, str, float]:
    """The figure's x axis: the stuck-at rate if it varies, else the first swept axis that
    does (a sweep at one stuck-at rate plots against its spread or ADC bits), else the
    stuck-at rate."""
    for column, label, scale in FIGURE_AXES:
        if frame[column].dropna().nunique() > 1:
            return column, label, scale
    return FIGURE_AXES[0]


def _line_parts(named: dict[str, Any]) -> list[str]:
    """A figure line's name in parts: the mitigation first, then how it was run, the swept
    spread and ADC bits if any, the policy's training faults, and the line resistance ("no IR
    drop" when it is 0)."""
    parts = [str(named["mitigation"])]
    if named.get("run") == "evaluated":
        parts.append("evaluated")
    spread, adc_bits = named.get(AXES[SPREAD], np.nan), named.get(AXES[ADC_BITS], np.nan)
    if pd.notna(spread):
        parts.append(f"spread {100 * spread:g} %")
    if pd.notna(adc_bits):
        parts.append(f"{adc_bits:g}-bit ADC")
    read_noise = named.get(AXES[READ_NOISE], np.nan)
    if pd.notna(read_noise):
        parts.append(f"read noise {100 * read_noise:g} %")
    trained_at = named.get(POLICY_RATE_COLUMN, 0.0)
    if pd.notna(trained_at) and trained_at > 0:
        parts.append(f"trained at {trained_at:g} % stuck at Ron")
    r_line = named.get(LINE_R_COLUMN, np.nan)
    if r_line == 0:
        parts.append("no IR drop")
    elif pd.notna(r_line):
        parts.append(f"IR drop at {r_line:g} Ω per segment")
    return parts


def faults_section(table: pd.DataFrame, out_dir: Path | None) -> tuple[Section, Figure]:
    """The report's section "M-DQN against stuck-at rate" and its figure."""
    frame = faults_frame(table)
    notes = (
        *FAULTS_NOTES,
        *((EVALUATE_NOTE,) if (frame["run"] == "evaluated").any() else ()),
        *((IR_DROP_NOTE,) if (frame[LINE_R_COLUMN] == 0).any() else ()),
    )
    section = Section("faults_sweep", "M-DQN against stuck-at rate", frame, FAULTS_COLUMNS, notes)
    return section, faults_figure(frame, out_dir)
