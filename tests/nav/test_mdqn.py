"""Tests of nav.mdqn: ex-situ Q function and ledger, noise statistics, hardware-aware and
in-situ training."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from accel.mapping import MappingConfig, map_weights
from nav.agents import DQNAgent, DQNConfig, evaluate
from nav.mdqn import (
    HEALTHY,
    STUCK_OFF,
    STUCK_ON,
    HardwareAwareAgent,
    InSituAgent,
    MDQNHardware,
    MemristiveQ,
    NoiseModel,
    draw_stuck,
    ex_situ_evaluation,
    measure_weight_sigma,
    program_agent,
    stuck_pair_weights,
    weight_error_scale,
)
from nav.training.spec import TrainSpec

torch.set_num_threads(1)

IDEAL = MDQNHardware(g_sigma_d2d=0.0, read_sigma_c2c=0.0, dac_bits=None, adc_bits=None)


def _agent(obs_dim=10, n_actions=4, hidden=(16,), seed=0, cls=DQNAgent, **kw):
    return cls(
        obs_dim,
        n_actions,
        DQNConfig(hidden=hidden, batch_size=8, learning_starts=8),
        seed=seed,
        **kw,
    )


def test_ideal_hardware_reproduces_the_network_and_counts_inferences():
    agent = _agent()
    q = MemristiveQ(program_agent(agent, IDEAL))
    x = np.random.default_rng(1).uniform(-1, 1, (5, 10))
    np.testing.assert_allclose(q(x), agent.network_q(x), atol=1e-5)
    assert q.ledger.n_inferences == 5
    one = q.ledger.inference_energy_j
    q(x[0])
    assert q.ledger.n_inferences == 6
    # energy is additive per inference: the 6th costs one sixth of the running total
    assert q.energy_per_inference_j() == pytest.approx((one + one / 5) / 6, rel=0.05)


def test_ex_situ_on_ideal_hardware_flies_like_software():
    env = TrainSpec().make_env(training=False)
    agent = DQNAgent.for_env(env, DQNConfig(hidden=(16,)), seed=3)
    soft = evaluate(env, agent, 1, seed=11)[0]
    hw = ex_situ_evaluation(agent, env, 1, 11, IDEAL)
    assert hw["steps"] == soft.length
    assert hw["energy_per_step_j"] > 0
    assert agent.q_function is None  # the hook is restored
    assert max(hw["weight_rel_error"]) < 1e-9


def test_measured_sigma_recovers_the_programming_error():
    # W_eff − W = k·(δG⁺ − δG⁻), δG ~ N(0, (σ·G)²): the fit returns σ
    model = torch.nn.Sequential(torch.nn.Linear(64, 32), torch.nn.ReLU(), torch.nn.Linear(32, 8))
    for sigma in (0.02, 0.05):
        hw = MDQNHardware(g_sigma_d2d=sigma, read_sigma_c2c=0.0, dac_bits=None, adc_bits=None)
        assert measure_weight_sigma(model, hw, repeats=4) == pytest.approx(sigma, rel=0.08)
    assert measure_weight_sigma(model, IDEAL, repeats=1) == pytest.approx(0.0, abs=1e-12)


def test_error_scale_is_the_differential_pair_closed_form():
    mapping = MappingConfig()
    w = torch.tensor([[-2.0, 0.0, 0.5, 2.0]])
    mp = map_weights(w.numpy(), mapping)
    closed = np.sqrt(mp.k_s_inv**2 * (mp.g_pos**2 + mp.g_neg**2))
    np.testing.assert_allclose(weight_error_scale(w, mapping).numpy(), closed, rtol=1e-6)


def test_hardware_aware_noise_has_the_device_scale_and_is_fresh():
    hw = MDQNHardware(read_sigma_c2c=0.0)
    agent = _agent(obs_dim=200, hidden=(), cls=HardwareAwareAgent, noise=NoiseModel(0.1, hw))
    lin = agent.online[0]
    x = torch.zeros(1, 200)  # output = bias only: b̃ − b
    both = torch.cat([lin.weight.detach(), lin.bias.detach()[:, None]], dim=1)
    expected = 0.1 * weight_error_scale(both, MappingConfig())[:, -1]
    with torch.no_grad():
        diffs = torch.stack([agent.train_q(x)[0] - agent.online(x)[0] for _ in range(600)])
    np.testing.assert_allclose(diffs.std(dim=0).numpy(), expected.numpy(), rtol=0.15)
    assert not torch.equal(diffs[0], diffs[1])
    quiet = _agent(cls=HardwareAwareAgent, noise=NoiseModel(0.0, hw))
    y = torch.randn(3, 10)
    assert torch.allclose(quiet.train_q(y), quiet.online(y))


def test_hardware_aware_sigma_defaults_to_the_measured_device_error_plus_read_noise():
    agent = _agent(cls=HardwareAwareAgent)
    measured = measure_weight_sigma(agent.online)
    assert measured == pytest.approx(MDQNHardware().g_sigma_d2d, rel=0.1)
    assert agent.weight_sigma == pytest.approx(np.hypot(measured, 0.01), rel=1e-12)


def test_noise_model_rejects_negative_sigma():
    with pytest.raises(ValueError, match="weight_sigma"):
        NoiseModel(-0.1)


def _feed(agent, n, rng):
    for _ in range(n):
        agent.observe(
            rng.uniform(0, 1, agent.obs_dim),
            int(rng.integers(agent.n_actions)),
            float(rng.normal()),
            rng.uniform(0, 1, agent.obs_dim),
            False,
        )


def test_in_situ_devices_hold_the_shadow_weights_within_tolerance():
    agent = _agent(obs_dim=6, n_actions=3, hidden=(4,), cls=InSituAgent)
    tol = agent.wv_config.rel_tol
    for k, ((w_dev, _), (w_sh, _)) in enumerate(
        zip(agent.device_weights(), agent.shadow_weights(), strict=True)
    ):
        w_abs = agent._arrays[k]["mapping"].w_abs_max
        # each of G⁺, G⁻ within tol·G ≤ tol·G_max, i.e. |Δw| ≤ 2·tol·w_abs·G_max/(G_max − G_min)
        assert np.max(np.abs(w_dev - w_sh)) <= 2 * tol * w_abs * 1.0102
    assert agent.programming.pulses > 0 and agent.programming.energy_j > 0


def test_in_situ_update_programs_pulses_and_moves_the_devices():
    agent = _agent(obs_dim=6, n_actions=3, hidden=(4,), cls=InSituAgent)
    before = [w.copy() for w, _ in agent.device_weights()]
    shadow_before = [w.copy() for w, _ in agent.shadow_weights()]
    pulses = agent.programming.pulses
    _feed(agent, 30, np.random.default_rng(0))
    assert agent.programming.updates == agent.updates > 0
    assert agent.programming.pulses > pulses
    shadow_after = [w for w, _ in agent.shadow_weights()]
    assert any(not np.array_equal(a, b) for a, b in zip(shadow_before, shadow_after, strict=True))
    after = [w for w, _ in agent.device_weights()]
    assert any(not np.array_equal(a, b) for a, b in zip(before, after, strict=True))


def test_in_situ_rejects_bad_headroom():
    with pytest.raises(ValueError, match="w_headroom"):
        _agent(obs_dim=4, n_actions=2, hidden=(2,), cls=InSituAgent, w_headroom=0.5)


# ---------------------------------------------------------------------------- stuck-at faults
H, ON, OFF = HEALTHY, STUCK_ON, STUCK_OFF


def _fault_aware_by_hand(w, pos, neg, w_abs):
    """The fault-aware pair's weight, derived case by case in conductance (G_min = 1,
    G_max = 3, so k = w_abs/2 and the targets are G⁺ = 1 + max(w, 0)/k, G⁻ = 1 + max(−w, 0)/k)."""
    g_min, g_max = 1.0, 3.0
    k = w_abs / (g_max - g_min)
    dg = w / k  # the difference the pair should hold
    stuck = {ON: g_max, OFF: g_min}
    if pos == H and neg == H:
        g_pos, g_neg = g_min + max(w, 0) / k, g_min + max(-w, 0) / k
    elif pos != H and neg != H:
        g_pos, g_neg = stuck[pos], stuck[neg]
    elif pos != H:  # G⁻ = G⁺_stuck − ΔG, clipped to [G_min, G_max]
        g_pos = stuck[pos]
        g_neg = min(max(g_pos - dg, g_min), g_max)
    else:  # G⁺ = G⁻_stuck + ΔG, clipped
        g_neg = stuck[neg]
        g_pos = min(max(g_neg + dg, g_min), g_max)
    return k * (g_pos - g_neg)


def test_stuck_pair_weights_follow_the_hand_derivation_for_all_nine_cases():
    w = torch.tensor([[0.5, -0.25, 1.0], [-1.0, 0.0, 0.75]], dtype=torch.float64)
    w_abs = 1.0
    table = {  # the docstring's table, w ↦ effective weight
        (H, H): lambda v: v,
        (ON, H): lambda v: max(v, 0.0),
        (OFF, H): lambda v: min(v, 0.0),
        (H, ON): lambda v: min(v, 0.0),
        (H, OFF): lambda v: max(v, 0.0),
        (ON, ON): lambda v: 0.0,
        (OFF, OFF): lambda v: 0.0,
        (ON, OFF): lambda v: w_abs,
        (OFF, ON): lambda v: -w_abs,
    }
    for (pos, neg), expected in table.items():
        sp = torch.full(w.shape, pos, dtype=torch.int8)
        sn = torch.full(w.shape, neg, dtype=torch.int8)
        got = stuck_pair_weights(w, sp, sn, MappingConfig())
        hand = [[_fault_aware_by_hand(v, pos, neg, w_abs) for v in row] for row in w.tolist()]
        table_values = [[expected(v) for v in row] for row in w.tolist()]
        np.testing.assert_allclose(got.numpy(), hand, atol=1e-12, err_msg=f"{(pos, neg)}")
        np.testing.assert_allclose(got.numpy(), table_values, atol=1e-12, err_msg=f"{(pos, neg)}")
    # mixed states in one matrix, and naive programming (the partner keeps its own target)
    sp = torch.tensor([[ON, H, OFF], [H, ON, H]], dtype=torch.int8)
    sn = torch.tensor([[H, OFF, ON], [ON, H, H]], dtype=torch.int8)
    mixed = stuck_pair_weights(w, sp, sn, MappingConfig())
    np.testing.assert_allclose(mixed.numpy(), [[0.5, 0.0, -1.0], [-1.0, 0.0, 0.75]], atol=1e-12)
    naive = stuck_pair_weights(w, sp, sn, MappingConfig(), fault_aware=False)
    # + on, w = 0.5: 1 − 0; − off, w = −0.25: 0 − 0; both: −1; − on, w = −1: 0 − 1;
    # + on, w = 0: 1 − 0
    np.testing.assert_allclose(naive.numpy(), [[1.0, 0.0, -1.0], [-1.0, 1.0, 0.75]], atol=1e-12)
    # the scale is the layer's max |w| (or the mapping's w_abs_max)
    twice = stuck_pair_weights(2 * w, sp, sn, MappingConfig())
    np.testing.assert_allclose(twice.numpy(), 2 * mixed.numpy(), atol=1e-12)
    fixed = stuck_pair_weights(w, sp, sn, MappingConfig(w_abs_max=4.0))
    assert fixed[0, 2].item() == pytest.approx(-4.0)


def test_stuck_pair_weights_pass_gradients_only_where_the_weight_is_represented():
    w = torch.tensor([[0.5, -0.5, 0.5, -1.0]], dtype=torch.float64, requires_grad=True)
    sp = torch.tensor([[ON, ON, H, ON]], dtype=torch.int8)
    sn = torch.tensor([[H, H, H, OFF]], dtype=torch.int8)
    stuck_pair_weights(w, sp, sn, MappingConfig()).sum().backward()
    # ON+: w >= 0 represented (1), w < 0 clipped (0); healthy: 1; both stuck: 0 — but the
    # layer's scale max|w| is detached, so the fixed pair carries no gradient either
    np.testing.assert_allclose(w.grad.numpy(), [[1.0, 0.0, 1.0, 0.0]])


def _fault_agent(on, off, sigma=0.0, seed=0, obs_dim=10, hidden=(16,), fault_aware=True):
    hw = MDQNHardware(
        read_sigma_c2c=0.0, stuck_on_rate=on, stuck_off_rate=off, fault_aware=fault_aware
    )
    return _agent(
        obs_dim=obs_dim,
        hidden=hidden,
        seed=seed,
        cls=HardwareAwareAgent,
        noise=NoiseModel(sigma, hw),
    )


def test_zero_stuck_rates_reproduce_the_fault_free_forward_exactly():
    y = torch.randn(5, 10, generator=torch.Generator().manual_seed(3))
    quiet = _fault_agent(0.0, 0.0)
    assert not quiet.noise.injects_faults and quiet.draw_chip() == []
    assert torch.equal(quiet.train_q(y), quiet.online(y))
    # with Gaussian noise: the same draws as before fault injection existed
    plain = _agent(cls=HardwareAwareAgent, noise=NoiseModel(0.05, MDQNHardware(read_sigma_c2c=0)))
    noisy = _fault_agent(0.0, 0.0, sigma=0.05)
    assert torch.equal(plain.train_q(y), noisy.train_q(y))


def test_train_q_applies_the_drawn_chip_to_every_layer():
    agent = _fault_agent(0.3, 0.2, seed=4)
    twin = _fault_agent(0.3, 0.2, seed=4)
    chip = twin.draw_chip()  # the twin's generator is where the agent's will be
    y = torch.randn(4, 10, generator=torch.Generator().manual_seed(1))
    h = y
    linears = [m for m in agent.online if isinstance(m, torch.nn.Linear)]
    for k, lin in enumerate(linears):
        both = torch.cat([lin.weight.detach(), lin.bias.detach()[:, None]], dim=1)
        eff = stuck_pair_weights(both, *chip[k], MappingConfig())
        h = torch.nn.functional.linear(h, eff[:, :-1], eff[:, -1])
        if k + 1 < len(linears):
            h = torch.relu(h)
    with torch.no_grad():
        np.testing.assert_allclose(agent.train_q(y).numpy(), h.numpy(), atol=1e-6)
    # all devices stuck on: every pair holds 0, the network outputs 0
    dead = _fault_agent(1.0, 0.0)
    assert torch.count_nonzero(dead.train_q(y).detach()) == 0


@pytest.mark.parametrize(("on", "off"), [(0.0904, 0.0175), (0.01, 0.01), (0.0, 0.3)])
def test_injected_stuck_device_counts_follow_the_rates(on, off):
    agent = _fault_agent(on, off, obs_dim=400, hidden=(32,))
    states = torch.cat([torch.cat([p.ravel(), n.ravel()]) for p, n in agent.draw_chip()])
    n = states.numel()
    assert n == 2 * (32 * 401 + 4 * 33)
    for rate, code in ((on, STUCK_ON), (off, STUCK_OFF)):
        count = int((states == code).sum())
        assert abs(count - n * rate) <= 4 * np.sqrt(n * rate * (1 - rate)) + 1e-9
    assert int((states == HEALTHY).sum()) + int((states != HEALTHY).sum()) == n
    # G⁺ and G⁻ independently: pairs with both stuck at about the rate squared
    p, m = agent.draw_chip()[0]
    both = int(((p != HEALTHY) & (m != HEALTHY)).sum())
    r, pairs = on + off, p.numel()
    assert abs(both - pairs * r**2) <= 4 * np.sqrt(pairs * r**2 * (1 - r**2)) + 1e-9


def test_draw_stuck_uses_only_its_generator():
    a = draw_stuck((3, 50), 0.2, 0.1, torch.Generator().manual_seed(5))
    torch.manual_seed(0)
    b = draw_stuck((3, 50), 0.2, 0.1, torch.Generator().manual_seed(5))
    assert torch.equal(a, b)
    assert set(torch.unique(a).tolist()) == {HEALTHY, STUCK_ON, STUCK_OFF}


def test_a_fresh_chip_per_minibatch_reproducible_by_seed():
    y = torch.randn(6, 10, generator=torch.Generator().manual_seed(2))
    a, b = _fault_agent(0.0904, 0.0175, seed=1), _fault_agent(0.0904, 0.0175, seed=1)
    with torch.no_grad():
        a1, a2 = a.train_q(y), a.train_q(y)
        b1, b2 = b.train_q(y), b.train_q(y)
    assert not torch.equal(a1, a2)  # a new chip for the second minibatch
    assert torch.equal(a1, b1) and torch.equal(a2, b2)  # same seed, same chips
    other = _fault_agent(0.0904, 0.0175, seed=2)
    with torch.no_grad():
        assert not torch.equal(other.train_q(y), a1)
    # and through the training step itself (train_q inside the loss)
    c, d = _fault_agent(0.0904, 0.0175, seed=3), _fault_agent(0.0904, 0.0175, seed=3)
    rng_c, rng_d = np.random.default_rng(0), np.random.default_rng(0)
    _feed(c, 20, rng_c)
    _feed(d, 20, rng_d)
    assert c.updates > 0
    for pc, pd in zip(c.online.parameters(), d.online.parameters(), strict=True):
        assert torch.equal(pc, pd)
    assert torch.equal(c.noise_gen.get_state(), d.noise_gen.get_state())


def test_fault_injection_does_not_inflate_the_measured_gaussian_sigma():
    faulty = _fault_agent(0.0904, 0.0175, sigma=None, seed=0)
    clean = _agent(
        cls=HardwareAwareAgent, seed=0, noise=NoiseModel(None, MDQNHardware(read_sigma_c2c=0))
    )
    assert faulty.weight_sigma == pytest.approx(clean.weight_sigma, rel=1e-12)


def test_noise_model_rejects_bad_stuck_rates():
    with pytest.raises(ValueError, match="stuck_on_rate"):
        NoiseModel(hardware=MDQNHardware(stuck_on_rate=-0.1))
    with pytest.raises(ValueError, match="stuck_on_rate \\+ stuck_off_rate"):
        NoiseModel(hardware={"stuck_on_rate": 0.7, "stuck_off_rate": 0.7})


def test_mdqn_hardware_passes_fault_aware_to_the_crossbar():
    assert MDQNHardware(fault_aware=True).tile_config().crossbar.fault_aware
    assert not MDQNHardware().tile_config().crossbar.fault_aware


def _chip_forward(net, x, chip):
    """Independent chip forward: each Linear's (weight | bias) through stuck_pair_weights."""
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    h = torch.as_tensor(x, dtype=torch.float32)
    for k, lin in enumerate(linears):
        both = torch.cat([lin.weight.detach(), lin.bias.detach()[:, None]], dim=1)
        eff = stuck_pair_weights(both, *chip[k], MappingConfig(), fault_aware=True)
        h = torch.nn.functional.linear(h, eff[:, :-1], eff[:, -1])
        if k + 1 < len(linears):
            h = torch.relu(h)
    return h.numpy()


@pytest.mark.parametrize("double", [False, True])
def test_td_target_values_next_states_on_the_chip_of_the_minibatchs_train_q(double):
    def make():
        hw = MDQNHardware(
            read_sigma_c2c=0.0, stuck_on_rate=0.2, stuck_off_rate=0.1, fault_aware=True
        )
        cfg = DQNConfig(hidden=(16,), batch_size=8, learning_starts=8, double=double)
        return HardwareAwareAgent(10, 4, cfg, seed=5, noise=NoiseModel(0.0, hw))

    agent, twin = make(), make()
    for a in (agent, twin):
        _feed(a, 30, np.random.default_rng(3))
        with torch.no_grad():  # a target network unlike the online one
            for p in a.target.parameters():
                p.mul_(1.5)
    chip = twin.draw_chip()  # the chip and batch agent.update() will draw
    b = twin.replay.sample(8)
    q_t = _chip_forward(agent.target, b.next_obs, chip)
    chooser = _chip_forward(agent.online, b.next_obs, chip) if double else q_t
    v = q_t[np.arange(8), chooser.argmax(axis=1)]
    y_ref = b.rewards + agent.config.gamma * np.where(b.terminated, 0.0, v)
    with agent.on_chip(chip):
        y = agent.td_targets(b.rewards, b.next_obs, b.terminated, b.next_mask).numpy()
    np.testing.assert_allclose(y, y_ref, rtol=1e-5, atol=1e-5)
    # the update's loss: the chip's Q(s, a) against that target, one chip for both
    q_sa = _chip_forward(agent.online, b.obs, chip)[np.arange(8), b.actions]
    loss_ref = float(np.mean((q_sa - y_ref) ** 2))
    fault_free_y = agent.td_targets(b.rewards, b.next_obs, b.terminated, b.next_mask).numpy()
    assert float(np.mean((q_sa - fault_free_y) ** 2)) != pytest.approx(loss_ref, rel=1e-3)
    assert agent.update()["loss"] == pytest.approx(loss_ref, rel=1e-5)


class _FaultFreeTargetAgent(HardwareAwareAgent):
    """The former target: s′ valued by the fault-free target network whatever the chip."""

    bootstrap_q = DQNAgent.bootstrap_q


@pytest.mark.parametrize(
    ("cls", "grows"), [(HardwareAwareAgent, False), (_FaultFreeTargetAgent, True)]
)
def test_a_fault_free_target_diverges_and_the_chips_target_converges(cls, grows):
    # One state, one action, reward 1, never terminal; Q = w + b (a linear layer on x = 1).
    # Stuck-on only, fault-aware: each of w, b is kept with probability q = 1 − p, else 0
    # (stuck_pair_weights' table). Between syncs SGD reaches the chip-averaged loss's
    # minimiser, w = b with (1 + q)·w = 1 + γ·(1 + q)·w⁻ for the chip's target and
    # 1 + γ·2w⁻ for the fault-free one (w⁻ = b⁻ the target network's). Fault-free target:
    # Q_{k+1} = 2(1 + γ·Q_k)/(1 + q), growing ×2γ/(1 + q) = 1.2 per sync; the chip's:
    # Q_{k+1} = 2/(1 + q) + γ·Q_k, converging to 2/((1 + q)(1 − γ)).
    gamma, p, syncs, every = 0.9, 0.5, 8, 250
    hw = MDQNHardware(read_sigma_c2c=0.0, stuck_on_rate=p, fault_aware=True)
    cfg = DQNConfig(
        gamma=gamma,
        lr=0.02,
        hidden=(),
        batch_size=1,
        learning_starts=1,
        optimizer="sgd",
        max_grad_norm=None,
        target_update_every=every,
        target_update_unit="updates",
    )
    agent = cls(1, 1, cfg, seed=0, noise=NoiseModel(0.0, hw))
    agent.replay.add(np.ones(1), 0, 1.0, np.ones(1), False)
    q = 1.0 - p
    values = [float(agent.network_q([1.0])[0])]
    for _ in range(syncs):
        for _ in range(every):
            agent.update()
        values.append(float(agent.target(torch.ones(1, 1))[0, 0]))
    for before, after in itertools.pairwise(values[1:]):
        expected = 2 * (1 + gamma * before) / (1 + q) if grows else 2 / (1 + q) + gamma * before
        assert after == pytest.approx(expected, rel=0.12)  # SGD noise: one chip per update
    limit = 2 / ((1 + q) * (1 - gamma))
    assert (values[-1] > limit) if grows else (max(values) < limit)
