"""``python -m cosim.sweep SCENARIO``: one scenario over a grid of seeds and settings.

    python -m cosim.sweep dynamic --seeds 0,1,2 --set accelerator.read_noise=0.0,0.02 \\
        --episodes 2 --out runs/sweep [--jobs 2] [--scheduler tcp://HOST:8786] [--in-process]

The grid is the Cartesian product of ``--seeds`` and of every ``--set FIELD=V1,V2,..``
(FIELD a dotted scenario field, e.g. ``accelerator.adc_bits`` or ``max_steps``, see
``cosim/scenario.py``; each value is a TOML literal, a bare word is a string). Every point is
validated before anything runs: a bad field or value is one line naming it, exit status 2.

Each point is one co-simulation, written to ``OUT/points/NNN/`` exactly as
``python -m cosim.run`` writes its outputs. ``OUT/sweep.csv`` has one row per point: its
index, seed, one column per ``--set`` field, the exit status of its run, and from its
summary.json the success rate, collisions, constraint violations and total energy [J].

Where the points run:

* by default as local processes, ``--jobs`` at once (default 2; each co-simulation also
  starts its vehicle process unless ``--in-process``);
* with ``--scheduler ADDRESS`` as tasks on that Dask cluster (optional dependency:
  ``pip install "dask[distributed]"``). The workers need memcosim installed and write their
  points into OUT themselves, so OUT must be on a filesystem they share.

Exit status: 0 every point done, 1 some point failed (its row says which), 2 bad options or
scenario values.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import itertools
import json
import multiprocessing
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from accel.cli import OneLineParser, nonnegative_int, positive_int, run_cli
from accel.outputs import prepare_out_dir, write_csv
from cosim.scenario import Scenario, ScenarioError, load_scenario, validate

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: summary.json figures copied into sweep.csv: (column, path in summary.json).
SUMMARY_COLUMNS = (
    ("success_rate", ("success_rate",)),
    ("collisions", ("collisions",)),
    ("constraint_violations", ("constraint_violations",)),
    ("total_energy_j", ("energy_j", "total_energy_j")),
)


@dataclasses.dataclass(frozen=True)
class Point:
    """One run of the sweep: its index, seed and settings (dotted field → value)."""

    index: int
    seed: int
    settings: dict[str, Any]

    @property
    def folder(self) -> str:
        return f"{self.index:03d}"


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


def grid(seeds: Sequence[int], settings: Sequence[tuple[str, list[Any]]]) -> list[Point]:
    """Every combination of a seed and one value per setting, seeds varying slowest."""
    fields = [f for f, _ in settings]
    if len(set(fields)) != len(fields):
        raise ValueError("--set: each field may be given once (list its values together)")
    combos = itertools.product(seeds, *(values for _, values in settings))
    return [
        Point(i, seed, dict(zip(fields, values, strict=True)))
        for i, (seed, *values) in enumerate(combos)
    ]


def _plain(value: Any) -> Any:
    """A scenario as ``dataclasses.asdict`` gives it, in the shape TOML parses to."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def point_scenario(base: Scenario, point: Point, episodes: int | None) -> Scenario:
    """``base`` with the point's seed, settings and episode count, validated.

    Raises ``ScenarioError`` (one line per problem) for unknown fields or bad values.
    """
    data = _plain(dataclasses.asdict(base))
    data["seed"] = point.seed
    if episodes is not None:
        data["episodes"] = episodes
    for field, value in point.settings.items():
        *tables, key = field.split(".")
        table = data
        for name in tables:
            table = table.get(name)
            if not isinstance(table, dict):
                raise ScenarioError([f"--set {field}: {name!r} is not a table of the scenario"])
        table[key] = value
    return validate(data)


def run_point(scenario: Scenario, out: str, command: str, in_process: bool) -> int:
    """Fly one point into ``out`` (created); its exit status. Runs in a worker process."""
    import torch

    from cosim.run import fly

    torch.set_num_threads(1)
    folder = prepare_out_dir(out)
    try:
        return fly(scenario, folder, command, in_process=in_process, quiet=True)
    except Exception as exc:  # a point's failure is reported in its row, not raised
        (folder / "error.txt").write_text(f"{type(exc).__name__}: {exc}\n", encoding="utf-8")
        return 1


def run_local(tasks: list[tuple[Any, ...]], jobs: int) -> list[int]:
    """Run ``run_point(*task)`` for every task, ``jobs`` processes at once."""
    context = multiprocessing.get_context("spawn")  # no inherited torch/FMU state
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=context) as pool:
        return list(pool.map(run_point, *zip(*tasks, strict=True)))


def dask_client_class() -> Any:
    """``dask.distributed.Client``; a ``ValueError`` saying how to install Dask if it is not."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise ValueError(
            '--scheduler needs Dask, which is not installed: pip install "dask[distributed]"'
        ) from None
    return Client


def run_dask(tasks: list[tuple[Any, ...]], scheduler: str) -> list[int]:
    """Run ``run_point(*task)`` for every task on the Dask cluster at ``scheduler``."""
    with dask_client_class()(scheduler) as client:
        futures = [client.submit(run_point, *task, pure=False) for task in tasks]
        return list(client.gather(futures))


def execute(tasks: list[tuple[Any, ...]], scheduler: str | None, jobs: int) -> list[int]:
    """The tasks' exit statuses: on the Dask cluster at ``scheduler``, else ``jobs`` locally."""
    return run_dask(tasks, scheduler) if scheduler else run_local(tasks, jobs)


def _summary_figures(folder: Path) -> dict[str, Any]:
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {column: None for column, _ in SUMMARY_COLUMNS}
    figures = {}
    for column, path in SUMMARY_COLUMNS:
        value: Any = summary
        for key in path:
            value = value.get(key) if isinstance(value, dict) else None
        figures[column] = value
    return figures


def sweep_table(points: list[Point], statuses: list[int], out: Path) -> pd.DataFrame:
    """One row per point: index, seed, settings, exit status, summary figures."""
    rows = [
        {
            "point": p.index,
            "seed": p.seed,
            **p.settings,
            "status": status,
            **_summary_figures(out / "points" / p.folder),
        }
        for p, status in zip(points, statuses, strict=True)
    ]
    return pd.DataFrame(rows)


def build_parser() -> OneLineParser:
    parser = OneLineParser(prog="python -m cosim.sweep", description=__doc__.split("\n")[0])
    parser.add_argument("scenario", help="bundled scenario name or path to a TOML file")
    parser.add_argument(
        "--seeds",
        type=lambda text: [nonnegative_int(v) for v in text.split(",")],
        default=None,
        help="comma-separated seeds [the scenario's]",
    )
    parser.add_argument(
        "--set",
        dest="settings",
        type=parse_setting,
        action="append",
        default=[],
        metavar="FIELD=V1,V2",
        help="a scenario field and its values (repeatable)",
    )
    parser.add_argument("--episodes", type=positive_int, help="override the scenario's count")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--jobs", type=positive_int, default=2, help="local processes at once")
    parser.add_argument("--scheduler", help="Dask scheduler address (tcp://HOST:PORT)")
    parser.add_argument("--in-process", action="store_true", help="vehicles in the workers")
    parser.add_argument("--quiet", action="store_true", help="no final message")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, validate every point, run them, write sweep.csv; the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        base = load_scenario(args.scenario)
        points = grid(args.seeds or [base.seed], args.settings)
        scenarios = [point_scenario(base, p, args.episodes) for p in points]
    except ScenarioError as error:
        for line in error.problems:
            sys.stderr.write(f"error: {line}\n")
        return 2
    if args.scheduler:
        dask_client_class()  # fail before writing anything
    out = prepare_out_dir(args.out)
    command = " ".join(["python -m cosim.sweep", *argv])
    tasks = [
        (s, str(out / "points" / p.folder), f"{command}  # point {p.index}", args.in_process)
        for s, p in zip(scenarios, points, strict=True)
    ]
    statuses = execute(tasks, args.scheduler, args.jobs)
    table = sweep_table(points, statuses, out)
    write_csv(out / "sweep.csv", table)
    failed = sum(status != 0 for status in statuses)
    if not args.quiet:
        print(f"{len(points)} point(s), {failed} failed; sweep.csv in {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
