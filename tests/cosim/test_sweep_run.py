"""Running sweeps: serial points, resuming after Ctrl-C, failing points, a real Dask cluster."""

from __future__ import annotations

import importlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from cosim import sweep

#: Columns that differ between two runs of the same points (host timing, process ids).
HOST_COLUMNS = ["wall_s", "worker"]

TINY = """
[sweep]
name = "tiny"
scenario = "ideal"
seeds = [0, 1]
episodes = 1

[set]
max_steps = 3
accelerator.adc_calibration_steps = 16

[grid]
"accelerator.adc_bits" = [4, 8]
"""


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sweepfile") / "tiny.toml"
    path.write_text(TINY)
    return path


@pytest.fixture(scope="module")
def serial(tiny_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny sweep run uninterrupted, one point after another in this process."""
    out = tmp_path_factory.mktemp("serial") / "out"
    argv = [str(tiny_file), "--out", str(out), "--workers", "1", "--in-process", "--quiet"]
    assert sweep.main(argv) == 0
    return out


def _table(out: Path) -> pd.DataFrame:
    return pd.read_csv(out / "sweep.csv").drop(columns=HOST_COLUMNS)


@pytest.mark.needs_gcc
def test_serial_sweep_writes_tidy_rows_from_each_points_outputs(serial: Path) -> None:
    table = pd.read_csv(serial / "sweep.csv")
    assert list(table.columns[:6]) == [
        "point",
        "id",
        "seed",
        "accelerator.adc_bits",
        "status",
        "exit_code",
    ]
    assert table[["point", "seed", "accelerator.adc_bits"]].values.tolist() == [
        [0, 0, 4],
        [1, 0, 8],
        [2, 1, 4],
        [3, 1, 8],
    ]
    assert (table["status"] == "ok").all() and (table["exit_code"] == 0).all()
    assert sorted(p.name for p in (serial / "points").iterdir()) == sorted(table["id"])
    for row in table.itertuples():
        folder = serial / "points" / row.id
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["seed"] == row.seed
        assert summary["scenario_config"]["accelerator"]["adc_bits"] == row._4
        assert row.total_energy_j == summary["energy_j"]["total_energy_j"]
        assert row.inference_energy_j == summary["energy_j"]["inference_energy_j"]
        assert len(pd.read_csv(folder / "steps.csv")) == 3
        done = json.loads((folder / "done.json").read_text())
        assert done["status"] == "ok" and done["wall_s"] == row.wall_s > 0
    # the two ADC resolutions give different inference energies (the field reached the chip)
    energy = table.groupby("accelerator.adc_bits")["inference_energy_j"].mean()
    assert energy[4] != energy[8]
    page = (serial / "summary.html").read_text()
    assert "Against accelerator.adc_bits" in page and "data:image/png;base64," in page
    assert "http" not in page.replace("http-equiv", "")  # self-contained


@pytest.mark.needs_gcc
def test_an_interrupted_sweep_resumes_with_only_the_missing_points(
    tiny_file: Path, serial: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    out = tmp_path / "out"
    argv = [str(tiny_file), "--out", str(out), "--workers", "1", "--in-process"]
    real = sweep.run_point
    ran: list[str] = []

    def interrupted_at_the_third(task: sweep.PointTask) -> dict[str, Any]:
        if len(ran) == 2:
            raise KeyboardInterrupt
        ran.append(task.id)
        return real(task)

    monkeypatch.setattr(sweep, "run_point", interrupted_at_the_third)
    assert sweep.main(argv) == 130
    assert "interrupted: 2 of 4 points done" in capsys.readouterr().out
    partial = pd.read_csv(out / "sweep.csv")
    assert partial["status"].tolist() == ["ok", "ok", "missing", "missing"]
    # what a kill -9 mid-point leaves: a temporary folder, and a folder without done.json
    missing = partial["id"].tolist()[2:]
    (out / "points" / f".{missing[0]}.part-deadbeef").mkdir()
    (out / "points" / missing[1]).mkdir()
    (out / "points" / missing[1] / "summary.json").write_text("{")

    def counted(task: sweep.PointTask) -> dict[str, Any]:
        ran.append(task.id)
        return real(task)

    ran.clear()
    monkeypatch.setattr(sweep, "run_point", counted)
    assert sweep.main(argv) == 0
    assert "skipped 2 finished points" in capsys.readouterr().out
    assert ran == missing
    assert not list((out / "points").glob(".*"))  # the stale temporary folder is gone
    pd.testing.assert_frame_equal(_table(out), _table(serial))
    ran.clear()
    assert sweep.main(argv) == 0
    assert "skipped 4 finished points" in capsys.readouterr().out and ran == []


@pytest.mark.needs_gcc
def test_a_failing_point_is_isolated_reported_and_retried(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "failing.toml"
    path.write_text(
        "[sweep]\nscenario = 'ideal'\nepisodes = 1\n"
        "[set]\nmax_steps = 2\naccelerator.adc_calibration_steps = 16\n"
        "[[list]]\npolicy.checkpoint = 'nowhere.pt'\n[[list]]\npolicy.checkpoint = ''\n"
    )
    out = tmp_path / "out"
    argv = [str(path), "--out", str(out), "--workers", "1", "--in-process"]
    assert sweep.main(argv) == 1
    assert "2 point(s), 1 failed" in capsys.readouterr().out
    table = pd.read_csv(out / "sweep.csv", keep_default_na=False)
    assert table["status"].tolist() == ["failed", "ok"]
    assert table.loc[0, "exit_code"] == 2 and "policy.checkpoint" in table.loc[0, "error"]
    assert table.loc[1, "error"] == "" and float(table.loc[1, "total_energy_j"]) > 0
    assert "nowhere" in (out / "summary.html").read_text()
    assert sweep.main(argv) == 1  # the failed point runs again; the other is kept
    assert "skipped 1 finished points" in capsys.readouterr().out


def test_a_worker_side_failure_without_a_folder_is_a_failed_row(
    tiny_file: Path, tmp_path: Path
) -> None:
    """run_dask turns a task that raises on its worker into a failed record, others go on."""

    class Future:
        def __init__(self, task: sweep.PointTask) -> None:
            self.task = task

        def result(self) -> dict[str, Any]:
            if self.task.id.startswith(bad):
                raise MemoryError("worker lost")
            if self.task.id == spec.points[2].id:
                return {"id": self.task.id, "status": "interrupted", "error": ""}
            return {"id": self.task.id, "status": "ok"}

    class Client:
        def submit(self, fn: Any, task: sweep.PointTask, **_: Any) -> Future:
            assert fn is sweep.run_point
            return Future(task)

        def cancel(self, futures: Any) -> None:  # pragma: no cover - not interrupted
            raise AssertionError

    spec = sweep.load_sweep(str(tiny_file))
    bad = spec.points[1].id
    tasks = [
        sweep.PointTask(p.id, p.scenario, str(tmp_path / p.id), "c", True) for p in spec.points
    ]
    records: list[dict[str, Any]] = []
    from unittest import mock

    with mock.patch("dask.distributed.as_completed", lambda futures: list(futures)):
        sweep.run_dask(tasks, Client(), records.append)
    assert [r["status"] for r in records] == ["ok", "failed", "failed", "ok"]
    assert records[1]["error"] == "MemoryError: worker lost"
    assert records[2]["error"] == "interrupted on its worker"
    table = sweep.sweep_table(spec, tmp_path, {bad: records[1]})
    assert table["status"].tolist() == ["missing", "failed", "missing", "missing"]


@pytest.mark.integration
@pytest.mark.needs_gcc
def test_a_real_local_cluster_gives_the_serial_table(serial: Path, tiny_file: Path, tmp_path: Path):
    """4 points on a LocalCluster started here (2 worker processes on 127.0.0.1), through
    --scheduler: the same sweep.csv as the serial run, and the workers import this tree."""
    from dask import distributed

    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=40,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        files = client.run(lambda: importlib.import_module("cosim.sweep").__file__)
        assert set(files.values()) == {sweep.__file__}
        pids = set(client.run(os.getpid).values())
        assert len(pids) == 2 and os.getpid() not in pids
        out = tmp_path / "out"
        argv = [str(tiny_file), "--out", str(out), "--scheduler", cluster.scheduler_address]
        assert sweep.main([*argv, "--in-process", "--quiet"]) == 0
    pd.testing.assert_frame_equal(_table(out), _table(serial))
    ran_on = {int(w.rsplit(":", 1)[1]) for w in pd.read_csv(out / "sweep.csv")["worker"]}
    assert ran_on <= pids  # on the cluster's worker processes, not in this one


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.needs_gcc
def test_the_default_local_cluster_gives_the_serial_table(
    serial: Path, tiny_file: Path, tmp_path: Path
) -> None:
    """--workers 2: the sweep starts and stops its own LocalCluster."""
    out = tmp_path / "out"
    argv = [str(tiny_file), "--out", str(out), "--workers", "2", "--in-process", "--quiet"]
    assert sweep.main(argv) == 0
    pd.testing.assert_frame_equal(_table(out), _table(serial))
    assert pd.read_csv(out / "sweep.csv")["worker"].nunique() >= 1


@pytest.mark.integration
def test_the_sweeps_local_cluster_runs_without_dasks_profiler_and_fast_tick() -> None:
    """dask_client's LocalCluster: no worker samples its stack (no "profile" callback) and
    every server ticks every 1 s, not 20 ms (LOCAL_CLUSTER_CONFIG); the caller's own Dask
    settings are left as they were; ``config={}`` keeps Dask's defaults."""
    import dask
    import dask.distributed  # loads distributed's config defaults

    def callbacks(dask_worker: Any = None, dask_scheduler: Any = None) -> tuple[bool, float]:
        server = dask_worker or dask_scheduler
        tick_ms = server.periodic_callbacks["tick"].callback_time
        return "profile" in server.periodic_callbacks, tick_ms

    before = dask.config.get("distributed.worker.profile.enabled")
    with sweep.dask_client(None, 2) as client:
        assert set(client.run(callbacks).values()) == {(False, 1000.0)}
        assert client.run_on_scheduler(callbacks)[1] == 1000.0
    assert dask.config.get("distributed.worker.profile.enabled") is before is True
    with sweep.dask_client(None, 1, config={}) as client:
        assert set(client.run(callbacks).values()) == {(True, 20.0)}


@pytest.mark.needs_gcc
def test_a_train_fly_point_trains_then_flies_its_own_policy(tmp_path: Path) -> None:
    path = tmp_path / "train.toml"
    path.write_text(
        "[sweep]\nscenario = 'ideal'\naction = 'train_fly'\nseeds = [2]\nepisodes = 1\n"
        "[set]\nmax_steps = 3\naccelerator.adc_calibration_steps = 16\nworld.sensing = 'single'\n"
        "[train]\nepisodes = 2\ntrain_max_steps = 8\neval_max_steps = 8\neval_every = 1\n"
        "eval_episodes = 1\nepsilon_episodes = 1\n"
    )
    out = tmp_path / "out"
    argv = [str(path), "--out", str(out), "--workers", "1", "--in-process", "--quiet"]
    assert sweep.main(argv) == 0
    table = pd.read_csv(out / "sweep.csv")
    assert table.loc[0, "status"] == "ok" and table.loc[0, "train_env_steps"] == 16
    assert table.loc[0, "train_episodes"] == 2  # the training budget, for reports.lr_sweep
    trained = out / "points" / f"{table.loc[0, 'id']}-train"
    summary = json.loads((out / "points" / table.loc[0, "id"] / "summary.json").read_text())
    assert summary["policy"] == str(trained / "best.pt")
    spec = json.loads((trained / "summary.json").read_text())["spec"]
    assert spec["sensing"] == "single" and spec["seed"] == 2 and spec["episodes"] == 2
    assert spec["step_s"] == 1.0  # trained at the period it flies at (the scenario's 1 s)
    # a rerun of a point whose flight is gone reuses its finished training
    stamp = (trained / "best.pt").stat().st_mtime_ns
    (out / "points" / table.loc[0, "id"] / "done.json").unlink()
    assert sweep.main(argv) == 0
    assert (trained / "best.pt").stat().st_mtime_ns == stamp


@pytest.mark.needs_gcc
def test_a_train_fly_point_trains_and_flies_with_its_scenario_s_gnss_receiver(tmp_path: Path):
    """sensors.gnss reaches the training (its spec) and the flight, and sweep.csv records the
    preset and receiver flown and the policy's, the latter from the checkpoint's sidecar."""
    path = tmp_path / "rtk.toml"
    path.write_text(
        "[sweep]\nscenario = 'ideal'\naction = 'train_fly'\nseeds = [2]\nepisodes = 1\n"
        "[set]\nmax_steps = 3\naccelerator.adc_calibration_steps = 16\nworld.sensing = 'single'\n"
        "sensors.preset = 'realistic'\nsensors.gnss = 'rtk'\n"
        "[train]\nepisodes = 1\ntrain_max_steps = 4\neval_max_steps = 4\neval_every = 1\n"
        "eval_episodes = 1\nepsilon_episodes = 1\n"
    )
    out = tmp_path / "out"
    argv = [str(path), "--out", str(out), "--workers", "1", "--in-process", "--quiet"]
    assert sweep.main(argv) == 0
    table = pd.read_csv(out / "sweep.csv")
    assert table.loc[0, "status"] == "ok"
    assert (table.loc[0, "gnss"], table.loc[0, "policy_gnss"]) == ("rtk", "rtk")
    # read from the trained checkpoint's own sidecar (extra.train_spec), not assumed
    assert table.loc[0, "policy_sensor_preset"] == "realistic"
    trained = out / "points" / f"{table.loc[0, 'id']}-train"
    spec = json.loads((trained / "summary.json").read_text())["spec"]
    assert (spec["sensor_preset"], spec["gnss"]) == ("realistic", "rtk")


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["1", "2"])
@pytest.mark.integration
@pytest.mark.needs_gcc
def test_ctrl_c_keeps_finished_points_and_a_rerun_finishes(
    tiny_file: Path, serial: Path, tmp_path: Path, workers: str
) -> None:
    """A real SIGINT to the sweep's process group (what Ctrl-C sends) once a point is done."""
    out = tmp_path / "out"
    argv = [
        sys.executable,
        "-m",
        "cosim.sweep",
        str(tiny_file),
        "--out",
        str(out),
        "--in-process",
        "--quiet",
        "--workers",
        workers,
    ]
    proc = subprocess.Popen(argv, start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(out.glob("points/*/done.json")) and time.monotonic() < deadline:
        assert proc.poll() is None, "the sweep ended before any point finished"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=120) in (130, 0)  # 0: every point finished before the signal
    table = pd.read_csv(out / "sweep.csv")
    assert (table["status"] == "ok").sum() >= 1 and set(table["status"]) <= {"ok", "missing"}
    for row in table[table["status"] == "ok"].itertuples():
        assert (out / "points" / row.id / "steps.csv").is_file()
    rerun = subprocess.run(
        [*argv[:-2], "--workers", "1"], capture_output=True, text=True, timeout=300
    )
    assert rerun.returncode == 0, rerun.stderr
    pd.testing.assert_frame_equal(_table(out), _table(serial))
