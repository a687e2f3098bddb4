"""The ``realistic`` sensor preset: sensors with distinct physical roles, figures from datasheets.

Where :mod:`nav.sensors`' ``table1`` preset (the paper's Table 1 noise values, the env's
default, on which the bundled policies were trained) gives every sensor the same view, the
models here differ in what they can see at all:

- :class:`SpinningLidar`: a 16-channel spinning unit (Velodyne VLP-16 [1]_: +-15 deg in 2 deg
  steps, 3 cm range accuracy). Its narrow vertical fan leaves a near-field vertical blind zone
  (a voxel one level up is first seen ``0.5 / tan(15 deg) = 1.9`` cells away); glass returns no
  echo (persistent dropouts); fog limits its range (a degradation).
- :class:`StereoCamera`: a forward-looking stereo depth camera with semantics (Intel RealSense
  D435 [2]_: 87 x 58 deg field of view, 50 mm baseline), pointed along the heading. Depth noise
  grows with the square of depth, ``sigma_z = z^2 sigma_d / (f B)`` [3]_; textureless faces
  give depth holes; labels pass through a confusion matrix; whole frames fail (glare).
- :class:`Gnss`: white noise plus a first-order Gauss-Markov bias [5]_, with the figures of one
  of :data:`GNSS_RECEIVERS` (:func:`gnss_params`): ``consumer``, a u-blox NEO-M8N [4]_ (2.5 m
  CEP, metre-level on 1 m cells), or ``rtk``, a u-blox ZED-F9P with an RTK-fixed solution [8]_
  (0.01 m CEP horizontal, 0.01 m R50 vertical).
- The IMU is :class:`nav.sensors.Imu` with a consumer MEMS part's noise (Bosch BMI088 [6]_).

Materials
    :class:`Materials` marks static voxels ``GLASS`` or ``TEXTURELESS`` from its own seed (a
    property of the world, the same every episode). LiDAR gets no echo from glass; the camera
    sees glass (its frames and reflections give texture; the segmenter labels it a building)
    but finds no stereo match on textureless faces.

Evidence
    Each sensor reports, per scan and per voxel of the :class:`nav.sensors.LocalWindow`, at most
    one log-odds update (as OctoMap inserts one scan [7]_: a voxel where a beam ends is
    occupied; a voxel only passed through is free), from a range-dependent inverse sensor
    model: with ``p_c(r) = erf(c / (2 sqrt(2) sigma_r(r)))``, the probability that a measured
    point of range sigma ``sigma_r`` lies within half a cell ``c`` of the true surface,

    ``l_hit(r) = logit(0.5 + (p_hit - 0.5) p_c(r))``,
    ``l_free(r) = logit(0.5 - (0.5 - p_miss) p_c(r))``,

    averaged over the beams that end in / pass through the voxel. A beam without an echo gives
    no evidence (a lost echo cannot be told from open air). The camera also reports a semantic
    log-likelihood ratio per voxel (dynamic vs static) from the confusion matrix.

Ray casting
    As in :mod:`nav.sensors`: traversal tables for rays from a voxel centre, built once (four
    tables for the camera, one per heading), so that a scan is one gather over the label grid and
    one vectorised pass over the (rays x slots) table.

References
----------
.. [1] Velodyne, "VLP-16 user manual", 63-9243 Rev. E (2019): 16 channels, -15..+15 deg,
   2 deg vertical resolution, +-3 cm typical accuracy, 100 m range.
.. [2] Intel, "RealSense D400 series product family datasheet", 337029-009 (2020): D435 depth
   FOV 87 x 58 deg, baseline 50 mm, 848 x 480 depth resolution.
.. [3] A. Grunnet-Jepsen, J. N. Sweetser, J. Woodfill, "Best-known-methods for tuning Intel
   RealSense D400 depth cameras for best performance", Intel white paper rev. 1.9 (2018):
   RMS depth error ``z^2 * subpixel / (f * B)``, subpixel RMS about 0.08 px.
.. [4] u-blox, "NEO-M8 data sheet", UBX-15031086 (2020): horizontal accuracy 2.5 m CEP (GPS).
.. [5] E. D. Kaplan, C. J. Hegarty, "Understanding GPS/GNSS", 3rd ed., Artech House (2017),
   ch. 11: multipath and residual errors as correlated (Gauss-Markov) processes.
.. [6] Bosch Sensortec, "BMI088 data sheet", BST-BMI088-DS001 (2020): accelerometer noise
   density 175 ug/sqrt(Hz), gyroscope 0.014 deg/s/sqrt(Hz).
.. [7] A. Hornung et al., "OctoMap: an efficient probabilistic 3D mapping framework based on
   octrees", Autonomous Robots 34 (2013) 189-206.
.. [8] u-blox, "ZED-F9P data sheet", UBX-17051259: position accuracy with RTK corrections,
   0.01 m + 1 ppm CEP horizontal and 0.01 m + 1 ppm R50 vertical (the baseline term, 1 mm per
   km to the base station, neglected for the few-km baselines assumed here).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from scipy.special import erf

from memcosim.checks import COUNT, NONNEGATIVE, POSITIVE, UNIT_INTERVAL, Bounds, check, require
from nav.kernels import (
    camera_returns,
    camera_semantics,
    lidar_returns,
    ray_evidence,
    ray_first_stop,
)
from nav.sensors import (
    _CACHE_SIZE,
    DYNAMIC,
    FREE,
    STATIC,
    Degradations,
    GpsFaults,
    GpsFix,
    Imu,
    ImuParams,
    LabelGrid,
    LocalWindow,
    beam_directions,
    ray_segments,
)

#: Material codes of :class:`Materials`.
PLAIN, GLASS, TEXTURELESS = 0, 1, 2
#: Camera headings: unit plan vectors (index = heading code).
HEADINGS = ((1, 0), (0, 1), (-1, 0), (0, -1))
#: Open ranges [deg]: a beam's elevation (-90, 90), a camera's field of view (0, 180).
_ELEVATION_DEG = Bounds(lo=-90, hi=90, lo_open=True, hi_open=True)
_FOV_DEG = Bounds(lo=0, hi=180, lo_open=True, hi_open=True)


def _logit(p: np.ndarray) -> np.ndarray:
    return np.log(p / (1.0 - p))


# ============================================================================ parameters
@dataclass(frozen=True)
class InverseSensorModel:
    """Range-dependent inverse sensor model of one sensor (module doc, "Evidence").

    Attributes
    ----------
    p_hit : float
        Occupancy probability of a voxel where an exact beam ended [-] (OctoMap default 0.7, [7]_).
    p_miss : float
        Occupancy probability of a voxel an exact beam passed through [-] (OctoMap 0.4, [7]_).
    """

    p_hit: float = 0.7
    p_miss: float = 0.4

    def __post_init__(self) -> None:
        check(
            "inverse sensor model p_hit",
            self.p_hit,
            Bounds(lo=0.5, hi=1, lo_open=True, hi_open=True),
        )
        check(
            "inverse sensor model p_miss",
            self.p_miss,
            Bounds(lo=0, hi=0.5, lo_open=True, hi_open=True),
        )

    def log_odds(self, sigma_m: np.ndarray, cell_size_m: float) -> tuple[np.ndarray, np.ndarray]:
        """``(l_hit, l_free)`` for range sigmas ``sigma_m`` [m] (arrays of its shape)."""
        p_c = erf(cell_size_m / (2.0 * math.sqrt(2.0) * np.maximum(sigma_m, 1e-12)))
        return (
            _logit(0.5 + (self.p_hit - 0.5) * p_c),
            _logit(0.5 - (0.5 - self.p_miss) * p_c),
        )


@dataclass(frozen=True)
class SpinningLidarParams:
    """16-channel spinning LiDAR (Velodyne VLP-16, [1]_).

    Attributes
    ----------
    elevations_deg : tuple of float
        Channel elevations [deg] (VLP-16: -15 .. 15 in 2 deg steps, [1]_).
    n_azimuth : int
        Azimuth samples per revolution (assumption: 90, 4 deg; the unit fires every 0.2 deg at
        10 Hz, sub-sampled so that a 1 m cell at the range limit still gets about two beams).
    max_range_m : float
        Simulated range limit [m] (assumption: 10 m, the evidence window's size; the unit's
        rated 100 m exceeds the 32-cell world, so this truncation is a modelling limit).
    range_noise_m : float
        Range noise sigma [m] (VLP-16 typical accuracy +-3 cm, [1]_).
    dropout_prob : float
        Random echo loss per beam besides glass (assumption: 2 %, as the ``table1`` preset).
    weather_range_m : float
        Range limit in fog [m] while the ``lidar_weather`` degradation is active (assumption:
        4 m, dense fog; Rasshofer et al., Adv. Radio Sci. 9 (2011) 49-60, report 905 nm ranges
        falling to a few metres at visibilities below 50 m).
    ism : InverseSensorModel
    """

    elevations_deg: tuple[float, ...] = tuple(float(e) for e in range(-15, 16, 2))
    n_azimuth: int = 90
    max_range_m: float = 10.0
    range_noise_m: float = 0.03
    dropout_prob: float = 0.02
    weather_range_m: float = 4.0
    ism: InverseSensorModel = field(default_factory=InverseSensorModel)

    def __post_init__(self) -> None:
        check("lidar n_azimuth", self.n_azimuth, COUNT)
        require(
            len(self.elevations_deg) >= 1,
            f"lidar elevations_deg: must be one elevation or more; got {self.elevations_deg!r}",
        )
        for e in self.elevations_deg:
            check("lidar elevations_deg", e, _ELEVATION_DEG)
        check("lidar max_range_m", self.max_range_m, POSITIVE)
        check("lidar range_noise_m", self.range_noise_m, NONNEGATIVE)
        check("lidar dropout_prob", self.dropout_prob, UNIT_INTERVAL)
        check("lidar weather_range_m", self.weather_range_m, POSITIVE)


@dataclass(frozen=True)
class StereoCameraParams:
    """Forward stereo depth camera with semantic segmentation (Intel RealSense D435, [2]_).

    Attributes
    ----------
    hfov_deg, vfov_deg : float
        Depth field of view [deg] (D435: 87 x 58, [2]_).
    n_u, n_v : int
        Rays across / down the image (assumption: 30 x 20, about 3 deg apart; a sub-sampled
        848 x 480 depth image).
    image_width_px : int
        Depth image width [px] that sets the focal length ``f = (w/2) / tan(hfov/2)`` (D435: 848).
    baseline_m : float
        Stereo baseline B [m] (D435: 0.050, [2]_).
    subpixel_px : float
        Disparity RMS error sigma_d [px] (0.08, [3]_).
    max_range_m : float
        Depth limit [m] (assumption: 10 m, the D435's quoted maximum of about 10 m).
    label_confusion : tuple of tuple of float
        Row-stochastic confusion matrix ``P(label | true class)`` over (static, dynamic)
        (assumption: 3 % of buildings labelled dynamic, 10 % of moving obstacles labelled
        static, the order of per-class errors of current segmenters on urban scenes).
    frame_failure_prob : float
        Probability that a frame fails whole (sun glare, a drop on the lens: no depth, no
        labels) (assumption: 1 %).
    ism : InverseSensorModel
    """

    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    n_u: int = 30
    n_v: int = 20
    image_width_px: int = 848
    baseline_m: float = 0.050
    subpixel_px: float = 0.08
    max_range_m: float = 10.0
    label_confusion: tuple[tuple[float, float], tuple[float, float]] = ((0.97, 0.03), (0.10, 0.90))
    frame_failure_prob: float = 0.01
    ism: InverseSensorModel = field(default_factory=InverseSensorModel)

    def __post_init__(self) -> None:
        check("camera hfov_deg", self.hfov_deg, _FOV_DEG)
        check("camera vfov_deg", self.vfov_deg, _FOV_DEG)
        check("camera n_u", self.n_u, COUNT)
        check("camera n_v", self.n_v, COUNT)
        check("camera image_width_px", self.image_width_px, COUNT)
        check("camera baseline_m", self.baseline_m, POSITIVE)
        check("camera subpixel_px", self.subpixel_px, NONNEGATIVE)
        check("camera max_range_m", self.max_range_m, POSITIVE)
        conf = np.asarray(self.label_confusion, dtype=float)
        require(
            conf.shape == (2, 2) and np.all(conf >= 0) and np.allclose(conf.sum(axis=1), 1.0),
            "camera label_confusion: must be a 2 x 2 row-stochastic matrix; "
            f"got {self.label_confusion!r}",
        )
        check("camera frame_failure_prob", self.frame_failure_prob, UNIT_INTERVAL)

    @property
    def focal_px(self) -> float:
        """Focal length f [px]."""
        return 0.5 * self.image_width_px / math.tan(math.radians(self.hfov_deg) / 2.0)

    def depth_sigma_m(self, depth_m: np.ndarray | float) -> np.ndarray:
        """Depth noise sigma_z = z^2 sigma_d / (f B) [m] at depth ``depth_m`` [m] ([3]_)."""
        return np.asarray(depth_m) ** 2 * self.subpixel_px / (self.focal_px * self.baseline_m)


@dataclass(frozen=True)
class GnssParams:
    """A GNSS receiver's error model; the defaults are the consumer u-blox NEO-M8N's ([4]_),
    :func:`gnss_params` names the others.

    Attributes
    ----------
    white_noise_m : tuple of float (3,)
        White noise sigma per axis (x, y, z) [m]. With ``bias_sigma_m`` the horizontal error per
        axis is sqrt(0.7^2 + 2.0^2) = 2.1 m, i.e. 2.5 m CEP (CEP = 1.18 sigma, [4]_); vertical
        1.5 times horizontal (assumption, the usual ratio for GNSS geometry).
    bias_sigma_m : tuple of float (3,)
        Stationary sigma of the Gauss-Markov multipath bias per axis [m] (split of the CEP,
        assumption).
    bias_tau_s : float
        Correlation time of the bias [s] (assumption: 60 s, multipath of a slowly moving
        receiver, [5]_).
    outage_rate : float
        Probability per step that a random outage starts (default 0).
    outage_steps : int
        Duration of a random outage [steps].
    """

    white_noise_m: tuple[float, float, float] = (0.7, 0.7, 1.05)
    bias_sigma_m: tuple[float, float, float] = (2.0, 2.0, 3.0)
    bias_tau_s: float = 60.0
    outage_rate: float = 0.0
    outage_steps: int = 10

    def __post_init__(self) -> None:
        for name in ("white_noise_m", "bias_sigma_m"):
            given = getattr(self, name)
            require(len(given) == 3, f"gnss {name}: must be 3 numbers >= 0; got {given!r}")
            vec = tuple(check(f"gnss {name}", v, NONNEGATIVE) for v in given)
            object.__setattr__(self, name, vec)
        check("gnss bias_tau_s", self.bias_tau_s, POSITIVE)
        check("gnss outage_rate", self.outage_rate, UNIT_INTERVAL)
        check("gnss outage_steps", self.outage_steps, COUNT)


#: GNSS receivers of the ``realistic`` preset by name (scenario field ``sensors.gnss``; the
#: first the default): ``consumer`` (u-blox NEO-M8N, [4]_) or ``rtk`` (u-blox ZED-F9P,
#: RTK-fixed, [8]_).
GNSS_RECEIVERS = ("consumer", "rtk")
DEFAULT_GNSS = GNSS_RECEIVERS[0]
#: Normal quantiles that turn the datasheet's accuracy figures into a 1-sigma per axis:
#: horizontal CEP of a circular Gaussian = sqrt(2 ln 2) sigma = 1.1774 sigma; vertical R50 (a
#: 1-D 50 % bound) = 0.6745 sigma.
_CEP_PER_SIGMA = math.sqrt(2.0 * math.log(2.0))
_R50_PER_SIGMA = 0.6745


def gnss_params(receiver: str = DEFAULT_GNSS) -> GnssParams:
    """The error model of GNSS receiver ``receiver`` (one of :data:`GNSS_RECEIVERS`).

    ``rtk``: the ZED-F9P's RTK-fixed accuracy [8]_, 0.01 m CEP horizontal and 0.01 m R50
    vertical, i.e. sigma = 0.01 / 1.1774 = 8.5 mm per horizontal axis and 0.01 / 0.6745 =
    14.8 mm vertical. Its variance is split equally (assumption) between white noise and a
    Gauss-Markov bias of the consumer model's 60 s correlation time (carrier-phase multipath is
    time-correlated, [5]_): each part sigma / sqrt(2). A fixed solution needs corrections from
    a base station within a few km; losing them (or the fix in an urban canyon) is not
    modelled beyond the outage degradation.

    >>> gnss_params() == GnssParams()
    True
    >>> [round(v, 4) for v in gnss_params("rtk").white_noise_m]
    [0.006, 0.006, 0.0105]
    """
    if receiver not in GNSS_RECEIVERS:
        raise ValueError(
            f"gnss: unknown receiver {receiver!r}; expected one of {', '.join(GNSS_RECEIVERS)}"
        )
    if receiver == "consumer":
        return GnssParams()
    sigma_h = 0.01 / _CEP_PER_SIGMA
    sigma_v = 0.01 / _R50_PER_SIGMA
    h, v = sigma_h / math.sqrt(2.0), sigma_v / math.sqrt(2.0)
    part = (h, h, v)
    return GnssParams(white_noise_m=part, bias_sigma_m=part, bias_tau_s=60.0)


@dataclass(frozen=True)
class MaterialParams:
    """Surface materials of the static voxels.

    Attributes
    ----------
    glass_fraction : float
        Fraction of static voxels that are glass (assumption: 0.3, the window-to-wall ratio of
        office facades; ASHRAE 90.1 caps it at 0.4).
    textureless_fraction : float
        Fraction that are textureless (blank render, plain metal) (assumption: 0.2).
    seed : int
        Seed of the assignment (the world's, not the episode's: the same every episode).
    """

    glass_fraction: float = 0.3
    textureless_fraction: float = 0.2
    seed: int = 0

    def __post_init__(self) -> None:
        check("materials glass_fraction", self.glass_fraction, UNIT_INTERVAL)
        check("materials textureless_fraction", self.textureless_fraction, UNIT_INTERVAL)
        total = self.glass_fraction + self.textureless_fraction
        require(
            total <= 1,
            f"materials glass_fraction + textureless_fraction: must be <= 1; got {total!r}",
        )
        check("materials seed", self.seed, Bounds(int, lo=0))


def _bmi088(step_s: float) -> ImuParams:
    """BMI088 white noise as per-step sigmas: density / sqrt(step) ([6]_); the bias walks
    (1e-4 m/s^2 and 1e-5 rad/s per step) and the residual accelerometer bias after the
    autopilot's on-ground calibration (2 mg) are assumptions; no zero-velocity resets."""
    g = 9.80665
    return ImuParams(
        accel_noise_m_s2=175e-6 * g / math.sqrt(step_s),
        gyro_noise_rad_s=math.radians(0.014) / math.sqrt(step_s),
        accel_bias_walk_m_s2=1e-4,
        gyro_bias_walk_rad_s=1e-5,
        velocity_reset=False,
        accel_bias_init_m_s2=2e-3 * g,
    )


@dataclass(frozen=True)
class RealisticSensorConfig:
    """The ``realistic`` preset: composed parameter sets (module doc).

    ``imu`` defaults to the BMI088's noise at the default 0.2 s control period; use
    :meth:`for_step` for another period.
    """

    lidar: SpinningLidarParams = field(default_factory=SpinningLidarParams)
    camera: StereoCameraParams = field(default_factory=StereoCameraParams)
    imu: ImuParams = field(default_factory=lambda: _bmi088(0.2))
    gps: GnssParams = field(default_factory=GnssParams)
    materials: MaterialParams = field(default_factory=MaterialParams)
    degradations: Degradations = field(default_factory=Degradations)

    @classmethod
    def for_step(
        cls, step_s: float, gnss: str = DEFAULT_GNSS, **fields: Any
    ) -> RealisticSensorConfig:
        """The preset at control period ``step_s`` [s] with GNSS receiver ``gnss`` (one of
        :data:`GNSS_RECEIVERS`, :func:`gnss_params`): the IMU's per-step white noise is the
        BMI088's density / sqrt(step_s); the bias walks stay per step at any period (an
        assumption, as their values are); the other fields as given, else their defaults.

        >>> RealisticSensorConfig.for_step(0.2) == RealisticSensorConfig()
        True
        """
        return cls(imu=_bmi088(check("step_s", step_s, POSITIVE)), gps=gnss_params(gnss), **fields)


# ============================================================================ ray tables
class Evidence(NamedTuple):
    """One scan's occupancy evidence in the :class:`~nav.sensors.LocalWindow`.

    Attributes
    ----------
    delta : ndarray of float, shape (W,)
        Log-odds update per window voxel (0 where not observed).
    observed : ndarray of bool, shape (W,)
        Voxels the scan gave evidence for.
    semantic : ndarray of float, shape (W,) or None
        Camera only: log-likelihood ratio of "dynamic" against "static" per voxel (0 where no
        label).
    n_returns : int
        Beams with an echo.
    ranges_m : ndarray of float, shape (N,)
        Measured range per beam [m]; ``nan`` without an echo (or a failed frame).
    """

    delta: np.ndarray
    observed: np.ndarray
    semantic: np.ndarray | None
    n_returns: int
    ranges_m: np.ndarray


class _RayTable:
    """Traversal table of N rays from a voxel centre (see :func:`nav.sensors.ray_segments`)."""

    def __init__(
        self,
        directions: np.ndarray,
        max_range_cells: float,
        window: LocalWindow,
        strides: np.ndarray,
    ) -> None:
        seg = ray_segments((0.5, 0.5, 0.5), directions, max_range_cells)
        reach = np.abs(seg.cells[seg.valid]).max(axis=0)
        require(
            bool(np.all(reach <= np.array(window.half))),
            f"ray reach {tuple(reach)} exceeds the window {window.half}",
        )
        self.n, self.k = (int(v) for v in seg.valid.shape)
        self.valid = seg.valid
        self.grid_offsets = np.where(seg.valid, seg.cells @ strides, 0)
        self.window_index = np.where(seg.valid, window.index(seg.cells), 0)
        self.t_in = np.where(seg.valid, seg.t_in, np.inf)  # [cells]
        self.rows = np.arange(self.n)
        self.slots = np.arange(self.k)
        # entry distances made increasing across rows (row r shifted by r * span; padding at
        # max_range + 2), so that a binary search finds each ray's slot of a distance
        self._max_q = float(max_range_cells) + 1.0
        self._span = float(max_range_cells) + 3.0
        padded = np.where(seg.valid, seg.t_in, float(max_range_cells) + 2.0)
        self._t_in_shifted = (padded + self.rows[:, None] * self._span).ravel()
        self._t_in_flat = padded.ravel()
        self._window_flat = self.window_index.ravel()

    @staticmethod
    def reach(directions: np.ndarray, max_range_cells: float) -> np.ndarray:
        """Largest voxel offset per axis the rays touch."""
        seg = ray_segments((0.5, 0.5, 0.5), directions, max_range_cells)
        return np.abs(seg.cells[seg.valid]).max(axis=0)

    def first_stop(
        self, grid: LabelGrid, materials: np.ndarray, cell: Sequence[int]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free cast from ``cell``: per ray the first non-free slot (or slot 0 if the ray
        meets none), its label (-1 past the range), its material and its entry distance
        [cells] (:func:`nav.kernels.ray_first_stop`)."""
        return ray_first_stop(
            grid.flat, materials, grid.base(cell), self.grid_offsets, self.valid, self.t_in, FREE
        )

    def evidence(
        self,
        returned: np.ndarray,
        first: np.ndarray,
        measured_cells: np.ndarray,
        l_hit: np.ndarray,
        l_free: np.ndarray,
        size: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-voxel evidence of the returned rays (module doc): the endpoint is the slot whose
        entry face is nearest the measured range, the slots before it are free
        (:func:`nav.kernels.ray_evidence`)."""
        return ray_evidence(
            returned,
            first,
            measured_cells,
            l_hit,
            l_free,
            size,
            self._t_in_shifted,
            self._t_in_flat,
            self._window_flat,
            self._span,
            self._max_q,
        )

    def visible(self, returned: np.ndarray, first: np.ndarray, size: int) -> np.ndarray:
        """Window voxels a noise-free scan observes: the hit voxel and the slots before it."""
        rows = np.flatnonzero(returned)
        mask = self.slots[None, :] <= first[rows, None]
        out = np.zeros(size, dtype=bool)
        out[self.window_index[rows][mask]] = True
        return out


# ============================================================================ sensors
class Materials:
    """Material codes over the padded label grid (:data:`PLAIN`, :data:`GLASS`,
    :data:`TEXTURELESS`); only static voxels carry a code other than PLAIN."""

    def __init__(self, params: MaterialParams, grid: LabelGrid) -> None:
        self.params = params
        u = np.random.default_rng(params.seed).random(grid.flat.shape)
        static = grid.flat == STATIC
        codes = np.full(grid.flat.shape, PLAIN, dtype=np.int8)
        codes[static & (u < params.glass_fraction)] = GLASS
        tex = (u >= params.glass_fraction) & (
            u < params.glass_fraction + params.textureless_fraction
        )
        codes[static & tex] = TEXTURELESS
        self.flat = codes


class SpinningLidar:
    """16-channel spinning LiDAR (module doc, :class:`SpinningLidarParams`)."""

    def __init__(
        self,
        params: SpinningLidarParams,
        cell_size_m: float,
        window: LocalWindow,
        strides: np.ndarray,
    ) -> None:
        self.params = params
        self.cell_size_m = float(cell_size_m)
        self.directions = beam_directions(params.n_azimuth, params.elevations_deg)
        self.table = _RayTable(self.directions, params.max_range_m / cell_size_m, window, strides)
        self.size = window.size
        sigma = np.full(self.table.n, params.range_noise_m)
        self._l_hit, self._l_free = params.ism.log_odds(sigma, self.cell_size_m)
        self._reach = (window.half[0] + 1, window.half[1] + 1)
        self._cache: dict[tuple, tuple[np.ndarray, ...]] = {}

    @staticmethod
    def reach(params: SpinningLidarParams, cell_size_m: float) -> np.ndarray:
        """Largest voxel offset per axis a scan can touch."""
        dirs = beam_directions(params.n_azimuth, params.elevations_deg)
        return _RayTable.reach(dirs, params.max_range_m / cell_size_m)

    def _geometry(self, grid: LabelGrid, materials: Materials, cell: Sequence[int]) -> tuple:
        key = (tuple(cell), grid.nearby(cell, self._reach))
        hit = self._cache.get(key)
        if hit is None:
            first, lab, mat, t_first = self.table.first_stop(grid, materials.flat, cell)
            echo = ((lab == STATIC) & (mat != GLASS)) | (lab == DYNAMIC)
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.clear()
            hit = self._cache.setdefault(key, (first, echo, t_first * self.cell_size_m))
        return hit

    def visible(self, grid: LabelGrid, materials: Materials, cell: Sequence[int]) -> np.ndarray:
        """Window voxels a clean, noise-free scan from ``cell`` observes (bool (W,))."""
        first, echo, _ = self._geometry(grid, materials, cell)
        return self.table.visible(echo, first, self.size)

    def measure(
        self,
        grid: LabelGrid,
        materials: Materials,
        cell: Sequence[int],
        foggy: bool,
        rng: np.random.Generator,
    ) -> Evidence:
        """A scan from the centre of voxel ``cell``; ``foggy`` limits the range to
        ``weather_range_m``."""
        p = self.params
        first, echo, r_true = self._geometry(grid, materials, cell)
        noise = rng.standard_normal(self.table.n)
        uniform = rng.random(self.table.n)
        returned, measured, ranges, n_returns = lidar_returns(
            echo,
            r_true,
            noise,
            uniform,
            p.dropout_prob,
            foggy,
            p.weather_range_m,
            p.range_noise_m,
            self.cell_size_m,
        )
        delta, observed = self.table.evidence(
            returned, first, measured, self._l_hit, self._l_free, self.size
        )
        return Evidence(delta, observed, None, n_returns, ranges)


def camera_directions(params: StereoCameraParams, heading: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel ray unit vectors (shape (n_u n_v, 3)) of a pinhole camera looking along plan heading
    ``heading`` (an index of :data:`HEADINGS`), and each ray's cosine to the optical axis."""
    tu = math.tan(math.radians(params.hfov_deg) / 2.0)
    tv = math.tan(math.radians(params.vfov_deg) / 2.0)
    u = np.linspace(-tu, tu, params.n_u)
    v = np.linspace(-tv, tv, params.n_v)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    cam = np.stack([np.ones_like(uu), uu, vv], axis=-1).reshape(-1, 3)  # axis, left, up
    norm = np.linalg.norm(cam, axis=1)
    cam = cam / norm[:, None]
    hx, hy = HEADINGS[heading]
    world = np.stack(
        [hx * cam[:, 0] - hy * cam[:, 1], hy * cam[:, 0] + hx * cam[:, 1], cam[:, 2]], axis=1
    )
    return world, 1.0 / norm


class StereoCamera:
    """Forward stereo depth camera with semantics (module doc, :class:`StereoCameraParams`)."""

    def __init__(
        self,
        params: StereoCameraParams,
        cell_size_m: float,
        window: LocalWindow,
        strides: np.ndarray,
    ) -> None:
        self.params = params
        self.cell_size_m = float(cell_size_m)
        self.size = window.size
        self.tables, self.cos_axis = [], []
        for h in range(len(HEADINGS)):
            dirs, cos = camera_directions(params, h)
            self.tables.append(_RayTable(dirs, params.max_range_m / cell_size_m, window, strides))
            self.cos_axis.append(cos)
        conf = np.asarray(params.label_confusion, dtype=float)
        self._p_dyn_label = conf[:, 1]  # P(label dynamic | true static, true dynamic)
        # log-likelihood ratio dynamic vs static of each label
        self._llr = np.log(np.array([conf[1, 0] / conf[0, 0], conf[1, 1] / conf[0, 1]]))
        self._reach = (window.half[0] + 1, window.half[1] + 1)
        self._cache: dict[tuple, tuple[np.ndarray, ...]] = {}

    @staticmethod
    def reach(params: StereoCameraParams, cell_size_m: float) -> np.ndarray:
        """Largest voxel offset per axis a frame can touch (over the four headings)."""
        return np.max(
            [
                _RayTable.reach(camera_directions(params, h)[0], params.max_range_m / cell_size_m)
                for h in range(len(HEADINGS))
            ],
            axis=0,
        )

    def _geometry(
        self, grid: LabelGrid, materials: Materials, cell: Sequence[int], heading: int
    ) -> tuple:
        key = (tuple(cell), heading, grid.nearby(cell, self._reach))
        hit = self._cache.get(key)
        if hit is None:
            first, lab, mat, t_first = self.tables[heading].first_stop(grid, materials.flat, cell)
            target = (lab == STATIC) | (lab == DYNAMIC)
            depth = target & ~((lab == STATIC) & (mat == TEXTURELESS))
            z_true = np.where(depth, t_first * self.cell_size_m * self.cos_axis[heading], 0.0)
            sigma_z = self.params.depth_sigma_m(z_true)
            l_hit, l_free = self.params.ism.log_odds(
                sigma_z / self.cos_axis[heading], self.cell_size_m
            )
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.clear()
            hit = self._cache.setdefault(
                key, (first, depth, lab == DYNAMIC, z_true, sigma_z, l_hit, l_free)
            )
        return hit

    def visible(
        self, grid: LabelGrid, materials: Materials, cell: Sequence[int], heading: int
    ) -> np.ndarray:
        """Window voxels a clean, noise-free frame from ``cell`` observes (bool (W,))."""
        first, depth = self._geometry(grid, materials, cell, heading)[:2]
        return self.tables[heading].visible(depth, first, self.size)

    def measure(
        self,
        grid: LabelGrid,
        materials: Materials,
        cell: Sequence[int],
        heading: int,
        failed: bool,
        rng: np.random.Generator,
    ) -> Evidence:
        """A frame from voxel ``cell`` looking along ``heading``; ``failed`` (a scheduled glare)
        or a random frame failure gives no evidence."""
        p = self.params
        if failed or rng.random() < p.frame_failure_prob:
            return Evidence(
                np.zeros(self.size),
                np.zeros(self.size, dtype=bool),
                np.zeros(self.size),
                0,
                np.full(self.tables[heading].n, np.nan),
            )
        table = self.tables[heading]
        geometry = self._geometry(grid, materials, cell, heading)
        first, depth, dynamic, z_true, sigma_z, l_hit, l_free = geometry
        normal = rng.standard_normal(table.n)
        returned, measured, ranges, n_returns = camera_returns(
            depth, z_true, sigma_z, normal, self.cos_axis[heading], p.max_range_m, self.cell_size_m
        )
        delta, observed = table.evidence(returned, first, measured, l_hit, l_free, self.size)
        # semantics: each returned ray's label through the confusion matrix (the row's dynamic
        # column), its LLR at the voxel where the ray ended, averaged per voxel
        semantic = camera_semantics(
            returned,
            first,
            dynamic,
            rng.random(table.n),
            self._p_dyn_label,
            self._llr,
            table.window_index,
            delta,
        )
        return Evidence(delta, observed, semantic, n_returns, ranges)


class Gnss:
    """GNSS fixes: white noise plus a Gauss-Markov multipath bias (module doc, [5]_), with the
    scheduled drift and outages of :class:`nav.sensors.Degradations`.

    The bias follows ``b_k = phi b_(k-1) + sigma_b sqrt(1 - phi^2) w_k``, ``phi = exp(-dt/tau)``,
    started from its stationary distribution at :meth:`reset`.
    """

    def __init__(self, params: GnssParams, step_s: float) -> None:
        self.params = params
        self.phi = math.exp(-float(step_s) / params.bias_tau_s)
        self._sigma_b = np.array(params.bias_sigma_m)
        self._white = np.array(params.white_noise_m)
        self._bias = np.zeros(3)
        self._faults = GpsFaults()

    def reset(self, rng: np.random.Generator) -> None:
        """New bias from the stationary distribution; no drift, no outage."""
        self._bias = self._sigma_b * rng.standard_normal(3)
        self._faults.reset()

    @property
    def bias_m(self) -> np.ndarray:
        """The current multipath bias (truth, for diagnostics) [m]."""
        return self._bias.copy()

    def measure(
        self,
        position_m: np.ndarray,
        drift_m_per_step: Sequence[float] | None,
        outage: bool,
        rng: np.random.Generator,
    ) -> GpsFix:
        """A fix of the true ``position_m`` [m] (like :meth:`nav.sensors.Gps.measure`)."""
        p = self.params
        draws = rng.standard_normal(6)
        self._bias = self.phi * self._bias + self._sigma_b * math.sqrt(1 - self.phi**2) * draws[:3]
        lost = self._faults.step(drift_m_per_step, outage, rng, p.outage_rate, p.outage_steps)
        offset = self._faults.offset_m
        if lost:
            return GpsFix(np.full(3, np.nan), offset.copy())
        fix = np.asarray(position_m, dtype=float) + self._bias + offset + self._white * draws[3:]
        return GpsFix(fix, offset.copy())


class RealisticSuite:
    """The ``realistic`` sensors on the drone in one world (cf. :class:`nav.sensors.SensorSuite`).

    Parameters
    ----------
    occupancy : ndarray of bool, shape (nx, ny, nz)
    cell_size_m, step_s : float
        Voxel edge [m] and control period [s].
    config : RealisticSensorConfig
    """

    def __init__(
        self,
        occupancy: np.ndarray,
        cell_size_m: float,
        step_s: float,
        config: RealisticSensorConfig | None = None,
    ) -> None:
        self.config = config or RealisticSensorConfig()
        c = self.config
        reach = np.maximum(
            SpinningLidar.reach(c.lidar, cell_size_m), StereoCamera.reach(c.camera, cell_size_m)
        )
        self.window = LocalWindow(tuple(int(v) for v in reach))
        self.grid = LabelGrid(occupancy, [int(h) + 1 for h in reach])
        self.materials = Materials(c.materials, self.grid)
        self.cell_size_m = float(cell_size_m)
        self.lidar = SpinningLidar(c.lidar, cell_size_m, self.window, self.grid.strides)
        self.camera = StereoCamera(c.camera, cell_size_m, self.window, self.grid.strides)
        self.imu = Imu(c.imu, step_s)
        self.gps = Gnss(c.gps, step_s)

    def reset(
        self,
        position_m: np.ndarray | Sequence[float],
        gps_rng: np.random.Generator,
        imu_rng: np.random.Generator | None = None,
    ) -> None:
        """Reset the stateful sensors (IMU biases and dead reckoning, GNSS bias and drift),
        drawing the new GNSS bias from ``gps_rng`` and the IMU's from ``imu_rng`` (default
        ``gps_rng``)."""
        self.imu.reset(position_m, gps_rng if imu_rng is None else imu_rng)
        self.gps.reset(gps_rng)

    def set_dynamic(self, cells: Sequence[Sequence[int]]) -> None:
        """Place the dynamic obstacles (plan cells) in the label grid."""
        self.grid.set_dynamic(cells)

    def _active(self, name: str, t: int) -> bool:
        return Degradations.active(getattr(self.config.degradations, name), t)

    def camera_failed(self, t: int) -> bool:
        """Whether a camera failure (glare, occlusion) is scheduled at step ``t``."""
        return self._active("vision_occluded", t)

    def foggy(self, t: int) -> bool:
        """Whether the LiDAR's weather degradation is scheduled at step ``t``."""
        return self._active("lidar_weather", t)

    def imu_bias(self, t: int) -> tuple[float, float, float] | None:
        """The scheduled extra accelerometer bias at step ``t``, or ``None``."""
        d = self.config.degradations
        return d.imu_bias_m_s2 if self._active("imu_bias", t) else None

    def gps_drift(self, t: int) -> tuple[float, float, float] | None:
        """The scheduled GNSS drift velocity at step ``t``, or ``None``."""
        d = self.config.degradations
        return d.gps_drift_m_per_step if self._active("gps_drift", t) else None

    def gps_outage(self, t: int) -> bool:
        """Whether a GNSS outage is scheduled at step ``t``."""
        return self._active("gps_outage", t)
