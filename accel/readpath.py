"""The read of a layer's tiles in converter codes: one batched product per layer.

:class:`ReadPath` is built once per programming state of a layer
(:class:`accel.crossbar.TiledCrossbar`) or of one tile (:class:`accel.crossbar.AnalogTile`,
a grid of one). Tiles that share word lines (one row block) are laid side by side, so a layer
of n_r row blocks of R rows is one stack ``[n_r, R, n_out]`` (a shorter last block, such as a
bias row alone, is multiplied on its own beside it rather than padded), and a read of the
whole layer is one stacked :func:`numpy.matmul`. The DAC step, the TIA gain
and the ADC step are folded into the stack, so that a read of DAC codes c (word-line voltages
v = Δv·c) is, in ADC codes of column j of row block n::

    a_nbj = Σ_i c_nbi·M_nij,                  M_ij = Δv·ΔG_ij/u_j
    a_nbj += z_nbj·√(Σ_i c_nbi²·Q_nij),       Q_ij = (σ·Δv/u_j)²·(G⁺_ij² + G⁻_ij²)   (exact)
    a_nbj += z'_nbj·s_j,                      s_j = σ_out·v_max·(G_max − G_min)/u_j  (output)
    a_nbj ← round(clip(a_nbj, −L_j, L_j))

whose current is u_j = V_fs,j/(R_f·n_adc) [A] per code (the full scale V_fs,j/R_f when the ADC
is ideal, and 1 A for a column whose full scale is zero); ΔG = G⁺ − G⁻ (or the pair difference
of the IR-drop transfer matrix), z, z' ~ N(0, 1) per output and read, and
L_j = min(V_fs,j, V_swing)/(R_f·u_j) the tighter of the TIA swing and the ADC full scale. That
is :func:`accel.peripherals.tia_convert` followed by :func:`accel.peripherals.adc_convert`
applied to I = v·ΔG + noise, with their scalings done once at programming instead of on every
read (``tests/accel`` checks the two against each other, and against a numpy reference of
the per-tile read).

Read-noise models (both off by default; they add when both are on):

* ``exact`` — ``CrossbarConfig.read_sigma_c2c`` = σ: every cell's conductance fluctuates per
  read by δG ~ N(0, σ·G), independently. The column current's noise is then exactly Gaussian,
  Var(I_j) = σ²·Σ_i v_i²·(G⁺_ij² + G⁻_ij²), so it is drawn per output from one more batched
  product (of c² with Q) instead of per cell: the same distribution at a fraction of the cost.
* ``output`` — ``CrossbarConfig.out_noise`` = σ_out: one Gaussian per output and read, of
  constant standard deviation σ_out·v_max·(G_max − G_min) [A] (the current of one full-scale
  weight under a full-scale input), added before the ADC, whatever the input. This is the
  output noise of IBM aihwkit's ``TorchInferenceRPUConfig`` (``forward.out_noise``, in units of
  the output of a full-scale weight and input; Rasch et al., "A flexible and fast PyTorch
  toolkit for simulating training and inference on analog crossbar arrays", AICAS 2021): no
  product, one draw per output.

A pre-drawn pool of normals reused across reads (cheaper than fresh draws) is not offered:
a pool of P values makes reads whose windows overlap correlated and reads a pool apart
identical, which no per-read model has.

Normals are counter-based (:mod:`accel.normals`: Philox4x32-10 and a float32 Box–Muller
transform, compiled): the normal of an output is a function of the read's 64-bit key, its row
and column and its noise stream (0 the exact noise's, 1 the output noise's), and the key is the
one draw a read takes from its ``torch.Generator`` (:func:`noise_generator`; a read without
noise draws nothing). The compiled output pass computes a block of rows' normals just before
it uses them, and the stacked path has the same values filled into a float32
``[n_r, P·B, n_out]`` buffer (:func:`accel.normals.fill_normals`), so both paths read the same
noise (a float64 read promotes the float32 normals: their own rounding, ~6e-8 relative, far
below any read-noise σ). The products are numpy's stacked BLAS products on arrays kept per
batch size: one stacked product per layer keeps the Python work per layer, not per tile. What
comes before and after them is compiled (:mod:`accel.readkernel`, numba): batches of up to
:data:`accel.readkernel.SMALL_BATCH` samples, where per-call overhead rather than arithmetic
sets the time, are read whole by one call (:func:`accel.readkernel.read_small`, the products
as loops); larger ones by :func:`accel.readkernel.convert_inputs` (DAC codes, their squares,
the array energy), the BLAS products, and :func:`accel.readkernel.convert_outputs` (noise,
saturation, clipping, rounding, phase subtraction, rescaled partial sums and the hidden
layers' ReLU in one pass over the outputs). Both are the equations below in the same order,
with the same draws. With :data:`FUSED` off — and always for a bit-serial DAC — large batches
take numpy's element-wise passes instead (the stacked path, :meth:`ReadPath.read`'s own code,
which the tests hold the compiled passes to).

Clipping is checked first against the tightest limit of the layer, min L_j, and the TIA and ADC
limits are only compared column by column when some output exceeds it; the counts are the
same. An output counts as saturated when it exceeds a limit by more than the rounding bound of
its r-term sum, r·eps relative (1.5e-5 for 128 rows in float32): reaching full scale exactly —
which the worst-case input of a calibrated ADC does — is not saturation.

The array energy of a read is t_read·Σ_b Σ_i v_bi²·Σ_k G_ik (or t_read·Σ_b v_bᵀ·S·v_b with the
source matrix S of a resistive network, in float64), the sums over k taken over every device of
the row block's tiles. The stacked path sums it per sample in the read's dtype (float32: within
~1e-6 relative) and over the batch in float64; the compiled passes sum Σ_b c_bi² per array row
in float64 (exact for integer DAC codes) and weight those by the rows' Σ_k G_ik. With a
bit-serial DAC the m per-bit reads each drive 0 or
±v_max = ±Δv·(2^m − 1), so the energy is t_read·v_max²·Σ_b Σ_i popcount(|c_bi|)·Σ_k G_ik (or
Σ over the bits of the pulse patterns' pᵀ·S·p); the read's numerics stay those of one multi-bit
read (see :mod:`accel.peripherals`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from numpy.typing import NDArray

from accel.normals import fill_normals
from accel.peripherals import DACConfig
from accel.readkernel import (
    EXACT_STREAM,
    OUTPUT_STREAM,
    SMALL_BATCH,
    convert_inputs,
    convert_outputs,
    read_small,
)

FloatArray = NDArray[np.float64]

#: Floating-point types of the read path (``TileConfig.dtype``).
DTYPES = ("float64", "float32")

#: Whether batches of more than :data:`accel.readkernel.SMALL_BATCH` samples are read with
#: the compiled passes of :mod:`accel.readkernel` around the BLAS products (``True``) or with
#: numpy's element-wise passes (``False``: the stacked path, which bit-serial DACs always
#: take, and which the tests hold the compiled passes to).
FUSED = True


def noise_generator(rng: np.random.Generator) -> torch.Generator:
    """A ``torch.Generator`` for read noise, seeded from a child of ``rng``.

    Spawning a child (:meth:`numpy.random.Generator.spawn`) leaves ``rng``'s own stream
    untouched, so programming and fault draws are what they would be without read noise;
    the same seed gives the same generator.
    """
    child = rng.spawn(1)[0]
    return torch.Generator().manual_seed(int(child.integers(2**63)))


def abs_max_scale(x: FloatArray, scratch: FloatArray | None = None) -> FloatArray:
    """The per-sample input scale s_b = max_i |x_bi| (B, 1) that takes x into [−1, 1]; 1 for
    an all-zero sample (a layer's bias input of 1 makes s_b >= 1). ``scratch`` (x's shape
    and dtype), if given, receives |x|."""
    scale = np.abs(x, out=scratch).max(axis=1, keepdims=True)
    scale[scale == 0] = 1.0
    return scale


def count_clipped(x_norm: FloatArray) -> int:
    """Number of normalised inputs beyond [−1, 1] (what the DACs clip)."""
    if x_norm.size == 0 or (x_norm.min() >= -1.0 and x_norm.max() <= 1.0):
        return 0
    return int(np.count_nonzero(np.abs(x_norm) > 1.0))


class Conversion(NamedTuple):
    """The converters of one tile's read, as a :class:`ReadPath` needs them."""

    dac_step_v: float
    """Δv, the voltage of one DAC code [V] (v_max for an ideal DAC)."""
    r_f_ohm: float
    """TIA feedback resistance [Ω]."""
    tia_v_swing: float
    """TIA output swing [V]."""
    adc_v_fs: FloatArray
    """ADC full scale per column [V]."""
    adc_codes: int | None
    """ADC codes per sign, ``None`` for an ideal ADC."""
    dac_serial_bits: int = 0
    """Bits m of a bit-serial DAC (one array read of ±v_max pulses per bit), 0 for a
    multi-bit DAC; changes the array energy only."""


def code_current_a(conversion: Conversion) -> FloatArray:
    """Current of one ADC code per column, u_j = V_fs,j/(R_f·n_adc) [A] (V_fs,j/R_f for an
    ideal ADC, 1 A for a column whose full scale is zero), shape (c,)."""
    v_fs = np.asarray(conversion.adc_v_fs, dtype=float)
    per_code = v_fs / conversion.r_f_ohm / (conversion.adc_codes or 1)
    return np.where(v_fs > 0, per_code, 1.0)


class TileBlock(NamedTuple):
    """What a :class:`ReadPath` needs of one tile's programming state."""

    dg_s: FloatArray
    """Differential conductance (r, c) the read applies, I = v @ dg_s [S]."""
    g_sq_s2: FloatArray
    """G⁺² + G⁻² per pair (r, c) [S²] (the exact read-noise variance per unit σ²·v²)."""
    g_row_sum_s: FloatArray
    """Σ_k G_ik over the row's 2c devices (r,) [S] (ideal wires)."""
    source_s: FloatArray | None
    """Source matrix (r, r) of a resistive network [S] (line resistance), replacing
    ``g_row_sum_s`` for the energy; ``None`` with ideal wires."""
    conversion: Conversion
    read_sigma: float
    """Relative read noise σ per cell [-] (``exact`` model); 0 for none."""
    out_sigma_a: float
    """Standard deviation of the noise per output [A] (``output`` model); 0 for none."""


class Read(NamedTuple):
    """One read of a batch through a :class:`ReadPath`, before the ledger."""

    codes: FloatArray
    """ADC output (n_r, B, n_out) in codes of each column, the phases of a two-phase DAC
    subtracted; times :attr:`ReadPath.unit_a` it is [A]. Valid until the next read."""
    reads: NDArray[np.int64]
    """Input phases read by every tile of each row block (n_r,): B, plus the second phases of
    the samples with a negative input on the block's rows."""
    energy_j: float
    """Array energy of the read [J]."""
    tia_saturated: int
    """Outputs beyond the TIA swing."""
    adc_saturated: int
    """Outputs beyond the ADC full scale (that the TIA let through)."""
    dac_codes: list[FloatArray]
    """The DAC codes read, as :meth:`ReadPath.dac` gives them (:meth:`ReadPath.blocks`: per
    row block, (P·B, r_n), the phases one after another)."""


class _Workspace(NamedTuple):
    """Arrays a read writes into, kept between reads of the same batch size."""

    stack: FloatArray
    squares: FloatArray
    tail: FloatArray | None
    tail_squares: FloatArray | None
    out_full: FloatArray
    spread: FloatArray
    normals: NDArray[np.float32]
    """The stacked path's normals (:func:`accel.normals.fill_normals`)."""
    out: FloatArray
    scale: FloatArray


class _KernelArrays(NamedTuple):
    """What the kernels of :mod:`accel.readkernel` read of a :class:`ReadPath`, and the
    small arrays they write, made once per programming state."""

    codes_per_sign: float
    signal_full: FloatArray
    signal_tail: FloatArray
    variance_full: FloatArray
    variance_tail: FloatArray
    out_sigma: FloatArray
    limits: FloatArray
    row_energy: FloatArray
    source: FloatArray
    code_sums: FloatArray
    no_scale: FloatArray
    empty_2d: FloatArray
    empty_3d: FloatArray
    reads: NDArray[np.int64]


class ReadPath:
    """The precomputed read of a grid of tiles (see the module docstring for the equations).

    Parameters
    ----------
    blocks : sequence of sequence of TileBlock
        ``blocks[n][j]``: the tile of row block n and column block j. The tiles of a row block
        have the same rows; those of a column block the same columns.
    dac : accel.peripherals.DACConfig
        The word-line DACs (codes per sign, signed scheme).
    t_read_s : float
        Read pulse width [s].
    dtype : str
        ``"float32"`` or ``"float64"``, the floating-point type of the read.
    generator : torch.Generator
        Source of read noise.

    Attributes
    ----------
    rows : int
        R, the rows of every row block but a shorter last one.
    n_rows : int
        Rows of all row blocks: inputs are laid out (B, n_rows).
    unit_a : ndarray, shape (n_r, n_out)
        Current of one ADC code per column of each row block's tiles, u_j [A].
    """

    def __init__(
        self,
        blocks: Sequence[Sequence[TileBlock]],
        dac: DACConfig,
        t_read_s: float,
        dtype: str,
        generator: torch.Generator,
    ) -> None:
        self.dtype = np.dtype(dtype)
        self.generator = generator
        self.dac_codes_per_sign = dac.codes
        self.two_phase = dac.dac_signed != "bipolar"
        first = blocks[0][0]
        n_blocks = len(blocks)
        row_counts = [row[0].dg_s.shape[0] for row in blocks]
        col_counts = [block.dg_s.shape[1] for block in blocks[0]]
        self.rows = max(row_counts)
        self.n_rows = sum(row_counts)
        self.n_blocks, self.n_out = n_blocks, sum(col_counts)
        shape = (n_blocks, self.rows, self.n_out)
        signal, variance = np.zeros(shape), np.zeros(shape)
        unit = np.ones((n_blocks, self.n_out))
        clip, tia_limit, adc_limit = (np.zeros((n_blocks, 1, self.n_out)) for _ in range(3))
        out_sigma = np.zeros((n_blocks, 1, self.n_out))
        row_energy = np.zeros((n_blocks, self.rows))
        source = np.zeros((n_blocks, self.rows, self.rows)) if first.source_s is not None else None
        self.serial_bits = int(first.conversion.dac_serial_bits)
        dv = first.conversion.dac_step_v
        pulse_v = dv * (2**self.serial_bits - 1) if self.serial_bits else dv
        energy_scale = t_read_s * pulse_v**2
        eps = float(np.finfo(self.dtype).eps)
        for n, row in enumerate(blocks):
            r = row_counts[n]
            start = 0
            for block in row:
                cols = slice(start, start + block.dg_s.shape[1])
                start = cols.stop
                conv = block.conversion
                v_fs = np.asarray(conv.adc_v_fs, dtype=float)
                u = code_current_a(conv)
                unit[n, cols] = u
                signal[n, :r, cols] = block.dg_s * (dv / u)
                variance[n, :r, cols] = block.g_sq_s2 * (block.read_sigma * dv / u) ** 2
                out_sigma[n, 0, cols] = block.out_sigma_a / u
                # A sum of r terms carries a rounding error of up to r·eps relative: an
                # output within that of a limit has reached it, not exceeded it (a calibrated
                # ADC's worst-case input reaches its full scale exactly).
                slack = 1.0 + r * eps
                swing, r_f = conv.tia_v_swing, conv.r_f_ohm
                tia_limit[n, 0, cols] = swing / r_f / u * slack
                adc_limit[n, 0, cols] = np.where(v_fs < swing, v_fs / r_f / u, math.inf) * slack
                clip[n, 0, cols] = np.minimum(v_fs, swing) / r_f / u
                row_energy[n, :r] += np.asarray(block.g_row_sum_s) * energy_scale
                if source is not None:
                    assert block.source_s is not None  # the tiles share the first one's config
                    source[n, :r, :r] += block.source_s * energy_scale
        self.unit_a = unit
        self.quantise = first.conversion.adc_codes is not None
        # A shorter last row block (a layer's bias row, say) is multiplied on its own rather
        # than padded to R rows: padding would cost passes and products over zeros.
        self.tail_rows = row_counts[-1] if n_blocks > 1 and row_counts[-1] < self.rows else 0
        self._full_blocks = n_blocks - (1 if self.tail_rows else 0)
        self.signal = self._split(signal.astype(self.dtype))
        """The stack M (n_r, R, n_out) [codes per DAC code] (with a short last block, the
        full blocks' stack and the last block's (r, n_out) matrix)."""
        self.variance = self._split(variance.astype(self.dtype)) if variance.any() else None
        """The stack Q, split as :attr:`signal`; ``None`` without ``exact`` read noise."""
        self.out_sigma = out_sigma.astype(self.dtype) if out_sigma.any() else None
        """s_j (n_r, 1, n_out) [codes], ``None`` without ``output`` read noise."""
        self.clip = clip.astype(self.dtype)
        self.tia_limit, self.adc_limit = tia_limit.astype(self.dtype), adc_limit.astype(self.dtype)
        self._adc_clips = bool(np.isfinite(adc_limit).any())
        self.safe_limit = float(min(tia_limit.min(), adc_limit.min(), clip.min()))
        """No output with |a| <= this saturates or clips [codes]."""
        self.row_energy = row_energy
        # Row energies as the parts of :meth:`dac` read them: (F, R, 1) and (r, 1).
        self._row_energy = self._split(row_energy.astype(self.dtype)[:, :, None])
        self.source = (
            None if source is None else [source[n, :r, :r] for n, r in enumerate(row_counts)]
        )
        self._workspace: _Workspace | None = None
        self._magnitudes = np.empty((0, self.n_rows), self.dtype)  # |x| of a large batch
        self._one_read = np.ones(n_blocks, dtype=np.int64)
        self._key_draw = torch.empty(1, dtype=torch.int64)
        self._key_view = self._key_draw.numpy()
        self._kernel_arrays = self._small_batch_arrays(variance, out_sigma, source)

    def _small_batch_arrays(
        self, variance: FloatArray, out_sigma: FloatArray, source: FloatArray | None
    ) -> _KernelArrays:
        """The constant arrays of the kernels of :mod:`accel.readkernel` (empty: term off)."""
        empty, empty_2d = np.zeros((0, 0, 0), self.dtype), np.zeros((0, 0), self.dtype)
        full, tail = self.signal
        var_full, var_tail = self.variance if self.variance is not None else (empty, None)
        return _KernelArrays(
            codes_per_sign=float(self.dac_codes_per_sign or 0),
            signal_full=full,
            signal_tail=tail if tail is not None else empty_2d,
            variance_full=var_full,
            variance_tail=var_tail if var_tail is not None else empty_2d,
            out_sigma=out_sigma.astype(self.dtype) if self.out_sigma is not None else empty,
            limits=np.stack([self.tia_limit[:, 0], self.adc_limit[:, 0], self.clip[:, 0]]),
            row_energy=self.row_energy,
            source=source if source is not None else np.zeros((0, 0, 0)),
            code_sums=np.zeros((self.n_blocks, self.rows)),
            no_scale=np.zeros((0, 1), self.dtype),
            empty_2d=empty_2d,
            empty_3d=empty,
            reads=np.zeros(self.n_blocks, dtype=np.int64),
        )

    def _split(self, stack: FloatArray) -> tuple[FloatArray, FloatArray | None]:
        if not self.tail_rows:
            return stack, None
        return np.ascontiguousarray(stack[:-1]), np.ascontiguousarray(stack[-1, : self.tail_rows])

    def _buffers(self, phases: int, batch: int) -> _Workspace:
        """Arrays a read of ``phases``·``batch`` rows writes into, kept between reads of the
        same size: freshly allocated large arrays cost page faults on every call."""
        ws = self._workspace
        rows = phases * batch
        if ws is None or ws.stack.shape[1] != rows or ws.out.shape[1] != batch:
            n, r, c = self.n_blocks, self.rows, self.n_out
            full, tail = (self._full_blocks, rows, r), (rows, self.tail_rows)
            ws = _Workspace(
                stack=np.zeros(full, self.dtype),
                squares=np.zeros(full, self.dtype),
                tail=np.zeros(tail, self.dtype) if self.tail_rows else None,
                tail_squares=np.zeros(tail, self.dtype) if self.tail_rows else None,
                out_full=np.zeros((n, rows, c), self.dtype),
                spread=np.zeros((n, rows, c), self.dtype),
                normals=np.zeros((n, rows, c), np.float32),
                out=np.zeros((n, batch, c), self.dtype),
                scale=np.ones((batch, 1), self.dtype),
            )
            self._workspace = ws
        return ws

    def _parts(self, x: FloatArray) -> list[FloatArray]:
        """Views of x (B', n_rows): the full row blocks (F, B', R) and the short last block
        (B', r), if any."""
        full = self._full_blocks * self.rows
        parts = [x[:, :full].reshape(x.shape[0], self._full_blocks, self.rows).transpose(1, 0, 2)]
        if self.tail_rows:
            parts.append(x[:, full:])
        return parts

    def dac(
        self, x: FloatArray, scale: FloatArray | None = None
    ) -> tuple[list[FloatArray], NDArray[np.bool_] | None]:
        """DAC codes of inputs x (B, n_rows) over their scale, x̂ = x/scale ∈ [−1, 1]:
        round(n·x̂), or x̂ if ideal, per row block (P·B, r_n), as the products read them.

        A bipolar DAC converts x̂, one phase (P = 1). A two-phase DAC converts x̂⁺ =
        max(x̂, 0) and x̂⁻ = max(−x̂, 0), the second B rows (P = 2), when some input is
        negative (one phase otherwise). ``x`` is left as it is; the codes are valid until
        the next read. Returns the codes and, for two phases, which samples have a negative
        input on each row block's rows, (B, n_r) (else ``None``).
        (:func:`accel.peripherals.dac_convert` is the same conversion to volts, code·Δv.)

        Parameters
        ----------
        x : ndarray, shape (B, n_rows)
            Inputs.
        scale : ndarray, shape (B, 1), optional
            Per-sample scale (``None``: x is already in [−1, 1]).
        """
        batch = x.shape[0]
        sources = self._parts(x)
        phases = 1
        negative = None
        if self.two_phase and bool((x < 0).any()):
            phases = 2
            negative = np.concatenate(
                [(sources[0] < 0).any(axis=2).T]
                + [(tail < 0).any(axis=1, keepdims=True) for tail in sources[1:]],
                axis=1,
            )
        ws = self._buffers(phases, batch)
        targets = [ws.stack] if ws.tail is None else [ws.stack, ws.tail]
        for source, target in zip(sources, targets, strict=True):
            first = target[..., :batch, :]
            if scale is not None:
                np.divide(
                    source, scale.reshape(1, batch, 1) if source.ndim == 3 else scale, out=first
                )
            else:
                first[...] = source
            if negative is not None:
                second = target[..., batch:, :]
                np.negative(first, out=second)
                np.maximum(first, 0.0, out=first)
                np.maximum(second, 0.0, out=second)
            if self.dac_codes_per_sign is not None:
                target *= self.dac_codes_per_sign
                np.rint(target, out=target)
        return targets, negative

    def blocks(self, codes: list[FloatArray]) -> list[FloatArray]:
        """Codes of :meth:`dac` per row block n, (P·B, r_n)."""
        return [*codes[0], *codes[1:]]

    def product(
        self,
        codes: list[FloatArray],
        matrices: tuple[FloatArray, FloatArray | None],
        out: FloatArray,
        single_row: bool = True,
    ) -> FloatArray:
        """Σ_i c_nbi·m_nij for every row block n of codes from :meth:`dac` into ``out``
        (n_r, P·B, n_out); with ``single_row`` False, a last row block of one row (a bias row
        alone) is left out, for :func:`accel.readkernel.convert_outputs` to multiply where it
        uses it."""
        full, tail = matrices
        if tail is None:
            return np.matmul(codes[0], full, out=out)
        np.matmul(codes[0], full, out=out[:-1])
        if self.tail_rows == 1:  # the broadcast product: BLAS computes it several times slower
            if single_row:
                np.multiply(codes[1], tail, out=out[-1])
        else:
            np.matmul(codes[1], tail, out=out[-1])
        return out

    def read(
        self,
        x: FloatArray,
        scale: FloatArray | None = None,
        rescale: FloatArray | None = None,
        out: FloatArray | None = None,
        abs_max: bool = False,
        relu: bool = False,
    ) -> Read:
        """Read inputs x (B, n_rows) over their scale (B, 1) (:meth:`dac`): ADC codes
        (n_r, B, n_out), energy and counts. The codes are valid until the next read.

        With ``abs_max`` the scale is each sample's largest magnitude (:func:`abs_max_scale`;
        ``scale`` is then ignored).

        With ``rescale`` k (n_r, 1, n_out), the codes' factor to the layer's output, the
        layer's output y_bj = s_b·Σ_n a_nbj·k_nj is written into the first n_out columns of
        ``out`` (B, ≥ n_out), its other columns left as they are (the returned codes may then
        hold a_nbj·k_nj instead); give both or neither. With ``relu`` ``out`` receives
        max(y_bj, 0) instead (the digital ReLU of a hidden layer). A C-contiguous ``out``
        is written a row at a time in vectors: a network gives each layer the next layer's
        whole input array, not a view of its columns.

        Batches of up to :data:`accel.readkernel.SMALL_BATCH` samples are read by one
        compiled call (:func:`accel.readkernel.read_small`, the same equations) unless the
        DAC is bit-serial."""
        if (rescale is None) != (out is None):
            raise ValueError("rescale and out go together: give both or neither")
        batch = x.shape[0]
        if not self.serial_bits and (batch <= SMALL_BATCH or FUSED):
            return self._read_compiled(x, scale, rescale, out, abs_max, relu)
        if abs_max:
            if self._magnitudes.shape != x.shape:
                self._magnitudes = np.empty(x.shape, self.dtype)
            scale = abs_max_scale(x, self._magnitudes)
        codes, negative = self.dac(x, scale)
        ws = self._workspace
        assert ws is not None  # dac() sized it for this read
        a = self.product(codes, self.signal, ws.out_full)
        key0, key1 = self._key()
        squares = None
        if self.variance is not None or not self.serial_bits:
            buffers = [ws.squares] if ws.tail_squares is None else [ws.squares, ws.tail_squares]
            squares = [np.multiply(c, c, out=q) for c, q in zip(codes, buffers, strict=True)]
        if self.variance is not None and squares is not None:  # squares exist with variance
            spread = self.product(squares, self.variance, ws.spread)
            np.sqrt(spread, out=spread)
            fill_normals(ws.normals, key0, key1, EXACT_STREAM)
            spread *= ws.normals
            a += spread
        if self.out_sigma is not None:
            fill_normals(ws.normals, key0, key1, OUTPUT_STREAM)
            z = np.multiply(ws.normals, self.out_sigma, out=ws.spread)
            if negative is not None:  # second phases only of the samples that read them
                z[:, batch:] *= negative.T[:, :, None]
            a += z
        tia_saturated, adc_saturated = self._saturate(a, ws.spread)
        if self.quantise:
            np.rint(a, out=a)
        reads = self._one_read * batch
        if negative is not None:
            a = np.subtract(a[:, :batch], a[:, batch:], out=ws.out)
            reads += negative.sum(axis=0)
        energy = self._energy(codes, squares)
        if rescale is not None and out is not None:  # (both or neither)
            np.multiply(a, rescale, out=a)
            out = out[:, : self.n_out]
            out[...] = a[0]
            for partial in a[1:]:  # the partial sums of the row blocks
                out += partial
            if scale is not None:
                out *= scale
            if relu:
                np.maximum(out, 0.0, out=out)
        return Read(a, reads, energy, tia_saturated, adc_saturated, codes)

    def _key(self) -> tuple[int, int]:
        """The key of a read's normals (:mod:`accel.normals`), as two 32-bit words: 63 random
        bits from :attr:`generator`, drawn once per read when a noise model is on ((0, 0),
        and nothing drawn, when none is)."""
        if self.variance is None and self.out_sigma is None:
            return 0, 0
        self._key_draw.random_(generator=self.generator)
        key = int(self._key_view[0])
        return key & 0xFFFFFFFF, key >> 32

    def _read_compiled(
        self,
        x: FloatArray,
        scale: FloatArray | None,
        rescale: FloatArray | None,
        out: FloatArray | None,
        abs_max: bool,
        relu: bool,
    ) -> Read:
        """:meth:`read` through the kernels of :mod:`accel.readkernel`: a batch of up to
        :data:`accel.readkernel.SMALL_BATCH` samples in one call
        (:func:`~accel.readkernel.read_small`), a larger one as
        :func:`~accel.readkernel.convert_inputs`, the stacked BLAS products (:meth:`product`)
        and :func:`~accel.readkernel.convert_outputs`. The normals' key comes from :meth:`_key`."""
        batch = x.shape[0]
        phases = 2 if self.two_phase and x.min() < 0 else 1
        ws = self._buffers(phases, batch)
        key0, key1 = self._key()
        k = self._kernel_arrays
        if abs_max:
            scale = ws.scale
        scales = k.no_scale if scale is None else scale
        tail = k.empty_2d if ws.tail is None else ws.tail
        spread = k.empty_3d if self.variance is None else ws.spread
        negative = np.empty((batch, self.n_blocks), dtype=np.bool_)
        rescales = k.empty_3d if rescale is None else rescale
        y = k.empty_2d if out is None else out
        if batch <= SMALL_BATCH:
            energy, tia_saturated, adc_saturated = read_small(
                x,
                scales,
                abs_max,
                k.codes_per_sign,
                phases,
                self._full_blocks,
                self.tail_rows,
                k.signal_full,
                k.signal_tail,
                k.variance_full,
                k.variance_tail,
                k.out_sigma,
                key0,
                key1,
                k.limits,
                self.quantise,
                k.row_energy,
                k.source,
                k.code_sums,
                ws.stack,
                tail,
                ws.out_full,
                spread,
                ws.out,
                negative,
                k.reads,
                rescales,
                y,
                relu,
            )
        else:
            squares, squares_tail = k.empty_3d, k.empty_2d
            if self.variance is not None:
                squares = ws.squares
                squares_tail = k.empty_2d if ws.tail_squares is None else ws.tail_squares
            energy = convert_inputs(
                x,
                scales,
                abs_max,
                k.codes_per_sign,
                phases,
                self._full_blocks,
                self.tail_rows,
                ws.stack,
                tail,
                squares,
                squares_tail,
                negative,
                k.reads,
                k.row_energy,
                k.source,
                k.code_sums,
            )
            tails = [] if ws.tail is None else [ws.tail]
            single = self.tail_rows != 1  # a bias row alone: convert_outputs multiplies it
            self.product([ws.stack, *tails], self.signal, ws.out_full, single)
            last_row = (k.empty_2d,) * 4
            if not single:
                last_row = (tail, k.signal_tail, k.empty_2d, k.empty_2d)
            if self.variance is not None:
                square_tails = [] if ws.tail_squares is None else [ws.tail_squares]
                self.product([ws.squares, *square_tails], self.variance, ws.spread, single)
                if not single:
                    last_row = (tail, k.signal_tail, squares_tail, k.variance_tail)
            tia_saturated, adc_saturated = convert_outputs(
                batch,
                phases,
                ws.out_full,
                spread,
                last_row,
                k.out_sigma,
                key0,
                key1,
                negative,
                k.limits,
                self.quantise,
                ws.out,
                rescales,
                scales,
                y,
                relu,
            )
        codes = ws.out if phases == 2 else ws.out_full
        dac_codes = [ws.stack] if ws.tail is None else [ws.stack, ws.tail]
        reads = k.reads.copy()
        return Read(codes, reads, energy, tia_saturated, adc_saturated, dac_codes)

    def _saturate(self, a: FloatArray, scratch: FloatArray) -> tuple[int, int]:
        """Count TIA and ADC saturation and clip ``a`` in place; cheap when nothing clips.

        ``scratch`` (the shape of ``a``) is overwritten.
        """
        if a.size == 0 or max(-a.min(), a.max()) <= self.safe_limit:
            return 0, 0
        magnitude = np.abs(a, out=scratch)
        tia_sat = int(np.count_nonzero(magnitude > self.tia_limit))
        adc_sat = int(np.count_nonzero(magnitude > self.adc_limit)) if self._adc_clips else 0
        np.minimum(a, self.clip, out=a)
        np.maximum(a, -self.clip, out=a)
        return tia_sat, adc_sat

    def _energy(self, codes: list[FloatArray], squares: list[FloatArray] | None) -> float:
        """Array energy of the read [J] (module docstring), accumulated in float64; ``codes``
        and ``squares`` as :meth:`dac` gives them."""
        codes = self.blocks(codes)
        if self.serial_bits:
            return self._bit_serial_energy(codes)
        if self.source is None:
            assert squares is not None  # read() squares the codes unless bit-serial
            full, tail = self._row_energy
            energy = float(np.matmul(squares[0], full).sum(dtype=np.float64))
            if tail is not None:
                energy += float((squares[1] @ tail).sum(dtype=np.float64))
            return energy
        return sum(
            float(np.einsum("bi,ik,bk->", c.astype(float), s, c.astype(float)))
            for c, s in zip(codes, self.source, strict=True)
        )

    def _bit_serial_energy(self, codes: list[FloatArray]) -> float:
        """Array energy of the per-bit reads of integer codes [J] (module docstring)."""
        total = 0.0
        for n, c in enumerate(codes):
            magnitude = np.abs(c).astype(np.int64)
            if self.source is None:
                ones = np.zeros(magnitude.shape, dtype=np.int64)
                for k in range(self.serial_bits):
                    ones += (magnitude >> k) & 1
                total += float((ones @ self.row_energy[n, : c.shape[1]]).sum())
                continue
            sign = np.sign(c).astype(float)
            for k in range(self.serial_bits):
                pulse = sign * ((magnitude >> k) & 1)
                total += float(np.einsum("bi,ik,bk->", pulse, self.source[n], pulse))
        return total
