"""reports.deadlines: the decision-period section from a sweep folder, and its dispatch."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from reports.deadlines import (
    DEADLINES_COLUMNS,
    crossover_notes,
    deadlines_frame,
    deadlines_section,
    hardware,
    read_deadline_sweeps,
)
from reports.sweeps import sections_of

ROOT = Path(__file__).resolve().parents[2]
PERIODS = (0.2, 0.12, 0.1, 0.08)
#: (mode, platform, modelled inference latency [s]) of the hand-made sweep.
OPTIONS = (
    ("memristive", "npu_int8", 3e-7),
    ("digital", "npu_int8", 6.5e-6),
    ("digital", "mcu_fp32", 5.4e-5),
)
FIXED_S = 0.10185  # sensing + fusion + link of the hand-made sweep [s]


def _sweep_csv(folder: Path, seeds: int = 4, seed: int = 0) -> pd.DataFrame:
    """A sweep.csv as cosim.sweep writes it for a decision-period sweep, with random flights,
    deadlines missed exactly where the period is below the latency, and one failed point."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(seeds):
        for period in PERIODS:
            for mode, platform, inference_s in OPTIONS:
                latency = FIXED_S + inference_s
                steps = int(rng.integers(60, 300))
                success = float(rng.random() < (0.9 if period > latency else 0.5))
                rows.append(
                    {
                        "point": len(rows),
                        "id": f"p{len(rows):04d}",
                        "seed": s,
                        "vehicle.decision_period_s": period,
                        "accelerator.mode": mode,
                        "accelerator.digital_platform": platform,
                        "status": "ok",
                        "episodes_flown": 1,
                        "success_rate": success,
                        "steps": steps,
                        "mean_steps_success": steps if success else np.nan,
                        "deadline_misses": steps if period < latency else 0,
                        "tracking_violations": int(rng.integers(0, steps)),
                        "decision_latency_per_step_s": latency,
                        "setpoint_delay_per_step_s": 0.11,
                        "inference_latency_per_step_s": inference_s,
                    }
                )
    rows[5]["status"] = "failed"  # counted, not averaged
    rows[5]["success_rate"] = 1.0
    frame = pd.DataFrame(rows)
    folder.mkdir(parents=True, exist_ok=True)
    frame.to_csv(folder / "sweep.csv", index=False)
    return frame


def _points_of(raw: pd.DataFrame, row: dict) -> pd.DataFrame:
    mode, platform, _ = next(o for o in OPTIONS if hardware(o[0], o[1]) == row["hardware"])
    return raw[
        (raw["accelerator.mode"] == mode)
        & (raw["accelerator.digital_platform"] == platform)
        & np.isclose(raw["vehicle.decision_period_s"], row["decision_period_s"])
    ]


def test_rates_and_intervals_equal_an_independent_computation(tmp_path, t_interval):
    raw = _sweep_csv(tmp_path / "s")
    frame = deadlines_frame(read_deadline_sweeps([tmp_path / "s"]))
    assert list(frame.columns) == list(DEADLINES_COLUMNS)
    assert len(frame) == len(PERIODS) * len(OPTIONS)
    for row in frame.to_dict("records"):
        mine = _points_of(raw, row)
        assert row["points"] == len(mine)
        assert row["points_not_ok"] == int((mine["status"] != "ok").sum())
        ok = mine[mine["status"] == "ok"]
        per_point = {
            "deadline_miss_rate": ok["deadline_misses"] / ok["steps"],
            "success_rate": ok["success_rate"],
            "tracking_violation_rate": ok["tracking_violations"] / ok["steps"],
            "flight_time_s_success": ok["mean_steps_success"] * ok["vehicle.decision_period_s"],
        }
        for prefix, values in per_point.items():
            mean, half, n = t_interval(values.to_numpy(float))
            assert row[f"{prefix}_n"] == n
            assert row[prefix] == pytest.approx(mean, nan_ok=True)
            assert row[f"{prefix}_ci95"] == pytest.approx(half, nan_ok=True)
        latency = ok["decision_latency_per_step_s"].mean()
        assert row["decision_latency_ms"] == pytest.approx(1e3 * latency)
        inference = ok["inference_latency_per_step_s"].mean()
        assert row["inference_latency_us"] == pytest.approx(1e6 * inference)
        assert row["fixed_latency_ms"] == pytest.approx(1e3 * FIXED_S)
        assert row["period_over_latency"] == pytest.approx(row["decision_period_s"] / latency)
        k, n = int(ok["success_rate"].sum()), len(ok)
        lo = 0.0 if k == 0 else stats.beta.ppf(0.025, k, n - k + 1)
        hi = 1.0 if k == n else stats.beta.ppf(0.975, k + 1, n - k)
        assert (row["success_rate_lo95"], row["success_rate_hi95"]) == pytest.approx((lo, hi))


def test_misses_follow_the_period_against_the_latency(tmp_path):
    """Every decision misses where T < L and none does where T > L (the hand-made sweep's
    rule), whatever the option."""
    _sweep_csv(tmp_path / "s")
    frame = deadlines_frame(read_deadline_sweeps([tmp_path / "s"]))
    below = frame["period_over_latency"] < 1
    assert (frame.loc[below, "deadline_miss_rate"] == 1).all() and below.any()
    assert (frame.loc[~below, "deadline_miss_rate"] == 0).all() and (~below).any()


def test_crossover_notes_name_where_each_option_starts_to_miss(tmp_path):
    _sweep_csv(tmp_path / "s")
    notes = crossover_notes(deadlines_frame(read_deadline_sweeps([tmp_path / "s"])))
    assert [n.split(":")[0] for n in notes] == sorted(hardware(m, p) for m, p, _ in OPTIONS)
    slowest = next(n for n in notes if n.startswith("mcu_fp32"))
    assert "deadlines missed from 0.1 s down, none at 0.12 s and above" in slowest
    share = 100 * 5.4e-5 / (FIXED_S + 5.4e-5)
    assert (
        f"L = {1e3 * (FIXED_S + 5.4e-5):.3f} ms = sensing, fusion and link "
        f"{1e3 * FIXED_S:.3f} ms + inference 54 µs ({share:.2g} % of L)"
    ) in slowest
    assert f"{0.08 / 5.4e-5:,.0f}× shorter than the shortest swept period (0.08 s)" in slowest


def test_crossover_notes_read_only_periods_that_were_flown(tmp_path):
    """Periods whose points all failed or are missing neither end a range nor set the
    shortest period."""
    raw = _sweep_csv(tmp_path / "s")
    raw.loc[raw["vehicle.decision_period_s"] == 0.08, "status"] = "missing"
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    frame = deadlines_frame(read_deadline_sweeps([tmp_path / "s"]))
    assert frame.loc[frame["decision_period_s"] == 0.08, "success_rate_n"].eq(0).all()
    notes = crossover_notes(frame)
    slowest = next(n for n in notes if n.startswith("mcu_fp32"))
    assert "deadlines missed from 0.1 s down, none at 0.12 s and above" in slowest
    assert "shortest swept period (0.1 s)" in slowest
    raw["status"] = "failed"
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    assert crossover_notes(deadlines_frame(read_deadline_sweeps([tmp_path / "s"]))) == (
        "No point of the sweep finished: no crossover to state.",
    )


def test_crossover_notes_say_when_no_or_every_period_misses(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    raw["deadline_misses"] = 0
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    notes = crossover_notes(deadlines_frame(read_deadline_sweeps([tmp_path / "s"])))
    assert all("no deadline missed down to 0.08 s" in n for n in notes)
    raw["deadline_misses"] = 1
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    notes = crossover_notes(deadlines_frame(read_deadline_sweeps([tmp_path / "s"])))
    assert all("deadlines missed at every swept period (up to 0.2 s)" in n for n in notes)


def test_memristive_points_are_one_option_whatever_they_compare_with(tmp_path):
    """A memristive point's digital_platform names only its comparison: the same seed and
    period with another comparison platform is the same flight, counted once."""
    raw = _sweep_csv(tmp_path / "a")
    other = raw[raw["accelerator.mode"] == "memristive"].assign(
        **{"accelerator.digital_platform": "fp32_dram"}
    )
    (tmp_path / "b").mkdir()
    other.to_csv(tmp_path / "b" / "sweep.csv", index=False)
    once = deadlines_frame(read_deadline_sweeps([tmp_path / "a"]))
    twice = deadlines_frame(read_deadline_sweeps([tmp_path / "a", tmp_path / "b"]))
    pd.testing.assert_frame_equal(once, twice)
    assert hardware("memristive", "mcu_fp32") == "memristive"
    assert hardware("digital", "mcu_fp32") == "mcu_fp32"


def test_several_episodes_per_point_get_no_binomial_interval(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    raw.assign(episodes_flown=3).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    frame = deadlines_frame(read_deadline_sweeps([tmp_path / "s"]))
    assert frame["success_rate_lo95"].isna().all()
    assert frame["success_rate"].notna().all()


def test_figure_is_written(tmp_path):
    _sweep_csv(tmp_path / "s")
    section, figure = deadlines_section(read_deadline_sweeps([tmp_path / "s"]), tmp_path / "out")
    assert section.slug == "deadlines_sweep"
    assert set(section.columns) == set(section.frame.columns)
    assert (tmp_path / "out" / "figures" / "deadlines_sweep.png").stat().st_size > 1000
    assert (tmp_path / "out" / "figures" / "deadlines_sweep.svg").is_file()
    assert figure.png_base64


def test_bad_folders_are_one_line_errors(tmp_path):
    with pytest.raises(ValueError, match=r"^--sweep: .* has no sweep\.csv"):
        read_deadline_sweeps([tmp_path])
    raw = _sweep_csv(tmp_path / "s")
    raw.drop(columns=["deadline_misses"]).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    with pytest.raises(ValueError, match=r"lacks column.*deadline_misses"):
        read_deadline_sweeps([tmp_path / "s"])
    raw.drop(columns=["accelerator.digital_platform"]).to_csv(
        tmp_path / "s" / "sweep.csv", index=False
    )
    with pytest.raises(ValueError, match=r"lacks column accelerator\.digital_platform"):
        read_deadline_sweeps([tmp_path / "s"])


def test_folders_go_to_the_section_of_the_field_they_sweep(tmp_path):
    _sweep_csv(tmp_path / "periods")
    faults = []  # a stuck-at, spread or ADC sweep feeds the faults section
    for field in ("accelerator.stuck_on_rate", "accelerator.d2d", "accelerator.adc_bits"):
        faults.append(tmp_path / field)
        faults[-1].mkdir()
        pd.DataFrame({"seed": [0], field: [0.0]}).to_csv(faults[-1] / "sweep.csv")
    assert sections_of([tmp_path / "periods", *faults]) == {
        "deadlines": [str(tmp_path / "periods")],
        "faults": [str(f) for f in faults],
    }
    neither = tmp_path / "neither"
    neither.mkdir()
    pd.DataFrame({"seed": [0], "accelerator.tile_rows": [64]}).to_csv(neither / "sweep.csv")
    with pytest.raises(ValueError, match=r"^--sweep: .*neither sweeps none of"):
        sections_of([neither])
    both = pd.read_csv(tmp_path / "periods" / "sweep.csv").assign(
        **{"accelerator.stuck_on_rate": 0.0}
    )
    both.to_csv(neither / "sweep.csv", index=False)
    with pytest.raises(ValueError, match="sweeps more than one of"):
        sections_of([neither])


def test_report_gets_the_section_from_a_decision_period_sweep(tmp_path, report_with_sweep):
    _sweep_csv(tmp_path / "s")
    plain, with_, out = report_with_sweep(tmp_path / "s")
    assert "deadlines_sweep" not in plain
    assert "faults_sweep" not in with_  # a decision-period sweep feeds its own section only
    part = with_.split('<h2 id="deadlines_sweep"')[1]
    assert "data:image/png;base64," in part and "mcu_fp32: L = " in part
    written = pd.read_csv(out / "deadlines_sweep.csv")
    assert list(written.columns) == list(DEADLINES_COLUMNS) and len(written) == 12
    assert (out / "figures" / "deadlines_sweep.svg").is_file()


@pytest.mark.integration
def test_cli_with_a_folder_of_neither_kind_exits_2_in_one_line(tmp_path):
    pd.DataFrame({"seed": [0], "accelerator.tile_rows": [64]}).to_csv(tmp_path / "sweep.csv")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-m", "reports.build", "--out", str(tmp_path / "r"), "--quiet",
         "--sweep", str(tmp_path)],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "--sweep" in done.stderr
    assert "vehicle.decision_period_s" in done.stderr and "Traceback" not in done.stderr
