"""IR drop: the linear map a crossbar with resistive wires implements, from row volts to currents.

The network (R rows × P physical columns of cells, conductances G [S]): row i is driven at its
left end by an ideal source through one wire segment and runs past the cells (i, 0..P−1) with
one segment between neighbours; column j runs from cell (0, j) down to cell (R−1, j) and then
through one more segment into its TIA's virtual ground (0 V). Every segment has the same
resistance r = ``r_line_ohm`` [Ω] (NeuroSim derives it per cell from the technology node's wire
geometry; Chen, Peng and Yu, IEEE TCAD 2018). The 2·R·P wire-node voltages satisfy
Kirchhoff's current law; the result is the R×P map ``transfer`` from row volts to column
currents and the R×R ``source`` map whose quadratic form is the power drawn (:class:`IRDrop`).

Two solvers (:data:`IR_DROP_SOLVERS`, chosen by ``CrossbarConfig.ir_drop``):

* ``"exact"`` (:func:`solve_ir_drop`): the nodal equations solved directly, column by column
  (a Schur-complement sweep, no iteration and no tolerance): it agrees with an independent
  sparse nodal solve to ~1e-13 relative at any r (``tests/accel/test_irdrop.py`` checks
  16×16, 64×64 and 128×128 pairs at 100 Ω, the largest a scenario accepts).
* ``"approx"`` (:func:`approx_ir_drop`): first order in r. Its error is ≈ 1.1·δ², where δ is
  the relative drop it predicts, ‖T − G‖/‖G‖; it refuses (``ValueError``) arrays where
  δ > :data:`APPROX_MAX_DROP` = 0.08, where that estimate would pass ~0.7 %, so whatever it
  returns is within 1 % of the exact solve. For 16×16, 64×64 and 128×128 differential pairs
  of uniform weights (δ = 0.034, 0.32 and 0.65 at 2.5 Ω) that is r ≲ 6, 0.4 and 0.1 Ω.

Timings, one tile of 128×128 differential pairs of uniform weights (128 × 256 cells), on an
"AMD EPYC" (/proc/cpuinfo model name, 2 vCPUs), best of 3–5 in one run: :func:`solve_ir_drop`
0.26 s; the previous exact solver (one ``scipy.sparse.linalg.splu`` of the whole 65 536-node
system, 128 right-hand sides through it) 1.07 s with one BLAS thread, 5.7–16 s with the
default two; :func:`approx_ir_drop` 1–5 ms.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve, solve_banded

FloatArray = NDArray[np.float64]

#: Largest first-order relative drop ‖T₁ − G‖/‖G‖ :func:`approx_ir_drop` accepts [-]; its error
#: (≈ 1.1·δ², measured) is then below 1 % of the exact solve.
APPROX_MAX_DROP = 0.08


class IRDrop(NamedTuple):
    """The linear map a resistive array implements, from row voltages to currents.

    ``transfer[i, j]``: current into column j's virtual ground per volt on row i [S], so
    I = v @ transfer. ``source[i, k]``: current drawn from row k's driver per volt on row i
    [S], so the power delivered is v @ source @ v (``None`` when not computed).
    """

    transfer: FloatArray
    source: FloatArray | None


def _conductances(g_s: ArrayLike, r_line_ohm: float) -> FloatArray:
    """``g_s`` as a float array, after checking it and ``r_line_ohm``."""
    g = np.asarray(g_s, dtype=float)
    if g.ndim != 2 or not np.all(np.isfinite(g) & (g >= 0)):
        raise ValueError("g_s must be a finite 2-D array of conductances >= 0")
    if not (math.isfinite(r_line_ohm) and r_line_ohm > 0):
        raise ValueError(f"r_line_ohm must be finite and > 0, got {r_line_ohm}")
    return g


def solve_ir_drop(g_s: ArrayLike, r_line_ohm: float) -> IRDrop:
    """Solve a crossbar's resistive network with line resistance exactly, column by column.

    With g_w = 1/r, G_j = diag(G[:, j]) and C_j the R×R tridiagonal matrix of column j's wire
    (2·g_w on the diagonal, g_w at the top node, −g_w beside it; the bottom node's second g_w
    is its TIA segment) plus G_j, eliminating column j's wire nodes leaves the admittance
    seen from the row-wire nodes a_j = a[:, j] into column j and everything to its right::

        Y_j = G_j − G_j·C_j⁻¹·G_j + Z_j,    Z_j = g_w·(g_w·I + Y_{j+1})⁻¹·Y_{j+1},  Z_{P−1} = 0

    (Z_j: the row segments between a_j and a_{j+1} in series with Y_{j+1}). Current continuity
    through those segments gives a_j = K_j·a_{j−1} with K_j = g_w·(g_w·I + Y_j)⁻¹ and
    a_{−1} = v (the drivers), and column j's TIA current is g_w·c[R−1, j] = q_jᵀ·a_j with
    q_j = g_w·G_j·C_j⁻¹·e_{R−1}. So ``transfer[:, j]`` = (q_jᵀ·K_j·K_{j−1}···K_0)ᵀ, accumulated
    from the right, and ``source`` = g_w·(g_w·I + Y_0)⁻¹·Y_0, the admittance the drivers see.
    Each column costs one tridiagonal solve (R + 1 right-hand sides), one R×R Cholesky
    factorisation and solve, and one product with the rows accumulated so far: O(P·R³ + P²·R²)
    in all. Every step is a direct solve of a symmetric positive-definite matrix (g_w·I + Y_j
    has eigenvalues >= g_w), so the result is exact up to rounding: ~1e-13 relative to an
    independent sparse nodal solve. The R×R operations are too small to gain from BLAS
    threads: run it on one (0.26 s per 128×256 array against 3.5–4.5 s with two threads on the
    machine of the module docstring). The command-line tools do (:func:`memcosim.cli.run_cli`);
    elsewhere use ``threadpoolctl.threadpool_limits(1)`` around the call — this function does
    not change the process-wide setting itself.

    Parameters
    ----------
    g_s : array_like, shape (R, P)
        Cell conductances [S], >= 0.
    r_line_ohm : float
        Resistance of one wire segment [Ω], > 0.

    Returns
    -------
    IRDrop
        ``transfer`` (R, P) and ``source`` (R, R), both [S].

    Examples
    --------
    One cell, three segments in series with it (driver, nothing between, TIA):

    >>> t = solve_ir_drop([[1e-3]], 10.0).transfer
    >>> round(float(t[0, 0]) * 1e3, 6)  # 1/(1000 + 2·10) Ω, in mS
    0.980392
    """
    g = _conductances(g_s, r_line_ohm)
    rows, cols = g.shape
    gw = 1.0 / r_line_ohm
    eye = np.eye(rows)
    degree = np.full(rows, 2.0)
    degree[0] = 1.0  # the top node has one neighbour (for R = 1: only the TIA segment)
    band = np.zeros((3, rows))  # C_j in solve_banded's layout; the diagonal is set per column
    band[0, 1:] = -gw
    band[2, :-1] = -gw
    rhs = np.zeros((rows, rows + 1))  # [G_j | e_{R−1}]
    rhs[-1, -1] = 1.0
    diag = np.arange(rows)
    tia = np.empty((cols, rows))  # row j': TIA current of column j' per volt on a_{j−1}
    z = np.zeros((rows, rows))
    for j in range(cols - 1, -1, -1):
        gj = g[:, j]
        band[1] = gw * degree + gj
        rhs[diag, diag] = gj
        s = solve_banded((1, 1), band, rhs, check_finite=False)
        y = z - gj[:, None] * s[:, :rows]
        y[diag, diag] += gj
        y = 0.5 * (y + y.T)
        tia[j] = gw * gj * s[:, rows]
        factor = cho_factor(gw * eye + y, check_finite=False)
        k = cho_solve(factor, gw * eye, check_finite=False)
        tia[j:] = tia[j:] @ k
        z = k @ y
        z = 0.5 * (z + z.T)
    return IRDrop(tia.T.copy(), z)


def approx_ir_drop(g_s: ArrayLike, r_line_ohm: float) -> IRDrop:
    """First-order IR drop: wire voltages from the ideal cell currents, one correction.

    With ideal wires cell (i, j) carries v_i·G_ij. Those currents, flowing in the wires,
    lower row i's voltage at cell j by r·Σ_{s≤j} Σ_{m≥s} i_im and raise column j's voltage
    at cell i by r·Σ_{k≥i} Σ_{m≤k} i_mj; each cell then carries G_ij·(row − column voltage).
    For a unit volt on row p this is, in closed form,
    T[p, j] = G_pj·(1 − r·Σ_{s≤j} Σ_{m≥s} G_pm) − r·G_pj·Σ_i G_ij·(R − max(i, p)),
    three array operations and one R×R by R×P product. The power is taken from the ideal
    read (``source`` is ``None``).

    Validated range: the neglected terms are of second order in the drop δ = ‖T − G‖/‖G‖
    this computes (δ ≈ r·Ḡ·P²/2 for rows of P cells of mean conductance Ḡ). Measured against
    :func:`solve_ir_drop` for 16×32, 64×128 and 128×256 cells, conductances uniform in
    [1e-6, 1e-4] S, all 1e-4 S, or differential pairs of uniform weights, r from 0.01 to
    2.5 Ω, the relative error ‖T_approx − T‖/‖T‖ is 1.02–1.10·δ² wherever δ < 0.3 (e.g.
    64×128 uniform: 0.0015 % at 0.01 Ω, 0.15 % at 0.1 Ω, 14 % at 1 Ω). Arrays with
    δ > :data:`APPROX_MAX_DROP` are refused, so a result is within ~0.7 % of the exact solve.

    Parameters
    ----------
    g_s : array_like, shape (R, P)
        Cell conductances [S], >= 0.
    r_line_ohm : float
        Resistance of one wire segment [Ω], > 0.

    Returns
    -------
    IRDrop
        ``transfer`` (R, P) [S] and ``source`` ``None``.

    Raises
    ------
    ValueError
        If the first-order drop exceeds :data:`APPROX_MAX_DROP` (``r_line_ohm`` too large for
        this array): use :func:`solve_ir_drop` (``ir_drop="exact"``).
    """
    g = _conductances(g_s, r_line_ohm)
    rows = g.shape[0]
    # Current through row segment s per volt: Σ_{m>=s} G_pm; drop at cell j: r·Σ_{s<=j}.
    tail = np.cumsum(g[:, ::-1], axis=1)[:, ::-1]
    row_v = 1.0 - r_line_ohm * np.cumsum(tail, axis=1)
    idx = np.arange(rows)
    k = (rows - np.maximum(idx[:, None], idx[None, :])).astype(float)  # K[p, i] = R − max(i, p)
    transfer = g * row_v - r_line_ohm * g * (k @ g)
    norm = np.linalg.norm(g)
    drop = np.linalg.norm(transfer - g) / norm if norm > 0 else 0.0
    if drop > APPROX_MAX_DROP:
        raise ValueError(
            f"r_line_ohm = {r_line_ohm:g} is outside approx_ir_drop's validated range for this "
            f"{g.shape[0]}x{g.shape[1]} array (first-order drop {drop:.1%} > "
            f"{APPROX_MAX_DROP:.0%}, error would exceed ~1 %); use ir_drop='exact'"
        )
    return IRDrop(transfer, None)


#: IR-drop solvers by name (``CrossbarConfig.ir_drop``).
IR_DROP_SOLVERS = {"exact": solve_ir_drop, "approx": approx_ir_drop}
