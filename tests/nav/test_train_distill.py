"""Tests of ``nav.train --objective distill`` (nav.training.distill): fault-injection
distillation of a trained policy."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from memcosim.cli import run_cli
from nav.mdqn import HardwareAwareAgent
from nav.train import main
from nav.training.distill import DistillConfig, advantages
from nav.training.runner import run_training
from nav.training.spec import TrainSpec, make_agent

torch.set_num_threads(1)

#: Chen et al. (IEEE Trans. Computers 2015)'s measured rates, fault-aware pairs.
CHEN = {"hardware": {"stuck_on_rate": 0.0904, "stuck_off_rate": 0.0175, "fault_aware": True}}


def _spec(**overrides) -> TrainSpec:
    """A short distillation of the bundled dynamic policy: 2 rounds of 1 student episode."""
    options = dict(
        scenario="dynamic",
        algo="mdqn",
        objective="distill",
        init="dynamic",
        mdqn=CHEN,
        episodes=2,
        eval_every=1,
        eval_episodes=1,
        train_max_steps=40,
        eval_max_steps=40,
        lr=3e-4,
        distill={"steps": 40, "batch_size": 64},
    )
    return TrainSpec(**{**options, **overrides})


def _chip_error(agent: HardwareAwareAgent, x: torch.Tensor, target: torch.Tensor) -> float:
    """Mean over 16 chips drawn from a fixed generator of ‖A(chip) − A_teacher‖² on ``x``."""
    agent.noise_gen.manual_seed(12345)
    errors = []
    with torch.no_grad():
        for _ in range(16):
            with agent.on_chip(agent.draw_chip()):
                errors.append(float(torch.mean((advantages(agent.train_q(x)) - target) ** 2)))
    return float(np.mean(errors))


@pytest.fixture(scope="module")
def distilled(tmp_path_factory):
    out = tmp_path_factory.mktemp("distill") / "run"
    return run_training(_spec(), out, command="test"), out


def test_the_student_matches_the_teacher_on_new_chips_better_than_the_teacher_does(distilled):
    """On chips the run never drew, the distilled weights' advantages lie closer to the
    teacher's fault-free ones than the teacher's own weights through the same chips."""
    run, _ = distilled
    spec = _spec()
    teacher = make_agent(spec, spec.make_env(training=True))  # the init's weights, same noise
    env = spec.make_env(training=False)
    obs, _ = env.reset(seed=3)
    states = [obs]
    for action in np.random.default_rng(0).integers(6, size=63):
        obs, *_ = env.step(int(action))
        states.append(obs)
    x = torch.as_tensor(np.stack(states), dtype=torch.float32)
    with torch.no_grad():
        target = advantages(teacher.online(x))
    assert _chip_error(run.agent, x, target) < 0.8 * _chip_error(teacher, x, target)


def test_a_distillation_writes_the_runs_files_and_records_what_it_fitted(distilled):
    run, out = distilled
    assert {p.name for p in out.iterdir()} >= {
        "episodes.csv", "learning_curve.png", "best.pt", "best.json", "last.pt", "summary.json"
    }  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    rounds = summary["distill"]["round_losses"]
    assert len(rounds) == 2 and all(np.isfinite(rounds))
    # every observation acted on is a state: the teacher's first round plus both student episodes
    assert summary["distill"]["states"] > run.episodes["length"].sum()
    assert summary["spec"]["objective"] == "distill" and summary["spec"]["init"] == "dynamic"
    sidecar = json.loads((out / "best.json").read_text())
    assert sidecar["extra"]["train_spec"]["mdqn"] == CHEN  # what cosim.policy reads
    assert set(summary) >= {"mdqn", "mdqn_best"}
    assert run.episodes["greedy_success"].notna().sum() == 2


def test_same_seed_same_distillation(distilled, tmp_path):
    run, _ = distilled
    again = run_training(_spec(), None, command="test")
    for a, b in zip(run.agent.online.parameters(), again.agent.online.parameters(), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"init": None}, "objective 'distill' needs"),
        ({"algo": "ddqn"}, "objective 'distill' needs"),
        ({"objective": "td"}, "distill options need objective 'distill'"),
        ({"distill": {"steps": 0}}, "distill.steps"),
        ({"distill": {"student_epsilon": 1.5}}, "distill.student_epsilon"),
        ({"objective": "bc"}, "objective must be one of td, distill"),
    ],
)
def test_bad_distillation_specs_are_refused_naming_the_field(overrides, message):
    with pytest.raises(ValueError, match=message):
        _spec(**overrides)
    with pytest.raises(TypeError):
        DistillConfig(rounds=3)  # type: ignore[call-arg]


@pytest.mark.parametrize(
    "argv",
    [
        ["--objective", "distill", "--algo", "mdqn"],  # no teacher
        ["--objective", "distill", "--init", "dynamic"],  # not mdqn
        ["--objective", "distill", "--init", "dynamic", "--algo", "mdqn", "--resume", "x.pt"],
    ],
)
def test_misplaced_objective_exits_2_with_one_line_before_anything_runs(argv, tmp_path, capsys):
    out = tmp_path / "run"
    assert run_cli(main, ["--env", "dynamic", *argv, "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("objective" in err[0] or "--init" in err[0]), err
    assert not out.exists()


def test_spec_records_the_objective_only_when_distilling():
    assert "objective" not in TrainSpec().to_dict() and "distill" not in TrainSpec().to_dict()
    spec = _spec()
    assert TrainSpec(**spec.to_dict()) == spec
