"""``python -m nav.perception``: the perception study of the paper's Table 3, plus degraded runs.

Sensor presets (``--sensors``, :data:`nav.sensors.SENSOR_PRESETS`)
    ``realistic`` (default): the sensors of :mod:`nav.sensors.realistic`, the runs
    :data:`REALISTIC_RUNS` (every sensing mode clean and under each degradation: LiDAR in fog,
    camera frames lost to glare, GNSS multipath drift) on the static and the dynamic map
    (``--maps``). ``table1``: the environment's default sensors and the runs :data:`RUNS`
    (adaptive against fixed data-level weights), on the static map unless ``--maps`` says.

Common voxel mask
    Every mode is also scored over the same voxels: the *common mask* of an episode is what the
    full suite (LiDAR and vision, noise-free, undegraded;
    :meth:`nav.env.UAVGridEnv.visible_voxels`) could observe from the flown trajectory, minus
    voxels a dynamic obstacle occupied during the episode (their truth changes; they are scored
    by the dynamic-class score). The modes fly the same trajectories, so the mask is the same
    for all of them. ``iou_common`` is the IoU of the episode's final map (probability > 0.5,
    evidence registered at the mode's own pose estimate) against the static truth over the
    mask; ``coverage`` the fraction of the mask the map has any evidence for;
    ``lidar_unique`` / ``vision_unique`` the fraction of the mask's occupied voxels that only
    that sensor could see. ``iou_common_true_pose`` / ``coverage_true_pose`` (realistic
    preset): the same for the same scans registered at the true voxel, the sensing without the
    pose error. ``dynamic_iou`` pools, over the steps, the observation's dynamic
    flags (at the estimated voxel) against the true dynamic plan cells around the true voxel.

For single (LiDAR), dual (LiDAR + vision) and multi-modal (all four sensors, three-level fusion)
sensing, the drone flies the same trajectories and the study compares, every step, the occupancy
patch of the observation (the fused local map the agent sees, registered at the estimated pose)
with the true occupancy around the true pose. An episode's IoU is pooled over its steps,
``sum_t |E_t and T_t| / sum_t |E_t or T_t|`` (a per-step ratio is 0 or 1 on the many steps whose
true patch is empty, so averaging ratios would mostly count those); the table reports the mean
and the sample variance of episode IoUs. ``iou`` counts unknown voxels as free; ``iou_known``
keeps only voxels the map has evidence for (voxels no sensor can see, such as the inside of a
building, then do not count). With ``table1`` the degraded runs (vision occluded, GPS
drifting) compare adaptive (residual-based) with fixed (noise-model) weights.

Trajectories
    The paper keeps the decision maker fixed and changes only the perception source; here the
    decision maker is a scripted pilot so that every scheme flies exactly the same path: it
    takes the move that most reduces the breadth-first-search distance to the goal on the true
    static map, and with probability ``--explore`` a random move instead (its own random stream,
    seeded per episode, separate from the sensors'). Episode ``k`` uses seed ``S + k`` for both.

Outputs in ``--out DIR``
    ``episodes.csv``: one row per run and episode, columns :data:`EPISODE_COLUMNS`.
    ``steps.csv``: one row per run, episode and step, columns :data:`STEP_COLUMNS`.
    ``perception.png``: common-mask IoU per run (mean and 95 % interval) with the observation
    IoU, the fusion weights in the degraded ``table1`` runs, and the pose error over time.
    ``summary.json``: ``modes.{single,dual,multi}`` (the clean runs on the first map:
    ``iou_common``, ``coverage``, ``pose_error_m``, ``dynamic_iou``, each with ``*_ci95``, the
    95 % Student-t half-width over episodes), ``sensors.{lidar,vision}.unique_voxel_fraction``
    (over those runs' episodes), ``paired`` (per-episode differences between the modes with
    95 % intervals: the runs share trajectories and, in the realistic preset, the noise of the
    sensors they have in common), ``conditions`` (the same figures for every run); per run
    (``runs``) ``iou_mean``, ``iou_var`` (sample variance over episodes), weights and pose
    error; the Table 3 comparison with the paper's values; and, with ``table1``, the
    degraded-run comparisons: IoU, weight and pose error in the degradation's window, and the
    pose error over the :data:`AFTER_STEPS` steps after it (how fast the estimate recovers).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from accel.stats import mean_ci95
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
from nav.fusion import EvidenceFusion, iou
from nav.sensors import SENSOR_PRESETS, Degradations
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
    "map",
    "iou_common",
    "coverage",
    "mask_voxels",
    "lidar_unique",
    "vision_unique",
    "dynamic_iou",
    "iou_common_true_pose",
    "coverage_true_pose",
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
    degradation: str  # "none", "vision_occluded", "gps_drift" or "lidar_weather"
    dynamic: bool = False  # on the dynamic map (Table 7's obstacles)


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
#: Sensing modes compared, and the degradations of the realistic preset.
MODES = ("single", "dual", "multi")
REALISTIC_DEGRADATIONS = ("none", "lidar_weather", "vision_occluded", "gps_drift")
#: The runs of the ``realistic`` preset on one map: every mode, clean and degraded.
REALISTIC_RUNS = tuple(
    Run(mode if kind == "none" else f"{mode}_{kind}", mode, "adaptive", kind)
    for kind in REALISTIC_DEGRADATIONS
    for mode in MODES
)
#: Runs per sensor preset.
PRESET_RUNS = {"table1": RUNS, "realistic": REALISTIC_RUNS}


def plan_runs(preset: str, maps: Sequence[str], names: Sequence[str] | None) -> list[Run]:
    """The runs of ``preset`` on ``maps`` (``"static"``, ``"dynamic"``), restricted to the base
    run names ``names``; a run on the dynamic map is named ``<name>_dynamic``."""
    base = PRESET_RUNS[preset]
    known = {r.name for r in base}
    if names is not None:
        unknown = sorted(set(names) - known)
        if unknown:
            raise ValueError(
                f"--runs: {', '.join(unknown)} not a run of --sensors {preset} "
                f"(its runs: {', '.join(sorted(known))})"
            )
    out = []
    for m in dict.fromkeys(maps):
        for r in base:
            if names is None or r.name in names:
                dyn = m == "dynamic"
                name = f"{r.name}_dynamic" if dyn else r.name
                out.append(Run(name, r.sensing, r.fusion, r.degradation, dyn))
    return out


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
    if kind == "lidar_weather":
        return Degradations(lidar_weather=((args.weather[0], args.weather[1]),))
    return Degradations()


def run_episode(
    env: UAVGridEnv, pilot: Pilot, seed: int
) -> tuple[dict[str, Any], list[dict[str, float]]]:
    """Fly one episode; returns its summary row and its step rows (without run labels)."""
    _, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    c = env.world.cell_size_m
    rows: list[dict[str, float]] = []
    seen = {"lidar": np.zeros(env.world.shape, dtype=bool)}
    seen["vision"] = seen["lidar"].copy()
    dynamic_ever = np.zeros(env.world.shape[:2], dtype=bool)
    dyn_counts = [0, 0]
    # the same evidence registered at the true voxel: what the sensors give without pose error
    oracle = (
        EvidenceFusion(env.world.shape, env.suite.window, env.occupancy.sensors)
        if env.sensor_preset == "realistic"
        else None
    )

    def record(info: dict) -> None:
        true_m = (np.array(info["pose"], dtype=float) + 0.5) * c
        for name, mask in env.visible_voxels().items():
            seen[name] |= mask
        if oracle is not None:
            oracle.update(info["pose"], env.last_evidence)
        cells = info["dynamic_obstacles"]
        dynamic_ever[cells[:, 0], cells[:, 1]] = True
        d_inter, d_union = env.dynamic_overlap()
        dyn_counts[0] += d_inter
        dyn_counts[1] += d_union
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
    static = env.world.occupancy
    mask = (seen["lidar"] | seen["vision"]) & ~dynamic_ever[:, :, None]
    occupied_in_mask = static & mask
    n_occ = int(occupied_in_mask.sum())
    n_mask = int(mask.sum())
    summary: dict[str, Any] = {
        "steps": int(env.state.t),
        "reached_goal": reached,
        "iou": _pooled(frame["intersection"], frame["union"]),
        "iou_known": _pooled(frame["intersection_known"], frame["union_known"]),
        "map_iou": iou(env.occupancy.fused.occupied(), truth, observed),
        "pose_error_m": float(frame["pose_error_m"].mean()),
        **{k: float(frame[k].mean()) for k in ("w_lidar", "w_vision", "w_gps", "w_imu")},
        "map": "dynamic" if env.world.dynamic_obstacles else "static",
        "iou_common": iou(env.occupancy.fused.occupied(), static, mask),
        "coverage": float((observed & mask).sum()) / n_mask if n_mask else float("nan"),
        "mask_voxels": n_mask,
        "lidar_unique": float((occupied_in_mask & ~seen["vision"]).sum()) / n_occ
        if n_occ
        else float("nan"),
        "vision_unique": float((occupied_in_mask & ~seen["lidar"]).sum()) / n_occ
        if n_occ
        else float("nan"),
        "dynamic_iou": dyn_counts[0] / dyn_counts[1] if dyn_counts[1] else float("nan"),
        "iou_common_true_pose": float("nan")
        if oracle is None
        else iou(oracle.fused.occupied(), static, mask),
        "coverage_true_pose": float("nan")
        if oracle is None or not n_mask
        else float((oracle.observed() & mask).sum()) / n_mask,
    }
    return summary, rows


def _pooled(intersection: pd.Series, union: pd.Series) -> float:
    total = int(union.sum())
    return 1.0 if total == 0 else int(intersection.sum()) / total


def _pooled_rows(rows: pd.DataFrame) -> float:
    return _pooled(rows["intersection"], rows["union"])


def _common_scores(e: pd.DataFrame) -> dict[str, float | int]:
    """Mean and 95 % half-width over episodes of the common-mask scores of one run."""
    out: dict[str, float | int] = {}
    for key in (
        "iou_common",
        "coverage",
        "pose_error_m",
        "dynamic_iou",
        "iou_common_true_pose",
        "coverage_true_pose",
    ):
        m = mean_ci95(e[key])
        out[key] = m.mean
        out[f"{key}_ci95"] = m.ci95
    out["n_episodes"] = len(e)
    return out


def _contract(per_run: dict, episodes: pd.DataFrame) -> dict:
    """``modes`` (clean runs of single, dual, multi on the first map) and ``sensors`` (the
    unique-voxel fractions over those runs' episodes)."""
    keys: tuple[str, ...] = ("iou_common", "iou_common_ci95", "coverage", "coverage_ci95")
    keys += ("pose_error_m",)
    keys += ("pose_error_m_ci95", "dynamic_iou", "dynamic_iou_ci95", "n_episodes")
    keys += ("iou_common_true_pose", "iou_common_true_pose_ci95", "coverage_true_pose")
    keys += ("coverage_true_pose_ci95",)
    out: dict = {}
    clean = [r for r in per_run.values() if r["degradation"] == "none"]
    first_map = clean[0]["map"] if clean else None
    modes: dict[str, dict[str, Any]] = {}
    for name, r in per_run.items():
        if r["degradation"] == "none" and r["map"] == first_map and r["fusion"] == "adaptive":
            modes.setdefault(r["sensing"], {"run": name, **{k: r[k] for k in keys}})
    if modes:
        out["modes"] = modes
        rows = episodes[episodes["run"].isin([m["run"] for m in modes.values()])]
        out["sensors"] = {
            s: {
                "unique_voxel_fraction": mean_ci95(rows[f"{s}_unique"]).mean,
                "unique_voxel_fraction_ci95": mean_ci95(rows[f"{s}_unique"]).ci95,
            }
            for s in ("lidar", "vision")
        }
        # paired per-episode differences (same trajectories; single and dual share the GNSS
        # noise, dual and multi the LiDAR and camera noise)
        paired = {}
        for a, b in (("dual", "single"), ("multi", "dual"), ("multi", "single")):
            if a in modes and b in modes:
                ea = episodes[episodes["run"] == modes[a]["run"]].set_index("episode")
                eb = episodes[episodes["run"] == modes[b]["run"]].set_index("episode")
                diff = {}
                for key in ("iou_common", "coverage", "iou_common_true_pose", "coverage_true_pose"):
                    m = mean_ci95(ea[key] - eb[key])
                    diff[key] = m.mean
                    diff[f"{key}_ci95"] = m.ci95
                paired[f"{a}_minus_{b}"] = diff
        out["paired"] = paired
        out["conditions"] = {
            name: {"sensing": r["sensing"], "degradation": r["degradation"], "map": r["map"]}
            | {k: r[k] for k in keys}
            for name, r in per_run.items()
        }
    return out


def _variance(values: pd.Series) -> float:
    return float(values.var(ddof=1)) if len(values) > 1 else 0.0


def _figure(episodes: pd.DataFrame, steps: pd.DataFrame, args: argparse.Namespace) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    names = list(dict.fromkeys(episodes["run"]))
    cis = {n: mean_ci95(episodes[episodes["run"] == n]["iou_common"]) for n in names}
    ax = axes[0]
    ax.bar(
        range(len(names)),
        [cis[n].mean for n in names],
        yerr=[0.0 if np.isnan(cis[n].ci95) else cis[n].ci95 for n in names],
        color="tab:blue",
        capsize=3,
        label="common-mask IoU (final map), 95 % CI",
    )
    obs_iou = episodes.groupby("run")["iou"].mean().reindex(names)
    ax.plot(range(len(names)), obs_iou.values, "o", color="tab:orange", label="observation IoU")
    for name, ref in PAPER_TABLE3.items():
        if name in names:
            ax.plot(names.index(name), ref["iou_mean"], "k_", markersize=18, mew=2)
    ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("IoU [-]")
    ax.set_ylim(0.0, 1.0)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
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
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    ax.set_title("Weights under degradation (shaded: windows)")

    ax = axes[2]
    for run, style in (
        ("gps_drift_adaptive", "tab:green"),
        ("gps_drift_fixed", "k"),
        ("multi", "tab:blue"),
        ("multi_gps_drift", "tab:green"),
        ("single_gps_drift", "k"),
        ("single", "tab:gray"),
    ):
        if run in mean.index.get_level_values(0):
            series = mean.loc[run]["pose_error_m"]
            ax.plot(series.index, series.values, color=style, label=run)
    ax.axvspan(*args.drift, color="tab:green", alpha=0.08)
    ax.set_xlabel("step")
    ax.set_ylabel("pose error [m]")
    if ax.get_legend_handles_labels()[0]:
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
    parser.add_argument(
        "--sensors", choices=SENSOR_PRESETS, default="realistic", help="sensor preset [realistic]"
    )
    parser.add_argument(
        "--maps",
        nargs="+",
        choices=("static", "dynamic"),
        help="maps: static, and dynamic with Table 7's obstacles [realistic: both; table1: static]",
    )
    parser.add_argument("--dynamic", action="store_true", help="same as --maps dynamic")
    parser.add_argument("--max-steps", type=positive_int, default=128, help="episode cap [128]")
    parser.add_argument(
        "--explore", type=unit_interval, default=0.2, help="random-move probability [0.2]"
    )
    for option, what in (
        ("--occlusion", "vision occluded"),
        ("--drift", "GPS drifting"),
        ("--weather", "realistic LiDAR in fog"),
    ):  # each degradation's window of steps
        parser.add_argument(
            option,
            type=nonnegative_int,
            nargs=2,
            default=(10, 40),
            metavar=("K1", "K2"),
            help=f"{what} for steps [K1, K2) [10 40]",
        )
    parser.add_argument(
        "--drift-rate", type=finite_float, default=0.1, help="GPS drift [m/step] along x [0.1]"
    )
    parser.add_argument(
        "--runs",
        nargs="+",
        choices=sorted({r.name for runs in PRESET_RUNS.values() for r in runs}),
        help="subset of the preset's runs [all]",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or final message")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study and write its outputs; returns the exit status."""
    args = build_parser().parse_args(argv)
    for name in ("occlusion", "drift", "weather"):
        k1, k2 = getattr(args, name)
        if k1 > k2:
            raise ValueError(f"--{name}: K1 = {k1} must be <= K2 = {k2}")
    if args.dynamic and args.maps is not None:
        raise ValueError("--dynamic: give either --dynamic or --maps")
    maps = (
        args.maps
        if args.maps is not None
        else ["dynamic"]
        if args.dynamic
        else ["static", "dynamic"]
        if args.sensors == "realistic"
        else ["static"]
    )
    runs = plan_runs(args.sensors, maps, args.runs)
    out = prepare_out_dir(args.out)
    show = not args.quiet and sys.stderr.isatty()
    from tqdm import tqdm

    bar = tqdm(total=len(runs) * args.episodes, disable=not show, desc="perception", unit="ep")
    episode_rows: list[dict[str, Any]] = []
    step_rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for run in runs:
        env = UAVGridEnv(
            height_map=args.map,
            dynamic=run.dynamic,
            sensor_preset=args.sensors,
            sensing=run.sensing,
            fusion=run.fusion,
            degradations=_degradations(run.degradation, args),
            max_episode_steps=args.max_steps,
        )
        pilot = Pilot(env, args.explore)
        for k in range(args.episodes):
            seed = args.seed + k
            scores, rows = run_episode(env, pilot, seed)
            labels = {
                "run": run.name,
                "sensing": run.sensing,
                "fusion": run.fusion,
                "degradation": run.degradation,
            }
            episode_rows.append({**labels, "episode": k, "seed": seed, **scores})
            step_rows.extend({"run": run.name, "episode": k, **r} for r in rows)
            bar.update()
    bar.close()
    episodes = pd.DataFrame(episode_rows, columns=list(EPISODE_COLUMNS))
    steps = pd.DataFrame(step_rows, columns=list(STEP_COLUMNS))
    write_csv(out / "episodes.csv", episodes)
    write_csv(out / "steps.csv", steps)
    write_figure(out / "perception.png", _figure(episodes, steps, args))

    per_run: dict[str, dict[str, Any]] = {}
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
            "map": "dynamic" if run.dynamic else "static",
            **_common_scores(e),
            "pose_error_m": float(e["pose_error_m"].mean()),
            "goal_rate": float(e["reached_goal"].mean()),
            "weights": {k: float(e[f"w_{k}"].mean()) for k in ("lidar", "vision", "gps", "imu")},
        }
    summary: dict = {
        "study": "perception",
        "seed": args.seed,
        "episodes": args.episodes,
        "map": env.world.name,
        "sensor_preset": args.sensors,
        "maps": list(maps),
        "dynamic": maps == ["dynamic"],
        "weather_window": list(args.weather),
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
        "common_mask_definition": "voxels the full suite (LiDAR and vision, noise-free, "
        "undegraded) could observe from the flown trajectory, minus voxels a dynamic obstacle "
        "occupied; iou_common: final map (p > 0.5, registered at the mode's pose estimate) vs "
        "static truth over the mask; coverage: fraction of the mask with evidence; *_ci95: 95 % "
        "Student-t half-width over episodes",
        "runs": per_run,
        "elapsed_s": time.perf_counter() - t0,
    }
    summary.update(_contract(per_run, episodes))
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
            f"{name:28s} IoU {r['iou_mean']:.4f}  common-mask IoU {r['iou_common']:.4f} "
            f"+- {r['iou_common_ci95']:.4f}  coverage {r['coverage']:.3f}  "
            f"pose error {r['pose_error_m']:.3f} m  dynamic IoU {r['dynamic_iou']:.3f}"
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
