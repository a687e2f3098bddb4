"""A whole weight matrix (and bias) on as many tiles as it needs, read as one batch per layer.

Re-exported by :mod:`accel.crossbar`, whose docstring describes the non-idealities.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from accel.ledger import Ledger
from accel.mapping import map_weights
from accel.readkernel import copy_finite
from accel.readpath import Read, ReadPath, abs_max_scale, count_clipped, noise_generator
from accel.tile import _DIGITAL, AnalogTile
from accel.tileconfig import TileConfig

#: Read bills kept per layer (:meth:`TiledCrossbar._charge`): distinct (batch, reads per row
#: block) pairs beyond it are computed on every read.
_BILLS_KEPT = 256

FloatArray = NDArray[np.float64]

#: A read's energy and time by component [J], [s] (the array's energy left out) and its array
#: reads, DAC and ADC conversions and column outputs (:meth:`TiledCrossbar._read_bill`).
_Bill = tuple[FloatArray, FloatArray, tuple[int, int, int, int]]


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
        self._dtype = np.dtype(self.config.dtype)
        self._inputs = np.zeros((0, self.n_rows), dtype=self._dtype)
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
        self._rescale = (self.read_path.unit_a[:, None, :] * to_weight).astype(self._dtype)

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
        self._bills: dict[tuple[int, ...], _Bill] = {}

    def _read_bill(self, batch: int, reads: NDArray[np.int64]) -> _Bill:
        """Energy [J] and critical-path time [s] by component of ``reads`` per tile (row-major)
        for ``batch`` samples, the array energy left out, and the array reads, DAC and ADC
        conversions and column outputs (:data:`accel.ledger.READ_EVENTS`)."""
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

    def reset_adc_ranges(self) -> None:
        """Every tile's ADC full scales back to the uncalibrated range of its present
        programming (:meth:`AnalogTile.reset_adc_range`), and the rescaling rebuilt."""
        for row in self.tiles:
            for tile in row:
                tile.reset_adc_range()
        self._prepare_read()

    def matvec(self, x: ArrayLike, ledger: Ledger | None = None) -> FloatArray:
        """y = W·x + b through the tiles for a batch x (B, n_in); charges the ledger.

        Returns y (B, n_out) in the read path's dtype; see :meth:`run` for what is charged.
        """
        ledger = ledger if ledger is not None else self.ledger
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_in:
            raise ValueError(f"x must have shape (B, {self.n_in}), got {x.shape}")
        inputs = self.input_buffer(x.shape[0])
        if not copy_finite(x, inputs):
            raise ValueError("x must be finite (no NaN or inf)")
        out = np.empty((x.shape[0], self.n_out), dtype=self._dtype)
        self.run(inputs, ledger, out)
        return out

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
        blocks = self.read_path.blocks(codes)
        for n, row in enumerate(self.tiles):
            block = blocks[n].astype(float)
            phases = [block[:batch]]
            if negative is not None:
                phases.append(block[batch:][negative[:, n]])
            for tile in row:
                tile.calibrate_adc(phases, percentile)
        self._prepare_read()
        out = np.empty((batch, self.n_out), dtype=self._dtype)
        self._forward(self._read_path(noise=False), self._padded(x), out)
        return out.astype(float)

    def _padded(self, x: FloatArray) -> FloatArray:
        """A fresh (B, n_rows) input array of ``x`` (B, n_in), bias column 1."""
        inputs = np.zeros((x.shape[0], self.n_rows), dtype=self._dtype)
        inputs[:, : self.n_in] = x
        if self.has_bias:
            inputs[:, self.n_rows - 1] = 1.0
        return inputs

    @property
    def adc_calibrated(self) -> bool:
        """Whether every tile's ADC range has been calibrated (:meth:`calibrate_adc`)."""
        return all(tile.adc_calibrated for row in self.tiles for tile in row)

    def input_buffer(self, batch: int) -> FloatArray:
        """The layer's (B, n_rows) input array for :meth:`run`: x in columns [0, n_in), the
        bias column (n_rows − 1) set to 1.

        One array per layer, kept between calls of the same batch size (and overwritten by
        each): large fresh arrays would cost page faults on every call.
        """
        if self._inputs.shape[0] != batch:
            self._inputs = np.zeros((batch, self.n_rows), dtype=self._dtype)
            if self.has_bias:
                self._inputs[:, self.n_rows - 1] = 1.0
        return self._inputs

    def run(self, inputs: FloatArray, ledger: Ledger, out: FloatArray, relu: bool = False) -> None:
        """The layer without input checks: y = W·x + b into ``out`` (max(y, 0) with
        ``relu``, the digital ReLU of a hidden layer, which the caller charges); charges
        ``ledger``.

        Parameters
        ----------
        inputs : ndarray, shape (B, n_rows)
            Finite inputs x laid out as :meth:`input_buffer` gives them (without input
            scaling, clipped to [−1, 1] in place).
        ledger : Ledger
            Charged with every tile's reads (dac, array, tia, adc energy, the slowest tile's
            time, event counters) and the digital unit's work (see ``_prepare_costs``).
        out : ndarray, shape (B, >= n_out)
            Receives y in its first n_out columns, the others left as they are (such as the
            next layer's :meth:`input_buffer`, whose last column is its bias input).
        """
        raw, clipped = self._forward(self.read_path, inputs, out, relu)
        disturbed = 0
        if self.config.crossbar.read_disturb:
            disturbed = self._disturb(self.read_path.blocks(raw.dac_codes))
        counts = (clipped, raw.tia_saturated, raw.adc_saturated, disturbed)
        self._charge(ledger, inputs.shape[0], raw.reads, raw.energy_j, counts)

    def _forward(
        self, path: ReadPath, inputs: FloatArray, out: FloatArray, relu: bool = False
    ) -> tuple[Read, int]:
        """Normalise, read through ``path``, rescale and sum the row blocks into ``out``
        (with ``relu``, max(·, 0) of them); return the read and the inputs the DACs
        clipped."""
        if self.config.input_scaling == "abs_max":
            return path.read(inputs, None, self._rescale, out, abs_max=True, relu=relu), 0
        scale, clipped = self._normalise(inputs)
        return path.read(inputs, scale, self._rescale, out, relu=relu), clipped

    def _disturb(self, codes: list[FloatArray]) -> int:
        """Read disturb of the DAC codes read, per row block (P·B, r_n), on every tile; the
        read path is rebuilt if a device moved. Returns the devices moved."""
        moved = False
        for block, row in zip(codes, self.tiles, strict=True):
            for tile in row:
                moved |= tile.disturb(block)
        if moved:
            self._prepare_read()
        return sum(tile.take_disturbed() for row in self.tiles for tile in row)

    def _normalise(self, inputs: FloatArray) -> tuple[FloatArray | None, int]:
        """The per-sample scale (B, 1) that takes inputs into [−1, 1] (``None`` without input
        scaling: inputs beyond it are clipped in place) and the number of inputs the DACs
        clip."""
        if self.config.input_scaling == "abs_max":
            return abs_max_scale(inputs), 0
        clipped = count_clipped(inputs)
        if clipped:
            np.clip(inputs, -1.0, 1.0, out=inputs)
        return None, clipped * len(self.col_slices)

    def _charge(
        self,
        ledger: Ledger,
        batch: int,
        reads: NDArray[np.int64],
        array_energy_j: float,
        counts: tuple[int, int, int, int],
    ) -> None:
        """Charge the layer's reads (``reads`` per tile of each row block) and digital work;
        counts are the DAC-clipped inputs, TIA- and ADC-saturated outputs and disturbed
        devices."""
        # The bill of a batch size and reads per row block recurs from read to read (at
        # batch 1 with two phases there are 2^n_r of them): kept, up to _BILLS_KEPT.
        key = (batch, *reads.tolist())
        bill = self._bills.get(key)
        if bill is None:
            bill = self._read_bill(batch, np.repeat(reads, len(self.col_slices)))
            if len(self._bills) < _BILLS_KEPT:
                self._bills[key] = bill
        energy, time, conversions = bill
        clipped, tia_saturated, adc_saturated, disturbed = counts
        events = (*conversions, clipped, tia_saturated, adc_saturated)
        ledger.add_read(energy, time, events, array_energy_j, disturbed)
