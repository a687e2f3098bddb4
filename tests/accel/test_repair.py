"""On-chip repair (accel.repair) and the tile operations it rests on."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from accel.crossbar import TileConfig, TiledCrossbar
from accel.device import DeviceParams, Variation
from accel.ledger import Ledger
from accel.network import MemristiveMLP, relative_error
from accel.repair import RepairConfig, repair

TABLE5 = DeviceParams()
G_LO, G_HI = 1 / TABLE5.r_off_ohm, 1 / TABLE5.r_on_ohm


def _faulty_tile(seed=0, on=0.1, off=0.1, shape=(20, 12), **changes):
    w = np.random.default_rng(seed).uniform(-1, 1, shape)
    config = TileConfig.ideal().with_crossbar(
        stuck_on_rate=on, stuck_off_rate=off, fault_aware=True, **changes
    )
    layer = TiledCrossbar(w, None, config, rng=np.random.default_rng(seed + 1))
    return layer, layer.tiles[0][0]


def test_march_map_is_every_injected_fault():
    """Unlike the verify read, the march test finds stuck devices sitting at their target."""
    _, tile = _faulty_tile()
    g = np.stack([tile.g_pos, tile.g_neg], axis=2).reshape(tile.stuck.shape)
    found = tile.march_map()
    np.testing.assert_array_equal(found == 1, tile.stuck & np.isclose(g, G_HI, rtol=1e-12))
    np.testing.assert_array_equal(found == -1, tile.stuck & np.isclose(g, G_LO, rtol=1e-12))
    missed = tile.stuck & (tile.defect_map() == 0)
    assert missed.any()  # stuck-off devices under weights of the other sign
    assert np.all(found[missed] != 0)


def test_pair_bounds_follow_the_stuck_devices():
    """Closed forms: ±(G_max − G_min) healthy, G_s − [G_max, G_min] for a stuck G⁺, ..."""
    _, tile = _faulty_tile()
    lo, hi = tile.pair_dg_bounds()
    sp, sn = tile.stuck[:, 0::2], tile.stuck[:, 1::2]
    span = G_HI - G_LO
    healthy = ~sp & ~sn
    np.testing.assert_allclose(lo[healthy], -span, rtol=1e-12)
    np.testing.assert_allclose(hi[healthy], span, rtol=1e-12)
    only_pos = sp & ~sn
    np.testing.assert_allclose(lo[only_pos], tile.g_pos[only_pos] - G_HI, rtol=1e-12)
    np.testing.assert_allclose(hi[only_pos], tile.g_pos[only_pos] - G_LO, rtol=1e-12)
    only_neg = sn & ~sp
    np.testing.assert_allclose(lo[only_neg], G_LO - tile.g_neg[only_neg], rtol=1e-12)
    both = sp & sn
    np.testing.assert_allclose(lo[both], hi[both], rtol=1e-12)
    assert only_pos.any() and only_neg.any() and both.any()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 1.0))
def test_reprogram_holds_every_representable_difference(seed, fraction):
    """With ideal programming, a target inside a pair's bounds is held exactly; one outside
    them is held at the nearer bound."""
    _, tile = _faulty_tile(seed=seed % 1000)
    lo, hi = tile.pair_dg_bounds()
    rng = np.random.default_rng(seed)
    inside = lo + fraction * (hi - lo)
    tile.reprogram(inside)
    np.testing.assert_allclose(tile.effective_dg(), inside, rtol=1e-9, atol=1e-12)
    beyond = np.where(rng.random(lo.shape) < 0.5, lo - 1e-5, hi + 1e-5)
    tile.reprogram(beyond)
    np.testing.assert_allclose(tile.effective_dg(), np.clip(beyond, lo, hi), rtol=1e-9, atol=1e-12)


def test_reprogram_writes_only_changed_devices_and_charges_them():
    ledger = Ledger()
    config = TileConfig.ideal().with_crossbar(
        programming="write_verify", stuck_on_rate=0.05, fault_aware=True
    )
    w = np.random.default_rng(0).uniform(-1, 1, (6, 8))
    layer = TiledCrossbar(w, None, config, rng=np.random.default_rng(1), ledger=ledger)
    programmed = ledger.energy_j["programming"]
    unchanged = np.clip(w.T, *layer.weight_bounds())
    assert layer.reprogram(unchanged) == 0
    assert ledger.energy_j["programming"] == programmed
    march = layer.tiles[0][0].march_map()
    r, c = np.argwhere((march[:, 0::2] == 0) & (march[:, 1::2] == 0))[0]  # a healthy pair
    new = unchanged.copy()
    new[r, c] *= 0.5
    assert layer.reprogram(new) == 1  # only the device of the weight's sign moves
    assert ledger.energy_j["programming"] > programmed
    np.testing.assert_allclose(layer.effective_augmented()[r, c], new[r, c], rtol=0.05)


def _student(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(
        torch.nn.Linear(12, 24), torch.nn.ReLU(), torch.nn.Linear(24, 24), torch.nn.ReLU(),
        torch.nn.Linear(24, 5),
    )  # fmt: skip


@pytest.mark.parametrize("programming", ["ideal", "write_verify"])
def test_repair_lowers_the_chips_error_on_held_out_states(programming):
    """Independent check on states the repair never saw: the chip's advantages and greedy
    actions move toward the ideal network's."""
    model = _student()
    config = TileConfig.ideal().with_crossbar(
        programming=programming,
        stuck_on_rate=0.0904,
        stuck_off_rate=0.0175,
        fault_aware=True,
        variation=Variation(r_on_d2d=0.05, r_off_d2d=0.05)
        if programming != "ideal"
        else Variation(),
    )
    chip = MemristiveMLP(model, config, seed=3)
    rng = np.random.default_rng(0)
    fit, unseen = rng.uniform(-1, 1, (1000, 12)), rng.uniform(-1, 1, (500, 12))
    x = torch.as_tensor(unseen, dtype=torch.float32)

    def errors():
        with torch.no_grad():
            q, q_ideal = chip.to_torch()(x), model(x)
        a, a_ideal = q - q.mean(1, keepdim=True), q_ideal - q_ideal.mean(1, keepdim=True)
        agree = float((q.argmax(1) == q_ideal.argmax(1)).double().mean())
        return relative_error(a.numpy(), a_ideal.numpy()), agree

    err0, agree0 = errors()
    result = repair(chip, fit, RepairConfig(steps=150, rounds=2))
    err1, agree1 = errors()
    assert err1 < 0.6 * err0
    assert agree1 > agree0
    assert result.q_error_after < result.q_error_before
    assert result.devices_written > 0


def test_repair_charges_its_programming_to_the_ledger():
    model = _student(1)
    config = TileConfig.ideal().with_crossbar(
        programming="write_verify", stuck_on_rate=0.05, stuck_off_rate=0.02, fault_aware=True
    )
    chip = MemristiveMLP(model, config, seed=0)
    energy0, time0 = chip.ledger.energy_j["programming"], chip.ledger.time_s["programming"]
    pulses0 = chip.ledger.events["programming_pulses"]
    result = repair(
        chip, np.random.default_rng(1).uniform(-1, 1, (300, 12)), RepairConfig(steps=50)
    )
    assert result.programming_energy_j > 0 and result.programming_time_s > 0
    assert chip.ledger.energy_j["programming"] == pytest.approx(
        energy0 + result.programming_energy_j
    )
    assert chip.ledger.time_s["programming"] == pytest.approx(time0 + result.programming_time_s)
    assert chip.ledger.events["programming_pulses"] > pulses0
    assert chip.ledger.events["repair_devices_written"] == result.devices_written > 0


@pytest.mark.parametrize(
    ("field", "value"),
    [("steps", 0), ("rounds", 0), ("lr", 0.0), ("lr", float("nan")), ("batch", 0),
     ("holdout", 0.95)],
)  # fmt: skip
def test_repair_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        RepairConfig(**{field: value})


def test_repair_rejects_observations_of_the_wrong_shape():
    chip = MemristiveMLP(_student(), TileConfig.ideal())
    with pytest.raises(ValueError, match=r"x must have shape \(N, 12\)"):
        repair(chip, np.zeros((10, 11)))


def test_repair_read_noise_surrogate_matches_the_crossbars_read_noise():
    """The training surrogate's noise σ·k·√(Σ x²(G⁺² + G⁻²)), with conductances from the
    weights, equals the spread of the tiles' reads (ideal converters) to sampling error."""
    from accel.repair import _ReadNoise

    w = np.random.default_rng(2).uniform(-1, 1, (5, 7))
    config = TileConfig.ideal().with_crossbar(
        read_sigma_c2c=0.05, stuck_on_rate=0.1, stuck_off_rate=0.05, fault_aware=True
    )
    layer = TiledCrossbar(w, np.zeros(5), config, rng=np.random.default_rng(4))
    x = np.random.default_rng(5).uniform(-1, 1, (1, 7))
    reads = layer.matvec(np.repeat(x, 4000, axis=0))
    noise = _ReadNoise(layer, 0.05)
    weights = torch.as_tensor(layer.effective_augmented(), dtype=torch.float32)
    draws = torch.stack(
        [noise(torch.as_tensor(x, dtype=torch.float32), weights, torch.Generator().manual_seed(s))
         for s in range(4000)]
    )[:, 0]  # fmt: skip
    np.testing.assert_allclose(reads.std(axis=0), draws.std(dim=0).numpy(), rtol=0.08)


def test_fault_aware_programming_beats_naive_on_a_seeded_one_percent_chip():
    """‖W_eff − W‖/‖W‖ of a 64×128 Gaussian layer with 0.5 % stuck-on and 0.5 % stuck-off
    devices: about 0.36 naive, 0.10 fault-aware (seed 0; a stuck-on device under a small
    weight errs by ~G_max unmitigated, by at most |w| compensated)."""
    w = np.random.default_rng(0).normal(0, 0.3, (64, 128))
    errors = []
    for aware in (False, True):
        config = TileConfig.ideal().with_crossbar(
            stuck_on_rate=0.005, stuck_off_rate=0.005, fault_aware=aware
        )
        effective, _ = TiledCrossbar(
            w, None, config, rng=np.random.default_rng(0)
        ).effective_weights()
        errors.append(relative_error(effective, w))
    assert 0.2 < errors[0] < 0.6
    assert errors[1] < 0.5 * errors[0]
