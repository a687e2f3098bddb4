"""The read of a layer's tiles in converter codes: one batched torch product per layer.

:class:`ReadPath` is built once per programming state of a layer
(:class:`accel.crossbar.TiledCrossbar`) or of one tile (:class:`accel.crossbar.AnalogTile`,
a grid of one). Tiles that share word lines (one row block) are laid side by side, so a layer
of n_r row blocks is one stack ``[n_r, R, n_out]``, zero-padded to the tallest block's R rows,
and a read of the whole layer is one :func:`torch.bmm`. The DAC step, the TIA gain and the ADC
step are folded into the stack, so that a read of DAC codes c (word-line voltages v = Δv·c) is,
in ADC codes of column j of row block n::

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

Normals come from one ``torch.Generator`` (:func:`noise_generator`), drawn per layer read as
one ``[n_r, P·B, n_out]`` tensor (P phases, B samples) in the read's dtype, after the product.

Clipping is checked first against the tightest limit of the layer, min L_j, and the TIA and ADC
limits are only compared column by column when some output exceeds it; the counts are the
same. An output counts as saturated when it exceeds a limit by more than the rounding bound of
its r-term sum, r·eps relative (1.5e-5 for 128 rows in float32): reaching full scale exactly —
which the worst-case input of a calibrated ADC does — is not saturation.

The array energy of a read is t_read·Σ_b Σ_i v_bi²·Σ_k G_ik (or t_read·Σ_b v_bᵀ·S·v_b with the
source matrix S of a resistive network, in float64), the sums over k taken over every device of
the row block's tiles: Σ_b c_bi² is summed over the batch in the read's dtype (exact for 8-bit
codes up to B = 1040 in float32, ~1e-7 relative beyond), then taken with the row sums in
float64. With a bit-serial DAC the m per-bit reads each drive 0 or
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

from accel.peripherals import DACConfig

FloatArray = NDArray[np.float64]

#: torch types of the read path, by ``TileConfig.dtype``.
TORCH_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def noise_generator(rng: np.random.Generator) -> torch.Generator:
    """A ``torch.Generator`` for read noise, seeded from a child of ``rng``.

    Spawning a child (:meth:`numpy.random.Generator.spawn`) leaves ``rng``'s own stream
    untouched, so programming and fault draws are what they would be without read noise;
    the same seed gives the same generator.
    """
    child = rng.spawn(1)[0]
    return torch.Generator().manual_seed(int(child.integers(2**63)))


def count_clipped(x_norm: torch.Tensor) -> int:
    """Number of normalised inputs beyond [−1, 1] (what the DACs clip)."""
    if x_norm.numel() == 0:
        return 0
    return int(torch.count_nonzero(x_norm.abs() > 1.0))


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

    codes: torch.Tensor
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
    dac_codes: torch.Tensor
    """The DAC codes read, (n_r, P·B, R): the phases one after another."""


class _Workspace(NamedTuple):
    """Tensors a read writes into, kept between reads of the same batch size."""

    stack: torch.Tensor
    squares: torch.Tensor
    out_full: torch.Tensor
    spread: torch.Tensor
    normals: torch.Tensor
    out: torch.Tensor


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
        R, the padded rows of each row block; inputs are laid out (B, n_r·R).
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
        self.dtype = TORCH_DTYPES[dtype]
        self.generator = generator
        self.dac_codes_per_sign = dac.codes
        self.two_phase = dac.dac_signed != "bipolar"
        first = blocks[0][0]
        n_blocks = len(blocks)
        row_counts = [row[0].dg_s.shape[0] for row in blocks]
        col_counts = [block.dg_s.shape[1] for block in blocks[0]]
        self.rows = max(row_counts)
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
        eps = float(torch.finfo(self.dtype).eps)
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
                    source[n, :r, :r] += block.source_s * energy_scale
        self.unit_a = unit
        self.quantise = first.conversion.adc_codes is not None
        as_tensor = self._tensor
        # A last row block of at most R/2 rows (a layer's bias row, say) is multiplied on its
        # own rather than padded to R rows.
        self.tail_rows = row_counts[-1] if n_blocks > 1 and row_counts[-1] <= self.rows // 2 else 0
        self.signal = self._split(as_tensor(signal))
        """The stack M (n_r, R, n_out) [codes per DAC code] (with a short last block, the
        full blocks' stack and the last block's (r, n_out) matrix)."""
        self.variance = self._split(as_tensor(variance)) if variance.any() else None
        """The stack Q, split as :attr:`signal`; ``None`` without ``exact`` read noise."""
        self.out_sigma = as_tensor(out_sigma) if out_sigma.any() else None
        """s_j (n_r, 1, n_out) [codes], ``None`` without ``output`` read noise."""
        self.clip = as_tensor(clip)
        self.tia_limit, self.adc_limit = as_tensor(tia_limit), as_tensor(adc_limit)
        self._adc_clips = bool(np.isfinite(adc_limit).any())
        self.safe_limit = float(min(tia_limit.min(), adc_limit.min(), clip.min()))
        """No output with |a| <= this saturates or clips [codes]."""
        self.row_energy64 = torch.as_tensor(row_energy)
        self.source = None if source is None else torch.as_tensor(source)
        self._workspace: _Workspace | None = None

    def _tensor(self, array: FloatArray) -> torch.Tensor:
        return torch.as_tensor(array, dtype=self.dtype).contiguous()

    def _split(self, stack: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        if not self.tail_rows:
            return stack, None
        return stack[:-1].contiguous(), stack[-1, : self.tail_rows].contiguous()

    def _buffers(self, phases: int, batch: int) -> _Workspace:
        """Tensors a read of ``phases``·``batch`` rows writes into, kept between reads of the
        same size: freshly allocated large tensors cost page faults on every call."""
        ws = self._workspace
        rows = phases * batch
        if ws is None or ws.stack.shape[1] != rows or ws.out.shape[1] != batch:
            n, r, c = self.n_blocks, self.rows, self.n_out
            ws = _Workspace(
                *(torch.zeros((n, rows, r), dtype=self.dtype) for _ in range(2)),
                *(torch.zeros((n, rows, c), dtype=self.dtype) for _ in range(3)),
                torch.zeros((n, batch, c), dtype=self.dtype),
            )
            self._workspace = ws
        return ws

    def dac(
        self, x: torch.Tensor, scale: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """DAC codes of inputs x (B, n_r·R) over their scale, x̂ = x/scale ∈ [−1, 1]:
        round(n·x̂), or x̂ if ideal, as the stack (n_r, P·B, R) the product reads.

        A bipolar DAC converts x̂, one phase (P = 1). A two-phase DAC converts x̂⁺ =
        max(x̂, 0) and x̂⁻ = max(−x̂, 0), the second B rows of the stack (P = 2), when some
        input is negative (one phase otherwise). ``x`` is left as it is; the stack is valid
        until the next read. Returns the codes and, for two phases, which samples have a
        negative input on each row block's rows, (B, n_r) (else ``None``).
        (:func:`accel.peripherals.dac_convert` is the same conversion to volts, code·Δv.)

        Parameters
        ----------
        x : torch.Tensor, shape (B, n_r·R)
            Inputs, the padding columns zero.
        scale : torch.Tensor, shape (B, 1), optional
            Per-sample scale (``None``: x is already in [−1, 1]).
        """
        batch = x.shape[0]
        blocks = x.view(batch, self.n_blocks, self.rows).transpose(0, 1)
        if scale is not None:
            scale = scale.view(1, batch, 1)
        negative = None
        if self.two_phase and bool((x < 0).any()):
            negative = (blocks < 0).any(dim=2).T
            stack = self._buffers(2, batch).stack
            first, second = stack[:, :batch], stack[:, batch:]
            if scale is not None:
                torch.div(blocks, scale, out=first)
            else:
                first.copy_(blocks)
            torch.neg(first, out=second)
            first.clamp_(min=0.0)
            second.clamp_(min=0.0)
        else:
            stack = self._buffers(1, batch).stack
            if scale is not None:
                torch.div(blocks, scale, out=stack)
            else:
                stack.copy_(blocks)
        if self.dac_codes_per_sign is not None:
            stack.mul_(self.dac_codes_per_sign).round_()
        return stack, negative

    def product(
        self,
        stack: torch.Tensor,
        matrices: tuple[torch.Tensor, torch.Tensor | None],
        out: torch.Tensor,
    ) -> torch.Tensor:
        """Σ_i stack_nbi·m_nij for every row block n into ``out`` (n_r, P·B, n_out)."""
        full, tail = matrices
        if tail is None:
            return torch.bmm(stack, full, out=out)
        torch.bmm(stack[:-1], full, out=out[:-1])
        codes = stack[-1, :, : self.tail_rows]
        if self.tail_rows == 1:  # the broadcast product: BLAS computes it several times slower
            torch.mul(codes, tail, out=out[-1])
        else:
            torch.mm(codes, tail, out=out[-1])
        return out

    def read(self, x: torch.Tensor, scale: torch.Tensor | None = None) -> Read:
        """Read inputs x (B, n_r·R) over their scale (B, 1) (:meth:`dac`): ADC codes
        (n_r, B, n_out), energy and counts. The codes are valid until the next read."""
        batch = x.shape[0]
        stack, negative = self.dac(x, scale)
        ws = self._workspace
        a = self.product(stack, self.signal, ws.out_full)
        squares = None
        if self.variance is not None or not self.serial_bits:
            squares = torch.mul(stack, stack, out=ws.squares)
        if self.variance is not None:
            spread = self.product(squares, self.variance, ws.spread).sqrt_()
            a.addcmul_(spread, ws.normals.normal_(generator=self.generator))
        if self.out_sigma is not None:
            z = ws.normals.normal_(generator=self.generator)
            if negative is not None:  # second phases only of the samples that read them
                z[:, batch:] *= negative.T[:, :, None]
            a.addcmul_(z, self.out_sigma)
        tia_saturated, adc_saturated = self._saturate(a, ws.spread)
        if self.quantise:
            a.round_()
        reads = np.full(self.n_blocks, batch, dtype=np.int64)
        if negative is not None:
            a = torch.sub(a[:, :batch], a[:, batch:], out=ws.out)
            reads += negative.sum(dim=0).numpy()
        return Read(a, reads, self._energy(stack, squares), tia_saturated, adc_saturated, stack)

    def _saturate(self, a: torch.Tensor, scratch: torch.Tensor) -> tuple[int, int]:
        """Count TIA and ADC saturation and clip ``a`` in place; cheap when nothing clips.

        ``scratch`` (the shape of ``a``) is overwritten.
        """
        if a.numel() == 0:
            return 0, 0
        low, high = torch.aminmax(a)
        if max(-float(low), float(high)) <= self.safe_limit:
            return 0, 0
        magnitude = torch.abs(a, out=scratch)
        tia_sat = int(torch.count_nonzero(magnitude > self.tia_limit))
        adc_sat = int(torch.count_nonzero(magnitude > self.adc_limit)) if self._adc_clips else 0
        torch.clamp(a, -self.clip, self.clip, out=a)
        return tia_sat, adc_sat

    def _energy(self, stack: torch.Tensor, squares: torch.Tensor | None) -> float:
        """Array energy of the read [J] (module docstring), accumulated in float64."""
        if self.serial_bits:
            return self._bit_serial_energy(stack)
        if self.source is None:
            per_row = squares.sum(dim=1).double()
            return float(torch.dot(per_row.view(-1), self.row_energy64.view(-1)))
        c = stack.double()
        return float(torch.einsum("nbi,nik,nbk->", c, self.source, c))

    def _bit_serial_energy(self, stack: torch.Tensor) -> float:
        """Array energy of the per-bit reads of integer codes [J] (module docstring)."""
        magnitude = stack.abs().long()
        if self.source is None:
            ones = torch.zeros_like(magnitude)
            for k in range(self.serial_bits):
                ones += (magnitude >> k) & 1
            return float(torch.einsum("nbi,ni->", ones.double(), self.row_energy64))
        sign = torch.sign(stack).double()
        total = 0.0
        for k in range(self.serial_bits):
            pulse = sign * ((magnitude >> k) & 1)
            total += float(torch.einsum("nbi,nik,nbk->", pulse, self.source, pulse))
        return total
