"""DAC, TIA and ADC: codes, clipping, saturation counts, published defaults."""

import numpy as np
import pytest

from accel.peripherals import (
    ADCConfig,
    DACConfig,
    TIAConfig,
    adc_convert,
    dac_convert,
    tia_convert,
)


def test_isaac_adc_defaults():
    adc = ADCConfig()
    assert adc.adc_bits == 8
    assert adc.energy_per_conversion_j == pytest.approx(1.67e-12, rel=3e-3)
    assert adc.time_per_conversion_s == pytest.approx(0.83e-9, rel=5e-3)
    # Walden scaling: two bits more cost four times the energy.
    assert ADCConfig(adc_bits=10).energy_per_conversion_j == pytest.approx(
        4 * adc.energy_per_conversion_j
    )


def test_read_voltage_below_threshold():
    from accel.device import DeviceParams

    assert DACConfig().dac_v_max < DeviceParams().v_th_v


def test_bipolar_dac_codes():
    dac = DACConfig(dac_bits=2, dac_v_max=0.2)  # codes -1, 0, +1
    v = dac_convert(np.array([-1.0, -0.4, -0.2, 0.0, 0.3, 0.6, 2.0]), dac)
    np.testing.assert_allclose(v, [-0.2, -0.0, 0.0, 0.0, 0.0, 0.2, 0.2])


def test_dac_resolution_error_bound():
    dac = DACConfig(dac_bits=8)
    x = np.linspace(-1, 1, 10001)
    err = np.abs(dac_convert(x, dac) / dac.dac_v_max - x)
    assert err.max() <= 0.5 / 127 + 1e-12
    assert err.max() > 0.4 / 127
    assert np.array_equal(dac_convert(x, DACConfig(dac_bits=None)), x * dac.dac_v_max)


def test_two_phase_dac_uses_unsigned_codes():
    dac = DACConfig(dac_bits=3, dac_signed="two_phase")
    assert dac.codes == 7
    assert DACConfig(dac_bits=3).codes == 3


def test_tia_saturates_and_counts():
    tia = TIAConfig(tia_v_swing=1.0)
    out = tia_convert(np.array([[1e-4, -3e-4, 5e-5]]), 5e3, tia)
    np.testing.assert_allclose(out.value, [[0.5, -1.0, 0.25]])
    assert out.saturated == 1


def test_adc_clips_counts_and_quantises():
    adc = ADCConfig(adc_bits=4)  # 7 codes per sign
    v_fs = np.array([1.0, 0.5])
    v = np.array([[0.3, 0.7], [-1.5, -0.2], [0.99, 0.5]])
    out = adc_convert(v, v_fs, adc)
    assert out.saturated == 2  # -1.5 on column 0 and 0.7 on column 1
    assert np.all(np.abs(out.value) <= v_fs)
    np.testing.assert_allclose(out.value[1, 0], -1.0)
    np.testing.assert_allclose(out.value[0, 1], 0.5)
    step = v_fs / 7
    assert np.all(np.abs(out.value - np.clip(v, -v_fs, v_fs)) <= step / 2 + 1e-12)
    codes = out.value / step
    np.testing.assert_allclose(codes, np.round(codes), atol=1e-9)


def test_adc_sharing_serialises_conversions():
    assert ADCConfig(adc_cols_per_adc=128).serial_conversions(128, 128) == 128
    assert ADCConfig(adc_cols_per_adc=16).serial_conversions(128, 128) == 16
    assert ADCConfig(adc_cols_per_adc=16).serial_conversions(128, 20) == 3
    assert ADCConfig(adc_cols_per_adc=1).serial_conversions(128, 128) == 1


@pytest.mark.parametrize(
    "cls, kwargs, field",
    [
        (DACConfig, {"dac_bits": 0}, "dac_bits"),
        (DACConfig, {"dac_v_max": -0.1}, "dac_v_max"),
        (DACConfig, {"dac_signed": "x"}, "dac_signed"),
        (TIAConfig, {"tia_v_swing": 0.0}, "tia_v_swing"),
        (ADCConfig, {"adc_bits": 40}, "adc_bits"),
        (ADCConfig, {"adc_range": "auto"}, "adc_range"),
        (ADCConfig, {"adc_range_fraction": 1.5}, "adc_range_fraction"),
        (ADCConfig, {"adc_cols_per_adc": 0}, "adc_cols_per_adc"),
    ],
)
def test_bad_config_names_the_field(cls, kwargs, field):
    with pytest.raises(ValueError, match=field):
        cls(**kwargs)
