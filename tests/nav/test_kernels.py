"""nav.kernels against the numpy expressions they replace (written out here as whole-array
passes: searchsorted, bincount, take, where), bit for bit, on the sensors' real tables with
random draws, including the branches a default episode rarely takes (fog, dropouts, frames
without depth)."""

from __future__ import annotations

import numpy as np
import pytest

from nav import kernels
from nav.fusion import _SEEN, _Z_VISION, OccupancyFusion
from nav.sensors import (
    DYNAMIC,
    FREE,
    OUTSIDE,
    STATIC,
    UNSEEN,
    RealisticSensorConfig,
    RealisticSuite,
    SensorSuite,
)
from nav.world import World

_IS_TARGET = np.array([False, True, True, False])


@pytest.fixture(scope="module")
def world():
    return World(None, ())


@pytest.fixture(scope="module")
def suite(world):
    s = SensorSuite(world.occupancy, world.cell_size_m, world.step_s)
    s.set_dynamic([(3, 28), (5, 29)])
    return s


@pytest.fixture(scope="module")
def real(world):
    config = RealisticSensorConfig.for_step(world.step_s)
    s = RealisticSuite(world.occupancy, world.cell_size_m, world.step_s, config)
    s.set_dynamic([(3, 28), (5, 29)])
    return s


CELLS = [(0, 31, 2), (3, 27, 2), (10, 10, 0), (31, 0, 5), (16, 16, 3)]


def lidar_reference(lidar, first, returned, t_first, normal, uniform, dropout_prob):
    """Lidar.measure's numpy passes (before nav.kernels)."""
    n, k = len(lidar._row_start), lidar.window_index.shape[1]
    row_start = lidar._row_start
    row_last = row_start + k - 1
    measured = normal * t_first
    measured *= lidar.params.range_noise_rel
    measured += t_first
    dropped = uniform < dropout_prob
    query = np.maximum(np.minimum(measured, lidar.max_range + 1.0), 0.0)
    containing = np.searchsorted(lidar._t_out_sorted, query + lidar._row_shift, side="right")
    np.minimum(containing, row_last, out=containing)
    end = containing + (query >= lidar._t_mid_flat.take(containing))
    np.minimum(end, row_last, out=end)
    ends = (returned > dropped) & lidar.valid_flat.take(end)
    free_stop = np.where(dropped, row_start, np.where(returned, end, first))
    free = np.arange(n * k).reshape(n, k) < free_stop[:, None]
    size = lidar.window.size
    counts = np.bincount(
        np.concatenate(
            [lidar.window_index_flat.take(end[ends]), (lidar.window_index + size)[free]]
        ),
        minlength=2 * size,
    )
    return measured, dropped, counts


@pytest.mark.parametrize("cell", CELLS)
def test_lidar_scan_equals_numpy(suite, cell):
    lidar, rng = suite.lidar, np.random.default_rng(1)
    first, returned, t_first = lidar._geometry(suite.grid, cell)
    n = len(first)
    for dropout in (lidar.params.dropout_prob, 0.5):
        normal, uniform = rng.standard_normal(n) * 5.0, rng.random(n)  # wide: ranges clip
        got = kernels.lidar_scan(
            normal,
            uniform,
            t_first,
            returned,
            first,
            lidar.params.range_noise_rel,
            dropout,
            lidar.max_range,
            lidar._t_out_sorted,
            lidar._row_shift,
            lidar._row_start,
            lidar._t_mid_flat,
            lidar.valid_flat,
            lidar.window_index_flat,
            lidar.window.size,
        )
        want = lidar_reference(lidar, first, returned, t_first, normal, uniform, dropout)
        for g, w in zip(got, want, strict=True):
            assert g.dtype == w.dtype
            np.testing.assert_array_equal(g, w)
        assert got[2][: lidar.window.size].sum() > 0  # some beams ended in the window


def test_vision_labels_equals_numpy(suite):
    vision, rng = suite.vision, np.random.default_rng(2)
    for cell in CELLS:
        seen, truth = vision._geometry(suite.grid, cell)
        u = rng.random(len(truth))
        for p in (0.05, 0.6):
            shift = (u < p).view(np.int8) + (u < 0.5 * p).view(np.int8)
            want = (truth + shift) % 3
            want[~seen] = UNSEEN
            got = kernels.vision_labels(truth, seen, u, p, UNSEEN)
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)


def test_fusion_terms_equal_numpy(world, suite):
    fusion = OccupancyFusion(world.shape, suite.window, vision_index=suite.vision.window_index)
    fused, rng = fusion.fused, np.random.default_rng(3)
    fused.log_odds_flat[:] = rng.normal(0.0, 2.0, fused.log_odds_flat.shape)
    size = suite.window.size
    lh, lm = fusion.params.l_hit, fusion.params.l_miss
    for cell in CELLS:
        occ = rng.integers(0, 3, size) * (rng.random(size) < 0.3)
        free = rng.integers(0, 4, size) * (rng.random(size) < 0.4)
        labels = rng.integers(-1, 3, len(fusion.vision_index)).astype(np.int8)
        base = fused.base(cell)
        total = occ + free
        seen_l = np.flatnonzero(total)
        flat_l, ev_l = np.full(size, -1, dtype=np.int64), np.full(size, np.nan)
        m = kernels.lidar_evidence(occ, free, lh, lm, base, fused.window_offsets, flat_l, ev_l)
        assert m == len(seen_l)
        np.testing.assert_array_equal(flat_l[:m], base + fused.window_offsets.take(seen_l))
        np.testing.assert_array_equal(ev_l[:m], lm + (lh - lm) * (occ[seen_l] / total[seen_l]))
        code = labels + 1
        vi = fusion.vision_index
        t = len(vi)
        flat_v, terms = np.empty(t, dtype=np.int64), np.empty((5, t))
        n = kernels.vision_evidence(
            labels,
            fusion._ev_vision,
            _SEEN,
            _Z_VISION,
            vi,
            occ,
            free,
            base,
            fusion._vision_map_offsets,
            fused.log_odds_flat,
            flat_v,
            terms,
        )
        np.testing.assert_array_equal(flat_v, base + fusion._vision_map_offsets)
        total_v = total.take(vi)
        both = _SEEN.take(code) * (total_v > 0)
        z_lv = occ.take(vi) / np.maximum(total_v, 1)
        want = (
            fusion._ev_vision.take(code),
            _Z_VISION.take(code),
            z_lv,
            both,
            -fused.log_odds_flat.take(flat_v),
        )
        for g, w in zip(terms, want, strict=True):
            np.testing.assert_array_equal(g, w)
        assert n == float(both.sum()) > 0
        prob = 1.0 / (1.0 + np.exp(-fused.log_odds_flat.take(flat_v)))
        d_l, d_v = z_lv - prob, _Z_VISION.take(code) - prob
        squares = np.empty((2, t))
        kernels.squared_residuals(np.exp(terms[4]), terms[2], terms[1], squares)
        np.testing.assert_array_equal(squares[0], d_l * d_l)
        np.testing.assert_array_equal(squares[1], d_v * d_v)


def test_add_clamped_equals_numpy():
    rng = np.random.default_rng(4)
    flat = rng.normal(0.0, 3.0, 500)
    a = rng.choice(500, 120, replace=False)
    b = rng.choice(500, 150, replace=False)  # overlapping a
    da, db = rng.normal(0.0, 2.0, 120), rng.normal(0.0, 2.0, 150)
    wa, wb = 0.3, 0.7
    want = flat.copy()
    want[a] += wa * da
    want[b] += wb * db
    idx = np.concatenate([a, b])
    want[idx] = np.maximum(np.minimum(want[idx], 2.0), -2.0)
    got = flat.copy()
    kernels.add_clamped(got, a, wa, da, b, wb, db, -2.0, 2.0)
    np.testing.assert_array_equal(got, want)
    assert np.any(got == 2.0) and np.any(got == -2.0)  # the clamp acted
    # repeats accumulate (np.add.at)
    rep = np.array([3, 3, 7])
    want = flat.copy()
    np.add.at(want, rep, np.array([0.5, 0.25, -1.0]))
    want[rep] = np.maximum(np.minimum(want[rep], 2.0), -2.0)
    got = flat.copy()
    empty = np.zeros(0, dtype=np.int64)
    kernels.add_clamped(got, rep, 1.0, np.array([0.5, 0.25, -1.0]), empty, 0.0, np.zeros(0), -2, 2)
    np.testing.assert_array_equal(got, want)


def test_patch_logistic_equals_numpy(world, suite):
    fusion = OccupancyFusion(world.shape, suite.window)
    fused = fusion.fused
    fused.log_odds_flat[:] = np.random.default_rng(5).normal(0.0, 3.0, fused.log_odds_flat.shape)
    offsets = fused.offsets((4, 4, 1))
    for cell in CELLS:
        idx = fused.base(cell) + offsets
        prob = 1.0 / (1.0 + np.exp(-fused.log_odds_flat.take(idx)))
        want = np.where(fused._inside_flat.take(idx), prob, 1.0)
        np.testing.assert_array_equal(fused.patch(cell, (4, 4, 1)), want)


def test_label_flags_equals_numpy():
    rng = np.random.default_rng(6)
    labels = rng.integers(-1, 3, 300).astype(np.int8)
    targets = np.sort(rng.choice(300, 81, replace=False))
    flag_index = rng.permutation(81)
    want = np.zeros(81)
    want[flag_index[labels[targets] == DYNAMIC]] = 1.0
    for dtype in (np.float64, np.float32):
        out = np.full(81, 7.0, dtype=dtype)  # stale values: every flag is written
        kernels.label_flags(labels, targets, flag_index, DYNAMIC, out)
        np.testing.assert_array_equal(out, want.astype(dtype))
    assert want.sum() > 0


def first_stop_reference(table, grid, materials, cell):
    """_RayTable.first_stop's numpy passes (before nav.kernels)."""
    idx = grid.base(cell) + table.grid_offsets
    labels = grid.flat.take(idx)
    stop = (labels != FREE) | ~table.valid
    first = stop.argmax(axis=1)
    rows = np.arange(table.n)
    lab = np.where(table.valid[rows, first], labels[rows, first], -1)
    return first, lab, materials.take(idx[rows, first]), table.t_in[rows, first]


def evidence_reference(table, returned, first, measured, l_hit, l_free, size):
    """_RayTable.evidence's numpy passes (before nav.kernels)."""
    rows = np.flatnonzero(returned)
    q = np.clip(measured[rows], 0.0, table._max_q)
    after = np.searchsorted(table._t_in_shifted, q + rows * table._span, side="right")
    before = after - 1
    last = rows * table.k + np.minimum(first[rows] + 1, table.k - 1)
    np.minimum(after, last, out=after)
    t_in = table._t_in_flat
    nearer = np.abs(t_in.take(after) - q) < np.abs(q - t_in.take(before))
    end = np.where(nearer & (after > before), after, np.minimum(before, last))
    occ_idx = table._window_flat.take(end)
    n_free = np.tile(np.arange(table.k), table.n).take(end)
    starts = rows * table.k
    free_flat = np.repeat(starts - np.cumsum(n_free) + n_free, n_free) + np.arange(n_free.sum())
    free_idx = table._window_flat.take(free_flat)
    both = np.concatenate([occ_idx, free_idx + size])
    counts = np.bincount(both, minlength=2 * size)
    weights = np.concatenate([l_hit[rows], np.repeat(l_free[rows], n_free)])
    sums = np.bincount(both, weights=weights, minlength=2 * size)
    n_occ, n_fr, s_occ, s_free = counts[:size], counts[size:], sums[:size], sums[size:]
    occupied = n_occ > 0
    free = (n_fr > 0) & ~occupied
    delta = np.zeros(size)
    delta[occupied] = s_occ[occupied] / n_occ[occupied]
    delta[free] = s_free[free] / n_fr[free]
    return delta, occupied | free


@pytest.mark.parametrize("sensor", ["lidar", "camera"])
def test_ray_kernels_equal_numpy(real, sensor):
    rng = np.random.default_rng(7)
    table = real.lidar.table if sensor == "lidar" else real.camera.tables[1]
    size = real.lidar.size
    observed_any = False
    for cell in CELLS:
        got = table.first_stop(real.grid, real.materials.flat, cell)
        want = first_stop_reference(table, real.grid, real.materials.flat, cell)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
        first, lab, _, t_first = got
        returned = (lab == STATIC) | (lab == DYNAMIC)
        returned &= rng.random(table.n) < 0.9
        measured = t_first + rng.normal(0.0, 0.7, table.n)  # some below 0, some past the stop
        l_hit, l_free = rng.normal(1.0, 0.3, table.n), rng.normal(-0.5, 0.2, table.n)
        delta, observed = table.evidence(returned, first, measured, l_hit, l_free, size)
        want_d, want_o = evidence_reference(table, returned, first, measured, l_hit, l_free, size)
        np.testing.assert_array_equal(delta, want_d)
        np.testing.assert_array_equal(observed, want_o)
        observed_any |= bool(observed.any())
    assert observed_any


def test_lidar_returns_equals_numpy(real):
    lidar, rng = real.lidar, np.random.default_rng(8)
    p = lidar.params
    first, echo, r_true = lidar._geometry(real.grid, real.materials, (3, 27, 2))
    n = len(first)
    for foggy in (False, True):
        noise, uniform = rng.standard_normal(n), rng.random(n)
        returned = echo & ~(uniform < p.dropout_prob)
        if foggy:
            returned &= r_true <= p.weather_range_m
        measured = (r_true + p.range_noise_m * noise) / lidar.cell_size_m
        ranges = np.where(returned, measured * lidar.cell_size_m, np.nan)
        got = kernels.lidar_returns(
            echo,
            r_true,
            noise,
            uniform,
            p.dropout_prob,
            foggy,
            p.weather_range_m,
            p.range_noise_m,
            lidar.cell_size_m,
        )
        for g, w in zip(got, (returned, measured, ranges, int(returned.sum())), strict=True):
            np.testing.assert_array_equal(g, w)


def test_camera_kernels_equal_numpy(real):
    camera, rng = real.camera, np.random.default_rng(9)
    p, heading, cell = camera.params, 1, (3, 27, 2)
    first, depth, dynamic, z_true, sigma_z, l_hit, l_free = camera._geometry(
        real.grid, real.materials, cell, heading
    )
    table, cos = camera.tables[heading], camera.cos_axis[heading]
    normal = rng.standard_normal(table.n) * 3.0  # wide: some z <= 0 and some past the range
    z = z_true + sigma_z * normal
    returned = depth & (z > 0) & (z <= p.max_range_m)
    measured = z / cos / camera.cell_size_m
    ranges = np.where(returned, measured * camera.cell_size_m, np.nan)
    got = kernels.camera_returns(
        depth, z_true, sigma_z, normal, cos, p.max_range_m, camera.cell_size_m
    )
    for g, w in zip(got, (returned, measured, ranges, int(returned.sum())), strict=True):
        np.testing.assert_array_equal(g, w)
    delta, _ = table.evidence(returned, first, measured, l_hit, l_free, camera.size)
    u = rng.random(table.n)
    flip = u < camera._p_dyn_label[dynamic.astype(np.int64)]
    llr = camera._llr[flip.astype(np.int64)]
    rows = np.flatnonzero(returned)
    ends = table.window_index[rows, first[rows]]
    keep = delta.take(ends) > 0
    n = np.bincount(ends[keep], minlength=camera.size)
    s = np.bincount(ends[keep], weights=llr[rows][keep], minlength=camera.size)
    want = np.where(n > 0, s / np.maximum(n, 1), 0.0)
    got_sem = kernels.camera_semantics(
        returned, first, dynamic, u, camera._p_dyn_label, camera._llr, table.window_index, delta
    )
    np.testing.assert_array_equal(got_sem, want)
    assert np.any(want != 0)


def test_pose_block_equals_python():
    """The env's former plain-Python pose block, clipping included (positions off the grid)."""
    rng = np.random.default_rng(10)
    norm, goal, level = np.array([31.0, 31.0, 5.0]), np.array([31.0, 0.0, 2.0]), 2.0
    clipped = 0
    for position in rng.uniform(-5.0, 40.0, (200, 3)):
        x, y, z = (v / 1.0 - 0.5 for v in position.tolist())
        (nx, ny, nz), (gx, gy, gz) = norm.tolist(), goal.tolist()
        block = [
            min(max(x / nx, 0.0), 1.0),
            min(max(y / ny, 0.0), 1.0),
            min(max(z / nz, 0.0), 1.0),
            min(max((gx - x) / nx, -1.0), 1.0),
            min(max((gy - y) / ny, -1.0), 1.0),
            min(max((gz - z) / nz, -1.0), 1.0),
            min(max((z - level) / nz, -1.0), 1.0),
        ]
        want = np.zeros(10, dtype=np.float32)
        want[2:9] = block
        got = np.zeros(10, dtype=np.float32)
        kernels.pose_block(position, 1.0, norm, goal, level, got, 2)
        assert got.tobytes() == want.tobytes()
        clipped += int(np.any(np.abs(want) == 1.0))
    assert clipped > 0


@pytest.mark.parametrize("cell", CELLS)
def test_table1_geometry_equals_numpy(suite, cell):
    """Lidar's and Vision's noise-free casts against their former numpy passes."""
    lidar, vision, grid = suite.lidar, suite.vision, suite.grid
    first, returned, t_first = kernels.beam_first_stop(
        grid.flat, grid.base(cell), lidar.grid_offsets, lidar._valid, _IS_TARGET, lidar._t_in
    )
    labels = grid.flat.take(grid.base(cell) + lidar.grid_offsets)
    stop = labels.astype(bool) | ~lidar._valid
    want_first = stop.argmax(axis=1) + lidar._row_start
    want_returned = _IS_TARGET.take(labels.take(want_first)) & lidar.valid_flat.take(want_first)
    np.testing.assert_array_equal(first, want_first)
    np.testing.assert_array_equal(returned, want_returned)
    np.testing.assert_array_equal(t_first, lidar._t_in.ravel().take(want_first))
    seen, truth = kernels.line_of_sight(
        grid.flat,
        grid.base(cell),
        vision.los_offsets,
        vision.los_valid,
        vision.target_offsets,
        FREE,
        OUTSIDE,
    )
    base = grid.base(cell)
    blocked = np.any((grid.flat[base + vision.los_offsets] != FREE) & vision.los_valid, axis=1)
    want_truth = grid.flat[base + vision.target_offsets]
    np.testing.assert_array_equal(truth, want_truth)
    np.testing.assert_array_equal(seen, ~blocked & (want_truth != OUTSIDE))
