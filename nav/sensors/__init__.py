"""Sensor models: LiDAR, vision, IMU and GPS, with noise and scheduled degradations.

Two presets (:data:`SENSOR_PRESETS`, built by :func:`sensor_config`):

- ``table1`` (this module; the environment's default, the sensors the bundled policies were
  trained with): every sensor sees the whole neighbourhood, the paper's Table 1 noise values;
- ``realistic`` (:mod:`nav.sensors.realistic`): a 16-channel LiDAR, a forward stereo camera
  with semantics, a GNSS receiver (consumer or RTK, :data:`GNSS_RECEIVERS`) and a MEMS IMU,
  with datasheet figures.

Table 1 preset: noise defaults are the paper's Table 1 (LiDAR 0.05, vision 0.05, IMU 0.01,
GPS 0.01), read as: LiDAR relative range noise sigma = 0.05, vision label-flip rate 0.05, IMU
accelerometer [m/s^2] and gyro [rad/s] white noise sigma = 0.01, GPS position noise sigma =
0.01 m. Every other default says where it comes from.

Geometry is in cell units inside the ray caster and in metres at the sensors' outputs. All
randomness comes from the ``numpy.random.Generator`` passed to each ``measure`` call.

Ray casting
    :func:`ray_segments` lists, for every ray at once, the voxels it crosses in order with entry
    and exit distances: the plane crossings of the three axes are computed in one array, sorted
    per ray, and each segment between consecutive crossings is assigned the voxel containing its
    midpoint (segments of zero length, where a ray passes exactly through an edge or corner, are
    dropped). :func:`cast_rays` finds the first occupied voxel of each ray from there. No Python
    loop runs over cells or rays. Because the drone always sits at a voxel centre, the sensors
    build these tables once for a centred origin and a scan is a single gather of labels
    (:class:`LabelGrid`).

Labels
    A label grid holds :data:`FREE`, :data:`STATIC`, :data:`DYNAMIC`, and :data:`OUTSIDE` in a
    margin around the world: a ray that reaches the margin has left the airspace and returns
    nothing (the ground and the outside are not targets).

Degradations
    :class:`Degradations` schedules vision occlusion, GPS drift, GPS outage and an extra IMU
    bias over half-open step windows ``[k1, k2)``; random vision occlusions and GPS outages can
    also be switched on with event rates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from memcosim.checks import COUNT, NONNEGATIVE, POSITIVE, UNIT_INTERVAL, Bounds, check, require
from nav.kernels import beam_first_stop, lidar_scan, line_of_sight, vision_labels

#: Entries kept by each sensor's geometry cache before it is emptied.
_CACHE_SIZE = 8192

#: Label values of a :class:`LabelGrid` (also the vision sensor's classes, except OUTSIDE).
FREE, STATIC, DYNAMIC, OUTSIDE = 0, 1, 2, 3
#: Vision label for a voxel not seen in a frame.
UNSEEN = -1


# ============================================================================ ray casting
class RaySegments(NamedTuple):
    """The voxels crossed by N rays, K slots per ray (shorter rays padded, ``valid`` False).

    Attributes
    ----------
    cells : ndarray of int, shape (N, K, 3)
        Voxel index ``(x, y, z)`` of each segment.
    t_in, t_out : ndarray of float, shape (N, K)
        Distance along the ray where it enters / leaves that voxel [cells], clipped to the
        maximum range.
    valid : ndarray of bool, shape (N, K)
        Whether the slot holds a segment (all valid slots come first in a row).
    """

    cells: np.ndarray
    t_in: np.ndarray
    t_out: np.ndarray
    valid: np.ndarray


def ray_segments(
    origin: Sequence[float], directions: np.ndarray, max_range: float, *, eps: float = 1e-9
) -> RaySegments:
    """Voxels crossed by rays from ``origin`` along ``directions`` up to ``max_range``.

    Parameters
    ----------
    origin : array_like, shape (3,)
        Ray origin [cells] in grid coordinates (voxel ``i`` spans ``[i, i+1)``).
    directions : array_like, shape (N, 3)
        Ray directions; normalised here.
    max_range : float
        Length of each ray [cells].
    eps : float
        Segments shorter than this [cells] are dropped (edge and corner passages).

    Returns
    -------
    RaySegments
    """
    o = np.asarray(origin, dtype=float).reshape(3)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("ray directions must be non-zero")
    d = d / norm
    n_cross = math.ceil(max_range) + 2  # plane crossings per axis within the range
    k = np.arange(n_cross)
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.sign(d)  # (N, 3)
        first = np.where(d > 0, np.floor(o) + 1.0, np.ceil(o) - 1.0)  # first boundary ahead
        planes = first[:, :, None] + step[:, :, None] * k[None, None, :]  # (N, 3, n_cross)
        t_cross = (planes - o[None, :, None]) / d[:, :, None]
    t_cross = np.where(d[:, :, None] == 0, np.inf, t_cross).reshape(len(d), -1)
    t_cross = np.sort(np.concatenate([np.zeros((len(d), 1)), t_cross], axis=1), axis=1)
    t_cross = np.minimum(t_cross, max_range)
    t_in, t_out = t_cross[:, :-1], t_cross[:, 1:]
    keep = (t_out - t_in) > eps
    # compact: valid segments first in each row
    order = np.argsort(~keep, axis=1, kind="stable")
    t_in = np.take_along_axis(t_in, order, axis=1)
    t_out = np.take_along_axis(t_out, order, axis=1)
    keep = np.take_along_axis(keep, order, axis=1)
    width = max(int(keep.sum(axis=1).max()), 1)
    t_in, t_out, keep = t_in[:, :width], t_out[:, :width], keep[:, :width]
    mid = 0.5 * (t_in + t_out)
    cells = np.floor(o[None, None, :] + d[:, None, :] * mid[:, :, None]).astype(np.int64)
    return RaySegments(cells=cells, t_in=t_in, t_out=t_out, valid=keep)


class RayHits(NamedTuple):
    """First occupied voxel along each ray.

    Attributes
    ----------
    hit : ndarray of bool, shape (N,)
        The ray met an occupied voxel within range (before leaving the grid).
    range : ndarray of float, shape (N,)
        Distance to the hit voxel's surface [cells]; ``inf`` where no hit.
    cell : ndarray of int, shape (N, 3)
        The hit voxel; ``-1`` where no hit.
    """

    hit: np.ndarray
    range: np.ndarray
    cell: np.ndarray


def cast_rays(
    occupancy: np.ndarray, origin: Sequence[float], directions: np.ndarray, max_range: float
) -> RayHits:
    """Cast rays through a bool voxel grid (vectorised over rays and segments).

    Parameters
    ----------
    occupancy : ndarray of bool, shape (nx, ny, nz)
        ``True`` = occupied, indexed ``[x, y, z]``; outside the array is empty space.
    origin : array_like, shape (3,)
        [cells], grid coordinates (voxel centres at ``i + 0.5``).
    directions : array_like, shape (N, 3)
    max_range : float
        [cells]

    Returns
    -------
    RayHits

    Examples
    --------
    >>> occ = np.zeros((8, 1, 1), dtype=bool); occ[5, 0, 0] = True
    >>> hits = cast_rays(occ, (0.5, 0.5, 0.5), np.array([[1.0, 0, 0], [-1.0, 0, 0]]), 10.0)
    >>> hits.hit.tolist(), hits.range.tolist()
    ([True, False], [4.5, inf])
    """
    occ = np.asarray(occupancy, dtype=bool)
    seg = ray_segments(origin, directions, max_range)
    shape = np.array(occ.shape)
    inside = np.all((seg.cells >= 0) & (seg.cells < shape), axis=2) & seg.valid
    clipped = np.clip(seg.cells, 0, shape - 1)
    occupied = occ[clipped[..., 0], clipped[..., 1], clipped[..., 2]] & inside
    first = np.argmax(occupied, axis=1)
    rows = np.arange(len(first))
    hit = occupied[rows, first]
    rng = np.where(hit, seg.t_in[rows, first], np.inf)
    cell = np.where(hit[:, None], seg.cells[rows, first], -1)
    return RayHits(hit=hit, range=rng, cell=cell)


def beam_directions(n_azimuth: int, elevations_deg: Sequence[float]) -> np.ndarray:
    """Unit vectors of a spinning LiDAR: ``n_azimuth`` evenly spaced azimuths per elevation.

    Returns an array of shape ``(len(elevations_deg) * n_azimuth, 3)``, elevation-major.
    """
    az = 2.0 * np.pi * np.arange(n_azimuth) / n_azimuth
    el = np.deg2rad(np.asarray(elevations_deg, dtype=float))
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    dirs = np.stack(
        [
            ce * np.cos(az)[None, :],
            ce * np.sin(az)[None, :],
            np.broadcast_to(se, (len(el), n_azimuth)),
        ],
        axis=-1,
    )
    return dirs.reshape(-1, 3)


# ============================================================================ parameters
@dataclass(frozen=True)
class LidarParams:
    """Spinning LiDAR.

    Attributes
    ----------
    n_azimuth : int
        Beams per revolution per elevation (assumption: 11.25 degree spacing, a sub-sampled
        16-channel unit; enough to see every cell of the 9 x 9 patch at its edge).
    elevations_deg : tuple of float
        Beam elevations [deg] (assumption: -30 .. 30 degrees reach the levels z +- 1 of the
        observation patch within its radius).
    max_range_m : float
        Maximum range [m] (assumption: twice the 4-cell patch radius at 1 m cells).
    range_noise_rel : float
        Relative range noise sigma: measured = true * (1 + sigma * N(0, 1)) (Table 1: 0.05).
    dropout_prob : float
        Probability that a beam returns nothing (assumption: 2 %, typical of wet or dark
        surfaces; not given in the paper).
    """

    n_azimuth: int = 32
    elevations_deg: tuple[float, ...] = (-30.0, -15.0, 0.0, 15.0, 30.0)
    max_range_m: float = 8.0
    range_noise_rel: float = 0.05
    dropout_prob: float = 0.02

    def __post_init__(self) -> None:
        check("lidar n_azimuth", self.n_azimuth, COUNT)
        require(len(self.elevations_deg) >= 1, "lidar elevations_deg must not be empty")
        require(
            all(-90 < e < 90 for e in self.elevations_deg),
            f"lidar elevations_deg must be in (-90, 90), got {self.elevations_deg}",
        )
        check("lidar max_range_m", self.max_range_m, POSITIVE)
        check("lidar range_noise_rel", self.range_noise_rel, NONNEGATIVE)
        check("lidar dropout_prob", self.dropout_prob, UNIT_INTERVAL)


@dataclass(frozen=True)
class VisionParams:
    """Semantic camera rig labelling voxels free / static / dynamic.

    Attributes
    ----------
    radius_cells : int
        Horizontal reach: voxels with ``|dx|, |dy| <= radius`` (assumption: the 9 x 9 patch).
    levels : int
        Vertical reach: ``|dz| <= levels`` (assumption: the patch's z +- 1).
    flip_prob : float
        Probability that a seen voxel's label is replaced by one of the other two classes,
        uniformly (Table 1: 0.05).
    occlusion_rate : float
        Probability per step that a random occlusion event starts (default 0: occlusions only
        where scheduled by :class:`Degradations`).
    occlusion_steps : int
        Duration of a random occlusion event [steps].

    Notes
    -----
    A voxel is seen when the straight line from the drone's voxel centre to its centre crosses
    only free voxels (lines through an edge or corner pass). While occluded, the camera still
    produces labels but they carry no information: every seen voxel gets a uniformly random
    class (a lens smear or glare read by the segmenter as structure), so a fusion that keeps
    trusting vision is misled rather than merely starved.
    """

    radius_cells: int = 4
    levels: int = 1
    flip_prob: float = 0.05
    occlusion_rate: float = 0.0
    occlusion_steps: int = 10

    def __post_init__(self) -> None:
        check("vision radius_cells", self.radius_cells, COUNT)
        check("vision levels", self.levels, Bounds(int, lo=0))
        check("vision flip_prob", self.flip_prob, UNIT_INTERVAL)
        check("vision occlusion_rate", self.occlusion_rate, UNIT_INTERVAL)
        check("vision occlusion_steps", self.occlusion_steps, COUNT)


@dataclass(frozen=True)
class ImuParams:
    """IMU integrated over each one-cell move (rest to rest) into a displacement.

    Attributes
    ----------
    accel_noise_m_s2 : float
        Accelerometer white noise sigma [m/s^2] (Table 1: 0.01).
    gyro_noise_rad_s : float
        Gyro (yaw rate) white noise sigma [rad/s] (Table 1: 0.01).
    accel_bias_walk_m_s2 : float
        Accelerometer bias random-walk sigma per step [m/s^2] (assumption: 1e-3, consumer MEMS
        order of magnitude).
    gyro_bias_walk_rad_s : float
        Gyro bias random-walk sigma per step [rad/s] (assumption: 1e-4, consumer MEMS).
    velocity_reset : bool
        Whether the velocity error is reset at every voxel (the drone at rest there); the
        ``realistic`` preset sets it False: a hovering multirotor has no zero-velocity
        measurement, so the velocity error integrates.
    accel_bias_init_m_s2 : float
        Sigma of the accelerometer bias drawn at :meth:`Imu.reset` when given a generator
        [m/s^2] (default 0: biases start at zero).

    Notes
    -----
    Each step the accelerometer error ``b + n`` (bias plus noise) is integrated twice over the
    step, adding ``(b + n) dt^2 / 2`` to the displacement (the velocity error is reset as the
    drone comes to rest at every voxel centre); the yaw error ``psi`` grows by
    ``(b_g + n_g) dt`` and rotates the horizontal displacement. Summing the displacements gives
    dead reckoning that drifts.
    """

    accel_noise_m_s2: float = 0.01
    gyro_noise_rad_s: float = 0.01
    accel_bias_walk_m_s2: float = 1e-3
    gyro_bias_walk_rad_s: float = 1e-4
    velocity_reset: bool = True
    accel_bias_init_m_s2: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "accel_bias_init_m_s2",
            "accel_noise_m_s2",
            "gyro_noise_rad_s",
            "accel_bias_walk_m_s2",
            "gyro_bias_walk_rad_s",
        ):
            check(f"imu {name}", getattr(self, name), NONNEGATIVE)


@dataclass(frozen=True)
class GpsParams:
    """GPS position fixes.

    Attributes
    ----------
    noise_m : float
        White position noise sigma per axis [m] (Table 1: 0.01).
    outage_rate : float
        Probability per step that a random outage starts (default 0: outages only where
        scheduled).
    outage_steps : int
        Duration of a random outage [steps].
    """

    noise_m: float = 0.01
    outage_rate: float = 0.0
    outage_steps: int = 10

    def __post_init__(self) -> None:
        check("gps noise_m", self.noise_m, NONNEGATIVE)
        check("gps outage_rate", self.outage_rate, UNIT_INTERVAL)
        check("gps outage_steps", self.outage_steps, COUNT)


Window = tuple[int, int]


def _windows(value: Sequence[Sequence[int]], name: str) -> tuple[Window, ...]:
    out = []
    for w in value:
        k1, k2 = (int(v) for v in w)
        require(0 <= k1 <= k2, f"degradations {name} window {tuple(w)} must satisfy 0 <= k1 <= k2")
        out.append((k1, k2))
    return tuple(out)


@dataclass(frozen=True)
class Degradations:
    """Scheduled sensor degradations, each over half-open step windows ``[k1, k2)``.

    Attributes
    ----------
    vision_occluded : tuple of (k1, k2)
        Steps during which vision is occluded (see :class:`VisionParams`).
    gps_drift : tuple of (k1, k2)
        Steps during which the GPS offset grows by ``gps_drift_m_per_step`` each step; it
        returns to zero when the window ends (the receiver reacquires a clean fix).
    gps_drift_m_per_step : tuple of float (3,)
        Drift velocity [m/step] (assumption: 0.1 m/step, a multipath walk that leaves a 1 m cell
        in ten steps).
    gps_outage : tuple of (k1, k2)
        Steps with no GPS fix.
    imu_bias : tuple of (k1, k2)
        Steps during which ``imu_bias_m_s2`` is added to the accelerometer.
    imu_bias_m_s2 : tuple of float (3,)
        Extra accelerometer bias [m/s^2].
    lidar_weather : tuple of (k1, k2)
        Steps of fog: the ``realistic`` preset's LiDAR range falls to its ``weather_range_m``
        (the ``table1`` LiDAR has no weather model and ignores it).
    """

    vision_occluded: tuple[Window, ...] = ()
    gps_drift: tuple[Window, ...] = ()
    gps_drift_m_per_step: tuple[float, float, float] = (0.1, 0.0, 0.0)
    gps_outage: tuple[Window, ...] = ()
    imu_bias: tuple[Window, ...] = ()
    imu_bias_m_s2: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lidar_weather: tuple[Window, ...] = ()

    def __post_init__(self) -> None:
        for name in ("vision_occluded", "gps_drift", "gps_outage", "imu_bias", "lidar_weather"):
            object.__setattr__(self, name, _windows(getattr(self, name), name))
        for name in ("gps_drift_m_per_step", "imu_bias_m_s2"):
            vec = tuple(float(v) for v in getattr(self, name))
            require(
                len(vec) == 3 and all(map(math.isfinite, vec)),
                f"degradations {name} must be 3 finite numbers",
            )
            object.__setattr__(self, name, vec)

    @staticmethod
    def active(windows: tuple[Window, ...], t: int) -> bool:
        """Whether step ``t`` lies in any of ``windows``."""
        return bool(windows) and any(k1 <= t < k2 for k1, k2 in windows)


@dataclass(frozen=True)
class SensorConfig:
    """All four sensors plus the scenario's degradations (composed parameter sets)."""

    lidar: LidarParams = field(default_factory=LidarParams)
    vision: VisionParams = field(default_factory=VisionParams)
    imu: ImuParams = field(default_factory=ImuParams)
    gps: GpsParams = field(default_factory=GpsParams)
    degradations: Degradations = field(default_factory=Degradations)


# ============================================================================ label grid
class LabelGrid:
    """World labels (static + dynamic) in an int8 grid with an :data:`OUTSIDE` margin.

    Parameters
    ----------
    occupancy : ndarray of bool, shape (nx, ny, nz)
        Static occupancy.
    margin : tuple of int (3,)
        Margin width per axis [cells]; must cover the sensors' reach.

    Attributes
    ----------
    flat : ndarray of int8
        The padded grid, raveled (C order); index with :meth:`base` plus a table offset.
    strides : ndarray of int, shape (3,)
        Flat-index step per axis.
    """

    def __init__(self, occupancy: np.ndarray, margin: Sequence[int]) -> None:
        occ = np.asarray(occupancy, dtype=bool)
        self.shape = occ.shape
        self.margin = np.asarray(margin, dtype=np.int64)
        nx, ny, nz = (int(n) for n in np.array(occ.shape) + 2 * self.margin)
        padded = np.full((nx, ny, nz), OUTSIDE, dtype=np.int8)
        inner = tuple(slice(m, m + n) for m, n in zip(self.margin, occ.shape, strict=True))
        padded[inner] = np.where(occ, STATIC, FREE)
        self._static = padded.ravel().copy()
        self.flat = padded.ravel()
        self.padded_shape = padded.shape
        self.strides = np.array([ny * nz, nz, 1], dtype=np.int64)
        mx, my, mz = (int(v) for v in self.margin)
        self._base_terms = (ny * nz, nz, mx * ny * nz + my * nz + mz)  # plain ints, for base()
        self._column = np.arange(occ.shape[2], dtype=np.int64)
        self._dynamic_idx = np.zeros(0, dtype=np.int64)
        self._dynamic_key: tuple = ()
        self._index_cache: dict[tuple, np.ndarray] = {}

    def base(self, cell: Sequence[int]) -> int:
        """Flat index of voxel ``cell`` (x, y, z) of the world."""
        s0, s1, origin = self._base_terms
        return int(cell[0] * s0 + cell[1] * s1 + cell[2] + origin)

    def set_dynamic(self, cells: Sequence[Sequence[int]]) -> None:
        """Mark the columns of the given plan cells (x, y) :data:`DYNAMIC`; clear the previous."""
        key = cells if isinstance(cells, tuple) else tuple(map(tuple, np.asarray(cells).tolist()))
        if key == self._dynamic_key:
            return
        self.flat[self._dynamic_idx] = self._static[self._dynamic_idx]
        idx = self._index_cache.get(key)
        if idx is None:
            if len(self._index_cache) > 4096:
                self._index_cache.clear()
            xy = np.asarray(key, dtype=np.int64).reshape(-1, 2)
            m, s = self.margin, self.strides
            col0 = (xy[:, 0] + m[0]) * s[0] + (xy[:, 1] + m[1]) * s[1] + m[2]
            idx = self._index_cache.setdefault(key, (col0[:, None] + self._column[None, :]).ravel())
        self._dynamic_idx = idx
        self._dynamic_key = key
        self.flat[idx] = DYNAMIC

    def nearby(self, cell: Sequence[int], reach: Sequence[int]) -> tuple:
        """Dynamic plan cells within ``reach`` (x, y) of ``cell``: what a sensor there can see
        change (the key of the sensors' geometry caches)."""
        x, y = cell[0], cell[1]
        rx, ry = reach[0], reach[1]
        return tuple([c for c in self._dynamic_key if abs(c[0] - x) <= rx and abs(c[1] - y) <= ry])

    def labels(self) -> np.ndarray:
        """The unpadded labels, int8 array of shape (nx, ny, nz) (a copy)."""
        grid = self.flat.reshape(self.padded_shape)
        inner = tuple(slice(m, m + n) for m, n in zip(self.margin, self.shape, strict=True))
        return grid[inner].copy()


class LocalWindow:
    """A box of voxels around the drone, ``|dx| <= hx, |dy| <= hy, |dz| <= hz``, raveled in C order.

    Sensors report evidence as flat arrays over this window so that it can be added into a map
    with one slice.
    """

    def __init__(self, half: Sequence[int]) -> None:
        self.half = tuple(int(h) for h in half)
        self.shape = tuple(2 * h + 1 for h in self.half)
        self.size = int(np.prod(self.shape))

    def index(self, offsets: np.ndarray) -> np.ndarray:
        """Flat window index of integer offsets ``(..., 3)`` relative to the centre voxel."""
        o = np.asarray(offsets, dtype=np.int64) + np.array(self.half)
        return (o[..., 0] * self.shape[1] + o[..., 1]) * self.shape[2] + o[..., 2]


# ============================================================================ readings
class LidarScan:
    """One LiDAR revolution.

    Attributes
    ----------
    ranges_m : ndarray of float, shape (N,)
        Measured range per beam [m]; ``inf`` = no return within range, ``nan`` = dropout.
    directions : ndarray of float, shape (N, 3)
        Beam unit vectors (world frame; shared, do not modify).
    occupied_counts, free_counts : ndarray of int, shape (W,)
        Occupancy evidence in the :class:`LocalWindow`: how many beams ended in / passed through
        each voxel. A beam ends in the voxel behind the voxel face nearest to its measured range
        along the beam (in a voxel map every surface lies on a face) and passes through every
        voxel before that one; a beam without a return passes through every voxel up to where
        it left the range or the grid; a dropout gives no evidence.
    """

    __slots__ = (
        "_dropped",
        "_measured_m",
        "_returned",
        "directions",
        "free_counts",
        "occupied_counts",
    )

    def __init__(
        self,
        measured_m: np.ndarray,
        returned: np.ndarray,
        dropped: np.ndarray,
        directions: np.ndarray,
        occupied_counts: np.ndarray,
        free_counts: np.ndarray,
    ) -> None:
        self._measured_m, self._returned, self._dropped = measured_m, returned, dropped
        self.directions = directions
        self.occupied_counts = occupied_counts
        self.free_counts = free_counts

    @property
    def ranges_m(self) -> np.ndarray:
        """Measured ranges [m] (computed on access)."""
        ranges = np.where(self._returned, self._measured_m, np.inf)
        ranges[self._dropped] = np.nan
        return ranges

    def points_m(self) -> np.ndarray:
        """Hit points relative to the drone [m], shape (n_hits, 3) (returns only)."""
        ranges = self.ranges_m
        ok = np.isfinite(ranges)
        return self.directions[ok] * ranges[ok, None]


class VisionFrame(NamedTuple):
    """One semantic frame.

    Attributes
    ----------
    labels : ndarray of int8, shape (T,)
        Class of each target voxel (:data:`FREE`, :data:`STATIC`, :data:`DYNAMIC`) or
        :data:`UNSEEN`, in the order of :attr:`Vision.offsets`.
    occluded : bool
        The camera was occluded this step.
    """

    labels: np.ndarray
    occluded: bool


class ImuReading(NamedTuple):
    """The IMU's view of one step.

    Attributes
    ----------
    delta_m : ndarray of float, shape (3,)
        Displacement over the step integrated from the IMU [m].
    dead_reckoning_m : ndarray of float, shape (3,)
        Sum of all ``delta_m`` since reset, from the reset position [m] (pure dead reckoning).
    yaw_error_rad : float
        The integrated gyro's yaw error (truth, for diagnostics) [rad].
    """

    delta_m: np.ndarray
    dead_reckoning_m: np.ndarray
    yaw_error_rad: float


class GpsFix(NamedTuple):
    """One GPS fix.

    Attributes
    ----------
    position_m : ndarray of float, shape (3,)
        Measured position [m] in the world frame; all ``nan`` during an outage.
    offset_m : ndarray of float, shape (3,)
        The drift offset included in ``position_m`` (truth, for diagnostics) [m].
    """

    position_m: np.ndarray
    offset_m: np.ndarray


# ============================================================================ sensors
class Lidar:
    """LiDAR scans from a voxel centre, as one gather over a precomputed traversal table.

    Parameters
    ----------
    params : LidarParams
    cell_size_m : float
        Voxel edge [m].
    window : LocalWindow
        Window in which evidence is reported; must contain the maximum range.
    strides : ndarray of int, shape (3,)
        Flat strides of the :class:`LabelGrid` the scans read.
    """

    def __init__(
        self, params: LidarParams, cell_size_m: float, window: LocalWindow, strides: np.ndarray
    ) -> None:
        self.params = params
        self.cell_size_m = float(cell_size_m)
        self.directions = beam_directions(params.n_azimuth, params.elevations_deg)
        self.directions.setflags(write=False)
        self.max_range = params.max_range_m / self.cell_size_m  # [cells]
        seg = ray_segments((0.5, 0.5, 0.5), self.directions, self.max_range)
        offsets = seg.cells  # relative to the origin voxel (0, 0, 0)
        reach = np.abs(offsets[seg.valid]).max(axis=0)
        if np.any(reach > np.array(window.half)):
            raise ValueError(f"lidar reach {tuple(reach)} exceeds the window {window.half}")
        n, k = seg.valid.shape
        self.grid_offsets = offsets @ strides
        self.window_index = np.where(seg.valid, window.index(offsets), 0)
        self.window_index_flat = self.window_index.ravel()
        self._t_in = np.where(seg.valid, seg.t_in, self.max_range)  # [cells]
        self._valid = np.ascontiguousarray(seg.valid)
        self.valid_flat = self._valid.ravel()
        self.window = window
        self._row_start = np.arange(n) * k  # flat index of each row's first slot
        self._reach = tuple(int(v) + 1 for v in reach)
        self._cache: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # exit distances made increasing across rows (row r shifted by r * span), so a binary
        # search finds, per beam, the slot containing a distance (queries are clamped to
        # [0, max_range + 1], below the padding value max_range + 2)
        span = self.max_range + 3.0
        self._row_shift = np.arange(n) * span
        self._t_out_sorted = (
            np.where(seg.valid, seg.t_out, self.max_range + 2.0) + self._row_shift[:, None]
        ).ravel()
        self._t_mid_flat = np.where(seg.valid, 0.5 * (seg.t_in + seg.t_out), np.inf).ravel()
        self._slot_flat = np.arange(n * k).reshape(n, k)

    def _geometry(
        self, grid: LabelGrid, cell: Sequence[int]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free ray casting from ``cell``: each beam's first stopping slot (flat), whether it
        is a return, and its distance [cells]. Memoised per voxel and nearby dynamic obstacles
        (the static labels never change)."""
        key = (tuple(cell), grid.nearby(cell, self._reach))
        hit = self._cache.get(key)
        if hit is None:
            first, returned, t_first = beam_first_stop(
                grid.flat, grid.base(cell), self.grid_offsets, self._valid, _IS_TARGET, self._t_in
            )
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.clear()
            hit = self._cache.setdefault(key, (first, returned, t_first))
        return hit

    @staticmethod
    def reach(params: LidarParams, cell_size_m: float) -> tuple[int, int, int]:
        """Largest voxel offset per axis a scan can touch."""
        dirs = beam_directions(params.n_azimuth, params.elevations_deg)
        seg = ray_segments((0.5, 0.5, 0.5), dirs, params.max_range_m / cell_size_m)
        return tuple(int(v) for v in np.abs(seg.cells[seg.valid]).max(axis=0))  # type: ignore[return-value]

    def measure(self, grid: LabelGrid, cell: Sequence[int], rng: np.random.Generator) -> LidarScan:
        """Scan from the centre of voxel ``cell``.

        Range ``r = t (1 + sigma_rel N(0, 1))`` for a beam stopping at ``t``, a dropout with
        probability ``p_drop``; the beam ends in the voxel behind the voxel face nearest to the
        measured range (in a voxel map every surface lies on a face) and passed through every
        slot before that (:func:`nav.kernels.lidar_scan`).
        """
        p = self.params
        n = len(self._row_start)
        first, returned, t_first = self._geometry(grid, cell)
        normal = rng.standard_normal(n)
        uniform = rng.random(n)
        measured, dropped, counts = lidar_scan(
            normal,
            uniform,
            t_first,
            returned,
            first,
            p.range_noise_rel,
            p.dropout_prob,
            self.max_range,
            self._t_out_sorted,
            self._row_shift,
            self._row_start,
            self._t_mid_flat,
            self.valid_flat,
            self.window_index_flat,
            self.window.size,
        )
        size = self.window.size
        return LidarScan(
            measured if self.cell_size_m == 1.0 else measured * self.cell_size_m,
            returned,
            dropped,
            self.directions,
            counts[:size],
            counts[size:],
        )


#: Whether a label stops a beam with a return (static or dynamic), indexed by label.
_IS_TARGET = np.array([False, True, True, False])


class Vision:
    """Semantic labels of the voxels in the field of view, with line-of-sight occlusion.

    Parameters
    ----------
    params : VisionParams
    window : LocalWindow
    strides : ndarray of int, shape (3,)
        Flat strides of the :class:`LabelGrid`.

    Attributes
    ----------
    offsets : ndarray of int, shape (T, 3)
        Target voxels relative to the drone (the field of view, the drone's own voxel excluded).
    window_index : ndarray of int, shape (T,)
        The targets' flat indices in the window.
    """

    def __init__(self, params: VisionParams, window: LocalWindow, strides: np.ndarray) -> None:
        self.params = params
        r, lv = params.radius_cells, params.levels
        require(
            r <= window.half[0] and r <= window.half[1] and lv <= window.half[2],
            f"vision reach ({r}, {r}, {lv}) exceeds the window {window.half}",
        )
        grid = np.stack(
            np.meshgrid(
                np.arange(-r, r + 1), np.arange(-r, r + 1), np.arange(-lv, lv + 1), indexing="ij"
            ),
            axis=-1,
        ).reshape(-1, 3)
        self.offsets = grid[np.any(grid != 0, axis=1)]
        self.window_index = window.index(self.offsets)
        # line of sight: voxels strictly between the origin voxel and the target voxel
        dist = np.linalg.norm(self.offsets, axis=1)
        seg = ray_segments((0.5, 0.5, 0.5), self.offsets.astype(float), float(dist.max()))
        between = seg.valid & (seg.t_in > 0) & (seg.t_out < dist[:, None] - 1e-9)
        width = max(int(between.sum(axis=1).max()), 1)
        order = np.argsort(~between, axis=1, kind="stable")[:, :width]
        cells = np.take_along_axis(seg.cells, order[:, :, None], axis=1)
        self.los_valid = np.take_along_axis(between, order, axis=1)
        self.los_offsets = np.where(self.los_valid, cells @ strides, 0)
        self.target_offsets = self.offsets @ strides
        self._reach = (r + 1, r + 1)
        self._cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def _geometry(self, grid: LabelGrid, cell: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free view from ``cell``: which targets are seen and their true labels (memoised
        like :meth:`Lidar._geometry`)."""
        key = (tuple(cell), grid.nearby(cell, self._reach))
        hit = self._cache.get(key)
        if hit is None:
            seen, truth = line_of_sight(
                grid.flat,
                grid.base(cell),
                self.los_offsets,
                self.los_valid,
                self.target_offsets,
                FREE,
                OUTSIDE,
            )
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.clear()
            hit = self._cache.setdefault(key, (seen, truth))
        return hit

    def measure(
        self, grid: LabelGrid, cell: Sequence[int], occluded: bool, rng: np.random.Generator
    ) -> VisionFrame:
        """A frame from voxel ``cell``; ``occluded`` replaces every seen label by a random class."""
        seen, truth = self._geometry(grid, cell)
        if occluded:
            labels = rng.integers(0, 3, size=len(truth)).astype(np.int8)
            labels[~seen] = UNSEEN
        else:
            u = rng.random(len(truth))
            labels = vision_labels(truth, seen, u, self.params.flip_prob, UNSEEN)
        return VisionFrame(labels, occluded)


class Imu:
    """IMU displacement increments with noise, bias random walks and dead reckoning."""

    def __init__(self, params: ImuParams, step_s: float) -> None:
        self.params = params
        self.step_s = float(step_s)
        dt = self.step_s
        #: terms of model_step_variance: (sigma_a dt^2 / 2)^2 [m^2] and (sigma_g dt)^2 [rad^2]
        self._accel_step_var = (params.accel_noise_m_s2 * dt * dt / 2.0) ** 2
        self._yaw_step_var = (params.gyro_noise_rad_s * dt) ** 2
        self.reset(np.zeros(3))

    def reset(
        self, position_m: np.ndarray | Sequence[float], rng: np.random.Generator | None = None
    ) -> None:
        """Zero the biases (or, given ``rng``, draw the accelerometer's from
        ``accel_bias_init_m_s2``), the velocity and yaw errors; dead reckoning restarts at
        ``position_m``."""
        self._accel_bias = [0.0, 0.0, 0.0]
        if rng is not None and self.params.accel_bias_init_m_s2 > 0:
            draw = rng.standard_normal(3) * self.params.accel_bias_init_m_s2
            self._accel_bias = [float(v) for v in draw]
        self._vel_err = [0.0, 0.0, 0.0]
        self._gyro_bias = 0.0
        self._yaw = 0.0
        self._dr = [float(v) for v in position_m]

    def model_step_variance(self, t: int, move_m: float) -> float:
        """Noise-model variance [m^2] of one step's displacement error per axis at step ``t``.

        Accelerometer noise over the step plus the yaw error accumulated from gyro noise applied
        to a move of length ``move_m``: ``(sigma_a dt^2 / 2)^2 + max(t, 1) (sigma_g dt)^2
        move_m^2``.
        """
        yaw_var = max(t, 1) * self._yaw_step_var
        return self._accel_step_var + yaw_var * move_m * move_m

    def measure(
        self,
        delta_true_m: np.ndarray | Sequence[float],
        extra_bias_m_s2: Sequence[float] | None,
        rng: np.random.Generator,
    ) -> ImuReading:
        """The IMU's displacement for a true displacement ``delta_true_m`` [m]."""
        p, dt = self.params, self.step_s
        # plain floats per axis (the same IEEE operations as arrays): this runs every step
        w0, w1, w2, wg, ng, n0, n1, n2 = rng.standard_normal(8).tolist()
        ab, walk = self._accel_bias, p.accel_bias_walk_m_s2
        ab[0] += walk * w0
        ab[1] += walk * w1
        ab[2] += walk * w2
        self._gyro_bias += p.gyro_bias_walk_rad_s * wg
        self._yaw += (self._gyro_bias + p.gyro_noise_rad_s * ng) * dt
        ex, ey, ez = (0.0, 0.0, 0.0) if extra_bias_m_s2 is None else extra_bias_m_s2
        k, noise = dt * dt / 2.0, p.accel_noise_m_s2
        ax, ay, az = ab[0] + noise * n0 + ex, ab[1] + noise * n1 + ey, ab[2] + noise * n2 + ez
        if p.velocity_reset:
            err_x, err_y, err_z = ax * k, ay * k, az * k
        else:  # the velocity error carries over: v_e dt + a k, then v_e += a dt
            vx, vy, vz = self._vel_err
            err_x, err_y, err_z = vx * dt + ax * k, vy * dt + ay * k, vz * dt + az * k
            self._vel_err = [vx + ax * dt, vy + ay * dt, vz + az * dt]
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        dx, dy, dz = map(float, delta_true_m)
        delta = [c * dx - s * dy + err_x, s * dx + c * dy + err_y, dz + err_z]
        dr = self._dr
        dr[0] += delta[0]
        dr[1] += delta[1]
        dr[2] += delta[2]
        return ImuReading(np.array(delta), np.array(dr), self._yaw)


class GpsFaults:
    """The scheduled drift and the random outages of a GPS receiver, shared by
    :class:`Gps` and :class:`nav.sensors.realistic.Gnss`.

    ``offset_m`` [m] accumulates the commanded drift per step and returns to zero when the
    drift stops; an outage starts with probability ``outage_rate`` per step and then lasts
    ``outage_steps`` fixes.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """No drift, no outage."""
        self.offset_m = np.zeros(3)
        self._drifted = False  # offset_m holds a drift
        self._outage_left = 0

    def step(
        self,
        drift_m_per_step: Sequence[float] | None,
        outage: bool,
        rng: np.random.Generator,
        outage_rate: float,
        outage_steps: int,
    ) -> bool:
        """Advance one fix; ``True`` when this fix is lost (``outage`` forced, or a random
        outage running). Draws one uniform from ``rng`` when ``outage_rate > 0``."""
        if drift_m_per_step is not None:
            self.offset_m = self.offset_m + np.asarray(drift_m_per_step)
            self._drifted = True
        elif self._drifted:
            self.offset_m = np.zeros(3)
            self._drifted = False
        if outage_rate > 0:
            if self._outage_left == 0 and rng.random() < outage_rate:
                self._outage_left = outage_steps
            if self._outage_left > 0:
                self._outage_left -= 1
                outage = True
        return outage


class Gps:
    """GPS fixes with white noise, scheduled drift and outages."""

    def __init__(self, params: GpsParams) -> None:
        self.params = params
        self._faults = GpsFaults()

    def reset(self) -> None:
        """Clear drift and outages."""
        self._faults.reset()

    def measure(
        self,
        position_m: np.ndarray | Sequence[float],
        drift_m_per_step: Sequence[float] | None,
        outage: bool,
        rng: np.random.Generator,
    ) -> GpsFix:
        """A fix of the true ``position_m`` [m]; ``drift_m_per_step`` grows the offset (``None``
        resets it); ``outage`` forces no fix."""
        p = self.params
        noise = rng.standard_normal(3).tolist()
        lost = self._faults.step(drift_m_per_step, outage, rng, p.outage_rate, p.outage_steps)
        offset = self._faults.offset_m
        if lost:
            return GpsFix(np.full(3, np.nan), offset.copy())
        # x + offset + sigma n per axis, in plain floats (the same IEEE operations as arrays)
        sigma = p.noise_m
        fix = [
            x + o + sigma * n
            for x, o, n in zip(map(float, position_m), offset.tolist(), noise, strict=True)
        ]
        return GpsFix(np.array(fix), offset.copy())


class SensorSuite:
    """The four sensors mounted on the drone in one world, with the scenario's degradations.

    Parameters
    ----------
    occupancy : ndarray of bool, shape (nx, ny, nz)
        Static occupancy of the world.
    cell_size_m, step_s : float
        Voxel edge [m] and control period [s].
    config : SensorConfig

    Attributes
    ----------
    window : LocalWindow
        The evidence window (covers LiDAR and vision reach).
    grid : LabelGrid
        The true labels the sensors read; :meth:`set_dynamic` moves the dynamic obstacles.
    """

    def __init__(
        self,
        occupancy: np.ndarray,
        cell_size_m: float,
        step_s: float,
        config: SensorConfig | None = None,
    ) -> None:
        self.config = config or SensorConfig()
        c = self.config
        reach = Lidar.reach(c.lidar, cell_size_m)
        half = (
            max(reach[0], c.vision.radius_cells),
            max(reach[1], c.vision.radius_cells),
            max(reach[2], c.vision.levels),
        )
        self.window = LocalWindow(half)
        self.grid = LabelGrid(occupancy, [h + 1 for h in half])
        self.cell_size_m = float(cell_size_m)
        self.lidar = Lidar(c.lidar, cell_size_m, self.window, self.grid.strides)
        self.vision = Vision(c.vision, self.window, self.grid.strides)
        self.imu = Imu(c.imu, step_s)
        self.gps = Gps(c.gps)
        self._occlusion_left = 0

    def reset(self, position_m: np.ndarray | Sequence[float]) -> None:
        """Reset the stateful sensors (IMU biases and dead reckoning, GPS drift, occlusions)."""
        self.imu.reset(position_m)
        self.gps.reset()
        self._occlusion_left = 0

    def set_dynamic(self, cells: Sequence[Sequence[int]]) -> None:
        """Place the dynamic obstacles (plan cells) in the label grid."""
        self.grid.set_dynamic(cells)

    def vision_occluded(self, t: int, rng: np.random.Generator) -> bool:
        """Whether vision is occluded at step ``t`` (scheduled or a random event)."""
        v = self.config.vision
        if v.occlusion_rate > 0:
            if self._occlusion_left == 0 and rng.random() < v.occlusion_rate:
                self._occlusion_left = v.occlusion_steps
            if self._occlusion_left > 0:
                self._occlusion_left -= 1
                return True
        return Degradations.active(self.config.degradations.vision_occluded, t)

    def imu_bias(self, t: int) -> tuple[float, float, float] | None:
        """The scheduled extra accelerometer bias at step ``t``, or ``None``."""
        d = self.config.degradations
        return d.imu_bias_m_s2 if Degradations.active(d.imu_bias, t) else None

    def gps_drift(self, t: int) -> tuple[float, float, float] | None:
        """The scheduled GPS drift velocity at step ``t``, or ``None``."""
        d = self.config.degradations
        return d.gps_drift_m_per_step if Degradations.active(d.gps_drift, t) else None

    def gps_outage(self, t: int) -> bool:
        """Whether a GPS outage is scheduled at step ``t``."""
        return Degradations.active(self.config.degradations.gps_outage, t)


# ============================================================================ presets
from nav.sensors.realistic import (  # noqa: E402  (needs the names above)
    DEFAULT_GNSS,
    GLASS,
    GNSS_RECEIVERS,
    HEADINGS,
    PLAIN,
    TEXTURELESS,
    Evidence,
    Gnss,
    GnssParams,
    InverseSensorModel,
    MaterialParams,
    Materials,
    RealisticSensorConfig,
    RealisticSuite,
    SpinningLidar,
    SpinningLidarParams,
    StereoCamera,
    StereoCameraParams,
    camera_directions,
    gnss_params,
)

#: Sensor presets, the first the default (see the module doc).
SENSOR_PRESETS = ("table1", "realistic")
DEFAULT_SENSOR_PRESET = SENSOR_PRESETS[0]


def sensor_config(
    preset: str = "table1", degradations: Degradations | None = None
) -> SensorConfig | RealisticSensorConfig:
    """The default configuration of sensor preset ``preset`` (one of :data:`SENSOR_PRESETS`),
    with ``degradations`` if given.

    >>> type(sensor_config("realistic")).__name__
    'RealisticSensorConfig'
    """
    if preset not in SENSOR_PRESETS:
        raise ValueError(
            f"sensor preset: unknown {preset!r}; expected one of {', '.join(SENSOR_PRESETS)}"
        )
    cls = SensorConfig if preset == "table1" else RealisticSensorConfig
    return cls() if degradations is None else cls(degradations=degradations)


__all__ = [
    "DEFAULT_GNSS",
    "DEFAULT_SENSOR_PRESET",
    "DYNAMIC",
    "FREE",
    "GLASS",
    "GNSS_RECEIVERS",
    "HEADINGS",
    "OUTSIDE",
    "PLAIN",
    "SENSOR_PRESETS",
    "STATIC",
    "TEXTURELESS",
    "UNSEEN",
    "Degradations",
    "Evidence",
    "Gnss",
    "GnssParams",
    "Gps",
    "GpsFaults",
    "GpsFix",
    "GpsParams",
    "Imu",
    "ImuParams",
    "ImuReading",
    "InverseSensorModel",
    "LabelGrid",
    "Lidar",
    "LidarParams",
    "LidarScan",
    "LocalWindow",
    "MaterialParams",
    "Materials",
    "RayHits",
    "RaySegments",
    "RealisticSensorConfig",
    "RealisticSuite",
    "SensorConfig",
    "SensorSuite",
    "SpinningLidar",
    "SpinningLidarParams",
    "StereoCamera",
    "StereoCameraParams",
    "Vision",
    "VisionFrame",
    "VisionParams",
    "beam_directions",
    "camera_directions",
    "cast_rays",
    "gnss_params",
    "ray_segments",
    "sensor_config",
]
