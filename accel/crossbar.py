"""Crossbar tiles of differential pairs: programming, reads (MVM) and their non-idealities.

Layering (after IBM aihwkit): frozen configurations (:class:`CrossbarConfig` composed into
:class:`TileConfig` with the peripherals of :mod:`accel.peripherals`), tiles that simulate
(:class:`AnalogTile`, one crossbar of at most R×C pairs; :class:`TiledCrossbar`, a whole weight
matrix split over as many tiles as it needs), and a thin network layer on top
(:mod:`accel.network`).

A tile stores an R×C block of a layer's weights as conductance pairs and computes, for word-line
voltages v (one row per input), the column currents of the paper's step 4::

    I_j = Σ_i v_i·(G⁺_ij − G⁻_ij)

Physically the pair is two adjacent bit lines, so the array is R×2C devices; the two currents
of a pair are subtracted before one TIA and ADC channel (see :mod:`accel.peripherals`).

Non-idealities — each off by default, each switchable, all drawn from the generator passed in:

* **Device-to-device variation**, through programming: devices get their own Ron, Roff, v_th
  (``variation``, :class:`accel.device.Variation`), so each reaches only its own
  [1/Roff_k, 1/Ron_k]; ``programming="ideal"`` sets each device to its (clipped) target times
  (1 + ``g_sigma_d2d``·z), ``programming="write_verify"`` programs it with
  :func:`accel.programming.write_verify` (pulses, verify reads, cycle-to-cycle noise
  ``mu_v_c2c``; its energy and time go to the ledger's ``programming`` component).
* **Conductance quantisation**: ``MappingConfig.levels`` programmable levels.
* **Stuck-at faults**: each device independently stuck at 1/Ron (``stuck_on_rate``) or at 1/Roff
  (``stuck_off_rate``), whatever it was programmed to.
* **Read noise**, two models (:mod:`accel.readpath`): ``exact``, every cell's conductance
  fluctuating per read by a relative σ = ``read_sigma_c2c``, independently — the column
  current's noise is then exactly Gaussian with variance σ²·Σ_i v_i²·(G⁺_ij² + G⁻_ij²), so it
  is drawn per output (one extra matrix product) instead of per cell, the same distribution
  at a fraction of the cost; and ``output``, a Gaussian of constant σ per output
  (``out_noise``, aihwkit's model). The normals come from a ``torch.Generator`` seeded from a
  child of the tile's ``rng`` (:func:`accel.readpath.noise_generator`), so programming draws
  do not depend on it.
* **Line resistance / IR drop** (``r_line_ohm`` per wire segment): the tile's resistive network
  is solved exactly (:func:`accel.irdrop.solve_ir_drop`) or, for small drops only, to first
  order (:func:`accel.irdrop.approx_ir_drop`). Both give a linear map from v to I, computed
  once per programming state, so a read stays one matrix product.
* **Read disturb**: when |v| exceeds a device's threshold v_th a read moves its state by
  dx = state_rate(x, v)·t_read (:func:`accel.device.state_rate`, one Euler step over the
  read: within 1e-5 relative of :func:`accel.device.read`'s integration, as tested); a
  batch's reads are summed from the state at the batch's start (each moves x by ~1e-8 for
  Table 5's device, so not updating between them errs by ~1e-16).

Every public read (:meth:`AnalogTile.read`, :meth:`TiledCrossbar.matvec`) charges the ledger
itself — dac, array, tia, adc and digital energy, critical-path time, event counters — so no
caller can forget to, from counts computed once per layer. The read itself is
:class:`accel.readpath.ReadPath`, on torch tensors: one batched product over the stack of a
layer's tiles for the whole batch and both phases (plus one for the read-noise variance), in
converter codes, in tensors reused between calls of the same batch size (a tile or layer is
therefore not safe to call from several threads at once).

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> w = rng.uniform(-1, 1, (4, 6))
>>> layer = TiledCrossbar(w, None, TileConfig.ideal(), rng=rng)
>>> x = rng.uniform(-1, 1, (3, 6))
>>> bool(np.allclose(layer.matvec(x), x @ w.T))
True
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from accel.device import DeviceArray, DeviceParams, Variation, state_rate
from accel.digital import DigitalConfig
from accel.irdrop import IR_DROP_SOLVERS
from accel.ledger import COMPONENTS, Ledger
from accel.mapping import MappingConfig, map_weights
from accel.peripherals import ADCConfig, DACConfig, TIAConfig
from accel.programming import WriteVerifyConfig, write_verify
from accel.readpath import (
    TORCH_DTYPES,
    Conversion,
    Read,
    ReadPath,
    TileBlock,
    code_current_a,
    count_clipped,
    noise_generator,
)

FloatArray = NDArray[np.float64]

#: Programming strategies.
PROGRAMMING_METHODS = ("ideal", "write_verify")
#: How inputs are scaled into the DAC's range.
INPUT_SCALINGS = ("abs_max", "none")
#: Floating-point types of the read path.
DTYPES = tuple(TORCH_DTYPES)


def _check_rate(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0 <= value <= 1):
        raise ValueError(f"{name} must be in [0, 1], got {value}")


def _check_nonnegative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value}")


@dataclass(frozen=True)
class CrossbarConfig:
    """The array: size, read pulse, devices and non-idealities (all off by default).

    Attributes
    ----------
    rows, cols : int
        Largest tile, R word lines × C differential pairs [-]. Default 128×128, ISAAC's
        crossbar (Shafiee et al., ISCA 2016).
    t_read_s : float
        Read pulse width t_read [s]. Default 10 ns, NeuroSim's default read pulse (Chen, Peng
        and Yu, IEEE TCAD 2018).
    device : accel.device.DeviceParams
        Nominal device (Table 5 defaults).
    variation : accel.device.Variation
        Device-to-device spreads (Ron, Roff, x0, v_th, µv) and the cycle-to-cycle spread
        ``mu_v_c2c`` of write-verify pulses. Default none.
    programming : str
        ``"ideal"`` (default) or ``"write_verify"`` (see the module docstring).
    write_verify_config : accel.programming.WriteVerifyConfig or None
        Scheme for ``programming="write_verify"``; ``None`` uses its defaults.
    g_sigma_d2d : float
        Relative programming error σ of ideal programming [-], one draw per device.
    read_sigma_c2c : float
        Relative conductance noise σ per read and cell [-] (the ``exact`` read-noise model
        of :mod:`accel.readpath`).
    out_noise : float
        Standard deviation σ_out of a Gaussian added to every output per read, relative to
        v_max·(G_max − G_min), the current of one full-scale weight under a full-scale input
        [-] (the ``output`` read-noise model of :mod:`accel.readpath`: aihwkit's
        ``forward.out_noise``). Default 0.
    stuck_on_rate, stuck_off_rate : float
        Fraction of devices stuck at 1/Ron or at 1/Roff [-]; together <= 1.
    fault_aware : bool
        Program each pair knowing which of its devices are stuck (default False). The faults
        are taken as found by a post-fabrication march test (Chen et al., IEEE Trans.
        Computers 64(1), 2015, locate stuck cells of a 4 Mb RRAM chip this way), and the
        healthy partner of a stuck device is programmed to restore the pair's difference:
        G⁻ = G_stuck − ΔG for a stuck G⁺, G⁺ = G_stuck + ΔG for a stuck G⁻, clipped to the
        partner's range. A pair whose target cannot be restored keeps the nearest
        difference (a stuck-on G⁺ under a negative weight gives ΔG = 0, not G_max − G_min);
        a pair with both devices stuck is left as it is.
    r_line_ohm : float
        Wire resistance of one segment between adjacent cells (and from the driver and to the
        TIA) [Ω]; 0 (default) is ideal wires.
    ir_drop : str
        ``"exact"`` (direct nodal solve, default) or ``"approx"`` (first order; refuses
        drops where it would err by more than ~1 %) when ``r_line_ohm > 0``; see
        :mod:`accel.irdrop`.
    read_disturb : bool
        Let reads above a device's threshold move its state (default False; with the default
        ``dac_v_max`` below v_th no read can anyway).
    """

    rows: int = 128
    cols: int = 128
    t_read_s: float = 10e-9
    device: DeviceParams = field(default_factory=DeviceParams)
    variation: Variation = field(default_factory=Variation)
    programming: str = "ideal"
    write_verify_config: WriteVerifyConfig | None = None
    g_sigma_d2d: float = 0.0
    read_sigma_c2c: float = 0.0
    out_noise: float = 0.0
    stuck_on_rate: float = 0.0
    stuck_off_rate: float = 0.0
    fault_aware: bool = False
    r_line_ohm: float = 0.0
    ir_drop: str = "exact"
    read_disturb: bool = False

    def __post_init__(self) -> None:
        for name in ("rows", "cols"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value}")
        if not (math.isfinite(self.t_read_s) and self.t_read_s > 0):
            raise ValueError(f"t_read_s must be finite and > 0, got {self.t_read_s}")
        if self.programming not in PROGRAMMING_METHODS:
            raise ValueError(
                f"programming must be one of {PROGRAMMING_METHODS}, got {self.programming!r}"
            )
        for name in ("g_sigma_d2d", "read_sigma_c2c", "out_noise", "r_line_ohm"):
            _check_nonnegative(name, getattr(self, name))
        _check_rate("stuck_on_rate", self.stuck_on_rate)
        _check_rate("stuck_off_rate", self.stuck_off_rate)
        if self.stuck_on_rate + self.stuck_off_rate > 1:
            raise ValueError("stuck_on_rate + stuck_off_rate must be <= 1")
        if self.ir_drop not in IR_DROP_SOLVERS:
            raise ValueError(
                f"ir_drop must be one of {sorted(IR_DROP_SOLVERS)}, got {self.ir_drop!r}"
            )


@dataclass(frozen=True)
class TileConfig:
    """Everything a tile needs: array, mapping, DAC, TIA, ADC and digital energies.

    Attributes
    ----------
    crossbar : CrossbarConfig
    mapping : accel.mapping.MappingConfig
    dac : accel.peripherals.DACConfig
    tia : accel.peripherals.TIAConfig
    adc : accel.peripherals.ADCConfig
    digital : accel.digital.DigitalConfig
        Energies of the accelerator's digital unit (input scaling, partial sums, rescaling).
    input_scaling : str
        ``"abs_max"`` (default): each input vector is divided by its largest |x| (and the
        result multiplied back digitally), so it uses the DAC's full range — the noise
        management aihwkit applies by default. A layer's bias row is driven by the constant
        input 1 and divided alike, so its largest |x| counts 1 too: inputs with max |x| < 1
        use only that fraction of the range (aihwkit's ``digital_bias`` avoids this by adding
        the bias digitally; here the bias stays in the array as its extra row).
        ``"none"``: inputs must already lie in [−1, 1]; larger ones clip at the DAC (counted
        as ``dac_clipped``).
    dtype : str
        Floating-point type of the read path's torch tensors, ``"float64"`` (default: exact
        to rounding, as the characterisation studies and ideal-converter references need)
        or ``"float32"`` (faster products and draws; ``benchmarks/bench_crossbar.py`` times
        both). float32 rounding (~1e-7 relative) moves an ADC output by one code where a
        value lies that close to a decision threshold; Σ_b c² of the array energy is summed
        in float32 (exact for 8-bit codes up to ~1000 samples). Programming, conductances
        and the rest of the ledger stay float64.
    """

    crossbar: CrossbarConfig = field(default_factory=CrossbarConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    dac: DACConfig = field(default_factory=DACConfig)
    tia: TIAConfig = field(default_factory=TIAConfig)
    adc: ADCConfig = field(default_factory=ADCConfig)
    digital: DigitalConfig = field(default_factory=DigitalConfig)
    input_scaling: str = "abs_max"
    dtype: str = "float64"

    def __post_init__(self) -> None:
        if self.input_scaling not in INPUT_SCALINGS:
            raise ValueError(
                f"input_scaling must be one of {INPUT_SCALINGS}, got {self.input_scaling!r}"
            )
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {DTYPES}, got {self.dtype!r}")

    @classmethod
    def ideal(cls, **changes: Any) -> TileConfig:
        """Preset: unquantised DAC and ADC, otherwise the defaults (no non-ideality)."""
        config = cls(dac=DACConfig(dac_bits=None), adc=ADCConfig(adc_bits=None))
        return replace(config, **changes)

    def with_crossbar(self, **changes: Any) -> TileConfig:
        """A copy with ``crossbar`` fields changed."""
        return replace(self, crossbar=replace(self.crossbar, **changes))


# ----------------------------------------------------------------------------------------------
# One tile


class TileRead(NamedTuple):
    """Result of :meth:`AnalogTile.read`."""

    current_a: FloatArray
    """Column currents after TIA and ADC, referred back to the array [A], shape (B, C)."""
    reads: int
    """Input phases read (B, plus the second phases of two-phase inputs); each takes
    ``dac.reads_per_input`` array reads (one, or one per bit when bit-serial)."""
    time_s: dict[str, float]
    """Critical-path time of these reads by component [s] (tiles of a layer run in parallel,
    so the caller charges it: see :meth:`TiledCrossbar.matvec`)."""


def _interleave(pos: FloatArray, neg: FloatArray) -> FloatArray:
    """(R, C) pairs → (R, 2C) physical columns [+0, −0, +1, −1, ...]."""
    out = np.empty((pos.shape[0], 2 * pos.shape[1]))
    out[:, 0::2] = pos
    out[:, 1::2] = neg
    return out


class AnalogTile:
    """One crossbar of at most R×C differential pairs with its DACs, TIAs and ADCs.

    Parameters
    ----------
    g_pos_target, g_neg_target : array_like, shape (r, c)
        Conductance targets [S], r <= ``rows``, c <= ``cols`` of the crossbar config.
    config : TileConfig
    rng : numpy.random.Generator
        Source of variation and faults (and, through a spawned child, of read noise).
    ledger : Ledger, optional
        Charged with the programming energy and time.
    generator : torch.Generator, optional
        Source of read noise; default :func:`accel.readpath.noise_generator` of ``rng``.

    Attributes
    ----------
    rows, cols : int
        Word lines and differential pairs in use.
    devices : accel.device.DeviceArray
        The r·2c devices, row-major over the physical columns (interleaved +, −).
    x : ndarray, shape (r·2c,)
        Their states [-].
    g_pos, g_neg : ndarray, shape (r, c)
        The conductances the devices really hold [S] (after programming and faults).
    r_f_ohm : float
        TIA feedback resistance [Ω].
    adc_v_fs : ndarray, shape (c,)
        ADC full scale per column [V].
    adc_calibrated : bool
        Whether :meth:`calibrate_adc` has set ``adc_v_fs`` from calibration inputs (with
        ``adc_range="percentile"``; until then the worst case).
    tia_on_s : float
        Time the tile's TIAs are on per array read [s]: t_read + settling + the serialised
        conversions of the shared ADCs, during which each holds its output.
    unit_a : ndarray, shape (c,)
        Current of one ADC code per column [A] (:class:`accel.readpath.ReadPath`).
    read_energy_j, read_time_s : ndarray, shape (len(COMPONENTS),)
        Energy [J] and critical-path time [s] of one input phase's read by ledger component
        (all ``dac.reads_per_input`` array reads of it), without the array energy (which
        depends on the inputs).
    stuck : ndarray of bool, shape (r, 2c)
        Devices with a stuck-at fault (the truth; :meth:`defect_map` is what a verify read
        finds).
    g_target : ndarray, shape (r, 2c)
        The conductance each device was programmed toward [S] (after fault-aware
        compensation), interleaved pairs.
    """

    def __init__(
        self,
        g_pos_target: ArrayLike,
        g_neg_target: ArrayLike,
        config: TileConfig,
        rng: np.random.Generator,
        ledger: Ledger | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        target_pos = np.asarray(g_pos_target, dtype=float)
        target_neg = np.asarray(g_neg_target, dtype=float)
        self.config, self.rng, self.ledger = config, rng, ledger
        xbar = config.crossbar
        if target_pos.shape != target_neg.shape or target_pos.ndim != 2:
            raise ValueError("g_pos_target and g_neg_target must be 2-D arrays of one shape")
        rows, cols = target_pos.shape
        if rows > xbar.rows or cols > xbar.cols:
            raise ValueError(
                f"a tile holds at most {xbar.rows}×{xbar.cols} pairs, got {rows}×{cols}"
            )
        self.rows, self.cols = rows, cols
        self._generator = generator if generator is not None else noise_generator(rng)
        self._disturbed = 0
        n = rows * 2 * cols
        self.devices = (
            DeviceArray.sample(xbar.device, n, xbar.variation, rng)
            if xbar.variation != Variation()
            else DeviceArray.nominal(xbar.device, n)
        )
        self._program(_interleave(target_pos, target_neg))
        dac, tia, mapping = config.dac, config.tia, config.mapping
        self.r_f_ohm = tia.tia_r_f_ohm or tia.tia_v_swing / (
            xbar.rows * dac.dac_v_max * (mapping.g_max_s - mapping.g_min_s)
        )
        self._dac_step_v = dac.dac_v_max / (dac.codes or 1)  # volts per DAC code
        self._update_conductances()
        self.adc_v_fs = self._initial_adc_range()
        self.adc_calibrated = False
        self._read_path: ReadPath | None = None
        self.read_energy_j, self.read_time_s = self._read_costs()

    @property
    def unit_a(self) -> FloatArray:
        """Current of one ADC code per column [A], shape (c,)
        (:func:`accel.readpath.code_current_a`)."""
        return code_current_a(self._conversion())

    @property
    def read_path(self) -> ReadPath:
        """The precomputed read of the current programming state, this tile alone (built on
        first use: a layer reads its tiles through its own :class:`ReadPath`)."""
        if self._read_path is None:
            cfg = self.config
            self._read_path = ReadPath(
                [[self.block()]], cfg.dac, cfg.crossbar.t_read_s, cfg.dtype, self._generator
            )
        return self._read_path

    # -- programming ---------------------------------------------------------------------------

    def _program(self, target: FloatArray) -> None:
        """Set the devices' states from the targets (R, 2C interleaved pairs), with the
        stuck-at faults; with ``fault_aware`` the faults are drawn first and the targets of
        their partners compensated (:meth:`_compensate`)."""
        xbar = self.config.crossbar
        dev = self.devices
        lo, hi = 1.0 / dev.r_off_ohm, 1.0 / dev.r_on_ohm
        if xbar.fault_aware:
            stuck_on, stuck_off = self._draw_faults(target.size)
            flat = self._compensate(target, stuck_on, stuck_off, lo, hi).ravel()
        else:
            flat = target.ravel()
        x = self._write(flat, dev, None, np.arange(flat.size) // (2 * self.cols))
        if not xbar.fault_aware:
            stuck_on, stuck_off = self._draw_faults(flat.size)
        x = np.where(stuck_on, 1.0, np.where(stuck_off, 0.0, x))
        self.stuck = (stuck_on | stuck_off).reshape(self.rows, 2 * self.cols)
        self.g_target = np.clip(flat, lo, hi).reshape(self.stuck.shape)
        self.x = x
        if self.ledger is not None:
            found = self.defect_map()
            self.ledger.count("stuck_on_detected", int(np.count_nonzero(found == 1)))
            self.ledger.count("stuck_off_detected", int(np.count_nonzero(found == -1)))

    def _write(
        self,
        g_s: FloatArray,
        devices: DeviceArray,
        x_start: FloatArray | None,
        rows: NDArray[np.int64],
    ) -> FloatArray:
        """Program ``devices`` toward the conductances ``g_s`` [S] (clipped to each device's
        range; ideal programming's error applies before the clip) by the configured method,
        from ``x_start`` (``None``: the devices' initial states); return their new states.
        ``rows`` is each device's word line: write-verify's energy, time (devices of one word
        line together, word lines one after another), pulses and unconverged devices are
        charged to the ledger."""
        xbar = self.config.crossbar
        if xbar.programming == "ideal":
            g = g_s
            if xbar.g_sigma_d2d > 0:
                g = g * (1.0 + xbar.g_sigma_d2d * self.rng.standard_normal(g_s.size))
            lo, hi = 1.0 / devices.r_off_ohm, 1.0 / devices.r_on_ohm
            return devices.x_for_conductance(np.clip(g, lo, hi))
        result = write_verify(
            devices,
            np.clip(g_s, 1.0 / devices.r_off_ohm, 1.0 / devices.r_on_ohm),
            xbar.write_verify_config,
            self.rng,
            x_start=x_start,
            mu_v_c2c=xbar.variation.mu_v_c2c,
        )
        if self.ledger is not None:
            per_row = np.zeros(self.rows)
            np.maximum.at(per_row, rows, result.time_s)
            self.ledger.charge("programming", float(result.energy_j.sum()), float(per_row.sum()))
            self.ledger.count("programming_pulses", int(result.pulses.sum()))
            self.ledger.count("programming_unconverged", int((~result.converged).sum()))
        return result.x

    def pair_dg_bounds(self) -> tuple[FloatArray, FloatArray]:
        """The range [lo, hi] of ΔG = G⁺ − G⁻ each pair can still be programmed to [S], (r, c).

        What the chip knows from its march test (:meth:`march_map`), which writes every
        device to both of its states and reads it: a stuck device holds the conductance it
        reads; any other device can take any conductance in its own [1/Roff_k, 1/Ron_k].
        So lo = min G⁺ − max G⁻ and hi = max G⁺ − min G⁻ over the pair's devices: about
        ±(G_max − G_min) for a healthy pair, [G_s − max G⁻, G_s − min G⁻] for a stuck G⁺ at
        G_s, and so on; one point for two stuck devices (Xia et al., "Fault-tolerant
        training with on-line fault detection for RRAM-based neural computing systems", DAC
        2017, constrain retraining the same way).
        """
        found = self.march_map() != 0
        dev = self.devices
        g = dev.conductance(self.x).reshape(found.shape)
        own_lo = np.broadcast_to(1.0 / dev.r_off_ohm, g.size).reshape(g.shape)
        own_hi = np.broadcast_to(1.0 / dev.r_on_ohm, g.size).reshape(g.shape)
        dev_lo = np.where(found, g, own_lo)
        dev_hi = np.where(found, g, own_hi)
        return dev_lo[:, 0::2] - dev_hi[:, 1::2], dev_hi[:, 0::2] - dev_lo[:, 1::2]

    def reprogram(self, dg_target_s: ArrayLike) -> int:
        """Re-program the pairs toward new differences ΔG (r, c) [S]; return devices written.

        Each ΔG is mapped like :func:`accel.mapping.map_weights` (the device of its sign at
        G_min + |ΔG|, the other at G_min), then the partner of every device in the
        :meth:`march_map` is compensated (:meth:`_compensate`) whatever ``fault_aware``
        says: the repair knows its defects. Only healthy devices whose target changed are
        programmed, from their present states (write-verify charges the ledger; a device
        already within tolerance takes its verify read and no pulse). The read path is
        rebuilt (the ADC ranges are kept).
        """
        dg = np.asarray(dg_target_s, dtype=float)
        if dg.shape != (self.rows, self.cols) or not np.all(np.isfinite(dg)):
            raise ValueError(f"dg_target_s must be finite with shape {(self.rows, self.cols)}")
        mapping, dev = self.config.mapping, self.devices
        span = mapping.g_max_s - mapping.g_min_s
        pos = mapping.g_min_s + np.clip(dg, 0.0, span)
        neg = mapping.g_min_s + np.clip(-dg, 0.0, span)
        found = self.march_map().ravel()
        lo, hi = 1.0 / dev.r_off_ohm, 1.0 / dev.r_on_ohm
        target = self._compensate(_interleave(pos, neg), found == 1, found == -1, lo, hi)
        flat = np.clip(target.ravel(), lo, hi)
        moved = ~np.isclose(flat, self.g_target.ravel(), rtol=1e-9, atol=0)  # not rounding
        changed = np.flatnonzero((found == 0) & moved)
        if changed.size:
            rows = changed // (2 * self.cols)
            x = self.x.copy()
            x[changed] = self._write(flat[changed], dev.take(changed), self.x[changed], rows)
            self.x = x
            g_target = self.g_target.ravel().copy()
            g_target[changed] = flat[changed]
            self.g_target = g_target.reshape(self.stuck.shape)
            self._refresh()
        return int(changed.size)

    def defect_map(self, rel_tol: float | None = None) -> NDArray[np.int8]:
        """What a final verify read of every device finds, shape (r, 2c): +1 stuck on, −1
        stuck off, 0 otherwise.

        A device is flagged when it reads at one of its own bounds (1/Ron: on, 1/Roff: off,
        to 1e-9 relative) although its target lies further than ``rel_tol`` (default the
        write-verify tolerance, 2 %) from that bound — the verify failed and the device sits
        where a stuck cell sits. A stuck device whose target happens to be its stuck value
        is not found, and need not be: it holds its target.
        """
        dev = self.devices
        tol = (
            rel_tol
            if rel_tol is not None
            else (self.config.crossbar.write_verify_config or WriteVerifyConfig()).rel_tol
        )
        shape = self.stuck.shape
        g = dev.conductance(self.x).reshape(shape)
        lo = np.broadcast_to(1.0 / dev.r_off_ohm, g.size).reshape(shape)
        hi = np.broadcast_to(1.0 / dev.r_on_ohm, g.size).reshape(shape)
        target = self.g_target
        at_hi = np.isclose(g, hi, rtol=1e-9, atol=0) & (np.abs(target - hi) > tol * target)
        at_lo = np.isclose(g, lo, rtol=1e-9, atol=0) & (np.abs(target - lo) > tol * target)
        return np.where(at_hi, 1, np.where(at_lo, -1, 0)).astype(np.int8)

    def march_map(self) -> NDArray[np.int8]:
        """What a march test finds, shape (r, 2c): +1 stuck on, −1 stuck off, 0 otherwise.

        A march test writes every cell to both states and reads it after each write, so it
        finds every stuck-at fault, including those :meth:`defect_map` misses because the
        device's target is its stuck value (March C−, van de Goor, "Testing semiconductor
        memories", 1991; applied to a 4 Mb RRAM chip by Chen et al., IEEE Trans. Computers
        64(1), 2015). It is what ``fault_aware`` programming and :meth:`reprogram` assume is
        known; a post-fabrication test, not charged to the ledger.
        """
        x = self.x.reshape(self.stuck.shape)
        return np.where(self.stuck, np.where(x >= 0.5, 1, -1), 0).astype(np.int8)

    def _draw_faults(self, n: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Stuck-on and stuck-off masks of ``n`` devices (one uniform draw each)."""
        xbar = self.config.crossbar
        draw = self.rng.random(n)
        stuck_on = draw < xbar.stuck_on_rate
        stuck_off = (draw >= xbar.stuck_on_rate) & (draw < xbar.stuck_on_rate + xbar.stuck_off_rate)
        return stuck_on, stuck_off

    def _compensate(
        self,
        target: FloatArray,
        stuck_on: NDArray[np.bool_],
        stuck_off: NDArray[np.bool_],
        lo: FloatArray,
        hi: FloatArray,
    ) -> FloatArray:
        """Targets (R, 2C) with each stuck device's partner set to restore ΔG = G⁺ − G⁻.

        A stuck device holds 1/Ron (on) or 1/Roff (off) of its own; the partner's target is
        clipped to the partner's [1/Roff, 1/Ron].
        """
        shape = target.shape
        lo = np.broadcast_to(lo, target.size).reshape(shape)
        hi = np.broadcast_to(hi, target.size).reshape(shape)
        stuck_g = np.where(stuck_on.reshape(shape), hi, np.nan)
        stuck_g = np.where(stuck_off.reshape(shape), lo, stuck_g)
        out = target.copy()
        pos, neg = target[:, 0::2], target[:, 1::2]
        delta = pos - neg
        stuck_pos, stuck_neg = stuck_g[:, 0::2], stuck_g[:, 1::2]
        only_pos = ~np.isnan(stuck_pos) & np.isnan(stuck_neg)
        only_neg = np.isnan(stuck_pos) & ~np.isnan(stuck_neg)
        new_neg = np.clip(stuck_pos - delta, lo[:, 1::2], hi[:, 1::2])
        new_pos = np.clip(stuck_neg + delta, lo[:, 0::2], hi[:, 0::2])
        out[:, 1::2] = np.where(only_pos, new_neg, neg)
        out[:, 0::2] = np.where(only_neg, new_pos, pos)
        return out

    def _update_conductances(self) -> None:
        """Conductances, and what a read needs of them, from the device states."""
        g = self.devices.conductance(self.x).reshape(self.rows, 2 * self.cols)
        self.g_pos, self.g_neg = g[:, 0::2], g[:, 1::2]
        xbar = self.config.crossbar
        if xbar.r_line_ohm > 0:
            ir = IR_DROP_SOLVERS[xbar.ir_drop](g, xbar.r_line_ohm)
            self._dg = ir.transfer[:, 0::2] - ir.transfer[:, 1::2]
            self._source = ir.source
        else:
            self._dg = self.g_pos - self.g_neg
            self._source = None
        self._g_row_sum = g.sum(axis=1)

    def _refresh(self) -> None:
        """Recompute conductances from the states and drop the read path built from them (the
        ADC range is kept)."""
        self._update_conductances()
        self._read_path = None

    def _worst_case_range(self) -> FloatArray:
        """R_f·v_max·Σ_i |ΔG_ij| per column times ``adc_range_fraction``, at most the swing."""
        tia, adc = self.config.tia, self.config.adc
        worst = self.r_f_ohm * self.config.dac.dac_v_max * np.abs(self._dg).sum(axis=0)
        return np.minimum(worst * adc.adc_range_fraction, tia.tia_v_swing)

    def _initial_adc_range(self) -> FloatArray:
        """Full scale per column before any calibration: fixed, or the worst case."""
        tia, adc = self.config.tia, self.config.adc
        if adc.adc_range == "fixed":
            return np.full(self.cols, adc.adc_v_fs or tia.tia_v_swing)
        return self._worst_case_range()

    def calibrate_adc(
        self, codes: Sequence[FloatArray], percentile: float | None = None
    ) -> FloatArray:
        """Set each column's ADC full scale from the TIA outputs of calibration inputs.

        The calibration inputs' DAC codes (:meth:`accel.readpath.ReadPath.dac`, the tile's
        rows) are read noise-free through the programmed array (the IR-drop transfer
        matrix with line resistance) and the TIA: V_j = R_f·|Σ_i v_i·ΔG_ij|, clipped to the
        swing, every phase that is read (a two-phase input's second phase only for
        samples with a negative input on the tile's rows). Column j's full scale becomes the
        ``percentile``-th percentile of its V_j; a column whose percentile is 0 (never driven by the
        calibration set) keeps the worst case, so that it cannot saturate on every later
        nonzero read. The read path is rebuilt; the per-read costs do not change.

        Noise-free, so that the range reflects the signal the weights and inputs produce
        and calibration draws nothing from the read-noise generator (later reads see the
        same noise as without calibration). Nothing is charged to a ledger: like
        programming, it is done once, before inference.

        Parameters
        ----------
        codes : sequence of ndarray, shape (B_k, r)
            DAC codes of the calibration batch's reads, one array per phase; B_k >= 1 in
            total.
        percentile : float, optional
            In (0, 100]; default ``adc.adc_range_percentile``.

        Returns
        -------
        ndarray, shape (c,)
            The new full scales [V] (also :attr:`adc_v_fs`).
        """
        adc = self.config.adc
        if adc.adc_range != "percentile":
            raise ValueError(
                f"calibrate_adc needs adc_range='percentile', got adc_range={adc.adc_range!r}"
            )
        p = adc.adc_range_percentile if percentile is None else float(percentile)
        if not (math.isfinite(p) and 0 < p <= 100):
            raise ValueError(f"percentile must be in (0, 100], got {percentile}")
        to_volts = self._dac_step_v * self.r_f_ohm
        outputs = [
            np.abs(np.asarray(c, dtype=float) @ self._dg) * to_volts for c in codes if len(c)
        ]
        if not outputs:
            raise ValueError("calibrate_adc needs at least one calibration input")
        v = np.minimum(np.concatenate(outputs), self.config.tia.tia_v_swing)
        observed = np.percentile(v, p, axis=0)
        self.adc_v_fs = np.where(observed > 0, observed, self._worst_case_range())
        self.adc_calibrated = True
        self._read_path = None
        return self.adc_v_fs.copy()

    def _conversion(self) -> Conversion:
        cfg = self.config
        return Conversion(
            dac_step_v=self._dac_step_v,
            r_f_ohm=self.r_f_ohm,
            tia_v_swing=cfg.tia.tia_v_swing,
            adc_v_fs=self.adc_v_fs,
            adc_codes=cfg.adc.codes,
            dac_serial_bits=cfg.dac.reads_per_input if cfg.dac.dac_scheme == "bit_serial" else 0,
        )

    def block(self, *, noise: bool = True) -> TileBlock:
        """What a :class:`accel.readpath.ReadPath` needs of this tile's programming state
        (``noise=False``: both read-noise models off)."""
        cfg = self.config
        xbar, mapping = cfg.crossbar, cfg.mapping
        out_sigma_a = xbar.out_noise * cfg.dac.dac_v_max * (mapping.g_max_s - mapping.g_min_s)
        return TileBlock(
            self._dg,
            self.g_pos**2 + self.g_neg**2,
            self._g_row_sum,
            self._source,
            self._conversion(),
            xbar.read_sigma_c2c if noise else 0.0,
            out_sigma_a if noise else 0.0,
        )

    def _read_costs(self) -> tuple[FloatArray, FloatArray]:
        """Energy [J] and time [s] of one input phase's read by component, array left out.

        An input phase takes m = ``dac.reads_per_input`` array reads: m = 1 for a multi-bit
        DAC, one per bit for a bit-serial one. Each array read costs

        * DACs: one conversion per row (b-bit, or one-bit when bit-serial);
        * TIAs: static power over their on-time t_on = t_read + ``tia_time_s`` +
          s·t_conv, one per column, where s = ``serial_conversions`` is the number of
          conversions each shared ADC performs one after another (the TIAs hold their
          outputs until converted; see :mod:`accel.peripherals`);
        * ADCs: one conversion per column, s of them in series on each converter;

        and on the critical path, one after another: t_dac + t_read + ``tia_time_s`` +
        s·t_conv. Bit-serial reads add the digital shift-and-add: (m − 1) 32-bit adds per
        column, overlapping the next bit's read except for the last (one clock cycle).
        """
        cfg = self.config
        dac, tia, adc = cfg.dac, cfg.tia, cfg.adc
        t_read = cfg.crossbar.t_read_s
        m = dac.reads_per_input
        serial = adc.serial_conversions(cfg.crossbar.cols, self.cols)
        t_convert = serial * adc.time_per_conversion_s
        self.tia_on_s = t_read + tia.tia_time_s + t_convert
        energy = np.zeros(len(COMPONENTS))
        time = np.zeros(len(COMPONENTS))
        energy[_DAC] = m * self.rows * dac.energy_per_conversion_j
        energy[_TIA] = m * self.cols * tia.tia_power_w * self.tia_on_s
        energy[_ADC] = m * self.cols * adc.energy_per_conversion_j
        energy[_DIGITAL] = (m - 1) * self.cols * cfg.digital.add_int32_j
        time[_DAC], time[_ARRAY] = m * dac.dac_time_s, m * t_read
        time[_TIA], time[_ADC] = m * tia.tia_time_s, m * t_convert
        time[_DIGITAL] = cfg.digital.clock_s if m > 1 else 0.0
        return energy, time

    def effective_dg(self) -> FloatArray:
        """The differential conductance the read really applies, I = v @ this [S], (r, c).

        G⁺ − G⁻ of the stored devices, or with line resistance the pair difference of the
        network's transfer matrix.
        """
        return self._dg.copy()

    # -- reading -------------------------------------------------------------------------------

    def read(self, x_norm: ArrayLike, ledger: Ledger | None = None) -> TileRead:
        """Read the tile for a batch of normalised inputs and charge the ledger.

        Parameters
        ----------
        x_norm : array_like, shape (B, r)
            Inputs scaled into [−1, 1] (one row per sample, one column per word line);
            larger ones clip at the DAC and are counted as ``dac_clipped``.
        ledger : Ledger, optional
            Charged with the dac, array, tia and adc energy and the event counters.

        Returns
        -------
        TileRead
            Currents after the ADC [A], the number of array reads, and their critical-path
            time by component.
        """
        x = torch.tensor(np.asarray(x_norm, dtype=float), dtype=TORCH_DTYPES[self.config.dtype])
        if x.ndim != 2 or x.shape[1] != self.rows:
            raise ValueError(f"x_norm must have shape (B, {self.rows}), got {tuple(x.shape)}")
        clipped = count_clipped(x)
        if clipped:
            x.clamp_(-1.0, 1.0)
        path = self.read_path
        raw = path.read(x)
        reads = int(raw.reads[0])
        codes = raw.codes[0].numpy()
        current = codes * self.unit_a.astype(codes.dtype)
        if self.config.crossbar.read_disturb:
            self.disturb(raw.dac_codes[0].numpy())
        if ledger is not None:
            energy = reads * self.read_energy_j
            energy[_ARRAY] += raw.energy_j
            m = self.config.dac.reads_per_input
            events = read_events(
                m * reads,
                m * reads * self.rows,
                m * reads * self.cols,
                reads * self.cols,
                clipped,
                raw.tia_saturated,
                raw.adc_saturated,
                self.take_disturbed(),
            )
            ledger.add(energy, np.zeros(len(COMPONENTS)), events)
        times = reads * self.read_time_s
        time_s = {c: float(times[_INDEX[c]]) for c in ("dac", "array", "tia", "adc", "digital")}
        return TileRead(current, reads, time_s)

    def disturb(self, codes: FloatArray) -> bool:
        """Apply the read disturb of the DAC codes read, (B', r) (all phases of a read, one
        after another); return whether any device moved."""
        return self._disturb(np.asarray(codes, dtype=float) * self._dac_step_v)

    def _disturb(self, v: FloatArray) -> bool:
        """Move the states of devices read above threshold (first order over the batch)."""
        if not np.any(np.abs(v).max(axis=0) > self.devices.v_th_v.min()):
            return False
        # Each device (i, physical column) sees its row's voltage.
        v_dev = np.repeat(v, 2 * self.cols, axis=1)  # (B, r·2c), row-major like self.x
        rate = state_rate(self.devices, self.x, v_dev)
        dx = rate.sum(axis=0) * self.config.crossbar.t_read_s
        dx[self.stuck.ravel()] = 0.0
        moved = int(np.count_nonzero(dx))
        if moved:
            self.x = np.clip(self.x + dx, 0.0, 1.0)
            self._refresh()
            self._disturbed += moved
        return bool(moved)

    def take_disturbed(self) -> int:
        """Devices moved by read disturb since the last call (and reset the count)."""
        moved, self._disturbed = self._disturbed, 0
        return moved


_INDEX = {c: k for k, c in enumerate(COMPONENTS)}
_DAC, _ARRAY, _TIA, _ADC, _DIGITAL = (_INDEX[c] for c in ("dac", "array", "tia", "adc", "digital"))


def read_events(
    reads: int,
    dac_conversions: int,
    adc_conversions: int,
    column_outputs: int,
    dac_clipped: int,
    tia_saturated: int,
    adc_saturated: int,
    disturbed: int,
) -> dict[str, int]:
    """The ledger's event counters of reads (``disturbed_devices`` only when some moved).

    ``array_reads``, ``dac_conversions`` and ``adc_conversions`` count physical operations
    (one per bit with a bit-serial DAC); ``column_outputs`` counts the column results the
    read path computes (input phases × columns), the denominator of the saturation counts
    ``tia_saturated`` and ``adc_saturated`` (:meth:`accel.ledger.Ledger.saturation_rate`).
    """
    events = {
        "array_reads": reads,
        "dac_conversions": dac_conversions,
        "adc_conversions": adc_conversions,
        "column_outputs": column_outputs,
        "dac_clipped": dac_clipped,
        "tia_saturated": tia_saturated,
        "adc_saturated": adc_saturated,
    }
    if disturbed:
        events["disturbed_devices"] = disturbed
    return events


# ----------------------------------------------------------------------------------------------
# A whole matrix on tiles


def _splits(n: int, size: int) -> list[slice]:
    return [slice(s, min(s + size, n)) for s in range(0, n, size)]


class TiledCrossbar:
    """A weight matrix (and bias) mapped onto as many tiles as it needs.

    The augmented matrix [Wᵀ; b] (inputs on rows, the bias as one more row driven by a
    constant input) is mapped with one coefficient k for the layer (:func:`map_weights`),
    cut into blocks of at most R rows × C columns, and each block programmed onto an
    :class:`AnalogTile`. Tiles run in parallel; the partial sums of the row blocks are added
    digitally.

    Parameters
    ----------
    weight : array_like, shape (n_out, n_in)
        Weights [-] (the torch ``nn.Linear`` layout).
    bias : array_like, shape (n_out,), or None
        Bias [-], stored as an extra row; ``None`` for none.
    config : TileConfig, optional
    rng : numpy.random.Generator, optional
        Source of all randomness (default ``numpy.random.default_rng(0)``).
    ledger : Ledger, optional
        Charged with the programming energy (and used by :meth:`matvec` when it is not given
        one).
    generator : torch.Generator, optional
        Source of read noise for all tiles; default :func:`accel.readpath.noise_generator`
        of ``rng``.

    Attributes
    ----------
    n_in, n_out : int
    n_rows : int
        Rows of the augmented matrix: ``n_in``, plus one for the bias.
    k_s_inv : float
        The layer's conductance-to-weight coefficient k [S⁻¹].
    tiles : list of list of AnalogTile
        ``tiles[r][c]`` holds rows ``row_slices[r]`` and columns ``col_slices[c]`` of the
        augmented matrix.
    """

    def __init__(
        self,
        weight: ArrayLike,
        bias: ArrayLike | None = None,
        config: TileConfig | None = None,
        *,
        rng: np.random.Generator | None = None,
        ledger: Ledger | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        w = np.asarray(weight, dtype=float)
        if w.ndim != 2 or 0 in w.shape:
            raise ValueError(f"weight must be 2-D (n_out, n_in) and non-empty, got shape {w.shape}")
        self.n_out, self.n_in = w.shape
        self.has_bias = bias is not None
        augmented = w.T
        if bias is not None:
            b = np.asarray(bias, dtype=float)
            if b.shape != (self.n_out,):
                raise ValueError(f"bias must have shape ({self.n_out},), got {b.shape}")
            augmented = np.vstack([augmented, b[None, :]])
        self.n_rows = augmented.shape[0]
        self.config = config or TileConfig()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.ledger = ledger if ledger is not None else Ledger()
        self._generator = generator if generator is not None else noise_generator(self.rng)
        mapped = map_weights(augmented, self.config.mapping)
        self.k_s_inv = mapped.k_s_inv
        xbar = self.config.crossbar
        self.row_slices = _splits(self.n_rows, xbar.rows)
        self.col_slices = _splits(self.n_out, xbar.cols)
        self.tiles = [
            [
                AnalogTile(
                    mapped.g_pos[rs, cs],
                    mapped.g_neg[rs, cs],
                    self.config,
                    self.rng,
                    self.ledger,
                    generator=self._generator,
                )
                for cs in self.col_slices
            ]
            for rs in self.row_slices
        ]
        self._dtype = TORCH_DTYPES[self.config.dtype]
        block_rows = self.row_slices[0].stop  # the first row block is the tallest
        self._width = len(self.row_slices) * block_rows  # inputs padded to whole row blocks
        self._inputs = torch.zeros((0, self._width), dtype=self._dtype)
        self._prepare_read()
        self._prepare_costs()

    def _read_path(self, *, noise: bool = True) -> ReadPath:
        """The layer's :class:`accel.readpath.ReadPath` over all its tiles."""
        blocks = [[tile.block(noise=noise) for tile in row] for row in self.tiles]
        cfg = self.config
        return ReadPath(blocks, cfg.dac, cfg.crossbar.t_read_s, cfg.dtype, self._generator)

    def _prepare_read(self) -> None:
        """The read path of the programmed state, and per row block and column the factor
        from ADC codes to the layer's output for a unit input scale: u_j·k/v_max (the
        digital rescaling of the partial sums), shape (n_r, 1, n_out)."""
        self.read_path = self._read_path()
        to_weight = self.k_s_inv / self.config.dac.dac_v_max
        self._rescale = torch.as_tensor(self.read_path.unit_a[:, None, :] * to_weight).to(
            self._dtype
        )

    def _prepare_costs(self) -> None:
        """Per-read costs of every tile, and the digital unit's per-sample energy and time.

        Digital work per sample: the input scale (max |x|: a compare per input, and a
        multiply per input), the partial-sum adds of the row blocks (32-bit integer adds), a
        rescaling multiply per output; per two-phase second read, a subtraction per column.
        Time: the slowest tile's reads (tiles run in parallel) plus the digital steps in
        clock cycles (log₂ trees for the max and the partial sums, one cycle each for scaling
        and rescaling).
        """
        flat = [tile for row in self.tiles for tile in row]
        self._tile_energy = np.array([tile.read_energy_j for tile in flat])
        self._tile_time = np.array([tile.read_time_s for tile in flat])
        self._tile_rows = np.array([tile.rows for tile in flat])
        self._tile_cols = np.array([tile.cols for tile in flat])
        d = self.config.digital
        n_row_blocks = len(self.row_slices)
        adds = (n_row_blocks - 1) * self.n_out
        energy = adds * d.add_int32_j + self.n_out * d.mult_fp32_j
        cycles = 1 + math.ceil(math.log2(n_row_blocks)) if n_row_blocks > 1 else 1
        if self.config.input_scaling == "abs_max":
            energy += self.n_rows * (d.add_fp32_j + d.mult_fp32_j)
            cycles += math.ceil(math.log2(max(self.n_rows, 2))) + 1
        self._digital_energy_j = energy
        self._digital_time_s = cycles * d.clock_s
        self._per_sample = self._read_bill(1, np.ones(len(flat), dtype=np.int64))

    def _read_bill(
        self, batch: int, reads: NDArray[np.int64]
    ) -> tuple[FloatArray, FloatArray, tuple[int, int, int, int]]:
        """Energy [J] and critical-path time [s] by component of ``reads`` per tile (row-major)
        for ``batch`` samples, the array energy left out, and the array reads, DAC and ADC
        conversions and column outputs (see :func:`read_events`)."""
        energy = reads @ self._tile_energy
        tile_times = reads[:, None] * self._tile_time
        time = tile_times[np.argmax(tile_times.sum(axis=1))]
        subtractions = int((reads - batch) @ self._tile_cols)
        energy[_DIGITAL] += (
            batch * self._digital_energy_j + subtractions * self.config.digital.add_int32_j
        )
        time[_DIGITAL] += batch * self._digital_time_s
        m = self.config.dac.reads_per_input
        outputs = int(reads @ self._tile_cols)
        conversions = (
            m * int(reads.sum()),
            m * int(reads @ self._tile_rows),
            m * outputs,
            outputs,
        )
        return energy, time, conversions

    @property
    def n_tiles(self) -> int:
        """Number of tiles."""
        return len(self.row_slices) * len(self.col_slices)

    def effective_weights(self) -> tuple[FloatArray, FloatArray | None]:
        """The weights (n_out, n_in) and bias (n_out,) the stored conductances implement.

        k·ΔG of every tile (with line resistance, of its transfer matrix), before DAC and ADC
        quantisation and read noise.
        """
        aug = self.effective_augmented()
        if self.has_bias:
            return aug[:-1].T.copy(), aug[-1].copy()
        return aug.T.copy(), None

    def _augmented(self, block: Any) -> FloatArray:
        """Per tile values (r, c) → the layer's augmented (n_rows, n_out) matrix."""
        aug = np.zeros((self.n_rows, self.n_out))
        for rs, row in zip(self.row_slices, self.tiles, strict=True):
            for cs, tile in zip(self.col_slices, row, strict=True):
                aug[rs, cs] = block(tile)
        return aug

    def weight_bounds(self) -> tuple[FloatArray, FloatArray]:
        """The range [lo, hi] each weight of the augmented matrix [Wᵀ; b] (n_rows, n_out) can
        still be programmed to: k times every tile's :meth:`AnalogTile.pair_dg_bounds`."""
        bounds = [self._augmented(lambda t, i=i: t.pair_dg_bounds()[i]) for i in (0, 1)]
        return self.k_s_inv * bounds[0], self.k_s_inv * bounds[1]

    def stuck_conductances(self) -> tuple[FloatArray, FloatArray]:
        """G⁺ and G⁻ of the stuck devices (:meth:`AnalogTile.march_map`) as augmented
        matrices (n_rows, n_out) [S], NaN where the device is healthy."""

        def stuck(tile: AnalogTile, sign: int) -> FloatArray:
            found = tile.march_map()[:, sign::2] != 0
            return np.where(found, (tile.g_pos, tile.g_neg)[sign], np.nan)

        return self._augmented(lambda t: stuck(t, 0)), self._augmented(lambda t: stuck(t, 1))

    def effective_augmented(self) -> FloatArray:
        """k·ΔG of every tile as the augmented matrix [Wᵀ; b] (n_rows, n_out)."""
        return self.k_s_inv * self._augmented(lambda tile: tile.effective_dg())

    def reprogram(self, augmented: ArrayLike) -> int:
        """Re-program the layer toward a new augmented matrix [Wᵀ; b] (n_rows, n_out) at the
        layer's k (weights beyond what a pair can hold saturate); return the devices written
        (:meth:`AnalogTile.reprogram`; the ledger is charged, the rescaling rebuilt)."""
        aug = np.asarray(augmented, dtype=float)
        if aug.shape != (self.n_rows, self.n_out):
            raise ValueError(f"augmented must have shape {(self.n_rows, self.n_out)}")
        written = 0
        for rs, row in zip(self.row_slices, self.tiles, strict=True):
            for cs, tile in zip(self.col_slices, row, strict=True):
                written += tile.reprogram(aug[rs, cs] / self.k_s_inv)
        self._prepare_read()
        return written

    def matvec(self, x: ArrayLike, ledger: Ledger | None = None) -> FloatArray:
        """y = W·x + b through the tiles for a batch x (B, n_in); charges the ledger.

        Returns y (B, n_out) in the read path's dtype; see :meth:`run` for what is charged.
        """
        ledger = ledger if ledger is not None else self.ledger
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_in:
            raise ValueError(f"x must have shape (B, {self.n_in}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x must be finite (no NaN or inf)")
        inputs = self.input_buffer(x.shape[0])
        inputs[:, : self.n_in] = torch.from_numpy(x)
        out = torch.empty((x.shape[0], self.n_out), dtype=self._dtype)
        self.run(inputs, ledger, out)
        return out.numpy()

    def calibrate_adc(self, x: ArrayLike, percentile: float | None = None) -> FloatArray:
        """Calibrate every tile's ADC full scale per column from representative inputs.

        The inputs are scaled (``input_scaling``) and converted by the DACs as in
        :meth:`matvec`; each tile then sets its columns' full scales to the ``percentile``-th
        percentile of the noise-free TIA outputs |V_out| they produce
        (:meth:`AnalogTile.calibrate_adc`). Needs ``adc.adc_range="percentile"``; without
        calibration such a layer uses the worst-case range. Later reads count the outputs
        beyond the new full scales as ``adc_saturated``. Nothing is charged to a ledger.

        Parameters
        ----------
        x : array_like, shape (B, n_in)
            Calibration inputs, B >= 1, finite.
        percentile : float, optional
            In (0, 100]; default ``config.adc.adc_range_percentile``.

        Returns
        -------
        ndarray, shape (B, n_out)
            The layer's outputs for ``x`` through the calibrated tiles, noise-free (the input
            of the next layer's calibration).
        """
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_in or x.shape[0] == 0:
            raise ValueError(f"x must have shape (B, {self.n_in}) with B >= 1, got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x must be finite (no NaN or inf)")
        inputs = self._padded(x)
        scale, _ = self._normalise(inputs)
        codes, negative = self.read_path.dac(inputs, scale)
        batch = x.shape[0]
        for n, (rs, row) in enumerate(zip(self.row_slices, self.tiles, strict=True)):
            block = codes[n, :, : rs.stop - rs.start].double().numpy()
            phases = [block[:batch]]
            if negative is not None:
                phases.append(block[batch:][negative[:, n].numpy()])
            for tile in row:
                tile.calibrate_adc(phases, percentile)
        self._prepare_read()
        out = torch.empty((batch, self.n_out), dtype=self._dtype)
        self._forward(self._read_path(noise=False), self._padded(x), out)
        return out.double().numpy()

    def _padded(self, x: FloatArray) -> torch.Tensor:
        """A fresh (B, n_r·R) input array of ``x`` (B, n_in), bias column 1, padding 0."""
        inputs = torch.zeros((x.shape[0], self._width), dtype=self._dtype)
        inputs[:, : self.n_in] = torch.from_numpy(x)
        if self.has_bias:
            inputs[:, self.n_rows - 1] = 1.0
        return inputs

    @property
    def adc_calibrated(self) -> bool:
        """Whether every tile's ADC range has been calibrated (:meth:`calibrate_adc`)."""
        return all(tile.adc_calibrated for row in self.tiles for tile in row)

    def input_buffer(self, batch: int) -> torch.Tensor:
        """The layer's (B, n_r·R) input tensor for :meth:`run`: x in columns [0, n_in), the
        bias column (n_rows − 1) set to 1, the padding up to whole row blocks 0.

        One tensor per layer, kept between calls of the same batch size (and overwritten by
        each): large fresh arrays would cost page faults on every call.
        """
        if self._inputs.shape[0] != batch:
            self._inputs = torch.zeros((batch, self._width), dtype=self._dtype)
            if self.has_bias:
                self._inputs[:, self.n_rows - 1] = 1.0
        return self._inputs

    def run(self, inputs: torch.Tensor, ledger: Ledger, out: torch.Tensor) -> None:
        """The layer without input checks: y = W·x + b into ``out``; charges ``ledger``.

        Parameters
        ----------
        inputs : torch.Tensor, shape (B, n_r·R)
            Finite inputs x laid out as :meth:`input_buffer` gives them (without input
            scaling, clipped to [−1, 1] in place).
        ledger : Ledger
            Charged with every tile's reads (dac, array, tia, adc energy, the slowest tile's
            time, event counters) and the digital unit's work (see ``_prepare_costs``).
        out : torch.Tensor, shape (B, n_out)
            Receives y (may be a view, such as the next layer's :meth:`input_buffer`).
        """
        raw, clipped = self._forward(self.read_path, inputs, out)
        disturbed = 0
        if self.config.crossbar.read_disturb:
            disturbed = self._disturb(raw.dac_codes.numpy())
        counts = (clipped, raw.tia_saturated, raw.adc_saturated, disturbed)
        reads = np.repeat(raw.reads, len(self.col_slices))
        self._charge(ledger, inputs.shape[0], reads, raw.energy_j, counts)

    def _forward(self, path: ReadPath, inputs: torch.Tensor, out: torch.Tensor) -> tuple[Read, int]:
        """Normalise, read through ``path``, rescale and sum the row blocks into ``out``;
        return the read and the inputs the DACs clipped."""
        scale, clipped = self._normalise(inputs)
        raw = path.read(inputs, scale)
        codes = raw.codes.mul_(self._rescale)
        torch.sum(codes, dim=0, out=out)
        if scale is not None:
            out.mul_(scale)
        return raw, clipped

    def _disturb(self, codes: FloatArray) -> int:
        """Read disturb of the DAC codes read (n_r, P·B, R) on every tile; the read path is
        rebuilt if a device moved. Returns the devices moved."""
        moved = False
        for n, (rs, row) in enumerate(zip(self.row_slices, self.tiles, strict=True)):
            block = codes[n, :, : rs.stop - rs.start]
            for tile in row:
                moved |= tile.disturb(block)
        if moved:
            self._prepare_read()
        return sum(tile.take_disturbed() for row in self.tiles for tile in row)

    def _normalise(self, inputs: torch.Tensor) -> tuple[torch.Tensor | None, int]:
        """The per-sample scale (B, 1) that takes inputs into [−1, 1] (``None`` without input
        scaling: inputs beyond it are clipped in place) and the number of inputs the DACs
        clip."""
        if self.config.input_scaling == "abs_max":
            scale = inputs.abs().amax(dim=1, keepdim=True)
            if not self.has_bias:  # with a bias input of 1 the scale is >= 1
                scale[scale == 0] = 1.0
            return scale, 0
        clipped = count_clipped(inputs)
        if clipped:
            inputs.clamp_(-1.0, 1.0)
        return None, clipped * len(self.col_slices)

    def _charge(
        self,
        ledger: Ledger,
        batch: int,
        reads: NDArray[np.int64],
        array_energy_j: float,
        counts: tuple[int, int, int, int],
    ) -> None:
        """Charge the layer's reads (``reads`` per tile, row-major) and digital work; counts
        are the DAC-clipped inputs, TIA- and ADC-saturated outputs and disturbed devices."""
        if np.all(reads == batch):  # one read per sample on every tile
            energy, time, conversions = self._per_sample
            energy, time = batch * energy, batch * time
            conversions = [batch * n for n in conversions]
        else:
            energy, time, conversions = self._read_bill(batch, reads)
        energy[_ARRAY] += array_energy_j
        ledger.add(energy, time, read_events(*conversions, *counts))
