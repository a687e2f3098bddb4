"""The perception study (Table 3 and degraded runs): outputs, their columns, the comparisons."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from nav.env import UAVGridEnv
from nav.perception import (
    AFTER_STEPS,
    EPISODE_COLUMNS,
    RUNS,
    STEP_COLUMNS,
    Pilot,
    cli,
    main,
    run_episode,
)
from nav.world import bfs_path_length


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("perception")
    argv = ["--sensors", "table1", "--episodes", "3", "--seed", "5", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    return out


def test_outputs_and_their_columns(study):
    assert sorted(p.name for p in study.iterdir()) == [
        "episodes.csv",
        "perception.png",
        "steps.csv",
        "summary.json",
    ]
    episodes = pd.read_csv(study / "episodes.csv")
    steps = pd.read_csv(study / "steps.csv")
    assert tuple(episodes.columns) == EPISODE_COLUMNS and tuple(steps.columns) == STEP_COLUMNS
    assert len(episodes) == 3 * len(RUNS)
    assert set(episodes["run"]) == {r.name for r in RUNS}
    assert episodes["seed"].tolist()[:3] == [5, 6, 7]
    # the episode IoU is pooled from the step rows
    first = steps[(steps["run"] == "single") & (steps["episode"] == 0)]
    pooled = first["intersection"].sum() / first["union"].sum()
    assert episodes.iloc[0]["iou"] == pytest.approx(pooled)
    assert ((episodes["iou"] >= 0) & (episodes["iou"] <= 1)).all()
    assert (study / "perception.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_summary_has_table3_beside_the_paper_and_the_degraded_comparisons(study):
    summary = json.loads((study / "summary.json").read_text())
    table = summary["table3"]
    assert table["paper"]["single"] == {"iou_mean": 0.9092, "iou_var": 0.003441}
    episodes = pd.read_csv(study / "episodes.csv")
    for name in ("single", "dual", "multi"):
        values = episodes[episodes["run"] == name]["iou"]
        assert table["ours"][name]["iou_mean"] == pytest.approx(values.mean())
        assert table["ours"][name]["iou_var"] == pytest.approx(values.var(ddof=1))
    degraded = summary["degraded"]
    # adaptive weights: the occluded camera loses weight and the map stays better
    occ = degraded["vision_occluded"]
    assert occ["w_vision_in_window_adaptive"] < 0.5 * occ["w_vision_in_window_fixed"]
    assert occ["iou_in_window_adaptive"] > occ["iou_in_window_fixed"] + 0.1
    drift = degraded["gps_drift"]
    assert drift["w_gps_in_window_adaptive"] < 0.1 < drift["w_gps_in_window_fixed"]
    assert drift["pose_error_in_window_adaptive_m"] < 0.5 < drift["pose_error_in_window_fixed_m"]
    # the recovery after the drift: the pose error over the steps after the window
    steps = pd.read_csv(study / "steps.csv")
    end = drift["window"][1]
    after = steps[(steps["t"] >= end) & (steps["t"] < end + AFTER_STEPS)]
    for method in ("adaptive", "fixed"):
        rows = after[after["run"] == f"gps_drift_{method}"]
        expected = rows["pose_error_m"].mean()
        assert drift[f"pose_error_after_window_{method}_m"] == pytest.approx(expected)
    # the reacquired GPS brings the estimate back: no worse than with fixed weights
    assert drift["pose_error_after_window_adaptive_m"] <= drift["pose_error_after_window_fixed_m"]


def test_same_seed_same_study(study, tmp_path):
    assert (
        main(
            [
                "--sensors",
                "table1",
                "--episodes",
                "3",
                "--seed",
                "5",
                "--out",
                str(tmp_path),
                "--quiet",
                "--runs",
                "single",
                "gps_drift_fixed",
            ]
        )
        == 0
    )
    a = pd.read_csv(study / "episodes.csv").set_index(["run", "episode"])
    b = pd.read_csv(tmp_path / "episodes.csv").set_index(["run", "episode"])
    pd.testing.assert_frame_equal(a.loc[b.index], b)


def test_the_pilot_without_exploration_flies_an_optimal_path():
    env = UAVGridEnv(sensing="truth", max_episode_steps=200)
    summary, rows = run_episode(env, Pilot(env, explore=0.0), seed=0)
    assert summary["reached_goal"]
    assert summary["steps"] == bfs_path_length(env.world.occupancy, env.world.start, env.world.goal)
    assert len(rows) == summary["steps"] + 1 and summary["iou"] == 1.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--episodes", "0"], "--episodes"),
        (["--occlusion", "9", "3"], "--occlusion: K1 = 9 must be <= K2 = 3"),
        (["--explore", "1.5"], "--explore"),
        (["--runs", "everything"], "--runs"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, message, tmp_path, capsys):
    try:
        code = cli([*argv, "--out", str(tmp_path)])  # a bad value found after parsing returns 2
    except SystemExit as exc:  # argparse's errors exit from the parser
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_ground_truth_map_iou_is_computed_over_observed_voxels():
    env = UAVGridEnv(sensing="single")
    summary, _ = run_episode(env, Pilot(env, explore=0.2), seed=1)
    assert 0.5 < summary["map_iou"] <= 1.0
    assert np.isfinite(summary["pose_error_m"]) and summary["w_lidar"] == 1.0


# ============================================================================ realistic preset
from nav.perception import REALISTIC_RUNS, plan_runs  # noqa: E402


@pytest.fixture(scope="module")
def realistic(tmp_path_factory):
    out = tmp_path_factory.mktemp("perception_realistic")
    argv = ["--episodes", "3", "--seed", "2", "--out", str(out), "--quiet"]
    assert main([*argv, "--runs", "single", "dual", "multi", "--maps", "static", "dynamic"]) == 0
    return out


def test_realistic_summary_meets_the_contract(realistic):
    summary = json.loads((realistic / "summary.json").read_text())
    assert summary["sensor_preset"] == "realistic"
    episodes = pd.read_csv(realistic / "episodes.csv")
    for mode in ("single", "dual", "multi"):
        m = summary["modes"][mode]
        assert m.keys() >= {"iou_common", "iou_common_ci95", "coverage", "pose_error_m"}
        rows = episodes[episodes["run"] == mode]
        assert m["iou_common"] == pytest.approx(rows["iou_common"].mean())
        assert 0 <= m["coverage"] <= 1 and m["iou_common_ci95"] >= 0
    for sensor in ("lidar", "vision"):
        frac = summary["sensors"][sensor]["unique_voxel_fraction"]
        assert 0 < frac < 1  # on the default map each sensor sees voxels the other cannot
    for mode in ("single", "dual", "multi"):  # the sensing without the pose error
        m = summary["modes"][mode]
        assert 0 <= m["iou_common_true_pose"] <= 1 and 0 <= m["coverage_true_pose"] <= 1
    assert set(summary["conditions"]) == {
        f"{m}{s}" for m in ("single", "dual", "multi") for s in ("", "_dynamic")
    }


def test_every_mode_is_scored_on_the_same_mask(realistic):
    episodes = pd.read_csv(realistic / "episodes.csv")
    for _, group in episodes.groupby(["map", "episode"]):
        assert group["mask_voxels"].nunique() == 1 and group["steps"].nunique() == 1
        assert group["lidar_unique"].nunique() == 1
    unique = episodes["lidar_unique"] + episodes["vision_unique"]
    assert (unique <= 1).all()
    # dynamic flags: scored on the dynamic map; LiDAR alone has no semantics
    dyn = episodes[episodes["map"] == "dynamic"].set_index("run")["dynamic_iou"]
    assert (dyn.loc["single_dynamic"].fillna(0) == 0).all()
    seen = dyn.loc[["dual_dynamic", "multi_dynamic"]].dropna()  # nan: no obstacle came near
    assert len(seen) > 0 and ((seen >= 0) & (seen <= 1)).all()


def test_the_realistic_preset_runs_every_mode_clean_and_degraded_on_both_maps():
    runs = plan_runs("realistic", ["static", "dynamic"], None)
    assert len(runs) == 2 * len(REALISTIC_RUNS) == 2 * 3 * 4
    assert {r.degradation for r in runs} == {
        "none",
        "lidar_weather",
        "vision_occluded",
        "gps_drift",
    }
    assert sum(r.dynamic for r in runs) == len(REALISTIC_RUNS)
    with pytest.raises(ValueError, match="--runs: multi_lidar_weather not a run of --sensors"):
        plan_runs("table1", ["static"], ["multi_lidar_weather"])


def test_paired_differences_are_the_mean_of_per_episode_differences(realistic):
    summary = json.loads((realistic / "summary.json").read_text())
    episodes = pd.read_csv(realistic / "episodes.csv")
    a = episodes[episodes["run"] == "dual"].set_index("episode")["iou_common_true_pose"]
    b = episodes[episodes["run"] == "single"].set_index("episode")["iou_common_true_pose"]
    diff = summary["paired"]["dual_minus_single"]
    assert diff["iou_common_true_pose"] == pytest.approx((a - b).mean())
    # single and dual share the GNSS noise: the same pose error episode by episode
    pose = episodes[episodes["map"] == "static"].pivot(
        index="episode", columns="run", values="pose_error_m"
    )
    assert np.allclose(pose["single"], pose["dual"])
