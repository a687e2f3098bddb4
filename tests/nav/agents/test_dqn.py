"""DQN / Double DQN: TD targets, terminal handling, updates, masking, the Q hook, learning."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info, threadpool_limits
from torch import nn

from nav.agents import DQNAgent, DQNConfig, EpsilonSchedule, evaluate, train
from nav.agents.dqn import clip_gradients
from nav.agents.loop import run_episode


def _linear_agent(double: bool = False, **cfg) -> DQNAgent:
    """obs_dim 2, 2 actions, Q(s) = W s (no hidden layer, zero bias): hand-settable."""
    config = DQNConfig(hidden=(), double=double, **cfg)
    return DQNAgent(2, 2, config, seed=0)


def _set(net: nn.Sequential, weight, bias=(0.0, 0.0)) -> None:
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor(weight, dtype=torch.float32))
        net[0].bias.copy_(torch.tensor(bias, dtype=torch.float32))


def test_td_target_on_hand_transitions():
    agent = _linear_agent()
    _set(agent.target, [[1.0, 0.5], [3.0, -1.0]])  # Q⁻([1,0]) = (1, 3); Q⁻([0,1]) = (0.5, -1)
    gamma = agent.config.gamma
    y = agent.td_targets(
        rewards=[0.0, 2.0, -1.0],
        next_obs=[[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]],
        terminated=[False, False, False],
    )
    np.testing.assert_allclose(
        y.numpy(), [gamma * 3.0, 2.0 + gamma * 0.5, -1.0 + gamma * 4.0], rtol=1e-6
    )


def test_terminated_does_not_bootstrap_truncated_does():
    agent = _linear_agent(learning_starts=0, batch_size=1)
    _set(agent.target, [[1.0, 0.0], [3.0, 0.0]])
    # the same transition, once ended by reaching a terminal state, once by a time limit
    agent.observe([0, 1], 0, 1.0, [1, 0], terminated=True, truncated=False)
    agent.observe([0, 1], 0, 1.0, [1, 0], terminated=False, truncated=True)
    b = agent.replay._batch(np.arange(2))
    assert b.terminated.tolist() == [True, False] and b.truncated.tolist() == [False, True]
    y = agent.td_targets(b.rewards, b.next_obs, b.terminated, b.next_mask).numpy()
    np.testing.assert_allclose(y, [1.0, 1.0 + agent.config.gamma * 3.0], rtol=1e-6)


def test_double_dqn_target_differs_where_it_should():
    dqn, ddqn = _linear_agent(False), _linear_agent(True)
    for a in (dqn, ddqn):
        _set(a.target, [[1.0, 0.0], [3.0, 2.0]])  # target: a′=1 best at s′=[1,0] and [0,1]
        _set(a.online, [[5.0, 0.0], [2.0, 1.0]])  # online: a′=0 best at [1,0], a′=1 at [0,1]
    args = ([0.0, 0.0], [[1.0, 0.0], [0.0, 1.0]], [False, False])
    g = dqn.config.gamma
    y_dqn = dqn.td_targets(*args).numpy()
    y_ddqn = ddqn.td_targets(*args).numpy()
    # s′=[1,0]: the online argmax (0) differs from the target's (1) → DDQN uses Q⁻(s′, 0) = 1
    # s′=[0,1]: both argmaxes are 1 → the targets agree
    np.testing.assert_allclose(y_dqn, [g * 3.0, g * 2.0], rtol=1e-6)
    np.testing.assert_allclose(y_ddqn, [g * 1.0, g * 2.0], rtol=1e-6)
    # Double DQN never exceeds DQN's max
    assert np.all(y_ddqn <= y_dqn + 1e-6)


def test_masked_actions_are_excluded_from_the_target():
    for double in (False, True):
        agent = _linear_agent(double)
        _set(agent.target, [[1.0, 0.0], [3.0, 0.0]])
        _set(agent.online, [[1.0, 0.0], [3.0, 0.0]])
        y = agent.td_targets([0.0], [[1.0, 0.0]], [False], next_mask=[[True, False]])
        assert float(y[0]) == pytest.approx(agent.config.gamma * 1.0)


def test_sgd_update_moves_q_by_the_closed_form_step():
    # one transition, batch 1, plain SGD, no clipping: for Q = w·x + b and L = (q − y)²,
    # q_new = q − 2·lr·(q − y)·(‖x‖² + 1)
    cfg = DQNConfig(
        hidden=(),
        optimizer="sgd",
        lr=0.01,
        batch_size=1,
        learning_starts=1,
        max_grad_norm=None,
        target_update_every=10**6,
    )
    agent = DQNAgent(2, 2, cfg, seed=0)
    _set(agent.online, [[0.5, -0.2], [0.1, 0.3]], bias=[0.1, -0.1])
    agent.sync_target()
    x, x2 = np.array([1.0, 2.0]), np.array([0.0, 1.0])
    q0 = agent.network_q(x)[1]
    y = 0.5 + cfg.gamma * agent.network_q(x2).max()
    out = agent.observe(x, 1, 0.5, x2, terminated=False)
    assert out is not None and agent.updates == 1
    expected = q0 - 2 * cfg.lr * (q0 - y) * (x @ x + 1)
    assert agent.network_q(x)[1] == pytest.approx(expected, rel=1e-5)
    assert out["loss"] == pytest.approx((q0 - y) ** 2, rel=1e-5)


def test_huber_loss_caps_the_step_for_large_errors():
    cfg = DQNConfig(
        hidden=(),
        optimizer="sgd",
        lr=0.01,
        batch_size=1,
        learning_starts=1,
        max_grad_norm=None,
        loss="huber",
        huber_delta=1.0,
    )
    agent = DQNAgent(2, 2, cfg, seed=0)
    _set(agent.online, [[0.0, 0.0], [0.0, 0.0]])
    agent.sync_target()
    x = np.array([1.0, 2.0])
    agent.observe(x, 0, 100.0, x, terminated=True)  # y = 100, q = 0, |error| ≫ δ
    # gradient of Huber is −δ: q_new = lr·δ·(‖x‖² + 1)
    assert agent.network_q(x)[0] == pytest.approx(0.01 * 1.0 * 6.0, rel=1e-5)


def test_gradient_clipping_limits_the_update_norm():
    cfg = DQNConfig(
        hidden=(), optimizer="sgd", lr=0.1, batch_size=1, learning_starts=1, max_grad_norm=0.5
    )
    agent = DQNAgent(2, 2, cfg, seed=0)
    before = [p.detach().clone() for p in agent.online.parameters()]
    out = agent.observe([1.0, 2.0], 0, 1_000.0, [1.0, 2.0], terminated=True)
    assert out["grad_norm"] > 0.5  # the norm before clipping is reported
    step = torch.cat(
        [
            (p.detach() - b).reshape(-1)
            for p, b in zip(agent.online.parameters(), before, strict=True)
        ]
    )
    assert float(step.norm()) == pytest.approx(0.1 * 0.5, rel=1e-4)


@pytest.mark.parametrize("max_norm", [0.05, 3.0, 1e3, None])
def test_clip_gradients_matches_torch_clip_grad_norm(max_norm):
    torch.manual_seed(1)
    net = nn.Sequential(nn.Linear(5, 4), nn.ReLU(), nn.Linear(4, 3))
    net(torch.randn(7, 5)).square().sum().backward()
    reference = copy.deepcopy(net)
    for p, q in zip(net.parameters(), reference.parameters(), strict=True):
        q.grad = p.grad.clone()
    norm = clip_gradients(net.parameters(), max_norm)
    limit = math.inf if max_norm is None else max_norm
    expected = nn.utils.clip_grad_norm_(reference.parameters(), limit)
    assert norm == pytest.approx(float(expected), rel=1e-6)
    for p, q in zip(net.parameters(), reference.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-6, atol=0.0)
    clipped = torch.cat([p.grad.reshape(-1) for p in net.parameters()]).norm()
    assert float(clipped) <= limit * (1 + 1e-6)


def test_learning_starts_and_target_sync_in_env_steps():
    cfg = DQNConfig(hidden=(), batch_size=2, learning_starts=3, target_update_every=5)
    agent = DQNAgent(2, 2, cfg, seed=1)
    outs = [agent.observe([k, 1], k % 2, 1.0, [k + 1, 1], terminated=False) for k in range(4)]
    assert [o is None for o in outs] == [True, True, False, False]
    assert agent.updates == 2
    differs = any(
        not torch.equal(a, b)
        for a, b in zip(
            agent.online.state_dict().values(), agent.target.state_dict().values(), strict=True
        )
    )
    assert differs  # 4 env steps: not yet synced
    agent.observe([4, 1], 0, 1.0, [5, 1], terminated=False)
    for a, b in zip(
        agent.online.state_dict().values(), agent.target.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)


def test_target_sync_can_count_gradient_updates():
    cfg = DQNConfig(
        hidden=(),
        batch_size=1,
        learning_starts=4,
        target_update_every=2,
        target_update_unit="updates",
    )
    agent = DQNAgent(2, 2, cfg, seed=1)
    for k in range(4):  # 4 env steps, first update on the 4th → updates = 1: no sync yet
        agent.observe([k, 1], 0, 1.0, [k + 1, 1], terminated=False)
    assert agent.updates == 1
    assert not torch.equal(agent.online[0].weight, agent.target[0].weight)
    agent.observe([5, 1], 0, 1.0, [6, 1], terminated=False)  # update 2 → sync
    assert torch.equal(agent.online[0].weight, agent.target[0].weight)


def test_act_respects_the_mask_both_random_and_greedy():
    agent = DQNAgent(2, 4, DQNConfig(hidden=()), seed=0)
    _set_q = agent.online[0]
    with torch.no_grad():
        _set_q.weight.zero_()
        _set_q.bias.copy_(torch.tensor([0.0, 5.0, 1.0, 2.0]))
    mask = np.array([True, False, True, False])
    assert agent.act([0, 0], epsilon=0.0) == 1
    assert agent.act([0, 0], epsilon=0.0, mask=mask) == 2
    drawn = {agent.act([0, 0], epsilon=1.0, mask=mask) for _ in range(200)}
    assert drawn == {0, 2}
    with pytest.raises(ValueError, match="allows no action"):
        agent.act([0, 0], mask=[False] * 4)
    with pytest.raises(ValueError, match="no action in a non-terminal"):
        agent.observe([0, 0], 0, 0.0, [0, 0], terminated=False, next_mask=[False] * 4)


def test_q_function_hook_replaces_act_time_q_values():
    agent = DQNAgent(3, 3, seed=0)
    calls = []

    def fused(obs):
        calls.append(obs)
        return np.array([0.0, 0.0, 9.0])

    agent.q_function = fused
    structured = {"lidar": np.zeros(3), "camera": np.ones(3)}  # passed through untouched
    assert agent.act(structured, epsilon=0.0) == 2
    assert calls[-1] is structured
    np.testing.assert_array_equal(agent.q_values(structured), [0.0, 0.0, 9.0])
    agent.q_function = lambda obs: np.zeros(5)
    with pytest.raises(ValueError, match="n_actions = 3"):
        agent.q_values(np.zeros(3))
    agent.q_function = None  # back to the network
    np.testing.assert_allclose(agent.q_values(np.zeros(3)), agent.network_q(np.zeros(3)))


def _torch_q(agent, x):
    with torch.no_grad():
        return agent.online(torch.as_tensor(np.atleast_2d(x), dtype=torch.float32)).numpy()


def test_network_q_equals_the_torch_forward_and_follows_the_parameters():
    cfg = DQNConfig(optimizer="sgd", lr=0.5, batch_size=4, learning_starts=4)
    agent = DQNAgent(5, 3, cfg, seed=2)
    x = np.random.default_rng(0).normal(size=(7, 5))
    np.testing.assert_allclose(agent.network_q(x), _torch_q(agent, x), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(agent.network_q(x[0]), _torch_q(agent, x[0])[0], rtol=1e-5)
    before = agent.network_q(x)
    for k in range(6):  # gradient steps change the weights in place
        agent.observe(x[k], k % 3, 10.0, x[k + 1], terminated=True)
    assert not np.allclose(agent.network_q(x), before)
    np.testing.assert_allclose(agent.network_q(x), _torch_q(agent, x), rtol=1e-5, atol=1e-6)
    with torch.no_grad():  # a replaced parameter, and a replaced network
        agent.online[0].weight = nn.Parameter(torch.zeros_like(agent.online[0].weight))
    np.testing.assert_allclose(agent.network_q(x), _torch_q(agent, x), rtol=1e-5, atol=1e-6)
    agent.online = nn.Sequential(nn.Linear(5, 4), nn.Tanh(), nn.Linear(4, 3))
    np.testing.assert_allclose(agent.network_q(x), _torch_q(agent, x), rtol=1e-5, atol=1e-6)


def test_loop_can_feed_act_something_else_than_the_observation(chain_env):
    env = chain_env(n=4, time_limit=6)
    agent = DQNAgent.for_env(env, DQNConfig(learning_starts=1000), seed=0)
    seen = []

    def hook(x):
        seen.append(x)
        return np.array([0.0, 1.0])  # always right

    agent.q_function = hook
    stats = evaluate(env, agent, episodes=1, act_input=lambda obs, info: ("fused", obs, info))[0]
    assert stats.terminated and stats.length == 3
    assert all(x[0] == "fused" and x[1].shape == (4,) for x in seen) and len(seen) == 3


def test_network_is_a_plain_sequential_of_linear_and_relu():
    agent = DQNAgent(7, 6, DQNConfig(hidden=(32, 16)), seed=0)
    assert isinstance(agent.online, nn.Sequential)
    assert [type(m) for m in agent.online] == [nn.Linear, nn.ReLU, nn.Linear, nn.ReLU, nn.Linear]
    shapes = [(w.shape, b.shape) for w, b in agent.linear_layers()]
    assert shapes == [((32, 7), (32,)), ((16, 32), (16,)), ((6, 16), (6,))]
    assert agent.network_q(np.zeros((5, 7))).shape == (5, 6)
    assert agent.network_q(np.zeros(7)).shape == (6,)


def test_same_seed_same_network_different_seed_different():
    a, b, c = (DQNAgent(4, 3, seed=s) for s in (5, 5, 6))
    assert torch.equal(a.online[0].weight, b.online[0].weight)
    assert not torch.equal(a.online[0].weight, c.online[0].weight)
    state = torch.get_rng_state()
    DQNAgent(4, 3, seed=9)
    assert torch.equal(torch.get_rng_state(), state)  # construction leaves the global RNG alone


def test_table2_defaults():
    cfg = DQNConfig()
    assert (cfg.gamma, cfg.lr, cfg.buffer_size, cfg.target_update_every) == (
        0.99,
        0.01,
        50_000,
        400,
    )
    assert cfg.target_update_unit == "env_steps" and cfg.double is False and cfg.algo == "dqn"
    assert DQNConfig(double=True).algo == "ddqn"


def _blas_threads() -> set[int]:
    return {pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}


def test_constructing_an_agent_leaves_the_thread_counts_alone():
    """Thread counts are process-wide: a library object must not change them (a notebook that
    builds an agent keeps its threads)."""
    with threadpool_limits(2, user_api="blas"):
        before = torch.get_num_threads()
        torch.set_num_threads(2)
        try:
            DQNAgent(2, 2, seed=0)
            assert _blas_threads() == {2} and torch.get_num_threads() == 2
        finally:
            torch.set_num_threads(before)


def test_older_sidecars_with_a_thread_count_still_load():
    data = DQNConfig().to_dict()
    assert "torch_threads" not in data
    assert DQNConfig.from_dict({**data, "torch_threads": 1}) == DQNConfig()
    with pytest.raises(ValueError, match=r"unknown DQN config field.*threads_per_core"):
        DQNConfig.from_dict({**data, "threads_per_core": 1})


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"gamma": 1.5}, "gamma"),
        ({"lr": 0.0}, "lr"),
        ({"buffer_size": 0}, "buffer_size"),
        ({"learning_starts": 60_000}, "learning_starts"),
        ({"loss": "l1"}, "loss"),
        ({"target_update_unit": "episodes"}, "target_update_unit"),
        ({"hidden": (8, 0)}, "hidden"),
        ({"max_grad_norm": -1.0}, "max_grad_norm"),
        ({"optimizer": "lbfgs"}, "optimizer"),
        ({"batch_size": 3.5}, "batch_size"),
    ],
)
def test_config_rejects_bad_values(changes, match):
    with pytest.raises(ValueError, match=match):
        DQNConfig(**changes)


def test_config_dict_round_trip():
    cfg = DQNConfig(
        double=True, hidden=(8, 8), epsilon=EpsilonSchedule(0.5, 0.1, 20, "exponential")
    )
    assert DQNConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="prioritised"):
        DQNConfig.from_dict({**cfg.to_dict(), "prioritised": True})


def test_for_env_reads_box_and_discrete_spaces(chain_env):
    agent = DQNAgent.for_env(chain_env(n=5), seed=0)
    assert (agent.obs_dim, agent.n_actions) == (5, 2)

    class NoSpaces:
        observation_space = None
        action_space = None

    with pytest.raises(ValueError, match="Box"):
        DQNAgent.for_env(NoSpaces())


def _fast_config(double: bool) -> DQNConfig:
    # γ = 0.9 keeps Q*(s, right) − Q*(s, left) large enough (≥ 0.05) for a small network
    return DQNConfig(
        double=double,
        gamma=0.9,
        hidden=(32,),
        lr=0.005,
        batch_size=32,
        learning_starts=200,
        target_update_every=100,
        epsilon=EpsilonSchedule(1.0, 0.05, decay=1500),
        buffer_size=5_000,
    )


@pytest.mark.parametrize("double", [False, True], ids=["dqn", "ddqn"])
def test_short_training_run_beats_a_random_policy(chain_env, random_return, double):
    env = chain_env(n=7, time_limit=18)
    baseline = random_return(env, 2_000, seed=0)
    assert baseline < 0.5  # the task is not solved by chance
    agent = DQNAgent.for_env(env, _fast_config(double), seed=0)
    train(env, agent, episodes=150, seed=0)
    greedy = evaluate(env, agent, episodes=5)
    success = np.mean([s.terminated for s in greedy])
    assert success == 1.0 and np.mean([s.episode_return for s in greedy]) > baseline + 0.4
    assert all(s.length == env.n - 1 for s in greedy)  # the shortest path


def test_learned_q_values_approach_the_closed_form_with_truncation(chain_env):
    # most exploratory episodes end by the time limit; bootstrapping through the truncation
    # is what makes the learned values match Q*, which does not depend on time
    env = chain_env(n=5, time_limit=8)
    cfg = DQNConfig(
        hidden=(),
        lr=0.02,
        gamma=0.9,
        batch_size=64,
        learning_starts=200,
        target_update_every=50,
        epsilon=EpsilonSchedule(1.0, 1.0, decay=1),
        buffer_size=5_000,
    )
    agent = DQNAgent.for_env(env, cfg, seed=2)
    train(env, agent, episodes=500, seed=0)
    q = agent.network_q(np.eye(5, dtype=np.float32)[:4])
    np.testing.assert_allclose(q, env.optimal_q(0.9), atol=0.05)

    class CutsAtTruncation(DQNAgent):  # the classic bug, as a control
        def observe(self, obs, action, reward, next_obs, terminated, truncated=False, m=None):
            return super().observe(
                obs, action, reward, next_obs, terminated or truncated, truncated, m
            )

    wrong = CutsAtTruncation.for_env(env, cfg, seed=2)
    train(env, wrong, episodes=500, seed=0)
    q_wrong = wrong.network_q(np.eye(5, dtype=np.float32)[:4])
    assert np.abs(q_wrong - env.optimal_q(0.9)).max() > 0.1


def test_masked_env_is_never_asked_for_a_masked_action(chain_env):
    env = chain_env(n=4, time_limit=10, masked=True)
    cfg = DQNConfig(hidden=(8,), learning_starts=16, batch_size=16)
    agent = DQNAgent.for_env(env, cfg, seed=0)
    train(env, agent, episodes=30, seed=0)  # the env raises if action 2 is taken
    assert agent.replay.next_mask[: len(agent.replay), 2].sum() == 0


def test_loop_time_limit_marks_truncation(chain_env):
    env = chain_env(n=50, time_limit=10**6)
    agent = DQNAgent.for_env(env, DQNConfig(learning_starts=1000), seed=0)
    stats = run_episode(env, agent, max_steps=7, epsilon=1.0)
    assert (stats.length, stats.truncated, stats.terminated) == (7, True, False)
    assert agent.episodes == 1 and agent.replay.truncated[6] and not agent.replay.terminated[6]


def test_works_with_a_real_gymnasium_env_and_time_limit(chain_env):
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.wrappers import TimeLimit

    class GymChain(gym.Env):
        def __init__(self):
            self.inner = chain_env(n=4, time_limit=10**6)
            self.observation_space = spaces.Box(0.0, 1.0, shape=(4,), dtype=np.float32)
            self.action_space = spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self.inner.reset()

        def step(self, action):
            return self.inner.step(int(action))

    env = TimeLimit(GymChain(), max_episode_steps=12)
    agent = DQNAgent.for_env(env, _fast_config(True), seed=0)
    history = train(env, agent, episodes=80, seed=0)
    assert any(s.truncated for s in history)  # the wrapper's truncation came through
    assert all(s.terminated for s in evaluate(env, agent, episodes=3))
