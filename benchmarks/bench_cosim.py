"""Benchmark: lockstep co-simulation steps per second, end to end, with a per-stage breakdown.

End to end = the vehicle in its own process over signed MAVLink 2 on loopback, its dynamics
in the FMU, the Q-network on the circuit-level accelerator model, the environment's sensors
and fusion. One step is one decision: the master decides, then streams the setpoint for
the decision period's stream ticks (``vehicle.decision_period_s / setpoint_period_s``; the
output prints the count), each tick one lockstep round trip (setpoint out, FMU step, telemetry
bundle back), and the environment follows the flown state (``cosim.master``). The loop
alternates but for one overlap: a step's first stream tick streams an earlier decision's
setpoint (a decision's latency is > 0), so it is sent before the decision and the vehicle
flies it while the accelerator runs; otherwise nothing of the vehicle's turn overlaps the
master's, and the step time is the sum of the stages less that overlap.

Stages timed in the master process (separate-process run):

* sensors — LiDAR, vision, IMU and GPS models;
* fusion — pose fusion and the occupancy update;
* environment — the whole ``env.step_flown`` (world, sensors, fusion, reward, observation);
* accelerator — the memristive forward pass (DAC → tiles → TIA → ADC, ledger);
* link send — encode, sign and send the setpoint (``Link.begin_step``);
* link wait — wait for the telemetry (the vehicle's turn, in its process) plus its decode
  and signature checks (``Link.end_step``); of it, telemetry decode alone
  (``Link._receive``: parse, signature check, tlog; the :class:`cosim.link.Telemetry` is made
  when the wait reads it, outside this stage but inside link wait);
* record — the ``steps.csv`` row.

Stages of the vehicle's turn, timed in a second run with the vehicle in this process (the
same code the vehicle process runs): vehicle — one setpoint datagram handled (decode,
signature check, FMU step, telemetry encode and sign); of it, FMU — ``Multirotor.step``
(fmpy setReal, doStep, getReal).

Also reported: this process's CPU time per step (setup included; in the separate-process
run the master's alone, in the in-process run master and vehicle together), which other load
on the machine inflates far less than wall time, and the MAVLink messages per step by
direction and type, counted in the best separate-process run's tlog (the companion's stream
intervals, ``cosim.master.telemetry_intervals``, decide the incoming ones).

Steps per second count the episodes' step loops; the one-time setup (starting the vehicle
process, connecting, and per episode reset, arm, mode and disarm) is reported apart, and
with it included.

Each configuration is one CoSimulation (its chip programmed once), flown once to warm up and
then ``--repeats`` times; the best run is reported (the least disturbed by other load) with
the median beside it, and the breakdown is the best run's. Baseline measured in the same
run: the environment alone — the closed loop's own environment (``cosim.master.make_env``:
the same map, movers, sensing and sensors, scored with the policy's reward), stepped on its
grid by random moves, its steps alone timed (the closed loop's stepping time leaves the
resets out too) — measured after each separate-process run and reported as the best of
those, so that both sides of the ratio are a best of ``--repeats`` over the same spells of
load. Goals: at least 1,000 steps/s end to end, and a closed loop no slower than
:data:`FLOOR_RATIO_VS_ENV` × the environment alone.

The policy is an untrained network of the bundled policies' shape: speed does not depend on
the weights' values, and the run is long enough that episodes end by truncation.

    python benchmarks/bench_cosim.py [--quick] [--repeats R] [--json PATH]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from memcosim.outputs import write_benchmark_json
from memcosim.provenance import cpu_model

TARGET_STEPS_PER_S = 1000.0
#: The closed loop's floor: end-to-end steps/s at least this fraction of the environment's.
FLOOR_RATIO_VS_ENV = 0.2


def timed(store: dict[str, float], key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` wrapped to add its wall time [s] to ``store[key]``."""

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            store[key] += time.perf_counter() - start

    return wrapper


def instrument(sim: Any, store: dict[str, float]) -> None:
    """Wrap the stages of a CoSimulation's environment, accelerator and recorder with timers."""
    env = sim.env
    suite = env.suite
    for sensor in ("lidar", "vision", "imu", "gps"):
        model = getattr(suite, sensor)
        model.measure = timed(store, "sensors", model.measure)
    env.pose_fusion.update = timed(store, "fusion", env.pose_fusion.update)
    env.occupancy.update = timed(store, "fusion", env.occupancy.update)
    env.step_flown = timed(store, "environment", env.step_flown)
    sim.engine.infer = timed(store, "accelerator", sim.engine.infer)
    sim._row = timed(store, "record", sim._row)


#: Class methods timed in every run: (class path, method, stage).
CLASS_STAGES = (
    ("cosim.link.Link", "begin_step", "link_send"),
    ("cosim.link.Link", "end_step", "link_wait"),
    ("cosim.link.Link", "_receive", "telemetry_decode"),
    ("cosim.vehicle.Vehicle", "handle_datagram", "vehicle"),  # only seen in this process
    ("fmu.multirotor.Multirotor", "step", "fmu"),  # only seen in this process
)


@contextlib.contextmanager
def class_stages(store: dict[str, float]) -> Iterator[None]:
    """The methods of :data:`CLASS_STAGES` timed into ``store`` while the block runs."""
    import importlib

    patched = []
    for path, method, stage in CLASS_STAGES:
        module, _, name = path.rpartition(".")
        cls = getattr(importlib.import_module(module), name)
        patched.append((cls, method, getattr(cls, method)))
        setattr(cls, method, timed(store, stage, getattr(cls, method)))
    try:
        yield
    finally:
        for cls, method, original in patched:
            setattr(cls, method, original)


def run(sim: Any, store: dict[str, float]) -> tuple[float, dict[str, float], int, dict[str, int]]:
    """Fly the CoSimulation ``sim`` (instrumented into ``store``) once; (stepping time [s],
    stage times [s], steps, MAVLink messages by direction and type).

    The stepping time is the episodes' step loops (``episodes.csv`` ``host_step_time_s`` ×
    steps); the rest of the run — starting the vehicle process, connecting, and per episode
    reset, arm, mode and disarm — goes to ``store["setup"]``. ``store["cpu"]`` is this
    process's CPU time over the run, setup included. The messages are the run's tlog counted
    by sender (``in``: the vehicle's, ``out``: the companion's) and type, keyed
    ``"in_GLOBAL_POSITION_INT"``.
    """
    from cosim.link import COMPANION_COMPONENT_ID
    from cosim.mavlink import read_tlog

    store.clear()
    start, cpu = time.perf_counter(), time.process_time()
    result = sim.run()
    elapsed = time.perf_counter() - start
    store["cpu"] = time.process_time() - cpu
    messages: dict[str, int] = defaultdict(int)
    for msg in read_tlog(sim.tlog):
        sender = "out" if msg.get_srcComponent() == COMPANION_COMPONENT_ID else "in"
        messages[f"{sender}_{msg.get_type()}"] += 1
    stepping = sum(e["host_step_time_s"] * e["steps"] for e in result.episodes)
    store["setup"] = elapsed - stepping
    return stepping, dict(store), len(result.steps), dict(messages)


def best_of(
    scenario: Any, in_process: bool, repeats: int, baseline: Callable[[int], float] | None = None
) -> tuple[list[float], dict, int, dict[str, int], list[float]]:
    """One CoSimulation of ``scenario`` (its chip programmed once), flown once to warm up
    (JIT compilation, the FMU build) and then ``repeats`` times; (steps/s of each, the fastest
    run's stage times [s], steps, messages, and ``baseline(steps)`` measured after each run,
    so that the baseline samples the same spells of load as the runs)."""
    from cosim.master import CoSimulation

    store: dict[str, float] = defaultdict(float)
    with tempfile.TemporaryDirectory() as tmp, class_stages(store):
        sim = CoSimulation(scenario, Path(tmp) / "flight.tlog", in_process=in_process)
        instrument(sim, store)
        run(sim, store)  # warm-up
        runs, baselines = [], []
        for _ in range(repeats):
            runs.append(run(sim, store))
            if baseline is not None:
                baselines.append(baseline(runs[-1][2]))
    _, stages, steps, messages = min(runs, key=lambda r: r[0] / r[2])
    return [r[2] / r[0] for r in runs], stages, steps, messages, baselines


def env_baseline(scenario: Any, steps: int, seed: int) -> float:
    """Steps/s of the environment alone: the closed loop's own environment
    (:func:`cosim.master.make_env` of ``scenario``: its map and movers, sensing and sensors,
    scored with the policy's reward), stepped on its grid by random horizontal moves. The
    steps alone are timed, as the closed loop's stepping time leaves each episode's reset
    out."""
    from cosim.master import make_env
    from cosim.policy import policy_reward

    env = make_env(scenario, policy_reward(scenario))
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    elapsed = 0.0
    for a in rng.integers(0, 4, steps):
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(int(a))
        elapsed += time.perf_counter() - start
        if terminated or truncated:
            env.reset()
    return steps / elapsed


#: The echo side of :func:`loopback_round_trip_us`: a bounded loop on 127.0.0.1 that stops by
#: itself (after ``count`` datagrams, or 10 s without one).
_ECHO = """
import socket, sys
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.bind(("127.0.0.1", 0))
sock.settimeout(10.0)
print(sock.getsockname()[1], flush=True)
for _ in range(int(sys.argv[1])):
    try:
        data, peer = sock.recvfrom(65535)
    except TimeoutError:
        break
    sock.sendto(data, peer)
"""


def loopback_round_trip_us(count: int = 2000, size: int = 60) -> float:
    """Median wall time [µs] of one UDP round trip of a ``size``-byte datagram between this
    process and a second Python process that echoes it, on 127.0.0.1, each side blocking
    until its datagram arrives, as the link and the vehicle do: the floor under one lockstep
    stream tick on this machine at this load (two wake-ups and four system calls, no MAVLink,
    no FMU)."""
    import socket
    import subprocess
    import sys

    echo = subprocess.Popen(
        [sys.executable, "-c", _ECHO, str(count + 100)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert echo.stdout is not None
        port = int(echo.stdout.readline())
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(5.0)
        payload = bytes(size)
        times = []
        for k in range(count + 100):  # the first 100 warm up
            start = time.perf_counter()
            sock.sendto(payload, ("127.0.0.1", port))
            sock.recvfrom(65535)
            if k >= 100:
                times.append(time.perf_counter() - start)
        sock.close()
    finally:
        echo.wait(timeout=15.0)
    return statistics.median(times) * 1e6


def bench_scenario(checkpoint: Path, total: int) -> Any:
    """The bundled dynamic scenario, flown by the network at ``checkpoint`` for ``total`` steps."""
    from cosim.scenario import load_scenario

    per_episode = 250
    base = load_scenario("dynamic")
    return dataclasses.replace(
        base,
        episodes=max(1, total // per_episode),
        max_steps=min(per_episode, total),
        policy=dataclasses.replace(base.policy, name="auto", checkpoint=str(checkpoint)),
    )


def per_step_us(stages: dict[str, float], steps: int) -> dict[str, float]:
    return {k: v / steps * 1e6 for k, v in stages.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="100 steps instead of 1,000")
    parser.add_argument("--repeats", type=int, default=3, help="runs per configuration")
    parser.add_argument("--json", help="write the figures as a benchmark record (JSON)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")

    import torch

    from nav.agents import DQNAgent
    from nav.env import UAVGridEnv

    torch.set_num_threads(1)
    total = 100 if args.quick else 1000
    with tempfile.TemporaryDirectory() as tmp:
        checkpoint = Path(tmp) / "untrained"
        DQNAgent.for_env(UAVGridEnv(), seed=0).save(checkpoint)
        scenario = bench_scenario(checkpoint.with_suffix(".pt"), total)
        rates_in, stages_in, steps_in, _, _ = best_of(scenario, True, args.repeats)
        rates, stages, steps, messages, baselines = best_of(
            scenario, False, args.repeats, lambda n: env_baseline(scenario, n, seed=0)
        )
    for remote_only in ("vehicle", "fmu"):
        stages.pop(remote_only, None)  # ran in the vehicle's process: inside "link_wait"
    baseline = max(baselines)
    round_trip = loopback_round_trip_us()
    rate = max(rates)
    master = per_step_us(stages, steps)
    local = per_step_us(stages_in, steps_in)
    cpu_master, cpu_in_process = master.pop("cpu"), local.pop("cpu")
    per_step_messages = {k: v / steps for k, v in sorted(messages.items())}
    figures = {
        "steps": steps,
        "repeats": args.repeats,
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "steps_per_s_end_to_end": rate,
        "steps_per_s_end_to_end_median": statistics.median(rates),
        "steps_per_s_in_process": max(rates_in),
        "steps_per_s_in_process_median": statistics.median(rates_in),
        "steps_per_s_env_only_baseline": baseline,
        "steps_per_s_env_only_baseline_median": statistics.median(baselines),
        "ratio_end_to_end_vs_env_only": rate / baseline,
        "floor_ratio_vs_env_only": FLOOR_RATIO_VS_ENV,
        "floor_met": rate / baseline >= FLOOR_RATIO_VS_ENV,
        "ticks_per_step": round(
            scenario.vehicle.decision_period_s / scenario.vehicle.setpoint_period_s
        ),
        "cpu_model": cpu_model(),
        "target_steps_per_s": TARGET_STEPS_PER_S,
        "target_met": rate >= TARGET_STEPS_PER_S,
        **{f"us_per_step_{k}": v for k, v in master.items()},
        "cpu_us_per_step_master": cpu_master,
        "cpu_us_per_step_in_process": cpu_in_process,
        "messages_per_step_in": sum(v for k, v in per_step_messages.items() if k[:3] == "in_"),
        "messages_per_step_out": sum(v for k, v in per_step_messages.items() if k[:4] == "out_"),
        **{f"messages_per_step_{k}": v for k, v in per_step_messages.items()},
        "us_per_round_trip_loopback": round_trip,
        "us_per_step_vehicle_in_process": local.get("vehicle", 0.0),
        "us_per_step_fmu_in_process": local.get("fmu", 0.0),
        "us_per_step_total": 1e6 / rate,
        "setup_s": stages["setup"],
        "steps_per_s_including_setup": steps / (steps / rate + stages["setup"]),
    }
    print(
        f"lockstep co-simulation, dynamic scenario, {steps} steps of {figures['ticks_per_step']} "
        f"stream ticks, best of {args.repeats} (load average "
        f"{figures['load_average_1min']:.2f} on {os.cpu_count()} cores, {figures['cpu_model']})"
    )
    print(
        "  end to end (vehicle process, signed MAVLink, FMU, memristive accelerator): "
        f"{rate:6.0f} steps/s (median {figures['steps_per_s_end_to_end_median']:.0f}; "
        f"target ≥ {TARGET_STEPS_PER_S:.0f} on this CPU: "
        f"{'met' if figures['target_met'] else 'not met'})"
    )
    print(
        f"  the same run including its setup (vehicle start, connect, per-episode commands, "
        f"{stages['setup']:.2f} s): {figures['steps_per_s_including_setup']:.0f} steps/s"
    )
    print(
        f"  vehicle in this process:                 {figures['steps_per_s_in_process']:6.0f} "
        f"steps/s (median {figures['steps_per_s_in_process_median']:.0f})"
    )
    print(
        f"  environment alone (baseline, same run):  {baseline:6.0f} steps/s "
        f"(median {figures['steps_per_s_env_only_baseline_median']:.0f}) "
        f"→ end to end runs at {rate / baseline:.2f}× the environment's rate "
        f"(floor {FLOOR_RATIO_VS_ENV:g}×: {'met' if figures['floor_met'] else 'not met'})"
    )
    master.pop("setup")
    order = ("accelerator", "environment", "sensors", "fusion", "link_send", "link_wait")
    print(
        "  master, per step [µs]:",
        ", ".join(f"{k} {master.get(k, 0.0):.0f}" for k in order),
        f"(telemetry decode {master.get('telemetry_decode', 0.0):.0f}),",
        f"record {master.get('record', 0.0):.0f} | total {1e6 / rate:.0f}",
    )
    print(
        f"  vehicle's turn, per step [µs] (in-process run): {local.get('vehicle', 0.0):.0f}, "
        f"of which FMU {local.get('fmu', 0.0):.0f}"
    )
    ticks = figures["ticks_per_step"]
    vehicle_turn = local.get("vehicle", 0.0)
    decode = master.get("telemetry_decode", 0.0)
    print(
        f"  link wait against its floor, per step [µs]: {master.get('link_wait', 0.0):.0f} ≈ "
        f"{ticks} ticks × {round_trip:.0f} (a bare loopback UDP round trip between two Python "
        f"processes, this run) + the vehicle's turn {vehicle_turn:.0f} "
        f"+ telemetry decode {decode:.0f} = {ticks * round_trip + vehicle_turn + decode:.0f}, "
        "less what of the first tick the accelerator hides"
    )
    print(
        f"  CPU per step [µs] (setup included): master {figures['cpu_us_per_step_master']:.0f} "
        f"(vehicle in its process), master + vehicle {figures['cpu_us_per_step_in_process']:.0f}"
        " (in-process run)"
    )
    print(
        f"  MAVLink messages per step: {figures['messages_per_step_in']:.1f} in, "
        f"{figures['messages_per_step_out']:.1f} out:",
        ", ".join(f"{k} {v:.2f}" for k, v in per_step_messages.items() if v >= 0.005),
    )
    if args.json:
        write_benchmark_json(args.json, "bench_cosim", figures)


if __name__ == "__main__":
    main()
