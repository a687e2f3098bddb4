"""Sweeps: the grid, scenario overrides and their validation, one point against cosim.run."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import re
from pathlib import Path

import pandas as pd
import pytest

from accel.cli import run_cli
from cosim import run as cosim_run
from cosim import sweep
from cosim.scenario import ScenarioError, load_scenario


def test_grid_is_the_product_with_seeds_slowest() -> None:
    points = sweep.grid([0, 1], [("accelerator.adc_bits", [4, 8]), ("world.sensing", ["multi"])])
    assert [(p.index, p.seed) for p in points] == [(0, 0), (1, 0), (2, 1), (3, 1)]
    assert [p.settings["accelerator.adc_bits"] for p in points] == [4, 8, 4, 8]
    assert all(p.settings["world.sensing"] == "multi" for p in points)
    assert [p.folder for p in points] == ["000", "001", "002", "003"]
    assert [p.settings for p in sweep.grid([5], [])] == [{}]
    with pytest.raises(ValueError, match="once"):
        sweep.grid([0], [("max_steps", [1]), ("max_steps", [2])])


def test_setting_values_are_toml_literals() -> None:
    assert sweep.parse_setting("accelerator.read_noise=0, 0.02") == (
        "accelerator.read_noise",
        [0, 0.02],
    )
    assert sweep.parse_setting("world.sensing=single,multi") == (
        "world.sensing",
        ["single", "multi"],
    )
    assert sweep.parse_setting('policy.name="static"') == ("policy.name", ["static"])
    for bad in ("junk", "=1", "max_steps="):
        with pytest.raises(argparse.ArgumentTypeError, match="FIELD=VALUE"):
            sweep.parse_setting(bad)


def test_point_scenario_changes_only_what_the_point_sets() -> None:
    base = load_scenario("degraded")
    point = sweep.Point(0, 7, {"accelerator.adc_bits": 6, "max_steps": 9})
    got = sweep.point_scenario(base, point, episodes=2)
    want = dataclasses.replace(
        base,
        seed=7,
        episodes=2,
        max_steps=9,
        accelerator=dataclasses.replace(base.accelerator, adc_bits=6),
    )
    assert got == want
    assert sweep.point_scenario(base, sweep.Point(0, base.seed, {}), None) == base
    with pytest.raises(ScenarioError, match=r"accelerator\.adc_bits"):
        sweep.point_scenario(base, sweep.Point(0, 0, {"accelerator.adc_bits": 99}), None)
    with pytest.raises(ScenarioError, match="not a table"):
        sweep.point_scenario(base, sweep.Point(0, 0, {"seed.x": 1}), None)


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ("accelerator.adc_bits=99", r"accelerator\.adc_bits: must be in"),
        ("accelerator.bogus=1", r"accelerator\.bogus: unknown key"),
        ("nope.x=1", r"--set nope\.x: 'nope' is not a table"),
    ],
)
def test_bad_settings_exit_2_with_one_line_and_write_nothing(
    tmp_path: Path, capsys, option: str, message: str
) -> None:
    out = tmp_path / "sweep"
    assert sweep.main(["static", "--out", str(out), "--set", option]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and re.search(message, lines[0]), lines
    assert not out.exists()


@pytest.mark.skipif(importlib.util.find_spec("dask") is not None, reason="Dask is installed")
def test_scheduler_without_dask_says_how_to_install_it(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sweep"
    argv = ["static", "--out", str(out), "--scheduler", "tcp://127.0.0.1:8786"]
    assert run_cli(sweep.main, argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and 'pip install "dask[distributed]"' in err
    assert not out.exists()


def _tiny_static_toml(tmp_path: Path, max_steps: int) -> Path:
    text = (Path(cosim_run.__file__).parent / "scenarios" / "static.toml").read_text()
    path = tmp_path / "tiny.toml"
    path.write_text(re.sub(r"(?m)^max_steps = \d+$", f"max_steps = {max_steps}", text))
    return path


def test_a_point_flies_as_cosim_run_flies_its_scenario_file(tmp_path: Path) -> None:
    """The override path (asdict → set → validate) against a scenario file run by cosim.run."""
    base = load_scenario("static")
    scenario = sweep.point_scenario(base, sweep.Point(0, 3, {"max_steps": 4}), episodes=1)
    point = tmp_path / "points" / "000"
    status = sweep.run_point(scenario, str(point), "test", True)
    reference = tmp_path / "reference"
    argv = [str(_tiny_static_toml(tmp_path, 4)), "--seed", "3", "--episodes", "1"]
    assert cosim_run.main([*argv, "--out", str(reference), "--in-process", "--quiet"]) == 0
    assert status == 0
    got = pd.read_csv(point / "steps.csv")
    assert len(got) == 4
    pd.testing.assert_frame_equal(got, pd.read_csv(reference / "steps.csv"))
    table = sweep.sweep_table([sweep.Point(0, 3, {"max_steps": 4})], [status], tmp_path)
    summary = json.loads((reference / "summary.json").read_text())
    assert table.loc[0, "total_energy_j"] == summary["energy_j"]["total_energy_j"]
    assert table.loc[0, "success_rate"] == summary["success_rate"]


@pytest.mark.slow
def test_sweep_cli_runs_points_in_processes(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    argv = ["static", "--seeds", "0,1", "--set", "max_steps=3,5", "--episodes", "1"]
    assert sweep.main([*argv, "--out", str(out), "--jobs", "2", "--quiet"]) == 0
    table = pd.read_csv(out / "sweep.csv")
    assert table[["point", "seed", "max_steps", "status"]].values.tolist() == [
        [0, 0, 3, 0],
        [1, 0, 5, 0],
        [2, 1, 3, 0],
        [3, 1, 5, 0],
    ]
    for row in table.itertuples():
        folder = out / "points" / f"{row.point:03d}"
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["seed"] == row.seed
        assert row.total_energy_j == pytest.approx(summary["energy_j"]["total_energy_j"])
        assert len(pd.read_csv(folder / "steps.csv")) == row.max_steps
