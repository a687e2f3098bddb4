"""Configurations of crossbar tiles: the array (:class:`CrossbarConfig`) composed with the
mapping and the peripherals into :class:`TileConfig` (after IBM aihwkit's configs layer).

Re-exported by :mod:`accel.crossbar`, whose docstring describes the non-idealities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from accel.device import DeviceParams, Variation
from accel.digital import DigitalConfig
from accel.irdrop import IR_DROP_SOLVERS
from accel.mapping import MappingConfig
from accel.peripherals import ADCConfig, DACConfig, TIAConfig
from accel.programming import WriteVerifyConfig
from accel.readpath import DTYPES
from memcosim.checks import NONNEGATIVE, UNIT_INTERVAL, Bounds, check

FloatArray = NDArray[np.float64]

#: Programming strategies.
PROGRAMMING_METHODS = ("ideal", "write_verify")
#: How inputs are scaled into the DAC's range.
INPUT_SCALINGS = ("abs_max", "none")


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
    spare_cols : int
        Spare differential pairs per tile [-] (default 0: none). Each tile gets
        ``rows``×2·``spare_cols`` more devices of the same chip (their own variation and
        stuck-at faults, drawn at the same rates after the main array's) and a column switch
        matrix that can route any spare pair to any column's TIA and ADC. After the march
        test, the columns whose fault-aware residual error Σ_i (ΔG_ij,stored − ΔG_ij)² is
        largest are moved onto the spares that hold them best (:meth:`AnalogTile._program`).
        Needs ``fault_aware`` (the choice uses the same defect knowledge). Redundant cells
        against stuck-at faults follow Xia et al., "Stuck-at fault tolerance in RRAM
        computing systems", IEEE JETCAS 8(1), 102-115, 2018 (redundancy schemes beside a
        fault-tolerant mapping); the column granularity and the selection rule are ours.
    r_line_ohm : float
        Wire resistance of one segment between adjacent cells (and from the driver and to the
        TIA) [Ω]; 0 (default) is ideal wires.
    ir_drop : str
        ``"exact"`` (direct nodal solve, default) or ``"approx"`` (first order; refuses
        drops where it would err by more than ~1 %) when ``r_line_ohm > 0``; see
        :mod:`accel.irdrop`.
    ir_compensation_passes : int
        Passes of model-based IR-drop compensation after every programming (default 0:
        none; nothing to do at ``r_line_ohm = 0``). Each pass solves the tile's network
        from the conductances its devices hold (what write-verify's reads of each device
        alone find) and the design's ``r_line_ohm``, and re-programs every pair toward
        command + (ΔG_wanted − ΔG_effective) (:meth:`AnalogTile._compensate_ir_drop`;
        Liu et al., "Reduction and IR-drop compensations techniques for reliable
        neuromorphic computing systems", ICCAD 2014, pre-distort the programmed
        conductances the same way). Each pass's write-verify is charged as programming.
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
    spare_cols: int = 0
    r_line_ohm: float = 0.0
    ir_drop: str = "exact"
    ir_compensation_passes: int = 0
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
            check(name, getattr(self, name), NONNEGATIVE)
        check("stuck_on_rate", self.stuck_on_rate, UNIT_INTERVAL)
        check("stuck_off_rate", self.stuck_off_rate, UNIT_INTERVAL)
        if self.stuck_on_rate + self.stuck_off_rate > 1:
            raise ValueError("stuck_on_rate + stuck_off_rate must be <= 1")
        check("spare_cols", self.spare_cols, Bounds(int, lo=0))
        check("ir_compensation_passes", self.ir_compensation_passes, Bounds(int, lo=0, hi=100))
        if self.spare_cols and not self.fault_aware:
            raise ValueError(
                "spare_cols > 0 needs fault_aware=True (spares are chosen from the march test)"
            )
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
        Floating-point type of the read path, ``"float64"`` (default: exact
        to rounding, as the characterisation studies and ideal-converter references need)
        or ``"float32"`` (faster products and draws; ``benchmarks/bench_crossbar.py`` times
        both). float32 rounding (~1e-7 relative) moves an ADC output by one code where a
        value lies that close to a decision threshold; the array energy is summed per sample
        in float32 (~1e-6 relative). Programming, conductances and the rest of the ledger
        stay float64.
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
