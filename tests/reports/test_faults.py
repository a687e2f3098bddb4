"""reports.faults: the stuck-at section from a sweep folder, and the --sweep hook of the build."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from reports import faults
from reports.faults import (
    FAULTS_COLUMNS,
    _line_parts,
    faults_frame,
    faults_section,
    figure_axis,
    mitigation,
    read_sweeps,
)
from reports.sweeps import SECTION_FIELDS, sections_of

ROOT = Path(__file__).resolve().parents[2]
RATES = ((0.0, 0.0), (0.0452, 0.00875), (0.0904, 0.0175))
MITIGATIONS = ((False, "none"), (True, "none"), (True, "distill"))


def _sweep_csv(folder: Path, seeds: int = 5, seed: int = 0) -> pd.DataFrame:
    """A sweep.csv as cosim.sweep writes it, with random figures and one failed point."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(seeds):
        for aware, repair in MITIGATIONS:
            for on, off in RATES:
                success = float(rng.random() < 0.9 - 4.0 * on)
                rows.append(
                    {
                        "point": len(rows),
                        "id": f"p{len(rows):04d}",
                        "seed": s,
                        "accelerator.fault_aware": aware,
                        "accelerator.repair": repair,
                        "accelerator.stuck_on_rate": on,
                        "accelerator.stuck_off_rate": off,
                        "status": "ok",
                        "success_rate": success,
                        "mean_path_m_success": rng.uniform(20, 40) if success else np.nan,
                        "inference_energy_per_step_j": rng.uniform(1e-7, 3e-7),
                        "inference_energy_j": rng.uniform(1e-5, 3e-5),
                    }
                )
    rows[7]["status"] = "failed"  # counted, not averaged
    frame = pd.DataFrame(rows)
    folder.mkdir(parents=True, exist_ok=True)
    frame.to_csv(folder / "sweep.csv", index=False)
    return frame


def _points_of(raw: pd.DataFrame, row: dict) -> pd.DataFrame:
    """The hand-made sweep's points of a table row (its mitigation and stuck-at rate)."""
    aware, repair = next(m for m in MITIGATIONS if mitigation(*m) == row["mitigation"])
    return raw[
        (raw["accelerator.fault_aware"] == aware)
        & (raw["accelerator.repair"] == repair)
        & np.isclose(100 * raw["accelerator.stuck_on_rate"], row["stuck_on_rate_pct"])
    ]


def test_means_and_intervals_equal_an_independent_computation(tmp_path, t_interval):
    raw = _sweep_csv(tmp_path / "s")
    frame = faults_frame(read_sweeps([tmp_path / "s"]))
    assert list(frame.columns) == list(FAULTS_COLUMNS)
    assert len(frame) == len(RATES) * len(MITIGATIONS)
    for row in frame.to_dict("records"):
        mine = _points_of(raw, row)
        assert row["points"] == len(mine)
        assert row["points_not_ok"] == int((mine["status"] != "ok").sum())
        ok = mine[mine["status"] == "ok"]
        for prefix, column, scale in (
            ("success_rate", "success_rate", 1.0),
            ("path_m_success", "mean_path_m_success", 1.0),
            ("inference_energy_per_step_uj", "inference_energy_per_step_j", 1e6),
        ):
            mean, half, n = t_interval(ok[column].to_numpy(float) * scale)
            assert row[f"{prefix}_n"] == n
            assert row[prefix] == pytest.approx(mean, nan_ok=True)
            assert row[f"{prefix}_ci95"] == pytest.approx(half, nan_ok=True)
        off = mine["accelerator.stuck_off_rate"].iloc[0]
        assert row["stuck_off_rate_pct"] == pytest.approx(100 * off)


def test_the_same_point_in_two_folders_counts_once(tmp_path):
    _sweep_csv(tmp_path / "a")
    _sweep_csv(tmp_path / "b")
    once = faults_frame(read_sweeps([tmp_path / "a"]))
    twice = faults_frame(read_sweeps([tmp_path / "a", tmp_path / "b"]))
    pd.testing.assert_frame_equal(once, twice)


def test_mitigation_names():
    assert mitigation(False, "none") == "naive"
    assert mitigation("True", "none") == "fault-aware"
    assert mitigation(True, "distill") == "fault-aware + repair"
    assert mitigation(False, "distill") == "repair (naive pairs)"
    assert mitigation(True, "none", 8, False) == "fault-aware + spares"
    assert mitigation(True, "none", "8", "True") == "fault-aware + spares + permutation"
    assert mitigation(True, "none", 0, True) == "fault-aware + permutation"
    assert mitigation(True, "distill", 4, True) == "fault-aware + spares + permutation + repair"
    assert mitigation(True, "none", 0, False, 0.0904) == "fault-aware + fault-injection training"
    assert mitigation(True, "distill", 8, True, "0.0904") == (
        "fault-aware + spares + permutation + fault-injection training + repair"
    )
    assert mitigation(True, "none", 0, False, 0.0) == "fault-aware"
    assert mitigation(True, "none", 8, True, 0.0, 3, 1.0) == (
        "fault-aware + spares + permutation + IR compensation ×3"
    )
    assert mitigation(True, "distill", 0, False, 0.0, "2", "0.7") == (
        "fault-aware + IR compensation ×2 + headroom 30 % + repair"
    )


def test_ir_compensation_fixed_per_folder_keeps_the_folders_apart(tmp_path):
    """Two folders of the same seeds and rates that differ only in the compensation their
    [set] fixes (read from a finished point's summary.json; a folder without it, as older
    ones, is uncompensated at the full span) are two rows each, not one point found twice."""

    def sweep(name: str, accelerator: dict[str, Any]) -> Path:
        raw = _sweep_csv(tmp_path / name)
        point = tmp_path / name / "points" / raw.loc[raw["status"] == "ok", "id"].iloc[0]
        point.mkdir(parents=True)
        (point / "summary.json").write_text(
            json.dumps({"scenario_config": {"accelerator": accelerator}})
        )
        return tmp_path / name

    plain = sweep("plain", {"r_line_ohm": 5.0})
    compensated = sweep(
        "comp", {"r_line_ohm": 5.0, "ir_compensation_passes": 3, "weight_span": 0.7}
    )
    table = read_sweeps([plain, compensated])
    names = set(table["mitigation"])
    assert "fault-aware + IR compensation ×3 + headroom 30 %" in names
    assert "fault-aware" in names
    frame = faults_frame(table)
    assert len(frame) == 2 * len(RATES) * len(MITIGATIONS)


def test_a_fault_injection_trained_policy_is_its_own_line(tmp_path):
    """A folder whose policy was trained with stuck-at faults (sweep.csv's
    policy_stuck_on_rate) is kept apart from the same chips flown by a policy trained without
    (a folder older than the column counts as 0), named and given its training rate."""
    _sweep_csv(tmp_path / "plain")
    trained = _sweep_csv(tmp_path / "trained", seed=1)
    trained["policy_stuck_on_rate"] = 0.0904
    trained.to_csv(tmp_path / "trained" / "sweep.csv", index=False)
    frame = faults_frame(read_sweeps([tmp_path / "plain", tmp_path / "trained"]))
    assert len(frame) == 2 * len(RATES) * len(MITIGATIONS)
    injected = frame[frame["mitigation"].str.contains("fault-injection training")]
    assert len(injected) == len(RATES) * len(MITIGATIONS)
    assert injected["policy_stuck_on_rate_pct"].to_numpy() == pytest.approx(9.04)
    assert set(frame.drop(injected.index)["policy_stuck_on_rate_pct"]) == {0.0}
    assert "naive + fault-injection training" in set(injected["mitigation"])


def test_a_point_not_run_is_counted_with_the_policy_it_would_fly(tmp_path):
    """A sweep that varies policy.name, stopped part-way: its missing points have no
    policy_stuck_on_rate (an output); each is counted (points_not_ok) in the row of the
    policy it names, not in the row of a policy trained without faults."""
    frame = _sweep_csv(tmp_path / "s")
    frame["policy.name"] = np.where(frame["seed"] % 2 == 0, "auto", "dynamic_fi")
    frame["policy_stuck_on_rate"] = np.where(frame["policy.name"] == "auto", 0.0, 0.0904)
    not_run = frame["seed"] == frame.loc[frame["policy.name"] == "dynamic_fi", "seed"].max()
    frame.loc[not_run, "status"] = "missing"
    frame.loc[not_run, ["policy_stuck_on_rate", "success_rate"]] = np.nan
    frame.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    rows = faults_frame(read_sweeps([tmp_path / "s"]))
    trained = rows["mitigation"].str.contains("fault-injection training")
    per_policy = frame.groupby(frame["policy.name"] == "dynamic_fi")["seed"].nunique()
    assert set(rows.loc[trained, "points"]) == {per_policy[True]}
    assert set(rows.loc[trained, "points_not_ok"]) == {1}
    assert set(rows.loc[~trained, "points"]) == {per_policy[False]}
    assert len(rows) == 2 * len(RATES) * len(MITIGATIONS)


def _drawn_faults_figure(folder: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Any, Any]:
    """The faults section's figure of the sweep in ``folder``, drawn: (figure, renderer)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    import reports.faults

    figures = []
    real_save = reports.faults.save
    monkeypatch.setattr(
        reports.faults, "save", lambda fig, *args: (figures.append(fig), real_save(fig, *args))[1]
    )
    faults_section(read_sweeps([folder]), None)
    (fig,) = figures
    canvas = FigureCanvasAgg(fig)  # save closed the figure's own canvas
    canvas.draw()
    return fig, canvas.get_renderer()


def test_the_figure_legend_covers_no_panel(tmp_path, monkeypatch):
    """One legend for the three panels, outside all of them, naming each line once; what every
    line shares ("evaluated", "no IR drop") is the title, not repeated in the legend."""
    raw = _sweep_csv(tmp_path / "s")
    raw["episodes_run"], raw["accelerator.r_line_ohm"] = 1, 0.0
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    fig, renderer = _drawn_faults_figure(tmp_path / "s", monkeypatch)
    (legend,) = fig.legends
    box = legend.get_window_extent(renderer)
    for ax in fig.axes:
        assert ax.get_legend() is None
        assert not box.overlaps(ax.get_tightbbox(renderer))
    labels = [text.get_text() for text in legend.get_texts()]
    assert len(labels) == len(MITIGATIONS)
    assert not any("evaluated" in label or "IR drop" in label for label in labels)
    assert fig._suptitle.get_text() == "evaluated, no IR drop"


def test_many_lines_keep_the_legend_off_the_panels(tmp_path, monkeypatch):
    """A spread x ADC sweep draws a line per combination: the figure grows to hold the
    legend's rows rather than squeezing it onto the panels."""
    rows = [
        {"seed": s, "accelerator.fault_aware": True, "accelerator.repair": "none",
         "accelerator.d2d": d2d, "accelerator.adc_bits": bits,
         "accelerator.stuck_on_rate": on, "accelerator.stuck_off_rate": off, "status": "ok",
         "success_rate": float(s % 2), "mean_path_m_success": 62.0,
         "inference_energy_per_step_j": 3e-8}
        for s in range(2) for d2d in (0.02, 0.05, 0.1) for bits in (4, 6, 8)
        for on, off in RATES
    ]  # fmt: skip
    (tmp_path / "s").mkdir()
    pd.DataFrame(rows).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    fig, renderer = _drawn_faults_figure(tmp_path / "s", monkeypatch)
    (legend,) = fig.legends
    assert len(legend.get_texts()) == 9
    box = legend.get_window_extent(renderer)
    assert box.y0 >= 0  # inside the figure
    for ax in fig.axes:
        assert not box.overlaps(ax.get_tightbbox(renderer))


def test_spares_permutation_spread_and_adc_bits_are_kept_apart(tmp_path):
    """A sweep over the mapping ladder, two spreads and two ADC resolutions: one row per
    combination and rate, each counting exactly its own points."""
    ladder = ((True, 0, False), (True, 8, False), (True, 8, True))
    rows = []
    for s in range(3):
        for aware, spares, permute in ladder:
            for d2d in (0.02, 0.05):
                for bits in (4, 8):
                    for on, off in RATES[1:]:
                        rows.append(
                            {
                                "seed": s,
                                "accelerator.fault_aware": aware,
                                "accelerator.repair": "none",
                                "accelerator.spare_cols": spares,
                                "accelerator.permute_hidden": permute,
                                "accelerator.d2d": d2d,
                                "accelerator.adc_bits": bits,
                                "accelerator.stuck_on_rate": on,
                                "accelerator.stuck_off_rate": off,
                                "status": "ok",
                                "success_rate": float((s + bits) % 2),
                                "mean_path_m_success": 30.0,
                                "inference_energy_per_step_j": 1e-7 * bits,
                            }
                        )
    (tmp_path / "s").mkdir()
    raw = pd.DataFrame(rows)
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    frame = faults_frame(read_sweeps([tmp_path / "s"]))
    assert len(frame) == len(ladder) * 2 * 2 * 2
    assert set(frame["mitigation"]) == {
        "fault-aware",
        "fault-aware + spares",
        "fault-aware + spares + permutation",
    }
    for row in frame.to_dict("records"):
        assert row["points"] == 3
        assert row["inference_energy_per_step_uj"] == pytest.approx(0.1 * row["adc_bits"])
        assert row["programming_spread"] in (0.02, 0.05)
    _, figure = faults_section(read_sweeps([tmp_path / "s"]), tmp_path / "out")
    assert figure.png_base64
    assert figure_axis(frame)[0] == "stuck_on_rate_pct"  # two rates: the curve's axis
    one_rate = frame[frame["stuck_on_rate_pct"] == frame["stuck_on_rate_pct"].max()]
    assert figure_axis(one_rate)[0] == "programming_spread"  # then the first swept axis
    assert figure_axis(one_rate[one_rate["programming_spread"] == 0.02])[0] == "adc_bits"


def test_a_read_noise_sweep_keeps_its_levels_apart_and_plots_against_them(tmp_path):
    """A sweep over the read noise at one stuck-at rate: one row per level, each counting
    exactly its own points; the figure's axis is the read noise and its lines are named."""
    on, off = RATES[-1]
    rows = [
        {
            "seed": s, "accelerator.fault_aware": True, "accelerator.repair": "none",
            "accelerator.read_noise": sigma, "accelerator.stuck_on_rate": on,
            "accelerator.stuck_off_rate": off, "status": "ok",
            "success_rate": float(s < 4 - 10 * sigma), "mean_path_m_success": 30.0,
            "inference_energy_per_step_j": 3e-8,
        }
        for s in range(4)
        for sigma in (0.0, 0.05, 0.1)
    ]  # fmt: skip
    (tmp_path / "s").mkdir()
    pd.DataFrame(rows).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    frame = faults_frame(read_sweeps([tmp_path / "s"]))
    assert list(frame["read_noise"]) == [0.0, 0.05, 0.1]
    assert list(frame["points"]) == [4, 4, 4]
    assert list(frame["success_rate"]) == [1.0, 1.0, 0.75]  # seeds 0-3 below 4, 3.5 and 3
    assert figure_axis(frame) == ("read_noise", "read noise σ per read [%]", 100.0)
    assert frame["programming_spread"].isna().all() and frame["adc_bits"].isna().all()
    named = frame.iloc[1].to_dict()
    assert "read noise 5 %" in _line_parts(named)
    assert sections_of([tmp_path / "s"]) == {"faults": [str(tmp_path / "s")]}


def test_figure_is_written(tmp_path):
    _sweep_csv(tmp_path / "s")
    section, figure = faults_section(read_sweeps([tmp_path / "s"]), tmp_path / "out")
    assert section.title == "M-DQN against stuck-at rate" and section.slug == "faults_sweep"
    assert (tmp_path / "out" / "figures" / "faults_sweep.png").stat().st_size > 1000
    assert (tmp_path / "out" / "figures" / "faults_sweep.svg").is_file()
    assert figure.png_base64


def test_bad_sweep_folders_are_one_line_errors(tmp_path):
    with pytest.raises(ValueError, match=r"^--sweep: .* has no sweep\.csv"):
        read_sweeps([tmp_path])
    raw = _sweep_csv(tmp_path / "s")
    raw.drop(columns=["inference_energy_per_step_j"]).to_csv(tmp_path / "s" / "sweep.csv")
    with pytest.raises(ValueError, match=r"lacks column.*inference_energy_per_step_j"):
        read_sweeps([tmp_path / "s"])
    raw.loc[0, "accelerator.stuck_off_rate"] = 0.5  # no longer moves with the on rate
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    with pytest.raises(ValueError, match="stuck_off_rate varies"):
        read_sweeps([tmp_path / "s"])


@pytest.mark.integration
def test_cli_with_a_folder_without_sweep_csv_exits_2_in_one_line(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-m", "reports.build", "--out", str(tmp_path / "r"), "--quiet",
         "--sweep", str(tmp_path)],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "--sweep" in done.stderr and "sweep.csv" in done.stderr
    assert "Traceback" not in done.stderr


def test_report_gets_the_section_only_with_sweep(tmp_path, report_with_sweep):
    _sweep_csv(tmp_path / "s")
    plain, with_, out = report_with_sweep(tmp_path / "s")
    assert "faults_sweep" not in plain and "stuck-at rate" not in plain
    assert not (tmp_path / "plain" / "faults_sweep.csv").exists()
    assert '<h2 id="faults_sweep">M-DQN against stuck-at rate</h2>' in with_
    assert "data:image/png;base64," in with_.split('<h2 id="faults_sweep"')[1]
    written = pd.read_csv(out / "faults_sweep.csv")
    assert list(written.columns) == list(FAULTS_COLUMNS) and len(written) == 9


def test_success_rates_carry_the_exact_binomial_interval(tmp_path):
    """Every chip agreeing gives a t half-width of 0 but a Clopper–Pearson interval that still
    bounds the rate: k of n against scipy's beta quantiles, computed here independently."""
    raw = _sweep_csv(tmp_path / "s")
    frame = faults_frame(read_sweeps([tmp_path / "s"]))
    for row in frame.to_dict("records"):
        mine = _points_of(raw, row)
        mine = mine[mine["status"] == "ok"]
        k, n = int(mine["success_rate"].sum()), len(mine)
        lo = 0.0 if k == 0 else stats.beta.ppf(0.025, k, n - k + 1)
        hi = 1.0 if k == n else stats.beta.ppf(0.975, k + 1, n - k)
        assert row["success_rate_lo95"] == pytest.approx(lo)
        assert row["success_rate_hi95"] == pytest.approx(hi)
        assert lo <= row["success_rate"] <= hi and hi - lo > 0.2  # a few chips bound little


def test_several_episodes_per_chip_get_no_binomial_interval(tmp_path):
    """A chip's success over several episodes is not one Bernoulli trial, even when it is 0
    or 1: with ``episodes_flown`` > 1 the exact interval is left out (NaN)."""
    _sweep_csv(tmp_path / "s")
    table = pd.read_csv(tmp_path / "s" / "sweep.csv")
    table.assign(episodes_flown=3).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    frame = faults_frame(read_sweeps([tmp_path / "s"]))
    assert frame["success_rate_lo95"].isna().all() and frame["success_rate_hi95"].isna().all()
    table.assign(episodes_flown=1).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    assert faults_frame(read_sweeps([tmp_path / "s"]))["success_rate_lo95"].notna().all()


def test_an_evaluate_sweep_is_kept_apart_and_says_what_it_leaves_out(tmp_path, t_interval):
    """A synthetic evaluate sweep.csv (episodes_run, weight_error, missing points) beside a
    flown one: its rows are run = evaluated, with exact intervals and weight error; missing
    points are counted, not averaged; the section's notes say what was left out."""
    from reports.faults import EVALUATE_NOTE

    ladder = ((False, 0, False), (True, 0, False), (True, 8, False), (True, 8, True))
    rng = np.random.default_rng(3)
    rows = []
    for s in range(6):
        for aware, spares, permute in ladder:
            for on, off in RATES:
                missing = s == 5 and permute  # the run stopped before these
                success = float(rng.random() < 0.95 - 6 * on + 0.1 * spares / 8)
                rows.append(
                    {
                        "seed": s, "accelerator.fault_aware": aware,
                        "accelerator.repair": "none", "accelerator.spare_cols": spares,
                        "accelerator.permute_hidden": permute,
                        "accelerator.stuck_on_rate": on, "accelerator.stuck_off_rate": off,
                        "status": "missing" if missing else "ok",
                        "episodes_run": None if missing else 1,
                        "success_rate": None if missing else success,
                        "mean_path_m_success": 20.0 + s if success and not missing else None,
                        "inference_energy_per_step_j": None if missing else 3e-8 * (1 + on),
                        "weight_error": None if missing else rng.uniform(0, 1) * on * 20,
                    }
                )  # fmt: skip
    raw = pd.DataFrame(rows)
    (tmp_path / "e").mkdir()
    raw.to_csv(tmp_path / "e" / "sweep.csv", index=False)
    _sweep_csv(tmp_path / "f")  # a flown sweep, same rates
    table = read_sweeps([tmp_path / "e", tmp_path / "f"])
    frame = faults_frame(table)
    evaluated = frame[frame["run"] == "evaluated"]
    assert len(evaluated) == len(ladder) * len(RATES)
    assert len(frame[frame["run"] == "flown"]) == len(MITIGATIONS) * len(RATES)
    assert frame.loc[frame["run"] == "flown", "weight_error_n"].eq(0).all()
    for row in evaluated.to_dict("records"):
        aware, spares, permute = next(m for m in ladder if mitigation(bool(m[0]),
                                      "none", m[1], m[2]) == row["mitigation"])  # fmt: skip
        mine = raw[
            (raw["accelerator.fault_aware"] == aware)
            & (raw["accelerator.spare_cols"] == spares)
            & (raw["accelerator.permute_hidden"] == permute)
            & np.isclose(100 * raw["accelerator.stuck_on_rate"], row["stuck_on_rate_pct"])
        ]
        ok = mine[mine["status"] == "ok"]
        assert row["points"] == 6 and row["points_not_ok"] == (1 if permute else 0)
        k, n = int(ok["success_rate"].sum()), len(ok)
        assert row["success_rate_n"] == n
        lo = stats.beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
        hi = stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
        assert (row["success_rate_lo95"], row["success_rate_hi95"]) == pytest.approx((lo, hi))
        mean, half, count = t_interval(ok["weight_error"].to_numpy(float))
        assert row["weight_error"] == pytest.approx(mean) and row["weight_error_n"] == count
        assert row["weight_error_ci95"] == pytest.approx(half, nan_ok=True)
    section, figure = faults_section(table, tmp_path / "out")
    assert EVALUATE_NOTE in section.notes and "vehicle" in EVALUATE_NOTE
    assert figure.png_base64
    flown_only, _ = faults_section(read_sweeps([tmp_path / "f"]), None)
    assert EVALUATE_NOTE not in flown_only.notes


def test_a_mitigation_field_the_sweep_did_not_vary_is_read_from_its_points(tmp_path):
    """repair fixed by the sweep's [set] is no column of sweep.csv: its value comes from a
    finished point's summary.json; with no finished point it is a one-line error."""
    raw = _sweep_csv(tmp_path / "s")
    raw = raw[raw["accelerator.repair"] == "none"].drop(columns=["accelerator.repair"])
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    ok = raw[raw["status"] == "ok"]["id"].iloc[1]
    folder = tmp_path / "s" / "points" / ok
    folder.mkdir(parents=True)
    config = {"scenario_config": {"accelerator": {"repair": "distill"}}}
    (folder / "summary.json").write_text(json.dumps(config))
    table = read_sweeps([tmp_path / "s"])
    assert set(table["accelerator.repair"]) == {"distill"}
    assert set(table["mitigation"]) == {"repair (naive pairs)", "fault-aware + repair"}
    (folder / "summary.json").unlink()
    with pytest.raises(ValueError, match=r"^--sweep: .*accelerator\.repair is neither"):
        read_sweeps([tmp_path / "s"])


def test_flown_and_evaluated_sweeps_joined_both_get_exact_intervals(tmp_path):
    """A flown sweep with episodes_flown = 1 joined with an evaluated one (episodes_run = 1):
    each row's episode count is read from its own run's column (the other is empty after the
    join), so both kinds carry the Clopper–Pearson interval of k of n."""
    flown = _sweep_csv(tmp_path / "f").assign(episodes_flown=1)
    flown.to_csv(tmp_path / "f" / "sweep.csv", index=False)
    evaluated = _sweep_csv(tmp_path / "e", seed=4).assign(episodes_run=1)
    evaluated.to_csv(tmp_path / "e" / "sweep.csv", index=False)
    frame = faults_frame(read_sweeps([tmp_path / "f", tmp_path / "e"]))
    assert set(frame["run"]) == {"flown", "evaluated"}
    for row in frame.to_dict("records"):
        raw = flown if row["run"] == "flown" else evaluated
        ok = _points_of(raw, row).query("status == 'ok'")
        k, n = int(ok["success_rate"].sum()), len(ok)
        lo = 0.0 if k == 0 else stats.beta.ppf(0.025, k, n - k + 1)
        hi = 1.0 if k == n else stats.beta.ppf(0.975, k + 1, n - k)
        assert (row["success_rate_lo95"], row["success_rate_hi95"]) == pytest.approx((lo, hi))


def test_line_resistance_is_read_from_the_points_and_zero_is_stated(tmp_path):
    """r_line_ohm fixed by the sweep's [set] comes from a finished point's summary.json; at 0
    the section says there is no IR drop and the figure's lines say so; a sweep at 0.67 Ω is
    kept apart, gets no such note and its lines name it; a sweep recording neither leaves the
    column empty; at one stuck-at rate the figure is drawn against the line resistance."""
    from reports.faults import IR_DROP_NOTE, _line_parts

    def sweep(name: str, r_line: float | None) -> Path:
        raw = _sweep_csv(tmp_path / name)
        if r_line is not None:
            point = tmp_path / name / "points" / raw.loc[raw["status"] == "ok", "id"].iloc[0]
            point.mkdir(parents=True)
            config = {"scenario_config": {"accelerator": {"r_line_ohm": r_line}}}
            (point / "summary.json").write_text(json.dumps(config))
        return tmp_path / name

    ideal, real, unknown = sweep("ideal", 0.0), sweep("real", 0.67), sweep("unknown", None)
    section, _ = faults_section(read_sweeps([ideal]), None)
    assert set(section.frame["r_line_ohm"]) == {0.0} and IR_DROP_NOTE in section.notes
    assert "no IR drop" in IR_DROP_NOTE and "r_line_ohm = 0" in IR_DROP_NOTE
    both = faults_frame(read_sweeps([ideal, real]))
    assert sorted(set(both["r_line_ohm"])) == [0.0, 0.67]
    assert len(both) == 2 * len(RATES) * len(MITIGATIONS)  # kept apart, not averaged together
    for folders in ([real], [unknown]):
        section, _ = faults_section(read_sweeps(folders), None)
        assert IR_DROP_NOTE not in section.notes
    assert section.frame["r_line_ohm"].isna().all()
    assert _line_parts({"mitigation": "naive", "r_line_ohm": 0.0}) == ["naive", "no IR drop"]
    assert _line_parts({"mitigation": "naive", "r_line_ohm": 0.67}) == [
        "naive",
        "IR drop at 0.67 Ω per segment",
    ]
    assert _line_parts({"mitigation": "naive", "r_line_ohm": np.nan}) == ["naive"]
    one_rate = both[both["stuck_on_rate_pct"] == both["stuck_on_rate_pct"].max()]
    assert figure_axis(one_rate)[0] == "r_line_ohm"


def test_a_spread_and_adc_sweep_at_fixed_rates_reads_its_rates_from_its_points(
    tmp_path, monkeypatch
):
    """Stuck-at rates fixed by the sweep's [set] are no columns of sweep.csv: they come from a
    finished point's summary.json, the figure's x axis is the spread and its title names
    the rates; with no finished point the missing rate is a one-line error."""
    rows = [
        {"seed": s, "id": f"p{s}-{d}-{b}", "accelerator.d2d": d, "accelerator.adc_bits": b,
         "accelerator.fault_aware": True, "accelerator.repair": "none", "status": "ok",
         "success_rate": float((s + b) % 2), "mean_path_m_success": 62.0,
         "inference_energy_per_step_j": 3e-8}
        for s in range(3) for d in (0.02, 0.1) for b in (4, 8)
    ]  # fmt: skip
    (tmp_path / "s").mkdir()
    pd.DataFrame(rows).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    point = tmp_path / "s" / "points" / "p1-0.1-8"  # one finished point's summary suffices
    point.mkdir(parents=True)
    rates = {"stuck_on_rate": 0.0226, "stuck_off_rate": 0.004375}
    (point / "summary.json").write_text(json.dumps({"scenario_config": {"accelerator": rates}}))
    frame = faults_frame(read_sweeps([tmp_path / "s"]))
    assert len(frame) == 4
    assert np.allclose(frame["stuck_on_rate_pct"], 2.26)
    assert np.allclose(frame["stuck_off_rate_pct"], 0.4375)
    assert figure_axis(frame)[0] == "programming_spread"
    fig, _ = _drawn_faults_figure(tmp_path / "s", monkeypatch)
    assert fig._suptitle.get_text().startswith("2.26 % stuck at Ron, 0.4375 % at Roff")
    (point / "summary.json").unlink()
    with pytest.raises(ValueError, match=r"^--sweep: .*accelerator\.stuck_on_rate is neither"):
        read_sweeps([tmp_path / "s"])


def _mitigations_only_sweep(folder: Path) -> Path:
    """A flown sweep.csv that varies only the mitigations (as `faults-flown` does) at one
    chip's rates, which a finished point's summary.json gives."""
    rows = [
        {"seed": s, "id": f"p{s}-{aware}", "accelerator.spare_cols": 8 if aware else 0,
         "accelerator.permute_hidden": aware, "accelerator.repair": "distill" if aware else "none",
         "accelerator.fault_aware": aware, "status": "ok", "episodes_flown": 3,
         "success_rate": 1.0 if aware else s / 3, "mean_path_m_success": 61.0,
         "inference_energy_per_step_j": 3e-8}
        for s in range(3) for aware in (True, False)
    ]  # fmt: skip
    point = folder / "points" / "p0-True"
    point.mkdir(parents=True)
    pd.DataFrame(rows).to_csv(folder / "sweep.csv", index=False)
    rates = {"stuck_on_rate": 0.005, "stuck_off_rate": 0.005, "r_line_ohm": 0.0}
    (point / "summary.json").write_text(json.dumps({"scenario_config": {"accelerator": rates}}))
    return folder


def test_a_sweep_of_the_mitigations_alone_is_a_faults_study(tmp_path):
    """It feeds the faults section: one row per mitigation, the rates read from a summary."""
    folder = _mitigations_only_sweep(tmp_path / "s")
    assert sections_of([folder]) == {"faults": [str(folder)]}
    frame = faults_frame(read_sweeps([folder]))
    assert list(frame["mitigation"]) == ["fault-aware + spares + permutation + repair", "naive"]
    assert list(frame["run"]) == ["flown", "flown"]
    assert np.allclose(frame["stuck_on_rate_pct"], 0.5)
    assert np.allclose(frame["success_rate"], [1.0, 1 / 3])


def test_a_figure_at_one_rate_ticks_that_rate_alone(tmp_path, monkeypatch):
    fig, _ = _drawn_faults_figure(_mitigations_only_sweep(tmp_path / "s"), monkeypatch)
    assert [list(ax.get_xticks()) for ax in fig.axes] == [[0.5]] * 3


def test_a_figure_of_more_than_ten_lines_keeps_their_colours_apart(tmp_path, monkeypatch):
    """Twelve lines (matplotlib's default cycle has ten colours) get twelve colours."""
    rows = [
        {"seed": s, "id": f"p{s}-{d}-{b}", "accelerator.d2d": d, "accelerator.adc_bits": b,
         "accelerator.fault_aware": True, "accelerator.repair": "none", "status": "ok",
         "success_rate": 1.0, "mean_path_m_success": 62.0, "inference_energy_per_step_j": 3e-8}
        for s in range(2) for d in (0.02, 0.1) for b in range(1, 13)
    ]  # fmt: skip
    (tmp_path / "s").mkdir()
    pd.DataFrame(rows).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    point = tmp_path / "s" / "points" / "p0-0.02-1"
    point.mkdir(parents=True)
    rates = {"stuck_on_rate": 0.0226, "stuck_off_rate": 0.004375}
    (point / "summary.json").write_text(json.dumps({"scenario_config": {"accelerator": rates}}))
    from matplotlib.colors import to_hex

    fig, _ = _drawn_faults_figure(tmp_path / "s", monkeypatch)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    colours = {to_hex(handle.lines[0].get_color()) for handle in handles}
    assert len(labels) == 12 and len(colours) == 12


def test_the_faults_section_is_fed_by_every_field_it_reads():
    """reports.sweeps routes a folder by the swept fields, spelled there without importing
    reports.faults (which imports it): the two lists must not drift apart."""
    read = {faults.RATE_ON, faults.LINE_R, *faults.AXES, *faults.MITIGATION_FIELDS}
    assert set(SECTION_FIELDS["faults"]) == read
