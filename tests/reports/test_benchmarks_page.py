"""reports.benchmarks: the generated results page from benchmark --json records."""

import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from memcosim.outputs import write_benchmark_json
from reports.benchmarks import cli, flatten, headline, read_record, render_page


def test_nested_figures_flatten_to_dotted_keys_labelled_by_config():
    figures = {"a": 1, "b": {"c": 2.0}, "runs": [{"config": "multi", "rate": 3}, {"rate": 4}]}
    assert dict(flatten(figures)) == {"a": 1, "b.c": 2.0, "runs[multi].rate": 3, "runs[1].rate": 4}


def test_headline_keeps_ratios_and_goals_only():
    figures = {"b1_ratio_vs_torch": 2.0, "goal_ratio": 3.0, "time_s": 0.1, "target_met": True,
               "noise_floor_s": 1e-3, "metres": 2.0, "r[x].speedup": 1.9}  # fmt: skip
    assert [k for k, _ in headline(figures)] == [
        "b1_ratio_vs_torch",
        "goal_ratio",
        "target_met",
        "r[x].speedup",
    ]


def test_page_from_written_records_names_cpu_commit_and_every_figure(tmp_path):
    paths = []
    for name, figures in (("bench_b", {"speedup": 1.9, "wall_s": 12.0}), ("bench_a", {"x": None})):
        paths.append(tmp_path / f"{name}.json")
        write_benchmark_json(paths[-1], name, figures)
    out = tmp_path / "page.md"
    assert cli([*map(str, paths), "--out", str(out)]) == 0
    page = out.read_text(encoding="utf-8")
    record = read_record(paths[0])
    assert page.index("## bench_a") < page.index("## bench_b")  # sorted by name
    assert record["cpu_model"] in page and record["git_commit"] in page
    assert "| `speedup` | 1.9 |" in page and "| `wall_s` | 12 |" in page
    assert "| `x` | — |" in page


def test_a_record_without_provenance_exits_2_naming_the_field(tmp_path, capsys):
    bad = tmp_path / "old.json"
    bad.write_text(json.dumps({"ratio": 1.0}), encoding="utf-8")
    out = tmp_path / "page.md"
    assert cli([str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "benchmark: missing" in err[0] and "old.json" in err[0]
    assert not out.exists()  # nothing half-written


SCALARS = st.none() | st.booleans() | st.floats() | st.text()


@given(
    st.recursive(
        SCALARS,
        lambda inner: st.one_of(st.lists(inner), st.dictionaries(st.text(max_size=9), inner)),
        max_leaves=8,
    )
)
def test_any_json_that_is_not_a_record_is_rejected_with_one_line(tmp_path_factory, value):
    path = tmp_path_factory.mktemp("r") / "r.json"
    path.write_text(json.dumps(value), encoding="utf-8")
    with pytest.raises(ValueError) as err:
        read_record(path)
    assert "\n" not in str(err.value) and "r.json" in str(err.value)


def test_page_renders_every_value_kind():
    record = {"benchmark": "b", "date_utc": "2026-12-17T00:00:00+00:00", "git_commit": "abc",
              "cpu_model": "CPU", "cores": 2, "versions": {"python": "3.11"},
              "load_average_1min": None,
              "figures": {"r_ratio": float("nan"), "big": 1.5e9, "ok": False, "l": [1, 2.5],
                          "k": 2690.4, "pipe": "a|b"}}  # fmt: skip
    page = render_page([record], "cmd")
    assert "| `r_ratio` | nan |" in page and "1.500e+09" in page and "| `ok` | no |" in page
    assert "1, 2.5" in page and "a\\|b" in page and "load average —" in page
    assert "| `k` | 2690 |" in page
