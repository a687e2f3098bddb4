"""The gymnasium environment: a drone in the 3-D grid world, sensing through LiDAR, vision, IMU
and GPS with three-level fusion. Registered on ``import nav`` as ``nav/UAVGrid-v0`` (static map)
and ``nav/UAVGridDynamic-v0`` (with the paper's four dynamic obstacles).

Rewards are pluggable: any callable following :class:`RewardFunction`
(``reward(prev, action, state, events) -> float``, with an optional ``reset(world, state, rng)``);
:class:`DefaultReward` is a simple documented default, and the designs of ``nav.rewards`` can be
named.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from nav import DEFAULT_MAX_EPISODE_STEPS
from nav.fusion import (
    FUSION_METHODS,
    ErrorStateEkf,
    EvidenceFusion,
    OccupancyFusion,
    OccupancyParams,
    PoseFusion,
    inverse_variance_weight_list,
)
from nav.kernels import label_flags, pose_block
from nav.mapfile import HeightMap
from nav.sensors import (
    DEFAULT_SENSOR_PRESET,
    DYNAMIC,
    FREE,
    HEADINGS,
    OUTSIDE,
    SENSOR_PRESETS,
    Degradations,
    RealisticSensorConfig,
    RealisticSuite,
    SensorConfig,
    SensorSuite,
)
from nav.world import (
    ACTION_DELTAS,
    DEFAULT_STEP_S,
    TABLE7_OBSTACLES,
    Action,
    CrossingMovers,
    DynamicObstacle,
    StepEvents,
    World,
    WorldState,
)

#: Sensing modes: ``truth`` (no sensors: the true local map, for baselines and benchmarks),
#: ``single`` (LiDAR only), ``dual`` (LiDAR + vision), ``multi`` (LiDAR, vision, IMU, GPS with
#: three-level fusion).
SENSING_MODES = ("truth", "single", "dual", "multi")
#: Modalities of the decision-level fusion, in the order of :meth:`UAVGridEnv.modality_states`.
MODALITIES = ("lidar", "vision", "imu_gps")


# ============================================================================ rewards
@runtime_checkable
class RewardFunction(Protocol):
    """A reward: ``reward(prev, action, state, events) -> float``, called once per step after the
    world moved.

    Parameters of the call
        ``prev`` and ``state`` (:class:`~nav.world.WorldState`): the true state before and after
        the step (``t``, drone voxel ``pos``, dynamic obstacles' cells ``dynamic``); ``action``
        (int, an :class:`~nav.world.Action`); ``events`` (:class:`~nav.world.StepEvents`:
        ``collision_static``, ``collision_dynamic``, ``swap``, ``boundary``, ``goal`` and the
        property ``collision``).

    ``reset(world, state, rng)``
        Called by the environment on every ``reset()`` before the first step, with the
        :class:`~nav.world.World` (static ``occupancy[x, y, z]``, ``start``, ``goal``,
        ``flight_level``, ``dynamic_positions(t)``), the initial state and the environment's
        ``np_random`` (for any randomness of the reward). Plain functions without ``reset`` are
        accepted too.

    The designs of :data:`nav.rewards.REWARDS` follow this protocol and can be given to the
    environment by name.
    """

    def __call__(
        self, prev: WorldState, action: int, state: WorldState, events: StepEvents
    ) -> float: ...


class DefaultReward:
    """A simple dense reward (assumption: a placeholder scale; ``nav.rewards`` has the paper's).

    ``r = step + altitude * |z - flight_level| (+ goal) (+ collision) (+ boundary)``, each
    bracketed term when its event occurs.

    Parameters
    ----------
    goal : float
        On reaching the goal.
    collision : float
        On any collision (static, dynamic, swap).
    boundary : float
        On an action that would leave the airspace.
    step : float
        Every step (favours short paths).
    altitude : float
        Per level away from the flight level, every step (height's safety and energy cost).
    """

    def __init__(
        self,
        goal: float = 1.0,
        collision: float = -1.0,
        boundary: float = -0.1,
        step: float = -0.01,
        altitude: float = -0.01,
    ) -> None:
        self.goal, self.collision, self.boundary = goal, collision, boundary
        self.step, self.altitude = step, altitude
        self.flight_level: int | None = None

    def reset(self, world: World, state: WorldState, rng: np.random.Generator) -> None:
        """Take the flight level of ``world``."""
        self.flight_level = world.flight_level

    def __call__(
        self, prev: WorldState, action: int, state: WorldState, events: StepEvents
    ) -> float:
        """The reward of one step."""
        if self.flight_level is None:
            raise RuntimeError("DefaultReward: call reset(world, state, rng) before the first step")
        r = self.step + self.altitude * abs(state.pos[2] - self.flight_level)
        if events.goal:
            r += self.goal
        if events.collision:
            r += self.collision
        if events.boundary:
            r += self.boundary
        return float(r)


def _make_reward(reward: RewardFunction | str | None) -> RewardFunction:
    if reward is None:
        return DefaultReward()
    if isinstance(reward, str):
        from nav.rewards import make_reward  # the rewards issue's designs, by name

        try:
            return make_reward(reward)
        except ValueError as exc:
            raise ValueError(f"reward: {exc}") from None
    if not callable(reward):
        raise ValueError(
            f"reward: must be a name or callable (a RewardFunction), got {type(reward).__name__}"
        )
    return reward


# ============================================================================ observation layout
@dataclass(frozen=True)
class ObservationField:
    """One block of the observation vector: ``obs[start:stop]``."""

    name: str
    start: int
    stop: int
    low: float
    high: float
    unit: str
    frame: str

    @property
    def slice(self) -> slice:
        """``slice(start, stop)``."""
        return slice(self.start, self.stop)


def observation_layout(patch_half: Sequence[int] = (4, 4, 1)) -> tuple[ObservationField, ...]:
    """The observation's blocks for a patch of half-size ``(rx, ry, rz)`` (see the env's table)."""
    rx, ry, rz = patch_half
    n_patch = (2 * rx + 1) * (2 * ry + 1) * (2 * rz + 1)
    n_flags = (2 * rx + 1) * (2 * ry + 1)
    local = "drone-centred"
    blocks = [
        ("occupancy", n_patch, 0.0, 1.0, "probability", local),
        ("dynamic_flags", n_flags, 0.0, 1.0, "flag", local),
        ("position", 3, 0.0, 1.0, "grid fraction", "world"),
        ("goal_vector", 3, -1.0, 1.0, "grid fraction", "world"),
        ("height", 1, -1.0, 1.0, "grid fraction", "world"),
    ]
    out, start = [], 0
    for name, n, lo, hi, unit, frame in blocks:
        out.append(ObservationField(name, start, start + n, lo, hi, unit, frame))
        start += n
    return tuple(out)


# ============================================================================ environment
@dataclass
class _Sensing:
    """Per-episode sensing state (what the agent believes)."""

    cell: tuple[int, int, int] = (0, 0, 0)  # estimated voxel
    position_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # estimated position
    frame: Any = None  # last vision frame
    occluded: bool = False


@dataclass(frozen=True)
class Table1Sensing:
    """The ``table1`` preset's sensors, map fusion and pose fusion (one object per role)."""

    suite: SensorSuite
    occupancy: OccupancyFusion
    pose_fusion: PoseFusion


@dataclass(frozen=True)
class RealisticSensing:
    """The ``realistic`` preset's sensors, evidence fusion and pose filter."""

    suite: RealisticSuite
    occupancy: EvidenceFusion
    pose_fusion: ErrorStateEkf


class UAVGridEnv(gym.Env[np.ndarray, np.int64]):
    """A UAV navigating a 3-D voxel grid from start to goal, perceiving it through noisy sensors.

    ## Description
    The paper's navigation problem (MF-MRL, "Problem Formulation"): a drone in a 32 x 32 x H
    voxel world (``nav.world``) flies from (0, 31) to (31, 0) at the flight level, among static
    obstacles of several heights and, in ``nav/UAVGridDynamic-v0``, the four dynamic obstacles
    of the paper's Table 7. It does not see the map: its observation is built from its sensors
    (``nav.sensors``) through data-level fusion (``nav.fusion``): a fused local occupancy patch,
    dynamic-obstacle flags from vision, and its pose as estimated from GPS and IMU. For
    decision-level fusion, the confidence weights are in ``info["decision_weights"]`` and the
    per-modality states come from :meth:`modality_states` (or ``info`` with
    ``modality_states=True``).

    In a co-simulation the body is a flown vehicle: :meth:`step_flown` takes the commanded
    action and the flown position, and the world, GPS and IMU follow the flown state instead
    of the commanded move (:meth:`step` is the grid's own one-voxel move).

    ## Action Space
    ``Discrete(6)``, one voxel per step in the world frame (x east, y north, z up):

    | Num | Action   | Displacement |
    |-----|----------|--------------|
    | 0   | forward  | +y           |
    | 1   | backward | -y           |
    | 2   | left     | -x           |
    | 3   | right    | +x           |
    | 4   | ascend   | +z           |
    | 5   | descend  | -z           |

    ## Observation Space
    ``Box(low, high, (331,), float32)`` for the default patch half-size (4, 4, 1) (a 9 x 9 plan
    window at the drone's level +- 1). Patch voxels are ordered ``((dx + 4) * 9 + (dy + 4)) * 3
    + (dz + 1)``, flags ``(dx + 4) * 9 + (dy + 4)``, offsets relative to the drone's estimated
    voxel; "n" is the grid size along each axis.

    | Num     | Observation                         | Min | Max | Unit          | Frame         |
    |---------|-------------------------------------|-----|-----|---------------|---------------|
    | 0-242   | occupancy: fused P(occupied)        | 0   | 1   | probability   | drone-centred |
    | 243-323 | dynamic_flags: vision saw dynamic   | 0   | 1   | flag          | drone-centred |
    | 324-326 | position: (x, y, z) / (n - 1)       | 0   | 1   | grid fraction | world         |
    | 327-329 | goal_vector: (goal - pos) / (n - 1) | -1  | 1   | grid fraction | world         |
    | 330     | height: (z - z_f) / (nz - 1)        | -1  | 1   | grid fraction | world         |

    "drone-centred": world-aligned axes, origin at the drone's estimated voxel; voxels outside
    the grid read 1 (the airspace boundary is a wall); position is the estimated voxel; z_f is
    the flight level.

    With ``sensing="single"`` the flags are 0 (LiDAR has no semantics); with ``"truth"`` the
    patch and flags are the ground truth and the pose is exact; ``single`` and ``dual`` use the
    true pose (they have no pose sensors); ``multi`` the fused GPS/IMU estimate.

    ## Rewards
    Given by the ``reward`` argument: a :class:`RewardFunction` or the name of a design of
    ``nav.rewards``. The default (:class:`DefaultReward`): +1 at the goal, -1 on a collision,
    -0.1 on a boundary violation, -0.01 per step and -0.01 per level away from the flight level
    per step.

    ## Starting State
    The drone at the map's start voxel ((0, 31, 2) on the default map), dynamic obstacles at
    their initial cells, sensors reset (no bias, no drift), an empty occupancy map updated by
    one scan from the start. The world is deterministic; the seed drives the sensor noise.

    ## Episode End
    Terminated on reaching the goal voxel or on a collision (static, dynamic or swap), and on a
    boundary violation if ``terminate_on_boundary`` (otherwise the drone stays in place).
    Truncated when ``max_episode_steps`` steps have passed without termination.

    ## Information
    ``reset()`` and ``step()`` return a dict with the keys of :data:`INFO_KEYS`:

    | Key               | Type                 | Content                                         |
    |-------------------|----------------------|-------------------------------------------------|
    | t                 | int                  | steps since reset                               |
    | pose              | tuple (x, y, z)      | true voxel of the drone                         |
    | pose_estimate_m   | ndarray (3,)         | estimated position [m], voxel i at (i + 0.5) c  |
    | events            | dict[str, bool]      | the step's StepEvents flags, plus collision     |
    | collision         | bool                 | any collision this step                         |
    | fusion_weights    | dict[str, float]     | data-level weights: lidar, vision, gps, imu     |
    | decision_weights  | ndarray (3,)         | decision-level weights of lidar, vision, imu_gps|
    | dynamic_obstacles | ndarray (M, 2)       | plan cells of the dynamic obstacles             |
    | vision_occluded   | bool                 | vision was occluded this step                   |

    With ``modality_states=True`` the dict also holds ``modality_states``, float32
    (3, obs_dim): the per-modality states s^(i) of :meth:`modality_states` (rows in
    :data:`MODALITIES` order), for decision-level fusion; it is left out by default because
    copying it every step costs about a tenth of a step.

    The IoU of the observation's occupancy patch against the truth is available from
    :meth:`observation_iou` (it is not computed every step).

    ## Arguments
    ```python
    import gymnasium as gym
    import nav  # registers the ids
    env = gym.make("nav/UAVGridDynamic-v0", sensing="multi", render_mode="ansi")
    ```
    - ``render_mode``: ``None``, ``"ansi"`` (text plan at the drone's level) or ``"rgb_array"``.
    - ``height_map``: a bundled map name, a path to an ASCII / CSV height map, or a
      :class:`~nav.mapfile.HeightMap` (default: the bundled default map).
    - ``dynamic``: ``False``, ``True`` (Table 7's obstacles) or a sequence of
      :class:`~nav.world.DynamicObstacle`.
    - ``movers``: a :class:`~nav.world.CrossingMovers` or a dict of its keyword arguments
      (instead of ``dynamic``): movers that cross the static optimum, drawn once from its
      seed, or at every ``reset`` from ``self.np_random`` if it redraws.
    - ``sensing``: one of :data:`SENSING_MODES` (default ``"multi"``).
    - ``fusion``: ``"adaptive"`` (residual-based weights) or ``"fixed"`` (noise-model weights).
    - ``reward``: a :class:`RewardFunction` or a ``nav.rewards`` design name (default
      :class:`DefaultReward`).
    - ``max_episode_steps``: truncation limit (default 128, :data:`DEFAULT_MAX_EPISODE_STEPS`);
      ``None``: the env never truncates, a wrapper does. The registered ids are made that way:
      ``gym.make(id, max_episode_steps=N)`` takes ``N`` for its own ``TimeLimit`` and does not
      pass it on, so an env cap beside it would silently win whenever it is shorter.
    - ``sensor_preset``: ``"table1"`` (default: the paper's Table 1 noise, every sensor
      seeing the whole neighbourhood; the bundled policies' sensors) or ``"realistic"``
      (:mod:`nav.sensors.realistic`; see "Realistic preset" below).
    - ``sensors``: a :class:`~nav.sensors.SensorConfig` (or, with ``sensor_preset=
      "realistic"``, a :class:`~nav.sensors.RealisticSensorConfig`); ``degradations``: a
      :class:`~nav.sensors.Degradations` (overrides the config's).
    - ``occupancy``: :class:`~nav.fusion.OccupancyParams`.
    - ``patch_half``: half-size (rx, ry, rz) of the observation patch (default (4, 4, 1)).
    - ``terminate_on_boundary``: end the episode on a boundary violation (default False).
    - ``step_s``: control period [s] (default 0.2).
    - ``modality_states``: add the per-modality states to ``info`` (default False).

    ## Realistic preset
    With ``sensor_preset="realistic"`` the observation keeps its layout, but: the occupancy
    patch is read from :class:`~nav.fusion.EvidenceFusion` (each sensor's range-dependent
    inverse sensor model summed in log-odds); the dynamic flags are its semantic layer's
    (camera labels filtered over time and checked against the occupancy map); ``single`` and
    ``dual`` take the raw GNSS fix as their pose, ``multi`` an :class:`~nav.fusion.ErrorStateEkf`
    of IMU and GNSS. The camera looks along the heading: the direction of the last horizontal
    command (at reset, the plan axis along which the goal is farthest). ``fusion_weights``
    holds each sensor's share of the step's absolute map evidence (lidar, vision) and, for
    ``multi``, the EKF's mean position gain on the fix (gps) and ``1 - gain`` (imu); ``single``
    and ``dual`` report gps 1 while they have a fix. ``decision_weights`` are the (lidar,
    vision) evidence shares and 0 for imu_gps; ``modality_states=True`` is refused (decision-
    level fusion is defined for the ``table1`` preset only). ``fusion`` has no effect.
    ``last_evidence`` holds the step's :class:`~nav.sensors.Evidence` (LiDAR, then camera).
    Each sensor draws from its own generator, spawned from ``np_random`` at reset, so runs
    that differ in one sensor's degradation share the other sensors' noise.

    ## Version History
    - v0: Initial version.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (gymnasium.Env declares an instance variable)
        "render_modes": ["ansi", "rgb_array"],
        "render_fps": round(1 / DEFAULT_STEP_S),
    }

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        height_map: HeightMap | str | os.PathLike[str] | None = None,
        dynamic: bool | Sequence[DynamicObstacle] = False,
        sensing: str = "multi",
        fusion: str = "adaptive",
        reward: RewardFunction | str | None = None,
        max_episode_steps: int | None = DEFAULT_MAX_EPISODE_STEPS,
        sensors: SensorConfig | RealisticSensorConfig | None = None,
        degradations: Degradations | None = None,
        occupancy: OccupancyParams | None = None,
        patch_half: Sequence[int] = (4, 4, 1),
        terminate_on_boundary: bool = False,
        step_s: float = DEFAULT_STEP_S,
        modality_states: bool = False,
        movers: CrossingMovers | dict[str, Any] | None = None,
        sensor_preset: str = DEFAULT_SENSOR_PRESET,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: unknown {render_mode!r}; expected None or one of "
                f"{', '.join(self.metadata['render_modes'])}"
            )
        if sensing not in SENSING_MODES:
            raise ValueError(
                f"sensing: unknown mode {sensing!r}; expected one of {', '.join(SENSING_MODES)}"
            )
        if fusion not in FUSION_METHODS:
            raise ValueError(
                f"fusion: unknown method {fusion!r}; expected one of {', '.join(FUSION_METHODS)}"
            )
        if sensor_preset not in SENSOR_PRESETS:
            raise ValueError(
                f"sensor_preset: unknown {sensor_preset!r}; expected one of "
                f"{', '.join(SENSOR_PRESETS)}"
            )
        realistic = sensor_preset == "realistic"
        if realistic and modality_states:
            raise ValueError(
                "modality_states: decision-level states exist for sensor_preset='table1' only"
            )
        expected = RealisticSensorConfig if realistic else SensorConfig
        if sensors is not None and not isinstance(sensors, expected):
            raise ValueError(
                f"sensors: sensor_preset={sensor_preset!r} takes a {expected.__name__}, got "
                f"{type(sensors).__name__}"
            )
        if max_episode_steps is not None and int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps: must be >= 1 or None, got {max_episode_steps}")
        half = tuple(int(h) for h in patch_half)
        if len(half) != 3 or min(half) < 0:
            raise ValueError(f"patch_half: expected three integers >= 0, got {patch_half!r}")
        obstacles: Sequence[DynamicObstacle] = (
            (TABLE7_OBSTACLES if dynamic else ()) if isinstance(dynamic, bool) else tuple(dynamic)
        )
        self.render_mode = render_mode
        self.sensing = sensing
        self.fusion = fusion
        self.reward_fn: RewardFunction = _make_reward(reward)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.terminate_on_boundary = bool(terminate_on_boundary)
        self.info_modality_states = bool(modality_states)
        self.world = World(height_map, obstacles, step_s=step_s)
        if isinstance(movers, dict):
            movers = CrossingMovers(**movers)
        if movers is not None:
            if obstacles:
                raise ValueError("movers: give dynamic or movers, not both")
            self.world.set_dynamic(movers.draw(self.world))
        self.movers = movers
        self.sensor_preset = sensor_preset
        if realistic:
            self._init_realistic(sensors, degradations, half)
            return
        config = sensors if isinstance(sensors, SensorConfig) else SensorConfig()
        if degradations is not None:
            config = SensorConfig(config.lidar, config.vision, config.imu, config.gps, degradations)
        suite = SensorSuite(self.world.occupancy, self.world.cell_size_m, self.world.step_s, config)
        window = suite.window
        self._init_observation(half, window)
        shape = self.world.shape
        vision_index = suite.vision.window_index if sensing in ("dual", "multi") else None
        occupancy_fusion = OccupancyFusion(shape, window, occupancy, fusion, vision_index)
        c = self.world.cell_size_m
        pose_fusion = PoseFusion(
            config.gps.noise_m,
            suite.imu.model_step_variance,
            np.array(shape) * c,
            fusion,
            occupancy_fusion.params.smoothing,
        )
        self._preset: Table1Sensing | RealisticSensing = Table1Sensing(
            suite, occupancy_fusion, pose_fusion
        )
        # vision targets at the drone's level inside the patch -> dynamic-flag index
        off = suite.vision.offsets
        rx, ry, _ = half
        sel = (off[:, 2] == 0) & (np.abs(off[:, 0]) <= rx) & (np.abs(off[:, 1]) <= ry)
        self._flag_targets = np.flatnonzero(sel)
        self._flag_index = (off[sel, 0] + rx) * (2 * ry + 1) + (off[sel, 1] + ry)
        self._finish_init(half, window)

    def _init_realistic(
        self,
        sensors: SensorConfig | RealisticSensorConfig | None,
        degradations: Degradations | None,
        half: tuple[int, ...],
    ) -> None:
        """Sensors, evidence fusion and pose filter of the ``realistic`` preset (``sensors``
        validated by ``__init__``: a :class:`RealisticSensorConfig` or ``None``)."""
        config = (
            sensors
            if isinstance(sensors, RealisticSensorConfig)
            else RealisticSensorConfig.for_step(self.world.step_s)
        )
        if degradations is not None:
            config = dataclasses.replace(config, degradations=degradations)
        w = self.world
        suite = RealisticSuite(w.occupancy, w.cell_size_m, w.step_s, config)
        window = suite.window
        self._init_observation(half, window)
        used = ("lidar",) if self.sensing in ("truth", "single") else ("lidar", "vision")
        imu, gps = config.imu, config.gps
        ekf = ErrorStateEkf(
            w.step_s,
            suite.imu.model_step_variance,
            imu.accel_noise_m_s2,
            imu.accel_bias_walk_m_s2,
            imu.accel_bias_init_m_s2,
            gps.white_noise_m,
            gps.bias_sigma_m,
            gps.bias_tau_s,
        )
        self._preset = RealisticSensing(suite, EvidenceFusion(w.shape, window, used), ekf)
        self._heading = 0
        self._gps_used = False
        self.last_evidence: list[Any] = []
        self._sensor_rngs: dict[str, np.random.Generator] = {}
        self._finish_init(half, window)

    def _init_observation(self, half: tuple[int, ...], window: Any) -> None:
        """Observation layout and spaces for patch half-size ``half``."""
        if any(h > w for h, w in zip(half, window.half, strict=True)):
            raise ValueError(f"patch_half: {half} exceeds the sensors' window {window.half}")
        self.patch_half = half
        self.layout = observation_layout(half)
        self._fields = {f.name: f for f in self.layout}
        self.obs_dim = self.layout[-1].stop
        low = np.concatenate([np.full(f.stop - f.start, f.low) for f in self.layout]).astype(
            np.float32
        )
        high = np.concatenate([np.full(f.stop - f.start, f.high) for f in self.layout]).astype(
            np.float32
        )
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Discrete(len(Action))

    def _finish_init(self, half: tuple[int, ...], window: Any) -> None:
        """Index tables shared by both presets."""
        shape = self.world.shape
        self._grid_view = self.suite.grid.flat.reshape(self.suite.grid.padded_shape)
        patch = np.stack(
            np.meshgrid(*[np.arange(-h, h + 1) for h in half], indexing="ij"), axis=-1
        ).reshape(-1, 3)
        self._patch_in_window = window.index(patch)
        self._norm = np.array([float(max(n - 1, 1)) for n in shape])
        self._goal = np.array(self.world.goal, dtype=float)
        self._pose_slice = slice(self._fields["position"].start, self._fields["height"].stop)
        self._block_slices = (self._fields["occupancy"].slice, self._fields["dynamic_flags"].slice)
        self._patch_grid_offsets = patch @ self.suite.grid.strides
        self._patch_map_offsets = self.occupancy.fused.offsets(half)
        self._window_offsets3 = np.stack(
            np.meshgrid(*[np.arange(-h, h + 1) for h in window.half], indexing="ij"), axis=-1
        ).reshape(-1, 3)
        self._state = self.world.initial_state()
        self._sense_state = _Sensing()
        self._events = StepEvents()
        self._obs = np.zeros(self.obs_dim, dtype=np.float32)
        self._dynamic_arrays: dict[tuple[tuple[int, int], ...], np.ndarray] = {}
        c = self.world.cell_size_m  # each action's commanded displacement [m]
        self._command_m = tuple(tuple(d * c for d in delta) for delta in ACTION_DELTAS)

    @property
    def suite(self) -> SensorSuite | RealisticSuite:
        """The preset's sensor suite."""
        return self._preset.suite

    @property
    def occupancy(self) -> OccupancyFusion | EvidenceFusion:
        """The preset's map fusion (data- and feature-level)."""
        return self._preset.occupancy

    @property
    def pose_fusion(self) -> PoseFusion | ErrorStateEkf:
        """The preset's pose fusion of IMU and GPS."""
        return self._preset.pose_fusion

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` seeds the sensor noise (``self.np_random``) and redrawn
        movers. No options are defined yet: a non-empty ``options`` raises ``ValueError``."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset options: none are supported, got {sorted(options)}")
        if self.movers is not None and self.movers.redraw:
            self.world.set_dynamic(self.movers.draw(self.world, self.np_random))
        self._state = self.world.initial_state()
        self._events = StepEvents()
        start_m = (np.array(self.world.start, dtype=float) + 0.5) * self.world.cell_size_m
        preset = self._preset
        if isinstance(preset, RealisticSensing):
            # one stream per sensor, spawned from np_random: a degradation that changes how
            # many numbers one sensor draws leaves the others' noise as it was
            streams = self.np_random.spawn(4)
            self._sensor_rngs = dict(zip(("lidar", "camera", "imu", "gps"), streams, strict=True))
            preset.suite.reset(start_m, self._sensor_rngs["gps"], self._sensor_rngs["imu"])
            to_goal = np.subtract(self.world.goal[:2], self.world.start[:2])
            axis = int(np.argmax(np.abs(to_goal)))
            plan = [0, 0]
            plan[axis] = 1 if to_goal[axis] >= 0 else -1
            self._heading = HEADINGS.index(tuple(plan))
        else:
            preset.suite.reset(start_m)
        preset.pose_fusion.reset(start_m)
        preset.occupancy.reset()
        self._sense_state = _Sensing(cell=self.world.start, position_m=start_m)
        self._flown_m = start_m.copy()
        reset_hook = getattr(self.reward_fn, "reset", None)
        if callable(reset_hook):
            reset_hook(self.world, self._state, self.np_random)
        self._sense([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        return self._observation(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move one voxel; returns ``(obs, reward, terminated, truncated, info)``."""
        a = int(action)
        if not 0 <= a < len(ACTION_DELTAS) or a != action:
            raise ValueError(
                f"action: expected an integer in 0..{len(ACTION_DELTAS) - 1}, got {action!r}"
            )
        prev = self._state
        state, events = self.world.step(prev, a)
        self._state, self._events = state, events
        c = self.world.cell_size_m
        (x0, y0, z0), (x1, y1, z1) = prev.pos, state.pos
        self._sense(((x1 - x0) * c, (y1 - y0) * c, (z1 - z0) * c), self._command_m[a])
        return self._finish(prev, a)

    def step_flown(
        self, action: Any, position_m: Sequence[float]
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """A step whose outcome is a flown position, not the commanded move (co-simulation).

        ``action`` is what the agent commanded this step; ``position_m`` (shape (3,), world
        frame x east, y north, z up [m] from the grid's south-west ground corner) is where the
        body actually is at the end of the step (a vehicle's flown state). The drone's voxel
        is the one containing ``position_m`` (clamped into the grid, with ``boundary`` set,
        if the position is outside it); collisions, goal and reward follow that voxel
        (:meth:`nav.world.World.arrive`); ``boundary`` is also set when the commanded move
        would have left the grid. The IMU measures the flown displacement since the previous
        step and the GPS the flown position; LiDAR and vision scan from the flown voxel. The
        commanded move is the pose filter's prior, as in :meth:`step`. Returns what
        :meth:`step` returns.
        """
        a = int(action)
        if not 0 <= a < len(ACTION_DELTAS) or a != action:
            raise ValueError(
                f"action: expected an integer in 0..{len(ACTION_DELTAS) - 1}, got {action!r}"
            )
        flown = np.array(position_m, dtype=float).reshape(-1)
        if flown.shape != (3,) or not np.all(np.isfinite(flown)):
            raise ValueError(f"position_m: expected three finite numbers [m], got {position_m!r}")
        world, prev = self.world, self._state
        c = world.cell_size_m
        raw = [math.floor(v / c) for v in flown.tolist()]
        cell = tuple(min(max(v, 0), n - 1) for v, n in zip(raw, world.shape, strict=True))
        target = [p + d for p, d in zip(prev.pos, ACTION_DELTAS[a], strict=True)]
        boundary = tuple(raw) != cell or not world.in_bounds(target)
        state, events = world.arrive(prev, cell, boundary=boundary)
        self._state, self._events = state, events
        moved = flown - self._flown_m
        self._flown_m = flown
        self._sense(moved, self._command_m[a], flown)
        return self._finish(prev, a)

    def _finish(
        self, prev: WorldState, a: int
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        state, events = self._state, self._events
        reward = float(self.reward_fn(prev, a, state, events))
        terminated = (
            events.goal or events.collision or (events.boundary and self.terminate_on_boundary)
        )
        cap = self.max_episode_steps
        truncated = not terminated and cap is not None and state.t >= cap
        return self._observation(), reward, bool(terminated), bool(truncated), self._info()

    # ------------------------------------------------------------------ sensing
    def _sense(
        self,
        moved_m: np.ndarray | Sequence[float],
        command_m: np.ndarray | Sequence[float],
        true_m: np.ndarray | Sequence[float] | None = None,
    ) -> None:
        """Update sensors, fusion and the belief after the world moved; ``true_m`` is the true
        position [m] (default: the centre of the drone's voxel)."""
        state, s, rng = self._state, self._sense_state, self.np_random
        preset = self._preset
        preset.suite.set_dynamic(state.dynamic)
        c = self.world.cell_size_m
        if true_m is None:
            true_m = [(v + 0.5) * c for v in state.pos]
        if self.sensing == "truth":
            s.cell = state.pos
            s.position_m = np.array(true_m, dtype=float)
            return
        if isinstance(preset, RealisticSensing):
            self._sense_realistic(preset, command_m, moved_m, np.asarray(true_m, dtype=float))
            return
        suite = preset.suite
        scan = suite.lidar.measure(suite.grid, state.pos, rng)
        s.frame = None
        s.occluded = False
        if self.sensing in ("dual", "multi"):
            s.occluded = suite.vision_occluded(state.t, rng)
            s.frame = suite.vision.measure(suite.grid, state.pos, s.occluded, rng)
        if self.sensing == "multi" and state.t > 0:
            imu = suite.imu.measure(moved_m, suite.imu_bias(state.t), rng)
            gps = suite.gps.measure(
                true_m, suite.gps_drift(state.t), suite.gps_outage(state.t), rng
            )
            s.position_m = preset.pose_fusion.update(
                gps.position_m, imu.delta_m, command_m, state.t
            )
            s.cell = self._voxel_of(s.position_m)
        elif self.sensing != "multi":
            s.position_m, s.cell = np.array(true_m), state.pos
        preset.occupancy.update(s.cell, scan, s.frame)

    def _sense_realistic(
        self,
        preset: RealisticSensing,
        command_m: np.ndarray | Sequence[float],
        moved_m: np.ndarray | Sequence[float],
        true_m: np.ndarray,
    ) -> None:
        """:meth:`_sense` for the ``realistic`` preset (the class doc's "Realistic preset")."""
        state, s, suite, ekf = self._state, self._sense_state, preset.suite, preset.pose_fusion
        rngs = self._sensor_rngs
        t = state.t
        cx, cy = float(command_m[0]), float(command_m[1])
        if cx or cy:
            self._heading = HEADINGS.index((int(np.sign(cx)), int(np.sign(cy))))
        fix = suite.gps.measure(true_m, suite.gps_drift(t), suite.gps_outage(t), rngs["gps"])
        if self.sensing == "multi":
            if t > 0:
                imu = suite.imu.measure(moved_m, suite.imu_bias(t), rngs["imu"])
                move = abs(cx) + abs(cy) + abs(float(command_m[2]))
                ekf.predict(imu.delta_m, t, move)
            ekf.update(fix.position_m)
            s.position_m = ekf.position_m
        else:
            self._gps_used = not np.isnan(fix.position_m).any()
            if self._gps_used:
                s.position_m = fix.position_m.copy()
        s.cell = self._voxel_of(s.position_m)
        evidence = [
            suite.lidar.measure(
                suite.grid, suite.materials, state.pos, suite.foggy(t), rngs["lidar"]
            )
        ]
        s.occluded = False
        if self.sensing in ("dual", "multi"):
            s.occluded = suite.camera_failed(t)
            evidence.append(
                suite.camera.measure(
                    suite.grid,
                    suite.materials,
                    state.pos,
                    self._heading,
                    s.occluded,
                    rngs["camera"],
                )
            )
        preset.occupancy.update(s.cell, evidence)
        self.last_evidence = evidence

    def _voxel_of(self, position_m: np.ndarray) -> tuple[int, int, int]:
        """The voxel containing ``position_m`` [m] (shape (3,)), clamped to the grid:
        ``min(max(floor(p / c), 0), n - 1)`` per axis."""
        c = self.world.cell_size_m
        (x, y, z), (nx, ny, nz) = position_m.tolist(), self.world.shape
        return (
            min(max(math.floor(x / c), 0), nx - 1),
            min(max(math.floor(y / c), 0), ny - 1),
            min(max(math.floor(z / c), 0), nz - 1),
        )

    def visible_voxels(self) -> dict[str, np.ndarray]:
        """World voxels each sensor of the full suite (lidar, vision) would observe from the
        drone's true voxel now, noise-free and undegraded: bool (nx, ny, nz) per sensor.

        ``table1``: LiDAR's beams up to their stop (return or range) and their hit voxel,
        vision's line-of-sight targets; ``realistic``: voxels on the way to and at an echo
        (:meth:`nav.sensors.SpinningLidar.visible`, :meth:`nav.sensors.StereoCamera.visible`,
        the camera along the current heading). Used to score every sensing mode on the same
        voxels (``nav.perception``).
        """
        preset, pos = self._preset, self._state.pos
        size = preset.suite.window.size
        if isinstance(preset, RealisticSensing):
            real = preset.suite
            masks = {
                "lidar": real.lidar.visible(real.grid, real.materials, pos),
                "vision": real.camera.visible(real.grid, real.materials, pos, self._heading),
            }
        else:
            suite = preset.suite
            lidar = suite.lidar
            first, returned, _ = lidar._geometry(suite.grid, pos)
            slot, stop = lidar._slot_flat, first[:, None]
            valid = lidar.valid_flat.reshape(slot.shape)
            reached = valid & ((slot < stop) | ((slot == stop) & returned[:, None]))
            lid = np.zeros(size, dtype=bool)
            lid[lidar.window_index[reached]] = True
            seen, _ = suite.vision._geometry(suite.grid, pos)
            vis = np.zeros(size, dtype=bool)
            vis[suite.vision.window_index[seen]] = True
            masks = {"lidar": lid, "vision": vis}
        cells = self._window_offsets3 + np.asarray(pos)
        inside = np.all((cells >= 0) & (cells < np.array(self.world.shape)), axis=1)
        out = {}
        for name, mask in masks.items():
            grid = np.zeros(self.world.shape, dtype=bool)
            keep = cells[mask & inside]
            grid[keep[:, 0], keep[:, 1], keep[:, 2]] = True
            out[name] = grid
        return out

    def _truth_labels(self) -> np.ndarray:
        """True labels of the patch around the true voxel (flat, patch order)."""
        grid = self.suite.grid
        return grid.flat.take(grid.base(self._state.pos) + self._patch_grid_offsets)

    def _pose_block(self, out: np.ndarray) -> None:
        """The position, goal-vector and height blocks of the observation (the class doc's
        table) from the estimated position (:func:`nav.kernels.pose_block`)."""
        pose_block(
            self._sense_state.position_m,
            self.world.cell_size_m,
            self._norm,
            self._goal,
            float(self.world.flight_level),
            out,
            self._pose_slice.start,
        )

    def _flags(self, out: np.ndarray) -> None:
        """The dynamic-flag block of the observation, written into ``out`` (the block)."""
        rx, ry, _ = self.patch_half
        if self.sensing == "truth":
            m = self.suite.grid.margin
            x, y, z = self._state.pos
            plane = self._grid_view[
                x + m[0] - rx : x + m[0] + rx + 1, y + m[1] - ry : y + m[1] + ry + 1, z + m[2]
            ]
            out[:] = (plane == DYNAMIC).ravel()
            return
        occupancy = self._preset.occupancy
        if isinstance(occupancy, EvidenceFusion):
            if self.sensing == "single":
                out[:] = 0.0
            else:
                out[:] = occupancy.dynamic_flags(self._sense_state.cell, self.patch_half)
            return
        frame = self._sense_state.frame
        if frame is None:
            out[:] = 0.0
            return
        label_flags(frame.labels, self._flag_targets, self._flag_index, DYNAMIC, out)

    def _observation(self) -> np.ndarray:
        out = np.empty(self.obs_dim, dtype=np.float32)
        occupancy, flags = self._block_slices
        if self.sensing == "truth":
            out[occupancy] = self._truth_labels() != FREE
        else:
            self.occupancy.fused.patch(self._sense_state.cell, self.patch_half, out[occupancy])
        self._flags(out[flags])
        self._pose_block(out)
        self._obs = out  # read by _info() of the same step; a new array every step
        return out

    def decision_weights(self) -> np.ndarray:
        """Decision-level confidence weights of (lidar, vision, imu_gps), summing to 1.

        Inverse-variance weights of the modalities' current variance estimates: LiDAR's and
        vision's occupancy variances (data level), and for imu_gps, whose state is the fused map
        registered at the fused pose, the fused occupancy variance plus the pose variance in
        cells^2. Modalities the sensing mode lacks have weight 0.
        """
        if self.sensing in ("truth", "single"):
            return np.array([1.0, 0.0, 0.0])
        preset = self._preset
        if isinstance(preset, RealisticSensing):
            w = preset.occupancy.weights
            return np.array([w[0], w[1], 0.0]) if w.sum() > 0 else np.array([1.0, 0.0, 0.0])
        var_l, var_v = preset.occupancy.variances().tolist()
        if self.sensing == "dual":
            return np.array(inverse_variance_weight_list([var_l, var_v, math.inf]))
        fused_var = 1.0 / (1.0 / var_l + 1.0 / var_v)
        pose_var = preset.pose_fusion.variance() / self.world.cell_size_m**2
        return np.array(inverse_variance_weight_list([var_l, var_v, fused_var + pose_var]))

    def modality_states(self) -> np.ndarray:
        """Per-modality states s^(i) of the last observation, float32 (3, obs_dim), rows in
        :data:`MODALITIES` order, each laid out like the observation.

        lidar: the observation with the patch replaced by LiDAR's own occupancy of this step
        (0.5 where it saw nothing) and no dynamic flags; vision: likewise with vision's labels
        (flags kept); imu_gps: the observation itself (fused map at the fused pose). Rows of
        modalities the sensing mode lacks are 0 (``single`` and ``truth``: only lidar, which is
        then the observation). A new array each call.
        """
        occupancy = self._preset.occupancy
        if isinstance(occupancy, EvidenceFusion):
            raise ValueError("modality_states: defined for sensor_preset='table1' only")
        states = np.zeros((len(MODALITIES), self.obs_dim), dtype=np.float32)
        if self.sensing in ("truth", "single"):
            states[0] = self._obs
            return states
        occ = self._fields["occupancy"].slice
        states[:] = self._obs
        states[0, occ] = occupancy.sensor_occupancy("lidar", self._patch_in_window)
        states[1, occ] = occupancy.sensor_occupancy("vision", self._patch_in_window)
        states[0, self._fields["dynamic_flags"].slice] = 0.0  # LiDAR has no semantics
        if self.sensing == "dual":
            states[2] = 0.0
        return states

    def _info(self) -> dict[str, Any]:
        s = self._sense_state
        weights = {"lidar": 0.0, "vision": 0.0, "gps": 0.0, "imu": 0.0}
        if self.sensing != "truth":
            w = self.occupancy.weights.tolist()
            weights["lidar"] = w[0]
            if len(w) > 1:
                weights["vision"] = w[1]
        pose = self._preset.pose_fusion
        if isinstance(pose, ErrorStateEkf) and self.sensing != "truth":
            if self.sensing == "multi":
                gain = pose.gain
                weights["gps"], weights["imu"] = gain, 1.0 - gain
            else:
                weights["gps"] = 1.0 if self._gps_used else 0.0
        elif isinstance(pose, PoseFusion) and self.sensing == "multi":
            weights["gps"], weights["imu"] = pose.weights.tolist()
        info = {
            "t": self._state.t,
            "pose": self._state.pos,
            "pose_estimate_m": np.array(s.position_m, dtype=float),
            "events": self._events.as_dict(),
            "collision": self._events.collision,
            "fusion_weights": weights,
            "decision_weights": self.decision_weights(),
            "dynamic_obstacles": self._dynamic_array(self._state.dynamic),
            "vision_occluded": s.occluded,
        }
        if self.info_modality_states:
            info["modality_states"] = self.modality_states()
        return info

    def _dynamic_array(self, cells: tuple[tuple[int, int], ...]) -> np.ndarray:
        """``info["dynamic_obstacles"]``: the plan cells as a new int64 array (M, 2), copied
        from a table of the configurations met so far (the obstacles' paths repeat)."""
        table = self._dynamic_arrays
        known = table.get(cells)
        if known is None:
            if len(table) >= 4096:  # bounded, like the sensors' geometry caches
                table.clear()
            known = table.setdefault(cells, np.array(cells, dtype=np.int64).reshape(-1, 2))
        return known.copy()

    # ------------------------------------------------------------------ evaluation
    def observation_overlap(self, known_only: bool = False) -> tuple[int, int]:
        """Intersection and union voxel counts of the last observation's occupancy patch against
        the truth (see :meth:`observation_iou`); sum them over steps for a pooled IoU."""
        labels = self._truth_labels()
        keep = labels != OUTSIDE
        if known_only and self.sensing != "truth":
            m = self.occupancy.fused
            idx = m.base(self._sense_state.cell) + self._patch_map_offsets
            keep &= m.log_odds_flat.take(idx) != 0.0
        truth = (labels != FREE) & keep
        estimate = (self._obs[self._fields["occupancy"].slice] > 0.5) & keep
        return int(np.count_nonzero(estimate & truth)), int(np.count_nonzero(estimate | truth))

    def dynamic_overlap(self) -> tuple[int, int]:
        """Intersection and union counts of the last observation's dynamic flags (> 0.5)
        against the true dynamic plan cells around the drone's *true* voxel at its level (the
        flags' order; cells outside the grid left out). Sum over steps for a pooled IoU."""
        rz = self.patch_half[2]
        labels = self._truth_labels().reshape(-1, 2 * rz + 1)[:, rz]
        truth = labels == DYNAMIC
        estimate = (self._obs[self._fields["dynamic_flags"].slice] > 0.5) & (labels != OUTSIDE)
        return int(np.count_nonzero(estimate & truth)), int(np.count_nonzero(estimate | truth))

    def observation_iou(self, known_only: bool = False) -> float:
        """IoU of the last observation's occupancy patch against the truth.

        The estimate is the patch's probability > 0.5 (unknown voxels, at 0.5, count as free);
        the truth is the true occupancy (static and dynamic) of the same offsets around the
        drone's *true* voxel, so pose errors count. Voxels outside the grid are left out; with
        ``known_only`` so are voxels the map has no evidence for (log-odds exactly 0; not
        meaningful in ``truth`` sensing). An empty union gives 1.
        """
        inter, union = self.observation_overlap(known_only)
        return 1.0 if union == 0 else inter / union

    # ------------------------------------------------------------------ properties
    @property
    def state(self) -> WorldState:
        """The true world state."""
        return self._state

    # ------------------------------------------------------------------ rendering
    def render(self) -> str | np.ndarray | None:
        """``ansi``: text plan at the drone's level; ``rgb_array``: a top-down image (uint8)."""
        if self.render_mode == "ansi":
            return self._render_text()
        if self.render_mode == "rgb_array":
            return self._render_rgb()
        return None

    def _render_text(self) -> str:
        w, st = self.world, self._state
        nx, ny, _ = w.shape
        z = st.pos[2]
        dyn = set(st.dynamic)
        lines = [
            f"t={st.t} pose={st.pos} goal={w.goal} level z={z} ('#' blocks this level, '+' lower)"
        ]
        for y in range(ny - 1, -1, -1):
            row = []
            for x in range(nx):
                if (x, y) == st.pos[:2]:
                    row.append("D")
                elif (x, y) in dyn:
                    row.append("m")
                elif (x, y) == w.goal[:2]:
                    row.append("G")
                elif w.heights[x, y] > z:
                    row.append("#")
                elif w.heights[x, y] > 0:
                    row.append("+")
                else:
                    row.append(".")
            lines.append("".join(row))
        return "\n".join(lines) + "\n"

    def _render_rgb(self, scale: int = 8) -> np.ndarray:
        w, st = self.world, self._state
        shade = (1.0 - w.heights / max(w.shape[2], 1)) * 200.0 + 30.0
        img = np.repeat(shade[:, :, None], 3, axis=2)
        img[w.heights == 0] = (240, 240, 240)
        for x, y in st.dynamic:
            img[x, y] = (220, 40, 40)
        img[w.goal[0], w.goal[1]] = (40, 180, 60)
        img[st.pos[0], st.pos[1]] = (40, 80, 230)
        img = np.transpose(img, (1, 0, 2))[::-1]  # rows = y, north up
        img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
        return np.ascontiguousarray(img.astype(np.uint8))


#: Keys of the ``info`` dict (the table in :class:`UAVGridEnv`'s docstring).
def grid_env(env: gym.Env) -> UAVGridEnv:
    """The :class:`UAVGridEnv` under ``env``'s wrappers (``env`` itself if unwrapped);
    ``TypeError`` if ``env`` is another environment."""
    base = env.unwrapped
    if not isinstance(base, UAVGridEnv):
        raise TypeError(f"env: expected a UAVGridEnv (nav/UAVGrid-*), got {type(base).__name__}")
    return base


INFO_KEYS = (
    "t",
    "pose",
    "pose_estimate_m",
    "events",
    "collision",
    "fusion_weights",
    "decision_weights",
    "dynamic_obstacles",
    "vision_occluded",
)
