"""Co-simulation scenarios: a TOML schema, its validation and the bundled scenarios.

A scenario file has top-level keys ``name``, ``description``, ``episodes``, ``seed``,
``max_steps`` and the tables ``[world]``, ``[sensors]`` (with ``[[sensors.degradation]]``
entries), ``[accelerator]``, ``[policy]``, ``[vehicle]`` and ``[link]``. Every table and
key is optional (defaults below); unknown keys are errors. The schema is the frozen
dataclasses of this module: each field's type, default, range or choices and doc live in one
place, and :func:`validate` walks them with :class:`memcosim.checks.Bounds`. A field passed on
to a configuration class names that class's field by dotted path (:func:`overriding`,
:func:`config_default`) and takes its default from it; a field that flies another value on
purpose says why (``because``).

Validation collects every problem, one line each with the field's path and what is allowed
(``world.sensing: must be one of 'dual', 'multi', 'single'; got 'tri'``), and raises
:class:`ScenarioError` holding the lines. Bundled scenarios (``static``, ``dynamic``,
``crossing``, ``gusty``, ``ideal``, ``degraded``, ``faults``, ``faults-naive``) live in
``cosim/scenarios/*.toml``;
:func:`load_scenario` takes a bundled name or a path.

Examples
--------
>>> scenario = load_scenario("dynamic")
>>> scenario.world.dynamic, scenario.accelerator.mode
('table7', 'memristive')
>>> try:
...     validate({"world": {"sensing": "tri"}, "episodes": 0})
... except ScenarioError as error:
...     for line in error.problems:
...         print(line)
episodes: must be in [1, 100000]; got 0
world.sensing: must be one of 'dual', 'multi', 'single'; got 'tri'
"""

from __future__ import annotations

import importlib
import inspect
import ipaddress
import re
import socket
import sys
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import MISSING, dataclass, field, fields, is_dataclass, replace
from fractions import Fraction
from importlib import resources
from pathlib import Path
from typing import Any

from accel.digital import DEFAULT_PLATFORM, PLATFORMS
from accel.peripherals import DAC_SCHEMES
from accel.repair import REPAIR_METHODS
from fmu.multirotor.reference import DEFAULTS as FMU_DEFAULTS
from fmu.multirotor.reference import G0
from memcosim.checks import Bounds, whole_ms
from nav.sensors import DEFAULT_GNSS, GNSS_RECEIVERS, SENSOR_PRESETS
from nav.world import (
    TABLE7_OBSTACLES,
    CrossingMovers,
    DynamicObstacle,
    crossing_field_error,
    mover_rate,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Largest tile side [pairs] accepted with line resistance: accel.irdrop's exact solve is
#: checked up to 128×128 pairs (0.26 s a tile) and grows as P·R³, about 2 s at 256×256.
IR_DROP_MAX_TILE = 256
#: The FMU's internal sub-step [s], which a co-simulation keeps (its default).
FMU_SUBSTEP_S = FMU_DEFAULTS["h_internal"]
#: Bundled scenario names (``cosim/scenarios/NAME.toml``).
BUNDLED = (
    "static",
    "dynamic",
    "crossing",
    "gusty",
    "ideal",
    "degraded",
    "faults",
    "faults-naive",
)


class ScenarioError(ValueError):
    """A scenario that does not validate; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("\n".join(problems))


def spec(
    default: Any,
    doc: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
    overrides: tuple[str, ...] = (),
    because: str = "",
) -> Any:
    """A schema field: default, doc, and what is allowed (:class:`memcosim.checks.Bounds`:
    a range [lo, hi], open ends on request, or choices; the kind is the field's type).

    ``overrides`` names, by dotted path, the configuration fields the value is passed to; a
    ``default`` different from theirs needs ``because`` (why the co-simulation flies another
    value). :func:`overriding` is the usual form, which takes the default from the field.
    """
    bounds = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices}
    meta = {"doc": doc, "bounds": bounds, "overrides": overrides, "because": because}
    return field(default=default, metadata=meta)


def config_default(path: str) -> Any:
    """The default of the configuration field at the dotted ``path``.

    ``path`` is a module, then members: a dataclass's field (its default, or its default
    factory's value), a keyword of a class's constructor (its default), a mapping's key, or
    an attribute; e.g. ``accel.crossbar.TileConfig.crossbar.read_sigma_c2c``,
    ``cosim.link.Link.retries``, ``fmu.multirotor.reference.DEFAULTS.k_pos``.

    >>> config_default("accel.crossbar.TileConfig.adc.adc_bits")
    8
    """
    parts = path.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            value: Any = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        break
    else:
        raise ValueError(f"{path}: no module of that name")
    for name in parts[cut:]:
        value = _member_default(value, name, path)
    return value


def _member_default(owner: Any, name: str, path: str) -> Any:
    if isinstance(owner, Mapping):
        if name in owner:
            return owner[name]
    elif isinstance(owner, type) and is_dataclass(owner):
        known = {f.name: f for f in fields(owner)}
        if name in known:
            f = known[name]
            if f.default is not MISSING:
                return f.default
            if f.default_factory is not MISSING:
                return f.default_factory()
            raise ValueError(f"{path}: field {name!r} of {owner.__name__} has no default")
    elif isinstance(owner, type):
        parameter = inspect.signature(owner).parameters.get(name)
        if parameter is not None and parameter.default is not inspect.Parameter.empty:
            return parameter.default
    elif hasattr(owner, name):
        return getattr(owner, name)
    raise ValueError(f"{path}: {name!r} is not a field of {owner!r}")


def overriding(path: str, doc: str, *, also: tuple[str, ...] = (), **bounds: Any) -> Any:
    """A schema field passed to the configuration field at the dotted ``path`` (and to those
    in ``also``), with that field's default: one definition of the default."""
    return spec(config_default(path), doc, overrides=(path, *also), **bounds)


def _scalar_kind(hint: Any) -> Any:
    """``T`` of an optional field ``T | None`` (unset by default: TOML has no null), else
    ``hint``."""
    if isinstance(hint, types.UnionType):
        (kind,) = (arg for arg in typing.get_args(hint) if arg is not type(None))
        return kind
    return hint


def _bounds(f: Any, kind: type) -> Bounds:
    """The :class:`Bounds` of schema field ``f`` of type ``kind``."""
    return Bounds(kind, **f.metadata["bounds"])


@dataclass(frozen=True)
class WorldSection:
    """``[world]``: the map, the moving obstacles and the sensing mode."""

    map: str = spec("default", "bundled height-map name or path to a map file")
    dynamic: str = spec(
        "none",
        "moving obstacles: none, Table 7's, or movers crossing the static optimum",
        choices=("none", "table7", "crossing"),
    )
    sensing: str = overriding(
        "nav.env.UAVGridEnv.sensing", "sensor set", choices=("single", "dual", "multi")
    )
    # The crossing movers (nav.world.CrossingMovers, read with dynamic = "crossing").
    crossing_count: int = overriding(
        "nav.world.CrossingMovers.count", "crossing movers [-]", lo=1, hi=32
    )
    crossing_phase: int = overriding(
        "nav.world.CrossingMovers.phase",
        "steps after the drone flying the static optimum passes that a mover is in its cell",
        lo=-100,
        hi=100,
    )
    crossing_seed: int = overriding(
        "nav.world.CrossingMovers.seed", "seeds the crossing movers' draw [-]", lo=0
    )
    # Default: one cell per decision at the default decision period (1 s) and cell (1 m),
    # Table 7's one cell per step (nav.world.DynamicObstacle's default rate); a test checks it.
    mover_speed_mps: float = spec(
        1.0,
        "speed of every moving obstacle (Table 7's and the crossing movers) [m/s]; a mover "
        "advances mover_speed_mps × vehicle.decision_period_s / vehicle.cell_size_m <= 1 "
        "cells per decision",
        lo=0,
        lo_open=True,
        hi=100,
    )

    def movers(self, rate: Fraction) -> CrossingMovers | None:
        """The :class:`nav.world.CrossingMovers` of ``dynamic = "crossing"`` at ``rate``
        cells per decision (:meth:`Scenario.mover_rate`), else ``None``."""
        if self.dynamic != "crossing":
            return None
        return CrossingMovers(
            count=self.crossing_count,
            rate=rate,
            phase=self.crossing_phase,
            seed=self.crossing_seed,
        )

    def table7(self, rate: Fraction) -> tuple[DynamicObstacle, ...]:
        """Table 7's movers (:data:`nav.world.TABLE7_OBSTACLES`) at ``rate`` cells per
        decision if ``dynamic = "table7"``, else none."""
        if self.dynamic != "table7":
            return ()
        return tuple(replace(ob, rate=rate) for ob in TABLE7_OBSTACLES)


@dataclass(frozen=True)
class Degradation:
    """``[[sensors.degradation]]``: one sensor degradation over a step range."""

    kind: str = spec(
        "vision_occlusion",
        "what degrades",
        choices=("vision_occlusion", "gps_drift", "imu_bias"),
    )
    start_step: int = spec(0, "first affected step", lo=0)
    end_step: int = spec(0, "last affected step (>= start_step)", lo=0)
    magnitude: float | None = spec(
        None,
        "GPS drift [m/step] or accelerometer bias [m/s²]; unset: nav.sensors.Degradations' "
        "default of the kind",
        lo=0,
    )


@dataclass(frozen=True)
class SensorsSection:
    """``[sensors]``: the sensor models, their noise levels (defaults: the paper's Table 1) and
    degradations. The four noise levels are the ``table1`` preset's; the ``realistic`` preset
    (:mod:`nav.sensors.realistic`) takes its parameters from its datasheet-sourced
    configuration and uses the same degradation windows."""

    preset: str = overriding(
        "nav.env.UAVGridEnv.sensor_preset",
        "sensor models: the paper's Table 1 noise, or datasheet-sourced LiDAR, camera and GNSS",
        choices=SENSOR_PRESETS,
    )
    gnss: str = spec(
        DEFAULT_GNSS,
        "GNSS receiver of the realistic preset: consumer (u-blox NEO-M8N, metre-level) or rtk "
        "(u-blox ZED-F9P RTK-fixed, centimetre-level); nav.sensors.gnss_params",
        choices=GNSS_RECEIVERS,
    )
    lidar_sigma: float = overriding(
        "nav.sensors.SensorConfig.lidar.range_noise_rel",
        "LiDAR relative range noise σ [-]",
        lo=0,
        hi=1,
    )
    vision_flip: float = overriding(
        "nav.sensors.SensorConfig.vision.flip_prob", "vision label flip rate [-]", lo=0, hi=1
    )
    imu_sigma: float = overriding(
        "nav.sensors.SensorConfig.imu.accel_noise_m_s2",
        "IMU noise σ: accelerometer [m/s²] and gyroscope [rad/s]",
        also=("nav.sensors.SensorConfig.imu.gyro_noise_rad_s",),
        lo=0,
    )
    gps_sigma: float = overriding(
        "nav.sensors.SensorConfig.gps.noise_m", "GPS position noise σ per axis [m]", lo=0
    )
    degradation: tuple[Degradation, ...] = spec((), "sensor degradations")
    # Sensing latency of each pipeline: the time a fresh measurement takes to exist, one frame
    # at the sensor's datasheet rate; the pipelines run in parallel, so a decision waits for
    # the slowest one it uses, then for the fusion.
    lidar_latency_s: float = spec(
        0.1, "LiDAR scan latency [s]: one revolution at 10 Hz (Velodyne VLP-16 default)", lo=0
    )
    vision_latency_s: float = spec(
        0.033, "camera frame latency [s]: one frame at 30 fps (Intel RealSense D435 depth)", lo=0
    )
    imu_latency_s: float = spec(
        0.001, "IMU sample latency [s]: one sample at 1 kHz (PX4's IMU rate)", lo=0
    )
    gps_latency_s: float = spec(
        0.1, "GPS fix latency [s]: one fix at 10 Hz (u-blox NEO-M8, concurrent GNSS)", lo=0
    )
    fusion_latency_s: float = spec(
        0.001, "pose and occupancy fusion on the companion [s] (assumption, not measured)", lo=0
    )

    def degradation_label(self) -> str:
        """The degradations in one line, ``""`` for none: each as ``KIND FIRST-LAST`` [steps,
        inclusive], with its magnitude where one is set (GPS drift [m/step], accelerometer
        bias [m/s²]), joined by ``"; "``.

        >>> occlusion = Degradation("vision_occlusion", 10, 40)
        >>> drift = Degradation("gps_drift", 20, 300, 0.05)
        >>> SensorsSection(degradation=(occlusion, drift)).degradation_label()
        'gps_drift 20-300 (0.05); vision_occlusion 10-40'
        """
        items = sorted(self.degradation, key=lambda d: (d.kind, d.start_step, d.end_step))
        return "; ".join(
            f"{d.kind} {d.start_step}-{d.end_step}"
            + ("" if d.magnitude is None else f" ({d.magnitude:g})")
            for d in items
        )


#: ``[sensors]`` fields that only the ``table1`` preset reads.
TABLE1_NOISE_FIELDS = ("lidar_sigma", "vision_flip", "imu_sigma", "gps_sigma")


@dataclass(frozen=True)
class AcceleratorSection:
    """``[accelerator]``: where the Q-network runs and with which non-idealities."""

    mode: str = spec("memristive", "inference hardware", choices=("memristive", "digital"))
    programming: str = overriding(
        "accel.crossbar.TileConfig.crossbar.programming",
        "how weights reach the devices",
        choices=("ideal", "write_verify"),
    )
    adc_bits: int = overriding(
        "accel.crossbar.TileConfig.adc.adc_bits", "ADC resolution [bits]", lo=1, hi=16
    )
    dac_bits: int = overriding(
        "accel.crossbar.TileConfig.dac.dac_bits", "DAC resolution [bits]", lo=1, hi=16
    )
    dac_scheme: str = overriding(
        "accel.crossbar.TileConfig.dac.dac_scheme",
        "one multi-bit read, or one read per input bit",
        choices=DAC_SCHEMES,
    )
    adc_range: str = overriding(
        "accel.crossbar.TileConfig.adc.adc_range",
        "ADC full scale: calibrated on observations, or the worst case of the weights",
        choices=("percentile", "worst_case"),
    )
    adc_calibration_steps: int = spec(
        1024,
        "observations of a seeded rollout that calibrate the ADC ranges (memristive) or the int8"
        " activation ranges (digital int8)",
        lo=1,
        hi=100_000,
    )
    read_noise: float = overriding(
        "accel.crossbar.TileConfig.crossbar.read_sigma_c2c",
        "relative read noise σ per read [-]",
        lo=0,
        hi=1,
    )
    d2d: float = overriding(
        "accel.crossbar.TileConfig.crossbar.g_sigma_d2d",
        "relative device-to-device spread [-]",
        also=tuple(
            f"accel.crossbar.TileConfig.crossbar.variation.{name}_d2d"
            for name in ("r_on", "r_off", "x0", "v_th", "mu_v")
        ),
        lo=0,
        hi=1,
    )
    c2c: float = overriding(
        "accel.crossbar.TileConfig.crossbar.variation.mu_v_c2c",
        "cycle-to-cycle spread of each write-verify pulse's drift µv [-]",
        lo=0,
        hi=1,
    )
    stuck_on_rate: float = overriding(
        "accel.crossbar.TileConfig.crossbar.stuck_on_rate",
        "fraction of devices stuck at Ron [-]",
        lo=0,
        hi=1,
    )
    stuck_off_rate: float = overriding(
        "accel.crossbar.TileConfig.crossbar.stuck_off_rate",
        "fraction of devices stuck at Roff [-]",
        lo=0,
        hi=1,
    )
    fault_aware: bool = overriding(
        "accel.crossbar.TileConfig.crossbar.fault_aware",
        "program each stuck device's partner to restore the pair (known faults)",
    )
    spare_cols: int = overriding(
        "accel.crossbar.TileConfig.crossbar.spare_cols",
        "spare differential pairs per tile, the worst columns moved onto them (needs fault_aware)",
        lo=0,
        hi=4096,
    )
    permute_hidden: bool = overriding(
        "accel.network.MemristiveMLP.permute_hidden",
        "permute the hidden units to move large weights off stuck devices (needs fault_aware)",
    )
    repair: str = spec(
        "none",
        "on-chip repair after programming (accel.repair; memristive mode only)",
        choices=REPAIR_METHODS,
    )
    repair_observations: int = spec(
        2048, "observations of a seeded rollout the repair fits (20 % held out)", lo=10, hi=100_000
    )
    repair_steps: int = overriding(
        "accel.repair.RepairConfig.steps", "Adam steps per repair round", lo=1, hi=100_000
    )
    repair_rounds: int = overriding(
        "accel.repair.RepairConfig.rounds", "repair rounds (fine-tune, re-program)", lo=1, hi=20
    )
    repair_lr: float = overriding(
        "accel.repair.RepairConfig.lr",
        "Adam learning rate of the repair [-]",
        lo=0,
        hi=1,
        lo_open=True,
    )
    r_line_ohm: float = overriding(
        "accel.crossbar.TileConfig.crossbar.r_line_ohm",
        "wire resistance per cell segment (IR drop) [ohm]",
        lo=0,
        hi=100,
    )
    ir_drop: str = overriding(
        "accel.crossbar.TileConfig.crossbar.ir_drop",
        "IR-drop solver when r_line_ohm > 0 (approx refuses first-order drops above 8 %)",
        choices=("exact", "approx"),
    )
    ir_compensation_passes: int = overriding(
        "accel.crossbar.TileConfig.crossbar.ir_compensation_passes",
        "passes of model-based IR-drop compensation after programming (0: none)",
        lo=0,
        hi=100,
    )
    weight_span: float = spec(
        1.0,
        "fraction of [G_min, G_max] a layer's largest weight is mapped onto (the rest is "
        "headroom for IR-drop compensation) [-]",
        lo=0,
        hi=1,
        lo_open=True,
    )
    tile_rows: int = overriding(
        "accel.crossbar.TileConfig.crossbar.rows", "crossbar tile rows", lo=2, hi=4096
    )
    tile_cols: int = overriding(
        "accel.crossbar.TileConfig.crossbar.cols", "crossbar tile columns", lo=2, hi=4096
    )
    digital_platform: str = spec(
        DEFAULT_PLATFORM,
        "digital platform compared with (accel.digital.PLATFORMS)",
        choices=tuple(sorted(PLATFORMS)),
    )


@dataclass(frozen=True)
class PolicySection:
    """``[policy]``: a bundled policy, or a checkpoint path instead."""

    name: str = spec("auto", "bundled policy name; 'auto' = the one trained for world.dynamic")
    checkpoint: str = spec("", "path to a checkpoint (.pt with its .json sidecar)")


@dataclass(frozen=True)
class VehicleSection:
    """``[vehicle]``: scale, timing, dynamic limits and position-controller gains.

    Two periods: the *decision period* (the agent decides once per period, one cell per
    decision) and the *setpoint stream period* (the companion re-sends its current setpoint
    this often, as PX4's offboard mode requires: the user guide "Offboard Mode" asks for more
    than 2 Hz, the rule (``offboardCheck.cpp``) is a setpoint younger than COM_OF_LOSS_T, 1 s
    by default, which the 0.5 s bound here keeps with margin; it is the lockstep period of the
    vehicle, and the resolution at which a decision's
    latency takes effect; the FMU's own position loop runs at its 1 ms internal rate). The
    decision period must be a whole number of stream periods.

    The speed limits and the cell size decide the shortest sensible decision period: a cell
    cannot be crossed faster than ``cell_size_m / v_max``, so a decision period below
    ``cell_size_m / min(v_max_xy_mps, v_max_z_mps)`` is refused (the default vehicle: 1 s).
    With the defaults a one-cell move flown for a whole decision period ends short of the
    cell's centre, by less than half a cell (``tests/cosim/test_scenario.py`` flies it in the
    FMU's reference model), more so vertically where the limits are lower; the decision
    latency shortens the time the new setpoint is flown, so the flown voxel can lag the
    commanded one. The world follows the flown voxel; the master counts
    every step whose tracking error exceeds half a cell.
    """

    cell_size_m: float = spec(1.0, "edge of one grid cell [m]", lo=0, lo_open=True, hi=100)
    decision_period_s: float = spec(
        1.0,
        "one decision step [s], a whole number of setpoint periods",
        lo=0.001,
        hi=60,
        overrides=("nav.env.UAVGridEnv.step_s",),
        because="the vehicle needs cell_size_m / v_max_z_mps = 1 s to fly a cell; the "
        "environment's own step is the training grid's",
    )
    setpoint_period_s: float = overriding(
        "cosim.vehicle.VehicleConfig.period_s",
        "setpoint stream period [s], whole ms, below 0.5 s (PX4's user guide: > 2 Hz)",
        lo=0.001,
        hi=0.5,
        hi_open=True,
    )
    v_max_xy_mps: float = overriding(
        "cosim.vehicle.VehicleConfig.v_max_xy_mps",
        "horizontal speed limit [m/s]",
        lo=0,
        lo_open=True,
        hi=50,
    )
    v_max_z_mps: float = overriding(
        "cosim.vehicle.VehicleConfig.v_max_z_mps",
        "vertical speed limit [m/s]",
        lo=0,
        lo_open=True,
        hi=50,
    )
    a_max_xy_mps2: float = overriding(
        "cosim.vehicle.VehicleConfig.a_max_xy_mps2",
        "horizontal acceleration limit [m/s²]",
        lo=0,
        lo_open=True,
        hi=50,
    )
    a_max_z_mps2: float = overriding(
        "cosim.vehicle.VehicleConfig.a_max_z_mps2",
        "vertical acceleration limit [m/s²]",
        lo=0,
        lo_open=True,
        hi=G0,
        hi_open=True,
    )
    yaw_rate_max_rps: float = overriding(
        "cosim.vehicle.VehicleConfig.yaw_rate_max_rps",
        "yaw-rate limit [rad/s]",
        lo=0,
        lo_open=True,
        hi=20,
    )
    k_pos: float = spec(
        2.0,
        "position-loop gain [1/s]",
        lo=0,
        lo_open=True,
        hi=100,
        overrides=("fmu.multirotor.reference.DEFAULTS.k_pos",),
        because="the FMU's critically damped 1 s⁻¹ (with k_vel 4 s⁻¹) ends a one-cell move "
        "nearly half a cell short after one decision period, where the flown voxel starts to "
        "lag the commanded one",
    )
    k_vel: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.k_vel",
        "velocity-loop gain [1/s]",
        lo=0,
        lo_open=True,
        hi=1000,
    )
    failsafe_timeout_s: float = overriding(
        "cosim.vehicle.VehicleConfig.failsafe_timeout_s",
        "hold position after this long without a setpoint [s]",
        lo=0,
        lo_open=True,
    )
    # Disturbances (the FMU's parameters, fmu/multirotor/readme.md "Disturbances"), NED: the
    # air's velocity, not where the wind blows from. Speeds up to 50 m/s (hurricane force,
    # Beaufort 12, is 32.7 m/s and above).
    wind_north_mps: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.wind_n",
        "steady wind, north component [m/s]",
        lo=-50,
        hi=50,
    )
    wind_east_mps: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.wind_e",
        "steady wind, east component [m/s]",
        lo=-50,
        hi=50,
    )
    wind_down_mps: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.wind_d",
        "steady wind, down component [m/s]",
        lo=-50,
        hi=50,
    )
    gust_north_mps: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.gust_n",
        "1-cosine gust amplitude, north [m/s]",
        lo=-50,
        hi=50,
    )
    gust_east_mps: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.gust_e",
        "1-cosine gust amplitude, east [m/s]",
        lo=-50,
        hi=50,
    )
    gust_down_mps: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.gust_d",
        "1-cosine gust amplitude, down [m/s]",
        lo=-50,
        hi=50,
    )
    gust_start_s: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.gust_start", "time the first gust starts [s]", lo=0
    )
    gust_length_s: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.gust_length",
        "gust gradient time: peak after it, over after twice it [s]",
        lo=0,
        lo_open=True,
    )
    gust_repeat_s: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.gust_repeat",
        "gust period [s]; 0 = one gust, else >= 2 gust_length_s",
        lo=0,
    )
    drag_coeff_per_s: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.drag_coeff",
        "horizontal linear rotor drag per unit mass, on the airspeed [1/s]",
        lo=0,
        hi=1000,
    )
    drag_coeff_z_per_s: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.drag_coeff_z",
        "vertical linear rotor drag per unit mass, on the airspeed [1/s]",
        lo=0,
        hi=1000,
    )
    thrust_loss: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.thrust_loss",
        "fraction of the commanded thrust a motor fault loses [-]",
        lo=0,
        hi=1,
        hi_open=True,
    )
    thrust_loss_start_s: float = overriding(
        "fmu.multirotor.reference.DEFAULTS.thrust_loss_start",
        "time the thrust loss starts [s]",
        lo=0,
    )

    def disturbance_parameters(self) -> dict[str, float]:
        """The FMU parameters of the disturbances, by the FMU's names."""
        return {
            "wind_n": self.wind_north_mps,
            "wind_e": self.wind_east_mps,
            "wind_d": self.wind_down_mps,
            "gust_n": self.gust_north_mps,
            "gust_e": self.gust_east_mps,
            "gust_d": self.gust_down_mps,
            "gust_start": self.gust_start_s,
            "gust_length": self.gust_length_s,
            "gust_repeat": self.gust_repeat_s,
            "drag_coeff": self.drag_coeff_per_s,
            "drag_coeff_z": self.drag_coeff_z_per_s,
            "thrust_loss": self.thrust_loss,
            "thrust_loss_start": self.thrust_loss_start_s,
        }


@dataclass(frozen=True)
class LinkSection:
    """``[link]``: the MAVLink link between companion and vehicle."""

    vehicle: str = spec("process", "vehicle placement", choices=("process", "in_process"))
    address: str = spec("127.0.0.1", "vehicle address (loopback unless asked otherwise)")
    key_file: str = spec("", "signing key file (64 hex chars, mode 0600); '' = a fresh key")
    loss: float = overriding(
        "cosim.link.Link.loss", "injected datagram loss probability [-]", lo=0, hi=1, hi_open=True
    )
    latency_s: float = overriding(
        "cosim.link.Link.latency_s", "injected one-way latency [s]", lo=0, hi=1
    )
    timeout_s: float = spec(
        0.5,
        "telemetry wait before a resend [s]",
        lo=0,
        lo_open=True,
        overrides=("cosim.link.Link.timeout_s",),
        because="a resend draws the injected loss again, so a reply slower than the wait on a "
        "loaded host would change a seeded run; 0.5 s keeps it rare",
    )
    # A signed SET_POSITION_TARGET_LOCAL_NED is 78 bytes (10 header + 53 payload + 2 CRC + 13
    # signature); over the companion UART at PX4's TELEM2 rate of 921600 baud, 8N1 (PX4 user
    # guide, "Companion Computer Setup"): 78 × 10 bit / 921600 bit/s = 0.85 ms.
    setpoint_latency_s: float = spec(
        0.00085, "modelled one-way setpoint latency charged in simulated time [s]", lo=0, hi=60
    )
    retries: int = overriding(
        "cosim.link.Link.retries", "resends before a step fails", lo=0, hi=100
    )


@dataclass(frozen=True)
class Scenario:
    """A whole co-simulation scenario."""

    name: str = spec("unnamed", "scenario name")
    description: str = spec("", "one line on what it shows")
    episodes: int = spec(1, "episodes to fly", lo=1, hi=100_000)
    seed: int = spec(0, "master seed", lo=0)
    max_steps: int = overriding(
        "nav.env.UAVGridEnv.max_episode_steps",
        "steps before an episode is truncated",
        lo=1,
        hi=100_000,
    )
    world: WorldSection = field(default_factory=WorldSection)
    sensors: SensorsSection = field(default_factory=SensorsSection)
    accelerator: AcceleratorSection = field(default_factory=AcceleratorSection)
    policy: PolicySection = field(default_factory=PolicySection)
    vehicle: VehicleSection = field(default_factory=VehicleSection)
    link: LinkSection = field(default_factory=LinkSection)

    def mover_rate(self) -> Fraction:
        """The moving obstacles' rate [cells/decision]: ``world.mover_speed_mps`` ×
        ``vehicle.decision_period_s`` / ``vehicle.cell_size_m``, exact
        (:func:`nav.world.mover_rate`; the rounding rule is :mod:`nav.world`'s: by decision
        ``t`` a mover has made floor(t·rate) moves).

        >>> Scenario().mover_rate()
        Fraction(1, 1)
        """
        v = self.vehicle
        return mover_rate(self.world.mover_speed_mps, v.decision_period_s, v.cell_size_m)


def _build(cls: type, data: Any, path: str, problems: list[str]) -> Any:
    """Instantiate the schema dataclass ``cls`` from ``data``, appending problems."""
    where = path or "scenario"
    if not isinstance(data, dict):
        problems.append(f"{where}: must be a table; got {data!r}")
        return cls()
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    for key in sorted(set(data) - set(known), key=str):
        prefix = f"{path}." if path else ""
        shown = key if re.fullmatch(r"\w+", str(key)) else repr(key)  # odd keys as their repr
        problems.append(f"{prefix}{shown}: unknown key (allowed: {', '.join(sorted(known))})")
    values: dict[str, Any] = {}
    for name, f in known.items():
        if name not in data:
            continue
        sub_path = f"{path}.{name}" if path else name
        kind, value = _scalar_kind(hints[name]), data[name]
        if isinstance(kind, type) and hasattr(kind, "__dataclass_fields__"):
            values[name] = _build(kind, value, sub_path, problems)
        elif typing.get_origin(kind) is tuple:
            item_cls = typing.get_args(kind)[0]
            if not isinstance(value, list):
                problems.append(f"{sub_path}: must be an array of tables; got {value!r}")
                continue
            values[name] = tuple(
                _build(item_cls, item, f"{sub_path}[{k}]", problems) for k, item in enumerate(value)
            )
        else:
            found = _bounds(f, kind).problem(sub_path, value)
            if found is not None:
                problems.append(found)
            else:
                values[name] = float(value) if kind is float else value
    return cls(**values)


def _cross_checks(scenario: Scenario) -> list[str]:
    problems = []
    for k, item in enumerate(scenario.sensors.degradation):
        if item.end_step < item.start_step:
            problems.append(
                f"sensors.degradation[{k}].end_step: must be >= start_step ({item.start_step}); "
                f"got {item.end_step}"
            )
    sensors = scenario.sensors
    if sensors.preset != "realistic" and sensors.gnss != DEFAULT_GNSS:
        problems.append(
            f"sensors.gnss: a receiver of preset 'realistic' only; got {sensors.gnss!r} with "
            f"sensors.preset = {sensors.preset!r}"
        )
    if sensors.preset != "table1":
        for name in TABLE1_NOISE_FIELDS:
            if getattr(sensors, name) != getattr(SensorsSection, name):
                problems.append(
                    f"sensors.{name}: a noise level of preset 'table1' only; got it with "
                    f"sensors.preset = {sensors.preset!r}"
                )
    policy = scenario.policy
    if policy.checkpoint and policy.name != "auto":
        problems.append("policy.name: give a name or a checkpoint, not both")
    if not policy.name and not policy.checkpoint:
        problems.append("policy.name: must not be empty (or give policy.checkpoint)")
    acc = scenario.accelerator
    if acc.stuck_on_rate + acc.stuck_off_rate > 1:
        problems.append("accelerator.stuck_on_rate: stuck_on_rate + stuck_off_rate must be <= 1")
    for name in ("spare_cols", "permute_hidden"):
        if getattr(acc, name) and not acc.fault_aware:
            problems.append(f"accelerator.{name}: needs accelerator.fault_aware = true")
    if acc.r_line_ohm > 0 and max(acc.tile_rows, acc.tile_cols) > IR_DROP_MAX_TILE:
        problems.append(
            f"accelerator.tile_rows: with r_line_ohm > 0 tiles must be at most "
            f"{IR_DROP_MAX_TILE}×{IR_DROP_MAX_TILE} (the range the IR-drop solve is validated "
            f"and timed on); got {acc.tile_rows}×{acc.tile_cols}"
        )
    vehicle = scenario.vehicle
    period_ms = whole_ms(vehicle.decision_period_s)
    stream_ms = whole_ms(vehicle.setpoint_period_s)
    if period_ms is None:
        problems.append(
            f"vehicle.decision_period_s: must be a whole number of ms (time_boot_ms identifies "
            f"steps); got {vehicle.decision_period_s}"
        )
    elif scenario.max_steps * period_ms >= 2**32:
        problems.append(
            "max_steps: max_steps × vehicle.decision_period_s must stay below 2³² ms (MAVLink's "
            f"32-bit time_boot_ms); got {scenario.max_steps} × {period_ms} ms"
        )
    if stream_ms is None:
        problems.append(
            f"vehicle.setpoint_period_s: must be a whole number of ms; got "
            f"{vehicle.setpoint_period_s}"
        )
    elif period_ms is not None and period_ms % stream_ms:
        problems.append(
            f"vehicle.decision_period_s: must be a whole number of setpoint periods "
            f"({stream_ms} ms); got {period_ms} ms"
        )
    if vehicle.gust_repeat_s and vehicle.gust_repeat_s < 2 * vehicle.gust_length_s:
        problems.append(
            f"vehicle.gust_repeat_s: must be 0 (one gust) or >= 2 × gust_length_s "
            f"({2 * vehicle.gust_length_s:g} s); got {vehicle.gust_repeat_s:g}"
        )
    drag = max(vehicle.drag_coeff_per_s, vehicle.drag_coeff_z_per_s)
    if (vehicle.k_vel + drag) * FMU_SUBSTEP_S > 1.0:
        problems.append(
            f"vehicle.drag_coeff_per_s: k_vel + max(drag_coeff_per_s, drag_coeff_z_per_s) must "
            f"be <= {1 / FMU_SUBSTEP_S:g} 1/s (the FMU's {FMU_SUBSTEP_S * 1e3:g} ms sub-step, "
            f"fmu/multirotor/readme.md); got {vehicle.k_vel + drag:g}"
        )
    shortest = vehicle.cell_size_m / min(vehicle.v_max_xy_mps, vehicle.v_max_z_mps)
    if vehicle.decision_period_s < shortest - 1e-12:
        problems.append(
            f"vehicle.decision_period_s: must be >= cell_size_m / min(v_max_xy_mps, v_max_z_mps) "
            f"= {shortest:g} s (the vehicle cannot cross a cell faster); got "
            f"{vehicle.decision_period_s:g}"
        )
    name = scenario.name
    if not name or name in (".", "..") or any(c in name for c in "/\\\0"):
        problems.append(
            f"name: must be a plain file name (it names the output folder runs/<name>-<time>: "
            f"no '/', '\\', '.' or '..'); got {name!r}"
        )
    map_problems = _map_problems(scenario.world.map)
    problems.extend(map_problems)
    rate = scenario.mover_rate()
    if scenario.world.dynamic != "none" and rate > 1:
        fastest = vehicle.cell_size_m / vehicle.decision_period_s
        problems.append(
            f"world.mover_speed_mps: must be <= vehicle.cell_size_m / "
            f"vehicle.decision_period_s = {fastest:g} m/s (at most one cell per decision); got "
            f"{scenario.world.mover_speed_mps:g}"
        )
    movers = scenario.world.movers(rate) if rate <= 1 else None
    if movers is not None and not map_problems:
        from nav.world import World

        world_map = scenario.world.map
        try:
            movers.draw(World(None if world_map == "default" else world_map))
        except ValueError as exc:
            problems.append(crossing_field_error(exc))
    address = scenario.link.address
    try:
        ipaddress.IPv4Address(address)
    except ValueError:
        problems.append(f"link.address: must be an IPv4 address; got {address!r}")
    else:
        if scenario.link.vehicle != "in_process":
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                try:
                    sock.bind((address, 0))
                except OSError as exc:
                    problems.append(
                        f"link.address: the vehicle cannot listen on {address} "
                        f"({exc.strerror}); use an address of this host, e.g. 127.0.0.1"
                    )
    return problems


def _map_problems(map_name: str) -> list[str]:
    """The map named by ``world.map``, loaded once to check it (one line if unusable)."""
    from nav.mapfile import load_map

    try:
        load_map(None if map_name == "default" else map_name)
    except UnicodeDecodeError as exc:
        return [
            f"world.map: {map_name!r} is not a text height map (byte 0x{exc.object[exc.start]:02x} "
            f"at offset {exc.start} is not UTF-8)"
        ]
    except ValueError as exc:
        return [f"world.map: {str(exc).removeprefix('map: ')}"]
    return []


def validate(data: dict[str, Any]) -> Scenario:
    """Check a parsed scenario table against the schema and return the :class:`Scenario`.

    Raises
    ------
    ScenarioError
        With one line per problem (field path, what is allowed, what was given).
    """
    problems: list[str] = []
    scenario = _build(Scenario, data, "", problems)
    if not problems:
        problems.extend(_cross_checks(scenario))
    if problems:
        raise ScenarioError(problems)
    return scenario


def parse(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML ``text``; TOML syntax errors become ScenarioError."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([f"{source}: not valid TOML: {exc}"]) from None
    return validate(data)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A bundled scenario by name (see :data:`BUNDLED`) or a scenario file by path."""
    name = str(name_or_path)
    if name in BUNDLED:
        text = resources.files("cosim.scenarios").joinpath(f"{name}.toml").read_text("utf-8")
        return parse(text, f"bundled scenario {name!r}")
    path = Path(name)
    if not path.is_file():
        raise ScenarioError(
            [f"scenario: {name!r} is neither a bundled name ({', '.join(BUNDLED)}) nor a file"]
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([f"scenario: cannot read {name!r}: {exc}"]) from None
    try:
        empty = not tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        empty = False  # parse() reports it
    if empty:
        raise ScenarioError(
            [f"scenario: {name!r} sets nothing (it would run every default); give at least name"]
        )
    return parse(text, name)


def schema_fields(cls: type = Scenario, prefix: str = "") -> Iterator[tuple[str, Any, Any]]:
    """Every scalar field of the schema as (dotted key, type, ``dataclasses.Field``); an array
    of tables' fields as ``key[].field``."""
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        key, kind = f"{prefix}{f.name}", _scalar_kind(hints[f.name])
        if isinstance(kind, type) and is_dataclass(kind):
            yield from schema_fields(kind, f"{key}.")
        elif typing.get_origin(kind) is tuple:
            yield from schema_fields(typing.get_args(kind)[0], f"{key}[].")
        else:
            yield key, kind, f


def schema_table(cls: type = Scenario) -> list[tuple[str, str, str, str]]:
    """Rows (key, default, allowed, doc) documenting the schema, for the README and tests."""
    rows = []
    for key, kind, f in schema_fields(cls):
        bounds = _bounds(f, kind)
        if bounds.choices:
            allowed = " / ".join(bounds.choices)
        elif bounds.lo is not None or bounds.hi is not None:
            allowed = bounds.describe()
        else:
            allowed = kind.__name__
        default = f.default if f.default is not MISSING else ""
        rows.append((key, repr(default), allowed, f.metadata.get("doc", "")))
    return rows
