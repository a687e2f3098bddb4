"""A layer's read as compiled loops (numba): the read of :mod:`accel.readpath`, fused.

The read of a layer has three stages: the DAC conversion of the inputs (with the array
energy, which depends on the codes only), the products (signal and exact-noise variance),
and the conversion of the products into output codes (noise, saturation counts and clipping,
rounding, phase subtraction, the layer's rescaled partial sums). Numpy does each stage as a
handful of whole-array passes (:meth:`accel.readpath.ReadPath.read`, the stacked path); here
each stage is one loop nest:

* :func:`convert_inputs` — the DAC codes and the array energy;
* :func:`small_products` — the products as loops;
* :func:`convert_outputs` — everything after the products, one pass over the outputs.

:func:`read_small` is the three in one compiled call, for batches of up to
:data:`SMALL_BATCH` samples: at batch 1 a layer's read is a few tens of thousands of
multiply-adds, and per-call overhead rather than arithmetic sets the time. Larger batches
keep the stacked BLAS products, which win once there is arithmetic to block, and
:meth:`~accel.readpath.ReadPath.read` calls :func:`convert_inputs` before them and
:func:`convert_outputs` after them: the ~20 element-wise passes of the stacked path, each a
trip through memory, become two.

The equations are those of :mod:`accel.readpath`, in the same order and in the read's dtype:
DAC codes c = rint(n·max(±x/s, 0)) (two-phase) or rint(n·x/s) (bipolar),
a = Σ_i c_i·M_ij, a += √(Σ_i c_i²·Q_ij)·z, a += s_j·z' (second phases only for the samples
that read them), saturation counted against the TIA and ADC limits and clipped, rint, phases
subtracted, y = s_b·Σ_n a_n·k_n (and max(y, 0), a hidden layer's ReLU, on request); array
energy Σ_i e_i·Σ_p Σ_b c_pbi² (float64) or Σ_p c_pᵀ·S·c_p (float64). The normals z, z' are
counter-based (:mod:`accel.normals`): :func:`convert_outputs` draws them a block of samples
at a time just before it uses them, from the read's key, and the stacked path has the same
values filled into a buffer, so the noise is the same on every path.

What differs from the stacked path is the order of sums: the products' in
:func:`small_products` (a loop over rows there, BLAS's blocking in the stacked path; a large
batch's products are the same BLAS calls on both paths) and the array energy's (here per row
of the array over the batch, in float64: exact for integer codes, whose squares and their
sums are integers below 2^53). Results agree to the dtype's roundoff
(``tests/accel/test_readpath.py``), so an ADC output within roundoff of a rounding boundary
can differ by one code between the small-batch kernel and the stacked path. Each path is
deterministic, and a batch's size decides which one reads it.
"""

from __future__ import annotations

from collections.abc import Callable

import numba
import numpy as np
from numba.core import types
from numba.extending import overload

from accel.normals import _bits_float, _float_bits, block_normals, block_rows, block_scratch

#: Streams of :func:`accel.normals.block_normals`: the ``exact`` noise's normals z and the
#: ``output`` noise's z' of one read.
EXACT_STREAM, OUTPUT_STREAM = 0, 1

#: Largest batch :func:`read_small` reads (samples); larger batches use the stacked products.
#: Below the crossover that ``benchmarks/bench_crossbar.py`` measures (``kernel_speedup_b*``:
#: stacked time over kernel time per batch size, for a 128-row layer).
SMALL_BATCH = 16


@numba.njit(cache=True, nogil=True, error_model="numpy")
def copy_finite(x: np.ndarray, out: np.ndarray) -> bool:
    """out[:, :n] = x (B, n), in out's dtype, and whether every x_bi is finite (no NaN or
    inf): a layer's input check and its copy into the input buffer in one pass over x."""
    finite = True
    for b in range(x.shape[0]):
        row_finite = True
        for i in range(x.shape[1]):
            v = x[b, i]
            out[b, i] = v
            row_finite &= np.isfinite(v)
        finite &= row_finite
    return finite


@numba.njit(cache=True, nogil=True, error_model="numpy")
def convert_inputs(
    x: np.ndarray,
    scale: np.ndarray,
    abs_max: bool,
    codes_per_sign: float,
    phases: int,
    full_blocks: int,
    tail_rows: int,
    stack: np.ndarray,
    tail: np.ndarray,
    squares: np.ndarray,
    squares_tail: np.ndarray,
    negative: np.ndarray,
    reads: np.ndarray,
    row_energy: np.ndarray,
    source: np.ndarray,
    code_sums: np.ndarray,
) -> float:
    """DAC codes of x (B, n_rows) over its scale (B, 1) (an empty scale: none), and the
    array energy of reading them [J].

    With ``abs_max`` the scale is first computed into ``scale``, s_b = max_i |x_bi| (1 for
    an all-zero sample). Writes the codes c (:meth:`accel.readpath.ReadPath.dac`: rint(n·x̂),
    x̂ itself for ``codes_per_sign`` 0, an ideal DAC; the phases x̂⁺ = max(x̂, 0) and
    x̂⁻ = max(−x̂, 0) one batch after the other with ``phases`` 2) into ``stack`` (F, P·B, R)
    and ``tail`` (P·B, r), and c² into ``squares`` and ``squares_tail`` (the same shapes;
    empty: not written); with P = 2, which samples have a negative input per row block into
    ``negative`` (B, n_r) (not written with one phase); the phases each row block reads into
    ``reads`` (n_r,): B, plus the samples with a negative input when P = 2.

    The energy is Σ_n Σ_i e_ni·Σ_p Σ_b c_npbi² with the row energies ``row_energy``
    (n_r, R) [J per squared code] (t_read·Δv²·Σ_k G_ik), the inner sums kept in
    ``code_sums`` (n_r, R) (float64, overwritten), or, with a non-empty ``source``
    (n_r, R, R) [J per squared code] (t_read·Δv²·S of a resistive network), Σ_p Σ_b
    c_pbᵀ·S_n·c_pb, both in float64.
    """
    batch = x.shape[0]
    rows = stack.shape[2] if full_blocks else tail_rows
    n_blocks = full_blocks + (1 if tail_rows else 0)
    if abs_max:
        for b in range(batch):
            peak_b = _abs_peak(x, b)
            scale[b, 0] = peak_b if peak_b > 0 else 1.0
    has_scale = scale.shape[0] > 0
    has_squares = squares.size + squares_tail.size > 0
    has_source = source.size > 0
    typed = np.empty(3, dtype=stack.dtype)  # scalars in the read's dtype, as numpy's path has them
    typed[0], typed[1], typed[2] = 0.0, codes_per_sign, 1.0
    zero, n_codes, one = typed[0], typed[1], typed[2]
    quantise = codes_per_sign != 0
    code_sums[:] = 0.0
    energy = 0.0
    for n in range(n_blocks):
        is_tail = n == full_blocks
        r_n = tail_rows if is_tail else rows
        base = n * rows
        sums = code_sums[n]
        codes = tail if is_tail else stack[n]
        squared = (squares_tail if is_tail else squares[n]) if has_squares else codes
        reads[n] = batch
        for b in range(batch):
            if phases == 1 and not has_source:  # the same steps as below, in one loop
                divisor = scale[b, 0] if has_scale else one  # x/1 is x
                _one_phase_codes(
                    codes, squared, sums, x, b, base, divisor, n_codes, quantise, has_squares
                )
                continue
            inputs = x[b, base : base + r_n]
            has_negative = _any_negative(inputs, zero)
            negative[b, n] = has_negative
            if phases == 2 and has_negative:
                reads[n] += 1
            for p in range(phases):
                row = p * batch + b
                c = codes[row]
                if has_scale:
                    _quotient(c, inputs, scale[b, 0])
                else:
                    _copy(c, inputs)
                if phases == 2:
                    _positive_part(c, p == 1, zero)
                if codes_per_sign:
                    _round_codes(c, n_codes)
                if has_squares:
                    _product(squared[row], c, c)
                if has_source:
                    energy += _quadratic_form(c, source[n])
                else:
                    _add_squares(sums, c)
        if not has_source:
            for i in range(r_n):
                energy += row_energy[n, i] * sums[i]
    return energy


@numba.njit(cache=True, nogil=True, error_model="numpy")
def small_products(
    batch: int,
    phases: int,
    full_blocks: int,
    tail_rows: int,
    stack: np.ndarray,
    tail: np.ndarray,
    signal_full: np.ndarray,
    signal_tail: np.ndarray,
    variance_full: np.ndarray,
    variance_tail: np.ndarray,
    a: np.ndarray,
    spread: np.ndarray,
) -> None:
    """The products of the codes of :func:`convert_inputs` as loops: a_nbj = Σ_i c_nbi·M_nij
    into ``a`` (n_r, P·B, n_out) and, with non-empty ``variance_*``, Σ_i c_nbi²·Q_nij into
    ``spread`` (its shape) [codes, codes²]."""
    n_blocks = full_blocks + (1 if tail_rows else 0)
    rows = stack.shape[2] if full_blocks else tail_rows
    has_variance = variance_full.size + variance_tail.size > 0
    n_out = a.shape[2]
    for n in range(n_blocks):
        is_tail = n == full_blocks
        r_n = tail_rows if is_tail else rows
        for row in range(phases * batch):
            acc = a[n, row]
            acc[:] = 0.0
            if has_variance:
                spread[n, row] = 0.0
            for i in range(r_n):
                c = tail[row, i] if is_tail else stack[n, row, i]
                if c == 0.0:
                    continue
                m = signal_tail[i] if is_tail else signal_full[n, i]
                for j in range(n_out):
                    acc[j] += c * m[j]
                if has_variance:
                    q = variance_tail[i] if is_tail else variance_full[n, i]
                    c2 = c * c
                    s = spread[n, row]
                    for j in range(n_out):
                        s[j] += c2 * q[j]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def convert_outputs(
    batch: int,
    phases: int,
    a: np.ndarray,
    spread: np.ndarray,
    last_row: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    out_sigma: np.ndarray,
    key0: int,
    key1: int,
    negative: np.ndarray,
    limits: np.ndarray,
    quantise: bool,
    out: np.ndarray,
    rescale: np.ndarray,
    scale: np.ndarray,
    y: np.ndarray,
    relu: bool,
) -> tuple[int, int]:
    """The products ``a`` (n_r, P·B, n_out) [codes] to ADC codes, in place, in one pass.

    ``last_row`` = (c, M, c², Q): a last row block of one row (a layer's bias row alone) as
    its codes c (P·B, 1) and their squares, and its rows of the signal and variance stacks
    (1, n_out), whose products c·M and c²·Q this pass writes into the last block of ``a``
    and ``spread`` before it converts them (the BLAS path leaves them out: a broadcast
    product over the whole batch is one more pass through memory); all four empty when
    ``a`` and ``spread`` hold every block's products, c² and Q empty without exact noise.

    Per output, in this order: a += √spread·z (``spread`` the variance sum Σ_i c_i²·Q_ij
    (n_r, P·B, n_out); empty: no exact noise); a += s_j·z' (``out_sigma`` (n_r, 1, n_out)
    [codes]; empty: no output noise) on the first phase of every sample and on the second
    only of those with ``negative`` (B, n_r). The normals z and z' are drawn a block of
    samples at a time (:func:`accel.normals.block_rows`) just before they are used, streams 0
    and 1 of :func:`accel.normals.block_normals` under the read's key
    (key0, key1) (row n·P·B + r of ``a``: what :func:`accel.normals.fill_normals` gives
    the stacked path). Counted as TIA-saturated where
    |a| > ``limits[0]`` and ADC-saturated where |a| > ``limits[1]`` ((3, n_r, n_out): TIA
    limit, ADC limit (inf where the TIA clips first), clip level L [codes]), clipped to
    [−L, L], rounded (``quantise``). With two phases the codes a_b − a_{B+b} go into ``out``
    (n_r, B, n_out) (with one they stay in ``a``). With a non-empty ``rescale`` k
    (n_r, 1, n_out), the layer's output y_bj = s_b·Σ_n a_nbj·k_nj (the digital rescaling
    and partial sums, in that order; ``scale`` (B, 1) s_b, empty: 1) goes into the first
    n_out columns of ``y`` (B, ≥ n_out), with ``relu`` as max(y_bj, 0) (a hidden layer's
    digital ReLU). Returns the TIA- and ADC-saturated output counts.
    """
    n_blocks = a.shape[0]
    has_variance = spread.size > 0
    row_codes, row_signal, row_squares, row_variance = last_row
    has_last_row = row_signal.size > 0
    has_out_noise = out_sigma.size > 0
    has_rescale = rescale.size > 0
    has_scale = scale.shape[0] > 0
    codes = out if phases == 2 else a
    rows, n_out = a.shape[1], a.shape[2]
    # The normals of a block of samples are drawn before the block's outputs use them
    # (accel.normals.block_normals), per row block and phase, into buffers that stay cached.
    step = min(block_rows(n_out), batch)
    words, floats = block_scratch(n_out, step)
    z_exact = np.empty((n_blocks, phases, step if has_variance else 0, n_out), np.float32)
    z_out = np.empty((n_blocks, phases, step if has_out_noise else 0, n_out), np.float32)
    # Counts per column (vectorised over columns; sums over a row would not vectorise), summed
    # at the end: int32 holds any count of a batch that fits in memory (at most n_r·P·B).
    counts = np.zeros((2, n_out), dtype=np.int32)
    total = np.zeros(n_out, dtype=y.dtype)
    # In y's dtype: the factor without a scale (1) and the floor without a ReLU (−∞).
    bounds = np.empty(2, dtype=y.dtype)
    bounds[0], bounds[1] = 1.0, 0.0 if relu else -np.inf
    factor, floor = bounds[0], bounds[1]
    for start in range(0, batch, step):
        stop = min(start + step, batch)
        for n in range(n_blocks):
            for p in range(phases):
                first = n * rows + p * batch + start
                if has_variance:
                    block = z_exact[n, p, : stop - start]
                    block_normals(block, words, floats, key0, key1, first, EXACT_STREAM)
                if has_out_noise and (p == 0 or _any_true(negative, start, stop, n)):
                    block = z_out[n, p, : stop - start]
                    block_normals(block, words, floats, key0, key1, first, OUTPUT_STREAM)
        for b in range(start, stop):
            for n in range(n_blocks):
                for p in range(phases):
                    row = p * batch + b
                    if has_last_row and n == n_blocks - 1:
                        _outer_row(a, n, row, row_codes, row_signal)
                        if has_variance:
                            _outer_row(spread, n, row, row_squares, row_variance)
                    output = has_out_noise and (p == 0 or negative[b, n])
                    _convert_row(
                        a,
                        n,
                        row,
                        (spread, z_exact, has_variance),
                        (out_sigma, z_out, output),
                        (p, b - start),
                        limits,
                        counts,
                        quantise,
                    )
                if phases == 2:
                    _difference(out, a, n, b, batch + b)
            if has_rescale:
                if has_scale:
                    factor = scale[b, 0]
                _rescaled_output(y, total, codes, rescale, b, factor, floor)
    return int(counts[0].sum()), int(counts[1].sum())


# Row operations of the kernels: loops over one row's columns in functions of their own
# vectorise, where the same loops written inline under a branch do not. The outputs' rows
# are indexed (a[n, row, j]), not taken as views: a view per row and call costs reference
# counting, more than the arithmetic of a short row.
_row_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_row_kernel
def _outer_row(a: np.ndarray, n: int, row: int, codes: np.ndarray, matrix: np.ndarray) -> None:
    """a[n, row] = codes[row, 0]·matrix[0]: a row of the product of a one-row block."""
    c = codes[row, 0]
    for j in range(a.shape[2]):
        a[n, row, j] = c * matrix[0, j]


@_row_kernel
def _convert_row(
    a: np.ndarray,
    n: int,
    row: int,
    exact: tuple[np.ndarray, np.ndarray, bool],
    output: tuple[np.ndarray, np.ndarray, bool],
    at: tuple[int, int],
    limits: np.ndarray,
    counts: np.ndarray,
    quantise: bool,
) -> None:
    """Row ``row`` of row block n of the products ``a`` to ADC codes, in place, in one loop:
    a += √s[n, row]·z[n, p, i] with ``exact`` = (s, z, on), then a += σ[n, 0]·z'[n, p, i]
    with ``output`` = (σ, z', on), ``at`` = (p, i); |a| above the TIA and ADC limits
    ``limits[0, n]``, ``limits[1, n]`` counted into ``counts`` (2, c) per column; clipped to
    ±``limits[2, n]`` and rounded (``quantise``). (The noise terms' switches are the same
    for the whole loop, which the compiler takes out of it.)"""
    spread, z_exact, has_exact = exact
    sigma, z_out, has_output = output
    p, i = at
    for j in range(a.shape[2]):
        v = a[n, row, j]
        if has_exact:
            v += np.sqrt(spread[n, row, j]) * z_exact[n, p, i, j]
        if has_output:
            v += sigma[n, 0, j] * z_out[n, p, i, j]
        magnitude = abs(v)
        counts[0, j] += np.int32(magnitude > limits[0, n, j])
        counts[1, j] += np.int32(magnitude > limits[1, n, j])
        clipped = max(min(v, limits[2, n, j]), -limits[2, n, j])
        a[n, row, j] = np.rint(clipped) if quantise else clipped


@_row_kernel
def _difference(out: np.ndarray, a: np.ndarray, n: int, first: int, second: int) -> None:
    """out[n, first] = a[n, first] − a[n, second], element-wise."""
    for j in range(out.shape[2]):
        out[n, first, j] = a[n, first, j] - a[n, second, j]


@_row_kernel
def _rescaled_output(
    y: np.ndarray,
    total: np.ndarray,
    codes: np.ndarray,
    rescale: np.ndarray,
    b: int,
    factor: float,
    floor: float,
) -> None:
    """y[b, j] = max(factor·Σ_n codes[n, b, j]·rescale[n, 0, j], floor) for j < n_out, the
    row blocks added in order; ``total`` (n_out,) is scratch for the sum of all but the last
    block, the last one's term, the factor and the floor go in with the store."""
    last = codes.shape[0] - 1
    if last == 0:
        for j in range(total.size):
            y[b, j] = max(codes[0, b, j] * rescale[0, 0, j] * factor, floor)
        return
    for j in range(total.size):
        total[j] = codes[0, b, j] * rescale[0, 0, j]
    for n in range(1, last):
        for j in range(total.size):
            total[j] += codes[n, b, j] * rescale[n, 0, j]
    for j in range(total.size):
        y[b, j] = max((total[j] + codes[last, b, j] * rescale[last, 0, j]) * factor, floor)


@_row_kernel
def _product(out: np.ndarray, first: np.ndarray, second: np.ndarray) -> None:
    """out = first·second, element-wise."""
    for j in range(out.size):
        out[j] = first[j] * second[j]


def _abs_peak(x: np.ndarray, b: int) -> float:
    """max_i |x_bi| of row b of x (B, n), finite. Called from Python, numpy's maximum (the
    reference); compiled, :func:`_abs_peak_typed`'s implementation for the dtype."""
    return float(np.abs(x[b]).max())


@overload(_abs_peak, inline="always")
def _abs_peak_typed(x: np.ndarray, b: int) -> Callable[[np.ndarray, int], float]:
    """:func:`_abs_peak` by dtype (at compile time, ``x`` and ``b`` are numba types, named
    and annotated as the implementations' arguments, as numba requires): float32 rows by
    their magnitudes' bits, others by floats."""
    return _abs_peak_bits if x.dtype == types.float32 else _abs_peak_floats


def _abs_peak_bits(x: np.ndarray, b: int) -> float:
    """max_i |x_bi| of row b of a float32 x: the largest of the magnitudes' bit patterns as
    unsigned integers, whose order is the magnitudes' (IEEE 754, sign bit cleared; inf
    included, NaN not: rows are finite). A maximum of integers vectorises; one of floats,
    whose comparisons order NaN, does not."""
    top = np.uint32(0)
    for i in range(x.shape[1]):
        top = max(top, np.uint32(_float_bits(x[b, i]) & np.int32(0x7FFFFFFF)))
    return _bits_float(np.int32(top))


def _abs_peak_floats(x: np.ndarray, b: int) -> float:
    """max_i |x_bi| of row b of x (of four interleaved running maxima: the same maximum,
    without one long chain of dependent comparisons; indexed, not a row view, which would
    cost reference counting per row)."""
    n = x.shape[1]
    p0 = p1 = p2 = p3 = abs(x[b, 0])
    quads = n // 4
    for k in range(quads):
        i = 4 * k
        p0, p1 = max(p0, abs(x[b, i])), max(p1, abs(x[b, i + 1]))
        p2, p3 = max(p2, abs(x[b, i + 2])), max(p3, abs(x[b, i + 3]))
    for i in range(4 * quads, n):
        p0 = max(p0, abs(x[b, i]))
    return max(max(p0, p1), max(p2, p3))


@_row_kernel
def _any_true(flags: np.ndarray, start: int, stop: int, column: int) -> bool:
    """Whether some flags[b, column] is set for b in [start, stop)."""
    found = False
    for b in range(start, stop):
        found |= flags[b, column]
    return found


@_row_kernel
def _any_negative(v: np.ndarray, zero: float) -> bool:
    """Whether some v_i < 0."""
    negative = False
    for i in range(v.size):
        negative |= v[i] < zero
    return negative


@_row_kernel
def _quotient(out: np.ndarray, v: np.ndarray, divisor: float) -> None:
    """out = v/divisor, element-wise."""
    for i in range(out.size):
        out[i] = v[i] / divisor


@_row_kernel
def _copy(out: np.ndarray, v: np.ndarray) -> None:
    """out = v."""
    for i in range(out.size):
        out[i] = v[i]


@_row_kernel
def _positive_part(v: np.ndarray, negate: bool, zero: float) -> None:
    """v = max(v, 0), or max(−v, 0) with ``negate``, in place."""
    if negate:
        for i in range(v.size):
            v[i] = -v[i]
    for i in range(v.size):
        v[i] = max(v[i], zero)


@_row_kernel
def _round_codes(v: np.ndarray, n_codes: float) -> None:
    """v = rint(n·v), in place."""
    for i in range(v.size):
        v[i] = np.rint(v[i] * n_codes)


@_row_kernel
def _one_phase_codes(
    c: np.ndarray,
    squared: np.ndarray,
    sums: np.ndarray,
    x: np.ndarray,
    b: int,
    base: int,
    divisor: float,
    n_codes: float,
    quantise: bool,
    write_squares: bool,
) -> None:
    """Sample b's codes of one phase in one loop over the row block's r = ``sums.size``
    columns from ``base``: c_bi = rint(n·(x_b,base+i/divisor)) (x/divisor without
    ``quantise``), ``squared``_bi = c_bi² (``write_squares``), and sums_i += c_bi² in float64
    — :func:`_quotient`, :func:`_round_codes`, :func:`_product` and :func:`_add_squares` in
    one pass. The arrays are indexed, not sliced: a row view per sample would cost reference
    counting on every call."""
    start = np.uint64(base)  # an unsigned index: no wraparound test, so the loads vectorise
    if quantise:
        for i in range(c.shape[1]):
            code = np.rint((x[b, start + np.uint64(i)] / divisor) * n_codes)
            c[b, i] = code
            if write_squares:
                squared[b, i] = code * code
            sums[i] += float(code) * float(code)
    else:
        for i in range(c.shape[1]):
            code = x[b, start + np.uint64(i)] / divisor
            c[b, i] = code
            if write_squares:
                squared[b, i] = code * code
            sums[i] += float(code) * float(code)


@_row_kernel
def _add_squares(sums: np.ndarray, c: np.ndarray) -> None:
    """sums_i += c_i² in float64."""
    for i in range(c.size):
        sums[i] += float(c[i]) * float(c[i])


@_row_kernel
def _quadratic_form(c: np.ndarray, source: np.ndarray) -> float:
    """cᵀ·S·c over the first c.size rows and columns of S, in float64."""
    total = 0.0
    for i in range(c.size):
        ci = float(c[i])
        if ci == 0.0:
            continue
        for k in range(c.size):
            total += ci * source[i, k] * float(c[k])
    return total


@numba.njit(cache=True, nogil=True, error_model="numpy")
def read_small(
    x: np.ndarray,
    scale: np.ndarray,
    abs_max: bool,
    codes_per_sign: float,
    phases: int,
    full_blocks: int,
    tail_rows: int,
    signal_full: np.ndarray,
    signal_tail: np.ndarray,
    variance_full: np.ndarray,
    variance_tail: np.ndarray,
    out_sigma: np.ndarray,
    key0: int,
    key1: int,
    limits: np.ndarray,
    quantise: bool,
    row_energy: np.ndarray,
    source: np.ndarray,
    code_sums: np.ndarray,
    stack: np.ndarray,
    tail: np.ndarray,
    a: np.ndarray,
    spread: np.ndarray,
    out: np.ndarray,
    negative: np.ndarray,
    reads: np.ndarray,
    rescale: np.ndarray,
    y: np.ndarray,
    relu: bool,
) -> tuple[float, int, int]:
    """Read x (B, n_rows) over its scale (B, 1) through a layer in one call:
    :func:`convert_inputs`, :func:`small_products`, :func:`convert_outputs` (their
    arguments; ``spread`` (n_r, P·B, n_out) is scratch, and ``variance_*`` and ``spread``
    all empty switch the exact noise off). Returns the array energy [J] and the TIA- and
    ADC-saturated output counts.
    """
    empty = stack[:0, :0, :0]
    energy = convert_inputs(
        x,
        scale,
        abs_max,
        codes_per_sign,
        phases,
        full_blocks,
        tail_rows,
        stack,
        tail,
        empty,
        tail[:0, :0],
        negative,
        reads,
        row_energy,
        source,
        code_sums,
    )
    batch = x.shape[0]
    small_products(
        batch,
        phases,
        full_blocks,
        tail_rows,
        stack,
        tail,
        signal_full,
        signal_tail,
        variance_full,
        variance_tail,
        a,
        spread,
    )
    none = tail[:0, :0]
    tia_saturated, adc_saturated = convert_outputs(
        batch,
        phases,
        a,
        spread,
        (none, none, none, none),
        out_sigma,
        key0,
        key1,
        negative,
        limits,
        quantise,
        out,
        rescale,
        scale,
        y,
        relu,
    )
    return energy, tia_saturated, adc_saturated
