"""MemristiveMLP: torch in, Q values and a ledger out; effective weights; the digital baseline."""

import math

import numpy as np
import pytest
import torch
from torch import nn

from accel.crossbar import TileConfig
from accel.network import MemristiveMLP, relative_error


@pytest.fixture(scope="module")
def trained():
    """A small MLP trained to regress four smooth functions of its inputs."""
    torch.manual_seed(0)
    model = nn.Sequential(
        nn.Linear(10, 32), nn.ReLU(), nn.Linear(32, 32), nn.ReLU(), nn.Linear(32, 4)
    )
    generator = torch.Generator().manual_seed(1)
    x = torch.rand(2048, 10, generator=generator) * 2 - 1
    target = torch.stack(
        [x[:, :3].sum(1), torch.sin(3 * x[:, 3]), x[:, 4] * x[:, 5], x[:, 6:].abs().sum(1) - 1],
        dim=1,
    )
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(300):
        optimiser.zero_grad()
        loss = nn.functional.mse_loss(model(x), target)
        loss.backward()
        optimiser.step()
    assert loss.item() < 0.05
    return model


def random_inputs(n, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, 10))


def torch_q(model, x):
    with torch.no_grad():
        return model(torch.as_tensor(x, dtype=torch.float32)).numpy()


def test_ideal_settings_pick_torchs_argmax(trained):
    x = random_inputs(3000)
    net = MemristiveMLP(trained, TileConfig.ideal())
    q = net.forward(x).q
    np.testing.assert_allclose(q, torch_q(trained, x), atol=1e-5)
    assert np.array_equal(np.argmax(q, 1), np.argmax(torch_q(trained, x), 1))


def test_default_hardware_mostly_agrees_and_drifts(trained):
    x = random_inputs(3000, seed=1)
    net = MemristiveMLP(trained)  # 8-bit DAC and ADC
    q = net.forward(x).q
    agree = np.mean(np.argmax(q, 1) == np.argmax(torch_q(trained, x), 1))
    assert 0.9 < agree < 1.0
    assert 0 < relative_error(q, torch_q(trained, x)) < 0.1


def test_forward_returns_q_and_this_calls_ledger(trained):
    net = MemristiveMLP(trained, seed=3)
    first = net.forward(random_inputs(8))
    second = net.forward(random_inputs(3))
    assert first.q.shape == (8, 4)
    assert first.ledger.n_inferences == 8 and second.ledger.n_inferences == 3
    assert net.ledger.n_inferences == 11
    for component in ("dac", "array", "tia", "adc", "digital"):
        assert first.ledger.energy_j[component] > 0
        assert net.ledger.energy_j[component] == pytest.approx(
            first.ledger.energy_j[component] + second.ledger.energy_j[component]
        )
    # Per-inference figures do not depend on the batch size.
    assert first.ledger.per_inference()["total"]["energy_j"] == pytest.approx(
        second.ledger.per_inference()["total"]["energy_j"], rel=1e-9
    )


def test_q_values_are_not_overwritten_by_later_calls(trained):
    net = MemristiveMLP(trained, TileConfig().with_crossbar(read_sigma_c2c=0.02))
    q = net.forward(random_inputs(8)).q
    kept = q.copy()
    net.forward(random_inputs(8, seed=1))
    net.forward(random_inputs(2, seed=2))
    np.testing.assert_array_equal(q, kept)


def test_layers_add_in_series(trained):
    net = MemristiveMLP(trained)
    bill = net.forward(random_inputs(1)).ledger
    one_layer = net.layers[0]
    from accel.ledger import Ledger

    alone = Ledger()
    one_layer.matvec(random_inputs(1), alone)
    assert bill.time_s["array"] == pytest.approx(3 * alone.time_s["array"])
    # One ADC per tile converts its columns one after another: 32 + 32 + 4 conversions.
    t_conv = net.config.adc.time_per_conversion_s
    assert alone.time_s["adc"] == pytest.approx(32 * t_conv)
    assert bill.time_s["adc"] == pytest.approx((32 + 32 + 4) * t_conv)


def test_torch_input_gives_torch_output_and_1d_works(trained):
    net = MemristiveMLP(trained, TileConfig.ideal())
    x = torch.as_tensor(random_inputs(4), dtype=torch.float32)
    q = net(x).q
    assert isinstance(q, torch.Tensor) and q.dtype == torch.float32 and q.shape == (4, 4)
    single = net.forward(random_inputs(1)[0]).q
    assert single.shape == (4,)
    assert net.predict(random_inputs(5)).shape == (5,)


def test_state_dict_and_arrays_build_the_same_network(trained):
    x = random_inputs(20)
    from_model = MemristiveMLP(trained, TileConfig.ideal()).forward(x).q
    from_state = MemristiveMLP(trained.state_dict(), TileConfig.ideal()).forward(x).q
    arrays = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in trained[::2]]
    from_arrays = MemristiveMLP(arrays, TileConfig.ideal()).forward(x).q
    np.testing.assert_array_equal(from_model, from_state)
    np.testing.assert_allclose(from_model, from_arrays, rtol=1e-12)


def test_effective_weights_show_the_stored_conductances(trained):
    ideal = MemristiveMLP(trained, TileConfig.ideal())
    for (w_eff, b_eff), module in zip(ideal.effective_weights(), trained[::2], strict=True):
        np.testing.assert_allclose(w_eff, module.weight.detach().numpy(), atol=1e-7)
        np.testing.assert_allclose(b_eff, module.bias.detach().numpy(), atol=1e-7)
    faulty = MemristiveMLP(
        trained, TileConfig.ideal().with_crossbar(g_sigma_d2d=0.1, stuck_off_rate=0.02)
    )
    w_eff, _ = faulty.effective_weights()[0]
    drift = relative_error(w_eff, trained[0].weight.detach().numpy())
    assert 0.02 < drift < 0.5
    # to_torch runs exactly the effective weights: equal to forward with ideal converters.
    x = random_inputs(50)
    np.testing.assert_allclose(
        torch_q(faulty.to_torch(), x), faulty.forward(x).q, rtol=1e-4, atol=1e-5
    )


def test_same_seed_same_q(trained):
    config = TileConfig().with_crossbar(g_sigma_d2d=0.05, read_sigma_c2c=0.03)
    x = random_inputs(16)
    a = MemristiveMLP(trained, config, seed=5).forward(x).q
    b = MemristiveMLP(trained, config, seed=5).forward(x).q
    c = MemristiveMLP(trained, config, seed=6).forward(x).q
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_input_anywhere_is_rejected_and_leaves_no_trace(trained, bad):
    """One NaN or inf anywhere in the batch (first, last, inside) is an error, and the
    networks' next reads are those of a network that never saw it (same seed, same q)."""
    config = TileConfig().with_crossbar(out_noise=0.02)
    x = random_inputs(40, seed=3)
    net = MemristiveMLP(trained, config, seed=5)
    for index in ((0, 0), (39, 9), (17, 4)):
        poisoned = x.copy()
        poisoned[index] = bad
        with pytest.raises(ValueError, match="finite"):
            net.forward(poisoned)
        with pytest.raises(ValueError, match="finite"):
            net.layers[0].matvec(poisoned)
    fresh = MemristiveMLP(trained, config, seed=5)
    assert net.forward(x).q.tobytes() == fresh.forward(x).q.tobytes()


def test_unsupported_models_are_rejected():
    with pytest.raises(ValueError, match=r"model\[1\] is Tanh"):
        MemristiveMLP(nn.Sequential(nn.Linear(3, 3), nn.Tanh(), nn.Linear(3, 2)))
    with pytest.raises(ValueError, match="end with a Linear"):
        MemristiveMLP(nn.Sequential(nn.Linear(3, 3), nn.ReLU()))
    with pytest.raises(ValueError, match="expects 4 inputs"):
        MemristiveMLP(
            [(np.ones((4, 3)), None), (np.ones((2, 4 + 0)), None), (np.ones((1, 4)), None)]
        )
    with pytest.raises(ValueError, match="shape"):
        MemristiveMLP([(np.ones((2, 3)), None)]).forward(np.ones((1, 4)))
    with pytest.raises(ValueError, match=r"layer 0: weight must be 2-D and non-empty.*\(3, 0\)"):
        MemristiveMLP([(np.ones((3, 0)), None)])
    nested = nn.Sequential(nn.Sequential(nn.Linear(8, 16), nn.ReLU()), nn.Linear(16, 4))
    with pytest.raises(ValueError, match="several prefixes"):
        MemristiveMLP(nested.state_dict())


def test_activation_buffer_is_charged_as_on_the_digital_platforms(trained):
    """The ledger's digital energy holds the same buffer traffic as accel.digital charges."""
    net = MemristiveMLP(trained, TileConfig.ideal())
    energy, time = net._activation_costs()
    d = net.config.digital
    words = 10 + 4 + 2 * (32 + 32)  # inputs read, outputs written, hidden written and read
    assert energy == pytest.approx(64 * d.add_fp32_j + words * 5e-12)
    assert time == pytest.approx(math.ceil(words * 4 / 16) * 1e-9)
    baseline = net.digital_baseline("mcu_fp32")
    assert baseline.activation_words == words  # fp32: one value per word on both sides
    assert baseline.energy_j["activations"] == pytest.approx(words * d.sram_word_j)


@pytest.mark.parametrize("fault_aware", [False, True])
def test_weight_error_by_pair_class_splits_the_joint_error_by_the_injected_faults(
    trained, fault_aware
):
    """The shares sum to the squared joint error of weights and biases computed from the
    trained-order effective weights, and each class's share equals the one summed over the
    tiles' injected fault masks (not the march test the method reads)."""
    config = TileConfig.ideal().with_crossbar(
        stuck_on_rate=0.2, stuck_off_rate=0.05, fault_aware=fault_aware
    )
    chip = MemristiveMLP(trained, config, seed=3)
    shares = chip.weight_error_by_pair_class()
    got = np.concatenate([np.r_[w.ravel(), b] for w, b in chip.effective_weights()])
    want = np.concatenate([np.r_[w.ravel(), b] for w, b in chip.trained_weights])
    assert sum(shares.values()) == pytest.approx(relative_error(got, want) ** 2, rel=1e-9)
    by_hand = dict.fromkeys(shares, 0.0)
    for layer, aug in zip(chip.layers, chip.chip_weights, strict=True):
        eff = layer.effective_augmented()
        for rs, row in zip(layer.row_slices, layer.tiles, strict=True):
            for cs, tile in zip(layer.col_slices, row, strict=True):
                n_stuck = tile.stuck[:, 0::2].astype(int) + tile.stuck[:, 1::2].astype(int)
                err = (eff[rs, cs] - aug[rs, cs]) ** 2
                for n, name in enumerate(shares):
                    by_hand[name] += err[n_stuck == n].sum()
    total = np.sum(want**2)
    for name, share in shares.items():
        assert share == pytest.approx(by_hand[name] / total, rel=1e-9, abs=1e-15)
    assert shares["both_stuck"] > 0 and shares["one_stuck"] > shares["healthy"]


def test_weight_error_by_pair_class_of_a_chip_without_faults_is_all_healthy(trained):
    shares = MemristiveMLP(trained, TileConfig(), seed=0).weight_error_by_pair_class()
    assert shares["one_stuck"] == shares["both_stuck"] == 0.0 and shares["healthy"] > 0
