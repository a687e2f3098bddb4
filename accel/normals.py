"""Counter-based standard normals for read noise, compiled (numba): Philox4x32-10 + Box–Muller.

A read's normals are a function of where they go, not of a stream's state: the normal of
column j of flat row m (row block n, phase p, sample b: m = n·P·B + p·B + b) of noise stream s
(0: the ``exact`` model's z, 1: the ``output`` model's z') under a read's 64-bit key k is

    (w₀, w₁, w₂, w₃) = Philox4x32-10(counter = (g, m, s, 0), key = (k mod 2³², ⌊k/2³²⌋))
    ρ = √(−2·ln u),  u = (⌊w/2⌋ + ½)·2⁻³¹ ∈ (0, 1]                  (w = w₀, then w₂)
    θ = 2π·(w' + ½)·2⁻³²                                          (w' = w₁, then w₃)
    z[j = g] = ρ₀·cos θ₁, z[G + g] = ρ₀·sin θ₁, z[2G + g] = ρ₂·cos θ₃, z[3G + g] = ρ₂·sin θ₃

with G = ⌈n_out/4⌉ groups per row (the Box–Muller transform, Box & Muller, Ann. Math. Statist.
29, 610 (1958), of the counter-based generator Philox4x32 with 10 rounds, Salmon et al.,
"Parallel random numbers: as easy as 1, 2, 3", SC'11, the Random123 default; its published
known-answer vectors are in ``tests/accel/test_normals.py``). So the compiled output pass of
:mod:`accel.readkernel` draws the normals of a block of rows just before it uses them
(:func:`block_normals`), and
:func:`fill_normals` gives numpy's stacked path the same values in a buffer: every path reads
the same noise, and a read's noise depends only on its key (drawn per read from the read
path's ``torch.Generator``).

Everything is float32 and vectorises (AVX2; no vector math library is needed): ln u from
the float's exponent and a polynomial of its mantissa on [√½, √2) (Cephes ``logf``'s
coefficients, S. Moshier, ~1 ulp), sin and cos of the angle within its quarter turn by Taylor
polynomials to the 11th and 12th order (truncation below 6e-8 on [0, π/2)), the quarter from
the word's top two bits; the polynomials by Horner's rule in fused multiply-adds (``llvm.fma``,
rounded once: the same bits wherever the function is compiled). The tails reach
ρ ≤ √(2·32·ln 2) ≈ 6.66 (u ≥ 2⁻³²; |z| > 6.66 has probability 2.7e-11 under N(0, 1)).
The radius is within 6e-5 of √(−2 ln u) (the float32 grid of u near 1, where ρ is small) and
within 4e-6 relative for ρ > 0.1; cos θ and sin θ within 3e-7
(``tests/accel/test_normals.py``).
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

# Philox4x32 constants (Salmon et al. 2011): the round multipliers and the Weyl key steps.
_MASK = np.uint64(0xFFFFFFFF)
_M0, _M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
_W0, _W1 = np.uint64(0x9E3779B9), np.uint64(0xBB67AE85)
_SHIFT = np.uint64(32)

_F = np.float32
_HALF, _ONE, _MINUS_TWO = _F(0.5), _F(1.0), _F(-2.0)
_TWO_M31, _TWO_M30 = _F(2.0**-31), _F(2.0**-30)
_SQRT_HALF = _F(0.70710678118654752440)
_LN2_HI, _LN2_LO = _F(0.693359375), _F(-2.12194440e-4)  # ln 2 split (Cephes)
# Cephes logf: ln(1 + x) = x − x²/2 + x³·P(x) on x ∈ [√½ − 1, √2 − 1).
_P8, _P7, _P6 = _F(7.0376836292e-2), _F(-1.1514610310e-1), _F(1.1676998740e-1)
_P5, _P4, _P3 = _F(-1.2420140846e-1), _F(1.4249322787e-1), _F(-1.6668057665e-1)
_P2, _P1, _P0 = _F(2.0000714765e-1), _F(-2.4999993993e-1), _F(3.3333331174e-1)
_QUARTER_TURN = _F(np.pi / 2)
# Taylor coefficients of sin t / t and cos t in t².
_S1, _S2, _S3 = _F(-1 / 6), _F(1 / 120), _F(-1 / 5040)
_S4, _S5 = _F(1 / 362880), _F(-1 / 39916800)
_C1, _C2, _C3 = _F(-1 / 2), _F(1 / 24), _F(-1 / 720)
_C4, _C5, _C6 = _F(1 / 40320), _F(-1 / 3628800), _F(1 / 479001600)


def _bit_cast(target: Any) -> Any:
    """A numba intrinsic reinterpreting a 32-bit scalar's bits as ``target`` (float32 ↔
    int32), which LLVM vectorises; numpy's ``view`` is for arrays only."""
    source = types.float32 if target == types.int32 else types.int32
    llvm_type = ir.IntType(32) if target == types.int32 else ir.FloatType()

    def typer(typingctx: Any, x: Any) -> tuple[Any, Any]:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], llvm_type)

        return target(source), codegen

    return intrinsic(typer)


_float_bits: Any = _bit_cast(types.int32)
"""The bits of a float32 as an int32."""
_bits_float: Any = _bit_cast(types.float32)
"""The float32 of an int32's bits."""


def _fma_typer(typingctx: Any, a: Any, b: Any, c: Any) -> tuple[Any, Any]:
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fma(*args)

    return types.float32(types.float32, types.float32, types.float32), codegen


_fma: Any = intrinsic(_fma_typer)
"""a·b + c in float32, rounded once (LLVM's ``llvm.fma``: one instruction on FMA hardware)."""

_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_inline
def _round(
    c0: np.uint64, c1: np.uint64, c2: np.uint64, c3: np.uint64, k0: np.uint64, k1: np.uint64
) -> tuple[np.uint64, np.uint64, np.uint64, np.uint64]:
    """One Philox4x32 round (S-box: two 32×32→64 products; P-box: the words' exchange)."""
    p0 = _M0 * c0
    p1 = _M1 * c2
    return (p1 >> _SHIFT) ^ c1 ^ k0, p1 & _MASK, (p0 >> _SHIFT) ^ c3 ^ k1, p0 & _MASK


@_inline
def philox4x32(
    c0: np.uint64, c1: np.uint64, c2: np.uint64, c3: np.uint64, k0: np.uint64, k1: np.uint64
) -> tuple[np.uint64, np.uint64, np.uint64, np.uint64]:
    """Philox4x32-10 of the counter (c0, c1, c2, c3) under the key (k0, k1), 32-bit words held
    in uint64 (higher bits ignored): four 32-bit words. The rounds are written out, so that a
    loop over counters vectorises."""
    c0, c1, c2, c3, k0, k1 = c0 & _MASK, c1 & _MASK, c2 & _MASK, c3 & _MASK, k0 & _MASK, k1 & _MASK
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + _W0) & _MASK, (k1 + _W1) & _MASK)
    w = np.uint64(2)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + w * _W0) & _MASK, (k1 + w * _W1) & _MASK)
    w = np.uint64(3)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + w * _W0) & _MASK, (k1 + w * _W1) & _MASK)
    w = np.uint64(4)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + w * _W0) & _MASK, (k1 + w * _W1) & _MASK)
    w = np.uint64(5)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + w * _W0) & _MASK, (k1 + w * _W1) & _MASK)
    w = np.uint64(6)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + w * _W0) & _MASK, (k1 + w * _W1) & _MASK)
    w = np.uint64(7)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + w * _W0) & _MASK, (k1 + w * _W1) & _MASK)
    w = np.uint64(8)
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, (k0 + w * _W0) & _MASK, (k1 + w * _W1) & _MASK)
    w = np.uint64(9)
    return _round(c0, c1, c2, c3, (k0 + w * _W0) & _MASK, (k1 + w * _W1) & _MASK)


@_inline
def radius(word: np.uint64) -> np.float32:
    """Box–Muller radius ρ = √(−2·ln u) of a 32-bit word, u = (⌊word/2⌋ + ½)·2⁻³¹ ∈ (0, 1]."""
    u = (_F(np.int32(word >> np.uint64(1))) + _HALF) * _TWO_M31
    bits = _float_bits(u)
    exponent = (bits >> 23) - 126  # u = x·2^exponent, x ∈ [½, 1)
    x = _bits_float((bits & 0x7FFFFF) | 0x3F000000)
    small = x < _SQRT_HALF
    exponent = exponent - np.int32(small)
    x = (x + x if small else x) - _ONE  # ln u = ln(1 + x) + exponent·ln 2, 1 + x ∈ [√½, √2)
    z = x * x
    y = _fma(_fma(_fma(_fma(_P8, x, _P7), x, _P6), x, _P5), x, _P4)
    y = _fma(_fma(_fma(_fma(y, x, _P3), x, _P2), x, _P1), x, _P0) * x * z
    e = _F(np.int32(exponent))
    ln_u = x + (y + _LN2_LO * e - _HALF * z) + _LN2_HI * e
    return np.sqrt(_MINUS_TWO * ln_u)


@_inline
def turn(word: np.uint64) -> tuple[np.float32, np.float32]:
    """(cos θ, sin θ) of θ = 2π·(word + ½)·2⁻³² of a 32-bit word: the top two bits the quarter
    turn, the other 30 the angle t within it."""
    quarter = word >> np.uint64(30)
    t = (_F(np.int32(word & np.uint64(0x3FFFFFFF))) + _HALF) * _TWO_M30 * _QUARTER_TURN
    t2 = t * t
    s = t * _fma(_fma(_fma(_fma(_fma(_S5, t2, _S4), t2, _S3), t2, _S2), t2, _S1), t2, _ONE)
    c = _fma(_fma(_fma(_C6, t2, _C5), t2, _C4), t2, _C3)
    c = _fma(_fma(_fma(c, t2, _C2), t2, _C1), t2, _ONE)
    odd = (quarter & np.uint64(1)) == np.uint64(1)
    cos_negative = ((quarter + np.uint64(1)) & np.uint64(2)) == np.uint64(2)  # quarters 1, 2
    sin_negative = (quarter & np.uint64(2)) == np.uint64(2)  # quarters 2, 3
    cos_q = s if odd else c
    sin_q = c if odd else s
    return (-cos_q if cos_negative else cos_q), (-sin_q if sin_negative else sin_q)


#: Groups (four normals each) per row from which :func:`block_normals` draws a row at a time,
#: vectorised across its groups; narrower rows are drawn a group at a time, vectorised across
#: the rows of the block (a loop of two groups, for six outputs, would not fill a vector).
#: Measured on AVX2: both ways cost the same near 8 groups (32 outputs).
WIDE_GROUPS = 8

#: Normals per block of rows (:func:`block_rows`), 8 KiB of float32: a block's normals are
#: still in the L1 cache when they are used.
BLOCK_VALUES = 2048


@numba.njit(cache=True, nogil=True, error_model="numpy")
def block_rows(n_out: int) -> int:
    """Rows of ``n_out`` columns per block of :data:`BLOCK_VALUES` normals (at least 1)."""
    return max(1, BLOCK_VALUES // max(n_out, 1))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def block_scratch(n_out: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The scratch of :func:`block_normals` for blocks of up to ``rows`` rows of ``n_out``
    columns: the Philox words (uint32) and the transform's normals (float32), both
    (4, max(G, rows)), G = ⌈n_out/4⌉."""
    size = max((n_out + 3) // 4, rows)
    return np.empty((4, size), dtype=np.uint32), np.empty((4, size), dtype=np.float32)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def block_normals(
    out: np.ndarray,
    words: np.ndarray,
    floats: np.ndarray,
    key0: int,
    key1: int,
    first_row: int,
    stream: int,
) -> None:
    """The normals of flat rows ``first_row`` … ``first_row`` + K − 1 of ``stream`` under
    the key (key0, key1) (module docstring) into ``out`` (K, n_out) float32 (rows of
    G = ⌈n_out/4⌉ groups of four, of which the first n_out columns are kept; the rest are the
    groups' spare draws). ``words`` and ``floats`` are :func:`block_scratch` (overwritten).

    The Philox words are computed in one loop and transformed in another: the transform,
    all 32-bit, then fills eight-float vectors, where in one loop with the words' 64-bit
    arithmetic it would fill four. Rows of at least :data:`WIDE_GROUPS` groups are drawn
    one after another, each across its groups; narrower ones a group at a time across the
    block's rows. Either way the values are those of the module docstring, bit for bit."""
    rows, n_out = out.shape[0], out.shape[1]
    groups = (n_out + 3) // 4
    k0, k1 = np.uint64(key0), np.uint64(key1)
    s, zero = np.uint64(stream), np.uint64(0)
    if groups >= WIDE_GROUPS:
        for r in range(rows):
            m = np.uint64(first_row + r)
            for g in range(groups):
                _draw(words, g, np.uint64(g), m, s, zero, k0, k1)
            _transform(floats, words, groups)
            for q in range(4):
                _place(out, floats, q, r, q * groups, min(groups, n_out - q * groups), False)
        return
    first = np.uint64(first_row)
    for g in range(groups):
        counter = np.uint64(g)
        for r in range(rows):
            _draw(words, r, counter, first + np.uint64(r), s, zero, k0, k1)
        _transform(floats, words, rows)
        for q in range(4):
            if q * groups + g < n_out:
                _place(out, floats, q, q * groups + g, 0, rows, True)


@_inline
def _draw(
    words: np.ndarray,
    i: int,
    c0: np.uint64,
    c1: np.uint64,
    c2: np.uint64,
    c3: np.uint64,
    k0: np.uint64,
    k1: np.uint64,
) -> None:
    """The four Philox words of counter (c0, c1, c2, c3) into ``words[:, i]``."""
    w0, w1, w2, w3 = philox4x32(c0, c1, c2, c3, k0, k1)
    words[0, i], words[1, i] = np.uint32(w0), np.uint32(w1)
    words[2, i], words[3, i] = np.uint32(w2), np.uint32(w3)


@_inline
def _transform(floats: np.ndarray, words: np.ndarray, count: int) -> None:
    """Box–Muller of ``words[:, :count]`` into ``floats[:, :count]``: ρ₀·cos θ₁, ρ₀·sin θ₁,
    ρ₂·cos θ₃, ρ₂·sin θ₃ in rows 0 to 3."""
    for i in range(count):
        rho0, rho2 = radius(np.uint64(words[0, i])), radius(np.uint64(words[2, i]))
        cos1, sin1 = turn(np.uint64(words[1, i]))
        cos3, sin3 = turn(np.uint64(words[3, i]))
        floats[0, i] = rho0 * cos1
        floats[1, i] = rho0 * sin1
        floats[2, i] = rho2 * cos3
        floats[3, i] = rho2 * sin3


@_inline
def _place(
    out: np.ndarray, floats: np.ndarray, q: int, index: int, start: int, count: int, down: bool
) -> None:
    """``floats[q, :count]`` into ``out``: along row ``index`` from column ``start``, or with
    ``down`` along column ``index`` from row ``start``."""
    for i in range(count):
        if down:
            out[start + i, index] = floats[q, i]
        else:
            out[index, start + i] = floats[q, i]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def fill_normals(z: np.ndarray, key0: int, key1: int, stream: int) -> None:
    """The normals of every row of ``z`` (n_r, P·B, n_out) float32 under the key (key0,
    key1), flat row n·P·B + r into ``z[n, r]`` (:func:`block_normals`, blocks of
    :func:`block_rows` rows): what the output pass of :mod:`accel.readkernel` draws for the
    same read."""
    rows, n_out = z.shape[1], z.shape[2]
    step = block_rows(n_out)
    words, floats = block_scratch(n_out, step)
    for n in range(z.shape[0]):
        for r in range(0, rows, step):
            block = z[n, r : min(r + step, rows)]
            block_normals(block, words, floats, key0, key1, n * rows + r, stream)
