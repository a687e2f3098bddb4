"""Tests of the bundled policies: loading, provenance, size, greedy flight; a slow retrain."""

from __future__ import annotations

import importlib.resources
import shlex

import gymnasium as gym
import pytest

import nav  # noqa: F401  (registers the env ids)
from nav.agents import DQNAgent
from nav.policies import (
    ALL_POLICIES,
    FAULT_TOLERANT,
    POLICY_NAMES,
    TRAINING_SEEDS,
    bundled_sidecar,
    export_policy,
    load_bundled_policy,
)
from nav.train import build_parser, spec_from_args
from nav.training.metrics import greedy_stats, optimal_path_length
from nav.training.runner import run_training
from nav.training.spec import TrainSpec

#: Training env of each scenario, and (for POLICY_NAMES) the env each policy is flown in.
ENV_IDS = {
    "static": "nav/UAVGrid-v0",
    "dynamic": "nav/UAVGridDynamic-v0",
    "crossing-random": "nav/UAVGridCrossingRandom-v0",
    "crossing": "nav/UAVGridCrossing-v0",
}


def _fly(agent: DQNAgent, env_id: str, seed: int) -> tuple[bool, int]:
    env = gym.make(env_id)  # the env's defaults: sensing "multi", 128 steps
    obs, _ = env.reset(seed=seed)
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(agent.act(obs, epsilon=0.0))
        steps += 1
        if terminated or truncated:
            return bool(info["events"]["goal"]), steps


def _scenario(name):
    if name in FAULT_TOLERANT:
        return FAULT_TOLERANT[name]
    return next(s for s, names in TRAINING_SEEDS.items() if name in names)


@pytest.mark.parametrize("name", ALL_POLICIES)
def test_bundled_policy_loads_with_the_env_observation(name):
    agent = load_bundled_policy(name)
    env = gym.make(ENV_IDS[_scenario(name)])
    assert (agent.obs_dim, agent.n_actions) == (env.observation_space.shape[0], env.action_space.n)


@pytest.mark.parametrize("name", ALL_POLICIES)
def test_bundled_policy_records_the_command_that_made_it(name):
    meta = bundled_sidecar(name)
    argv = shlex.split(meta["command"])
    assert argv[:3] == ["python", "-m", "nav.train"]
    args = build_parser().parse_args(argv[3:])
    assert args.scenario == _scenario(name) and args.seed == meta["seed"]
    # the command, run today, trains with exactly the recorded spec
    assert spec_from_args(args).to_dict() == meta["extra"]["source"]["train_spec"]
    assert meta["extra"]["source"]["train_spec"]["sensing"] == "multi"


def test_further_training_seeds_share_the_command_but_the_seed():
    for scenario, names in TRAINING_SEEDS.items():
        specs = [bundled_sidecar(n)["extra"]["source"]["train_spec"] for n in names]
        seeds = [spec.pop("seed") for spec in specs]
        assert len(set(seeds)) == len(names)
        assert all(spec == specs[0] for spec in specs), scenario


@pytest.mark.parametrize("name", ALL_POLICIES)
def test_bundled_policy_files_are_small(name):
    folder = importlib.resources.files("nav.policies")
    assert (folder / f"{name}.pt").stat().st_size < 300_000  # type: ignore[attr-defined]


@pytest.mark.parametrize("name", [n for n in POLICY_NAMES if n != "crossing"])
def test_bundled_policy_reaches_the_goal_near_the_optimum(name):
    agent = load_bundled_policy(name)
    env = gym.make(ENV_IDS[name])
    optimum = optimal_path_length(env)
    results = [_fly(agent, ENV_IDS[name], seed) for seed in range(3)]
    assert all(goal for goal, _ in results)
    assert all(optimum <= steps <= 1.1 * optimum for _, steps in results)


def test_crossing_policy_avoids_the_movers_that_the_static_optimum_meets():
    """The crossing env's static optimum collides; the policy reaches the goal anyway (by a
    detour) on sensor seeds 0..2."""
    from nav.world import static_optimum_meets

    env = gym.make(ENV_IDS["crossing"])
    assert static_optimum_meets(env.unwrapped.world)[1] is not None
    agent = load_bundled_policy("crossing")
    assert all(goal for goal, _ in (_fly(agent, ENV_IDS["crossing"], seed) for seed in range(3)))


def test_unknown_policy_name_is_a_clear_error():
    with pytest.raises(ValueError, match="static, static_s3, static_s4, dynamic"):
        load_bundled_policy("orbit")


def test_export_drops_optimizer_state_and_keeps_weights(tmp_path):
    run = run_training(
        TrainSpec(episodes=2, eval_every=2, eval_episodes=1, train_max_steps=80), tmp_path / "r"
    )
    out = export_policy(tmp_path / "r" / "best.pt", tmp_path / "p.pt", note="x")
    slim = DQNAgent.load(out.with_suffix(".pt"))
    for a, b in zip(slim.linear_layers(), run.agent.linear_layers(), strict=True):
        assert (a[0] == b[0]).all() and (a[1] == b[1]).all()
    assert slim.optimizer.state_dict()["state"] == {}
    assert slim.env_steps == run.agent.env_steps


@pytest.mark.slow
def test_retraining_the_dynamic_policy_with_its_command_succeeds(tmp_path):
    meta = bundled_sidecar("dynamic")
    argv = shlex.split(meta["command"])[3:]
    out = argv.index("--out")
    argv[out + 1] = str(tmp_path)
    spec = spec_from_args(build_parser().parse_args(argv))
    run_training(spec, tmp_path)
    agent = DQNAgent.load(tmp_path / "best.pt")
    g = greedy_stats(spec.make_env(training=False), agent, 10, 5000)
    # Training is seeded but not bit-reproducible across CPUs and BLAS builds (float
    # reductions run in other orders), so the retrained policy is another sample of the same
    # recipe: it must have learned (an untrained network never reaches the goal) and fly the
    # optimum when it succeeds; its success rate is not the bundled policy's. On an AMD EPYC
    # with this environment's numpy it reached the goal in 5 of 10 evaluation episodes.
    assert g.success >= 0.5
    assert g.path_length <= 1.1 * optimal_path_length(spec.make_env(training=False))


@pytest.mark.parametrize("name", list(FAULT_TOLERANT))
def test_fault_tolerant_policy_flies_drawn_faulty_chips_its_teacher_does_not(name):
    """Distilled from its env's policy at the rates its sidecar records: on 10 chips drawn at
    those rates (one generator seed for both), it reaches the goal more often than its teacher."""
    from nav.mdqn import HardwareAwareAgent, NoiseModel
    from nav.training.distill import greedy_on_chips

    spec = TrainSpec(**bundled_sidecar(name)["extra"]["source"]["train_spec"])
    assert spec.objective == "distill" and spec.init in TRAINING_SEEDS[FAULT_TOLERANT[name]]
    assert spec.mdqn["hardware"]["stuck_on_rate"] > 0
    env = spec.make_env(training=False)
    rates = []
    for policy in (spec.init, name):
        agent = load_bundled_policy(policy)
        chip = HardwareAwareAgent(agent.obs_dim, agent.n_actions, agent.config, seed=99,
                                  noise=NoiseModel(**spec.mdqn))  # fmt: skip
        chip.online.load_state_dict(agent.online.state_dict())
        rates.append(greedy_on_chips(chip, env, 10, seed=5000)[0])
    teacher, student = rates
    assert student >= teacher + 0.3, rates
