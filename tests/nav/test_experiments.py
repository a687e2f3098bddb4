"""Tests of nav.experiments: aggregation against hand numbers, CLI errors, tiny end-to-end runs."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from memcosim.cli import run_cli
from nav import experiments
from nav.experiments import aggregate, main

TINY = {"episodes": 2, "eval_every": 2, "eval_episodes": 1, "train_max_steps": 8}


def test_aggregate_mean_std_and_counts():
    runs = pd.DataFrame(
        {
            "design": ["a", "a", "b", "b"],
            "seed": [0, 1, 0, 1],
            "success": [1.0, 0.0, 0.5, 0.5],
            "convergence_episode": [10, None, None, None],
        }
    )
    t = aggregate(runs, ["design"]).set_index("design")
    assert t.loc["a", "success_mean"] == 0.5 and t.loc["a", "success_std"] == 0.5
    assert t.loc["b", "success_std"] == 0.0
    assert t.loc["a", "convergence_episode_mean"] == 10
    assert t.loc["a", "convergence_episode_n"] == 1 and t.loc["b", "convergence_episode_n"] == 0
    assert t.loc["a", "seeds"] == 2


@pytest.mark.parametrize(
    "argv, option",
    [
        (["table"], "experiment"),
        (["ablation", "--seeds", "x"], "--seeds"),
        (["ablation", "--seeds", "-1"], "--seeds"),
    ],
)
def test_cli_bad_options_exit_2(argv, option, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        run_cli(main, [*argv, "--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0]


def test_repeated_seeds_are_rejected(tmp_path, capsys):
    assert run_cli(main, ["lr", "--seeds", "1", "1", "--out", str(tmp_path)]) == 2
    assert "--seeds" in capsys.readouterr().err


@pytest.mark.parametrize(
    "name, keys, n_rows",
    [("ablation", ["design"], len(experiments.ABLATION_DESIGNS)), ("lr", ["scenario", "lr"], 6)],
)
def test_quick_experiment_writes_table_and_records_seeds(name, keys, n_rows, tmp_path, monkeypatch):
    monkeypatch.setitem(experiments.SIZES, "quick", TINY)
    code = main([name, "--quick", "--seeds", "3", "--out", str(tmp_path)])
    assert code == 0
    runs = pd.read_csv(tmp_path / "runs.csv")
    table = pd.read_csv(tmp_path / "table.csv")
    assert len(runs) == n_rows and (runs["seed"] == 3).all()
    assert len(table) == n_rows and (table["seeds"] == 1).all()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["seeds"] == [3] and summary["quick"] is True
    assert summary["command"].startswith("python -m nav.experiments " + name)
    assert (tmp_path / "table.png").stat().st_size > 0
    history = pd.read_csv(tmp_path / "episodes.csv")  # every run's training episodes
    assert list(history.columns[: len(keys) + 1]) == [*keys, "seed"]
    per_run = history.groupby(keys).size()
    assert len(per_run) == n_rows and (per_run == TINY["episodes"]).all()
    evaluated = history.dropna(subset=["greedy_success"])
    assert set(evaluated["episode"]) == set(
        range(TINY["eval_every"], TINY["episodes"] + 1, TINY["eval_every"])
    ) | {TINY["episodes"]}
    if name == "lr":
        assert (runs["energy_per_step_j"] > 0).all()
        assert sorted(set(runs["lr"])) == [0.001, 0.01, 0.1]
