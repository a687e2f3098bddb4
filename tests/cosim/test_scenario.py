"""Scenario schema: bundled files, defaults, and clean errors for any bad input."""

import re
from dataclasses import fields

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from cosim.scenario import (
    BUNDLED,
    Scenario,
    ScenarioError,
    load_scenario,
    parse,
    schema_table,
    validate,
)

SEGMENT = r"""(\w+|'.*'|".*")(\[\d+\])?"""  # a key, or an odd key shown as its repr
PROBLEM_LINE = re.compile(
    rf"^(scenario|{SEGMENT}(\.{SEGMENT})*): [^\n]+$|^<string>: not valid TOML"
)


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_scenarios_validate(name):
    scenario = load_scenario(name)
    assert scenario.name == name and scenario.episodes >= 1


def test_empty_file_gives_the_documented_defaults():
    scenario = parse("")
    assert scenario == Scenario()
    assert scenario.sensors.lidar_sigma == 0.05 and scenario.sensors.gps_sigma == 0.01  # Table 1
    assert scenario.link.address == "127.0.0.1"


def test_every_schema_field_is_documented():
    rows = schema_table()
    assert all(doc for *_, doc in rows)
    keys = {key for key, *_ in rows}
    assert {"world.sensing", "sensors.degradation[].kind", "link.loss"} <= keys
    top_level = {f.name for f in fields(Scenario)}
    assert {key.split(".")[0] for key in keys} == top_level


def test_degradation_entries_and_cross_checks():
    good = parse('[[sensors.degradation]]\nkind = "gps_drift"\nstart_step = 5\nend_step = 9\n')
    assert good.sensors.degradation[0].kind == "gps_drift"
    with pytest.raises(ScenarioError) as bad:
        parse('[[sensors.degradation]]\nkind = "gps_drift"\nstart_step = 9\nend_step = 5\n')
    assert bad.value.problems == [
        "sensors.degradation[0].end_step: must be >= start_step (9); got 5"
    ]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("episodes = 0", "episodes: must be in [1, 100000]; got 0"),
        ("seed = -1", "seed: must be >= 0; got -1"),
        ("colour = 1", "colour: unknown key"),
        ("[world]\nsensing = 'tri'", "world.sensing: must be one of"),
        ("[link]\nloss = 1.0", "link.loss: must be in [0, 1); got 1.0"),
        ("[vehicle]\ncell_size_m = 0", "vehicle.cell_size_m: must be in (0, 100]"),
        ("[accelerator]\nadc_bits = 8.5", "accelerator.adc_bits: must be an integer"),
        ("[accelerator]\nir_drop = 1", "accelerator.ir_drop: must be a string"),
        ("[link]\nretries = true", "link.retries: must be an integer"),
        ("[sensors]\nimu_sigma = nan", "sensors.imu_sigma: must be finite"),
        ("world = 3", "world: must be a table"),
        ("[policy]\nname = 'static'\ncheckpoint = 'a.pt'", "policy.name: give a name or"),
        ("[[sensors.degradation]]\nkind = 'lidar_dropout'", "sensors.degradation[0].kind: must be"),
        ("[accelerator\n", "not valid TOML"),
        ("[vehicle]\na_max_z_mps2 = 10.0", "vehicle.a_max_z_mps2: must be in (0, 9.80665)"),
        ("[vehicle]\ndecision_period_s = 0.0015", "vehicle.decision_period_s: must be a whole"),
        ("max_steps = 100000\n[vehicle]\ndecision_period_s = 60", "max_steps: max_steps ×"),
        (
            "[vehicle]\nsetpoint_period_s = 0.5",
            "vehicle.setpoint_period_s: must be in [0.001, 0.5)",
        ),
        (
            "[vehicle]\nsetpoint_period_s = 0.3",
            "vehicle.decision_period_s: must be a whole number of",
        ),
        ("[vehicle]\ndecision_period_s = 0.5", "vehicle.decision_period_s: must be >= cell_size_m"),
        ("[sensors]\nlidar_latency_s = -1", "sensors.lidar_latency_s: must be >= 0"),
        ("[link]\naddress = 'localhost:5'", "link.address: must be an IPv4 address"),
        ("[accelerator]\nrepair = 'retrain'", "accelerator.repair: must be one of"),
        ("[accelerator]\nrepair_steps = 0", "accelerator.repair_steps: must be in"),
        ("[accelerator]\nrepair_lr = 0", "accelerator.repair_lr: must be in"),
        ("[vehicle]\ndrag_coeff_z_per_s = 997", "vehicle.drag_coeff_per_s: k_vel + max("),
        (
            "[world]\ndynamic = 'crossing'\ncrossing_phase = -100",
            "world.crossing_phase: no mover at 1 cells per step can cross",
        ),
        (
            "[world]\ndynamic = 'table7'\nmover_speed_mps = 1.5",
            "world.mover_speed_mps: must be <= vehicle.cell_size_m / vehicle.decision_period_s "
            "= 1 m/s (at most one cell per decision); got 1.5",
        ),
        ("[world]\nmover_speed_mps = 0", "world.mover_speed_mps: must be in (0, 100]"),
    ],
)
def test_bad_files_name_the_field(text, expected):
    with pytest.raises(ScenarioError) as error:
        parse(text)
    assert any(expected in line for line in error.value.problems), error.value.problems


def test_all_problems_are_reported_at_once():
    with pytest.raises(ScenarioError) as error:
        validate({"episodes": 0, "world": {"sensing": "x", "dynamic": 2}, "extra": {}})
    assert len(error.value.problems) == 4


def test_unknown_scenario_name():
    with pytest.raises(ScenarioError, match="neither a bundled name"):
        load_scenario("no-such-scenario")


_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True),
    st.text(max_size=8),
    st.lists(st.integers(), max_size=3),
)
_tables = st.dictionaries(
    st.sampled_from(
        [
            "world",
            "sensors",
            "accelerator",
            "policy",
            "vehicle",
            "link",
            "seed",
            "episodes",
            "max_steps",
            "bogus",
        ]
    ),
    st.one_of(_scalars, st.dictionaries(st.text(max_size=12), _scalars, max_size=4)),
    max_size=5,
)


@settings(max_examples=300, deadline=None)
@given(_tables)
@example({"world": {"A·": 1}})  # an identifier that is not \w+: shown as its repr
def test_random_tables_validate_or_fail_cleanly(data):
    try:
        validate(data)
    except ScenarioError as error:
        assert error.problems
        assert all(PROBLEM_LINE.match(line) for line in error.problems), error.problems


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=80))
def test_random_text_never_raises_anything_but_scenario_error(text):
    try:
        parse(text)
    except ScenarioError as error:
        assert all("\n" not in line or "TOML" in line for line in error.problems)


@pytest.mark.parametrize("name", ["static", "dynamic"])
def test_bundled_chips_are_realistically_programmed(name):
    """The bundled M-DQN chips cost programming energy and do not hold the trained weights."""
    import dataclasses

    import numpy as np

    from cosim.inference import QEngine
    from cosim.master import calibration_observations
    from cosim.policy import load_policy

    scenario = load_scenario(name)
    assert scenario.accelerator.repair == "distill"  # on by default; off here for speed
    agent = load_policy(scenario)
    observations = calibration_observations(scenario, "improved_apf", agent.online, 64)
    assert observations.shape == (64, agent.online[0].in_features)
    unrepaired = dataclasses.replace(scenario.accelerator, repair="none")
    engine = QEngine(agent.online, unrepaired, scenario.seed, observations)
    assert engine.ledger.energy_j["programming"] > 0
    assert engine.ledger.events["programming_pulses"] > 0
    drift = [
        np.linalg.norm(effective - trained) / np.linalg.norm(trained)
        for (effective, _), (trained, _) in zip(
            engine.mlp.effective_weights(), engine.mlp.trained_weights, strict=True
        )
    ]
    assert min(drift) > 1e-3
    assert all(layer.adc_calibrated for layer in engine.mlp.layers)  # on a seeded rollout
    ideal = load_scenario("ideal")
    engine = QEngine(load_policy(ideal).online, ideal.accelerator, ideal.seed)
    assert engine.ledger.energy_j["programming"] == 0


def test_line_resistance_limits_the_tile_size():
    ok = parse("[accelerator]\nr_line_ohm = 1.0\ntile_rows = 256\ntile_cols = 256\n")
    assert ok.accelerator.tile_rows == 256
    assert parse("[accelerator]\ntile_rows = 1024\n").accelerator.tile_rows == 1024
    with pytest.raises(ScenarioError) as bad:
        parse("[accelerator]\nr_line_ohm = 1.0\ntile_rows = 512\n")
    assert bad.value.problems == [
        "accelerator.tile_rows: with r_line_ohm > 0 tiles must be at most 256×256 (the range "
        "the IR-drop solve is validated and timed on); got 512×128"
    ]


@pytest.mark.parametrize("name", ["static", "dynamic"])
def test_the_cosimulation_scores_with_the_policy_s_own_reward(name):
    from cosim.policy import policy_reward
    from nav.policies import bundled_sidecar

    recorded = bundled_sidecar(name)["extra"]["source"]["train_spec"]["reward"]
    assert recorded == "geodesic"  # what the bundled policies were trained with
    assert policy_reward(load_scenario(name)) == recorded


def test_repair_option_repairs_the_chip_before_the_adc_calibration():
    """accelerator.repair = 'distill' fine-tunes and re-programs the engine's chip, charged
    to its ledger; without observations to fit it refuses in one line."""
    import dataclasses

    import numpy as np
    import torch

    from cosim.inference import QEngine

    torch.manual_seed(0)
    network = torch.nn.Sequential(
        torch.nn.Linear(6, 16), torch.nn.ReLU(), torch.nn.Linear(16, 4)
    )  # fmt: skip
    section = parse(
        "[accelerator]\nstuck_on_rate = 0.09\nstuck_off_rate = 0.02\nfault_aware = true\n"
        "repair = 'distill'\nrepair_steps = 100\nrepair_rounds = 1\nread_noise = 0.02\n"
    ).accelerator
    x = np.random.default_rng(0).uniform(-1, 1, (200, 6))
    engine = QEngine(network, section, 0, x, x)
    result = engine.repair_result
    assert result is not None and result.devices_written > 0
    assert result.q_error_after < result.q_error_before
    assert engine.ledger.events["repair_devices_written"] == result.devices_written
    assert engine.mlp.adc_calibrated
    plain = QEngine(network, dataclasses.replace(section, repair="none"), 0, x)
    assert plain.repair_result is None and "repair_devices_written" not in plain.ledger.events
    with pytest.raises(ValueError, match=r"accelerator\.repair needs repair_observations"):
        QEngine(network, section, 0, x)


def test_spares_and_permutation_reach_the_chip_and_need_fault_aware_pairs():
    import torch

    from cosim.inference import QEngine, tile_config

    torch.manual_seed(0)
    network = torch.nn.Sequential(
        torch.nn.Linear(6, 16), torch.nn.ReLU(), torch.nn.Linear(16, 4)
    )  # fmt: skip
    text = "[accelerator]\nstuck_on_rate = 0.09\nstuck_off_rate = 0.02\nspare_cols = 2\n"
    text += "permute_hidden = true\n"
    section = parse(text + "fault_aware = true\n").accelerator
    assert tile_config(section).crossbar.spare_cols == 2
    engine = QEngine(network, section, 0)
    assert engine.mlp.ledger.events["spare_devices"] == 128 * 2 * 2 * engine.mlp.n_tiles
    assert engine.mlp.ledger.events["permutation_devices_written"] > 0
    with pytest.raises(ScenarioError) as error:
        parse(text)
    assert error.value.problems == [
        "accelerator.spare_cols: needs accelerator.fault_aware = true",
        "accelerator.permute_hidden: needs accelerator.fault_aware = true",
    ]


def _vehicle_reference(**params: float):
    """The FMU's reference model with the scenario's default vehicle (and ``params``)."""
    from cosim.scenario import VehicleSection
    from fmu.multirotor.reference import ReferenceMultirotor

    v = VehicleSection()
    limits = {
        "v_max_xy": v.v_max_xy_mps, "v_max_z": v.v_max_z_mps, "a_max_xy": v.a_max_xy_mps2,
        "a_max_z": v.a_max_z_mps2, "k_pos": v.k_pos, "k_vel": v.k_vel,
        **v.disturbance_parameters(),
    }  # fmt: skip
    return v, ReferenceMultirotor({**limits, **params})


def test_the_documented_wind_figures_follow_from_the_defaults():
    """docs/cosim.md's wind figures are the formulas at the defaults, and the FMU's reference
    model flies them: held just within the budget (at the stated offset), blown off beyond."""
    from pathlib import Path

    from cosim.scenario import VehicleSection

    v = VehicleSection()
    c, kk, a = v.drag_coeff_per_s, v.k_pos * v.k_vel, v.a_max_xy_mps2
    text = " ".join((Path(__file__).parents[2] / "docs" / "cosim.md").read_text().split())
    for figure in (
        f"({c / kk:g} m per m/s",
        f"({a / c:g} m/s with the defaults",
        f"({a / c - v.cell_size_m / v.decision_period_s:g} m/s at one cell per decision",
        f"({a / kk:g} m with the defaults), under half a cell",
    ):
        assert figure in text
    assert a / kk < v.cell_size_m / 2
    _, held = _vehicle_reference(wind_e=0.99 * a / c)
    _, blown = _vehicle_reference(wind_e=1.05 * a / c)
    for model in (held, blown):
        for _ in range(30):
            model.step((0.0, 0.0, -10.0, 0.0), 1.0)
    assert held.s["y"] == pytest.approx(0.99 * a / kk, rel=1e-6)
    assert blown.s["vy"] == pytest.approx(0.05 * a / c, rel=1e-3)  # drifting at the excess


def test_a_one_cell_move_ends_within_half_a_cell():
    """VehicleSection's docstring: one decision period's flight towards the next cell's centre
    ends short of it, by less than half a cell, horizontally and vertically."""
    for axis in ("x", "z"):
        v, model = _vehicle_reference()
        cell = v.cell_size_m
        setpoint = (cell, 0.0, -10.0, 0.0) if axis == "x" else (0.0, 0.0, -10.0 - cell, 0.0)
        start = model.s[axis]
        flown = abs(model.step(setpoint, v.decision_period_s)[axis] - start)
        assert 0.0 < cell - flown < cell / 2, axis


def test_the_fmu_s_own_gain_would_end_a_move_nearly_half_a_cell_short():
    """vehicle.k_pos's reason for differing from the FMU's default: with the FMU's k_pos a
    one-cell move ends further short, nearly half a cell, on both axes."""
    from fmu.multirotor.reference import DEFAULTS

    for axis in ("x", "z"):
        shortfalls = []
        for params in ({}, {"k_pos": DEFAULTS["k_pos"]}):
            v, model = _vehicle_reference(**params)
            cell = v.cell_size_m
            setpoint = (cell, 0.0, -10.0, 0.0) if axis == "x" else (0.0, 0.0, -10.0 - cell, 0.0)
            start = model.s[axis]
            shortfalls.append(cell - abs(model.step(setpoint, v.decision_period_s)[axis] - start))
        ours, fmu = shortfalls
        assert ours < fmu and 0.4 * cell < fmu < 0.5 * cell, (axis, shortfalls)


def test_faults_carries_the_top_rung_and_faults_naive_none():
    """``faults``: the top rung of mdqn-stuck-at-chips-repair (fault-aware + spares +
    permutation + repair); ``faults-naive``: the same chip, world and link, nothing
    mitigated."""
    import dataclasses

    best, naive = load_scenario("faults"), load_scenario("faults-naive")
    acc = best.accelerator
    assert (acc.fault_aware, acc.spare_cols > 0, acc.permute_hidden) == (True, True, True)
    assert acc.repair == "distill"
    off = naive.accelerator
    assert (off.fault_aware, off.spare_cols, off.permute_hidden, off.repair) == (
        False, 0, False, "none",
    )  # fmt: skip
    mitigations = ("fault_aware", "spare_cols", "permute_hidden", "repair")
    same = {f.name for f in dataclasses.fields(acc)} - set(mitigations)
    assert all(getattr(acc, name) == getattr(off, name) for name in same)
    assert (best.world, best.link, best.seed) == (naive.world, naive.link, naive.seed)
