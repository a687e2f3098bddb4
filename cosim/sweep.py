"""``python -m cosim.sweep SWEEP``: a study of many co-simulations, resumable, on Dask.

    python -m cosim.sweep SWEEP.toml [--workers N | --scheduler tcp://HOST:8786] --out DIR
    python -m cosim.sweep mdqn-stuck-at --out runs/stuck-at          # a bundled sweep file
    python -m cosim.sweep dynamic --seeds 0,1,2 --set accelerator.read_noise=0.0,0.02 \\
        --episodes 2 --out runs/sweep                                  # the shorthand

``SWEEP`` is a sweep file (``cosim/sweepfile.py`` documents the format: a base scenario and
a grid, a list or seeded random samples over dotted scenario fields, and seeds) or a bundled
sweep name. The shorthand takes a scenario (bundled name or file) instead: the grid is then
``--seeds`` × every ``--set FIELD=V1,V2,..`` (each value a TOML literal, a bare word a
string). Every point is validated before anything runs: a bad field or value is one line
naming it, exit status 2.

Where the points run:

* ``--workers 1``: one after another in this process;
* ``--workers N`` (N > 1; default: the number of cores, at most the points left): a Dask
  ``LocalCluster`` on 127.0.0.1 with N single-threaded worker processes (torch and BLAS held
  to one thread each), started and stopped by the sweep;
* ``--scheduler ADDRESS``: the same tasks on an existing Dask cluster. Its workers need
  memcosim installed and write their points into OUT themselves, so OUT must be on a
  filesystem they share.

Outputs in ``OUT``:

* ``points/<id>/``: one point's co-simulation, exactly as ``python -m cosim.run`` writes it
  (for an ``evaluate`` sweep: ``episodes.csv`` and ``summary.json`` of
  :func:`cosim.evaluate.evaluate`; ``<id>`` is a hash of the point's whole scenario), and
  ``done.json`` (status, exit code,
  error, wall time, worker). A point's folder is written under a temporary name and renamed
  when finished, so an interrupted sweep leaves only whole points. Rerunning the same
  command skips the points that finished (``skipped N finished points``) and reruns failed
  ones.
* ``sweep.csv`` (and ``sweep.parquet`` when pyarrow is installed): one tidy row per point,
  see :data:`TABLE_HEAD` and :data:`SUMMARY_COLUMNS` (:data:`EVALUATE_COLUMNS` for an
  ``evaluate`` sweep).
* ``summary.html``: each metric against each swept field, mean ± 95 % t-interval over seeds
  (``cosim/sweepreport.py``).

Exit status: 0 every point done, 1 some point failed (its row says which and why), 2 bad
options or sweep/scenario values, 130 interrupted (finished points are kept).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import os
import shutil
import socket
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from accel.network import PAIR_CLASSES
from cosim.scenario import Scenario, ScenarioError
from cosim.sweepfile import Point, SweepSpec, apply_settings, build_spec, is_sweep_file, load_sweep
from memcosim.cli import OneLineParser, nonnegative_int, positive_int, run_cli
from memcosim.outputs import atomic_write, prepare_out_dir, write_csv, write_json

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: summary.json figures copied into sweep.csv: (column, path in summary.json).
SUMMARY_COLUMNS = (
    ("sensor_preset", ("sensor_preset",)),
    ("policy_sensor_preset", ("policy_sensor_preset",)),
    ("gnss", ("gnss",)),
    ("policy_gnss", ("policy_gnss",)),
    ("degradations", ("degradations",)),
    ("policy_stuck_on_rate", ("policy_stuck_on_rate",)),
    ("policy_stuck_off_rate", ("policy_stuck_off_rate",)),
    ("episodes_flown", ("episodes",)),
    ("success_rate", ("success_rate",)),
    ("collisions", ("collisions",)),
    ("constraint_violations", ("constraint_violations",)),
    ("total_energy_j", ("energy_j", "total_energy_j")),
    ("inference_energy_j", ("energy_j", "inference_energy_j")),
    ("inference_energy_per_step_j", ("per_step", "inference_energy_j")),
    ("digital_inference_energy_j", ("energy_j", "digital_inference_energy_j")),
    ("programming_energy_j", ("programming_energy_j",)),
    ("mean_path_m_success", ("mean_path_m_success",)),
    ("steps", ("steps",)),
    ("mean_steps_success", ("mean_steps_success",)),
    ("deadline_misses", ("deadline_misses",)),
    ("tracking_violations", ("tracking_violations",)),
    ("decision_latency_per_step_s", ("per_step", "decision_latency_s")),
    ("setpoint_delay_per_step_s", ("per_step", "setpoint_delay_s")),
    ("inference_latency_per_step_s", ("per_step", "inference_latency_s")),
)
#: For ``evaluate`` sweeps (the chip in the environment, no vehicle: ``cosim/evaluate.py``),
#: the figures of its summary.json in place of :data:`SUMMARY_COLUMNS`: the same names where
#: the quantity is the same (path length here is the voxel path, moves × cell size), then
#: the programmed weights' error ‖W_eff − W‖/‖W‖ (and its square split by how many devices
#: of each pair are stuck), the stuck devices the programming found
#: and the programming's measured host time [s].
EVALUATE_COLUMNS = (
    ("episodes_run", ("episodes",)),
    ("policy_stuck_on_rate", ("policy_stuck_on_rate",)),
    ("policy_stuck_off_rate", ("policy_stuck_off_rate",)),
    ("success_rate", ("success_rate",)),
    ("collisions", ("collisions",)),
    ("boundary_violations", ("boundary_violations",)),
    ("inference_energy_j", ("energy_j", "inference_energy_j")),
    ("inference_energy_per_step_j", ("per_step", "inference_energy_j")),
    ("programming_energy_j", ("programming_energy_j",)),
    ("mean_path_m_success", ("mean_path_m_success",)),
    ("steps", ("steps",)),
    ("mean_steps_success", ("mean_steps_success",)),
    ("weight_error", ("weight_error", "all")),
    ("weight_error_bias", ("weight_error", "bias")),
    *(
        (f"weight_error_sq_{name}", ("weight_error", "squared_by_pair_class", name))
        for name in PAIR_CLASSES
    ),
    ("stuck_on_detected", ("programming", "stuck_on_detected")),
    ("stuck_off_detected", ("programming", "stuck_off_detected")),
    ("programming_host_s", ("host_time_s_measured", "programming")),
)
#: For ``train_fly`` sweeps, figures of the training's summary.json (``<id>-train/``).
TRAIN_COLUMNS = (
    ("train_greedy_success", ("greedy_success",)),
    ("train_best_greedy_success", ("best_greedy_success",)),
    ("train_convergence_episode", ("convergence_episode",)),
    ("train_env_steps", ("env_steps",)),
    ("train_episodes", ("episodes",)),
    ("train_mdqn_success", ("mdqn", "success")),  # algo mdqn: ex situ on the memristive net
)
#: sweep.csv's first columns; the swept fields follow, then status columns, then metrics.
TABLE_HEAD = ("point", "id", "seed")
#: Status columns: "ok" / "failed" / "missing" (not run yet), the run's exit code, the
#: error's one line, the point's host wall time [s] and which worker ran it.
STATUS_COLUMNS = ("status", "exit_code", "error", "wall_s", "worker")
#: How long to try to reach a ``--scheduler`` [s].
CONNECT_TIMEOUT_S = 10.0
#: A point's done-marker, written last into its folder.
DONE = "done.json"
#: Dask settings of the sweep's own LocalCluster. By default every worker samples its
#: task's stack every 10 ms (the dashboard's profiler), every server wakes every 20 ms to
#: check its event loop and samples the host every 0.5 s; without a dashboard none of it is
#: read. Whether turning them off saves time was not resolved on a loaded 2-core machine
#: (``benchmarks/bench_sweep.py --compare-defaults`` measures it: its record in
#: docs/benchmark-results.md).
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
}


def parse_setting(text: str) -> tuple[str, list[Any]]:
    """``"FIELD=V1,V2"`` → (FIELD, [V1, V2]), each value a TOML literal or a bare string."""
    field, sep, values = text.partition("=")
    field = field.strip()
    if not sep or not field or not values.strip():
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE[,VALUE...], got {text!r}")
    return field, [_literal(v.strip()) for v in values.split(",")]


def _literal(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def shorthand_spec(
    scenario: str,
    seeds: Sequence[int] | None,
    settings: Sequence[tuple[str, list[Any]]],
    episodes: int | None,
) -> SweepSpec:
    """The sweep the shorthand ``SCENARIO --seeds .. --set ..`` asks for, validated.

    Problems name the options (``--set FIELD``, ``--seeds``, ``--episodes``).
    """
    fields = [f for f, _ in settings]
    if len(set(fields)) != len(fields):
        raise ScenarioError(["--set: each field may be given once (list its values together)"])
    head: dict[str, Any] = {"scenario": scenario, "name": Path(scenario).stem}
    if seeds is not None:
        head["seeds"] = list(seeds)
    if episodes is not None:
        head["episodes"] = episodes
    data = {"sweep": head, "grid": {f: list(v) for f, v in settings}}
    try:
        return build_spec({k: v for k, v in data.items() if v}, "<command line>")
    except ScenarioError as error:
        renamed = []
        for line in error.problems:
            for field in fields:
                line = line.replace(f"grid.{field}:", f"--set {field}:", 1)
            line = line.replace("sweep.seeds:", "--seeds:", 1).replace(
                "sweep.episodes:", "--episodes:", 1
            )
            renamed.append(line.replace("sweep.scenario: ", "", 1))
        raise ScenarioError(renamed) from None


def point_scenario(base: Scenario, point: Point, episodes: int | None) -> Scenario:
    """``base`` with the point's seed, settings and (if given) episode count, validated."""
    extra = {"episodes": episodes} if episodes is not None else {}
    return apply_settings(base, point.seed, {**point.settings, **extra})


def _scenario_of(point: Point) -> Scenario:
    """The scenario of a point of a :class:`SweepSpec` (which always sets one)."""
    assert point.scenario is not None, f"point {point.index} has no scenario"
    return point.scenario


@dataclasses.dataclass(frozen=True)
class PointTask:
    """What a worker needs to fly one point: the scenario and where its folder goes."""

    id: str
    scenario: Scenario
    folder: str
    command: str
    in_process: bool
    train: dict[str, Any] | None = None
    """``nav.training.spec.TrainSpec`` options: train a policy first and fly with it."""
    action: str = "fly"
    """``evaluate``: run the chip in the environment alone (:func:`cosim.evaluate.evaluate`)."""


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """torch and BLAS held to one thread (a worker is one core), restored afterwards."""
    import torch
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(1):
            yield
    finally:
        torch.set_num_threads(before)


def train_policy(task: PointTask) -> Path:
    """Train the point's policy into ``<folder>-train/`` (atomically, with its own
    done-marker; reused when already there) and return its ``best.pt``."""
    from nav.training.runner import run_training
    from nav.training.spec import TrainSpec

    final = Path(f"{task.folder}-train")
    if (read_done(final) or {}).get("status") == "ok":
        return final / "best.pt"
    part = final.parent / f".{final.name}.part-{uuid.uuid4().hex[:8]}"
    try:
        run_training(TrainSpec(**task.train or {}), part, command=f"{task.command} (training)")
        write_json(part / DONE, {"id": task.id, "status": "ok"})
        if final.exists():
            shutil.rmtree(final)
        os.replace(part, final)
    finally:
        shutil.rmtree(part, ignore_errors=True)
    return final / "best.pt"


def run_point(task: PointTask) -> dict[str, Any]:
    """Fly (or, for an ``evaluate`` task, evaluate) one point into ``task.folder`` and return
    its done-record.

    The outputs go to a temporary folder beside it, ``done.json`` last, then the folder is
    renamed into place (replacing an earlier failed attempt). An interrupted flight leaves
    nothing and returns status ``"interrupted"``. Never raises for the point's own failure:
    the error's last line is recorded.
    """
    from cosim.evaluate import evaluate
    from cosim.run import fly

    final = Path(task.folder)
    part = final.parent / f".{final.name}.part-{uuid.uuid4().hex[:8]}"
    part.mkdir(parents=True)
    began = time.perf_counter()
    err = io.StringIO()
    try:
        with _one_thread(), contextlib.redirect_stderr(err):
            scenario = task.scenario
            if task.train is not None:
                policy = dataclasses.replace(
                    scenario.policy, name="auto", checkpoint=str(train_policy(task))
                )
                scenario = dataclasses.replace(scenario, policy=policy)
            if task.action == "evaluate":
                code = evaluate(scenario, part, task.command)
            else:
                code = fly(scenario, part, task.command, in_process=task.in_process, quiet=True)
        error = err.getvalue().strip().splitlines()[-1] if code and err.getvalue().strip() else ""
    except Exception as exc:  # a point's failure is reported in its row, not raised
        code, error = 1, f"{type(exc).__name__}: {exc}".splitlines()[0]
    record = {
        "id": task.id,
        "status": "ok" if code == 0 else "failed",
        "exit_code": int(code),
        "error": error,
        "wall_s": time.perf_counter() - began,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }
    if code == 130:
        shutil.rmtree(part, ignore_errors=True)
        return {**record, "status": "interrupted"}
    write_json(part / DONE, record)
    if final.exists():
        shutil.rmtree(final)
    os.replace(part, final)
    return record


def read_done(folder: Path) -> dict[str, Any] | None:
    """A point folder's done-record, or None when it has none (not run, or unreadable)."""
    try:
        record = json.loads((folder / DONE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def run_serial(tasks: Iterable[PointTask], on_done: Callable[[dict[str, Any]], None]) -> None:
    """Run the tasks one after another in this process; Ctrl-C stops after the current one."""
    for task in tasks:
        record = run_point(task)
        if record["status"] == "interrupted":
            raise KeyboardInterrupt
        on_done(record)


def run_dask(
    tasks: Sequence[PointTask], client: Any, on_done: Callable[[dict[str, Any]], None]
) -> None:
    """Run the tasks on the Dask cluster behind ``client``, reporting each as it finishes.

    A task that raises on its worker (a worker lost, a task that cannot be unpickled), or
    whose flight was interrupted there, is recorded as a failed point without a folder; the
    others go on.
    """
    from dask.distributed import as_completed

    futures = {
        client.submit(run_point, task, key=f"point-{task.id}", pure=False): task for task in tasks
    }
    try:
        for future in as_completed(futures):
            task = futures[future]
            try:
                record = future.result()
                if record["status"] == "interrupted":  # a SIGINT reached only that worker
                    record = {**record, "status": "failed", "error": "interrupted on its worker"}
            except Exception as exc:
                record = {
                    "id": task.id,
                    "status": "failed",
                    "exit_code": 1,
                    "error": f"{type(exc).__name__}: {exc}".splitlines()[0],
                    "wall_s": float("nan"),
                    "worker": "",
                }
            on_done(record)
    except BaseException:
        client.cancel(list(futures))
        raise


def dask_distributed() -> Any:
    """The ``dask.distributed`` module; a ``ValueError`` saying how to install it if absent."""
    try:
        import dask.distributed
    except ImportError:
        raise ValueError(
            'Dask is not installed (a dependency of memcosim): pip install "dask[distributed]"'
        ) from None
    return dask.distributed


@contextlib.contextmanager
def dask_client(
    scheduler: str | None, workers: int, config: dict[str, Any] | None = None
) -> Iterator[Any]:
    """A Dask client: on the cluster at ``scheduler`` (its own settings), else on a
    LocalCluster of ``workers`` single-threaded processes bound to 127.0.0.1 (no dashboard,
    no profiler: ``config``, default :data:`LOCAL_CLUSTER_CONFIG`; ``{}`` keeps Dask's own
    settings), closed on exit."""
    distributed = dask_distributed()
    if scheduler:
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"--scheduler: cannot connect to {scheduler}: {exc}") from None
        with client:
            yield client
        return
    import dask

    one = {name: "1" for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    settings = LOCAL_CLUSTER_CONFIG if config is None else config
    with dask.config.set(settings):  # read by the scheduler and each nanny when created
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            memory_limit=0,  # a point's memory is the co-simulation's; no spilling or pausing
            silence_logs=40,  # logging.ERROR
            env=one,
        )
    with cluster, distributed.Client(cluster) as client:
        yield client


def _summary_figures(
    folder: Path, columns: Sequence[tuple[str, tuple[str, ...]]]
) -> dict[str, Any]:
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {column: None for column, _ in columns}
    figures = {}
    for column, path in columns:
        value: Any = summary
        for key in path:
            value = value.get(key) if isinstance(value, dict) else None
        figures[column] = value
    return figures


def sweep_table(
    spec: SweepSpec, out: Path, lost: dict[str, dict[str, Any]] | None = None
) -> pd.DataFrame:
    """One tidy row per point of ``spec``, read back from ``out/points``: index, id, seed, the
    swept fields, status columns and the summary figures (empty where the point has none).
    ``lost`` holds records of failed tasks that left no folder."""
    figures = EVALUATE_COLUMNS if spec.action == "evaluate" else SUMMARY_COLUMNS
    rows = []
    for p in spec.points:
        folder = out / "points" / p.id
        record = read_done(folder) or (lost or {}).get(p.id) or {"status": "missing"}
        status = {c: record.get(c) for c in STATUS_COLUMNS}
        settings = {f: p.settings.get(f) for f in spec.fields}
        rows.append({"point": p.index, "id": p.id, "seed": p.seed, **settings, **status})
        rows[-1].update(_summary_figures(folder, figures))
        if spec.action == "train_fly":
            rows[-1].update(_summary_figures(Path(f"{folder}-train"), TRAIN_COLUMNS))
    metrics = [*figures, *(TRAIN_COLUMNS if spec.action == "train_fly" else ())]
    columns = [*TABLE_HEAD, *spec.fields, *STATUS_COLUMNS, *(c for c, _ in metrics)]
    return pd.DataFrame(rows, columns=columns)


def write_tables(spec: SweepSpec, out: Path, lost: dict[str, dict[str, Any]]) -> pd.DataFrame:
    """sweep.csv, sweep.parquet (with pyarrow) and summary.html, each written atomically."""
    from cosim.sweepreport import write_summary

    table = sweep_table(spec, out, lost)
    write_csv(out / "sweep.csv", table)
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        pass
    else:
        atomic_write(out / "sweep.parquet", lambda tmp: table.to_parquet(tmp, index=False))
    write_summary(out / "summary.html", spec, table)
    return table


def build_parser() -> OneLineParser:
    parser = OneLineParser(prog="python -m cosim.sweep", description=__doc__.split("\n")[0])
    parser.add_argument(
        "sweep", help="sweep file, bundled sweep name, or a scenario (the shorthand)"
    )
    parser.add_argument(
        "--seeds",
        type=lambda text: [nonnegative_int(v) for v in text.split(",")],
        default=None,
        help="shorthand: comma-separated seeds [the scenario's]",
    )
    parser.add_argument(
        "--set",
        dest="settings",
        type=parse_setting,
        action="append",
        default=[],
        metavar="FIELD=V1,V2",
        help="shorthand: a scenario field and its values (repeatable)",
    )
    parser.add_argument("--episodes", type=positive_int, help="shorthand: episodes per point")
    parser.add_argument("--out", required=True, help="output folder (rerun to resume)")
    parser.add_argument(
        "--workers",
        "--jobs",
        type=positive_int,
        default=None,
        help="local worker processes [cores]; 1 runs the points in this process",
    )
    parser.add_argument("--scheduler", help="Dask scheduler address (tcp://HOST:PORT)")
    parser.add_argument("--in-process", action="store_true", help="vehicles in the workers")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or messages")
    return parser


def load_spec(args: argparse.Namespace) -> SweepSpec:
    """The sweep the command line asks for (a sweep file, or the shorthand), validated."""
    if is_sweep_file(args.sweep):
        given = [
            o
            for o, v in (
                ("--seeds", args.seeds),
                ("--set", args.settings),
                ("--episodes", args.episodes),
            )
            if v
        ]
        if given:
            raise ScenarioError(
                [f"{given[0]}: only with a scenario; a sweep file names its own fields"]
            )
        return load_sweep(args.sweep)
    return shorthand_spec(args.sweep, args.seeds, args.settings, args.episodes)


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, validate every point, run those not finished, write the tables."""
    from tqdm import tqdm

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        spec = load_spec(args)
    except ScenarioError as error:
        for line in error.problems:
            sys.stderr.write(f"error: {line}\n")
        return 2
    out = Path(args.out)
    points_dir = out / "points"
    done = {p.id for p in spec.points if (read_done(points_dir / p.id) or {}).get("status") == "ok"}
    todo = [p for p in spec.points if p.id not in done]
    workers = min(args.workers or os.cpu_count() or 1, max(len(todo), 1))
    use_dask = bool(todo) and bool(args.scheduler or workers > 1)
    say = (lambda text: None) if args.quiet else print
    command = " ".join(["python -m cosim.sweep", *argv])
    lost: dict[str, dict[str, Any]] = {}
    interrupted = False
    with contextlib.ExitStack() as stack:
        # connect (or start the local cluster) before writing anything
        client = stack.enter_context(dask_client(args.scheduler, workers)) if use_dask else None
        out = prepare_out_dir(out)
        points_dir = prepare_out_dir(points_dir)
        for stale in points_dir.glob(".*.part-*"):  # left by a point killed mid-write
            shutil.rmtree(stale, ignore_errors=True)
        if done:
            say(f"skipped {len(done)} finished points")
        tasks = [
            PointTask(
                p.id,
                _scenario_of(p),
                str(points_dir / p.id),
                f"{command}  # point {p.index}",
                args.in_process,
                p.train,
                spec.action,
            )
            for p in todo
        ]
        bar = stack.enter_context(
            tqdm(
                total=len(tasks), unit="point", desc=spec.name, disable=True if args.quiet else None
            )
        )

        def on_done(record: dict[str, Any]) -> None:
            if record["status"] != "ok" and not (points_dir / record["id"]).exists():
                lost[record["id"]] = record
            bar.update()

        try:
            if client is not None:
                run_dask(tasks, client, on_done)
            else:
                run_serial(tasks, on_done)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            table = write_tables(spec, out, lost)
    failed = int((table["status"] == "failed").sum())
    if interrupted:
        say(
            f"interrupted: {int((table['status'] == 'ok').sum())} of {len(table)} points done; "
            "rerun the same command to finish"
        )
        return 130
    say(f"{len(table)} point(s), {failed} failed; sweep.csv and summary.html in {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
