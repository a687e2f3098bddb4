"""Three-level multi-modal fusion (the paper's "Multi-Modal Fusion Method"), plus the occupancy
estimate and its IoU against ground truth.

Data level (numpy, this module)
    Confidence weights ``w_i = (1 / s_i^2) / sum_j (1 / s_j^2)`` (:func:`inverse_variance_weights`)
    and fused observations ``Z = sum_i w_i Z_i`` over commensurate quantities:

    - pose: GPS against IMU dead reckoning (:class:`PoseFusion`);
    - occupancy: LiDAR against vision evidence (:class:`OccupancyFusion`).

    ``s_i^2`` is either the sensor's noise model (``method="fixed"``) or, by default
    (``method="adaptive"``), a running estimate from its residuals (:class:`ResidualVariance`),
    so that a sensor that degrades loses weight by itself.

Feature level (torch, :class:`GatedFusion`)
    ``alpha = sigmoid(W_g [f_geo, f_sem])``, ``f = alpha * f_geo + (1 - alpha) * f_sem`` with a
    learnable ``W_g``, trained jointly with the Q-network.

Decision level (torch, :class:`DecisionFusion`, :func:`fuse_q_values`)
    Per-modality states ``s^(i)``, ``i`` in (lidar, vision, imu_gps), one parameter-shared
    Q-network, and ``Q = sum_i w_i Q^(i)``. The environment provides the states and weights
    (``info["modality_states"]``, ``info["decision_weights"]``); ``nav.agents`` calls this API.

The torch classes live in :mod:`nav._fusion_nn` and are imported on first use of their names
here, so the environment does not pay torch's import time.

Occupancy estimate
    :class:`OccupancyMap` is a clamped log-odds grid (OctoMap's inverse sensor model, [1]_);
    :func:`iou` compares an estimate with ground truth.

References
----------
.. [1] A. Hornung, K. M. Wurm, M. Bennewitz, C. Stachniss, W. Burgard, "OctoMap: an efficient
   probabilistic 3D mapping framework based on octrees", Autonomous Robots 34 (2013) 189-206.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nav.kernels import (
    add_clamped,
    gather_negated,
    lidar_evidence,
    logistic_or_wall,
    squared_residuals,
    vision_evidence,
)
from nav.sensors import LidarScan, LocalWindow, VisionFrame

#: Per vision label code (label + 1: UNSEEN, FREE, STATIC, DYNAMIC): seen, and occupancy Z.
_SEEN = np.array([0.0, 1.0, 1.0, 1.0])
_Z_VISION = np.array([0.0, 0.0, 1.0, 1.0])
_Z_OR_UNKNOWN = np.array([0.5, 0.0, 1.0, 1.0])  # occupancy per code, 0.5 when not seen
_NO_INDEX = np.zeros(0, dtype=np.int64)  # an empty evidence set (OccupancyMap.add_sets)
_NO_DELTA = np.zeros(0)

#: Ways of setting the data-level variances.
FUSION_METHODS = ("adaptive", "fixed")

_TORCH_NAMES = ("GatedFusion", "DecisionFusion", "fuse_q_values")


def __getattr__(name: str) -> Any:  # PEP 562: torch-based classes on first use
    if name in _TORCH_NAMES:
        from nav import _fusion_nn

        return getattr(_fusion_nn, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


# ============================================================================ weights
def inverse_variance_weights(variances: np.ndarray | Sequence[float], axis: int = -1) -> np.ndarray:
    """Confidence weights ``w_i = (1/s_i^2) / sum_j (1/s_j^2)`` along ``axis``.

    A variance that is ``nan`` or ``inf`` marks a sensor with no data: its weight is 0. If no
    sensor has data, all weights are 0. A variance of 0 takes all the weight (shared equally
    among zeros).

    Parameters
    ----------
    variances : array_like, shape (..., M)
        Error variances ``s_i^2`` (any unit, the same for all i); must be >= 0 or nan/inf.

    Returns
    -------
    ndarray, shape (..., M)
        Weights in [0, 1] summing to 1 along ``axis`` (or all 0).

    Examples
    --------
    >>> inverse_variance_weights([0.05**2, 0.01**2]).round(4).tolist()
    [0.0385, 0.9615]
    >>> inverse_variance_weights([1.0, np.nan]).tolist()
    [1.0, 0.0]
    """
    var = np.asarray(variances, dtype=float)
    if var.ndim == 1:
        return np.array(inverse_variance_weight_list(var.tolist()))
    if np.any(var < 0):
        raise ValueError(f"variances must be >= 0, got {var}")
    usable = np.isfinite(var)
    zero = usable & (var == 0)
    any_zero = np.any(zero, axis=axis, keepdims=True)
    with np.errstate(divide="ignore"):
        precision = np.where(usable & ~zero, 1.0 / np.where(usable, var, 1.0), 0.0)
    precision = np.where(any_zero, zero.astype(float), precision)
    total = precision.sum(axis=axis, keepdims=True)
    return np.where(total > 0, precision / np.where(total > 0, total, 1.0), 0.0)


def inverse_variance_weight_list(var: Sequence[float]) -> list[float]:
    """:func:`inverse_variance_weights` of one vector ``var`` of M floats, as a list of M
    floats (plain Python, for the few sensors of a step: no array is built).

    >>> inverse_variance_weight_list([1.0, 3.0, math.inf])
    [0.75, 0.25, 0.0]
    """
    precision = []
    zero = False
    for v in var:
        if v < 0:
            raise ValueError(f"variances must be >= 0, got {list(var)}")
        zero = zero or v == 0
        precision.append(1.0 / v if 0 < v < math.inf else 0.0)
    if zero:
        precision = [1.0 if v == 0 else 0.0 for v in var]
    total = sum(precision)
    return [p / total for p in precision] if total > 0 else precision


class ResidualVariance:
    """Running variance estimate from residuals: ``s^2 <- (1 - lam) s^2 + lam r^2``.

    Parameters
    ----------
    initial : array_like, shape (M,)
        Starting variances (the noise model's) [unit^2].
    smoothing : float
        ``lam`` in (0, 1]: the weight of the newest residual (time constant ``1/lam`` steps).
    floor : array_like, shape (M,), optional
        Lower bound of the estimate (default: ``initial``): a sensor is never trusted more than
        its noise model allows.
    """

    def __init__(
        self,
        initial: np.ndarray | Sequence[float],
        smoothing: float,
        floor: np.ndarray | Sequence[float] | None = None,
    ) -> None:
        if not 0 < smoothing <= 1:
            raise ValueError(f"smoothing must be in (0, 1], got {smoothing}")
        self.initial = [float(v) for v in initial]
        self.floor = list(self.initial) if floor is None else [float(v) for v in floor]
        self.smoothing = float(smoothing)
        self._keep = 1.0 - self.smoothing  # 1 - lam
        self._var = list(self.initial)

    @property
    def variance(self) -> np.ndarray:
        """The current estimates, shape (M,) (a new array)."""
        return np.array(self._var)

    @property
    def values(self) -> list[float]:
        """The current estimates as a list (a copy)."""
        return list(self._var)

    def reset(self, index: int | None = None) -> None:
        """Back to the initial variances (only estimate ``index`` when given)."""
        if index is None:
            self._var = list(self.initial)
        else:
            self._var[index] = self.initial[index]

    def update(
        self, residual_sq: Sequence[float], observed: Sequence[bool] | None = None
    ) -> list[float]:
        """Fold in one step's mean squared residual per sensor; sensors not ``observed`` keep
        their estimate. Returns the new variances (a list)."""
        lam, keep, var, floor = self.smoothing, self._keep, self._var, self.floor
        if len(residual_sq) != len(var) or (observed is not None and len(observed) != len(var)):
            raise ValueError(f"expected {len(var)} residuals (and observed flags)")
        for i, r in enumerate(residual_sq):  # a plain loop: M is two or three, every step
            if observed is None or observed[i]:
                v = keep * var[i] + lam * float(r)
                var[i] = floor[i] if floor[i] > v else v  # max(v, floor), nan kept
        return list(var)


# ============================================================================ pose
class PoseFusion:
    """Data-level pose fusion: GPS fix against IMU dead reckoning.

    Each step the IMU propagates the previous fused pose, ``Z_imu = P_prev + delta_imu``, and the
    fused pose is ``P = w_gps Z_gps + w_imu Z_imu`` with inverse-variance weights. The variance of
    ``Z_imu`` is the previous pose variance plus one step of IMU error, ``s_imu^2 = V_prev + Q``
    (so dead reckoning loses weight the longer it runs alone), and that of ``Z_gps`` is ``R``;
    after the update ``V = 1 / (1/R + 1/s_imu^2)`` (this is a per-axis Kalman filter).

    ``method="fixed"`` takes ``Q`` and ``R`` from the noise models (IMU:
    :meth:`nav.sensors.Imu.model_step_variance`; GPS: ``sigma^2``). ``method="adaptive"``
    estimates them from residuals with a running mean (:class:`ResidualVariance`, floored at the
    noise model): ``Q`` from the IMU displacement against the commanded one-cell move (no move
    where it would leave the grid), ``R`` from the innovation ``nu = Z_gps - Z_imu``, whose
    expected square is ``R + s_imu^2``, as ``nu^2 - s_imu^2``. A drifting GPS therefore shows a
    growing innovation and loses weight; a biased IMU shows a growing step residual. A missing
    GPS fix has weight 0.

    The innovation also carries the fused pose's own error, which ``V`` does not know about:
    after a drift, the error the pose took on would keep the clean GPS distrusted (and the
    pose on dead reckoning) long after the drift ends. So the adaptive method also checks the
    GPS against itself: the step of two successive fixes against the IMU's displacement,
    ``e = (Z_gps,t - Z_gps,t-1) - delta_imu``, independent of the fused pose, has
    ``E[e^2] = 2 sigma^2 + Q`` for a sound GPS. When ``R`` has grown past
    :data:`DISTRUSTED_RATIO` times its noise model and the last :data:`REACQUIRE_STEPS` steps
    each had ``e^2 <= REACQUIRE_RATIO (2 sigma^2 + Q)``, the GPS counts as reacquired: ``R``
    restarts from its noise model (this step's innovation is not folded in), so the fused pose
    moves back to the fixes. A drift of 0.1 m/step is 7 sigma of ``e`` with the default
    noise, so it never passes. Without degradation ``R`` seldom grows that far, and when it
    does the cause is the same — the pose's own error, from dead reckoning, blamed on a sound
    GPS — so the reset helps there too (it fired in one of the 50 episodes of the perception
    study's undegraded multi-modal run, bringing a 0.07 m pose error down to 0.02 m). A GPS
    that jumps to a constant offset looks sound to this check once the jump is past; with only
    GPS and IMU it cannot be told from an error of the fused pose.

    Parameters
    ----------
    gps_noise_m : float
        GPS noise model sigma [m].
    imu_step_variance : callable (t, move_m) -> float
        IMU noise model one-step variance [m^2].
    bounds_m : array_like, shape (3,)
        Extent of the grid [m] (positions lie in ``[0, bounds_m)``).
    method : {"adaptive", "fixed"}
    smoothing : float
        Residual EMA weight (adaptive method).
    """

    def __init__(
        self,
        gps_noise_m: float,
        imu_step_variance: Any,
        bounds_m: np.ndarray | Sequence[float],
        method: str = "adaptive",
        smoothing: float = 0.2,
    ) -> None:
        if method not in FUSION_METHODS:
            raise ValueError(f"fusion method {method!r} unknown; expected one of {FUSION_METHODS}")
        self.method = method
        self.gps_var = float(gps_noise_m) ** 2
        self._imu_var = imu_step_variance
        self.bounds_m = np.asarray(bounds_m, dtype=float)
        self._bounds = self.bounds_m.tolist()
        #: running estimates of (R, Q): GPS variance and IMU one-step variance [m^2]
        self.tracker = ResidualVariance([self.gps_var, float(imu_step_variance(1, 1.0))], smoothing)
        self._pose_var = 0.0
        self.position_m = np.zeros(3)
        self.weights = np.array([0.5, 0.5])
        self._last_gps: tuple[float, float, float] | None = None
        self._consistent_steps = 0

    def reset(self, position_m: np.ndarray | Sequence[float]) -> None:
        """Start from a known pose (the take-off point, variance 0)."""
        self.position_m = np.array(position_m, dtype=float)
        self.tracker.reset()
        self._pose_var = 0.0
        self.weights = np.array([0.5, 0.5])
        self._last_gps = None
        self._consistent_steps = 0

    def _gps_step_residual(self, gps: tuple[float, float, float], imu: Sequence[float]) -> float:
        """``e^2`` per axis: the step between this fix and the last against the IMU's
        displacement (``nan`` without a last fix)."""
        last = self._last_gps
        if last is None:
            return math.nan
        (gx, gy, gz), (g0x, g0y, g0z), (dx, dy, dz) = gps, last, imu
        return ((gx - g0x - dx) ** 2 + (gy - g0y - dy) ** 2 + (gz - g0z - dz) ** 2) / 3.0

    def variance(self) -> float:
        """Variance of the fused pose per axis [m^2]."""
        return self._pose_var

    def update(
        self,
        gps_m: np.ndarray,
        imu_delta_m: np.ndarray,
        command_delta_m: np.ndarray | Sequence[float],
        t: int,
    ) -> np.ndarray:
        """Fuse one step; returns the fused position [m] (a new array)."""
        # plain-float arithmetic on the three axes: this runs every step
        px, py, pz = self.position_m.tolist()
        cx, cy, cz = map(float, command_delta_m)
        bx, by, bz = self._bounds
        tx, ty, tz = px + cx, py + cy, pz + cz
        inside = 0.0 <= tx < bx and 0.0 <= ty < by and 0.0 <= tz < bz
        if not inside:  # the commanded move would leave the grid: expect no move
            tx, ty, tz = px, py, pz
        dx, dy, dz = imu_delta_m.tolist()
        ix, iy, iz = px + dx, py + dy, pz + dz
        gx, gy, gz = gps_m.tolist()
        have_gps = not (math.isnan(gx) or math.isnan(gy) or math.isnan(gz))
        q_model = self._imu_var(t, abs(cx) + abs(cy) + abs(cz) if inside else 0.0)
        if self.method == "adaptive":
            r_imu = ((ix - tx) ** 2 + (iy - ty) ** 2 + (iz - tz) ** 2) / 3.0
            r_prev, q_prev = self.tracker.values
            var_imu = self._pose_var + (q_prev if q_prev > q_model else q_model)
            if have_gps:
                e2 = self._gps_step_residual((gx, gy, gz), (dx, dy, dz))
                sound = e2 <= REACQUIRE_RATIO * (2.0 * self.gps_var + q_model)  # False if nan
                self._consistent_steps = self._consistent_steps + 1 if sound else 0
                self._last_gps = (gx, gy, gz)
                distrusted = r_prev > DISTRUSTED_RATIO * self.gps_var
                if distrusted and self._consistent_steps >= REACQUIRE_STEPS:
                    self.tracker.reset(0)  # reacquired: R back to the noise model, and kept
                    r_gps, q = self.tracker.update((0.0, r_imu), (False, True))  # this step
                else:
                    nu2 = ((gx - ix) ** 2 + (gy - iy) ** 2 + (gz - iz) ** 2) / 3.0
                    r_gps, q = self.tracker.update((max(nu2 - var_imu, 0.0), r_imu))
            else:
                self._last_gps, self._consistent_steps = None, 0
                r_gps, q = self.tracker.update((0.0, r_imu), (False, True))
            var_imu = self._pose_var + (q if q > q_model else q_model)
        else:
            r_gps, var_imu = self.gps_var, self._pose_var + q_model
        if not have_gps:
            self.weights = _IMU_ONLY
            self._pose_var = var_imu
            self.position_m = np.array([ix, iy, iz])
            return self.position_m.copy()
        p_gps, p_imu = 1.0 / r_gps, (1.0 / var_imu if var_imu > 0 else math.inf)
        if math.isinf(p_imu):
            w_gps, w_imu = 0.0, 1.0
        else:
            w_gps = p_gps / (p_gps + p_imu)
            w_imu = 1.0 - w_gps
        self.weights = np.array([w_gps, w_imu])
        self._pose_var = 1.0 / (p_gps + p_imu) if var_imu > 0 else 0.0
        self.position_m = np.array(
            [w_imu * ix + w_gps * gx, w_imu * iy + w_gps * gy, w_imu * iz + w_gps * gz]
        )
        return self.position_m.copy()


#: Successive self-consistent GPS steps after which the GPS counts as reacquired
#: (:class:`PoseFusion`; assumption: three, so that one lucky step does not restore trust).
REACQUIRE_STEPS = 3
#: Bound on e^2 / (2 sigma^2 + Q) of a self-consistent GPS step (assumption: 4, the mean of
#: three axes' chi-square exceeding it with probability 0.7 %).
REACQUIRE_RATIO = 4.0
#: R above this many times the GPS noise model's variance: the GPS is distrusted (assumption:
#: 25, a 5x larger sigma, which a sound GPS's innovations do not reach).
DISTRUSTED_RATIO = 25.0

#: Weights (gps, imu) without a GPS fix.
_IMU_ONLY = np.array([0.0, 1.0])
_IMU_ONLY.setflags(write=False)


# ============================================================================ occupancy
@dataclass(frozen=True)
class OccupancyParams:
    """Inverse sensor model of the occupancy map and settings of occupancy fusion.

    Attributes
    ----------
    p_hit, p_miss : float
        Occupancy probability implied by one LiDAR "occupied" / "free" observation (OctoMap
        defaults 0.7 / 0.4, [1]_: a LiDAR return is more reliable than a pass-through).
    vision_p_hit, vision_p_miss : float
        The same for a vision label (assumption: symmetric 0.7 / 0.3, since label flips are
        symmetric between the classes).
    p_min, p_max : float
        Clamping of the map's probability (OctoMap defaults 0.1192 / 0.971, [1]_): keeps the map
        able to follow moving obstacles.
    lidar_sigma, vision_sigma : float
        Noise-model sigma of each sensor's occupancy reports, used by the fixed method and as
        the adaptive estimate's floor (Table 1: 0.05 each).
    smoothing : float
        Residual EMA weight of the adaptive method (assumption: 0.2, a 5-step time constant,
        fast enough to react within an occlusion).
    """

    p_hit: float = 0.7
    p_miss: float = 0.4
    vision_p_hit: float = 0.7
    vision_p_miss: float = 0.3
    p_min: float = 0.1192
    p_max: float = 0.971
    lidar_sigma: float = 0.05
    vision_sigma: float = 0.05
    smoothing: float = 0.2

    def __post_init__(self) -> None:
        for name in ("p_hit", "p_miss", "vision_p_hit", "vision_p_miss", "p_min", "p_max"):
            value = getattr(self, name)
            if not 0 < value < 1:
                raise ValueError(f"occupancy {name} must be in (0, 1), got {value}")
        if not self.p_miss < 0.5 < self.p_hit:
            raise ValueError("occupancy p_miss must be < 0.5 < p_hit")
        if not self.vision_p_miss < 0.5 < self.vision_p_hit:
            raise ValueError("occupancy vision_p_miss must be < 0.5 < vision_p_hit")
        if not self.p_min < 0.5 < self.p_max:
            raise ValueError("occupancy p_min must be < 0.5 < p_max")

    @property
    def l_hit(self) -> float:
        """Log-odds added by an "occupied" observation."""
        return _logit(self.p_hit)

    @property
    def l_miss(self) -> float:
        """Log-odds added by a "free" observation (negative)."""
        return _logit(self.p_miss)


class OccupancyMap:
    """Clamped log-odds occupancy grid over the world, padded so that a sensor window centred on
    any voxel of the grid adds in without bounds checks.

    Parameters
    ----------
    shape : tuple of int (nx, ny, nz)
    window : LocalWindow
        The evidence window.
    params : OccupancyParams

    Attributes
    ----------
    log_odds : ndarray of float, shape (nx + 2 hx, ny + 2 hy, nz + 2 hz)
        Padded log-odds; the world's voxel ``(x, y, z)`` is at ``(x + hx, y + hy, z + hz)``.
        Evidence that falls in the padding is kept there and never read as the world's.
    inside : ndarray of bool, same shape
        Which padded voxels belong to the world.
    """

    def __init__(self, shape: Sequence[int], window: LocalWindow, params: OccupancyParams) -> None:
        self.shape = tuple(int(s) for s in shape)
        self.window = window
        self.params = params
        self._lmin, self._lmax = _logit(params.p_min), _logit(params.p_max)
        padded = tuple(n + 2 * h for n, h in zip(self.shape, window.half, strict=True))
        self.log_odds = np.zeros(padded)
        self._flat = self.log_odds.reshape(-1)  # a view
        self._inner = tuple(slice(h, h + n) for h, n in zip(window.half, self.shape, strict=True))
        self.inside = np.zeros(padded, dtype=bool)
        self.inside[self._inner] = True
        self._inside_flat = self.inside.reshape(-1)
        self._strides = np.array([padded[1] * padded[2], padded[2], 1], dtype=np.int64)
        hx, hy, hz = window.half
        s0, s1 = padded[1] * padded[2], padded[2]
        self._base_terms = (s0, s1, hx * s0 + hy * s1 + hz)  # plain ints: base() runs per step
        self._window_offsets = self.offsets(window.half)
        self.window_offsets = (
            self._window_offsets
        )  # flat offset of each window voxel (read-only use)
        # per patch half-size: flat offsets and a scratch buffer for exp(-L) (patch())
        self._patch_tables: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}

    def offsets(self, half: Sequence[int]) -> np.ndarray:
        """Flat offsets, relative to a centre voxel, of the box ``|d| <= half`` (C order)."""
        axes = [np.arange(-h, h + 1) for h in half]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return grid @ self._strides

    def base(self, cell: Sequence[int]) -> int:
        """Flat index of the world voxel ``cell`` in :attr:`log_odds`."""
        s0, s1, origin = self._base_terms
        return int(cell[0] * s0 + cell[1] * s1 + cell[2] + origin)

    def reset(self) -> None:
        """Forget everything (probability 0.5 everywhere)."""
        self.log_odds.fill(0.0)

    def window_view(self, cell: Sequence[int]) -> np.ndarray:
        """The log-odds of the window centred on ``cell`` (a writable view, window shape)."""
        sl = tuple(slice(c, c + 2 * h + 1) for c, h in zip(cell, self.window.half, strict=True))
        return self.log_odds[sl]

    def add(self, cell: Sequence[int], delta: np.ndarray) -> None:
        """Add window-shaped (or flat, C-order) log-odds evidence centred on ``cell`` and clamp."""
        view = self.window_view(cell)
        view += delta.reshape(view.shape)
        np.minimum(view, self._lmax, out=view)
        np.maximum(view, self._lmin, out=view)

    @property
    def log_odds_flat(self) -> np.ndarray:
        """:attr:`log_odds` raveled (a view)."""
        return self._flat

    def flat_index(self, cell: Sequence[int], window_index: np.ndarray) -> np.ndarray:
        """Flat indices into :attr:`log_odds_flat` of the window voxels ``window_index`` around
        ``cell``."""
        return self.base(cell) + self._window_offsets.take(window_index)

    def add_sets(
        self,
        index_a: np.ndarray,
        delta_a: np.ndarray,
        index_b: np.ndarray,
        delta_b: np.ndarray,
        weight_a: float = 1.0,
        weight_b: float = 1.0,
    ) -> None:
        """Add two evidence sets at flat indices (int64), ``L[a] += w_a d_a`` then ``L[b] +=
        w_b d_b`` (float64 deltas; repeats accumulate, the sets may overlap), and clamp every
        touched voxel (:func:`nav.kernels.add_clamped`)."""
        add_clamped(
            self._flat,
            index_a,
            weight_a,
            delta_a,
            index_b,
            weight_b,
            delta_b,
            self._lmin,
            self._lmax,
        )

    def probability(self) -> np.ndarray:
        """Occupancy probability of every voxel of the world, shape (nx, ny, nz)."""
        return 1.0 / (1.0 + np.exp(-self.log_odds[self._inner]))

    def occupied(self) -> np.ndarray:
        """The occupancy estimate: voxels with probability > 0.5, bool (nx, ny, nz)."""
        return self.log_odds[self._inner] > 0

    def patch(
        self, cell: Sequence[int], half: Sequence[int], out: np.ndarray | None = None
    ) -> np.ndarray:
        """Probabilities around ``cell``, flat in C order over the box ``2 half + 1``; voxels
        outside the grid are 1 (the airspace boundary is a wall to the agent). ``half`` must fit
        in the window. Written into ``out`` when given (float64 or float32, one value per box
        voxel; float32 holds each probability rounded to nearest), else into a new float64
        array; returns it."""
        key = tuple(half)
        cached = self._patch_tables.get(key)
        if cached is None:
            offsets = self.offsets(key)
            cached = self._patch_tables.setdefault(key, (offsets, np.empty(len(offsets))))
        offsets, exp_neg = cached
        if out is None:
            out = np.empty(len(offsets))
        base = self.base(cell)
        gather_negated(self._flat, base, offsets, exp_neg)
        np.exp(exp_neg, out=exp_neg)
        logistic_or_wall(exp_neg, self._inside_flat, base, offsets, out)
        return out


class OccupancyFusion:
    """Data-level fusion of LiDAR and vision occupancy evidence into a map.

    Per step and voxel of the window, each sensor that observed the voxel reports ``Z_i`` in
    [0, 1] (LiDAR: the fraction of its beams that ended in the voxel among those that ended in
    or passed through it; vision: 1 for a static or dynamic label, 0 for free), read as
    log-odds evidence through the sensor's linear inverse sensor model
    ``l_i(Z) = Z l_hit,i + (1 - Z) l_miss,i``. The fused evidence is ``sum_i w_i l_i(Z_i)``,
    which for sensors sharing one model is ``l(sum_i w_i Z_i)``, the paper's ``Z = sum_i w_i Z_i``;
    a sensor that did not observe the voxel contributes no evidence (``l = 0``) instead of
    having the weights renormalised, so a distrusted sensor cannot decide a voxel on its own.

    With ``method="adaptive"`` the variance of sensor i is a running estimate of
    ``mean_v (Z_i(v) - P(v))^2``, ``P`` being the fused map's probability before the update,
    over the voxels that *both* sensors observed in the step (residuals of two sensors are only
    comparable on a common support; LiDAR also reports far voxels vision cannot see); with
    ``"fixed"`` it is the noise model. :meth:`sensor_occupancy` gives the last step's
    per-sensor ``Z_i`` (for the per-modality states).

    Parameters
    ----------
    shape : tuple of int (nx, ny, nz)
    window : LocalWindow
    params : OccupancyParams
    method : {"adaptive", "fixed"}
    vision_index : ndarray of int, shape (T,), optional
        Window index of each vision target (:attr:`nav.sensors.Vision.window_index`); without
        it the fusion is LiDAR only.
    """

    def __init__(
        self,
        shape: Sequence[int],
        window: LocalWindow,
        params: OccupancyParams | None = None,
        method: str = "adaptive",
        vision_index: np.ndarray | None = None,
    ) -> None:
        if method not in FUSION_METHODS:
            raise ValueError(f"fusion method {method!r} unknown; expected one of {FUSION_METHODS}")
        sensors = ("lidar",) if vision_index is None else ("lidar", "vision")
        self.vision_index = (
            None if vision_index is None else np.asarray(vision_index, dtype=np.int64)
        )
        self.params = params or OccupancyParams()
        self.method = method
        self.sensors = sensors
        self.window = window
        self.fused = OccupancyMap(shape, window, self.params)
        self._last: tuple[LidarScan, np.ndarray | None] | None = None
        # window voxel -> vision target (-1: not a target), for sensor_occupancy()
        self._target_of_voxel = np.full(window.size, -1, dtype=np.int64)
        if self.vision_index is not None:
            self._target_of_voxel[self.vision_index] = np.arange(len(self.vision_index))
        model = np.array([self.params.lidar_sigma, self.params.vision_sigma][: len(sensors)]) ** 2
        self.model_variance = model
        self.tracker = ResidualVariance(model, self.params.smoothing)
        self.weights = inverse_variance_weights(model)
        self._l_hit, self._l_miss = self.params.l_hit, self.params.l_miss
        # evidence per vision label code (UNSEEN, FREE, STATIC, DYNAMIC)
        v_hit, v_miss = _logit(self.params.vision_p_hit), _logit(self.params.vision_p_miss)
        self._ev_vision = np.array([0.0, v_miss, v_hit, v_hit])
        # per-step scratch of update(): LiDAR's evidence (at most one entry per window voxel),
        # vision's terms (rows: evidence, Z_v, Z_l, support, -L) and squared residuals
        self._flat_l = np.empty(window.size, dtype=np.int64)
        self._ev_l = np.empty(window.size)
        if self.vision_index is not None:
            self._vision_map_offsets = self.fused.window_offsets.take(self.vision_index)
            t = len(self.vision_index)
            self._flat_v = np.empty(t, dtype=np.int64)
            self._vision_terms = np.empty((5, t))
            self._term_rows = tuple(self._vision_terms)  # views: evidence, Z_v, Z_l, support, -L
            self._exp_neg = np.empty(t)
            self._squares = np.empty((2, t))
            self._square_rows = tuple(self._squares)  # views: (Z_l - P)^2, (Z_v - P)^2

    def reset(self) -> None:
        """Empty map and noise-model variances."""
        self.fused.reset()
        self._last = None
        self.tracker.reset()
        self.weights = inverse_variance_weights(self.model_variance)

    def sensor_occupancy(self, sensor: str, window_index: np.ndarray) -> np.ndarray:
        """One sensor's occupancy ``Z`` of the last update at the window voxels ``window_index``:
        in [0, 1] where it observed the voxel, 0.5 where it did not."""
        if sensor not in self.sensors:
            raise ValueError(
                f"sensor_occupancy: unknown sensor {sensor!r}; expected one of {self.sensors}"
            )
        if self._last is None:
            return np.full(len(window_index), 0.5)
        scan, labels = self._last
        if sensor == "lidar":
            occ = scan.occupied_counts.take(window_index)
            total = occ + scan.free_counts.take(window_index)
            return np.where(total > 0, occ / np.maximum(total, 1), 0.5)
        if labels is None:  # the step had no vision frame
            return np.full(len(window_index), 0.5)
        target = self._target_of_voxel.take(window_index)
        z = _Z_OR_UNKNOWN.take(labels.take(np.maximum(target, 0)) + 1)
        return np.where(target >= 0, z, 0.5)

    def variances(self) -> np.ndarray:
        """The variances in use, one per sensor."""
        return self.tracker.variance if self.method == "adaptive" else self.model_variance.copy()

    def update(
        self, cell: Sequence[int], scan: LidarScan, frame: VisionFrame | None = None
    ) -> np.ndarray:
        """Fold one step's evidence, registered at voxel ``cell``, into the maps; returns the
        weights used (one per sensor)."""
        occ, free = scan.occupied_counts, scan.free_counts
        fused = self.fused
        base = fused.base(cell)
        m = lidar_evidence(
            occ,
            free,
            self._l_hit,
            self._l_miss,
            base,
            fused.window_offsets,
            self._flat_l,
            self._ev_l,
        )
        flat_l, ev_l = self._flat_l[:m], self._ev_l[:m]
        if frame is None:
            fused.add_sets(flat_l, ev_l, _NO_INDEX, _NO_DELTA)
            self._last = (scan, None)
            self.weights = np.array([1.0])
            return self.weights
        if self.vision_index is None:
            raise ValueError("this OccupancyFusion is LiDAR only; it was given a vision frame")
        # vision over all targets at once, by label code (UNSEEN, FREE, STATIC, DYNAMIC ->
        # 0, 1, 2, 3): UNSEEN -> no evidence and no residual
        terms, flat_v = self._vision_terms, self._flat_v
        n = vision_evidence(
            frame.labels,
            self._ev_vision,
            _SEEN,
            _Z_VISION,
            self.vision_index,
            occ,
            free,
            base,
            self._vision_map_offsets,
            fused.log_odds_flat,
            flat_v,
            terms,
        )
        ev_v, z_v, z_lv, both, neg_log_odds = self._term_rows
        if self.method == "adaptive":
            # residuals on the common support: the voxels both sensors observed this step
            if n > 0:
                sq_l, sq_v = self._square_rows
                exp_neg = np.exp(neg_log_odds, out=self._exp_neg)
                squared_residuals(exp_neg, z_lv, z_v, self._squares)
                var = self.tracker.update((float(sq_l.dot(both)) / n, float(sq_v.dot(both)) / n))
            else:
                var = self.tracker.values
        else:
            var = self.model_variance.tolist()
        w_l, w_v = inverse_variance_weight_list(var)
        self.weights = w = np.array([w_l, w_v])
        fused.add_sets(flat_l, ev_l, flat_v, ev_v, w_l, w_v)
        self._last = (scan, frame.labels)
        return w


# ============================================================================ IoU
def iou(estimate: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Intersection over union of two occupancy grids (bool arrays of one shape).

    ``|E and T| / |E or T|`` over the voxels where ``mask`` is true (all by default). When
    neither grid has an occupied voxel the grids agree perfectly and the IoU is 1.

    >>> truth = np.array([[1, 1, 0, 0]], dtype=bool)
    >>> iou(np.array([[1, 0, 1, 0]], dtype=bool), truth)   # 1 shared of 3 occupied in either
    0.3333333333333333
    """
    e = np.asarray(estimate, dtype=bool)
    t = np.asarray(truth, dtype=bool)
    if e.shape != t.shape:
        raise ValueError(f"iou: estimate shape {e.shape} differs from truth shape {t.shape}")
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        e, t = e[m], t[m]
    union = int(np.count_nonzero(e | t))
    return 1.0 if union == 0 else int(np.count_nonzero(e & t)) / union


# ============================================================================ evidence fusion
@dataclass(frozen=True)
class EvidenceParams:
    """Clamping of the evidence map and of its semantic layer (``realistic`` sensor preset).

    Attributes
    ----------
    p_min, p_max : float
        Clamping of the occupancy probability (OctoMap defaults 0.1192 / 0.971, [1]_).
    semantic_clamp : float
        Bound of the semantic log-odds ``|s| <= semantic_clamp`` (assumption: 6, so that a
        voxel labelled static in two frames needs two dynamic labels to turn dynamic: one
        static label is -2.3, one dynamic label +3.4 with the default confusion matrix).
    """

    p_min: float = 0.1192
    p_max: float = 0.971
    semantic_clamp: float = 6.0

    def __post_init__(self) -> None:
        if not 0 < self.p_min < 0.5 < self.p_max < 1:
            raise ValueError(
                f"evidence p_min, p_max must satisfy 0 < p_min < 0.5 < p_max < 1, got "
                f"{self.p_min}, {self.p_max}"
            )
        if not self.semantic_clamp > 0:
            raise ValueError(f"evidence semantic_clamp must be > 0, got {self.semantic_clamp}")


class EvidenceFusion:
    """Occupancy evidence of independent sensors summed in log-odds, plus a semantic layer.

    Each sensor's scan (:class:`nav.sensors.Evidence`, already passed through that sensor's
    range-dependent inverse sensor model) is added to the map at the window centred on the
    *estimated* voxel, and the map is clamped after each sensor, as OctoMap does [1]_:

    ``L(v) <- clamp(L(v) + l_s(v), logit(p_min), logit(p_max))`` for each sensor s.

    The semantic layer ``S(v)`` (log-odds of "dynamic" against "static" for an occupied voxel)
    sums the camera's per-voxel label log-likelihood ratios, clamped to ``+-semantic_clamp``:
    the temporal filter (a voxel long seen static does not turn dynamic on one wrong label). A
    plan cell is flagged dynamic when, at the drone's level, ``S > 0`` *and* a range sensor
    (LiDAR or camera depth) found the voxel occupied in this step (positive evidence): labels
    are checked against current geometry, so the trail a moving obstacle leaves in the clamped
    map is not flagged.

    :attr:`weights` gives each sensor's share of the last step's absolute evidence (what each
    sensor contributed, not a weighting: evidence is summed).

    Parameters
    ----------
    shape : tuple of int (nx, ny, nz)
    window : LocalWindow
    sensors : tuple of str
        Names of the sensors whose evidence is summed, in :attr:`weights` order.
    params : EvidenceParams
    """

    def __init__(
        self,
        shape: Sequence[int],
        window: LocalWindow,
        sensors: Sequence[str],
        params: EvidenceParams | None = None,
    ) -> None:
        self.params = params or EvidenceParams()
        self.sensors = tuple(sensors)
        occ = OccupancyParams(p_min=self.params.p_min, p_max=self.params.p_max)
        self.fused = OccupancyMap(shape, window, occ)
        self.semantic = np.zeros_like(self.fused.log_odds)
        self.window = window
        self.weights = np.zeros(len(self.sensors))
        self._hit = np.zeros(window.shape, dtype=bool)  # positive evidence this step

    def reset(self) -> None:
        """Forget everything."""
        self.fused.reset()
        self.semantic.fill(0.0)
        self.weights = np.zeros(len(self.sensors))
        self._hit.fill(False)

    def update(self, cell: Sequence[int], evidence: Sequence[Any]) -> np.ndarray:
        """Add one step's evidence (one :class:`nav.sensors.Evidence` per sensor, in
        :attr:`sensors` order) at the estimated voxel ``cell``; returns :attr:`weights`."""
        if len(evidence) != len(self.sensors):
            raise ValueError(f"expected evidence of {self.sensors}, got {len(evidence)} scans")
        total = []
        hit = self._hit.reshape(-1)
        hit.fill(False)
        base = self.fused.base(cell)
        offsets = self.fused.window_offsets
        flat, sem = self.fused.log_odds_flat, self.semantic.reshape(-1)
        lo, hi = self.fused._lmin, self.fused._lmax
        for ev in evidence:
            idx = np.flatnonzero(ev.observed)
            where = base + offsets.take(idx)
            delta = ev.delta.take(idx)
            flat[where] = np.clip(flat.take(where) + delta, lo, hi)
            hit[idx[delta > 0]] = True
            total.append(float(np.abs(delta).sum()))
            if ev.semantic is not None:
                idx = np.flatnonzero(ev.semantic)
                where = base + offsets.take(idx)
                c = self.params.semantic_clamp
                sem[where] = np.clip(sem.take(where) + ev.semantic.take(idx), -c, c)
        s = sum(total)
        self.weights = np.array([v / s for v in total]) if s > 0 else np.zeros(len(total))
        return self.weights

    def dynamic_flags(self, cell: Sequence[int], half: Sequence[int]) -> np.ndarray:
        """Dynamic flags of the plan cells ``|dx| <= rx, |dy| <= ry`` around ``cell`` at its
        level, flat ``(dx + rx) * (2 ry + 1) + (dy + ry)`` (module doc)."""
        hx, hy, hz = self.window.half
        x, y, z = (int(c) + int(w) for c, w in zip(cell, (hx, hy, hz), strict=True))
        rx, ry = int(half[0]), int(half[1])
        sem = self.semantic[x - rx : x + rx + 1, y - ry : y + ry + 1, z]
        hit = self._hit[hx - rx : hx + rx + 1, hy - ry : hy + ry + 1, hz]
        return ((sem > 0) & hit).ravel().astype(float)

    def observed(self) -> np.ndarray:
        """World voxels with any evidence, bool (nx, ny, nz)."""
        return self.fused.log_odds[self.fused._inner] != 0.0


# ============================================================================ pose EKF
#: Chi-square bound of a 3-axis GNSS innovation at 99.9 % (scipy.stats.chi2.ppf(0.999, 3)).
CHI2_GATE_3DOF = 16.266236196238129


class ErrorStateEkf:
    """Error-state EKF of position from IMU displacements and GNSS fixes.

    Nominal state ``x = [p, v, b_a, b_g]`` (3 each): position [m], the IMU's velocity error
    [m/s], accelerometer bias [m/s^2], GNSS multipath bias [m]. Error state ``dx`` (12) with
    covariance ``P``.

    The IMU displacement of a step is ``d = d_true + v dt + (b_a + n) k``, ``k = dt^2 / 2``,
    after which ``v <- v + (b_a + n) dt`` (:class:`nav.sensors.Imu`, without velocity reset).
    Prediction::

        p <- p + d - v dt - k b_a,   v <- v + dt b_a,   b_a <- b_a,   b_g <- phi b_g
        F = [[I, -dt I, -k I, 0], [0, I, dt I, 0], [0, 0, I, 0], [0, 0, 0, phi I]]
        P <- F P F^T + Q,   phi = exp(-dt / tau_g)

    ``Q``: the accelerometer noise ``n`` (sigma_a) enters position and velocity together,
    ``Q_pp = q_p``, ``Q_pv = -sigma_a^2 k dt``, ``Q_vv = sigma_a^2 dt^2``, with ``q_p`` the IMU's
    one-step displacement variance (``imu_step_variance(t, move_m)``, which adds the yaw
    error's share); ``Q_aa = sigma_w^2`` (bias random walk); ``Q_gg = sigma_g^2 (1 - phi^2)``.

    Update (a fix ``z = p + b_g + n_z``, ``n_z ~ N(0, R)``, ``H = [I, 0, 0, I]``)::

        nu = z - (p + b_g),  S = H P H^T + R,  K = P H^T S^-1
        reject if nu^T S^-1 nu > gate (chi-square gating, 3 degrees of freedom)
        dx = K nu,  P <- (I - K H) P (I - K H)^T + K R K^T  (Joseph form)
        x <- x + dx (injection; the error state returns to 0)

    The models are linear, so the filter is exact: a Kalman filter on the error state (J. Sola,
    "Quaternion kinematics for the error-state Kalman filter", arXiv:1711.02508 (2017),
    sec. 6); the yaw error of the IMU enters only through ``q_p``.

    Parameters
    ----------
    step_s : float
        Control period dt [s].
    imu_step_variance : callable (t, move_m) -> float
        IMU one-step displacement variance [m^2] (:meth:`nav.sensors.Imu.model_step_variance`).
    accel_noise_m_s2 : float
        Accelerometer white-noise sigma per step, sigma_a [m/s^2].
    accel_bias_walk_m_s2 : float
        Accelerometer bias random-walk sigma per step, sigma_w [m/s^2].
    accel_bias_sigma_m_s2 : float
        Prior sigma of the accelerometer bias [m/s^2].
    gps_white_m, gps_bias_sigma_m : array_like, shape (3,)
        GNSS white-noise and multipath-bias sigmas [m].
    gps_bias_tau_s : float
        Multipath correlation time tau_g [s].
    gate : float or None
        Chi-square bound (default :data:`CHI2_GATE_3DOF`; ``None``: no gating).
    """

    def __init__(
        self,
        step_s: float,
        imu_step_variance: Any,
        accel_noise_m_s2: float,
        accel_bias_walk_m_s2: float,
        accel_bias_sigma_m_s2: float,
        gps_white_m: Sequence[float],
        gps_bias_sigma_m: Sequence[float],
        gps_bias_tau_s: float,
        gate: float | None = CHI2_GATE_3DOF,
    ) -> None:
        dt = float(step_s)
        self.k = 0.5 * dt**2
        self.phi = math.exp(-dt / float(gps_bias_tau_s))
        self._imu_var = imu_step_variance
        sa2 = float(accel_noise_m_s2) ** 2
        self.q_a = float(accel_bias_walk_m_s2) ** 2
        self.p_a = float(accel_bias_sigma_m_s2) ** 2
        self.R = np.diag(np.asarray(gps_white_m, dtype=float) ** 2)
        self.sigma_g2 = np.asarray(gps_bias_sigma_m, dtype=float) ** 2
        self.gate = gate
        eye, zero = np.eye(3), np.zeros((3, 3))
        self.F = np.block(
            [
                [eye, -dt * eye, -self.k * eye, zero],
                [zero, eye, dt * eye, zero],
                [zero, zero, eye, zero],
                [zero, zero, zero, self.phi * eye],
            ]
        )
        self.H = np.hstack([eye, zero, zero, eye])
        self._Q = np.zeros((12, 12))
        self._Q[0:3, 3:6] = self._Q[3:6, 0:3] = -sa2 * self.k * dt * eye
        self._Q[3:6, 3:6] = sa2 * dt * dt * eye
        self._Q[6:9, 6:9] = self.q_a * eye
        self._Q[9:12, 9:12] = np.diag(self.sigma_g2 * (1.0 - self.phi**2))
        self.reset(np.zeros(3))

    def reset(self, position_m: np.ndarray | Sequence[float]) -> None:
        """Known position and zero velocity error (variance 0), zero bias estimates with their
        priors."""
        self.x = np.concatenate([np.asarray(position_m, dtype=float), np.zeros(9)])
        self.P = np.diag(np.concatenate([np.zeros(6), np.full(3, self.p_a), self.sigma_g2]))
        self.gain = 0.0
        self.rejected = False

    @property
    def position_m(self) -> np.ndarray:
        """Estimated position [m] (a copy)."""
        return self.x[:3].copy()

    def variance(self) -> float:
        """Mean position variance per axis [m^2]."""
        return float(np.trace(self.P[:3, :3]) / 3.0)

    def predict(self, imu_delta_m: np.ndarray | Sequence[float], t: int, move_m: float) -> None:
        """Propagate over one step with the IMU displacement ``imu_delta_m`` [m] (``t`` and
        ``move_m`` [m] for the IMU's noise model)."""
        self.x = self.F @ self.x
        self.x[:3] += np.asarray(imu_delta_m, dtype=float)
        q = self._Q.copy()
        q[0:3, 0:3] = float(self._imu_var(t, move_m)) * np.eye(3)
        self.P = self.F @ self.P @ self.F.T + q

    def update(self, gps_m: np.ndarray | Sequence[float]) -> bool:
        """Fold in a GNSS fix (``nan``: none); returns whether it was accepted."""
        z = np.asarray(gps_m, dtype=float)
        self.gain, self.rejected = 0.0, False
        if np.isnan(z).any():
            return False
        nu = z - self.H @ self.x
        S = self.H @ self.P @ self.H.T + self.R
        if self.gate is not None and float(nu @ np.linalg.solve(S, nu)) > self.gate:
            self.rejected = True
            return False
        K = np.linalg.solve(S, self.H @ self.P).T
        ikh = np.eye(12) - K @ self.H
        self.P = ikh @ self.P @ ikh.T + K @ self.R @ K.T
        self.x += K @ nu
        self.gain = float(np.trace(K[:3]) / 3.0)
        return True
