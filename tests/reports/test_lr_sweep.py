"""reports.lr_sweep: Table 9 from a table9-lr sweep folder (trained, then flown on the chip)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

import reports.build as rb
from accel.stats import mean_difference_p
from reports.lr_sweep import (
    LR_SWEEP_COLUMNS,
    NO_SWEEP,
    lr_sweep_table,
    read_lr_sweeps,
    separation_note,
)
from reports.paper import TABLE9
from reports.sweeps import sections_of
from tests.reports.conftest import headings

RATES = (0.001, 0.01, 0.1)


def _sweep_csv(folder, seeds=3, episodes=4, seed=0) -> pd.DataFrame:
    """A sweep.csv as cosim.sweep writes it for table9-lr, random outcomes."""
    rng = np.random.default_rng(seed)
    rows = []
    for dynamic in ("table7", "none"):  # not in the paper's order: the table sorts
        for lr in RATES:
            for s in range(seeds):
                wins = int(rng.integers(0, episodes + 1))
                converged = rng.random() < 0.6
                rows.append({
                    "point": len(rows), "id": f"p{len(rows)}", "seed": s,
                    "world.dynamic": dynamic, "train.lr": lr, "status": "ok",
                    "episodes_flown": episodes, "success_rate": wins / episodes,
                    "train_mdqn_success": float(rng.integers(0, 4)) / 3,
                    "train_greedy_success": float(rng.integers(0, 4)) / 3,
                    "train_convergence_episode": float(rng.integers(5, 40)) if converged
                    else np.nan,
                    "train_episodes": 40,
                    "inference_energy_per_step_j": 3.1e-8 * (1 + 0.01 * rng.normal()),
                    "inference_energy_j": episodes * 30 * 3.1e-8 * (1 + 0.1 * rng.normal()),
                })  # fmt: skip
    frame = pd.DataFrame(rows)
    folder.mkdir(parents=True, exist_ok=True)
    frame.to_csv(folder / "sweep.csv", index=False)
    return frame


def test_rows_are_the_means_and_t_intervals_over_seeds(tmp_path, t_interval):
    raw = _sweep_csv(tmp_path / "s")
    table = lr_sweep_table(read_lr_sweeps([tmp_path / "s"]))
    frame = table.frame.set_index("setting")
    assert list(frame.index) == [row["setting"] for row in TABLE9.rows]
    assert list(table.frame.columns) == [
        "setting", "paper_label", *LR_SWEEP_COLUMNS, *TABLE9.columns, "note"
    ]  # fmt: skip
    for row in TABLE9.rows:
        env, lr = row["setting"].split("/lr=")
        part = raw[(raw["world.dynamic"] == {"static": "none"}.get(env, "table7"))
                   & np.isclose(raw["train.lr"], float(lr))]  # fmt: skip
        ours = frame.loc[row["setting"]]
        for column, values in (
            ("ours_success_rate_pct", 100 * part["success_rate"]),
            ("ours_exsitu_success_rate_pct", 100 * part["train_mdqn_success"]),
            ("ours_greedy_success_rate_pct", 100 * part["train_greedy_success"]),
            ("ours_convergence_episodes", part["train_convergence_episode"]),
            ("ours_inference_energy_per_step_uj_modelled",
             1e6 * part["inference_energy_per_step_j"]),
            ("ours_inference_energy_per_episode_uj_modelled",
             1e6 * part["inference_energy_j"] / part["episodes_flown"]),
        ):  # fmt: skip
            mean, half, _ = t_interval(values.to_numpy(float))
            assert ours[column] == pytest.approx(mean, nan_ok=True)
            assert ours[f"{column}_ci95"] == pytest.approx(half, nan_ok=True, abs=1e-12)
        assert ours["ours_seeds"] == 3
        assert ours["ours_converged_seeds"] == part["train_convergence_episode"].notna().sum()
        # the paper's values sit beside ours, unchanged
        for column in TABLE9.columns:
            assert ours[column] == row[column]
    assert table.available
    assert "3 seed(s) per row, 40 training episodes and 4 flown episodes per seed" in " ".join(
        table.notes
    )


def test_no_sweep_says_so_in_one_line(tmp_path):
    table = lr_sweep_table(None)
    assert not table.available
    assert set(table.frame["note"]) == {NO_SWEEP}
    assert "\n" not in NO_SWEEP and table.notes == ()
    # and on the page: the table's heading, then that one line
    empty = tmp_path / "empty"
    empty.mkdir()
    rb.build(tmp_path / "out", rb.Sizes(1, 1, 1, True, 60.0), from_dir=empty, only=["table9"])
    html = (tmp_path / "out" / "report.html").read_text(encoding="utf-8")
    assert "table9_lr_sweep" in headings(html)
    shown = NO_SWEEP[len(rb.NOT_AVAILABLE) :]
    assert html.count(f"Not available from our runs: {shown}") == 1
    assert pd.read_csv(tmp_path / "out" / "table9_lr_sweep.csv")["note"].eq(NO_SWEEP).all()


def test_the_build_reads_the_folder_into_table9(tmp_path):
    _sweep_csv(tmp_path / "s")
    assert sections_of([tmp_path / "s"]) == {"lr": [str(tmp_path / "s")]}
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "out"
    tables = rb.build(
        out, rb.Sizes(1, 1, 1, True, 60.0), from_dir=empty, only=["table9"],
        sweeps=[tmp_path / "s"],
    )  # fmt: skip
    swept = next(t for t in tables if t.slug == "table9_lr_sweep")
    assert swept.available
    csv = pd.read_csv(out / "table9_lr_sweep.csv")
    assert csv["ours_success_rate_pct"].notna().all()
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "ours trained, then flown on the chip" in html
    assert (out / "figures" / "table9_lr_sweep_bars.png").is_file()


def test_failed_points_are_counted_not_averaged(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    first = raw.index[(raw["world.dynamic"] == "none") & (raw["train.lr"] == 0.01)][0]
    raw.loc[first, ["status", "success_rate"]] = ["failed", 1.0]
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    frame = lr_sweep_table(read_lr_sweeps([tmp_path / "s"])).frame.set_index("setting")
    row = frame.loc["static/lr=0.01"]
    assert (row["ours_seeds"], row["ours_points_not_ok"]) == (2, 1)
    kept = raw[(raw["world.dynamic"] == "none") & (raw["train.lr"] == 0.01)].drop(first)
    assert row["ours_success_rate_pct"] == pytest.approx(100 * kept["success_rate"].mean())
    assert "1 point(s) failed" in row["note"]


def test_a_row_without_points_and_a_rate_the_paper_lacks(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    raw = raw[raw["train.lr"] != 0.1]
    extra = raw[raw["train.lr"] == 0.01].assign(**{"train.lr": 0.003})
    pd.concat([raw, extra]).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    frame = lr_sweep_table(read_lr_sweeps([tmp_path / "s"])).frame.set_index("setting")
    assert frame.loc["static/lr=0.1", "note"].startswith(rb.NOT_AVAILABLE)
    assert math.isnan(frame.loc["static/lr=0.1", "ours_success_rate_pct"])
    assert frame.loc["static/lr=0.1", "paper_success_rate_pct"] == TABLE9.value(
        "static/lr=0.1", "paper_success_rate_pct"
    )
    assert math.isnan(frame.loc["static/lr=0.003", "paper_success_rate_pct"])
    assert frame.loc["static/lr=0.003", "ours_seeds"] == 3


def test_an_older_sweep_without_training_figures_still_reads(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    raw.drop(columns=["train_episodes", "train_mdqn_success"]).to_csv(
        tmp_path / "s" / "sweep.csv", index=False
    )
    table = lr_sweep_table(read_lr_sweeps([tmp_path / "s"]))
    assert table.frame["ours_exsitu_success_rate_pct"].isna().all()
    assert "training episodes not recorded" in " ".join(table.notes)


def test_an_unknown_map_or_a_missing_column_is_one_line(tmp_path):
    raw = _sweep_csv(tmp_path / "s")
    raw.loc[0, "world.dynamic"] = "crossing"
    raw.to_csv(tmp_path / "s" / "sweep.csv", index=False)
    with pytest.raises(ValueError, match=r"^--sweep: world.dynamic: .*got crossing$"):
        read_lr_sweeps([tmp_path / "s"])
    raw.drop(columns=["success_rate"]).to_csv(tmp_path / "s" / "sweep.csv", index=False)
    with pytest.raises(ValueError, match=r"^--sweep: .* lacks column\(s\) success_rate$"):
        read_lr_sweeps([tmp_path / "s"])


def _finished(**rates):
    """Finished rows (setting, success_rate) of the static map: one per seed's success."""
    rows = [
        {"setting": f"static/lr={lr.replace('_', '.')}", "success_rate": v}
        for lr, values in rates.items()
        for v in values
    ]
    return pd.DataFrame(rows)


def test_separation_note_is_the_permutation_test_of_the_best_and_worst_rate():
    """Five seeds all at 1 against five all at 0 differ (p = 2/252, where the t interval has
    width 0), the note names the rates and p; overlapping seeds do not differ; a map without
    two rates says so."""
    apart = _finished(**{"0_001": [1.0] * 5, "0_01": [0.6, 1.0, 0.0, 1.0, 0.3], "0_1": [0.0] * 5})
    note = separation_note(apart)
    assert "static: lr=0.001 (best) against lr=0.01: " in note
    assert "lr=0.1: better (p = 0.0079, 5 and 5 seeds)" in note
    p_mid = mean_difference_p([1.0] * 5, [0.6, 1.0, 0.0, 1.0, 0.3])
    outcome = "better" if p_mid < 0.05 else "no difference resolved"
    assert f"lr=0.01: {outcome} (p = {p_mid:.2g}, 5 and 5 seeds)" in note
    assert "dynamic: fewer than two rates flown" in note
    close = _finished(**{"0_001": [1.0, 0.0, 1.0, 0.0], "0_1": [0.0, 1.0, 0.0, 0.0]})
    expected = mean_difference_p([1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0])
    assert expected >= 0.05
    assert f"lr=0.1: no difference resolved (p = {expected:.2g}, 4 and 4 seeds)" in (
        separation_note(close)
    )


def test_separation_needs_seeds_enough_for_the_test_to_resolve_anything():
    """Three seeds against three cannot reach p < 0.05 even fully apart (2/20 = 0.1): too
    few seeds to tell, however far apart; four against four can (2/70)."""
    three = _finished(**{"0_01": [1.0] * 3, "0_1": [0.0] * 3})
    assert "lr=0.1: too few seeds to tell (3 and 3 seeds)" in separation_note(three)
    one = _finished(**{"0_01": [1.0] * 40, "0_1": [0.0]})  # a single seed is no sample
    assert "lr=0.1: too few seeds to tell (40 and 1 seeds)" in separation_note(one)
    four = _finished(**{"0_01": [1.0] * 4, "0_1": [0.0] * 4})
    assert "static: lr=0.01 (best) against lr=0.1: better (p = 0.029" in separation_note(four)


def test_energy_note_states_the_spread_measured_in_the_rows(tmp_path):
    """The energy note's spread across α is max − min of the rows' mean energy per step,
    in pJ, per map: computed here from the table itself."""
    from reports.tables import LR_ENERGY_NOTE, lr_energy_note

    _sweep_csv(tmp_path / "s", seeds=3)
    table = lr_sweep_table(read_lr_sweeps([tmp_path / "s"]))
    frame = table.frame.set_index("setting")
    column = "ours_inference_energy_per_step_uj_modelled"
    note = next(n for n in table.notes if n.startswith(LR_ENERGY_NOTE))
    for env in ("static", "dynamic"):
        mine = frame.loc[[k for k in frame.index if k.startswith(f"{env}/")], column].dropna()
        assert f"{env} {1e6 * (mine.max() - mine.min()):.3g} pJ over {len(mine)} rates" in note
    assert "picojoules" not in LR_ENERGY_NOTE
    one = {"static/lr=0.01": {column: 0.031}}
    assert lr_energy_note(one) == LR_ENERGY_NOTE  # one rate: no spread to state


def test_success_rate_error_bars_stop_at_the_rate_s_bounds_and_others_do_not():
    from reports.figures import error_bars

    mean, half = np.array([100.0, 33.3, 0.0]), np.array([0.0, 58.5, np.nan])
    lower, upper = error_bars(mean, half, (0.0, 100.0))
    assert lower.tolist() == [0.0, 33.3, 0.0] and upper == pytest.approx([0.0, 58.5, 0.0])
    assert (mean - lower >= 0).all() and (mean + upper <= 100).all()
    lower, upper = error_bars([-1.0, 150.0], [5.0, 5.0])
    assert lower.tolist() == upper.tolist() == [5.0, 5.0]  # unbounded quantity: symmetric
    assert error_bars(mean, None, (0.0, 100.0)) is None
