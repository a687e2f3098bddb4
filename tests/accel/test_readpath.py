"""The batched torch read path against a per-tile numpy reference, and its noise models.

The reference below is the read as it was computed tile by tile in numpy before the layer's
tiles were batched into one torch product: kept here only, as an independent check.
"""

import math

import numba
import numpy as np
import pytest
import torch
from scipy import stats

from accel import readkernel, readpath
from accel.crossbar import TileConfig, TiledCrossbar
from accel.ledger import Ledger
from accel.mapping import MappingConfig
from accel.network import MemristiveMLP
from accel.peripherals import ADCConfig, DACConfig

#: Overall false-alarm rate of each statistical test below (Bonferroni over its outputs).
FALSE_ALARM = 1e-3


def reference_read(layer: TiledCrossbar, x: np.ndarray, dtype=np.float64):
    """Noise-free y, array energy, TIA/ADC saturation counts and reads per tile of ``layer``
    for inputs x (B, n_in): tile by tile, phase by phase, in numpy."""
    cfg = layer.config
    dac = cfg.dac
    inputs = x if not layer.has_bias else np.hstack([x, np.ones((len(x), 1))])
    inputs = inputs.astype(dtype)
    scale = np.abs(inputs).max(axis=1, keepdims=True)
    xn = inputs / scale if cfg.input_scaling == "abs_max" else np.clip(inputs, -1, 1)
    phases = [xn] if dac.dac_signed == "bipolar" else [np.maximum(xn, 0), np.maximum(-xn, 0)]
    if dac.codes is not None:
        phases = [np.rint(p * dac.codes) for p in phases]
    out = np.zeros((len(x), layer.n_out))
    energy, tia_sat, adc_sat, reads = 0.0, 0, 0, []
    eps = np.finfo(dtype).eps
    for rs, row in zip(layer.row_slices, layer.tiles, strict=True):
        for cs, tile in zip(layer.col_slices, row, strict=True):
            dv = dac.dac_v_max / (dac.codes or 1)
            v_fs, r_f, swing = tile.adc_v_fs, tile.r_f_ohm, cfg.tia.tia_v_swing
            u = np.where(v_fs > 0, v_fs / r_f / (cfg.adc.codes or 1), 1.0)
            m = (tile.effective_dg() * dv / u).astype(dtype)
            slack = 1 + tile.rows * eps
            codes = np.zeros((len(x), tile.cols))
            n_reads = 0
            for k, phase in enumerate(phases):
                c = phase[:, rs]
                if k == 1 and not (xn[:, rs] < 0).any():
                    continue
                n_reads += len(x) if k == 0 else int((xn[:, rs] < 0).any(axis=1).sum())
                a = (c @ m).astype(float)
                tia_sat += int(np.sum(np.abs(a) > swing / r_f / u * slack))
                adc_sat += int(np.sum((np.abs(a) > v_fs / r_f / u * slack) & (v_fs < swing)))
                limit = np.minimum(v_fs, swing) / r_f / u
                a = np.clip(a, -limit, limit)
                if cfg.adc.codes is not None:
                    a = np.rint(a)
                codes += a if k == 0 else -a
                g_rows = (tile.g_pos + tile.g_neg).sum(axis=1)
                energy += float(np.sum((c.astype(float) * dv) ** 2 @ g_rows))
            reads.append(n_reads)
            out[:, cs] += codes * u * layer.k_s_inv / dac.dac_v_max
    if cfg.input_scaling == "abs_max":
        out *= scale
    return out, energy * cfg.crossbar.t_read_s, tia_sat, adc_sat, reads


def layer_problem(n_out=150, n_in=300, batch=64, seed=0):
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(-1, 1, (n_out, n_in)),
        rng.uniform(-1, 1, n_out),
        rng.uniform(-1, 1, (batch, n_in)),
    )


CONFIGS = {
    "default": TileConfig(),
    "two_phase": TileConfig(dac=DACConfig(dac_signed="two_phase")),
    "saturating": TileConfig(adc=ADCConfig(adc_range="fixed", adc_v_fs=0.05)),
    "ideal_none": TileConfig.ideal(input_scaling="none"),
    "small_tiles": TileConfig(mapping=MappingConfig(levels=64)).with_crossbar(rows=40, cols=16),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_noise_free_read_equals_the_per_tile_numpy_reference(name):
    """float64: equal to rounding, the ledger's array energy and counts equal too."""
    w, b, x = layer_problem()
    layer = TiledCrossbar(w, b, CONFIGS[name])
    ledger = Ledger()
    y = layer.matvec(x, ledger)
    y_ref, energy, tia_sat, adc_sat, reads = reference_read(layer, x)
    np.testing.assert_allclose(y, y_ref, rtol=1e-12, atol=1e-12)
    assert ledger.energy_j["array"] == pytest.approx(energy, rel=1e-12)
    assert ledger.events["tia_saturated"] == tia_sat
    assert ledger.events["adc_saturated"] == adc_sat
    assert ledger.events["array_reads"] == sum(reads)
    if name == "saturating":
        assert adc_sat > 0
    if name == "two_phase":
        assert sum(reads) > len(x) * layer.n_tiles  # second phases were read


@pytest.mark.parametrize("name", ["default", "two_phase", "small_tiles"])
def test_float32_read_equals_the_float32_reference_but_for_rounding(name):
    """float32: a different summation order moves an ADC output by one code at most, and
    only where a value lies within rounding of a decision threshold."""
    w, b, x = layer_problem(batch=200)
    config = CONFIGS[name]
    layer = TiledCrossbar(w, b, TileConfig(**{**config.__dict__, "dtype": "float32"}))
    ledger = Ledger()
    y = layer.matvec(x, ledger)
    y_ref, energy, *_ = reference_read(layer, x, np.float32)
    step = np.abs(y - y_ref)
    code = layer.k_s_inv / config.dac.dac_v_max * layer.tiles[0][0].unit_a.max()
    scale = np.maximum(np.abs(x).max(axis=1, keepdims=True), 1.0)
    assert np.all(step <= (len(layer.row_slices) * code * scale) * 1.001 + 1e-5)
    assert np.mean(np.isclose(y, y_ref, rtol=1e-5, atol=1e-5)) > 0.995
    assert ledger.energy_j["array"] == pytest.approx(energy, rel=1e-6)


def one_tile_layer(config, n_in=60, n_out=20, seed=0):
    rng = np.random.default_rng(seed)
    w = rng.uniform(-1, 1, (n_out, n_in))
    layer = TiledCrossbar(w, None, config, rng=rng)
    return layer, rng.uniform(-1, 1, (1, n_in))


def assert_moments(samples, mean, std):
    """Per column: the sample mean within a z-test, the sample variance within a χ² test of
    the stated σ², together at the false-alarm rate ``FALSE_ALARM``."""
    n, cols = samples.shape
    alpha = FALSE_ALARM / (2 * cols)
    z = (samples.mean(axis=0) - mean) / (std / math.sqrt(n))
    assert np.all(np.abs(z) < stats.norm.isf(alpha / 2)), z
    chi2 = (n - 1) * samples.var(axis=0, ddof=1) / std**2
    lo, hi = stats.chi2.ppf(alpha / 2, n - 1), stats.chi2.isf(alpha / 2, n - 1)
    assert np.all((chi2 > lo) & (chi2 < hi)), chi2 / (n - 1)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_exact_read_noise_has_the_per_cell_mean_and_variance(dtype):
    """Mean the noise-free output, Var(I_j) = σ²·Σ_i v_i²·(G⁺² + G⁻²), over two row blocks
    (ideal converters, so that neither rounding nor clipping shapes the distribution)."""
    sigma = 0.05
    config = TileConfig.ideal(input_scaling="none", dtype=dtype).with_crossbar(
        rows=32, read_sigma_c2c=sigma
    )
    layer, x = one_tile_layer(config)
    n = 4000
    y = layer.matvec(np.repeat(x, n, axis=0)).astype(float)
    v = x[0] * config.dac.dac_v_max
    variance = np.zeros(layer.n_out)
    for rs, row in zip(layer.row_slices, layer.tiles, strict=True):
        tile = row[0]
        variance += sigma**2 * (v[rs] ** 2) @ (tile.g_pos**2 + tile.g_neg**2)
    std = np.sqrt(variance) * layer.k_s_inv / config.dac.dac_v_max
    mean = x[0] @ layer.effective_weights()[0].T
    assert_moments(y, mean, std)
    assert not np.allclose(y.std(axis=0), 1.3 * std, rtol=0.05)  # the test can fail


def test_output_read_noise_has_a_constant_sigma():
    """``out_noise``: σ_I = σ_out·v_max·(G_max − G_min) per output and row block, whatever the
    input (so ×√2 over two row blocks), and no noise on a sample's unread second phase."""
    sigma_out = 0.02
    config = TileConfig.ideal(input_scaling="none").with_crossbar(rows=32, out_noise=sigma_out)
    layer, x = one_tile_layer(config)
    mapping = config.mapping
    sigma_i = sigma_out * config.dac.dac_v_max * (mapping.g_max_s - mapping.g_min_s)
    std = np.full(layer.n_out, sigma_i * layer.k_s_inv / config.dac.dac_v_max)
    std *= math.sqrt(len(layer.row_slices))
    mean = x[0] @ layer.effective_weights()[0].T
    n = 4000
    assert_moments(layer.matvec(np.repeat(x, n, axis=0)), mean, std)
    assert_moments(layer.matvec(np.repeat(0.01 * x, n, axis=0)), 0.01 * mean, std)
    two_phase = TileConfig.ideal(
        input_scaling="none", dac=DACConfig(dac_bits=None, dac_signed="two_phase")
    )
    layer, x = one_tile_layer(two_phase.with_crossbar(rows=32, out_noise=sigma_out))
    positive = np.abs(x)
    assert_moments(
        layer.matvec(np.repeat(positive, n, axis=0)),
        positive[0] @ layer.effective_weights()[0].T,
        std,  # one phase read, not two
    )


def test_noise_models_add_and_are_validated():
    config = TileConfig.ideal(input_scaling="none").with_crossbar(
        read_sigma_c2c=0.05, out_noise=0.02
    )
    layer, x = one_tile_layer(config)
    y = layer.matvec(np.repeat(x, 3000, axis=0))
    only_cell = one_tile_layer(config.with_crossbar(out_noise=0.0))[0]
    y_cell = only_cell.matvec(np.repeat(x, 3000, axis=0))
    assert np.all(y.std(axis=0) > y_cell.std(axis=0))
    with pytest.raises(ValueError, match="out_noise"):
        TileConfig().with_crossbar(out_noise=-0.1)


def test_same_seed_same_outputs_and_draws_differ_per_read():
    model = [(np.random.default_rng(1).uniform(-1, 1, (16, 40)), np.zeros(16))]
    model.append((np.random.default_rng(2).uniform(-1, 1, (4, 16)), None))
    x = np.random.default_rng(3).uniform(-1, 1, (5, 40))
    for kwargs in ({"read_sigma_c2c": 0.02}, {"out_noise": 0.02}):
        config = TileConfig(dtype="float32").with_crossbar(rows=16, **kwargs)

        def run(seed, config=config):
            net = MemristiveMLP(model, config, seed=seed)
            return net.forward(x).q.copy(), net.forward(x).q.copy()

        first, again = run(11), run(11)
        assert first[0].tobytes() == again[0].tobytes()
        assert first[1].tobytes() == again[1].tobytes()
        assert not np.array_equal(first[0], first[1])
        assert not np.array_equal(run(12)[0], first[0])


def test_a_short_last_row_block_reads_as_a_padded_one():
    """The bias row on a row block of its own is multiplied apart (not padded): the same
    outputs as the per-tile reference."""
    rng = np.random.default_rng(5)
    w, b = rng.uniform(-1, 1, (10, 128)), rng.uniform(-1, 1, 10)
    x = rng.uniform(-1, 1, (9, 128))
    layer = TiledCrossbar(w, b, TileConfig())
    assert layer.read_path.tail_rows == 1
    np.testing.assert_allclose(layer.matvec(x), reference_read(layer, x)[0], rtol=1e-12)
    generator = torch.Generator().manual_seed(0)
    noisy = TiledCrossbar(
        w, b, TileConfig().with_crossbar(read_sigma_c2c=0.02), generator=generator
    )
    assert noisy.read_path.tail_rows == 1 and noisy.matvec(x).shape == (9, 10)


#: Configurations of the small-batch kernel against the stacked products: every switch of
#: :func:`accel.readkernel.read_small` (phases, ideal and finite converters, saturation,
#: input clipping, a short last row block, both noise models, a resistive network's energy).
KERNEL_CASES = {
    **CONFIGS,
    "two_phase_noisy": TileConfig(dac=DACConfig(dac_signed="two_phase")).with_crossbar(
        read_sigma_c2c=0.03, out_noise=0.02
    ),
    "output_noise": TileConfig().with_crossbar(out_noise=0.02),
    # an ideal ADC, so that noise far below one code is not rounded away
    "two_phase_output_noise_ideal_adc": TileConfig(
        dac=DACConfig(dac_signed="two_phase"), adc=ADCConfig(adc_bits=None)
    ).with_crossbar(out_noise=0.02),
    "line_resistance": TileConfig().with_crossbar(rows=64, cols=64, r_line_ohm=2.0),
}


def assert_reads_agree(name, dtype, layer, x, compiled, stacked):
    """Outputs y (B, n_out) and ledgers of the same reads through a compiled path and the
    stacked path (the same noise draws): the same outputs but for summation order (one ADC
    code at most, and only rarely), the same event counts, the same array energy to
    rounding. ``x`` holds the inputs of the reads, one after another."""
    (y_compiled, ledger_compiled), (y_stacked, ledger_stacked) = compiled, stacked
    config = layer.config
    tight = 1e-9 if dtype == "float64" else 1e-5
    unit = max(tile.unit_a.max() for row in layer.tiles for tile in row)
    code = layer.k_s_inv / config.dac.dac_v_max * unit
    scale = np.maximum(np.abs(x).max(axis=1, keepdims=True), 1)
    assert np.all(np.abs(y_compiled - y_stacked) <= len(layer.row_slices) * code * scale * 1.001)
    assert np.mean(np.isclose(y_compiled, y_stacked, rtol=tight, atol=tight)) > 0.995
    assert ledger_compiled.events == ledger_stacked.events
    for component, energy in ledger_stacked.energy_j.items():
        assert ledger_compiled.energy_j[component] == pytest.approx(energy, rel=tight, abs=0)
    if name == "saturating":
        assert ledger_compiled.events["adc_saturated"] > 0
    if name.startswith("two_phase"):
        reads, samples = ledger_compiled.events["array_reads"], len(y_compiled)
        assert samples * layer.n_tiles < reads < 2 * samples * layer.n_tiles  # some 2nd phases


def spied(monkeypatch, name):
    """Replace ``accel.readpath``'s kernel ``name`` by a wrapper; returns the batch sizes
    it was called with (its first argument's length, or the batch argument)."""
    kernel = getattr(readkernel, name)
    calls = []

    def counted(*args):
        first = args[0]
        calls.append(first if isinstance(first, int) else first.shape[0])
        return kernel(*args)

    monkeypatch.setattr(readpath, name, counted)
    return calls


def read_layer(w, b, config, batches, x):
    """A fresh layer (seeded programming and noise) reading x[:k] for each k of
    ``batches``: the outputs, one read after another, and the ledger."""
    generator = torch.Generator().manual_seed(7)
    layer = TiledCrossbar(w, b, config, rng=np.random.default_rng(0), generator=generator)
    ledger = Ledger()
    outputs = [layer.matvec(x[:k], ledger) for k in batches]
    return (np.concatenate(outputs), ledger), layer


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("name", sorted(KERNEL_CASES))
def test_small_batch_kernel_equals_the_stacked_read(name, dtype, monkeypatch):
    """Batches of 1, 3 and SMALL_BATCH through the compiled kernel against the same reads
    through the stacked products (the same noise draws)."""
    w, b, x = layer_problem(n_out=150, n_in=300, batch=readkernel.SMALL_BATCH)
    x[::2] = np.abs(x[::2])  # samples with no second phase to read beside ones with one
    config = TileConfig(**{**KERNEL_CASES[name].__dict__, "dtype": dtype})
    batches = (1, 3, readkernel.SMALL_BATCH)
    calls = spied(monkeypatch, "read_small")
    monkeypatch.setattr(readpath, "SMALL_BATCH", readkernel.SMALL_BATCH)
    compiled, layer = read_layer(w, b, config, batches, x)
    assert calls == list(batches)  # the kernel read them
    monkeypatch.setattr(readpath, "SMALL_BATCH", -1)
    monkeypatch.setattr(readpath, "FUSED", False)
    stacked, _ = read_layer(w, b, config, batches, x)
    assert len(calls) == len(batches)  # the stacked products read these
    inputs = np.concatenate([x[:k] for k in batches])
    assert_reads_agree(name, dtype, layer, inputs, compiled, stacked)


@pytest.mark.parametrize("n_in", [300, 256])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("name", sorted(KERNEL_CASES))
def test_large_batch_fused_passes_equal_the_stacked_read(name, dtype, n_in, monkeypatch):
    """Batches above SMALL_BATCH through the compiled passes around the BLAS products
    (:func:`accel.readkernel.convert_inputs`, :func:`~accel.readkernel.convert_outputs`)
    against the same reads through numpy's element-wise passes (the same products, the same
    noise draws); 256 inputs leave the bias row alone in the last row block, whose product
    the compiled output pass computes itself."""
    batch = readkernel.SMALL_BATCH + 24
    w, b, x = layer_problem(n_out=150, n_in=n_in, batch=batch)
    x[::2] = np.abs(x[::2])  # samples with no second phase to read beside ones with one
    config = TileConfig(**{**KERNEL_CASES[name].__dict__, "dtype": dtype})
    batches = (readkernel.SMALL_BATCH + 1, batch)
    inputs_calls = spied(monkeypatch, "convert_inputs")
    outputs_calls = spied(monkeypatch, "convert_outputs")
    small_calls = spied(monkeypatch, "read_small")
    fused, layer = read_layer(w, b, config, batches, x)
    assert inputs_calls == outputs_calls == list(batches)  # the fused passes read them
    monkeypatch.setattr(readpath, "FUSED", False)
    stacked, _ = read_layer(w, b, config, batches, x)
    assert len(outputs_calls) == len(batches) and not small_calls  # numpy's passes read these
    inputs = np.concatenate([x[:k] for k in batches])
    assert_reads_agree(name, dtype, layer, inputs, fused, stacked)


def test_fused_passes_read_a_network_as_the_stacked_path_does(monkeypatch):
    """bench_crossbar's case at batch 1024 (two row blocks per layer, a bias row alone on
    the last, exact and output noise together, float32): the same Q values, bit for bit
    (the same BLAS products and draws; the passes after them the same operations in the
    same order), the same events, the array energy to rounding."""
    rng = np.random.default_rng(4)
    model = [(rng.uniform(-1, 1, (128, 200)), rng.uniform(-1, 1, 128))]
    model.append((rng.uniform(-1, 1, (6, 128)), rng.uniform(-1, 1, 6)))
    x = rng.uniform(-1, 1, (1024, 200))
    config = TileConfig(mapping=MappingConfig(levels=64), dtype="float32").with_crossbar(
        read_sigma_c2c=0.02, out_noise=0.02
    )
    calls = spied(monkeypatch, "convert_outputs")
    fused = MemristiveMLP(model, config, seed=3).forward(x)
    assert calls == [1024, 1024]
    monkeypatch.setattr(readpath, "FUSED", False)
    stacked = MemristiveMLP(model, config, seed=3).forward(x)
    assert len(calls) == 2
    assert fused.q.tobytes() == stacked.q.tobytes()
    assert fused.ledger.events == stacked.ledger.events
    for component, energy in stacked.ledger.energy_j.items():
        assert fused.ledger.energy_j[component] == pytest.approx(energy, rel=1e-6, abs=0)


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("batch", [3, readkernel.SMALL_BATCH + 5])
def test_a_read_writes_only_the_first_n_out_columns_of_its_output(batch, fused, monkeypatch):
    """A layer's output into a wider array (as a network writes the next layer's input
    array), into a view of columns further in, and into a transposed array: the values of a
    read into an array of its own shape, the other columns untouched."""
    monkeypatch.setattr(readpath, "FUSED", fused)
    w, b, x = layer_problem(n_out=40, n_in=70, batch=batch)
    layer = TiledCrossbar(w, b, TileConfig(), rng=np.random.default_rng(0))
    inputs = layer.input_buffer(batch)
    inputs[:, : layer.n_in] = x
    expected = np.empty((batch, layer.n_out))
    layer.run(inputs.copy(), Ledger(), expected, relu=True)
    wide = np.full((batch, layer.n_out + 5), -7.0)
    for start, target in ((0, wide), (3, wide[:, 3 : 3 + layer.n_out])):
        wide[...] = -7.0
        layer.run(inputs.copy(), Ledger(), target, relu=True)
        assert wide[:, start : start + layer.n_out].tobytes() == expected.tobytes()
        others = np.delete(wide, np.arange(start, start + layer.n_out), axis=1)
        assert np.all(others == -7.0)
    transposed = np.full((layer.n_out, batch), -7.0).T
    layer.run(inputs.copy(), Ledger(), transposed, relu=True)
    assert np.array_equal(transposed, expected)


@numba.njit
def _row_peaks(x):
    peaks = np.empty(x.shape[0], x.dtype)
    for b in range(x.shape[0]):
        peaks[b] = readkernel._abs_peak(x, b)
    return peaks


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_input_scale_is_the_largest_magnitude_of_each_row(dtype):
    """The compiled abs-max scale (float32: the largest bit pattern of the magnitudes) is
    numpy's max |x| per row, with signed zeros, subnormals, the largest floats and inf;
    it fails for the maximum of the signed values."""
    info = np.finfo(dtype)
    rng = np.random.default_rng(8)
    x = rng.uniform(-2, 2, (64, 37)).astype(dtype)
    x[0] = -0.0
    x[1, :5] = [0.0, -0.0, info.smallest_subnormal, -3 * info.smallest_subnormal, 0.0]
    x[1, 5:] = 0.0
    x[2, 7], x[3, 36], x[4, 0] = -info.max, np.inf, -np.inf
    x[5] = -np.abs(x[5])  # the peak is a negative input's magnitude
    peaks = _row_peaks(x)
    expected = np.abs(x).max(axis=1)
    assert peaks.tobytes() == expected.tobytes()
    assert not np.array_equal(peaks, x.max(axis=1))
    python = np.array([readkernel._abs_peak(x, b) for b in range(x.shape[0])], dtype)
    assert python.tobytes() == expected.tobytes()


def test_a_read_takes_rescale_and_out_together():
    layer = TiledCrossbar(np.ones((3, 4)), None, TileConfig())
    x = np.ones((1, layer.n_rows), dtype=np.float64)
    with pytest.raises(ValueError, match="rescale and out go together"):
        layer.read_path.read(x, rescale=np.ones((1, 1, 3)))


@pytest.mark.parametrize("batch", [1, readkernel.SMALL_BATCH + 1])
def test_a_noisy_read_takes_one_key_and_a_quiet_one_none(batch, monkeypatch):
    """The read's normals are keyed by one 64-bit draw from the layer's generator
    (:mod:`accel.normals`), on every path; a read without read noise draws nothing."""
    w, b, x = layer_problem(n_out=20, n_in=30, batch=batch)
    for fused in (True, False):
        monkeypatch.setattr(readpath, "FUSED", fused)
        for kwargs, keys in (({"read_sigma_c2c": 0.02, "out_noise": 0.01}, 1), ({}, 0)):
            generator = torch.Generator().manual_seed(5)
            config = TileConfig().with_crossbar(**kwargs)
            layer = TiledCrossbar(w, b, config, rng=np.random.default_rng(0), generator=generator)
            expected = torch.Generator().manual_seed(5)
            torch.empty(keys, dtype=torch.int64).random_(generator=expected)
            layer.matvec(x)
            assert torch.equal(generator.get_state(), expected.get_state())
