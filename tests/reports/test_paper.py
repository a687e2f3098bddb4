"""reports.paper: the transcribed tables are well formed and agree with the paper's prose."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from reports.paper import TABLE3, TABLE4, TABLE6, TABLE8, TABLE9, TABLES, PaperTable

# The paper's text is not shipped with memcosim: by default, the workplace's copy beside the
# checkout (where .ci/run looks too); MEMCOSIM_PAPER_TEXT names another.
_BESIDE = Path(__file__).resolve().parents[2].parent / "shared" / "reference" / "mf-mrl-paper.txt"
PAPER_TEXT = Path(os.environ.get("MEMCOSIM_PAPER_TEXT", _BESIDE))


def test_every_table_is_numbered_keyed_and_paper_prefixed():
    assert sorted(TABLES) == [3, 4, 6, 8, 9]
    for number, table in TABLES.items():
        assert table.number == number
        frame = table.frame()
        assert list(frame.columns) == [table.key, "paper_label", *table.columns]
        assert all(c.startswith("paper_") for c in frame.columns[1:])
        assert frame[table.key].is_unique
        assert frame.notna().all().all()


def test_row_counts_match_the_paper():
    assert [len(t.rows) for t in (TABLE3, TABLE4, TABLE6, TABLE8, TABLE9)] == [3, 4, 3, 3, 6]


# The paper's prose states comparisons that its tables must reproduce: an independent check
# of the transcription (a mistyped value moves these ratios).
def test_table3_against_the_prose():
    gain = TABLE3.value("multi", "paper_iou_mean") / TABLE3.value("single", "paper_iou_mean")
    assert 100 * (gain - 1) == pytest.approx(7.6, abs=0.05)  # "outperforming ... by 7.6%"
    assert TABLE3.value("multi", "paper_iou_mean") == 0.9782  # "average IoU of 0.9782"


def test_table4_against_the_prose():
    assert TABLE4.value("improved_apf", "paper_path_length_cells") == 30.31
    assert TABLE4.value("sparse", "paper_convergence_episodes") == 800.0
    assert TABLE4.value("improved_apf", "paper_convergence_episodes") == 200.0


def test_table6_against_the_prose():
    energy = 1 - TABLE6.value("m_dqn", "paper_per_step_energy_uj") / TABLE6.value(
        "traditional_dqn", "paper_per_step_energy_uj"
    )
    assert 100 * energy == pytest.approx(91.1, abs=0.05)  # "a 91.1% reduction"
    speed = TABLE6.value("traditional_dqn", "paper_realtime_ms") / TABLE6.value(
        "m_dqn", "paper_realtime_ms"
    )
    assert speed == pytest.approx(3.7, abs=0.05)  # "a 3.7x improvement"


def test_table8_against_the_prose():
    path = 1 - TABLE8.value("m_dqn", "paper_path_length_cells") / TABLE8.value(
        "traditional_dqn", "paper_path_length_cells"
    )
    energy = 1 - TABLE8.value("m_dqn", "paper_energy_per_episode_uj") / TABLE8.value(
        "traditional_dqn", "paper_energy_per_episode_uj"
    )
    assert 100 * path == pytest.approx(15.0, abs=0.05)  # "a 15.0% reduction"
    # "a 15.7% reduction": the table's 76.0 and 90.1 are themselves rounded (±0.05 µJ each,
    # ±0.06 points on the ratio), so allow 0.1 points; the table gives 15.65
    assert 100 * energy == pytest.approx(15.7, abs=0.1)


def test_table9_against_the_prose():
    assert TABLE9.value("static/lr=0.1", "paper_average_energy_uj") == 20.480
    assert TABLE9.value("static/lr=0.001", "paper_success_rate_pct") == 88.0
    assert [row["setting"] for row in TABLE9.rows][:3] == [
        "static/lr=0.001",
        "static/lr=0.01",
        "static/lr=0.1",
    ]


@pytest.mark.skipif(not PAPER_TEXT.is_file(), reason="the paper's text is not on this machine")
def test_every_value_appears_in_the_paper_text():
    text = PAPER_TEXT.read_text(encoding="utf-8")
    for table in TABLES.values():
        for row in table.rows:
            for column in table.columns:
                value = row[column]
                forms = {f"{value:g}", f"{value:.1f}", f"{value:.2f}", f"{value:.3f}"}
                assert any(form in text for form in forms), (table.number, row, column)


def test_value_of_an_unknown_row_is_a_key_error():
    with pytest.raises(KeyError, match="Table 6"):
        TABLE6.value("nope", "paper_realtime_ms")


def test_malformed_tables_are_rejected():
    with pytest.raises(ValueError, match="paper_"):
        PaperTable(1, "t", "k", {"x": "d"}, ({"k": "a", "x": 1.0},), {"a": "A"})
    with pytest.raises(ValueError, match="does not match"):
        PaperTable(1, "t", "k", {"paper_x": "d"}, ({"k": "a"},), {"a": "A"})
    with pytest.raises(ValueError, match="no label"):
        PaperTable(1, "t", "k", {"paper_x": "d"}, ({"k": "a", "paper_x": 1.0},), {})
