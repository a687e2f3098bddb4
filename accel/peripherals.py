"""Peripheral circuits of a crossbar tile: DAC → (array) → TIA → ADC.

Each circuit is a frozen configuration (fields prefixed by the signal-path stage: ``dac_``,
``tia_``, ``adc_``) and a small converter that works on whole batches at once and returns its
outputs with the counters the ledger needs (conversions, saturations). Energies and times per
operation are properties of the configurations; :class:`accel.crossbar.AnalogTile` charges
them, so no converter can forget to.

Signal chain of one column (all vectorised over samples and columns):

1. **DAC** — a digital input x̂ ∈ [−1, 1] (already divided by the layer's input scale)
   becomes a word-line voltage v = code/n·``dac_v_max``. Signed inputs use one of two
   documented schemes (``dac_signed``):

   * ``"bipolar"`` (default): a signed DAC drives ±v directly; n = 2^(b−1) − 1 codes per
     sign (mid-tread, zero exact).
   * ``"two_phase"``: an unsigned DAC (n = 2^b − 1 codes) reads the array twice, first with
     the positive parts x̂⁺ = max(x̂, 0), then with the negative parts x̂⁻ = max(−x̂, 0); the
     digital unit subtracts the two results. The second phase is read only for the samples
     with a negative input on the tile's rows; the first is read for every sample (also
     one whose positive parts are all zero, as a controller without a zero detector would).

2. **Array** — I_j = Σ_i v_i·(G⁺_ij − G⁻_ij) (see :mod:`accel.crossbar`): each column pair's
   two currents are subtracted in the analog domain (a current mirror), so one TIA and one
   ADC channel serve a pair.

3. **TIA** — V_out = I·R_f (the physical amplifier inverts; the sign is restored digitally),
   clipped to ±``tia_v_swing``; clipped samples are counted.

4. **ADC** — a signed mid-tread quantiser with n = 2^(b−1) − 1 codes per sign over a full
   scale ±V_fs, either fixed or calibrated per column from the programmed weights;
   inputs beyond ±V_fs clip and are counted. ``adc_cols_per_adc`` columns share one ADC
   through a multiplexer, which serialises their conversions.

References
----------
.. [1] A. Shafiee et al., "ISAAC: A convolutional neural network accelerator with in-situ
       analog arithmetic in crossbars", ISCA 2016, Table 6 (8-bit 1.2 GS/s SAR ADC, 2 mW,
       one per 128×128 crossbar; 1-bit DACs, 4 mW for 8×128 of them; 100 ns read cycle).
.. [2] L. Kull et al., "A 3.1 mW 8b 1.2 GS/s single-channel asynchronous SAR ADC with
       alternate comparators for enhanced speed in 32 nm digital SOI CMOS", ISSCC 2013 (the
       ADC ISAAC adopts).
.. [3] R. H. Walden, "Analog-to-digital converter survey and analysis", IEEE JSAC 17(4),
       1999 (energy per conversion ∝ 2^bits at a constant figure of merit).
.. [4] P.-Y. Chen, X. Peng and S. Yu, "NeuroSim: A circuit-level macro model for
       benchmarking neuro-inspired architectures in online learning", IEEE TCAD 37(12), 2018
       (read pulse width 10 ns in its default configuration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: DAC schemes for signed inputs (see the module docstring).
DAC_SIGNED_SCHEMES = ("bipolar", "two_phase")
#: ADC full-scale strategies.
ADC_RANGES = ("calibrated", "fixed")

# ISAAC [1]: 8×128 one-bit DACs draw 4 mW together and convert once per 100 ns read cycle:
# 4e-3 W / 1024 · 100e-9 s = 0.39 pJ per one-bit conversion.
_ISAAC_DAC_1BIT_J = 4e-3 / 1024 * 100e-9
# ISAAC [1] / Kull [2]: 2 mW at 1.2 GS/s → 1.67 pJ and 0.83 ns per 8-bit conversion.
_ISAAC_ADC_8BIT_J = 2e-3 / 1.2e9
_ISAAC_ADC_8BIT_S = 1.0 / 1.2e9


def _check_bits(name: str, bits: int | None, low: int = 1, high: int = 24) -> None:
    if bits is not None and (int(bits) != bits or not low <= bits <= high):
        raise ValueError(f"{name} must be an integer in [{low}, {high}] or None, got {bits}")


def _check_nonnegative(name: str, value: float | None, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if value is None or not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value}")


def _check_positive(name: str, value: float | None, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if value is None or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0, got {value}")


# ----------------------------------------------------------------------------------------------
# DAC


@dataclass(frozen=True)
class DACConfig:
    """Word-line digital-to-analog converters, one per row.

    Attributes
    ----------
    dac_bits : int or None
        Resolution b [bit], 1..24; ``None`` for an ideal (unquantised) DAC. Default 8.
    dac_v_max : float
        Full-scale read voltage |v| ≤ v_max [V]. Default 0.2 V: a read must stay below the
        device's threshold v_th = 0.5 V (Table 5) so that it cannot move the state (the
        paper's read-disturb guard). NeuroSim's default read voltage is 0.5 V [4], which for
        this device would sit exactly on the threshold; 0.4·v_th leaves margin for a
        device-to-device spread of v_th and for supply noise, and equals the verify-read
        voltage of :class:`accel.programming.WriteVerifyConfig`.
    dac_signed : str
        ``"bipolar"`` (a signed DAC) or ``"two_phase"`` (two reads of non-negative parts).
    dac_energy_j : float or None
        Energy per conversion [J]; ``None`` derives b × 0.39 pJ: ISAAC's one-bit DAC energy
        [1] per bit of resolution, i.e. what the b one-bit conversions of ISAAC's bit-serial
        input scheme cost for one b-bit input.
    dac_time_s : float
        Settling time per conversion [s]. Default 1 ns: one cycle of a 1 GHz digital clock
        (the DAC latches its code on a clock edge; ISAAC's DACs settle well inside its
        100 ns read cycle [1]). An assumption; set your design's figure.
    """

    dac_bits: int | None = 8
    dac_v_max: float = 0.2
    dac_signed: str = "bipolar"
    dac_energy_j: float | None = None
    dac_time_s: float = 1e-9

    def __post_init__(self) -> None:
        _check_bits("dac_bits", self.dac_bits)
        _check_positive("dac_v_max", self.dac_v_max)
        if self.dac_signed not in DAC_SIGNED_SCHEMES:
            raise ValueError(
                f"dac_signed must be one of {DAC_SIGNED_SCHEMES}, got {self.dac_signed!r}"
            )
        _check_nonnegative("dac_energy_j", self.dac_energy_j, allow_none=True)
        _check_nonnegative("dac_time_s", self.dac_time_s)

    @property
    def energy_per_conversion_j(self) -> float:
        """Energy of one conversion [J]."""
        if self.dac_energy_j is not None:
            return self.dac_energy_j
        return (self.dac_bits or 8) * _ISAAC_DAC_1BIT_J

    @property
    def codes(self) -> int | None:
        """Codes per sign n (the largest code magnitude), ``None`` when ideal."""
        if self.dac_bits is None:
            return None
        if self.dac_signed == "bipolar":
            return max(2 ** (self.dac_bits - 1) - 1, 1)
        return 2**self.dac_bits - 1


def dac_convert(x_norm: FloatArray, config: DACConfig) -> FloatArray:
    """Word-line voltages [V] for normalised inputs ``x_norm`` ∈ [−1, 1], any shape.

    Inputs outside [−1, 1] are clipped (the caller scales them into range). For the two-phase
    scheme pass each phase's non-negative part. The result has ``x_norm``'s float dtype.
    """
    v = np.clip(x_norm, -1.0, 1.0)
    n = config.codes
    if n is None:
        v *= config.dac_v_max
    else:
        v *= n
        np.round(v, out=v)
        v *= config.dac_v_max / n
    return v


# ----------------------------------------------------------------------------------------------
# TIA


@dataclass(frozen=True)
class TIAConfig:
    """Transimpedance amplifiers, one per column pair.

    Attributes
    ----------
    tia_r_f_ohm : float or None
        Feedback resistance R_f [Ω]; ``None`` (default) sizes it per tile so that the
        largest current the tile can produce, rows·v_max·(G_max − G_min), just reaches the
        output swing — the TIA never saturates in a tile whose size it was designed for.
    tia_v_swing : float
        Output swing: |V_out| ≤ tia_v_swing [V]. Default 1 V, the rail-to-rail limit of an
        amplifier on a 1 V-class CMOS supply (an assumption; set your design's figure).
    tia_time_s : float
        Settling time after the read pulse [s]. Default 0: the amplifier settles within the
        10 ns read pulse (which NeuroSim [4] sizes for exactly that), so it adds no latency
        of its own; set a value for a slower amplifier.
    tia_power_w : float
        Static power per amplifier while the array is read [W]. Default 0.1 mW: a one-stage
        OTA biased at 100 µA from a 1 V supply, the bias needed for a gain-bandwidth of the
        order of 1 GHz into a few pF (an assumption; set your design's figure).
    """

    tia_r_f_ohm: float | None = None
    tia_v_swing: float = 1.0
    tia_time_s: float = 0.0
    tia_power_w: float = 1e-4

    def __post_init__(self) -> None:
        _check_positive("tia_r_f_ohm", self.tia_r_f_ohm, allow_none=True)
        _check_positive("tia_v_swing", self.tia_v_swing)
        _check_nonnegative("tia_time_s", self.tia_time_s)
        _check_nonnegative("tia_power_w", self.tia_power_w)


class Converted(NamedTuple):
    """Output of a converter and how many of its samples were clipped."""

    value: FloatArray
    saturated: Any


def tia_convert(current_a: FloatArray, r_f_ohm: float, config: TIAConfig) -> Converted:
    """TIA output voltages [V] = I·R_f clipped to ±``tia_v_swing``; count of clipped samples."""
    v = current_a * r_f_ohm
    swing = config.tia_v_swing
    saturated = int(np.count_nonzero(np.abs(v) > swing))
    return Converted(np.clip(v, -swing, swing), saturated)


# ----------------------------------------------------------------------------------------------
# ADC


@dataclass(frozen=True)
class ADCConfig:
    """Column analog-to-digital converters (SAR), shared through multiplexers.

    Attributes
    ----------
    adc_bits : int or None
        Resolution b [bit], 1..24; ``None`` for an ideal ADC. Default 8 (ISAAC [1]).
    adc_range : str
        ``"calibrated"`` (default): each column's full scale is set from its programmed
        weights to the largest |V_out| its inputs can produce,
        R_f·v_max·Σ_i |G⁺_ij − G⁻_ij|, times ``adc_range_fraction``, and at most the TIA
        swing; ``"fixed"``: full scale ±``adc_v_fs`` for every column.
    adc_range_fraction : float
        Fraction (0, 1] of the calibrated worst case used as full scale [-]. Default 1: no
        input can saturate; smaller values trade clipping (counted) for resolution.
    adc_v_fs : float or None
        Fixed full scale [V]; ``None`` uses the TIA swing.
    adc_energy_j : float or None
        Energy per conversion [J]; ``None`` derives 1.67 pJ·2^(b−8): ISAAC's 8-bit ADC
        (2 mW at 1.2 GS/s [1], [2]) scaled at a constant Walden figure of merit [3].
    adc_time_s : float or None
        Time per conversion [s]; ``None`` derives 0.83 ns·b/8: the same ADC (1/1.2 GS/s)
        with the SAR's one cycle per bit.
    adc_cols_per_adc : int
        Columns multiplexed onto one ADC [-], >= 1. Default 128: ISAAC shares one ADC per
        128-column crossbar [1]. A tile of C columns has ceil(C/adc_cols_per_adc) ADCs,
        which convert in parallel; each converts its columns one after another.
    """

    adc_bits: int | None = 8
    adc_range: str = "calibrated"
    adc_range_fraction: float = 1.0
    adc_v_fs: float | None = None
    adc_energy_j: float | None = None
    adc_time_s: float | None = None
    adc_cols_per_adc: int = 128

    def __post_init__(self) -> None:
        _check_bits("adc_bits", self.adc_bits)
        if self.adc_range not in ADC_RANGES:
            raise ValueError(f"adc_range must be one of {ADC_RANGES}, got {self.adc_range!r}")
        if not (math.isfinite(self.adc_range_fraction) and 0 < self.adc_range_fraction <= 1):
            raise ValueError(f"adc_range_fraction must be in (0, 1], got {self.adc_range_fraction}")
        _check_positive("adc_v_fs", self.adc_v_fs, allow_none=True)
        _check_nonnegative("adc_energy_j", self.adc_energy_j, allow_none=True)
        _check_nonnegative("adc_time_s", self.adc_time_s, allow_none=True)
        if int(self.adc_cols_per_adc) != self.adc_cols_per_adc or self.adc_cols_per_adc < 1:
            raise ValueError(
                f"adc_cols_per_adc must be an integer >= 1, got {self.adc_cols_per_adc}"
            )

    @property
    def energy_per_conversion_j(self) -> float:
        """Energy of one conversion [J]."""
        if self.adc_energy_j is not None:
            return self.adc_energy_j
        return _ISAAC_ADC_8BIT_J * 2.0 ** ((self.adc_bits or 8) - 8)

    @property
    def time_per_conversion_s(self) -> float:
        """Time of one conversion [s]."""
        if self.adc_time_s is not None:
            return self.adc_time_s
        return _ISAAC_ADC_8BIT_S * (self.adc_bits or 8) / 8

    @property
    def codes(self) -> int | None:
        """Codes per sign n = 2^(b−1) − 1 (at least 1), ``None`` when ideal."""
        if self.adc_bits is None:
            return None
        return max(2 ** (self.adc_bits - 1) - 1, 1)

    def serial_conversions(self, tile_cols: int, used_cols: int) -> int:
        """Conversions each ADC performs one after another for one read [-].

        The multiplexers are wired interleaved — column j to ADC j mod n_adc — so the
        ``used_cols`` columns a tile's first columns hold are spread over all its ADCs:
        ceil(used_cols/n_adc). (With adjacent columns sharing an ADC, as in NeuroSim's column
        mux, a partly used tile would take up to ``adc_cols_per_adc`` conversions.)
        """
        n_adc = math.ceil(tile_cols / self.adc_cols_per_adc)
        return math.ceil(used_cols / n_adc)


def adc_convert(v: FloatArray, v_fs: FloatArray, config: ADCConfig) -> Converted:
    """Quantise voltages ``v`` [V] to the ADC's codes over ±``v_fs`` (per column, broadcast).

    Returns the reconstructed voltage code·v_fs/n [V] and the number of samples beyond ±v_fs
    (clipped). An ideal ADC (``adc_bits=None``) still clips at its full scale.
    """
    saturated = int(np.count_nonzero(np.abs(v) > v_fs))
    clipped = np.clip(v, -v_fs, v_fs)
    n = config.codes
    if n is None:
        return Converted(clipped, saturated)
    safe_fs = np.where(v_fs > 0, v_fs, 1.0)
    return Converted(np.round(clipped / safe_fs * n) * (safe_fs / n), saturated)
