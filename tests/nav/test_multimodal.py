"""Tests of nav.multimodal: gate wiring and joint training, decision-level fusion."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import nav  # noqa: F401  (registers the env ids)
from nav.agents import DQNConfig, run_episode
from nav.env import observation_layout
from nav.multimodal import DecisionFusionQ, FeatureGate, MultiModalAgent, modality_act_input


def test_gate_reads_the_level_plane_and_the_flags():
    layout = observation_layout((4, 4, 1))
    gate = FeatureGate(layout)
    obs = torch.arange(331, dtype=torch.float32).reshape(1, -1)
    # the patch is ordered ((dx + 4)·9 + (dy + 4))·3 + (dz + 1): dz = 0 is every third from 1
    expected = torch.tensor([c * 3 + 1 for c in range(81)], dtype=torch.float32)
    assert torch.equal(obs.index_select(-1, gate.plane_index)[0], expected)
    with torch.no_grad():
        gate.fusion.gate.weight.zero_()
        gate.fusion.gate.bias.fill_(50.0)  # α → 1: the fused block is the geometric plane
    out = gate(obs)
    assert torch.allclose(out[0, 243:324], expected)
    assert torch.equal(out[0, :243], obs[0, :243]) and torch.equal(out[0, 324:], obs[0, 324:])


def test_gate_is_trained_with_the_network():
    agent = MultiModalAgent(331, 6, DQNConfig(batch_size=8, learning_starts=8, hidden=(8,)))
    w0 = agent.feature_gate.fusion.gate.weight.detach().clone()
    rng = np.random.default_rng(0)
    for _ in range(20):
        agent.observe(
            rng.uniform(0, 1, 331).astype(np.float32),
            int(rng.integers(6)),
            float(rng.normal()),
            rng.uniform(0, 1, 331).astype(np.float32),
            False,
        )
    assert agent.updates > 0
    assert not torch.equal(agent.feature_gate.fusion.gate.weight, w0)
    # the target network has its own gate copy
    assert agent.target[0] is not agent.online[0]
    assert [type(m).__name__ for m in agent.mlp] == ["Linear", "ReLU", "Linear"]


def test_multimodal_checkpoint_round_trip(tmp_path):
    agent = MultiModalAgent(331, 6, DQNConfig(hidden=(8,)), seed=2)
    agent.save(tmp_path / "m.pt")
    back = MultiModalAgent.load(tmp_path / "m.pt")
    x = np.random.default_rng(1).uniform(0, 1, (3, 331))
    np.testing.assert_array_equal(back.network_q(x), agent.network_q(x))


def test_decision_fusion_is_the_weighted_sum():
    rng = np.random.default_rng(0)
    table = rng.normal(size=(3, 5))

    def base(states):
        return states @ table

    states = rng.normal(size=(3, 3))
    weights = np.array([0.2, 0.5, 0.3])
    expected = sum(weights[i] * (states[i] @ table) for i in range(3))
    np.testing.assert_allclose(DecisionFusionQ(base)((states, weights)), expected, rtol=1e-6)


def test_decision_fusion_skips_zero_weight_modalities():
    seen = []

    def base(states):
        seen.append(len(states))
        return np.ones((len(states), 2))

    DecisionFusionQ(base)((np.zeros((3, 4)), np.array([1.0, 0.0, 0.0])))
    assert seen == [1]


@pytest.mark.parametrize("weights", [[0.5, 0.6, -0.1], [0.2, 0.2, 0.2]])
def test_decision_fusion_rejects_bad_weights(weights):
    with pytest.raises(ValueError, match="weights"):
        DecisionFusionQ(lambda s: s)((np.zeros((3, 2)), np.array(weights)))


def test_single_sensing_decision_fusion_equals_the_plain_policy():
    env = gym.make("nav/UAVGrid-v0", sensing="single", modality_states=True, max_episode_steps=20)
    agent = MultiModalAgent(331, 6, DQNConfig(hidden=(16,)), seed=0)
    plain = run_episode(env, agent, learn=False, epsilon=0.0, seed=4)
    agent.q_function = DecisionFusionQ(agent.network_q)
    fused = run_episode(env, agent, learn=False, epsilon=0.0, seed=4, act_input=modality_act_input)
    assert fused.length == plain.length and fused.info["pose"] == plain.info["pose"]


def test_multi_sensing_fusion_runs_with_the_env_weights():
    env = gym.make("nav/UAVGrid-v0", modality_states=True, max_episode_steps=5)
    agent = MultiModalAgent(331, 6, DQNConfig(hidden=(16,)), seed=0)
    agent.q_function = DecisionFusionQ(agent.network_q)
    obs, info = env.reset(seed=0)
    states, weights = modality_act_input(obs, info)
    assert states.shape == (3, 331) and weights.sum() == pytest.approx(1.0)
    q = agent.q_values((states, weights))
    np.testing.assert_allclose(q, weights @ agent.network_q(states), rtol=1e-5, atol=1e-6)


def test_act_input_requires_modality_states():
    with pytest.raises(ValueError, match="modality_states=True"):
        modality_act_input(None, {"decision_weights": np.ones(3) / 3})
