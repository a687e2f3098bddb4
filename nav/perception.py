"""``python -m nav.perception``: the perception study of the paper's Table 3, plus degraded runs.

For single (LiDAR), dual (LiDAR + vision) and multi-modal (all four sensors, three-level fusion)
sensing, the drone flies the same trajectories and the study compares, every step, the occupancy
patch of the observation (the fused local map the agent sees, registered at the estimated pose)
with the true occupancy around the true pose. An episode's IoU is pooled over its steps,
``sum_t |E_t and T_t| / sum_t |E_t or T_t|`` (a per-step ratio is 0 or 1 on the many steps whose
true patch is empty, so averaging ratios would mostly count those); the table reports the mean
and the sample variance of episode IoUs. ``iou`` counts unknown voxels as free; ``iou_known``
keeps only voxels the map has evidence for (voxels no sensor can see, such as the inside of a
building, then do not count). Degraded runs (vision
occluded, GPS drifting) compare adaptive (residual-based) with fixed (noise-model) weights.

Trajectories
    The paper keeps the decision maker fixed and changes only the perception source; here the
    decision maker is a scripted pilot so that every scheme flies exactly the same path: it
    takes the move that most reduces the breadth-first-search distance to the goal on the true
    static map, and with probability ``--explore`` a random move instead (its own random stream,
    seeded per episode, separate from the sensors'). Episode ``k`` uses seed ``S + k`` for both.

Outputs in ``--out DIR``
    ``episodes.csv``: one row per run and episode, columns :data:`EPISODE_COLUMNS`.
    ``steps.csv``: one row per run, episode and step, columns :data:`STEP_COLUMNS`.
    ``perception.png``: IoU per run (mean and standard deviation) and the fusion weights and
    pose error over time in the degraded runs.
    ``summary.json``: per run ``iou_mean``, ``iou_var`` (sample variance over episodes), weights
    and pose error, the Table 3 comparison with the paper's values, and the degraded-run
    comparisons: IoU, weight and pose error in the degradation's window, and the pose error
    over the :data:`AFTER_STEPS` steps after it (how fast the estimate recovers).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from memcosim.cli import (
    OneLineParser,
    finite_float,
    nonnegative_int,
    positive_int,
    run_cli,
    unit_interval,
)
from memcosim.outputs import prepare_out_dir, write_csv, write_figure, write_json
from nav.env import UAVGridEnv
from nav.fusion import iou
from nav.sensors import Degradations
from nav.world import ACTION_DELTAS, bfs_distances

#: The paper's Table 3 (average IoU and IoU variance per sensing scheme).
PAPER_TABLE3 = {
    "single": {"iou_mean": 0.9092, "iou_var": 0.003441},
    "dual": {"iou_mean": 0.9782, "iou_var": 0.000355},
    "multi": {"iou_mean": 0.9782, "iou_var": 0.000354},
}

EPISODE_COLUMNS = (
    "run",
    "sensing",
    "fusion",
    "degradation",
    "episode",
    "seed",
    "steps",
    "reached_goal",
    "iou",
    "iou_known",
    "map_iou",
    "pose_error_m",
    "w_lidar",
    "w_vision",
    "w_gps",
    "w_imu",
)
STEP_COLUMNS = (
    "run",
    "episode",
    "t",
    "patch_iou",
    "intersection",
    "union",
    "intersection_known",
    "union_known",
    "pose_error_m",
    "w_lidar",
    "w_vision",
    "w_gps",
    "w_imu",
    "vision_occluded",
)


@dataclass(frozen=True)
class Run:
    """One configuration of the study."""

    name: str
    sensing: str
    fusion: str
    degradation: str  # "none", "vision_occluded" or "gps_drift"


#: Steps after a degradation window over which the recovery of the pose is averaged.
AFTER_STEPS = 20

#: The runs, in the order of the outputs.
RUNS = (
    Run("single", "single", "adaptive", "none"),
    Run("dual", "dual", "adaptive", "none"),
    Run("multi", "multi", "adaptive", "none"),
    Run("multi_fixed", "multi", "fixed", "none"),
    Run("occluded_adaptive", "multi", "adaptive", "vision_occluded"),
    Run("occluded_fixed", "multi", "fixed", "vision_occluded"),
    Run("gps_drift_adaptive", "multi", "adaptive", "gps_drift"),
    Run("gps_drift_fixed", "multi", "fixed", "gps_drift"),
)


class Pilot:
    """Greedy descent of the BFS distance to the goal, with random exploration moves."""

    def __init__(self, env: UAVGridEnv, explore: float) -> None:
        w = env.world
        self.dist = bfs_distances(w.occupancy, w.goal)
        self.explore = float(explore)
        self.shape = w.shape

    def act(self, pos: Sequence[int], rng: np.random.Generator) -> int:
        """The next action from voxel ``pos``."""
        if rng.random() < self.explore:
            return int(rng.integers(len(ACTION_DELTAS)))
        best, best_d = 0, None
        for a, (dx, dy, dz) in enumerate(ACTION_DELTAS):
            n = (pos[0] + dx, pos[1] + dy, pos[2] + dz)
            if all(0 <= v < s for v, s in zip(n, self.shape, strict=True)):
                d = int(self.dist[n])
                if d >= 0 and (best_d is None or d < best_d):
                    best, best_d = a, d
        return best


def _degradations(kind: str, args: argparse.Namespace) -> Degradations:
    if kind == "vision_occluded":
        return Degradations(vision_occluded=((args.occlusion[0], args.occlusion[1]),))
    if kind == "gps_drift":
        return Degradations(
            gps_drift=((args.drift[0], args.drift[1]),),
            gps_drift_m_per_step=(args.drift_rate, 0.0, 0.0),
        )
    return Degradations()


def run_episode(
    env: UAVGridEnv, pilot: Pilot, seed: int
) -> tuple[dict[str, float], list[dict[str, float]]]:
    """Fly one episode; returns its summary row and its step rows (without run labels)."""
    _, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    c = env.world.cell_size_m
    rows: list[dict[str, float]] = []

    def record(info: dict) -> None:
        true_m = (np.array(info["pose"], dtype=float) + 0.5) * c
        inter, union = env.observation_overlap()
        inter_k, union_k = env.observation_overlap(known_only=True)
        w = info["fusion_weights"]
        rows.append(
            {
                "t": info["t"],
                "patch_iou": 1.0 if union == 0 else inter / union,
                "intersection": inter,
                "union": union,
                "intersection_known": inter_k,
                "union_known": union_k,
                "pose_error_m": float(np.linalg.norm(info["pose_estimate_m"] - true_m)),
                "w_lidar": w["lidar"],
                "w_vision": w["vision"],
                "w_gps": w["gps"],
                "w_imu": w["imu"],
                "vision_occluded": bool(info["vision_occluded"]),
            }
        )

    record(info)
    reached = False
    while True:
        _obs, _, terminated, truncated, info = env.step(pilot.act(info["pose"], rng))
        record(info)
        if terminated or truncated:
            reached = bool(info["events"]["goal"])
            break
    # IoU of the whole fused map against the truth, over the voxels that were ever observed
    observed = (
        env.occupancy.fused.log_odds[env.occupancy.fused.inside].reshape(env.world.shape) != 0
    )
    truth = env.world.occupancy_at(env.state.t)
    frame = pd.DataFrame(rows)
    summary = {
        "steps": int(env.state.t),
        "reached_goal": reached,
        "iou": _pooled(frame["intersection"], frame["union"]),
        "iou_known": _pooled(frame["intersection_known"], frame["union_known"]),
        "map_iou": iou(env.occupancy.fused.occupied(), truth, observed),
        "pose_error_m": float(frame["pose_error_m"].mean()),
        **{k: float(frame[k].mean()) for k in ("w_lidar", "w_vision", "w_gps", "w_imu")},
    }
    return summary, rows


def _pooled(intersection: pd.Series, union: pd.Series) -> float:
    total = int(union.sum())
    return 1.0 if total == 0 else int(intersection.sum()) / total


def _pooled_rows(rows: pd.DataFrame) -> float:
    return _pooled(rows["intersection"], rows["union"])


def _variance(values: pd.Series) -> float:
    return float(values.var(ddof=1)) if len(values) > 1 else 0.0


def _figure(episodes: pd.DataFrame, steps: pd.DataFrame, args: argparse.Namespace):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    names = [r.name for r in RUNS]
    stats = episodes.groupby("run")["iou"].agg(["mean", "std"]).reindex(names)
    ax = axes[0]
    ax.bar(
        range(len(names)), stats["mean"], yerr=stats["std"].fillna(0.0), color="tab:blue", capsize=3
    )
    for name, ref in PAPER_TABLE3.items():
        ax.plot(names.index(name), ref["iou_mean"], "k_", markersize=18, mew=2)
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("observation IoU (mean over episodes)")
    ax.set_ylim(max(0.0, float(stats["mean"].min()) - 0.15), 1.0)
    ax.set_title("Perception accuracy (black: paper Table 3)")

    mean = steps.groupby(["run", "t"]).mean(numeric_only=True)
    ax = axes[1]
    for run, column, style in (
        ("occluded_adaptive", "w_vision", "tab:orange"),
        ("occluded_fixed", "w_vision", "tab:gray"),
        ("gps_drift_adaptive", "w_gps", "tab:green"),
        ("gps_drift_fixed", "w_gps", "k"),
    ):
        if run in mean.index.get_level_values(0):
            series = mean.loc[run][column]
            ax.plot(series.index, series.values, color=style, label=f"{run}: {column}")
    ax.axvspan(*args.occlusion, color="tab:orange", alpha=0.08)
    ax.axvspan(*args.drift, color="tab:green", alpha=0.08)
    ax.set_xlabel("step")
    ax.set_ylabel("data-level weight")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title("Weights under degradation (shaded: windows)")

    ax = axes[2]
    for run, style in (
        ("gps_drift_adaptive", "tab:green"),
        ("gps_drift_fixed", "k"),
        ("multi", "tab:blue"),
    ):
        if run in mean.index.get_level_values(0):
            series = mean.loc[run]["pose_error_m"]
            ax.plot(series.index, series.values, color=style, label=run)
    ax.axvspan(*args.drift, color="tab:green", alpha=0.08)
    ax.set_xlabel("step")
    ax.set_ylabel("pose error [m]")
    ax.legend(fontsize=7)
    ax.set_title("Pose error, GPS drift")
    fig.tight_layout()
    return fig


def build_parser() -> argparse.ArgumentParser:
    """The ``nav.perception`` command-line parser."""
    parser = OneLineParser(prog="python -m nav.perception", description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=positive_int, default=20, help="episodes per run [20]")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="base seed [0]")
    parser.add_argument("--out", required=True, help="output folder (created if absent)")
    parser.add_argument("--map", default=None, help="bundled map name or height-map file [default]")
    parser.add_argument("--dynamic", action="store_true", help="add the Table 7 dynamic obstacles")
    parser.add_argument("--max-steps", type=positive_int, default=128, help="episode cap [128]")
    parser.add_argument(
        "--explore", type=unit_interval, default=0.2, help="random-move probability [0.2]"
    )
    parser.add_argument(
        "--occlusion",
        type=nonnegative_int,
        nargs=2,
        default=(10, 40),
        metavar=("K1", "K2"),
        help="vision occluded for steps [K1, K2) [10 40]",
    )
    parser.add_argument(
        "--drift",
        type=nonnegative_int,
        nargs=2,
        default=(10, 40),
        metavar=("K1", "K2"),
        help="GPS drifting for steps [K1, K2) [10 40]",
    )
    parser.add_argument(
        "--drift-rate", type=finite_float, default=0.1, help="GPS drift [m/step] along x [0.1]"
    )
    parser.add_argument(
        "--runs", nargs="+", choices=[r.name for r in RUNS], help="subset of runs [all]"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or final message")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study and write its outputs; returns the exit status."""
    args = build_parser().parse_args(argv)
    for name in ("occlusion", "drift"):
        k1, k2 = getattr(args, name)
        if k1 > k2:
            raise ValueError(f"--{name}: K1 = {k1} must be <= K2 = {k2}")
    out = prepare_out_dir(args.out)
    runs = [r for r in RUNS if args.runs is None or r.name in args.runs]
    show = not args.quiet and sys.stderr.isatty()
    from tqdm import tqdm

    bar = tqdm(total=len(runs) * args.episodes, disable=not show, desc="perception", unit="ep")
    episode_rows, step_rows = [], []
    t0 = time.perf_counter()
    for run in runs:
        env = UAVGridEnv(
            height_map=args.map,
            dynamic=args.dynamic,
            sensing=run.sensing,
            fusion=run.fusion,
            degradations=_degradations(run.degradation, args),
            max_episode_steps=args.max_steps,
        )
        pilot = Pilot(env, args.explore)
        for k in range(args.episodes):
            seed = args.seed + k
            summary, rows = run_episode(env, pilot, seed)
            labels = {
                "run": run.name,
                "sensing": run.sensing,
                "fusion": run.fusion,
                "degradation": run.degradation,
            }
            episode_rows.append({**labels, "episode": k, "seed": seed, **summary})
            step_rows.extend({"run": run.name, "episode": k, **r} for r in rows)
            bar.update()
    bar.close()
    episodes = pd.DataFrame(episode_rows, columns=list(EPISODE_COLUMNS))
    steps = pd.DataFrame(step_rows, columns=list(STEP_COLUMNS))
    write_csv(out / "episodes.csv", episodes)
    write_csv(out / "steps.csv", steps)
    write_figure(out / "perception.png", _figure(episodes, steps, args))

    per_run = {}
    for run in runs:
        e = episodes[episodes["run"] == run.name]
        per_run[run.name] = {
            "sensing": run.sensing,
            "fusion": run.fusion,
            "degradation": run.degradation,
            "iou_mean": float(e["iou"].mean()),
            "iou_var": _variance(e["iou"]),
            "iou_known_mean": float(e["iou_known"].mean()),
            "iou_known_var": _variance(e["iou_known"]),
            "map_iou_mean": float(e["map_iou"].mean()),
            "pose_error_m": float(e["pose_error_m"].mean()),
            "goal_rate": float(e["reached_goal"].mean()),
            "weights": {k: float(e[f"w_{k}"].mean()) for k in ("lidar", "vision", "gps", "imu")},
        }
    summary: dict = {
        "study": "perception",
        "seed": args.seed,
        "episodes": args.episodes,
        "map": env.world.name,
        "dynamic": bool(args.dynamic),
        "explore": args.explore,
        "max_steps": args.max_steps,
        "occlusion_window": list(args.occlusion),
        "drift_window": list(args.drift),
        "drift_rate_m_per_step": args.drift_rate,
        "iou_definition": "IoU of the observation's occupancy patch (estimate > 0.5) against the "
        "true occupancy around the true voxel, in-grid voxels, pooled over an episode's steps "
        "(sum of intersections / sum of unions); iou: unknown voxels count as free; iou_known: "
        "only voxels the map has evidence for; *_mean / *_var: mean and sample variance over "
        "episodes",
        "runs": per_run,
        "elapsed_s": time.perf_counter() - t0,
    }
    if all(name in per_run for name in PAPER_TABLE3):
        keys = ("iou_mean", "iou_var", "iou_known_mean", "iou_known_var")
        ours = {name: {k: per_run[name][k] for k in keys} for name in PAPER_TABLE3}
        single = per_run["single"]
        summary["table3"] = {
            "ours": ours,
            "paper": PAPER_TABLE3,
            "multi_vs_single_iou_gain_pct": 100.0
            * (per_run["multi"]["iou_mean"] / single["iou_mean"] - 1.0),
            "multi_vs_single_var_reduction_pct": (
                100.0 * (1.0 - per_run["multi"]["iou_var"] / single["iou_var"])
                if single["iou_var"] > 0
                else None
            ),
            "paper_multi_vs_single_iou_gain_pct": 100.0 * (0.9782 / 0.9092 - 1.0),
        }
    for kind, adaptive, fixed in (
        ("vision_occluded", "occluded_adaptive", "occluded_fixed"),
        ("gps_drift", "gps_drift_adaptive", "gps_drift_fixed"),
    ):
        if adaptive in per_run and fixed in per_run:
            window = args.occlusion if kind == "vision_occluded" else args.drift
            during = steps[(steps["t"] >= window[0]) & (steps["t"] < window[1])]
            after = steps[(steps["t"] >= window[1]) & (steps["t"] < window[1] + AFTER_STEPS)]
            sensor = "w_vision" if kind == "vision_occluded" else "w_gps"
            summary.setdefault("degraded", {})[kind] = {
                "iou_mean_adaptive": per_run[adaptive]["iou_mean"],
                "iou_mean_fixed": per_run[fixed]["iou_mean"],
                "window": list(window),
                "iou_in_window_adaptive": _pooled_rows(during[during["run"] == adaptive]),
                "iou_in_window_fixed": _pooled_rows(during[during["run"] == fixed]),
                f"{sensor}_in_window_adaptive": float(
                    during[during["run"] == adaptive][sensor].mean()
                ),
                f"{sensor}_in_window_fixed": float(during[during["run"] == fixed][sensor].mean()),
                "pose_error_in_window_adaptive_m": float(
                    during[during["run"] == adaptive]["pose_error_m"].mean()
                ),
                "pose_error_in_window_fixed_m": float(
                    during[during["run"] == fixed]["pose_error_m"].mean()
                ),
                "pose_error_after_window_adaptive_m": float(
                    after[after["run"] == adaptive]["pose_error_m"].mean()
                ),
                "pose_error_after_window_fixed_m": float(
                    after[after["run"] == fixed]["pose_error_m"].mean()
                ),
            }
    write_json(out / "summary.json", summary)
    if not args.quiet:
        lines = [
            f"{name:20s} IoU {r['iou_mean']:.4f} (var {r['iou_var']:.6f})  "
            f"known-voxel IoU {r['iou_known_mean']:.4f} (var {r['iou_known_var']:.6f})"
            for name, r in per_run.items()
        ]
        print("\n".join(lines))
        print(f"perception: wrote {', '.join(sorted(p.name for p in out.iterdir()))} to {out}")
    return 0


def cli(argv: Sequence[str] | None = None) -> int:
    """Entry point: :func:`main` with one-line errors and exit status 2 on bad input."""
    return run_cli(main, argv)


if __name__ == "__main__":
    sys.exit(cli())
