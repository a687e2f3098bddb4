"""Model-based IR-drop compensation: the pre-distorted tile checked by an independent nodal solve,
saturation, charging, and the scenario fields that reach it."""

import itertools

import numpy as np
import pytest

from accel.crossbar import AnalogTile, TileConfig
from accel.ledger import Ledger
from accel.mapping import MappingConfig, map_weights
from tests.accel.test_irdrop import nodal_solve, relative_error

FULL = MappingConfig()


def headroom(fraction: float) -> MappingConfig:
    """A mapping whose largest weight takes ``fraction`` of [G_min, G_max]."""
    return MappingConfig(g_max_s=FULL.g_min_s + fraction * (FULL.g_max_s - FULL.g_min_s))


def tile_for(w, *, r_line=20.0, passes=0, mapping=FULL, seed=1, ledger=None, **crossbar):
    """A 16×16-pair tile holding ``w`` (ideal programming unless told), and the ΔG it wants."""
    config = TileConfig(mapping=mapping).with_crossbar(
        rows=16, cols=16, r_line_ohm=r_line, ir_compensation_passes=passes, **crossbar
    )
    m = map_weights(w, config.mapping)
    tile = AnalogTile(m.g_pos, m.g_neg, config, np.random.default_rng(seed), ledger)
    return tile, m.g_pos - m.g_neg


def independent_dg(tile: AnalogTile) -> np.ndarray:
    """ΔG the read applies, from the devices' conductances through the test's own nodal solve."""
    g = tile.devices.conductance(tile.x).reshape(tile.rows, 2 * tile.cols)
    transfer, _ = nodal_solve(g, tile.config.crossbar.r_line_ohm, dense=True)
    return transfer[:, 0::2] - transfer[:, 1::2]


@pytest.fixture
def weights():
    w = np.random.default_rng(0).uniform(-1, 1, (16, 16))
    return w / np.abs(w).max()


def test_compensated_tile_applies_the_wanted_weights_through_an_independent_solve(weights):
    plain, want = tile_for(weights, mapping=headroom(0.6))
    compensated, _ = tile_for(weights, passes=12, mapping=headroom(0.6))
    before = relative_error(independent_dg(plain), want)
    after = relative_error(independent_dg(compensated), want)
    assert before > 0.05  # 20 Ω per segment on 16×16 pairs: a drop worth compensating
    assert after < 1e-4 * before / 0.05


def test_each_pass_shrinks_the_error_where_there_is_headroom(weights):
    errors = []
    for passes in (0, 1, 2, 4):
        tile, want = tile_for(weights, passes=passes, mapping=headroom(0.6))
        errors.append(relative_error(tile.effective_dg(), want))
    assert all(b < 0.6 * a for a, b in itertools.pairwise(errors)), errors


def test_pairs_without_headroom_saturate_in_their_range(weights):
    plain, _ = tile_for(weights)
    tile, want = tile_for(weights, passes=20)
    g = tile.devices.conductance(tile.x)
    lo, hi = 1.0 / tile.devices.r_off_ohm, 1.0 / tile.devices.r_on_ohm
    assert np.all((g >= lo * (1 - 1e-12)) & (g <= hi * (1 + 1e-12)))
    # with the largest weight at G_max there is no headroom: some pairs end saturated
    # at 1/Ron, and what they cannot undo stays
    assert np.count_nonzero(np.isclose(g, hi, rtol=1e-9)) > 0
    after = relative_error(tile.effective_dg(), want)
    assert 1e-3 < after < relative_error(plain.effective_dg(), want)


def test_compensation_is_charged_as_programming_and_counted(weights):
    plain, with_passes = Ledger(), Ledger()
    tile_for(weights, passes=0, ledger=plain, programming="write_verify")
    tile_for(weights, passes=2, ledger=with_passes, programming="write_verify")
    assert with_passes.energy_j["programming"] > plain.energy_j["programming"]
    assert with_passes.time_s["programming"] > plain.time_s["programming"]
    assert with_passes.events["ir_compensation_writes"] > 0
    assert "ir_compensation_writes" not in plain.events


def test_nothing_to_compensate_without_line_resistance(weights):
    ledger = Ledger()
    plain, _ = tile_for(weights, r_line=0.0)
    passes, _ = tile_for(weights, r_line=0.0, passes=5, ledger=ledger)
    np.testing.assert_array_equal(plain.x, passes.x)
    assert "ir_compensation_writes" not in ledger.events


def test_stuck_devices_are_left_alone_and_their_pairs_bounded(weights):
    kw = dict(stuck_on_rate=0.05, stuck_off_rate=0.02, fault_aware=True)
    plain, want = tile_for(weights, **kw)
    compensated, _ = tile_for(weights, passes=6, mapping=FULL, **kw)
    assert np.array_equal(plain.stuck, compensated.stuck) and plain.stuck.any()
    stuck = plain.stuck.ravel()
    np.testing.assert_array_equal(plain.x[stuck], compensated.x[stuck])
    lo, hi = compensated.pair_dg_bounds()
    g = compensated.devices.conductance(compensated.x).reshape(compensated.stuck.shape)
    stored = g[:, 0::2] - g[:, 1::2]
    assert np.all((stored >= lo - 1e-15) & (stored <= hi + 1e-15))
    assert relative_error(compensated.effective_dg(), want) < relative_error(
        plain.effective_dg(), want
    )


def test_reprogram_compensates_toward_its_new_target(weights):
    tile, want = tile_for(weights, passes=12, mapping=headroom(0.6))
    new = -0.5 * want
    tile.reprogram(new)
    assert relative_error(tile.effective_dg(), new) < 1e-4


def test_passes_are_validated_by_name():
    with pytest.raises(ValueError, match="ir_compensation_passes"):
        TileConfig().with_crossbar(ir_compensation_passes=-1)


def test_scenario_fields_reach_the_tile_config():
    from cosim.inference import tile_config
    from cosim.scenario import ScenarioError, parse

    text = "[accelerator]\nr_line_ohm = 2.5\nir_compensation_passes = 3\nweight_span = 0.5\n"
    config = tile_config(parse(text).accelerator)
    assert config.crossbar.ir_compensation_passes == 3
    span = config.mapping.g_max_s - config.mapping.g_min_s
    assert span == pytest.approx(0.5 * (FULL.g_max_s - FULL.g_min_s))
    for name, bad in (("weight_span", 0), ("ir_compensation_passes", -1)):
        with pytest.raises(ScenarioError) as error:
            parse(f"[accelerator]\n{name} = {bad}\n")
        assert any(line.startswith(f"accelerator.{name}:") for line in error.value.problems)
