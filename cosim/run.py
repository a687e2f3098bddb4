"""``python -m cosim.run SCENARIO``: fly a scenario in lockstep and write its outputs.

SCENARIO is a bundled name (:data:`cosim.scenario.BUNDLED`: ``static``, ``dynamic``,
``ideal``, ``degraded``, ``faults``, ``faults-naive``) or a path to a TOML file (see
:mod:`cosim.scenario`). Outputs go to ``--out DIR`` (default ``runs/<scenario>-<timestamp>/``),
each written atomically, and rewritten after every episode so that an interrupted run (Ctrl-C)
leaves its finished episodes readable:

``steps.csv``
    One row per step (:data:`cosim.master.STEP_COLUMNS`), simulated quantities only.
``episodes.csv``
    One row per episode (:data:`cosim.master.EPISODE_COLUMNS`).
``movers.csv``
    The moving obstacles' plan cells at every world step of every episode
    (:data:`cosim.master.MOVER_COLUMNS`); no rows without movers.
``ledger.csv``
    Energy and latency by component: the memristive accelerator's ledger (programming and
    all inferences) and the modelled digital platform (``hardware = digital_<platform>``)
    running the same network.
``summary.json``
    Totals, rates, means; ``baseline`` (the digital platform: name, precision, weight
    memory, modelled energy and latency per inference), ``comparison`` (digital over
    memristive, both modelled, and what decides the ratio), ``programming`` (apart and
    amortised over the run's inferences); host wall times (``host_inference_time_s``,
    ``host_step_time_s``: median and p95, measured, the simulator's own cost); link
    statistics, versions and the command; ``status`` (``completed``, ``interrupted`` or
    ``failed``) and ``error`` (why a failed run stopped, else null).
``flight.tlog``
    The MAVLink messages of both directions (readable by pymavlink and mavlogdump).
``report.html``
    A self-contained page: trajectories, energy split, inference, link.

Exit status: 0 done, 2 bad scenario or options (one line per problem), 1 runtime failure
(one line), 130 interrupted (Ctrl-C or SIGTERM: the finished episodes are kept).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch  # noqa: F401  (loaded before run_cli, which then holds its pool to one thread)

from cosim.scenario import ScenarioError, load_scenario
from memcosim.cli import OneLineParser, nonnegative_int, positive_int, run_cli
from memcosim.outputs import atomic_write, output_folder, write_csv, write_json
from memcosim.provenance import package_versions

#: The packages ``summary.json`` names with their versions.
RUN_PACKAGES = ("memcosim", "numpy", "scipy", "torch", "gymnasium", "pymavlink", "fmpy")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="python -m cosim.run", description=__doc__.split("\n")[0])
    parser.add_argument("scenario", help="bundled scenario name or path to a TOML file")
    parser.add_argument("--episodes", type=positive_int, help="override the scenario's count")
    parser.add_argument("--seed", type=nonnegative_int, help="override the scenario's seed")
    parser.add_argument("--out", help="output folder [runs/<scenario>-<timestamp>/]")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or final message")
    parser.add_argument(
        "--in-process",
        action="store_true",
        help="run the vehicle in this process (no sockets; faster)",
    )
    return parser


def _ledger_frame(result: Any) -> pd.DataFrame:
    """The memristive ledger's rows, then the digital platform's for the inferences run (one
    per step, on either engine); ``platform`` names the digital rows' platform, precision
    and weight memory."""
    memristive = result.ledger.to_frame().reset_index()
    memristive.insert(0, "hardware", "memristive")
    memristive.insert(1, "platform", "")
    n = len(result.steps)
    digital = result.digital
    platform = digital.platform
    assumptions = f"{platform.name}: {platform.precision}, weights in {digital.weight_memory}"
    rows = [
        {
            "hardware": "digital_baseline",
            "platform": assumptions,
            "component": part,
            "energy_j": energy * n,
            "time_s": digital.latency_s["total"] * n if part == "total" else float("nan"),
            "energy_per_inference_j": energy,
            "latency_per_inference_s": digital.latency_s["total"]
            if part == "total"
            else float("nan"),
        }
        for part, energy in digital.energy_j.items()
    ]
    return pd.concat([memristive, pd.DataFrame(rows)], ignore_index=True)


def host_times(samples: Sequence[float]) -> dict[str, Any]:
    """Median and 95th percentile [s] of measured host wall times, and their count."""
    if not len(samples):
        return {"median": None, "p95": None, "n": 0, "measured": True}
    values = np.asarray(samples, dtype=float)
    return {
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
        "n": int(values.size),
        "measured": True,
    }


def programming_summary(ledger: Any, repair: dict[str, Any] | None) -> dict[str, Any]:
    """The one-off programming cost (the on-chip repair's re-programming included), apart and
    amortised over the run's inferences, the stuck devices its final verify read found
    (:meth:`accel.crossbar.AnalogTile.defect_map`), and ``repair``: what the on-chip repair
    did (:class:`accel.repair.RepairResult`; null without one)."""
    energy, duration = ledger.energy_j["programming"], ledger.time_s["programming"]
    n = ledger.n_inferences
    per = ledger.inference_energy_j / n if n else None
    return {
        "energy_j": energy,
        "time_s": duration,
        "pulses": int(ledger.events.get("programming_pulses", 0)),
        "unconverged_devices": int(ledger.events.get("programming_unconverged", 0)),
        "stuck_on_detected": int(ledger.events.get("stuck_on_detected", 0)),
        "stuck_off_detected": int(ledger.events.get("stuck_off_detected", 0)),
        "amortised_over_inferences": n,
        "energy_per_inference_incl_programming_j": per + energy / n if n else None,
        "repair": repair,
        "modelled": True,
    }


def _comparison(result: Any, steps: pd.DataFrame) -> dict[str, Any] | None:
    """Digital platform over memristive, energy and latency per inference (both modelled),
    with the assumptions that decide the ratio; ``None`` unless memristive steps were flown.

    ``break_even_inferences``: after how many inferences the programming energy is paid back
    by the per-inference saving, E_prog / (E_digital − E_memristive) (``None`` when there is
    no saving).
    """
    if not result.ledger.n_inferences or not len(steps):
        return None
    per = result.ledger.per_inference()["total"]
    digital = result.digital
    saving = digital.energy_j["total"] - per["energy_j"]
    programming = result.ledger.energy_j["programming"]
    return {
        "break_even_inferences": programming / saving if saving > 0 else None,
        "energy_ratio_digital_over_memristive": digital.energy_j["total"] / per["energy_j"],
        "latency_ratio_digital_over_memristive": digital.latency_s["total"] / per["latency_s"],
        "memristive_energy_per_inference_j": per["energy_j"],
        "memristive_latency_per_inference_s": per["latency_s"],
        "digital_energy_per_inference_j": digital.energy_j["total"],
        "digital_latency_per_inference_s": digital.latency_s["total"],
        "decided_by": {
            "platform": digital.platform.name,
            "precision": digital.platform.precision,
            "weight_memory": digital.weight_memory,
            "digital_weight_energy_share": digital.energy_j["weights"] / digital.energy_j["total"],
        },
        "modelled": True,
    }


def comparison_line(result: Any) -> str:
    """One line: inference energy and latency per step on both sides, both modelled."""
    digital = result.digital
    platform = digital.platform
    theirs = (
        f"{digital.energy_j['total'] * 1e9:.3g} nJ, {digital.latency_s['total'] * 1e6:.3g} µs on "
        f"{platform.name} ({platform.precision}, weights in {digital.weight_memory})"
    )
    if not result.ledger.n_inferences:
        return f"inference per step (modelled): {theirs}"
    per = result.ledger.per_inference()["total"]
    programming = result.ledger.energy_j["programming"]
    return (
        f"inference per step (modelled): memristive {per['energy_j'] * 1e9:.3g} nJ, "
        f"{per['latency_s'] * 1e6:.3g} µs; {theirs}; programming {programming * 1e3:.3g} mJ once"
    )


def _summary(scenario: Any, result: Any, command: str) -> dict[str, Any]:
    from cosim.policy import policy_fault_injection

    episodes = pd.DataFrame(result.episodes)
    steps = pd.DataFrame(result.steps)
    ok = episodes[episodes["success"]] if len(episodes) else episodes

    def mean(frame: pd.DataFrame, column: str) -> float | None:
        return float(frame[column].mean()) if len(frame) else None

    return {
        "scenario": scenario.name,
        "policy": result.policy,
        "reward": result.reward,
        "sensor_preset": scenario.sensors.preset,
        "policy_sensor_preset": result.policy_sensor_preset,
        "gnss": scenario.sensors.gnss if scenario.sensors.preset == "realistic" else None,
        "policy_gnss": result.policy_gnss,
        "degradations": scenario.sensors.degradation_label(),
        **policy_fault_injection(scenario),
        "accelerator": scenario.accelerator.mode,
        "seed": scenario.seed,
        "episodes": len(episodes),
        "steps": len(steps),
        "interrupted": result.interrupted,
        "status": "failed"
        if getattr(result, "error", None)
        else ("interrupted" if result.interrupted else "completed"),
        "error": getattr(result, "error", None),
        "success_rate": mean(episodes, "success"),
        "mean_path_cells_success": mean(ok, "path_cells"),
        "mean_path_m_success": mean(ok, "path_m"),
        "mean_steps_success": mean(ok, "steps"),
        "collisions": int(episodes["collisions"].sum()) if len(episodes) else 0,
        "deadline_misses": int(episodes["deadline_misses"].sum()) if len(episodes) else 0,
        "tracking_violations": int(episodes["tracking_violations"].sum()) if len(episodes) else 0,
        "constraint_violations": int(episodes["constraint_violations"].sum())
        if len(episodes)
        else 0,
        "energy_j": {
            key: float(episodes[key].sum()) if len(episodes) else 0.0
            for key in (
                "motion_energy_j",
                "sensing_energy_j",
                "inference_energy_j",
                "digital_inference_energy_j",
                "total_energy_j",
            )
        },
        "per_step": {
            key: mean(steps, key)
            for key in (
                "decision_latency_s",
                "setpoint_delay_s",
                "inference_energy_j",
                "inference_latency_s",
                "digital_inference_energy_j",
                "digital_inference_latency_s",
            )
        },
        "baseline": result.digital.to_dict(),
        "comparison": _comparison(result, steps),
        "host_inference_time_s": host_times(result.host_inference_s),
        "host_step_time_s": host_times(episodes["host_step_time_s"] if len(episodes) else []),
        "programming": programming_summary(result.ledger, result.repair),
        "programming_energy_j": result.ledger.energy_j["programming"],
        "ledger": result.ledger.to_dict(),
        "link": result.link_stats,
        "host_time_s_measured": result.host_time_s,
        "scenario_config": dataclasses.asdict(scenario),
        "versions": package_versions(RUN_PACKAGES),
        "command": command,
    }


def write_outputs(out: Path, scenario: Any, result: Any, env: Any, command: str) -> None:
    """Write (or rewrite) every output of the run so far, each atomically; ``command`` is the
    command line recorded in summary.json."""
    from cosim.master import EPISODE_COLUMNS, MOVER_COLUMNS, STEP_COLUMNS
    from cosim.report import render_report

    steps = pd.DataFrame(result.steps, columns=list(STEP_COLUMNS))
    episodes = pd.DataFrame(result.episodes, columns=list(EPISODE_COLUMNS))
    write_csv(out / "steps.csv", steps)
    write_csv(out / "episodes.csv", episodes)
    write_csv(out / "movers.csv", pd.DataFrame(result.movers, columns=list(MOVER_COLUMNS)))
    write_csv(out / "ledger.csv", _ledger_frame(result))
    summary = _summary(scenario, result, command)
    write_json(out / "summary.json", summary)
    world = env.world
    html = render_report(
        scenario=scenario,
        policy=result.policy,
        steps=steps,
        episodes=episodes,
        link_stats=result.link_stats,
        heights=world.heights,
        start=world.start,
        goal=world.goal,
        interrupted=result.interrupted,
        summary=summary,
    )
    atomic_write(out / "report.html", lambda tmp: tmp.write_text(html, encoding="utf-8"))


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, run the scenario, write its outputs; return the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        for line in error.problems:
            sys.stderr.write(f"error: {line}\n")
        return 2
    overrides = {
        k: v for k, v in (("episodes", args.episodes), ("seed", args.seed)) if v is not None
    }
    scenario = dataclasses.replace(scenario, **overrides)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    command = " ".join(["python -m cosim.run", *argv])
    with output_folder(args.out or Path("runs") / f"{scenario.name}-{stamp}") as out:
        return fly(scenario, out, command, in_process=args.in_process, quiet=args.quiet)


def fly(
    scenario: Any, out: Path, command: str, *, in_process: bool = False, quiet: bool = False
) -> int:
    """Fly ``scenario`` and write its outputs into the existing folder ``out``; the exit
    status (0 done, 2 the scenario asks for something impossible, 1 runtime failure, 130
    interrupted). ``command`` is recorded in summary.json."""
    from tqdm import tqdm

    from cosim.master import CoSimulation

    tlog_part = out / ".flight.tlog.part"
    sim: CoSimulation | None = None

    def episode_done(result: Any) -> None:
        assert sim is not None  # called by sim.run()
        write_outputs(out, scenario, result, sim.env, command)

    bar = tqdm(
        total=scenario.episodes * scenario.max_steps,
        disable=True if quiet else None,  # None: off when stderr is not a terminal
        unit="step",
        desc=scenario.name,
        leave=False,
    )
    try:
        sim = CoSimulation(
            scenario,
            tlog_part,
            in_process=in_process,
            on_step=bar.update,
            on_episode=episode_done,
        )
        result = sim.run()
    except ValueError as exc:  # the scenario asks for something impossible (PolicyUnavailable)
        bar.close()
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except (RuntimeError, OSError) as exc:
        bar.close()
        sys.stderr.write(f"error: run failed: {exc}\n")
        partial = getattr(sim, "result", None)
        if (
            sim is not None and partial is not None and partial.episodes
        ):  # mark the finished episodes' outputs
            partial.error = str(exc)
            write_outputs(out, scenario, partial, sim.env, command)
        return 1
    finally:
        if tlog_part.exists():
            os.replace(tlog_part, out / "flight.tlog")
    bar.close()
    write_outputs(out, scenario, result, sim.env, command)
    if not quiet:
        rate = pd.DataFrame(result.episodes)["success"].mean() if result.episodes else float("nan")
        print(
            f"{scenario.name}: {len(result.episodes)} episode(s), success {rate:.0%}; "
            f"outputs in {out}"
        )
        print(comparison_line(result))
    return 130 if result.interrupted else 0


def _interrupt(_signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt  # SIGTERM ends the run as Ctrl-C does: cleaned up, outputs kept


if __name__ == "__main__":
    import signal

    signal.signal(signal.SIGTERM, _interrupt)
    sys.exit(run_cli(main))
