"""Sweep files: the points they expand to, and validation (one line per bad field, exit 2)."""

from __future__ import annotations

import dataclasses
import functools
import json
import re
from collections.abc import Callable, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim import sweep
from cosim.scenario import ScenarioError, load_scenario
from cosim.sweepfile import BUNDLED_SWEEPS, load_sweep, parse_sweep

#: A bundled sweep by name, loaded once for the whole module (a spec is immutable): the twin
#: tests below compare the big chip studies with each other.
_bundled = functools.cache(load_sweep)


def toml(data: dict[str, Any]) -> str:
    """A small TOML writer for the tests: tables of scalars, arrays and inline tables, and
    arrays of tables; every key quoted (dotted fields stay single keys)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return "{" + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + "}"

    lines = []
    for name, table in data.items():
        for row in table if isinstance(table, list) else [table]:
            lines.append(f"[[{name}]]" if isinstance(table, list) else f"[{name}]")
            lines.extend(f"{json.dumps(k)} = {value(v)}" for k, v in row.items())
    return "\n".join(lines) + "\n"


def test_points_are_seeds_times_grid_times_list_times_random() -> None:
    spec = parse_sweep(
        toml(
            {
                "sweep": {"scenario": "ideal", "seeds": [3, 4], "episodes": 1},
                "set": {"max_steps": 7},
                "grid": {"accelerator.adc_bits": [4, 8]},
                "list": [{"world.sensing": "single"}, {"world.sensing": "multi"}],
                "random": {
                    "samples": 3,
                    "seed": 5,
                    "accelerator.read_noise": {"uniform": [0, 0.1]},
                },
            }
        )
    )
    assert spec.fields == ("accelerator.adc_bits", "world.sensing", "accelerator.read_noise")
    assert len(spec.points) == 2 * 2 * 2 * 3
    assert [p.index for p in spec.points] == list(range(24))
    assert [p.seed for p in spec.points] == [3] * 12 + [4] * 12  # seeds slowest
    first = spec.points[:12]
    assert [p.settings["accelerator.adc_bits"] for p in first] == [4] * 6 + [8] * 6
    assert [p.settings["world.sensing"] for p in first[:6]] == ["single"] * 3 + ["multi"] * 3
    noise = [p.settings["accelerator.read_noise"] for p in first[:3]]
    assert len(set(noise)) == 3 and all(0 <= x <= 0.1 for x in noise)
    # the same three samples under every other combination, and the same draws every time
    assert all(
        p.settings["accelerator.read_noise"] == noise[k % 3] for k, p in enumerate(spec.points)
    )
    again = parse_sweep(
        toml(
            {
                "sweep": {"scenario": "ideal"},
                "random": {
                    "samples": 3,
                    "seed": 5,
                    "accelerator.read_noise": {"uniform": [0, 0.1]},
                },
            }
        )
    )
    assert [p.settings["accelerator.read_noise"] for p in again.points] == noise
    p = spec.points[5]
    assert p.scenario.seed == 3 and p.scenario.max_steps == 7 and p.scenario.episodes == 1
    assert p.scenario.accelerator.adc_bits == 4 and p.scenario.world.sensing == "multi"
    assert p.scenario.accelerator.read_noise == noise[2]
    assert len({q.id for q in spec.points}) == 24 and all(
        re.fullmatch(r"[0-9a-f]{12}", q.id) for q in spec.points
    )


def test_nested_keys_and_distributions() -> None:
    spec = parse_sweep(
        "[sweep]\nscenario = 'ideal'\n[grid]\naccelerator.adc_bits = [4, 6]\n"
        "[random]\nsamples = 50\naccelerator.d2d = {loguniform = [0.001, 0.1]}\n"
        "accelerator.dac_bits = {integers = [2, 3]}\nworld.sensing = {choice = ['dual']}\n"
    )
    d2d = [p.settings["accelerator.d2d"] for p in spec.points]
    assert all(0.001 <= x <= 0.1 for x in d2d) and min(d2d) < 0.01 < max(d2d)
    assert {p.settings["accelerator.dac_bits"] for p in spec.points} == {2, 3}
    assert {p.settings["world.sensing"] for p in spec.points} == {"dual"}


def test_ids_depend_on_the_scenario_not_the_position() -> None:
    small = parse_sweep("[sweep]\nscenario = 'ideal'\nseeds = [1]\n[grid]\nmax_steps = [3, 4]")
    large = parse_sweep("[sweep]\nscenario = 'ideal'\nseeds = [0, 1]\n[grid]\nmax_steps = [3, 4]")
    assert [p.id for p in small.points] == [p.id for p in large.points[2:]]
    other = parse_sweep("[sweep]\nscenario = 'static'\nseeds = [1]\n[grid]\nmax_steps = [3, 4]")
    assert not {p.id for p in other.points} & {p.id for p in small.points}


def test_seed_ranges_and_relative_scenario_paths(tmp_path: Path) -> None:
    (tmp_path / "base.toml").write_text("name = 'mine'\nmax_steps = 9\n")
    sweep_file = tmp_path / "s.toml"
    sweep_file.write_text("[sweep]\nscenario = 'base.toml'\nseeds = {start = 10, count = 3}\n")
    spec = load_sweep(str(sweep_file))
    assert [p.seed for p in spec.points] == [10, 11, 12]
    assert spec.name == "s" and all(p.scenario.max_steps == 9 for p in spec.points)


@pytest.mark.parametrize("name", BUNDLED_SWEEPS)
def test_bundled_sweeps_validate(name: str) -> None:
    spec = _bundled(name)
    assert spec.points and spec.fields


def test_every_bundled_sweep_file_is_listed() -> None:
    import cosim.sweeps

    files = {f.stem for f in Path(cosim.sweeps.__file__).parent.glob("*.toml")}
    assert set(BUNDLED_SWEEPS) == files


def test_an_evaluate_point_and_a_fly_point_have_different_folders() -> None:
    text = "[sweep]\nscenario = 'ideal'\naction = '{}'\nseeds = [0]\n"
    (fly,) = parse_sweep(text.format("fly"), "f.toml").points
    (evaluate,) = parse_sweep(text.format("evaluate"), "e.toml").points
    assert fly.scenario == evaluate.scenario and fly.id != evaluate.id


def test_evaluate_takes_a_digital_base_made_memristive_by_the_grid(tmp_path: Path) -> None:
    (tmp_path / "digital.toml").write_text("name = 'd'\n[accelerator]\nmode = 'digital'\n")
    sweep_file = tmp_path / "s.toml"
    sweep_file.write_text(
        "[sweep]\nscenario = 'digital.toml'\naction = 'evaluate'\nseeds = [0]\n"
        "[grid]\n'accelerator.mode' = ['memristive']\n"
    )
    (point,) = load_sweep(str(sweep_file)).points
    assert point.scenario.accelerator.mode == "memristive"


@pytest.mark.parametrize("field", ["sensors.lidar_latency_s", "sensors.fusion_latency_s"])
def test_evaluate_refuses_the_decision_latency_it_leaves_out(field: str) -> None:
    text = (
        "[sweep]\nscenario = 'ideal'\naction = 'evaluate'\nseeds = [0]\n"
        f"[grid]\n'{field}' = [0.01, 0.02]\n"
    )
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(text, "x.toml")
    (line,) = caught.value.problems
    assert line.startswith(f"grid.{field}:")


def test_mdqn_stuck_at_sweep_is_the_study_it_claims() -> None:
    spec = _bundled("mdqn-stuck-at")
    assert len({p.seed for p in spec.points}) >= 100  # chip instances
    rates = {p.scenario.accelerator.stuck_on_rate for p in spec.points}
    assert len(rates) >= 4 and 0.0 in rates
    assert {p.scenario.accelerator.fault_aware for p in spec.points} == {False, True}
    assert {p.scenario.accelerator.repair for p in spec.points} == {"none", "distill"}
    assert all(p.scenario.accelerator.programming == "write_verify" for p in spec.points)
    for p in spec.points:  # both rates scaled together, at the measured chip's ratio
        acc = p.scenario.accelerator
        assert acc.stuck_off_rate == pytest.approx(acc.stuck_on_rate * 0.0175 / 0.0904)
    assert len(spec.points) == len({p.id for p in spec.points}) == 100 * 5 * 6


# --- validation ------------------------------------------------------------------------

VALID = {
    "sweep": {"scenario": "ideal", "seeds": [0, 1], "episodes": 1},
    "set": {"max_steps": 5},
    "grid": {"accelerator.adc_bits": [4, 8]},
    "list": [{"accelerator.dac_bits": 4}, {"accelerator.dac_bits": 8}],
    "random": {"samples": 2, "seed": 0, "accelerator.read_noise": {"uniform": [0.0, 0.05]}},
}


def _fault(kind: str, value: Any) -> tuple[str, Any, str]:
    """(table path, value, the field the error line must name) for one injected fault."""
    num = abs(value) if isinstance(value, float) else 0.0
    return {
        "action": ("sweep.action", value, r"^sweep\.action: must be one of"),
        "sweep_key": ("sweep.bogus", 1, r"^sweep\.bogus: unknown key"),
        "seeds": ("sweep.seeds", [value], r"^sweep\.seeds: must be"),
        "episodes": ("sweep.episodes", value, r"^sweep\.episodes: episodes: must be in"),
        "set_range": ("set.max_steps", value, r"^set\.max_steps: max_steps: must be in"),
        "set_choice": ("set.world.sensing", value, r"^set\.world\.sensing: .*must be one of"),
        "grid_range": (
            "grid.accelerator.adc_bits",
            [8, value],
            r"^grid\.accelerator\.adc_bits: accelerator\.adc_bits: must be in \[1, 16\]",
        ),
        "grid_unknown": ("grid.accelerator.nope", [1], r"^grid\.accelerator\.nope: .*unknown key"),
        "grid_empty": ("grid.link.loss", [], r"^grid\.link\.loss: must be a non-empty array"),
        "list_range": (
            "list.accelerator.dac_bits",
            value,
            r"^list\[1\]\.accelerator\.dac_bits: .*must be in",
        ),
        "random_order": (
            "random.accelerator.read_noise",
            {"uniform": [0.05, 0.05 - num - 1e-3]},
            r"^random\.accelerator\.read_noise: \{uniform = \.\.\.\} must be",
        ),
        "random_range": (
            "random.accelerator.d2d",
            {"uniform": [0.0, 1.0 + num]},
            r"^random\.accelerator\.d2d: accelerator\.d2d: must be in \[0, 1\]",
        ),
        "random_samples": ("random.samples", value, r"^random\.samples: must be an integer"),
        "table": ("bogus", {"x": 1}, r"^bogus: unknown table"),
    }[kind]


BAD_VALUES = {
    "action": st.sampled_from(["train", "evaluation", "", "FLY"]),
    "seeds": st.integers(max_value=-1),
    "episodes": st.integers(min_value=100_001) | st.integers(max_value=0),
    "set_range": st.integers(max_value=0),
    "set_choice": st.text(
        st.characters(blacklist_categories=("Cc", "Cs")), min_size=1, max_size=5
    ).filter(lambda s: s not in ("single", "dual", "multi")),
    "grid_range": st.integers(min_value=17, max_value=10**6) | st.integers(max_value=0),
    "list_range": st.integers(min_value=17, max_value=10**6),
    "random_order": st.floats(0, 1),
    "random_range": st.floats(0.01, 10),
    "random_samples": st.integers(max_value=0) | st.just("many"),
}


def _with(data: dict[str, Any], path: str, value: Any) -> None:
    table, key = path.split(".", 1) if "." in path else (path, None)
    if table == "list":
        data["list"][1][key] = value
    elif key is None:
        data[table] = value
    else:
        data.setdefault(table, {})[key] = value


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    data=st.data(),
    kinds=st.sets(
        st.sampled_from(sorted({*BAD_VALUES, "sweep_key", "grid_unknown", "grid_empty", "table"})),
        min_size=1,
        max_size=5,
    ),
)
def test_bad_sweep_files_exit_2_with_one_line_per_bad_field(
    tmp_path_factory: pytest.TempPathFactory,
    capsys: pytest.CaptureFixture[str],
    data: Any,
    kinds: set[str],
) -> None:
    file_data = json.loads(json.dumps(VALID))
    faults = []
    for kind in sorted(kinds):
        value = data.draw(BAD_VALUES[kind]) if kind in BAD_VALUES else None
        path, bad, pattern = _fault(kind, value)
        _with(file_data, path, bad)
        faults.append(pattern)
    folder = tmp_path_factory.mktemp("bad")
    path = folder / "bad.toml"
    path.write_text(toml(file_data))
    out = folder / "out"
    capsys.readouterr()
    assert sweep.main([str(path), "--out", str(out), "--workers", "1"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == len(faults), lines
    for pattern in faults:
        matching = [line for line in lines if re.search(pattern, line.removeprefix("error: "))]
        assert len(matching) == 1, (pattern, lines)
    assert not out.exists()


def test_the_valid_base_of_the_property_test_is_valid() -> None:
    spec = parse_sweep(toml(VALID))
    assert len(spec.points) == 2 * 2 * 2 * 2


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[grid]\nmax_steps = [1]", r"^sweep: the \[sweep\] table"),
        ("[sweep]\nscenario = 'nowhere'", r"^sweep\.scenario: scenario: 'nowhere' is neither"),
        (
            "[sweep]\nscenario = 'ideal'\n[grid]\nmax_steps = [3]\n[set]\nmax_steps = 4",
            r"^grid\.max_steps: max_steps is also given in set",
        ),
        ("[sweep]\nscenario = 'ideal'\n[grid]\nseed = [1, 2]", r"^grid\.seed: the seed is swept"),
        ("[sweep]\nscenario = 'ideal'\n[grid]\nmax_steps = [3, 3]", r"^grid\.max_steps: repeats"),
        (
            "[sweep]\nscenario = 'ideal'\n[[list]]\nmax_steps = 3\n"
            "[[list]]\nmax_steps = 4\nepisodes = 2",
            r"^list\[0\]: must give every field",
        ),
        ("[sweep]\nscenario = 'ideal'\nseeds = {start = 0, count = 0}", r"^sweep\.seeds: \{start"),
        ("[sweep]\nscenario = 'ideal'\n[random]\nsamples = 2", r"^random: give at least one"),
        (
            "[sweep]\nscenario = 'ideal'\n[random]\nx = {normal = [0, 1]}",
            r"^random\.x\.normal: must be one of \{uniform",
        ),
        ("[sweep\n", r"not valid TOML"),
        (
            "[sweep]\nscenario = 'ideal'\nseeds = {count = 400}\n[grid]\nmax_steps = "
            + str(list(range(1, 300))),
            r"^sweep: 119600 points; at most 100000",
        ),
    ],
)
def test_sweep_file_errors_are_one_line(text: str, message: str) -> None:
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(text, "x.toml")
    assert len(caught.value.problems) == 1 and re.search(message, caught.value.problems[0]), (
        caught.value.problems
    )


def test_cross_field_problems_are_reported_per_point() -> None:
    """Swept values each valid alone but not together (a named policy and a checkpoint)."""
    text = (
        "[sweep]\nscenario = 'ideal'\n[grid]\npolicy.name = ['auto', 'static']\n"
        "[[list]]\npolicy.checkpoint = 'x.pt'\n"
    )
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(text)
    assert caught.value.problems == [
        "point 1 (seed 0; policy.name='static', policy.checkpoint='x.pt'): policy.name: give a "
        "name or a checkpoint, not both"
    ]


def test_a_list_row_is_checked_whole() -> None:
    """A [[list]] row's values are checked together: turning fault-aware pairs off on the
    `faults` base is valid in a row that also drops the spares it needs, refused alone."""
    head = "[sweep]\nscenario = 'faults'\n[[list]]\n"
    whole = "accelerator.spare_cols = 0\naccelerator.permute_hidden = false\n"
    spec = parse_sweep(head + whole + "accelerator.fault_aware = false\n")
    assert spec.points[0].scenario.accelerator.fault_aware is False
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(head + "accelerator.fault_aware = false\n")
    assert caught.value.problems == [
        "list[0].accelerator.fault_aware: accelerator.spare_cols: needs "
        "accelerator.fault_aware = true"
    ]


def test_swept_values_are_checked_with_the_set_table() -> None:
    """A swept value is checked in the context of [set]: a decision period the base vehicle
    cannot fly is valid with the faster vehicle [set] gives every point, and a value that
    conflicts with [set] is named by its own field."""
    fast = (
        "[sweep]\nscenario = 'ideal'\n[set]\nvehicle.v_max_xy_mps = 10.0\n"
        "vehicle.v_max_z_mps = 10.0\nvehicle.setpoint_period_s = 0.05\n"
    )
    spec = parse_sweep(fast + "[grid]\nvehicle.decision_period_s = [0.1, 0.2]\n")
    assert [p.scenario.vehicle.decision_period_s for p in spec.points] == [0.1, 0.2]
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(fast + "[grid]\nvehicle.decision_period_s = [0.05, 0.2]\n")
    assert caught.value.problems[0].startswith(
        "grid.vehicle.decision_period_s: vehicle.decision_period_s: must be >= cell_size_m / "
        "min(v_max_xy_mps, v_max_z_mps) = 0.1 s"
    )
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(
            "[sweep]\nscenario = 'ideal'\n[grid]\npolicy.name = ['auto', 'static']\n"
            "[set]\npolicy.checkpoint = 'x.pt'\n"
        )
    assert caught.value.problems == [
        "grid.policy.name: policy.name: give a name or a checkpoint, not both"
    ]


def test_a_set_value_is_checked_with_the_grid_s_first_point() -> None:
    """A [set] value valid only with the swept values (movers at 5 m/s need decisions of at
    most 0.2 s: one cell per decision) is checked at the grid's first point, and one valid at
    no point is named by its own field."""
    fast = (
        "[sweep]\nscenario = 'dynamic'\n[set]\nvehicle.v_max_xy_mps = 10.0\n"
        "vehicle.v_max_z_mps = 10.0\nvehicle.setpoint_period_s = 0.05\n"
    )
    spec = parse_sweep(
        fast + "world.mover_speed_mps = 5.0\n[grid]\nvehicle.decision_period_s = [0.2, 0.1]\n"
    )
    assert [p.scenario.mover_rate() for p in spec.points] == [1, Fraction(1, 2)]
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(
            fast + "world.mover_speed_mps = 50.0\n[grid]\nvehicle.decision_period_s = [0.2, 0.1]\n"
        )
    assert caught.value.problems[0].startswith(
        "set.world.mover_speed_mps: world.mover_speed_mps: must be <= vehicle.cell_size_m / "
        "vehicle.decision_period_s = 5 m/s"
    )


def test_sweep_file_and_shorthand_options_do_not_mix(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert sweep.main(["mdqn-stuck-at", "--seeds", "1", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: --seeds: only with a scenario; a sweep file names its own fields"
    )
    assert not out.exists()


def test_base_scenario_is_the_bundled_one() -> None:
    spec = parse_sweep("[sweep]\nscenario = 'degraded'")
    (point,) = spec.points
    assert point.scenario == load_scenario("degraded")


def test_train_fly_points_carry_their_training_options() -> None:
    spec = parse_sweep(
        "[sweep]\nscenario = 'ideal'\naction = 'train_fly'\nseeds = [4]\n"
        "[train]\nalgo = 'mdqn'\nepisodes = 7\n"
        "[grid]\ntrain.lr = [0.001, 0.01]\nworld.sensing = ['single', 'multi']\n"
    )
    assert spec.fields == ("train.lr", "world.sensing")
    got = [(p.train["lr"], p.train["sensing"], p.scenario.world.sensing) for p in spec.points]
    assert got == [
        (0.001, "single", "single"),
        (0.001, "multi", "multi"),
        (0.01, "single", "single"),
        (0.01, "multi", "multi"),
    ]
    first = spec.points[0].train
    assert first["algo"] == "mdqn" and first["episodes"] == 7 and first["seed"] == 4
    assert first["scenario"] == "dynamic"  # the ideal scenario flies the table-7 obstacles
    assert spec.points[0].scenario.accelerator == load_scenario("ideal").accelerator
    fly = parse_sweep("[sweep]\nscenario = 'ideal'\n[grid]\nmax_steps = [1, 2]")
    assert all(p.train is None for p in fly.points)
    # the training options reach the id: same scenario, other learning rate, other point
    assert len({p.id for p in spec.points}) == 4


def test_train_fly_points_train_at_their_decision_period() -> None:
    """A train_fly point trains at the control period it flies at (its scenario's
    vehicle.decision_period_s, swept or not) unless [train] step_s sets another."""
    head = "[sweep]\nscenario = 'ideal'\naction = 'train_fly'\nseeds = [0]\n"
    flown = load_scenario("ideal").vehicle.decision_period_s
    (point,) = parse_sweep(head).points
    assert point.train["step_s"] == flown == 1.0
    slow = "[set]\n'world.mover_speed_mps' = 0.25\n"  # at most a cell per decision
    swept = parse_sweep(head + slow + "[grid]\n'vehicle.decision_period_s' = [2.0, 3.0]\n")
    assert [p.train["step_s"] for p in swept.points] == [2.0, 3.0]
    (given,) = parse_sweep(head + "[train]\nstep_s = 0.2\n").points
    assert given.train["step_s"] == 0.2


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[train]\nepisodes = 2\n", r"^train: training options need sweep\.action = 'train_fly'"),
        ("[grid]\ntrain.lr = [0.1]\n", r"^grid\.train\.lr: training options need"),
        (
            "action = 'train_fly'\n[grid]\ntrain.lr = [0.1, -1.0]\n",
            r"^grid\.train\.lr: lr must be finite and > 0, got -1\.0$",
        ),
        (
            "action = 'train_fly'\n[train]\nbogus = 1\n",
            r"^train\.bogus: bogus: unknown training option \(allowed: .*lr",
        ),
        ("action = 'train_fly'\n[set]\ntrain.algo = 'ppo'\n", r"^set\.train\.algo: algo must be"),
    ],
)
def test_training_option_errors_are_one_line(text: str, message: str) -> None:
    head, _, rest = text.partition("[")
    source = f"[sweep]\nscenario = 'ideal'\n{head}[{rest}" if rest else text
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(source)
    assert len(caught.value.problems) == 1, caught.value.problems
    assert re.search(message, caught.value.problems[0]), caught.value.problems


def test_mdqn_stuck_at_small_is_the_big_study_cut_down() -> None:
    small, big = _bundled("mdqn-stuck-at-small"), _bundled("mdqn-stuck-at")
    rates = {
        (p.scenario.accelerator.stuck_on_rate, p.scenario.accelerator.stuck_off_rate)
        for p in small.points
    }
    assert rates == {
        (p.scenario.accelerator.stuck_on_rate, p.scenario.accelerator.stuck_off_rate)
        for p in big.points
    }
    mitigations = {
        (p.scenario.accelerator.fault_aware, p.scenario.accelerator.repair) for p in small.points
    }
    assert mitigations == {(False, "none"), (True, "none"), (True, "distill")}
    seeds = {p.seed for p in small.points}
    assert 2 <= len(seeds) < 100
    assert {p.scenario.name for p in small.points} == {p.scenario.name for p in big.points}
    assert len(small.points) == len({p.id for p in small.points}) == len(seeds) * 5 * 3


def test_decision_period_sweep_is_the_study_it_claims() -> None:
    """Every hardware option at every period, one vehicle and stream for all points, the ideal
    chip, and periods on both sides of the modelled decision latency of every option."""
    from accel.digital import PLATFORMS, digital_baseline
    from cosim.master import sensing_latency_s

    spec = _bundled("decision-period")
    options = {
        "memristive" if p.scenario.accelerator.mode == "memristive" else
        p.scenario.accelerator.digital_platform
        for p in spec.points
    }  # fmt: skip
    assert options == {"memristive", *PLATFORMS}
    periods = sorted({p.scenario.vehicle.decision_period_s for p in spec.points})
    assert len(spec.points) == len(periods) * len(options) * len({p.seed for p in spec.points})
    vehicles = {dataclasses.replace(p.scenario.vehicle, decision_period_s=1.0) for p in spec.points}
    assert len(vehicles) == 1  # only the period changes
    (vehicle,) = vehicles
    assert periods[0] == pytest.approx(vehicle.cell_size_m / vehicle.v_max_z_mps)  # the shortest
    assert all(p.scenario.accelerator.programming == "ideal" for p in spec.points)
    assert all(p.scenario.world.dynamic == "crossing" for p in spec.points)
    # the movers hold one speed in m/s, so their cells per decision follow the period
    rates = {p.scenario.vehicle.decision_period_s: p.scenario.mover_rate() for p in spec.points}
    assert max(rates.values()) == 1 and len(set(rates.values())) == len(periods)
    (speed,) = {p.scenario.world.mover_speed_mps for p in spec.points}
    assert all(float(r) == pytest.approx(speed * t / vehicle.cell_size_m) for t, r in rates.items())
    base = spec.points[0].scenario
    fixed = sensing_latency_s(base) + base.link.setpoint_latency_s
    slowest = max(digital_baseline([331, 64, 64, 6], name).latency_s["total"] for name in PLATFORMS)
    assert periods[0] < fixed  # every option misses at the shortest period
    assert periods[-1] > fixed + slowest  # and none at the longest


def _ladder(points) -> set[tuple]:
    return {
        (
            p.scenario.accelerator.fault_aware,
            p.scenario.accelerator.spare_cols,
            p.scenario.accelerator.permute_hidden,
            p.scenario.accelerator.repair,
        )
        for p in points
    }


def test_the_mitigation_sweeps_carry_spares_permutation_spread_and_adc_bits() -> None:
    big = _bundled("mdqn-stuck-at")
    assert _ladder(big.points) == {
        (False, 0, False, "none"),
        (True, 0, False, "none"),
        (True, 0, False, "distill"),
        (False, 0, False, "distill"),
        (True, 8, False, "none"),
        (True, 8, True, "none"),
    }
    assert len(big.points) == 100 * 5 * 6
    small = _bundled("mdqn-mitigations-small")
    assert _ladder(small.points) == {
        (False, 0, False, "none"),
        (True, 0, False, "none"),
        (True, 8, False, "none"),
        (True, 8, True, "none"),
    }
    axes = _bundled("mdqn-spread-adc-small")
    acc = [p.scenario.accelerator for p in axes.points]
    assert {a.d2d for a in acc} == {0.02, 0.05, 0.1}
    assert {a.adc_bits for a in acc} == {4, 6, 8}
    assert _ladder(axes.points) == {(True, 0, False, "none"), (True, 8, True, "none")}
    assert len(axes.points) == 4 * 3 * 3 * 2


# --- the evaluate action -------------------------------------------------------------------

#: Fields an evaluate point would ignore, each with a valid value.
IGNORED = {
    "link.loss": 0.1,
    "link.latency_s": 0.01,
    "link.retries": 3,
    "vehicle.k_pos": 3.0,
    "vehicle.wind_north_mps": 1.0,
    "vehicle.thrust_loss": 0.1,
}


@settings(
    max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    fields=st.lists(st.sampled_from(sorted(IGNORED)), min_size=0, max_size=4, unique=True),
    tables=st.data(),
    digital=st.booleans(),
)
def test_evaluate_refuses_what_it_would_ignore_one_line_each_exit_2(
    tmp_path_factory: pytest.TempPathFactory,
    capsys: pytest.CaptureFixture[str],
    fields: list[str],
    tables: Any,
    digital: bool,
) -> None:
    data: dict[str, Any] = {
        "sweep": {"scenario": "ideal", "action": "evaluate", "seeds": [0, 1, 2], "episodes": 1},
        "set": {"max_steps": 5, "vehicle.decision_period_s": 1.0},  # read by evaluate: allowed
        "grid": {"accelerator.adc_bits": [4, 8]},
    }
    expected = []
    for field in fields:
        table = tables.draw(st.sampled_from(["set", "grid"]))
        data[table][field] = IGNORED[field] if table == "set" else [IGNORED[field]]
        expected.append(rf"^{table}\.{re.escape(field)}: action 'evaluate' flies no vehicle")
    if digital:
        data["set"]["accelerator.mode"] = "digital"
        expected.append(r"^set\.accelerator\.mode: action 'evaluate' programs a chip")
    folder = tmp_path_factory.mktemp("evaluate")
    path = folder / "e.toml"
    path.write_text(toml(data))
    if not expected:
        spec = parse_sweep(path.read_text(), str(path))
        assert spec.action == "evaluate" and len(spec.points) == 6
        return
    out = folder / "out"
    capsys.readouterr()
    assert sweep.main([str(path), "--out", str(out), "--workers", "1"]) == 2
    lines = [line.removeprefix("error: ") for line in capsys.readouterr().err.splitlines()]
    assert len(lines) == len(expected), lines
    for pattern in expected:
        assert sum(bool(re.search(pattern, line)) for line in lines) == 1, (pattern, lines)
    assert not out.exists()


def test_evaluate_refuses_a_swept_digital_mode_in_one_line() -> None:
    text = (
        "[sweep]\nscenario = 'ideal'\naction = 'evaluate'\nseeds = [0, 1]\n"
        "[grid]\n'accelerator.mode' = ['memristive', 'digital']"
    )
    with pytest.raises(ScenarioError) as caught:
        parse_sweep(text, "x.toml")
    (line,) = caught.value.problems
    assert line.startswith("accelerator.mode: action 'evaluate' programs a chip")
    assert "2 of the points are 'digital', the first point 1" in line


def test_stuck_at_chips_sweep_is_the_ladder_it_claims() -> None:
    spec = _bundled("mdqn-stuck-at-chips")
    assert spec.action == "evaluate"
    assert len({p.seed for p in spec.points}) == 100  # chip instances asked for
    ladder = {
        (a.fault_aware, a.spare_cols > 0, a.permute_hidden)
        for a in (p.scenario.accelerator for p in spec.points)
    }
    assert ladder == {(False, False, False), (True, False, False), (True, True, False),
                      (True, True, True)}  # fmt: skip
    rates = sorted({p.scenario.accelerator.stuck_on_rate for p in spec.points})
    assert rates[0] == 0.0 and rates[-1] == 0.0904 and 0.0226 in rates and len(rates) == 4
    for p in spec.points:  # both rates at the measured chip's ratio; repair and IR drop off
        acc = p.scenario.accelerator
        assert acc.stuck_off_rate == pytest.approx(acc.stuck_on_rate * 0.0175 / 0.0904)
        assert acc.repair == "none" and acc.r_line_ohm == 0.0
        assert acc.programming == "write_verify"
    assert len({p.id for p in spec.points}) == len(spec.points) == 100 * 4 * 4


def _chip(p: Any) -> tuple[int, float, float]:
    """A point's chip instance: its seed and stuck-at rates."""
    return p.seed, p.scenario.accelerator.stuck_on_rate, p.scenario.accelerator.stuck_off_rate


def _chips_ladder_rung(spares: bool = True) -> dict[tuple[int, float, float], Any]:
    """`mdqn-stuck-at-chips`'s scenario of each chip (:func:`_chip`) on its top rung (fault-aware
    + spares + permutation) or, without ``spares``, on its fault-aware rung."""
    chips = _bundled("mdqn-stuck-at-chips")
    assert chips.action == "evaluate"
    rung = (True, 8, True) if spares else (True, 0, False)
    return {
        _chip(p): p.scenario
        for p in chips.points
        if (p.scenario.accelerator.fault_aware, p.scenario.accelerator.spare_cols,
            p.scenario.accelerator.permute_hidden) == rung
    }  # fmt: skip


def test_stuck_at_chips_repair_sweep_repairs_the_top_rung_s_own_chips() -> None:
    """Each point is the `mdqn-stuck-at-chips` top-rung point of its seed and rates with
    repair on and nothing else changed, so the two folders hold the same chips."""
    repaired = _bundled("mdqn-stuck-at-chips-repair")
    top = _chips_ladder_rung()
    assert repaired.action == "evaluate" and len(repaired.points) == len(top) == 100 * 4
    for p in repaired.points:
        assert p.scenario.accelerator.repair == "distill"
        unrepaired = dataclasses.replace(p.scenario.accelerator, repair="none")
        assert unrepaired == top[_chip(p)].accelerator
        assert dataclasses.replace(p.scenario, accelerator=unrepaired) == top[_chip(p)]


def test_spread_adc_chips_sweep_holds_the_ladder_s_chips_at_its_own_settings() -> None:
    """The 5 % / 8-bit point of `mdqn-spread-adc-chips` is the top-rung 2.26 % point of
    `mdqn-stuck-at-chips` (same scenario per seed), and the other points differ from it only
    in the swept spread and ADC resolution."""
    spread_adc = _bundled("mdqn-spread-adc-chips")
    assert spread_adc.action == "evaluate"
    top = {k[0]: v for k, v in _chips_ladder_rung().items() if k[1] == 0.0226}
    assert len(spread_adc.points) == len(top) * 9 == 900
    axes = set()
    for p in spread_adc.points:
        acc = p.scenario.accelerator
        axes.add((acc.d2d, acc.adc_bits))
        twin = dataclasses.replace(top[p.seed].accelerator, d2d=acc.d2d, adc_bits=acc.adc_bits)
        assert p.scenario == dataclasses.replace(top[p.seed], accelerator=twin)
    assert axes == {(d, b) for d in (0.02, 0.05, 0.1) for b in (4, 6, 8)}


def test_stuck_at_chips_fi_sweep_flies_the_distilled_policy_on_the_ladder_s_own_chips() -> None:
    """Each point is the `mdqn-stuck-at-chips` point of its seed, rates and rung (fault-aware,
    or fault-aware + spares + permutation) with the fault-injection-distilled policy instead
    of the scenario's, nothing else changed."""
    fi = _bundled("mdqn-stuck-at-chips-fi")
    top, fault_aware = _chips_ladder_rung(), _chips_ladder_rung(spares=False)
    assert fi.action == "evaluate" and len(fi.points) == len(top) + len(fault_aware) == 800
    for p in fi.points:
        rung = top if p.scenario.accelerator.spare_cols else fault_aware
        assert p.scenario.policy.name == "dynamic_fi" and rung[_chip(p)].policy.name == "auto"
        assert p.scenario == dataclasses.replace(rung[_chip(p)], policy=p.scenario.policy)


def test_spread_adc_chips_fi_sweep_is_the_spread_adc_sweep_flying_the_distilled_policy() -> None:
    plain = {(p.seed, p.scenario.accelerator.d2d, p.scenario.accelerator.adc_bits): p.scenario
             for p in _bundled("mdqn-spread-adc-chips").points}  # fmt: skip
    fi = _bundled("mdqn-spread-adc-chips-fi")
    assert fi.action == "evaluate" and len(fi.points) == len(plain) == 900
    for p in fi.points:
        twin = plain[(p.seed, p.scenario.accelerator.d2d, p.scenario.accelerator.adc_bits)]
        assert p.scenario.policy.name == "dynamic_fi" and twin.policy.name == "auto"
        assert p.scenario == dataclasses.replace(twin, policy=p.scenario.policy)


def test_ir_drop_chips_sweep_is_the_top_rung_with_resistive_wires() -> None:
    """Each point is the top-rung point of `mdqn-stuck-at-chips` (policy `dynamic`) or of
    `mdqn-stuck-at-chips-fi` (`dynamic_fi`) of its seed and rates with only the line
    resistance changed, so its r_line_ohm = 0 twin is already in those folders."""
    ir = _bundled("mdqn-ir-drop-chips")
    twins = {
        (p.scenario.policy.name, *_chip(p)): p.scenario
        for name in ("mdqn-stuck-at-chips", "mdqn-stuck-at-chips-fi")
        for p in _bundled(name).points
        if p.scenario.accelerator.spare_cols and p.scenario.accelerator.permute_hidden
    }
    assert ir.action == "evaluate" and len(ir.points) == 1200
    combos = set()
    for p in ir.points:
        acc = p.scenario.accelerator
        twin = twins[(p.scenario.policy.name, *_chip(p))]
        assert twin.accelerator.r_line_ohm == 0.0 and acc.ir_drop == "exact"
        expected = dataclasses.replace(twin.accelerator, r_line_ohm=acc.r_line_ohm)
        assert p.scenario == dataclasses.replace(twin, accelerator=expected)
        combos.add((p.scenario.policy.name, acc.stuck_on_rate, acc.r_line_ohm))
    assert combos == {
        (policy, rate, r)
        for policy in ("auto", "dynamic_fi")
        for rate in (0.0226, 0.0904)
        for r in (0.67, 2.5, 5.0)
    }


def test_ir_comp_chips_sweep_is_the_5_ohm_ir_drop_sweep_with_compensation() -> None:
    """Each point is the 5 Ω point of `mdqn-ir-drop-chips` of its seed, policy and rates with
    only ir_compensation_passes changed, so its uncompensated twin is already in that folder."""
    twins = {
        (p.scenario.policy.name, *_chip(p)): p.scenario
        for p in _bundled("mdqn-ir-drop-chips").points
        if p.scenario.accelerator.r_line_ohm == 5.0
    }
    comp = _bundled("mdqn-ir-comp-chips")
    assert comp.action == "evaluate" and len(comp.points) == 300
    combos = set()
    for p in comp.points:
        acc = p.scenario.accelerator
        twin = twins[(p.scenario.policy.name, *_chip(p))]
        assert twin.accelerator.ir_compensation_passes == 0 and acc.ir_compensation_passes == 3
        expected = dataclasses.replace(twin.accelerator, ir_compensation_passes=3)
        assert p.scenario == dataclasses.replace(twin, accelerator=expected)
        combos.add((p.scenario.policy.name, acc.stuck_on_rate))
    assert combos == {("auto", 0.0226), ("auto", 0.0904), ("dynamic_fi", 0.0904)}


def test_ir_repair_chips_sweep_is_the_5_ohm_points_with_repair() -> None:
    """Each point is the uncompensated 5 Ω `dynamic` point of `mdqn-ir-drop-chips` of its seed
    and rates with repair on and nothing else changed, so its unrepaired twin is in that
    folder."""
    twins = {
        _chip(p): p.scenario
        for p in _bundled("mdqn-ir-drop-chips").points
        if p.scenario.accelerator.r_line_ohm == 5.0 and p.scenario.policy.name == "auto"
    }
    repaired = _bundled("mdqn-ir-repair-chips")
    assert repaired.action == "evaluate" and len(repaired.points) == 200
    rates = set()
    for p in repaired.points:
        acc = p.scenario.accelerator
        twin = twins[_chip(p)]
        assert twin.accelerator.repair == "none" and acc.repair == "distill"
        assert acc.ir_compensation_passes == 0
        expected = dataclasses.replace(twin.accelerator, repair="distill")
        assert p.scenario == dataclasses.replace(twin, accelerator=expected)
        rates.add(acc.stuck_on_rate)
    assert rates == {0.0226, 0.0904}


#: The one-factor design around 5 % spread / 8 bits: (d2d, adc_bits) of each point.
ONE_FACTOR = {(0.05, 8), (0.02, 8), (0.1, 8), (0.05, 4), (0.05, 6)}


def _one_factor_settings(
    points: Sequence[Any], twin_of: Callable[[Any], Any]
) -> set[tuple[Any, ...]]:
    """(spare pairs, spread, ADC bits) of ``points``, each checked to be its twin (at 5 % / 8
    bits) with at most one of the spread and the ADC bits changed."""
    settings = set()
    for p in points:
        acc, twin = p.scenario.accelerator, twin_of(p)
        assert twin.accelerator.d2d == 0.05 and twin.accelerator.adc_bits == 8
        assert acc.d2d == 0.05 or acc.adc_bits == 8
        expected = dataclasses.replace(twin.accelerator, d2d=acc.d2d, adc_bits=acc.adc_bits)
        assert p.scenario == dataclasses.replace(twin, accelerator=expected)
        settings.add((acc.spare_cols, acc.d2d, acc.adc_bits))
    return settings


def test_spread_adc_chips_repair_sweep_moves_one_factor_from_the_repaired_rung() -> None:
    """Each point is the repaired 2.26 % point of `mdqn-stuck-at-chips-repair` of its seed
    (the centre, 5 % / 8 bits) or that point with either the spread or the ADC resolution
    changed, never both, so the same chips."""
    centre = {
        p.seed: p.scenario
        for p in _bundled("mdqn-stuck-at-chips-repair").points
        if p.scenario.accelerator.stuck_on_rate == 0.0226
    }
    study = _bundled("mdqn-spread-adc-chips-repair")
    assert study.action == "evaluate" and len(study.points) == 500 == 5 * len(centre)
    settings = _one_factor_settings(study.points, lambda p: centre[p.seed])
    assert settings == {(8, *x) for x in ONE_FACTOR}


def test_spread_adc_chips_rungs_sweep_moves_one_factor_on_the_lower_rungs() -> None:
    """Each point is the 2.26 % point of `mdqn-stuck-at-chips` of its seed on the fault-aware
    or the fault-aware + spares rung, at 5 % / 8 bits or with one of the two moved."""
    fault_aware = {k[0]: v for k, v in _chips_ladder_rung(spares=False).items() if k[1] == 0.0226}
    spares_only = {
        p.seed: p.scenario
        for p in _bundled("mdqn-stuck-at-chips").points
        if p.scenario.accelerator.stuck_on_rate == 0.0226
        and p.scenario.accelerator.spare_cols == 8
        and not p.scenario.accelerator.permute_hidden
    }
    study = _bundled("mdqn-spread-adc-chips-rungs")
    assert study.action == "evaluate" and len(study.points) == 1000
    settings = _one_factor_settings(
        study.points,
        lambda p: (spares_only if p.scenario.accelerator.spare_cols else fault_aware)[p.seed],
    )
    assert settings == {(s, *x) for s in (0, 8) for x in ONE_FACTOR}


def test_sensing_modes_degraded_sweep_is_the_rtk_pose_sweep_under_degradations() -> None:
    """Each point is the rtk point of `sensing-modes-pose` of its seed and mode with only the
    degradations added: the same training options (so the same clean-trained policy) and the
    same scenario otherwise."""
    twins = {
        (p.seed, p.scenario.world.sensing): p
        for p in _bundled("sensing-modes-pose").points
        if p.scenario.sensors.gnss == "rtk"
    }
    degraded = _bundled("sensing-modes-degraded")
    assert degraded.action == "train_fly" and len(degraded.points) == len(twins) == 9
    for p in degraded.points:
        twin = twins[(p.seed, p.scenario.world.sensing)]
        assert p.train == twin.train and twin.scenario.sensors.degradation == ()
        kinds = {d.kind for d in p.scenario.sensors.degradation}
        assert kinds == {"vision_occlusion", "gps_drift"}
        sensors = dataclasses.replace(
            twin.scenario.sensors, degradation=p.scenario.sensors.degradation
        )
        assert p.scenario == dataclasses.replace(twin.scenario, sensors=sensors)


def test_read_noise_chips_sweep_is_the_top_rung_at_a_quarter_rate_with_the_noise_swept() -> None:
    """Each point is the top-rung point of `mdqn-stuck-at-chips` at 2.26 % stuck at Ron of its
    seed with only the read noise changed (that point's 2 % is the scenario's)."""
    top = _chips_ladder_rung()
    noise = _bundled("mdqn-read-noise-chips")
    assert noise.action == "evaluate" and len(noise.points) == 300
    levels = set()
    for p in noise.points:
        twin = top[_chip(p)]
        acc = p.scenario.accelerator
        assert acc.stuck_on_rate == 0.0226 and twin.accelerator.read_noise == 0.02
        expected = dataclasses.replace(twin.accelerator, read_noise=acc.read_noise)
        assert p.scenario == dataclasses.replace(twin, accelerator=expected)
        levels.add(acc.read_noise)
    assert levels == {0.0, 0.05, 0.1}


def test_faults_flown_sweep_flies_faults_and_faults_naive_as_bundled() -> None:
    """Each point is the bundled `faults` or `faults-naive` scenario at its seed, nothing else
    changed (the name and description aside)."""
    bundled = {name: load_scenario(name) for name in ("faults", "faults-naive")}
    flown = _bundled("faults-flown")
    assert flown.action == "fly" and len(flown.points) == 40
    seen = set()
    for p in flown.points:
        name = "faults" if p.scenario.accelerator.fault_aware else "faults-naive"
        twin = bundled[name]
        expected = dataclasses.replace(
            twin, seed=p.seed, name=p.scenario.name, description=p.scenario.description
        )
        assert p.scenario == expected
        seen.add((name, p.seed))
    assert seen == {(n, s) for n in bundled for s in range(20)}
