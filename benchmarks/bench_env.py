"""Environment speed: steps per second with all four sensors and fusion on, beside sensing off.

``python benchmarks/bench_env.py [--steps N] [--repeats R] [--env ID] [--json PATH]``

Both sensor presets are measured: ``table1`` (the env's default) and ``realistic``
(:mod:`nav.sensors.realistic`: 1,440 LiDAR beams and 600 camera rays per step, evidence fusion,
EKF). MiniGrid's ``MiniGrid-Dynamic-Obstacles-16x16-v0`` is measured in the same run when the
optional ``minigrid`` package is installed (skipped with a message otherwise).

Each configuration of ``nav/UAVGridDynamic-v0`` (by default) is stepped ``N`` times with uniformly
random actions (resetting at episode ends, resets included in the time), ``R`` times; the best
repeat is reported (the least disturbed by other load on the machine), with the median beside it.
Every configuration's rate is printed as a ratio to ``sensing="truth"`` (no sensors,
ground-truth observation) and, when MiniGrid is measured, to MiniGrid's rate. The goal (issue
#14) is a ratio: ``multi`` sensing with the ``table1`` preset (the env's default) at >= 2x
MiniGrid's steps/s; it is checked and reported, not asserted, and left unjudged without
MiniGrid. The realistic preset's ``multi`` ratio to MiniGrid is reported beside it.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import nav  # noqa: F401  (registers the environments)
from memcosim.outputs import write_benchmark_json
from memcosim.provenance import cpu_model

#: Configurations measured: (label, env kwargs).
CONFIGS = (
    ("sensing off (truth)", {"sensing": "truth"}),
    ("single (LiDAR)", {"sensing": "single"}),
    ("dual (LiDAR + vision)", {"sensing": "dual"}),
    ("multi (4 sensors, 3-level fusion)", {"sensing": "multi"}),
    ("multi + info['modality_states']", {"sensing": "multi", "modality_states": True}),
    ("realistic single", {"sensing": "single", "sensor_preset": "realistic"}),
    ("realistic dual", {"sensing": "dual", "sensor_preset": "realistic"}),
    ("realistic multi (EKF)", {"sensing": "multi", "sensor_preset": "realistic"}),
)
#: The optional baseline (``pip install 'memcosim[bench]'`` or ``pip install minigrid``).
MINIGRID_ID = "MiniGrid-Dynamic-Obstacles-16x16-v0"
#: Goal: ``multi`` (table1) steps/s over MiniGrid's, measured in the same run (issue #14).
GOAL_RATIO_TO_MINIGRID = 2.0
MULTI = "multi (4 sensors, 3-level fusion)"
REALISTIC_MULTI = "realistic multi (EKF)"


def measure(env_id: str, kwargs: dict, steps: int, seed: int) -> float:
    """Steps per second of ``steps`` random steps through ``gymnasium.make`` (wrappers included)."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = np.random.default_rng(seed).integers(0, env.action_space.n, size=steps)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - t0
    env.close()
    return steps / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=5000, help="steps per repeat [5000]")
    parser.add_argument("--repeats", type=int, default=5, help="repeats per configuration [5]")
    parser.add_argument("--env", default="nav/UAVGridDynamic-v0", help="environment id")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="write the results to this JSON file")
    parser.add_argument("--quick", action="store_true", help="500 steps, 2 repeats")
    args = parser.parse_args(argv)
    if args.quick:  # smaller defaults; options given explicitly still win
        parser.set_defaults(steps=500, repeats=2)
        args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")

    results = []
    try:
        import minigrid  # registers its ids

        minigrid_version: str | None = minigrid.__version__
        configs = (*CONFIGS, (f"MiniGrid {MINIGRID_ID}", {"env_id": MINIGRID_ID}))
    except ImportError:
        print(f"minigrid not installed: {MINIGRID_ID} skipped (pip install minigrid)")
        minigrid_version = None
        configs = CONFIGS
    for label, kwargs in configs:
        env_id = kwargs.get("env_id", args.env)
        if env_id != args.env:
            rates = [measure(env_id, {}, args.steps, args.seed + r) for r in range(args.repeats)]
            results.append(
                {
                    "config": label,
                    "kwargs": {"env_id": env_id},
                    "best_steps_per_s": max(rates),
                    "median_steps_per_s": statistics.median(rates),
                    "all_steps_per_s": rates,
                }
            )
            continue
        rates = [measure(args.env, kwargs, args.steps, args.seed + r) for r in range(args.repeats)]
        results.append(
            {
                "config": label,
                "kwargs": kwargs,
                "best_steps_per_s": max(rates),
                "median_steps_per_s": statistics.median(rates),
                "all_steps_per_s": rates,
            }
        )
    base = results[0]["best_steps_per_s"]
    by_label = {r["config"]: r for r in results}
    baseline = by_label.get(f"MiniGrid {MINIGRID_ID}")
    mg_rate = None if baseline is None else baseline["best_steps_per_s"]
    print(f"CPU: {cpu_model()} (absolute figures are this CPU's; ratios travel)")
    print(f"{args.env}: {args.steps} random steps x {args.repeats} repeats (best / median steps/s)")
    for r in results:
        r["ratio_to_sensing_off"] = r["best_steps_per_s"] / base
        line = (
            f"  {r['config']:36s} {r['best_steps_per_s']:9.0f} / {r['median_steps_per_s']:9.0f}"
            f"   {r['ratio_to_sensing_off']:.3f} x sensing off"
        )
        if mg_rate is not None:
            r["ratio_to_minigrid"] = r["best_steps_per_s"] / mg_rate
            line += f"   {r['ratio_to_minigrid']:.3f} x MiniGrid"
        print(line)
    multi = by_label[MULTI]["best_steps_per_s"]
    realistic = by_label[REALISTIC_MULTI]["best_steps_per_s"]
    print(f"realistic multi vs table1 multi: {realistic / multi:.3f} x")
    payload = {
        "env_id": args.env,
        "steps": args.steps,
        "repeats": args.repeats,
        "goal_ratio_to_minigrid": GOAL_RATIO_TO_MINIGRID,
        "minigrid_version": minigrid_version,
        "results": results,
    }
    if mg_rate is None:
        print(f"goal >= {GOAL_RATIO_TO_MINIGRID:g} x MiniGrid with multi sensing: not judged")
        payload["goal_met"] = None
    else:
        ratio, real_ratio = multi / mg_rate, realistic / mg_rate
        met = ratio >= GOAL_RATIO_TO_MINIGRID
        print(
            f"goal >= {GOAL_RATIO_TO_MINIGRID:g} x MiniGrid with multi sensing (table1): "
            f"{'met' if met else 'NOT met'} ({ratio:.2f} x); realistic multi {real_ratio:.2f} x"
        )
        payload.update(
            goal_met=met,
            multi_ratio_to_minigrid=ratio,
            realistic_multi_ratio_to_minigrid=real_ratio,
        )
    if args.json:
        write_benchmark_json(args.json, "bench_env", payload)
    return 0


if __name__ == "__main__":
    sys.exit(main())
