"""The HP memristor model against closed forms, fingerprints and conservation."""

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import quad, simpson

from accel.analysis import lobe_areas
from accel.device import DeviceArray, DeviceParams, Variation, integrate, read, state_rate
from accel.waveforms import PulseTrain, Sine
from accel.windows import WINDOWS, get_window

TABLE5 = DeviceParams()


def flux_invariant(params: DeviceParams, x):
    """Roff·x − (Roff − Ron)·x²/2, which grows by k·∫v dt (no window, voltage source)."""
    return params.r_off_ohm * x - (params.r_off_ohm - params.r_on_ohm) * x**2 / 2


def x_from_flux(params: DeviceParams, x0: float, flux):
    """Invert the invariant: the root in [0, 1] of (Roff−Ron)/2·x² − Roff·x + c = 0."""
    c = flux_invariant(params, x0) + params.k_drift * flux
    a = (params.r_off_ohm - params.r_on_ohm) / 2
    return (params.r_off_ohm - np.sqrt(params.r_off_ohm**2 - 4 * a * c)) / (2 * a)


def test_table5_defaults():
    assert TABLE5.r_on_ohm == 1e4 and TABLE5.r_off_ohm == 1e6
    assert TABLE5.x0 == 0.1 and TABLE5.mu_v_m2_per_vs == 1e-14 and TABLE5.d_m == 10e-9
    assert TABLE5.v_th_v == 0.5 and TABLE5.p == 5 and TABLE5.window == "joglekar"
    assert TABLE5.k_drift == pytest.approx(1e6)


@pytest.mark.parametrize("amplitude", [0.8, 1.5])
def test_closed_form_without_window_or_threshold(amplitude):
    params = DeviceParams(window="none", v_th_v=0.0)
    devices = DeviceArray.nominal(params, 1)
    f = 6.0
    t = np.linspace(0.0, 2 / f, 801)
    result = integrate(devices, Sine(amplitude, f), (0.0, t[-1]), t_eval=t)
    omega = 2 * np.pi * f
    flux = amplitude * (1 - np.cos(omega * t)) / omega
    expected_x = x_from_flux(params, params.x0, flux)
    np.testing.assert_allclose(result.x[0], expected_x, rtol=1e-7, atol=1e-9)
    v = amplitude * np.sin(omega * t)
    expected_i = v / (params.r_off_ohm - (params.r_off_ohm - params.r_on_ohm) * expected_x)
    np.testing.assert_allclose(result.i[0], expected_i, rtol=1e-6, atol=1e-15)


def test_closed_form_with_threshold_counts_only_flux_above_threshold():
    params = DeviceParams(window="none", v_th_v=0.5)
    devices = DeviceArray.nominal(params, 1)
    f, amplitude = 6.0, 1.2
    t = np.linspace(0.0, 1.5 / f, 301)
    result = integrate(devices, Sine(amplitude, f), (0.0, t[-1]), t_eval=t)

    def gated(s):
        v = amplitude * np.sin(2 * np.pi * f * s)
        return v if abs(v) > params.v_th_v else 0.0

    crossings = Sine(amplitude, f).breakpoints(0.0, t[-1], params.v_th_v)
    flux = np.array(
        [quad(gated, 0.0, s, points=crossings[crossings < s], limit=200)[0] if s else 0 for s in t]
    )
    np.testing.assert_allclose(result.x[0], x_from_flux(params, params.x0, flux), rtol=1e-7)


def test_closed_form_for_pulse_train_per_device_levels():
    params = DeviceParams(window="none", v_th_v=0.5)
    devices = DeviceArray.nominal(params, 3)
    levels = np.array([[1.0, 0.0, -0.7], [0.4, 0.0, 0.45], [2.0, 0.0, 2.0]])
    train = PulseTrain([0.0, 0.02, 0.03, 0.05], levels)
    result = integrate(devices, train, (0.0, 0.05), t_eval=[0.05])
    above = np.where(np.abs(levels) > 0.5, levels, 0.0)
    flux = above @ np.array([0.02, 0.01, 0.02])
    np.testing.assert_allclose(result.x[:, -1], x_from_flux(params, params.x0, flux), rtol=1e-8)
    assert result.x[1, -1] == params.x0  # the sub-threshold device did not move at all


def test_short_pulse_between_long_idle_stretches_is_never_missed():
    devices = DeviceArray.nominal(DeviceParams(window="none", v_th_v=0.0), 1)
    train = PulseTrain([0.0, 10.0, 10.0 + 1e-6, 20.0], [0.0, 1.0, 0.0])
    result = integrate(devices, train, (0.0, 20.0))
    expected = x_from_flux(DeviceParams(window="none"), 0.1, 1e-6)
    assert result.x[0, -1] == pytest.approx(expected, rel=1e-12)
    assert result.x[0, -1] > 0.1


def test_sub_threshold_drive_leaves_state_unchanged_bit_for_bit():
    devices = DeviceArray.sample(TABLE5, 50, Variation(x0_d2d=0.5), np.random.default_rng(3))
    result = integrate(devices, Sine(0.5, 6.0), (0.0, 1.0))
    assert np.array_equal(result.x, np.repeat(devices.x0[:, None], result.t.size, axis=1))
    assert np.all(result.energy_j[:, -1] > 0)


@pytest.mark.parametrize("window", sorted(WINDOWS))
def test_above_threshold_state_moves_with_the_sign_of_v(window):
    devices = DeviceArray.nominal(DeviceParams(window=window, x0=0.4), 2)
    train = PulseTrain([0.0, 0.01], np.array([[1.0], [-1.0]]))
    x_end = integrate(devices, train, (0.0, 0.01)).x[:, -1]
    assert x_end[0] > 0.4 > x_end[1]


def test_state_rate_is_exactly_zero_at_and_below_threshold():
    devices = DeviceArray.nominal(TABLE5, 4)
    rate = state_rate(devices, np.full(4, 0.3), np.array([0.5, -0.5, 0.2, 0.0]))
    assert np.array_equal(rate, np.zeros(4))


def test_no_window_stops_at_the_bounds_without_overshoot():
    devices = DeviceArray.nominal(DeviceParams(window="none", x0=0.5), 2)
    train = PulseTrain([0.0, 2.0], np.array([[5.0], [-5.0]]))
    result = integrate(devices, train, (0.0, 2.0))
    assert result.x.min() >= 0.0 and result.x.max() <= 1.0
    assert result.x[0, -1] == 1.0 and result.x[1, -1] == 0.0


@pytest.mark.parametrize(
    ("window", "i", "expected"),
    [
        ("none", 1.0, [1.0, 1.0, 1.0]),
        ("joglekar", 1.0, [0.0, 1.0, 0.0]),
        ("biolek", 1.0, [1.0, 1.0 - 0.5**10, 0.0]),
        ("biolek", -1.0, [0.0, 1.0 - 0.5**10, 1.0]),
        ("prodromakis", 1.0, [0.0, 1.0 - 0.75**5, 0.0]),
    ],
)
def test_windows_at_zero_half_one(window, i, expected):
    x = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(get_window(window)(x, np.full(3, i), 5.0, 1.0), expected, atol=1e-15)


@pytest.mark.parametrize("window", ["joglekar", "biolek", "prodromakis"])
def test_windows_tend_to_rectangular_for_large_p(window):
    x = np.linspace(0.05, 0.95, 19)
    f = get_window(window)(x, np.ones_like(x), 400.0, 1.0)
    # Prodromakis' window has its ceiling at j·(1 − 0.75^p) → j.
    np.testing.assert_allclose(f, 1.0, atol=2e-3 if window != "biolek" else 1e-9)


@pytest.mark.parametrize("window", sorted(WINDOWS))
def test_windows_bounded_in_unit_interval(window):
    x = np.linspace(0.0, 1.0, 101)
    for i in (1.0, -1.0):
        f = get_window(window)(x, np.full_like(x, i), 2.5, 1.0)
        assert np.all((f >= 0) & (f <= 1))


def test_energy_state_equals_independent_quadrature_of_v_times_i():
    devices = DeviceArray.sample(TABLE5, 8, Variation(r_on_d2d=0.1), np.random.default_rng(1))
    t = np.linspace(0.0, 2 / 6.0, 4001)
    result = integrate(devices, Sine(np.linspace(0.6, 1.5, 8), 6.0), (0.0, t[-1]), t_eval=t)
    quadrature = simpson(result.v * result.i, x=t, axis=1)
    np.testing.assert_allclose(result.energy_j[:, -1], quadrature, rtol=1e-6)


def test_pinched_hysteresis_fingerprints():
    devices = DeviceArray.nominal(TABLE5, 1)
    areas = []
    for frequency in (1.0, 6.0, 36.0, 600.0):
        t = np.linspace(0.0, 1 / frequency, 4001)
        result = integrate(devices, Sine(1.0, frequency), (0.0, t[-1]), t_eval=t)
        v, i = result.v[0], result.i[0]
        zero_v = np.isclose(np.sin(2 * np.pi * frequency * t), 0.0, atol=1e-12)
        assert np.all(np.abs(i[zero_v]) < 1e-18)  # pinched: v = 0 ⇒ i = 0
        areas.append(sum(abs(a) for a in lobe_areas(v, i)))
    assert areas[0] > 0
    assert all(a > b for a, b in itertools.pairwise(areas))  # falls with frequency
    assert areas[-1] < 1e-3 * areas[0]  # tends to a single-valued curve


def test_read_below_threshold_is_closed_form_and_non_destructive():
    devices = DeviceArray.nominal(TABLE5, 3)
    x = np.array([0.1, 0.5, 0.9])
    result = read(devices, x, 0.3, 1e-8)
    resistance = 1e4 * x + 1e6 * (1 - x)
    np.testing.assert_allclose(result.i_a, 0.3 / resistance, rtol=1e-15)
    np.testing.assert_allclose(result.energy_j, 0.09 / resistance * 1e-8, rtol=1e-15)
    assert np.array_equal(result.x, x)


def test_read_above_threshold_disturbs():
    devices = DeviceArray.nominal(TABLE5, 1)
    result = read(devices, [0.3], 0.8, 1e-3)
    assert result.x[0] > 0.3


def test_variation_is_seeded_and_has_the_requested_spread():
    variation = Variation(r_on_d2d=0.1, r_off_d2d=0.2, x0_d2d=0.05, v_th_d2d=0.1)
    a = DeviceArray.sample(TABLE5, 20000, variation, np.random.default_rng(7))
    b = DeviceArray.sample(TABLE5, 20000, variation, np.random.default_rng(7))
    assert np.array_equal(a.r_on_ohm, b.r_on_ohm) and np.array_equal(a.v_th_v, b.v_th_v)
    assert np.std(np.log(a.r_on_ohm)) == pytest.approx(0.1, rel=0.03)
    assert np.std(np.log(a.r_off_ohm)) == pytest.approx(0.2, rel=0.03)
    assert np.std(a.x0) == pytest.approx(0.005, rel=0.05)


@given(st.floats(min_value=0.0, max_value=1.0))
def test_conductance_and_state_round_trip(x):
    devices = DeviceArray.nominal(TABLE5, 1)
    assert devices.x_for_conductance(devices.conductance([x]))[0] == pytest.approx(x, abs=1e-9)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"r_on_ohm": 1e6, "r_off_ohm": 1e4}, "r_on_ohm"),
        ({"p": 0.5}, "p"),
        ({"x0": 1.5}, "x0"),
        ({"x0": float("nan")}, "x0"),
        ({"d_m": -1e-9}, "d_m"),
        ({"window": "square"}, "window"),
        ({"v_th_v": -0.1}, "v_th_v"),
    ],
)
def test_bad_parameters_raise_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        DeviceParams(**changes)


def test_nan_in_waveform_raises():
    with pytest.raises(ValueError, match="levels_v"):
        PulseTrain([0.0, 1.0], [float("nan")])
    with pytest.raises(ValueError, match="amplitude_v"):
        Sine(float("nan"), 1.0)
    with pytest.raises(ValueError, match="width_s"):
        PulseTrain.rectangular(1.0, -1e-3, 0.0, 3)


@pytest.mark.parametrize("with_t_eval", [False, True])
def test_a_failed_solve_reports_status_instead_of_raising(with_t_eval):
    # a 1e-20 Hz sine over 1e20 s: the solver's step falls below the spacing of floats
    devices = DeviceArray.nominal(DeviceParams(), 1)
    t_end = 1e20
    t_eval = np.linspace(0.0, t_end, 5) if with_t_eval else None
    result = integrate(devices, Sine(1.0, 1.0 / t_end), (0.0, t_end), t_eval=t_eval)
    assert result.status == -1 and not result.success
    assert "segment" in result.message
    assert np.all((result.x >= 0.0) & (result.x <= 1.0))
