"""The plain-float and in-place forms of the per-step glue against their array forms: the
weights list against the batch (array) branch of ``inverse_variance_weights``, the residual
tracker's loop against its EMA formula, the IMU noise model against its formula and the
occupancy patch written into a float32 block against the float64 patch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nav.fusion import (
    OccupancyFusion,
    ResidualVariance,
    inverse_variance_weight_list,
    inverse_variance_weights,
)
from nav.sensors import Imu, ImuParams, SensorSuite
from nav.world import World


@pytest.mark.parametrize(
    "variances",
    [
        [0.05**2, 0.01**2],
        [1.0, math.nan, math.inf],
        [0.0, 1.0, 0.0],
        [math.nan, math.nan],
        [3.0, 1e-9, 7.5],
        [],
    ],
)
def test_weight_list_equals_the_array_form(variances):
    got = inverse_variance_weight_list(variances)
    assert all(type(w) is float for w in got)
    # the (1, M) batch takes the whole-array branch, an independent implementation
    want = inverse_variance_weights(np.array([variances]).reshape(1, -1))[0].tolist()
    assert got == want


def test_weight_list_rejects_negative_variances():
    with pytest.raises(ValueError, match="variances must be >= 0"):
        inverse_variance_weight_list([0.0, -1.0])


def test_residual_tracker_follows_its_ema_formula():
    lam, floor = 0.2, [0.01, 0.02, 0.0]
    tracker = ResidualVariance([0.01, 0.02, 0.5], smoothing=lam, floor=floor)
    want = [0.01, 0.02, 0.5]
    rng = np.random.default_rng(4)
    for _ in range(50):
        r = rng.random(3).tolist()
        seen = (rng.random(3) < 0.7).tolist()
        got = tracker.update(r, seen)
        want = [
            max((1.0 - lam) * v + lam * x, f) if o else v
            for v, x, f, o in zip(want, r, floor, seen, strict=True)
        ]
        assert got == want
    r = [0.3, 0.1, 0.2]
    got = tracker.update(r)  # all observed
    want = [max((1.0 - lam) * v + lam * x, f) for v, x, f in zip(want, r, floor, strict=True)]
    assert got == want and tracker.values == want
    got.append(1.0)  # the returned list is a copy
    assert len(tracker.values) == 3
    with pytest.raises(ValueError, match="expected 3 residuals"):
        tracker.update([0.1, 0.2])


def test_imu_model_step_variance_formula():
    params, dt = ImuParams(), 0.2
    imu = Imu(params, dt)
    for t, move in ((0, 1.0), (1, 0.0), (40, 1.0), (128, math.sqrt(2.0))):
        accel = (params.accel_noise_m_s2 * dt * dt / 2.0) ** 2
        yaw = max(t, 1) * (params.gyro_noise_rad_s * dt) ** 2
        assert imu.model_step_variance(t, move) == accel + yaw * move * move


def test_patch_into_float32_block_equals_float64_patch_rounded():
    world = World()
    suite = SensorSuite(world.occupancy, world.cell_size_m, world.step_s)
    fused = OccupancyFusion(world.shape, suite.window).fused
    fused.log_odds_flat[:] = np.random.default_rng(5).normal(0.0, 3.0, fused.log_odds_flat.shape)
    obs = np.full(300, -7.0, dtype=np.float32)
    for cell in ((0, 0, 0), (16, 16, 2), (31, 31, world.shape[2] - 1)):
        want = fused.patch(cell, (4, 4, 1))
        block = obs[10 : 10 + want.size]
        assert fused.patch(cell, (4, 4, 1), block) is block
        np.testing.assert_array_equal(block, want.astype(np.float32))
        assert np.all(obs[:10] == -7.0) and np.all(obs[10 + want.size :] == -7.0)
        assert np.any(want == 1.0) == any(c in (0, 31) for c in cell[:2])  # walls outside
