"""Benchmark: a sweep's points on a Dask LocalCluster against the same points run serially.

``python benchmarks/bench_sweep.py [--quick] [--points N] [--max-steps S] [--workers W]
[--json PATH]``

The points are the bundled ``ideal`` scenario (no write-verify programming, so a point's
cost is the co-simulation itself) with ``S`` steps, one episode, seeds 0..N-1, the vehicle
in the worker's process (``--in-process``). Both sides run exactly the same
:class:`cosim.sweep.PointTask` list through the sweep's own code paths
(:func:`cosim.sweep.run_serial` in this process; :func:`cosim.sweep.run_dask` on the
cluster :func:`cosim.sweep.dask_client` starts: W single-threaded worker processes on
127.0.0.1), each writing its points' folders.

Warm-up is kept out of both timed runs and reported apart: the serial side first flies one
1-step point in this process (imports, policy loading); the cluster's start-up cost is the
cluster's creation plus the same 1-step point flown once on every worker. Speed-up =
serial time / cluster time, also shown with the start-up included. Goal (issue 17): >= 1.8x
with 2 workers on 2 cores for points of a few seconds each; reported, not asserted. On a
machine shared with other work the ratio falls with the load: the load average before and
after is recorded.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from memcosim.outputs import write_benchmark_json
from memcosim.provenance import cpu_model

TARGET_SPEEDUP = 1.8


def tasks(points: int, max_steps: int, root: Path, seed0: int = 0) -> list[Any]:
    """``points`` tasks of the ideal scenario, seeds ``seed0``.., writing under ``root``."""
    from cosim import sweep

    spec = sweep.shorthand_spec(
        "ideal", list(range(seed0, seed0 + points)), [("max_steps", [max_steps])], 1
    )
    root.mkdir(parents=True, exist_ok=True)
    return [sweep.PointTask(p.id, p.scenario, str(root / p.id), "bench", True) for p in spec.points]


def _warm(root: str) -> float:
    """Fly one 1-step point into ``root`` (imports, policy load); its wall time [s]."""
    from cosim import sweep

    began = time.perf_counter()
    (task,) = tasks(1, 1, Path(root), seed0=10_000 + os.getpid())
    record = sweep.run_point(task)
    if record["status"] != "ok":
        raise RuntimeError(f"warm-up point failed: {record['error']}")
    return time.perf_counter() - began


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--points", type=int, default=8)
    parser.add_argument("--max-steps", type=int, default=60, help="steps per point")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path, help="write the results to this JSON file")
    parser.add_argument("--quick", action="store_true", help="4 points of 20 steps")
    args = parser.parse_args(argv)
    if args.quick:  # smaller defaults; options given explicitly still win
        parser.set_defaults(points=4, max_steps=20)
        args = parser.parse_args(argv)
    if min(args.points, args.max_steps, args.workers) < 1:
        parser.error("--points, --max-steps and --workers must be >= 1")
    from cosim import sweep

    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        root = Path(tmp)
        warm_serial_s = _warm(str(root / "warm"))
        records: list[dict[str, Any]] = []
        began = time.perf_counter()
        sweep.run_serial(tasks(args.points, args.max_steps, root / "serial"), records.append)
        serial_s = time.perf_counter() - began
        assert all(r["status"] == "ok" for r in records), records

        began = time.perf_counter()
        with sweep.dask_client(None, args.workers) as client:
            client.wait_for_workers(args.workers)
            warm = client.run(_warm, str(root / "warm"))
            startup_s = time.perf_counter() - began
            cluster_records: list[dict[str, Any]] = []
            began = time.perf_counter()
            todo = tasks(args.points, args.max_steps, root / "cluster")
            sweep.run_dask(todo, client, cluster_records.append)
            cluster_s = time.perf_counter() - began
        assert all(r["status"] == "ok" for r in cluster_records), cluster_records
    point_s = sorted(r["wall_s"] for r in records)
    speedup = serial_s / cluster_s
    out = {
        "benchmark": "bench_sweep",
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "points": args.points,
        "max_steps": args.max_steps,
        "workers": args.workers,
        "serial_point_median_s": point_s[len(point_s) // 2],
        # a point's wall time on a worker: above the serial one when the workers share cores
        # with each other or with other load
        "cluster_point_median_s": sorted(r["wall_s"] for r in cluster_records)[
            len(cluster_records) // 2
        ],
        "serial_warmup_s": warm_serial_s,
        "serial_s": serial_s,
        "cluster_startup_s": startup_s,
        "cluster_worker_warmup_s": sorted(warm.values()),
        "cluster_s": cluster_s,
        "speedup": speedup,
        "speedup_with_startup": serial_s / (cluster_s + startup_s),
        "target_speedup": TARGET_SPEEDUP,
        "target_met": bool(speedup >= TARGET_SPEEDUP),
    }
    print(f"{out['cpu_model']}, {out['cpu_count']} cores, load {load_before[0]:.2f}")
    print(
        f"{args.points} points of {args.max_steps} steps (median {out['serial_point_median_s']:.2f}"
        f" s each): serial {serial_s:.2f} s; LocalCluster of {args.workers} workers "
        f"{cluster_s:.2f} s, speed-up {speedup:.2f}x (goal >= {TARGET_SPEEDUP}: "
        f"{'met' if out['target_met'] else 'missed'})"
    )
    print(
        f"a point's median wall time: {out['serial_point_median_s']:.2f} s serial, "
        f"{out['cluster_point_median_s']:.2f} s on a worker"
    )
    print(
        f"cluster start-up (workers started and warmed) {startup_s:.2f} s apart; with it, "
        f"speed-up {out['speedup_with_startup']:.2f}x"
    )
    if args.json:
        write_benchmark_json(args.json, "bench_sweep", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
