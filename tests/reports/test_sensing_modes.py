"""reports.sensing_modes: the per-sensing-mode training section from a sweep folder."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from reports.sensing_modes import (
    PRESET_NOTES,
    SENSING_COLUMNS,
    overlap_note,
    read_sensing_sweeps,
    section_notes,
    sensing_figure,
    sensing_frame,
)
from reports.sweeps import sections_of


def _sweep_csv(folder, seeds=3, episodes=3, seed=0) -> pd.DataFrame:
    """A sweep.csv as cosim.sweep writes it for the sensing-modes sweep, random outcomes."""
    rng = np.random.default_rng(seed)
    rows = []
    for mode in ("multi", "single", "dual"):  # not in sensor order: the frame sorts
        for s in range(seeds):
            wins = int(rng.integers(0, episodes + 1))
            rows.append({
                "seed": s, "world.sensing": mode, "status": "ok", "episodes_flown": episodes,
                "success_rate": wins / episodes,
                "mean_path_m_success": 60.0 + rng.normal() if wins else np.nan,
                "inference_energy_per_step_j": 3.1e-8 * (1 + 0.01 * rng.normal()),
                "train_greedy_success": float(rng.integers(0, 2)),
                "collisions": int(rng.integers(0, 3)),
            })  # fmt: skip
    frame = pd.DataFrame(rows)
    folder.mkdir(parents=True, exist_ok=True)
    frame.to_csv(folder / "sweep.csv", index=False)
    return frame


def test_rates_and_intervals_equal_an_independent_computation(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    frame = sensing_frame(read_sensing_sweeps([tmp_path / "s"]))
    assert list(frame["sensing"]) == ["single", "dual", "multi"]
    assert list(frame.columns) == list(SENSING_COLUMNS)
    for _, row in frame.iterrows():
        part = raw[raw["world.sensing"] == row["sensing"]]
        x = part["success_rate"].to_numpy()
        t = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
        assert row["success_rate"] == pytest.approx(x.mean())
        assert row["success_rate_ci95"] == pytest.approx(t, abs=1e-12)
        k, n = int(np.rint((x * 3).sum())), 3 * len(x)
        assert (row["successes"], row["episodes"]) == (k, n)
        lo = stats.beta.ppf(0.025, k, n - k + 1) if k else 0.0
        hi = stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
        assert (row["episodes_lo95"], row["episodes_hi95"]) == pytest.approx((lo, hi))
        paths = part["mean_path_m_success"].dropna()
        assert row["path_m_success_n"] == len(paths)
        assert row["inference_energy_per_step_uj"] == pytest.approx(
            1e6 * part["inference_energy_per_step_j"].mean()
        )
        assert row["collisions_per_episode"] == pytest.approx(part["collisions"].mean() / 3)


def test_failed_points_are_counted_not_averaged(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    raw.loc[0, ["status", "success_rate"]] = ["error", 1.0]
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    row = sensing_frame(read_sensing_sweeps([tmp_path / "s"])).set_index("sensing").loc["multi"]
    assert (row["points"], row["points_not_ok"], row["success_rate_n"]) == (3, 1, 2)
    assert row["episodes"] == 6


def test_the_same_point_in_two_folders_counts_once(tmp_path):
    _sweep_csv(tmp_path / "a")
    _sweep_csv(tmp_path / "b")
    assert (
        sensing_frame(read_sensing_sweeps([tmp_path / "a", tmp_path / "b"]))["points"] == 3
    ).all()


def test_unknown_mode_or_missing_column_is_one_line(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    raw.assign(**{"world.sensing": "sonar"}).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    with pytest.raises(ValueError, match=r"^--sweep: world.sensing: unknown mode\(s\) sonar$"):
        read_sensing_sweeps([tmp_path / "s"])
    raw.drop(columns="train_greedy_success").to_csv(tmp_path / "s" / "sweep.csv", index=False)
    with pytest.raises(ValueError, match=r"lacks column.*train_greedy_success"):
        read_sensing_sweeps([tmp_path / "s"])


def test_folder_goes_to_the_sensing_section_and_the_report_shows_it(tmp_path, report_with_sweep):
    _sweep_csv(tmp_path / "s")
    assert sections_of([tmp_path / "s"]) == {"sensing": [str(tmp_path / "s")]}
    plain, html, out = report_with_sweep(tmp_path / "s")
    assert "sensing_sweep" not in plain
    assert "data:image/png;base64," in html.split('<h2 id="sensing_sweep"')[1]
    written = pd.read_csv(out / "sensing_sweep.csv")
    assert list(written["sensing"]) == ["single", "dual", "multi"]
    assert (out / "figures" / "sensing_sweep.svg").is_file()


def test_figure_has_one_bar_pair_per_mode(tmp_path):
    _sweep_csv(tmp_path / "s")
    frame = sensing_frame(read_sensing_sweeps([tmp_path / "s"]))
    figure = sensing_figure(frame, tmp_path)
    assert (tmp_path / "figures" / "sensing_sweep.png").stat().st_size > 0
    assert "N seeds" in figure.caption


def _rows(*intervals):
    return pd.DataFrame(
        [{"sensing": m, "episodes_lo95": lo, "episodes_hi95": hi}
         for m, (lo, hi) in zip(("single", "dual", "multi"), intervals, strict=False)]
    )  # fmt: skip


def test_overlap_note_follows_the_intervals():
    assert "all overlap" in overlap_note(_rows((0.5, 1.0), (0.3, 0.9), (0.6, 1.0)))
    assert overlap_note(_rows((0.7, 1.0), (0.0, 0.4))).startswith("single's pooled")
    assert "Fewer than two" in overlap_note(_rows((0.5, 1.0)))


def test_a_finished_rerun_in_a_later_folder_replaces_an_unfinished_point(tmp_path):
    first = _sweep_csv(tmp_path / "a")
    first.loc[0, "status"] = "missing"
    first.to_csv(tmp_path / "a" / "sweep.csv", index=False)
    _sweep_csv(tmp_path / "b")
    table = read_sensing_sweeps([tmp_path / "a", tmp_path / "b"])
    assert len(table) == 9 and (table["status"] == "ok").all()


def test_each_preset_has_its_own_rows_and_a_folder_without_the_column_flew_table1(tmp_path):
    _sweep_csv(tmp_path / "old")  # written before sweep.csv had a sensor_preset column
    realistic = _sweep_csv(tmp_path / "new", seed=1)
    realistic["sensor_preset"] = "realistic"
    realistic.to_csv(tmp_path / "new" / "sweep.csv", index=False)
    frame = sensing_frame(read_sensing_sweeps([tmp_path / "old", tmp_path / "new"]))
    assert list(zip(frame["sensor_preset"], frame["sensing"], strict=True)) == [
        (p, m) for p in ("realistic", "table1") for m in ("single", "dual", "multi")
    ]
    assert (frame["points"] == 3).all()
    row = frame.set_index(["sensor_preset", "sensing"]).loc[("realistic", "dual")]
    expected = realistic[realistic["world.sensing"] == "dual"]["success_rate"].mean()
    assert row["success_rate"] == pytest.approx(expected)
    notes = section_notes(frame)
    # realistic rows without a receiver column flew (and trained with) the consumer receiver
    assert sum(n.startswith(("realistic (consumer GNSS): ", "table1: ")) for n in notes) == 2
    # a policy trained on one preset and flown on the other is its own row, and labelled so
    realistic["policy_sensor_preset"] = "table1"
    realistic.to_csv(tmp_path / "new" / "sweep.csv", index=False)
    gap = sensing_frame(read_sensing_sweeps([tmp_path / "new"]))
    assert set(zip(gap["sensor_preset"], gap["policy_sensor_preset"], strict=True)) == {
        ("realistic", "table1")
    }
    assert any(
        n.startswith("realistic (consumer GNSS) (policies trained on table1): ")
        for n in section_notes(gap)
    )


def test_each_gnss_receiver_has_its_own_rows_from_the_swept_field_or_the_column(tmp_path):
    """A sensing-modes-pose folder sweeps sensors.gnss: its receivers are kept apart (from the
    swept field where the gnss columns are absent, from the columns where present), each
    receiver's rows are its points alone, and each receiver present has its note."""
    consumer = _sweep_csv(tmp_path / "s", seed=2)
    rtk = _sweep_csv(tmp_path / "t", seed=3)
    for frame, receiver in ((consumer, "consumer"), (rtk, "rtk")):
        frame["sensor_preset"] = "realistic"
        frame["sensors.gnss"] = receiver
    both = pd.concat([consumer, rtk], ignore_index=True)
    both.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    frame = sensing_frame(read_sensing_sweeps([tmp_path / "s"]))
    assert list(zip(frame["gnss"], frame["policy_gnss"], frame["sensing"], strict=True)) == [
        (g, g, m) for g in ("consumer", "rtk") for m in ("single", "dual", "multi")
    ]
    row = frame.set_index(["gnss", "sensing"]).loc[("rtk", "multi")]
    expected = rtk[rtk["world.sensing"] == "multi"]["success_rate"].mean()
    assert row["success_rate"] == pytest.approx(expected)
    notes = section_notes(frame)
    assert {n.split(":")[0] for n in notes if n.startswith("GNSS ")} == {
        "GNSS consumer",
        "GNSS rtk",
    }
    # the recorded columns win over the swept field: a policy trained with the other receiver
    both["gnss"], both["policy_gnss"] = both["sensors.gnss"], "consumer"
    both.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    gap = sensing_frame(read_sensing_sweeps([tmp_path / "s"]))
    assert ("rtk", "consumer") in set(zip(gap["gnss"], gap["policy_gnss"], strict=True))
    label = "realistic (rtk GNSS) (policies trained on realistic (consumer GNSS)): "
    assert any(n.startswith(label) for n in section_notes(gap))
    both["gnss"] = "survey"
    both.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    with pytest.raises(ValueError, match=r"^--sweep: gnss: unknown receiver\(s\) survey$"):
        read_sensing_sweeps([tmp_path / "s"])


def test_degraded_flights_have_their_own_rows_and_clean_ones_keep_theirs(tmp_path):
    """A folder of flights under degradations (sweep.csv's degradations column) gives its own
    rows beside the clean folder's, labelled, with the note on what degraded rows show; a
    folder without the column flew clean."""
    _sweep_csv(tmp_path / "clean")  # written before sweep.csv had a degradations column
    degraded = _sweep_csv(tmp_path / "degraded", seed=4)
    degraded["degradations"] = "gps_drift 20-300 (0.05); vision_occlusion 10-40"
    degraded.to_csv(tmp_path / "degraded" / "sweep.csv", index=False)
    frame = sensing_frame(read_sensing_sweeps([tmp_path / "clean", tmp_path / "degraded"]))
    assert list(zip(frame["degradations"], frame["sensing"], strict=True)) == [
        (d, m) for d in ("", degraded.loc[0, "degradations"]) for m in ("single", "dual", "multi")
    ]
    row = frame.set_index(["degradations", "sensing"]).loc[
        (degraded.loc[0, "degradations"], "dual")
    ]
    expected = degraded[degraded["world.sensing"] == "dual"]["success_rate"].mean()
    assert row["success_rate"] == pytest.approx(expected)
    notes = section_notes(frame)
    assert any(n.startswith("Degraded rows fly the clean-trained policies") for n in notes)
    assert any(n.startswith("table1, degraded: gps_drift 20-300 (0.05); ") for n in notes)
    assert not any(n.startswith("Degraded rows") for n in section_notes(frame[:3]))


def test_every_sensor_preset_has_a_note_and_an_unknown_one_is_one_line(tmp_path):
    from nav.sensors import SENSOR_PRESETS

    assert set(PRESET_NOTES) == set(SENSOR_PRESETS)
    raw = _sweep_csv(tmp_path / "s")
    raw["sensor_preset"] = "paper"
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    with pytest.raises(ValueError, match=r"^--sweep: sensor_preset: unknown preset\(s\) paper$"):
        read_sensing_sweeps([tmp_path / "s"])
