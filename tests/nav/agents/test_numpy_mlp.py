"""The numpy training path against torch: backward against autograd, FlatAdam against
torch.optim.Adam, and whole DQN updates against the torch path of the same agent."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from torch import nn

from nav.agents import DQNAgent, DQNConfig
from nav.agents.dqn import build_q_network
from nav.agents.numpy_mlp import (
    FlatAdam,
    LayerViews,
    backward,
    flushing_subnormals,
    forward,
    subnormals_flushed,
)


class TorchPathAgent(DQNAgent):
    """The same agent, forced onto the torch update (an overridden :meth:`train_q`)."""

    def train_q(self, obs: torch.Tensor) -> torch.Tensor:
        return super().train_q(obs)


def _params_close(a: nn.Module, b: nn.Module, atol: float) -> None:
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        np.testing.assert_allclose(p.detach().numpy(), q.detach().numpy(), rtol=0, atol=atol)


@pytest.mark.parametrize("hidden", [(), (7, 5)])
def test_backward_equals_autograd(hidden):
    torch.manual_seed(0)
    net = build_q_network(4, 3, hidden)
    x = torch.randn(9, 4)
    dq = torch.randn(9, 3)
    (net(x) * dq).sum().backward()  # ∂/∂θ of Σ dq·Q is the backward pass of dq
    layers = LayerViews().of(net)
    grads = [(np.zeros_like(w), np.zeros_like(b)) for w, b in layers]
    backward(layers, forward(layers, x.numpy()), dq.numpy(), grads)
    expected = [p.grad.numpy() for p in net.parameters()]
    got = [g for pair in grads for g in pair]
    for e, g in zip(expected, got, strict=True):
        np.testing.assert_allclose(g, e, rtol=1e-5, atol=1e-6)


def _twin_adams(seed: int, fused: bool) -> tuple:
    """Two equal 5-4-2 networks, each with torch's Adam (lr 0.01); the first stepped by a
    FlatAdam: (ours_net, ref_net, ours_opt, ref_opt, flat_adam, flat_adam's grad views)."""
    torch.manual_seed(seed)
    ours_net, ref_net = build_q_network(5, 2, (4,)), build_q_network(5, 2, (4,))
    ref_net.load_state_dict(ours_net.state_dict())
    ours_opt = torch.optim.Adam(ours_net.parameters(), lr=0.01, fused=fused)
    ref_opt = torch.optim.Adam(ref_net.parameters(), lr=0.01, fused=fused)
    params = list(ours_net.parameters())
    adam = FlatAdam(ours_opt, params)
    views = adam.grad_views([tuple(p.shape) for p in params])
    return ours_net, ref_net, ours_opt, ref_opt, adam, views


@pytest.mark.parametrize("fused", [True, False])
def test_flat_adam_equals_torch_adam_and_keeps_its_state_dict(fused):
    ours_net, ref_net, ours_opt, ref_opt, adam, views = _twin_adams(1, fused)
    rng = np.random.default_rng(0)
    for k in range(30):
        if k == 15:  # hyperparameters are read from the group at each step
            for opt in (ours_opt, ref_opt):
                opt.param_groups[0].update(lr=0.003, betas=(0.8, 0.99), eps=1e-6)
        for v, p in zip(views, ref_net.parameters(), strict=True):
            v[...] = rng.normal(size=v.shape)
            p.grad = torch.from_numpy(v.copy())
        adam.step()
        ref_opt.step()
    _params_close(ours_net, ref_net, atol=1e-6)
    ours_state, ref_state = ours_opt.state_dict()["state"], ref_opt.state_dict()["state"]
    for i in ref_state:
        assert float(ours_state[i]["step"]) == float(ref_state[i]["step"]) == 30
        for key in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(ours_state[i][key], ref_state[i][key])


needs_ftz = pytest.mark.skipif(
    not torch.set_flush_denormal(False), reason="this CPU cannot flush subnormals"
)


@needs_ftz
@pytest.mark.parametrize("found", [False, True])
def test_subnormals_flushed_restores_the_mode_it_found(found):
    torch.set_flush_denormal(found)
    try:
        assert flushing_subnormals() is found
        with subnormals_flushed():
            assert flushing_subnormals()
            assert np.float32(1e-39) * np.float32(1.0) == 0.0
        assert flushing_subnormals() is found
    finally:
        torch.set_flush_denormal(False)
    assert np.float32(1e-39) * np.float32(1.0) > 0.0


@needs_ftz
def test_flat_adam_flushes_decaying_moments_without_changing_the_update():
    """Gradients that stop (a dead unit) leave m decaying by β₁ through the subnormal range:
    ours holds exact zeros there, torch's subnormals, and the weights agree."""
    ours_net, ref_net, _, ref_opt, adam, views = _twin_adams(3, fused=True)
    rng = np.random.default_rng(4)
    tiny = np.finfo(np.float32).tiny
    for k in range(1200):  # 0.9**k·|m| passes 1.2e-38 near k = 830
        for v, p in zip(views, ref_net.parameters(), strict=True):
            v[...] = rng.normal(size=v.shape)
            if k >= 10:  # the first column's gradient stops after 10 steps
                v[..., :1] = 0.0
            p.grad = torch.from_numpy(v.copy())
        adam.step()
        ref_opt.step()
        ref_m = np.concatenate(
            [ref_opt.state[p]["exp_avg"].numpy().ravel() for p in ref_net.parameters()]
        )
        if np.any((ref_m != 0) & (np.abs(ref_m) < tiny)):
            break
    else:
        pytest.fail("torch's moments never became subnormal")
    ours_m = adam._m_np
    assert not np.any((ours_m != 0) & (np.abs(ours_m) < tiny))
    np.testing.assert_allclose(ours_m, ref_m, rtol=1e-5, atol=tiny)
    _params_close(ours_net, ref_net, atol=1e-5)


def test_flat_adam_reflattens_a_state_loaded_from_outside():
    torch.manual_seed(2)
    net = build_q_network(3, 2, (4,))
    opt = torch.optim.Adam(net.parameters(), lr=0.01)
    params = list(net.parameters())
    adam = FlatAdam(opt, params)
    adam.grad[:] = 1.0
    adam.step()
    saved = {k: v for k, v in opt.state_dict().items()}
    saved_state = {i: {k: t.clone() for k, t in s.items()} for i, s in saved["state"].items()}
    saved_state[0]["exp_avg"].fill_(0.25)
    opt.load_state_dict({"state": saved_state, "param_groups": saved["param_groups"]})
    adam.step()  # sees the loaded moments, then steps them
    m = opt.state[params[0]]["exp_avg"]
    expected = 0.25 + (1 - 0.9) * (1.0 - 0.25)
    np.testing.assert_allclose(m.numpy(), expected, rtol=1e-6)
    assert float(opt.state[params[0]]["step"]) == 2.0


@pytest.mark.parametrize(
    "make",
    [
        lambda ps: torch.optim.Adam(ps, weight_decay=0.1),
        lambda ps: torch.optim.Adam(ps, amsgrad=True),
        lambda ps: torch.optim.Adam(ps, maximize=True),
        lambda ps: torch.optim.SGD(ps, lr=0.1),
        lambda ps: torch.optim.AdamW(ps),
        lambda ps: torch.optim.Adam([{"params": ps[:2]}, {"params": ps[2:]}]),
        lambda ps: torch.optim.Adam(ps[:2]),
    ],
)
def test_flat_adam_declines_what_it_would_not_reproduce(make):
    params = list(build_q_network(3, 2, (4,)).parameters())
    assert FlatAdam.fits(torch.optim.Adam(params), params)
    assert not FlatAdam.fits(make(params), params)


def test_layer_views_follow_replacements_and_decline_other_networks():
    net = build_q_network(3, 2, (4,))
    views = LayerViews()
    first = views.of(net)
    assert views.of(net) is first  # cached
    assert np.shares_memory(first[0][0], net[0].weight.detach().numpy())
    net[0].weight = nn.Parameter(torch.ones(4, 3))
    assert views.of(net)[0][0].tolist() == np.ones((4, 3)).tolist()
    net[0].bias.data = torch.full((4,), 2.0)  # new storage, same Parameter
    assert views.of(net)[0][1].tolist() == [2.0] * 4
    net[2] = nn.Linear(4, 2)
    assert np.shares_memory(views.of(net)[1][0], net[2].weight.detach().numpy())
    assert views.of(nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2))) is None
    assert views.of(build_q_network(3, 2, (4,)).double()) is None


def _transitions(seed: int, masks: bool):
    """An endless stream of random transitions (obs_dim 6, 3 actions), as ``observe`` args."""
    rng = np.random.default_rng(seed)
    while True:
        x, x2 = rng.normal(size=6), rng.normal(size=6)
        action, reward = int(rng.integers(3)), float(rng.normal(scale=3.0))
        terminated, truncated = bool(rng.random() < 0.1), bool(rng.random() < 0.05)
        mask = None
        if masks and not terminated:
            mask = rng.random(3) < 0.7
            mask[rng.integers(3)] = True
        yield x, action, reward, x2, terminated, truncated, mask


def _feed(agents, transitions, steps: int) -> list[list[dict]]:
    """The next ``steps`` transitions to each agent; each agent's update statistics."""
    stats = [[] for _ in agents]
    for transition in itertools.islice(transitions, steps):
        for agent, out in zip(agents, stats, strict=True):
            s = agent.observe(*transition)
            if s is not None:
                out.append(s)
    return stats


@pytest.mark.parametrize(
    "changes",
    [
        {},  # Double DQN, MSE
        {"double": False, "loss": "huber"},
        {"max_grad_norm": 0.05},  # the clip active on every update
        {"hidden": (), "loss": "huber", "huber_delta": 0.3, "target_update_unit": "updates"},
    ],
)
@pytest.mark.parametrize("masks", [False, True])
def test_numpy_updates_equal_the_torch_path(changes, masks):
    cfg = DQNConfig(lr=0.003, batch_size=16, learning_starts=32, target_update_every=50)
    cfg = cfg.replace(**changes)
    ours, ref = DQNAgent(6, 3, cfg, seed=4), TorchPathAgent(6, 3, cfg, seed=4)
    assert ours._numpy_trainer() is not None and ref._numpy_trainer() is None
    ours_stats, ref_stats = _feed([ours, ref], _transitions(5, masks), 300)
    assert ours.updates == ref.updates == len(ours_stats) > 200
    for key in ("loss", "grad_norm"):
        np.testing.assert_allclose(
            [s[key] for s in ours_stats], [s[key] for s in ref_stats], rtol=1e-4, atol=1e-6
        )
    _params_close(ours.online, ref.online, atol=1e-5)
    _params_close(ours.target, ref.target, atol=1e-5)
    x = np.random.default_rng(6).normal(size=(10, 6))
    assert (ours.network_q(x).argmax(1) == ref.network_q(x).argmax(1)).all()


def test_training_can_move_between_the_two_paths(tmp_path):
    """A numpy-trained checkpoint resumes on the torch path (and back) as one run would."""
    cfg = DQNConfig(lr=0.003, batch_size=16, learning_starts=32)
    straight = DQNAgent(6, 3, cfg, seed=7)
    _feed([straight], _transitions(8, masks=False), 200)
    first = DQNAgent(6, 3, cfg, seed=7)
    stream = _transitions(8, masks=False)
    _feed([first], stream, 100)
    first.save(tmp_path / "mid.pt", save_replay=True)
    on_torch = TorchPathAgent.load(tmp_path / "mid.pt")
    on_numpy = DQNAgent.load(tmp_path / "mid.pt")
    assert on_torch._numpy_trainer() is None
    _feed([on_torch, on_numpy], stream, 100)
    assert on_torch.updates == on_numpy.updates == straight.updates
    _params_close(on_numpy.online, straight.online, atol=0)
    _params_close(on_torch.online, straight.online, atol=1e-5)
