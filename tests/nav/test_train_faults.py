"""Tests of nav.train's fault-injection options (--stuck-on-rate, --stuck-off-rate,
--fault-aware of --algo mdqn)."""

from __future__ import annotations

import pytest

from memcosim.cli import run_cli
from nav.mdqn import NoiseModel
from nav.train import build_parser, main, spec_from_args


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--algo", "mdqn", "--stuck-on-rate", "1.5"], "--stuck-on-rate"),
        (["--algo", "mdqn", "--stuck-off-rate", "nan"], "--stuck-off-rate"),
        (["--algo", "mdqn", "--stuck-off-rate", "-0.1"], "--stuck-off-rate"),
    ],
)
def test_bad_rates_exit_2_with_one_line(argv, option, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        run_cli(main, [*argv, "--out", str(tmp_path / "run")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0]


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--algo", "ddqn", "--stuck-on-rate", "0.1"], "--stuck-on-rate"),
        (["--fault-aware"], "--fault-aware"),
        (["--algo", "mdqn", "--stuck-on-rate", "0.6", "--stuck-off-rate", "0.5"], "--stuck-on"),
        (["--resume", "x.pt", "--stuck-off-rate", "0.1"], "--stuck-off-rate"),
    ],
)
def test_misplaced_fault_options_exit_2_before_training(argv, option, tmp_path, capsys):
    out = tmp_path / "run"
    assert run_cli(main, [*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0]
    assert not out.exists()


def test_fault_options_go_into_the_noise_models_hardware():
    argv = ["--algo", "mdqn", "--stuck-on-rate", "0.0904", "--stuck-off-rate", "0.0175"]
    spec = spec_from_args(build_parser().parse_args([*argv, "--fault-aware", "--out", "x"]))
    assert spec.mdqn == {
        "hardware": {"stuck_on_rate": 0.0904, "stuck_off_rate": 0.0175, "fault_aware": True}
    }
    hw = NoiseModel(**spec.mdqn).hardware
    assert (hw.stuck_on_rate, hw.stuck_off_rate, hw.fault_aware) == (0.0904, 0.0175, True)
    assert spec.to_dict()["mdqn"] == spec.mdqn  # plain JSON in the sidecar
    plain = spec_from_args(build_parser().parse_args(["--algo", "mdqn", "--out", "x"]))
    assert plain.mdqn == {}
