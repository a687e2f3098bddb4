"""Tests of ``nav.train --init`` (nav.training.finetune): a new run started from a trained
checkpoint's weights."""

from __future__ import annotations

import json

import pytest
import torch

from memcosim.cli import run_cli
from nav.agents import DQNAgent, DQNConfig, env_dims
from nav.policies import load_bundled_policy
from nav.train import main
from nav.training.runner import run_training
from nav.training.spec import TrainSpec, make_agent

torch.set_num_threads(1)

#: One short training episode without a gradient update (learning starts at 1000 transitions).
ONE = ["--episodes", "1", "--train-max-steps", "12", "--eval-episodes", "1", "--quiet"]


@pytest.fixture
def checkpoint(tmp_path):
    """A checkpoint for the static env's observation (331 values, 6 actions, widths 64, 64)
    whose online network differs from its target and from every run's seeded start."""
    spec = TrainSpec()
    agent = DQNAgent(*env_dims(spec.make_env(training=True)), spec.dqn_config(), seed=7)
    with torch.no_grad():
        for p in agent.online.parameters():
            p.add_(0.25)
    agent.save(tmp_path / "ck.pt")
    return tmp_path / "ck.pt", {k: v.clone() for k, v in agent.online.state_dict().items()}


def _equal(state, reference):
    return state.keys() == reference.keys() and all(
        torch.equal(state[k], reference[k]) for k in reference
    )


@pytest.mark.parametrize("algo", ["ddqn", "mdqn"])
def test_init_starts_both_networks_from_the_checkpoints_online_weights(checkpoint, algo):
    path, weights = checkpoint
    spec = TrainSpec(algo=algo, init=str(path))
    agent = make_agent(spec, spec.make_env(training=True))
    assert _equal(agent.online.state_dict(), weights)
    assert _equal(agent.target.state_dict(), weights)
    # the rest is the run's own: a fresh start of its schedule, optimizer and buffer
    assert (agent.env_steps, agent.updates, agent.episodes, len(agent.replay)) == (0, 0, 0, 0)
    assert agent.epsilon == spec.dqn_config().epsilon.start
    assert agent.optimizer.state_dict()["state"] == {}
    assert agent.config == spec.dqn_config()
    fresh = make_agent(TrainSpec(algo=algo), spec.make_env(training=True))
    assert not _equal(fresh.online.state_dict(), weights)


def test_init_run_keeps_the_weights_until_it_learns_and_records_its_source(checkpoint, tmp_path):
    path, weights = checkpoint
    out = tmp_path / "run"
    assert run_cli(main, ["--init", str(path), *ONE, "--out", str(out)]) == 0
    last = DQNAgent.load(out / "last.pt")
    assert last.updates == 0 and _equal(last.online.state_dict(), weights)
    assert json.loads((out / "summary.json").read_text())["spec"]["init"] == str(path)
    for name in ("best", "last"):
        sidecar = json.loads((out / f"{name}.json").read_text())
        assert sidecar["extra"]["train_spec"]["init"] == str(path)


def test_init_takes_a_bundled_policy_by_name_and_a_resumed_run_keeps_the_record(tmp_path):
    spec = TrainSpec(
        scenario="dynamic", episodes=1, train_max_steps=12, eval_episodes=1, init="dynamic"
    )
    run = run_training(spec, tmp_path / "a")
    bundled = load_bundled_policy("dynamic").online.state_dict()
    assert run.agent.updates == 0 and _equal(run.agent.online.state_dict(), bundled)
    assert run.summary["spec"]["init"] == "dynamic"
    again = run_training(spec, resume=tmp_path / "a" / "last.pt")
    assert again.summary["spec"]["init"] == "dynamic" and again.episodes["episode"].tolist() == [2]


@pytest.mark.parametrize(
    "dims, hidden, what",
    [
        ((10, 6), (64, 64), "obs_dim 10, the run has 331"),
        ((331, 4), (64, 64), "n_actions 4, the run has 6"),
        ((331, 6), (32,), "hidden widths 32, the run has 64,64"),
    ],
)
def test_a_checkpoint_that_does_not_fit_is_refused_with_one_line(
    dims, hidden, what, tmp_path, capsys
):
    DQNAgent(*dims, DQNConfig(hidden=hidden), seed=0).save(tmp_path / "ck.pt")
    out = tmp_path / "run"
    assert run_cli(main, ["--init", str(tmp_path / "ck.pt"), *ONE, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--init" in err[0] and what in err[0]
    assert not out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["--init", "dynamic", "--resume", "last.pt"],
        ["--init", "nosuch.pt"],
        ["--env", "dynamic", "--init", "dynamic", "--hidden", "32"],
    ],
)
def test_bad_init_exits_2_with_one_line_naming_it(argv, tmp_path, capsys):
    out = tmp_path / "run"
    assert run_cli(main, [*argv, *ONE, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--init" in err[0]
    assert not out.exists()


def test_spec_records_init_only_when_given():
    assert "init" not in TrainSpec().to_dict()
    spec = TrainSpec(init="dynamic")
    assert spec.to_dict()["init"] == "dynamic" and TrainSpec(**spec.to_dict()) == spec
    with pytest.raises(ValueError, match="init"):
        TrainSpec(init="")
