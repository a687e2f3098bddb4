"""report.html's presentation: units on every header, ours ± CI beside the paper, figures."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from memcosim.outputs import write_csv, write_json
from reports import build as rb
from reports.html import render
from reports.paper import TABLE6
from reports.present import VIEWS, fmt, fmt_ci, human_header, view_html
from reports.tables import (
    ABLATION_COLUMNS,
    FLIGHT_COLUMNS,
    LR_COLUMNS,
    PERCEPTION_COLUMNS,
    Outcome,
    assemble,
    flight_table,
)

OURS = {
    "table3_perception": PERCEPTION_COLUMNS,
    "table4_ablation": ABLATION_COLUMNS,
    "table6_static": FLIGHT_COLUMNS,
    "table8_dynamic": FLIGHT_COLUMNS,
    "table9_learning_rate": LR_COLUMNS,
}


@pytest.mark.parametrize("slug", sorted(OURS))
def test_every_ours_column_has_a_header_with_a_unit(slug):
    shown = {q.ours: q for q in (*VIEWS[slug].main, *VIEWS[slug].extra)}
    for name in OURS[slug]:
        if name.endswith("_ci95"):
            continue
        assert name in shown, name
        assert re.search(r"\[[^\]]+\]", shown[name].header), shown[name].header


def _frame() -> pd.DataFrame:
    ours = {
        "m_dqn": {c: 1.0 for c in FLIGHT_COLUMNS}
        | {"ours_success_rate_pct": 62.8333, "ours_success_rate_pct_ci95": 1.6813}
    }
    return assemble(TABLE6, ours, FLIGHT_COLUMNS, {"icvtlbo": "not available: literature"})


def test_the_view_sets_ours_with_its_ci_beside_the_paper():
    html = view_html("table6_static", _frame())
    assert "62.8 ± 1.7" in html
    header = re.findall(r'<th class="(ours|paper)">', html.split("</thead>")[0])
    main = VIEWS["table6_static"].main
    assert header[: 2 * len(main)] == ["ours", "paper"] * len(main)
    assert "Success rate [%]" in html and "Energy per step [µJ], modelled" in html
    assert "N = " in html and "not available: literature" in html  # footnote
    assert "ours_" not in html  # no raw column names in the view


def test_numbers_are_formatted_for_people():
    assert fmt(float("nan")) == "—" and fmt(62.0) == "62" and fmt(7.12e-9) == "7.12×10⁻⁹"
    assert fmt_ci(0.0071169, 0.0000012) == "0.0071169 ± 0.0000012"
    assert fmt_ci(4.4e-9, 2.1e-10) == "(4.40 ± 0.21)×10⁻⁹"
    assert human_header("ours_total_energy_per_episode_j_modelled") == (
        "ours total energy per episode [J], modelled"
    )


def _fake_flight(folder: Path, mode: str, seed: int) -> Outcome:
    folder.mkdir(parents=True)
    n = 20
    t = np.arange(1, n + 1, dtype=float)
    steps = pd.DataFrame(
        {
            "episode": 0, "step": range(n), "t_s": t,
            "setpoint_n_m": t, "setpoint_e_m": 1.0, "setpoint_d_m": -2.5,
            "flown_n_m": t - 0.1, "flown_e_m": 1.05, "flown_d_m": -2.5,
            "tracking_error_m": 0.1, "inference_energy_j": 5e-9, "inference_latency_s": 3e-7,
            "digital_inference_energy_j": 7e-8, "digital_inference_latency_s": 6e-6,
        }
    )  # fmt: skip
    write_csv(folder / "steps.csv", steps)
    episodes = pd.DataFrame(
        {
            "episode": [0], "success": [True], "steps": [n], "inference_energy_j": [n * 5e-9],
            "total_energy_j": [1e4 + seed], "host_inference_time_s": [1e-3],
        }
    )  # fmt: skip
    write_csv(folder / "episodes.csv", episodes)
    ledger = pd.DataFrame(
        {
            "hardware": ["memristive"] * 3 + ["digital_baseline"] * 3,
            "platform": ["", "", "", "npu_int8", "npu_int8", "npu_int8"],
            "component": ["dac", "adc", "digital", "compute", "weights", "total"],
            "energy_per_inference_j": [2e-9 + 1e-10 * seed, 1e-9, 2e-9, 6e-9, 6e-8, 6.6e-8],
        }
    )
    write_csv(folder / "ledger.csv", ledger)
    write_json(
        folder / "summary.json",
        {"accelerator": mode, "seed": seed, "programming_energy_j": 1e-6, "baseline": {}},
    )
    return Outcome(folder.name, folder)


def test_flight_figures_are_embedded_and_written(tmp_path):
    runs = {
        mode: [_fake_flight(tmp_path / "work" / f"static_{mode}_chip{k}", mode, k) for k in (0, 1)]
        for mode in ("memristive", "digital")
    }
    table = flight_table(TABLE6, runs)
    outcomes = {o.name: o for rs in runs.values() for o in rs}
    outcomes["ablation"] = Outcome("ablation", tmp_path / "none", "absent")
    figures, missing = rb.make_figures([table], outcomes, tmp_path / "out")
    names = {f.name for f in figures["table6_static"]}
    assert names == {"table6_static_bars", "table6_static_energy", "table6_static_flight"}
    for name in names:
        for ext in ("png", "svg"):
            assert (tmp_path / "out" / "figures" / f"{name}.{ext}").stat().st_size > 0
    context = {"seed": 0, "quick": True, "host": "h", "built": "b", "elapsed_s": 1.0}
    html = render([table], pd.DataFrame(), pd.DataFrame(), context, (), figures, missing)
    assert html.count("data:image/png;base64,") == 3
    text = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", html)
    assert not re.search(r"\bnan\b", text, re.IGNORECASE)
    assert "http://" not in text and "https://" not in text


def test_missing_training_history_is_said(tmp_path):
    from reports.tables import ablation_table

    absent = Outcome("ablation", tmp_path / "none", "absent")
    _, missing = rb.make_figures([ablation_table(absent)], {"ablation": absent}, tmp_path)
    assert any("learning curves" in m for m in missing["table4_ablation"])


def test_only_and_from_rerender_one_table(tmp_path):
    work = tmp_path / "old" / "work"
    for mode in ("memristive", "digital"):
        for k in (0, 1):
            _fake_flight(work / f"static_{mode}_chip{k}", mode, k)
    out = tmp_path / "new"
    tables = rb.build(out, rb.QUICK, only=["table6"], from_dir=tmp_path / "old")
    assert [t.slug for t in tables] == ["table6_static"]
    assert (out / "table6_static.csv").is_file() and not (out / "table4_ablation.csv").exists()
    assert (out / "figures" / "table6_static_flight.svg").is_file()
    import json

    build = json.loads((out / "build.json").read_text())
    assert build["only"] == ["table6"] and build["git_commit"]
    with pytest.raises(ValueError, match="--only"):
        rb.build(out, rb.QUICK, only=["table5"], from_dir=tmp_path / "old")


def test_learning_curves_are_drawn_from_the_training_history(tmp_path):
    from reports import figures as fg

    folder = tmp_path / "ablation"
    folder.mkdir()
    rows = [
        {"design": d, "seed": s, "episode": e, "greedy_success": (e / 4 if e % 2 == 0 else None)}
        for d in ("sparse", "improved_apf")
        for s in (0, 1)
        for e in range(1, 5)
    ]
    write_csv(folder / "episodes.csv", pd.DataFrame(rows))
    figure = fg.learning("table4_ablation", Outcome("ablation", folder), tmp_path / "out")
    assert figure is not None and figure.name == "table4_ablation_learning"
    assert (tmp_path / "out" / "figures" / "table4_ablation_learning.png").stat().st_size > 0
    write_csv(folder / "episodes.csv", pd.DataFrame(rows).assign(greedy_success=None))
    assert fg.learning("table4_ablation", Outcome("ablation", folder), None) is None


def test_moving_obstacles_are_read_in_metres_for_the_flight_figure(tmp_path):
    from reports import figures as fg

    folder = tmp_path / "dynamic_memristive_chip0"
    outcome = _fake_flight(folder, "memristive", 0)
    assert fg._movers(folder, 0) is None  # a run without movers.csv
    rows = [{"episode": e, "t": t, "mover": m, "x": 3 + t, "y": 10 * m}
            for e in (0, 1) for t in range(21) for m in (0, 1)]  # fmt: skip
    write_csv(folder / "movers.csv", pd.DataFrame(rows))
    write_json(folder / "summary.json", {"scenario_config": {"vehicle": {"cell_size_m": 2.0}}})
    movers = fg._movers(folder, 0)
    assert len(movers) == 42 and set(movers["episode"]) == {0}
    assert (movers["east_m"] == (movers["x"] + 0.5) * 2.0).all()
    assert set(movers["north_m"]) == {1.0, 21.0}
    figure = fg.flight("table8_dynamic", {"memristive": [outcome]}, tmp_path / "out")
    assert figure is not None and "moving obstacles" in figure.caption
