"""Fast, tabulated response of memristors to constant-voltage pulses.

Under a constant voltage V with |V| > v_th the state equation of :mod:`accel.device` is an
autonomous scalar ODE, dx/dt = k·V·f_s(x)/R(x), with s = sign(V) (only Biolek's window
depends on s). Separating variables gives its flow in closed form up to two integrals::

    τ(x) = ∫ R(u)/f_s(u) du = Roff·F0_s(x) − (Roff − Ron)·F1_s(x)
    F0_s(x) = ∫_{1/2}^{x} du / f_s(u),     F1_s(x) = ∫_{1/2}^{x} u du / f_s(u)
    τ(x(t)) = τ(x(0)) + k·V·t                                       (state after a pulse)
    E = ∫ v·i dt = (V/k)·(F0_s(x(t)) − F0_s(x(0)))                 (energy of the pulse)

F0_s and F1_s depend only on the window and p, not on Ron, Roff, V or the pulse width. So one
``solve_ivp`` run per window and polarity tabulates them (a cubic Hermite spline with the
exact derivatives 1/f and x/f at the nodes), and then any pulse on any device — whatever its
device-to-device parameters, amplitude or width — is one vectorised Newton solve of
τ(x₁) = τ(x₀) + k·V·t. This is exact up to the tabulation error (about 1e-10 in x for the
default grid), which the tests check against direct integration.

Where f_s vanishes at a bound (Joglekar, Prodromakis, Biolek towards its blocking edge) τ
diverges there and the state approaches the bound without reaching it; the table ends a
distance ``EDGE`` from such a bound. With ``none`` the state reaches the bound, stays there
for the rest of the pulse and dissipates V²/R(bound) for the remaining time.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from accel.device import IntegrationError
from accel.windows import get_window

FloatArray = NDArray[np.float64]

#: How close [-] to a bound where f = 0 the table reaches.
EDGE = 1e-9
#: Nodes of the table, graded towards both bounds (x = ½ + ½·tanh(u), u uniform).
NODES = 4001


@dataclass(frozen=True)
class _Table:
    """F0_s and F1_s of one window and polarity on [x_lo, x_hi], as one two-column spline."""

    x_lo: float
    x_hi: float
    spline: CubicHermiteSpline
    window: str
    p: float
    j: float
    sign: float

    def f(self, x: FloatArray) -> FloatArray:
        return get_window(self.window)(x, self.sign, self.p, self.j)

    def f0(self, x: FloatArray) -> FloatArray:
        return self.spline(x)[..., 0]

    def tau(self, x: FloatArray, r_on: FloatArray, r_off: FloatArray) -> FloatArray:
        """τ(x) = Roff·F0(x) − (Roff − Ron)·F1(x) [Ω]."""
        f01 = self.spline(x)
        return r_off * f01[..., 0] - (r_off - r_on) * f01[..., 1]


@cache
def table(window: str, p: float, j: float, sign: float) -> _Table:
    """Tabulate F0_s, F1_s for ``window`` with exponent ``p``, scale ``j`` and polarity ``sign``.

    Cached: each (window, p, j, sign) is integrated once per process.
    """
    f = get_window(window)

    def window_at(x: float) -> float:
        return float(f(np.array([x]), np.array([sign]), p, j)[0])

    x_lo = 0.0 if window_at(0.0) > 0 else EDGE
    x_hi = 1.0 if window_at(1.0) > 0 else 1.0 - EDGE
    u_max = np.arctanh(1.0 - 2.0 * EDGE)
    nodes = 0.5 + 0.5 * np.tanh(np.linspace(-u_max, u_max, NODES))
    nodes = np.unique(np.clip(np.concatenate([[x_lo], nodes, [x_hi]]), x_lo, x_hi))

    def rhs(x: float, y: FloatArray) -> FloatArray:
        inv = 1.0 / window_at(x)
        return np.array([inv, x * inv])

    values = np.zeros((nodes.size, 2))
    middle = int(np.searchsorted(nodes, 0.5))
    for side in (nodes[middle:], nodes[:middle][::-1]):
        if side.size == 0:
            continue
        sol = solve_ivp(
            rhs,
            (0.5, float(side[-1])),
            [0.0, 0.0],
            method="DOP853",
            t_eval=side,
            rtol=1e-12,
            atol=1e-14,
        )
        if not sol.success:
            raise IntegrationError(f"tabulating the {window} window failed: {sol.message}")
        values[np.searchsorted(nodes, side)] = sol.y.T
    inv_f = 1.0 / f(nodes, np.full(nodes.size, sign), p, j)
    slopes = np.column_stack([inv_f, nodes * inv_f])
    return _Table(
        float(nodes[0]),
        float(nodes[-1]),
        CubicHermiteSpline(nodes, values, slopes),
        window,
        p,
        j,
        sign,
    )


def _solve_tau(
    tab: _Table,
    target: FloatArray,
    x_guess: FloatArray,
    r_on: FloatArray,
    r_off: FloatArray,
) -> FloatArray:
    """Solve τ(x) = target on [x_lo, x_hi] by safeguarded Newton (τ is increasing in x).

    Iterates only on the devices not yet converged (|Δx| <= 1e-13, the table's resolution).
    """
    x = np.clip(x_guess, tab.x_lo, tab.x_hi)
    lo = np.full_like(x, tab.x_lo)
    hi = np.full_like(x, tab.x_hi)
    todo = np.arange(x.size)
    for _ in range(60):
        xt, rt, ft = x[todo], r_on[todo], r_off[todo]
        residual = tab.tau(xt, rt, ft) - target[todo]
        lo[todo] = np.where(residual < 0, xt, lo[todo])
        hi[todo] = np.where(residual > 0, xt, hi[todo])
        newton = xt - residual * tab.f(xt) / (ft - (ft - rt) * xt)
        inside = (newton >= lo[todo]) & (newton <= hi[todo])
        x_new = np.where(inside, newton, 0.5 * (lo[todo] + hi[todo]))
        x[todo] = x_new
        todo = todo[(np.abs(x_new - xt) > 1e-13) & (hi[todo] - lo[todo] > 1e-13)]
        if todo.size == 0:
            break
    return x


def pulse_response(
    window: str,
    p: float,
    j: float,
    x0: FloatArray,
    v_v: FloatArray,
    width_s: FloatArray,
    r_on_ohm: FloatArray,
    r_off_ohm: FloatArray,
    k_drift: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """State after, and energy of, one constant-voltage pulse per device (all above threshold).

    Parameters
    ----------
    window, p, j
        The window function and its parameters (see :mod:`accel.windows`).
    x0 : ndarray, shape (n,)
        States before the pulse [-].
    v_v : ndarray, shape (n,)
        Pulse voltages [V], each with |v| above its device's threshold and v != 0.
    width_s : ndarray, shape (n,)
        Pulse widths [s].
    r_on_ohm, r_off_ohm : ndarray, shape (n,)
        Per-device Ron and Roff [Ω].
    k_drift : ndarray, shape (n,)
        Per-device k = µv·Ron/D² [s⁻¹·A⁻¹].

    Returns
    -------
    x1 : ndarray, shape (n,)
        States after the pulse [-].
    energy_j : ndarray, shape (n,)
        ∫v·i dt over the pulse [J].
    """
    x1 = np.empty_like(x0)
    energy = np.empty_like(x0)
    for sign in (1.0, -1.0):
        sel = np.sign(v_v) == sign
        if not np.any(sel):
            continue
        tab = table(window, float(p), float(j), sign)
        r_on, r_off, k, v = r_on_ohm[sel], r_off_ohm[sel], k_drift[sel], v_v[sel]
        xs = x0[sel]
        # A state on a bound where f = 0 (outside the table) cannot move: it dissipates only.
        stuck = (xs < tab.x_lo) | (xs > tab.x_hi)
        xs = np.clip(xs, tab.x_lo, tab.x_hi)
        target = tab.tau(xs, r_on, r_off) + k * v * width_s[sel]
        # A target past the table's end is reached early (only window "none" has a finite τ
        # at its bound): the state waits there, dissipating V²/R(bound), for the time left.
        bound = tab.x_hi if sign > 0 else tab.x_lo
        t_left = np.maximum((target - tab.tau(np.full_like(xs, bound), r_on, r_off)) / (k * v), 0)
        x_end = np.where(t_left > 0, bound, _solve_tau(tab, target, xs, r_on, r_off))
        e = (v / k) * (tab.f0(x_end) - tab.f0(xs))
        e = e + v * v / (r_off - (r_off - r_on) * bound) * t_left
        x_end = np.where(stuck, x0[sel], x_end)
        e = np.where(stuck, v * v / (r_off - (r_off - r_on) * x0[sel]) * width_s[sel], e)
        x1[sel], energy[sel] = x_end, e
    return x1, energy
