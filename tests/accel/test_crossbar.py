"""Crossbar tiles: ideal reads, tiling, IR drop, energy books, faults, noise, disturb."""

import math

import numpy as np
import pytest
import torch

from accel.crossbar import (
    AnalogTile,
    CrossbarConfig,
    TileConfig,
    TiledCrossbar,
)
from accel.device import DeviceArray, DeviceParams, Variation, read
from accel.irdrop import solve_ir_drop
from accel.ledger import Ledger
from accel.mapping import MappingConfig
from accel.peripherals import ADCConfig, DACConfig, TIAConfig, adc_convert, dac_convert, tia_convert

TABLE5 = DeviceParams()


def problem(n_out=12, n_in=20, batch=50, seed=0):
    rng = np.random.default_rng(seed)
    w = rng.uniform(-1, 1, (n_out, n_in))
    b = rng.uniform(-1, 1, n_out)
    x = rng.uniform(-1, 1, (batch, n_in))
    return w, b, x


# -- ideal reads, quantisation bound, signs, tiling ---------------------------------------------


def test_ideal_tile_reproduces_wx():
    w, b, x = problem()
    layer = TiledCrossbar(w, b, TileConfig.ideal())
    np.testing.assert_allclose(layer.matvec(x), x @ w.T + b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("bits", [6, 8, 12])
def test_quantised_read_within_the_quantisation_bound(bits):
    """|y − (Wx + b)| ≤ α·Σ_i|w_ij|·(1/(2·n_dac) + 1/(2·n_adc)), n = 2^(bits−1) − 1.

    The DAC rounds each normalised input by at most 1/(2·n_dac); the calibrated ADC's full
    scale is the column's worst case α·Σ|w|, rounded by at most half of it over n_adc.
    """
    w, b, x = problem(batch=200)
    config = TileConfig(dac=DACConfig(dac_bits=bits), adc=ADCConfig(adc_bits=bits))
    y = TiledCrossbar(w, b, config).matvec(x)
    n = 2 ** (bits - 1) - 1
    aug_x = np.hstack([x, np.ones((len(x), 1))])
    alpha = np.abs(aug_x).max(axis=1, keepdims=True)
    l1 = np.abs(np.vstack([w.T, b])).sum(axis=0)
    bound = alpha * l1 * (1 / (2 * n) + 1 / (2 * n))
    error = np.abs(y - (x @ w.T + b))
    assert np.all(error <= bound * (1 + 1e-9) + 1e-12)
    assert error.max() > 0.05 * bound.max()  # the bound is not vacuous


def test_low_resolution_breaks_the_high_resolution_bound():
    w, b, x = problem(batch=200)
    coarse = TileConfig(dac=DACConfig(dac_bits=4), adc=ADCConfig(adc_bits=4))
    error = np.abs(TiledCrossbar(w, b, coarse).matvec(x) - (x @ w.T + b))
    n = 2**11 - 1
    alpha = np.maximum(np.abs(x).max(axis=1, keepdims=True), 1.0)
    bound12 = alpha * np.abs(np.vstack([w.T, b])).sum(axis=0) / n
    assert np.any(error > bound12)


def test_signs_through_the_differential_pair():
    w = np.array([[1.0, -1.0, 0.5], [-0.25, 0.0, -1.0]])
    layer = TiledCrossbar(w, None, TileConfig.ideal())
    tile = layer.tiles[0][0]
    g_min = MappingConfig().g_min_s
    wt = w.T  # tiles hold inputs on rows
    assert np.all(tile.g_pos[wt < 0] == pytest.approx(g_min))
    assert np.all(tile.g_neg[wt > 0] == pytest.approx(g_min))
    assert np.all(tile.g_pos[wt > 0] > g_min) and np.all(tile.g_neg[wt < 0] > g_min)
    x = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, -1.0, 1.0]])
    y = layer.matvec(x)
    np.testing.assert_allclose(y, x @ w.T, atol=1e-12)
    assert y[0, 1] < 0 and y[1, 0] < 0 and y[2, 0] > 0


def test_tiled_equals_untiled():
    w, b, x = problem(n_out=20, n_in=40)
    big = TiledCrossbar(w, b, TileConfig.ideal())
    small_config = TileConfig.ideal().with_crossbar(rows=16, cols=8)
    small = TiledCrossbar(w, b, small_config)
    assert big.n_tiles == 1
    assert small.n_tiles == math.ceil(41 / 16) * math.ceil(20 / 8)
    np.testing.assert_allclose(small.matvec(x), big.matvec(x), rtol=1e-12, atol=1e-12)
    assert all(t.rows <= 16 and t.cols <= 8 for row in small.tiles for t in row)


def test_two_phase_equals_bipolar_for_ideal_converters():
    w, b, x = problem()
    two_phase = TileConfig.ideal(dac=DACConfig(dac_bits=None, dac_signed="two_phase"))
    ledger = Ledger()
    y = TiledCrossbar(w, b, two_phase).matvec(x, ledger)
    np.testing.assert_allclose(y, x @ w.T + b, atol=1e-12)
    assert ledger.events["array_reads"] == 2 * len(x)  # every sample has a negative input
    relu_x = np.abs(x)
    ledger = Ledger()
    TiledCrossbar(w, b, two_phase).matvec(relu_x, ledger)
    assert ledger.events["array_reads"] == len(x)  # non-negative inputs: one phase


@pytest.mark.parametrize(
    "tia, adc",
    [
        (TIAConfig(), ADCConfig(adc_bits=6, adc_range_fraction=0.3)),  # the ADC saturates
        (TIAConfig(tia_r_f_ohm=4e4), ADCConfig(adc_bits=6, adc_range="fixed", adc_v_fs=2.0)),
    ],
)
def test_tile_read_equals_the_converter_chain(tia, adc):
    """DAC → I = v·ΔG → TIA → ADC with the reference converters, stage by stage."""
    w, _, _ = problem(n_out=10, n_in=30)
    config = TileConfig(dac=DACConfig(dac_bits=6), tia=tia, adc=adc)
    tile = TiledCrossbar(w, None, config).tiles[0][0]
    x = np.random.default_rng(5).uniform(-1, 1, (400, 30))
    current = dac_convert(x.copy(), config.dac) @ tile.effective_dg()
    after_tia = tia_convert(current, tile.r_f_ohm, tia)
    after_adc = adc_convert(after_tia.value, tile.adc_v_fs, adc)
    ledger = Ledger()
    result = tile.read(x, ledger)
    np.testing.assert_allclose(result.current_a, after_adc.value / tile.r_f_ohm, rtol=1e-9)
    assert ledger.events["tia_saturated"] == after_tia.saturated
    assert ledger.events["adc_saturated"] == after_adc.saturated
    assert after_tia.saturated + after_adc.saturated > 0


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_worst_case_input_reaches_full_scale_without_saturating(dtype):
    """Sample j, x_i = sign(w_ji), drives calibrated column j to exactly its full scale."""
    w = np.random.default_rng(6).uniform(-1, 1, (64, 100))
    layer = TiledCrossbar(w, None, TileConfig(input_scaling="none", dtype=dtype))
    ledger = Ledger()
    y = layer.matvec(np.sign(w), ledger)
    full_scale = np.abs(layer.effective_weights()[0]).sum(axis=1)
    np.testing.assert_allclose(np.diag(y), full_scale, rtol=1e-6)
    assert ledger.events["adc_saturated"] == 0 and ledger.events["tia_saturated"] == 0


def test_reused_buffers_never_leak_into_results():
    """Reads reuse arrays per batch size: results must stay as returned, whatever follows."""
    w, b, x = problem(batch=6)
    layer = TiledCrossbar(w, b, TileConfig().with_crossbar(rows=8, cols=5))
    fresh = TiledCrossbar(w, b, TileConfig().with_crossbar(rows=8, cols=5))
    first = layer.matvec(x)
    kept = first.copy()
    layer.matvec(-x)
    layer.matvec(x[:2])
    np.testing.assert_array_equal(first, kept)
    np.testing.assert_array_equal(layer.matvec(x), fresh.matvec(x))  # noise-free: same again
    tile = layer.tiles[0][0]
    read = tile.read(x[:, :8] / 2)
    kept = read.current_a.copy()
    tile.read(x[:, :8])
    np.testing.assert_array_equal(read.current_a, kept)


def test_two_phase_books_the_second_reads():
    """Second-phase reads cost their conversions, and the digital unit a subtraction per
    column and second read."""
    w, b, x = problem(batch=9)
    two_phase = TileConfig(dac=DACConfig(dac_signed="two_phase"))
    x[:4] = np.abs(x[:4])  # four samples without a negative input: one read each
    ledgers = {}
    for name, inputs in (("mixed", x), ("positive", np.abs(x))):
        ledgers[name] = Ledger()
        TiledCrossbar(w, b, two_phase).matvec(inputs, ledgers[name])
    extra = ledgers["mixed"].events["array_reads"] - ledgers["positive"].events["array_reads"]
    assert extra == 5
    assert ledgers["mixed"].events["adc_conversions"] == (len(x) + 5) * w.shape[0]
    digital = ledgers["mixed"].energy_j["digital"] - ledgers["positive"].energy_j["digital"]
    assert digital == pytest.approx(5 * w.shape[0] * two_phase.digital.add_int32_j, rel=1e-9)
    assert ledgers["mixed"].energy_j["adc"] == pytest.approx(
        ledgers["mixed"].events["adc_conversions"] * two_phase.adc.energy_per_conversion_j
    )


# -- IR drop ------------------------------------------------------------------------------------


def test_tile_with_line_resistance_reads_through_the_network():
    w, _, x = problem(n_out=6, n_in=5)
    config = TileConfig.ideal(input_scaling="none").with_crossbar(r_line_ohm=30.0)
    layer = TiledCrossbar(w, None, config)
    tile = layer.tiles[0][0]
    ir = solve_ir_drop(np.stack([tile.g_pos, tile.g_neg], axis=2).reshape(5, 12), 30.0)
    v = x * config.dac.dac_v_max
    expected = v @ (ir.transfer[:, 0::2] - ir.transfer[:, 1::2])
    ledger = Ledger()
    y = layer.matvec(x, ledger)
    np.testing.assert_allclose(y, expected * layer.k_s_inv / config.dac.dac_v_max, rtol=1e-10)
    w_eff, _ = layer.effective_weights()
    assert not np.allclose(w_eff, w, rtol=1e-3)  # the drop is visible in the weights
    energy = np.einsum("bi,ik,bk->", v, ir.source, v) * config.crossbar.t_read_s
    assert ledger.energy_j["array"] == pytest.approx(energy, rel=1e-9)


# -- the ledger's books -------------------------------------------------------------------------


def test_array_and_converter_energy_books():
    w, b, x = problem(n_out=10, n_in=30, batch=7)
    config = TileConfig.ideal(input_scaling="none").with_crossbar(rows=16, cols=4)
    layer = TiledCrossbar(w, b, config)
    ledger = Ledger()
    layer.matvec(x, ledger)
    t_read = config.crossbar.t_read_s
    v_full = np.hstack([x, np.ones((len(x), 1))]) * config.dac.dac_v_max
    expected = 0.0
    for rs, row in zip(layer.row_slices, layer.tiles, strict=True):
        for tile in row:
            v = v_full[:, rs]
            for i in range(tile.rows):
                for j in range(tile.cols):
                    expected += np.sum(v[:, i] ** 2) * (tile.g_pos[i, j] + tile.g_neg[i, j])
    assert ledger.energy_j["array"] == pytest.approx(expected * t_read, rel=1e-12)
    n_tiles_rows, n_tiles_cols = len(layer.row_slices), len(layer.col_slices)
    assert ledger.events["adc_conversions"] == len(x) * n_tiles_rows * w.shape[0]
    assert ledger.energy_j["adc"] == pytest.approx(
        ledger.events["adc_conversions"] * config.adc.energy_per_conversion_j, rel=1e-12
    )
    assert ledger.events["dac_conversions"] == len(x) * n_tiles_cols * (w.shape[1] + 1)
    assert ledger.energy_j["dac"] == pytest.approx(
        ledger.events["dac_conversions"] * config.dac.energy_per_conversion_j, rel=1e-12
    )
    # The TIAs hold their outputs until the shared ADC has converted the tile's columns.
    tia, adc = config.tia, config.adc
    expected_tia = 0.0
    for row in layer.tiles:
        for tile in row:
            serial = adc.serial_conversions(config.crossbar.cols, tile.cols)
            t_on = t_read + tia.tia_time_s + serial * adc.time_per_conversion_s
            expected_tia += len(x) * tile.cols * tia.tia_power_w * t_on
    assert ledger.energy_j["tia"] == pytest.approx(expected_tia, rel=1e-12)


def test_latency_is_the_critical_path():
    w, b, x = problem(n_out=128, n_in=50, batch=3)
    for share, serial in [(128, 128), (16, 16), (1, 1)]:
        config = TileConfig(adc=ADCConfig(adc_cols_per_adc=share))
        ledger = Ledger()
        TiledCrossbar(w, b, config).matvec(x, ledger)
        t_conv = config.adc.time_per_conversion_s
        assert ledger.time_s["adc"] == pytest.approx(len(x) * serial * t_conv)
        assert ledger.time_s["array"] == pytest.approx(len(x) * config.crossbar.t_read_s)
    # Four tiles side by side run in parallel: the same path as one tile.
    ledger_one, ledger_four = Ledger(), Ledger()
    small = TileConfig().with_crossbar(cols=32)
    TiledCrossbar(w[:32], b[:32], small).matvec(x, ledger_one)
    TiledCrossbar(w, b, small).matvec(x, ledger_four)
    assert ledger_four.time_s["adc"] == pytest.approx(ledger_one.time_s["adc"])
    assert ledger_four.energy_j["adc"] == pytest.approx(4 * ledger_one.energy_j["adc"])


# -- saturation, faults, seeds ------------------------------------------------------------------


def test_adc_saturation_clips_and_is_counted():
    w, b, x = problem(batch=100)
    config = TileConfig.ideal(adc=ADCConfig(adc_bits=None, adc_range_fraction=0.1))
    layer = TiledCrossbar(w, b, config)
    ledger = Ledger()
    y = layer.matvec(x, ledger)
    ideal = TiledCrossbar(w, b, TileConfig.ideal()).matvec(x)
    alpha = np.maximum(np.abs(x).max(axis=1, keepdims=True), 1.0)
    limit = 0.1 * alpha * np.abs(np.vstack([w.T, b])).sum(axis=0)
    clipped = np.abs(ideal) > limit
    assert clipped.sum() > 0
    assert ledger.events["adc_saturated"] == clipped.sum()
    np.testing.assert_allclose(np.abs(y[clipped]), limit[clipped], rtol=1e-9)
    np.testing.assert_allclose(y[~clipped], ideal[~clipped], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    "rates, g_expected",
    [((1.0, 0.0), 1 / TABLE5.r_on_ohm), ((0.0, 1.0), 1 / TABLE5.r_off_ohm)],
)
def test_stuck_at_faults_everywhere(rates, g_expected):
    w, b, _ = problem()
    config = TileConfig.ideal().with_crossbar(stuck_on_rate=rates[0], stuck_off_rate=rates[1])
    tile = TiledCrossbar(w, b, config).tiles[0][0]
    np.testing.assert_allclose(tile.g_pos, g_expected, rtol=1e-12)
    np.testing.assert_allclose(tile.g_neg, g_expected, rtol=1e-12)
    assert tile.stuck.all()


def test_stuck_at_faults_at_a_rate():
    rng = np.random.default_rng(0)
    w = rng.uniform(-1, 1, (100, 100))
    config = TileConfig.ideal().with_crossbar(stuck_on_rate=0.05, stuck_off_rate=0.1)
    clean = TiledCrossbar(w, None, TileConfig.ideal()).tiles[0][0]
    tile = TiledCrossbar(w, None, config).tiles[0][0]
    g = np.stack([tile.g_pos, tile.g_neg], axis=2).reshape(100, 200)
    g_clean = np.stack([clean.g_pos, clean.g_neg], axis=2).reshape(100, 200)
    on = np.isclose(g, 1 / TABLE5.r_on_ohm, rtol=1e-12) & tile.stuck
    off = np.isclose(g, 1 / TABLE5.r_off_ohm, rtol=1e-12) & tile.stuck
    n = g.size
    assert abs(on.sum() - 0.05 * n) < 4 * math.sqrt(0.05 * 0.95 * n)
    assert abs(off.sum() - 0.1 * n) < 4 * math.sqrt(0.1 * 0.9 * n)
    assert (on | off).sum() == tile.stuck.sum()
    np.testing.assert_allclose(g[~tile.stuck], g_clean[~tile.stuck], rtol=1e-12)


def test_fault_aware_programming_restores_every_restorable_pair():
    """A stuck device's partner is set to G_stuck ∓ ΔG: exact where that lies in range."""
    rng = np.random.default_rng(3)
    w = rng.uniform(-1, 1, (100, 100))
    faults = dict(stuck_on_rate=0.05, stuck_off_rate=0.1)
    aware = TiledCrossbar(
        w, None, TileConfig.ideal().with_crossbar(fault_aware=True, **faults)
    ).tiles[0][0]
    clean = TiledCrossbar(w, None, TileConfig.ideal()).tiles[0][0]
    target = clean.g_pos - clean.g_neg
    g_lo, g_hi = 1 / TABLE5.r_off_ohm, 1 / TABLE5.r_on_ohm
    stuck_pos, stuck_neg = aware.stuck[:, 0::2], aware.stuck[:, 1::2]
    # Independent restatement: which single-fault pairs can hold their target difference.
    restorable = (
        stuck_pos
        & ~stuck_neg
        & (aware.g_pos - target >= g_lo * (1 - 1e-12))
        & (aware.g_pos - target <= g_hi * (1 + 1e-12))
    )
    restorable |= (stuck_neg & ~stuck_pos & (aware.g_neg + target >= g_lo * (1 - 1e-12))
                   & (aware.g_neg + target <= g_hi * (1 + 1e-12)))  # fmt: skip
    assert restorable.sum() > 100
    dg = aware.g_pos - aware.g_neg
    np.testing.assert_allclose(dg[restorable], target[restorable], rtol=1e-9, atol=1e-15)
    healthy = ~(stuck_pos | stuck_neg)
    np.testing.assert_allclose(dg[healthy], target[healthy], rtol=1e-12)
    # Stuck-on devices, the damaging fault. For weights uniform over the range (r = G_max −
    # G_min, |ΔG| uniform in [0, r]) a stuck-on device costs, unmitigated, r − |ΔG| or r
    # (same or opposite sign, mean square r²/3 and r²: 2r²/3 on average); compensated, 0
    # or |ΔG| (r²/6). The RMS error ratio is therefore sqrt(1/4) = 0.5.
    errors = []
    for aware_flag in (False, True):
        config = TileConfig.ideal().with_crossbar(stuck_on_rate=0.05, fault_aware=aware_flag)
        tile = TiledCrossbar(w, None, config).tiles[0][0]
        errors.append(np.linalg.norm(tile.g_pos - tile.g_neg - target) / np.linalg.norm(target))
    assert errors[1] / errors[0] == pytest.approx(0.5, abs=0.06)


@pytest.mark.parametrize("programming", ["ideal", "write_verify"])
def test_defect_map_finds_the_injected_faults(programming):
    """A verify read after programming flags exactly the stuck devices not already at their
    target, and the ledger counts them."""
    rng = np.random.default_rng(5)
    w = rng.uniform(-1, 1, (12, 10))
    config = TileConfig.ideal().with_crossbar(
        programming=programming, stuck_on_rate=0.1, stuck_off_rate=0.1
    )
    ledger = Ledger()
    tile = TiledCrossbar(w, None, config, rng=np.random.default_rng(1), ledger=ledger).tiles[0][0]
    found = tile.defect_map()
    g = np.stack([tile.g_pos, tile.g_neg], axis=2).reshape(tile.stuck.shape)
    on = tile.stuck & np.isclose(g, 1 / TABLE5.r_on_ohm, rtol=1e-12)
    off = tile.stuck & np.isclose(g, 1 / TABLE5.r_off_ohm, rtol=1e-12)
    target = tile.g_target
    hidden_on = on & (np.abs(target - 1 / TABLE5.r_on_ohm) <= 0.02 * target)
    hidden_off = off & (np.abs(target - 1 / TABLE5.r_off_ohm) <= 0.02 * target)
    np.testing.assert_array_equal(found == 1, on & ~hidden_on)
    np.testing.assert_array_equal(found == -1, off & ~hidden_off)
    assert (found != 0).sum() > 10
    assert ledger.events["stuck_on_detected"] == int((found == 1).sum())
    assert ledger.events["stuck_off_detected"] == int((found == -1).sum())


def noisy_config():
    return TileConfig().with_crossbar(
        g_sigma_d2d=0.05,
        read_sigma_c2c=0.02,
        stuck_on_rate=0.01,
        variation=Variation(r_on_d2d=0.05, r_off_d2d=0.05),
    )


def test_same_seed_same_outputs():
    w, b, x = problem()

    def run(seed):
        layer = TiledCrossbar(w, b, noisy_config(), rng=np.random.default_rng(seed))
        return layer.matvec(x), layer.matvec(x)

    first, again = run(7), run(7)
    assert first[0].tobytes() == again[0].tobytes() and first[1].tobytes() == again[1].tobytes()
    assert not np.array_equal(first[0], first[1])  # read noise differs per read
    assert not np.array_equal(run(8)[0], first[0])


def test_read_noise_has_the_stated_variance():
    """Per-output draw: Var(I_j) = σ²·Σ_i v_i²·(G⁺² + G⁻²)."""
    rng = np.random.default_rng(0)
    w = rng.uniform(-1, 1, (4, 30))
    sigma = 0.05
    config = TileConfig.ideal(input_scaling="none").with_crossbar(read_sigma_c2c=sigma)
    layer = TiledCrossbar(w, None, config, rng=rng)
    tile = layer.tiles[0][0]
    x = np.tile(rng.uniform(-1, 1, (1, 30)), (20000, 1))
    y = layer.matvec(x)
    v = x[0] * config.dac.dac_v_max
    std_current = sigma * np.sqrt((v**2) @ (tile.g_pos**2 + tile.g_neg**2))
    std_y = std_current * layer.k_s_inv / config.dac.dac_v_max
    np.testing.assert_allclose(y.std(axis=0), std_y, rtol=0.03)
    np.testing.assert_allclose(y.mean(axis=0), x[0] @ w.T, atol=4 * std_y.max() / 100)


def test_programming_spread_changes_weights_by_sigma():
    rng = np.random.default_rng(0)
    w = rng.uniform(0.2, 1, (50, 60))
    config = TileConfig.ideal().with_crossbar(g_sigma_d2d=0.1)
    layer = TiledCrossbar(w, None, config, rng=rng)
    tile = layer.tiles[0][0]
    clean = TiledCrossbar(w, None, TileConfig.ideal()).tiles[0][0]
    ratio = tile.g_pos / clean.g_pos
    assert ratio.std() == pytest.approx(0.1, rel=0.1)


# -- read disturb and write-verify through accel.device / accel.programming ---------------------


def test_reads_below_threshold_leave_states_bit_for_bit():
    w, b, x = problem()
    layer = TiledCrossbar(w, b, TileConfig().with_crossbar(read_disturb=True))
    before = layer.tiles[0][0].x.copy()
    layer.matvec(x)
    assert layer.tiles[0][0].x.tobytes() == before.tobytes()


def test_read_disturb_above_threshold_matches_the_device_model():
    w = np.array([[0.5, -0.5], [1.0, 0.2]])
    config = TileConfig.ideal(
        dac=DACConfig(dac_bits=None, dac_v_max=0.8),
        mapping=MappingConfig(g_min_s=2e-6, g_max_s=5e-5),  # interior states: f(x) > 0
        input_scaling="none",
    ).with_crossbar(read_disturb=True)
    layer = TiledCrossbar(w, None, config)
    tile = layer.tiles[0][0]
    x0 = tile.x.copy()
    x_in = np.array([[1.0, -1.0]])
    ledger = Ledger()
    layer.matvec(x_in, ledger)
    assert ledger.events["disturbed_devices"] == x0.size
    # Reference: accel.device.read of each device at its row's voltage.
    v_dev = np.repeat(x_in[0] * 0.8, 4)
    devices = DeviceArray.nominal(TABLE5, x0.size)
    expected = read(devices, x0, v_dev, config.crossbar.t_read_s).x
    np.testing.assert_allclose(tile.x - x0, expected - x0, rtol=1e-5)  # first order in t_read
    assert np.all(np.sign(tile.x - x0) == np.sign(v_dev))


def test_write_verify_programming_reaches_targets_and_charges_the_ledger():
    rng = np.random.default_rng(2)
    w = rng.uniform(-1, 1, (3, 4))
    config = TileConfig.ideal().with_crossbar(programming="write_verify")
    ledger = Ledger()
    layer = TiledCrossbar(w, None, config, rng=rng, ledger=ledger)
    tile = layer.tiles[0][0]
    ideal = TiledCrossbar(w, None, TileConfig.ideal()).tiles[0][0]
    np.testing.assert_allclose(tile.g_pos, ideal.g_pos, rtol=0.021)
    np.testing.assert_allclose(tile.g_neg, ideal.g_neg, rtol=0.021)
    assert ledger.energy_j["programming"] > 0 and ledger.time_s["programming"] > 0
    assert ledger.events["programming_pulses"] > 0
    layer.matvec(rng.uniform(-1, 1, (5, 4)), ledger)
    ledger.count_inferences(5)
    assert "programming" not in ledger.per_inference()


def test_variation_limits_reachable_conductance():
    w = np.full((2, 50), 1.0)  # every target at G_max = 1/Ron (nominal)
    config = TileConfig.ideal().with_crossbar(variation=Variation(r_on_d2d=0.2))
    tile = TiledCrossbar(w, None, config).tiles[0][0]
    r_on = tile.devices.r_on_ohm.reshape(50, 4)[:, 0::2]
    np.testing.assert_allclose(tile.g_pos, np.minimum(1 / r_on, 1 / TABLE5.r_on_ohm), rtol=1e-9)


# -- errors -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"rows": 0}, "rows"),
        ({"t_read_s": 0.0}, "t_read_s"),
        ({"programming": "magic"}, "programming"),
        ({"stuck_on_rate": 0.7, "stuck_off_rate": 0.7}, "stuck"),
        ({"r_line_ohm": -1.0}, "r_line_ohm"),
        ({"ir_drop": "fast"}, "ir_drop"),
    ],
)
def test_bad_crossbar_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CrossbarConfig(**kwargs)


def test_bad_inputs():
    w, b, x = problem()
    layer = TiledCrossbar(w, b, TileConfig())
    with pytest.raises(ValueError, match="shape"):
        layer.matvec(x[:, :5])
    with pytest.raises(ValueError, match="finite"):
        layer.matvec(np.full_like(x, np.nan))
    with pytest.raises(ValueError, match="at most"):
        AnalogTile(np.ones((200, 2)), np.ones((200, 2)), TileConfig(), np.random.default_rng())
    with pytest.raises(ValueError, match=r"non-empty, got shape \(3, 0\)"):
        TiledCrossbar(np.zeros((3, 0)))


def test_float32_read_path_agrees_with_float64():
    w, b, x = problem(batch=100)
    y64 = TiledCrossbar(w, b, TileConfig()).matvec(x)
    y32 = TiledCrossbar(w, b, TileConfig(dtype="float32")).matvec(x)
    assert y32.dtype == np.float32
    # Equal but for codes that float32 rounding moves across an ADC decision threshold.
    same = np.isclose(y32, y64, rtol=1e-5, atol=1e-6)
    assert same.mean() > 0.99
    np.testing.assert_allclose(
        TiledCrossbar(w, b, TileConfig.ideal(dtype="float32")).matvec(x),
        x @ w.T + b,
        rtol=2e-5,
        atol=2e-5,
    )


def test_noise_generator_is_seeded_and_leaves_the_stream_alone():
    from accel.readpath import noise_generator

    def normals(generator):
        return torch.empty((401, 250)).normal_(generator=generator).numpy()

    rng = np.random.default_rng(0)
    z = normals(noise_generator(rng))
    assert abs(z.mean()) < 0.01 and z.std() == pytest.approx(1.0, abs=0.01)
    assert np.mean(np.abs(z) > 1.96) == pytest.approx(0.05, abs=0.003)
    again = normals(noise_generator(np.random.default_rng(0)))
    assert z.tobytes() == again.tobytes()
    # Spawning the read-noise generator draws nothing from rng itself.
    assert rng.random() == np.random.default_rng(0).random()
