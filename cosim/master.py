"""The step-locked co-simulation loop, closed: the flown vehicle is the agent's body.

One decision step k (simulated time t_k = k·T, T the decision period, a whole number N of
setpoint stream periods T_s = T / N), following DESIGN.md "One co-simulation step":

1. the agent's pose is the vehicle's flown state: the environment's voxel is the one that
   contains the position the telemetry reported at t_k, and the GPS and IMU models sampled
   that flown state (:meth:`nav.env.UAVGridEnv.step_flown`);
2. the Q-network runs on the accelerator model (:class:`cosim.inference.QEngine`) on the
   observation sensed there; the greedy action commands the neighbouring voxel of the flown
   one (the flown voxel itself when the move would leave the airspace);
3. the decision's latency is charged in simulated time: L_k = sensing (the slowest pipeline
   the sensing mode uses, ``[sensors] *_latency_s``) + fusion + inference (the modelled
   latency of the scenario's hardware, memristive tiles or digital platform) + the link's
   one-way latency (``[link] setpoint_latency_s``). The companion streams its current
   setpoint every T_s (signed MAVLink 2 SET_POSITION_TARGET_LOCAL_NED, one lockstep step of
   the vehicle each); decision k's setpoint is streamed from the first stream tick at or after
   t_k + L_k, so the vehicle flies the previous setpoint meanwhile. L_k > T is a *deadline
   miss*: the setpoint lands in a later period (decisions are pipelined: each starts at its
   period's start on that instant's telemetry; a setpoint older than the one streamed is
   dropped);
4. the vehicle flies the N stream ticks; a flown position inside a static obstacle at any tick
   is a crash there (the step ends at that tick); the vehicle streams the position every
   tick and the rest of the telemetry (attitude, global position, propulsion power and
   energy) once a decision period, at the steps' ends (:func:`telemetry_intervals`); at the
   end of the step the world takes the flown position back: the flown voxel, collisions
   with static and moving obstacles (the world's rules, :meth:`nav.world.World.arrive`),
   goal and reward, and the step's row.

Every decision reads the telemetry it depends on, and the vehicle steps exactly once per
streamed setpoint. The loop alternates but for one overlap: with a fixed latency part > 0
(sensing, fusion, link), decision k's setpoint is never streamed at its step's first tick,
which streams an earlier decision's; so that tick is sent before the decision is made, and
the vehicle flies it while the accelerator runs (``first_tick_early``).

Frames: the world is x east, y north, z up, voxel (i, j, l) spanning [i, i+1)·c × ... ; the
vehicle is NED, so the setpoint of voxel (i, j, l) is (north, east, down) =
((j + ½)·c, (i + ½)·c, −(l + ½)·c), and a flown NED position (n, e, d) is the world position
(e, n, −d).

Energy per episode: motion (the FMU's propulsion energy), sensing
(:class:`cosim.sensor_power.SensorPower` × time) and inference (memristive ledger, and the
modelled digital platform running the same network, side by side; energy and latency both
modelled on both sides).

Rows of ``steps.csv`` hold only simulated quantities, so two runs with one seed give identical
files; host wall times (the simulator's own cost) go to ``episodes.csv`` and ``summary.json``,
labelled as measured.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from accel.digital import get_platform
from cosim.inference import QEngine, StepInference
from cosim.policy import (
    load_policy,
    policy_gnss,
    policy_name,
    policy_reward,
    policy_sensor_preset,
)
from cosim.scenario import Scenario
from cosim.sensor_power import SensorPower
from nav.world import ACTION_DELTAS

#: Columns of ``steps.csv``, in order (a test checks the file against this).
STEP_COLUMNS = (
    "episode", "step", "t_s", "action", "x", "y", "z",
    "setpoint_n_m", "setpoint_e_m", "setpoint_d_m", "flown_n_m", "flown_e_m", "flown_d_m",
    "tracking_error_m", "tracking_violation", "flown_collision",
    "reward", "collision", "boundary", "goal", "q_max",
    "decision_latency_s", "setpoint_delay_s", "deadline_miss",
    "power_w", "motion_energy_j", "sensing_energy_j",
    "inference_energy_j", "inference_latency_s",
    "digital_inference_energy_j", "digital_inference_latency_s",
)  # fmt: skip

#: Columns of ``episodes.csv``, in order.
EPISODE_COLUMNS = (
    "episode", "success", "steps", "path_cells", "path_m", "collisions", "boundary_violations",
    "tracking_violations", "flown_collisions", "constraint_violations", "deadline_misses",
    "mean_decision_latency_s",
    "motion_energy_j", "sensing_energy_j", "inference_energy_j", "digital_inference_energy_j",
    "total_energy_j", "mean_inference_latency_s", "host_step_time_s", "host_inference_time_s",
    "link_sent", "link_resent", "link_lost", "link_rejected",
)  # fmt: skip


#: Columns of ``movers.csv``: the moving obstacles' plan cells (a mover fills its whole
#: column) at world step ``t`` of each episode, ``t = 0`` the start; steps.csv's step k ends
#: at ``t = k + 1``.
MOVER_COLUMNS = ("episode", "t", "mover", "x", "y")


def mover_rows(world: Any, episode: int, steps: int) -> list[dict[str, int]]:
    """The ``movers.csv`` rows of an episode of ``steps`` steps in ``world`` (its movers as
    the episode drew them): one per mover per world step ``t = 0 .. steps``."""
    cells = world.dynamic_trajectory(steps)  # (steps + 1, M, 2): [x, y]
    return [
        {"episode": episode, "t": t, "mover": m, "x": int(x), "y": int(y)}
        for t, movers in enumerate(cells)
        for m, (x, y) in enumerate(movers)
    ]


def setpoint_ned(cell: tuple[int, int, int], cell_size_m: float) -> tuple[float, float, float]:
    """NED setpoint [m] of a world voxel (x east, y north, z up): its centre."""
    x, y, z = cell
    return ((y + 0.5) * cell_size_m, (x + 0.5) * cell_size_m, -(z + 0.5) * cell_size_m)


def voxel_of(ned: tuple[float, float, float], cell_size_m: float) -> tuple[int, int, int]:
    """The world voxel containing a NED position [m]."""
    n, e, d = ned
    return (math.floor(e / cell_size_m), math.floor(n / cell_size_m), math.floor(-d / cell_size_m))


def world_position(ned: tuple[float, float, float]) -> tuple[float, float, float]:
    """The world position (x east, y north, z up) [m] of a NED position [m]."""
    n, e, d = ned
    return (e, n, -d)


#: Sensors each sensing mode uses (``world.sensing``), whose pipelines a decision waits for.
SENSING_PIPELINES = {
    "single": ("lidar",),
    "dual": ("lidar", "vision"),
    "multi": ("lidar", "vision", "imu", "gps"),
}


def sensing_latency_s(scenario: Scenario) -> float:
    """Modelled sensing and fusion latency of a decision [s]: the slowest pipeline of the
    scenario's sensing mode (they run in parallel), then the fusion."""
    sensors = scenario.sensors
    pipelines = SENSING_PIPELINES[scenario.world.sensing]
    slowest = max(getattr(sensors, f"{name}_latency_s") for name in pipelines)
    return slowest + sensors.fusion_latency_s


def sensor_degradations(scenario: Scenario) -> Any:
    """The :class:`nav.sensors.Degradations` of a scenario's ``[[sensors.degradation]]``
    windows (either preset reads them)."""
    from nav.sensors import Degradations

    windows: dict[str, list[tuple[int, int]]] = {
        "vision_occlusion": [], "gps_drift": [], "imu_bias": [],
    }  # fmt: skip
    defaults = Degradations()
    drift, bias = defaults.gps_drift_m_per_step[0], defaults.imu_bias_m_s2[0]  # [m/step], [m/s²]
    for item in scenario.sensors.degradation:
        windows[item.kind].append((item.start_step, item.end_step + 1))
        if item.magnitude is not None:
            drift = item.magnitude if item.kind == "gps_drift" else drift
            bias = item.magnitude if item.kind == "imu_bias" else bias
    return Degradations(
        vision_occluded=tuple(windows["vision_occlusion"]),
        gps_drift=tuple(windows["gps_drift"]),
        gps_drift_m_per_step=(drift, 0.0, 0.0),
        imu_bias=tuple(windows["imu_bias"]),
        imu_bias_m_s2=(bias, 0.0, 0.0),
    )


def sensor_config(scenario: Scenario) -> Any:
    """The sensor configuration of a scenario's ``[sensors]`` table: a
    :class:`nav.sensors.SensorConfig` with its noise levels for preset ``table1``, the
    :class:`nav.sensors.RealisticSensorConfig` at the decision period (its IMU's per-step
    noise) with the scenario's GNSS receiver for ``realistic``; both with its degradations."""
    from nav.sensors import (
        GpsParams,
        ImuParams,
        LidarParams,
        RealisticSensorConfig,
        SensorConfig,
        VisionParams,
    )

    sensors = scenario.sensors
    degradations = sensor_degradations(scenario)
    if sensors.preset == "realistic":
        step_s = scenario.vehicle.decision_period_s
        return RealisticSensorConfig.for_step(step_s, gnss=sensors.gnss, degradations=degradations)
    return SensorConfig(
        lidar=LidarParams(range_noise_rel=sensors.lidar_sigma),
        vision=VisionParams(flip_prob=sensors.vision_flip),
        imu=ImuParams(accel_noise_m_s2=sensors.imu_sigma, gyro_noise_rad_s=sensors.imu_sigma),
        gps=GpsParams(noise_m=sensors.gps_sigma),
        degradations=degradations,
    )


def make_env(scenario: Scenario, reward: str) -> Any:
    """The gymnasium environment of a scenario (``nav.env.UAVGridEnv``)."""
    from nav.env import UAVGridEnv

    rate = scenario.mover_rate()
    return UAVGridEnv(
        height_map=None if scenario.world.map == "default" else scenario.world.map,
        dynamic=scenario.world.table7(rate),
        movers=scenario.world.movers(rate),
        sensing=scenario.world.sensing,
        reward=reward,
        max_episode_steps=scenario.max_steps,
        sensor_preset=scenario.sensors.preset,
        sensors=sensor_config(scenario),
        step_s=scenario.vehicle.decision_period_s,
    )


def vehicle_config(scenario: Scenario, start: tuple[float, float, float]) -> Any:
    """The :class:`cosim.vehicle.VehicleConfig` of a scenario, starting at ``start`` (NED)."""
    from cosim.vehicle import VehicleConfig

    v = scenario.vehicle
    return VehicleConfig(
        period_s=v.setpoint_period_s,
        lockstep=True,
        start=(*start, 0.0),
        failsafe_timeout_s=v.failsafe_timeout_s,
        v_max_xy_mps=v.v_max_xy_mps,
        v_max_z_mps=v.v_max_z_mps,
        a_max_xy_mps2=v.a_max_xy_mps2,
        a_max_z_mps2=v.a_max_z_mps2,
        yaw_rate_max_rps=v.yaw_rate_max_rps,
        fmu_params={"k_pos": v.k_pos, "k_vel": v.k_vel, **v.disturbance_parameters()},
    )


def link_options(scenario: Scenario) -> dict[str, Any]:
    """The :class:`cosim.link.Link` keyword options of a scenario's ``[link]`` table."""
    link = scenario.link
    return {
        "timeout_s": link.timeout_s,
        "retries": link.retries,
        "loss": link.loss,
        "latency_s": link.latency_s,
        "seed": scenario.seed,
    }


def telemetry_intervals(scenario: Scenario) -> dict[int, float | None]:
    """The stream interval [s] (None: off) the companion asks of each message the vehicle
    streams (MAV_CMD_SET_MESSAGE_INTERVAL, as a companion configures PX4's or ArduPilot's
    streams): what the decision chain and the accounts read, when they read it.

    LOCAL_POSITION_NED every stream tick (the static-obstacle check reads every tick's
    flown position); ATTITUDE, GLOBAL_POSITION_INT and NAMED_VALUE_FLOAT (propulsion power
    and energy) every decision period, at the ends of the steps, where the rows read them:
    the energy is the FMU's integral at its own step, so reading it once a decision loses
    nothing. SYS_STATUS, BATTERY_STATUS, EXTENDED_SYS_STATE and HOME_POSITION off: nothing
    reads them (HEARTBEAT stays at 1 Hz). A step that ends early (a crash at a stream tick)
    asks for the whole bundle at that tick (:meth:`cosim.link.Link.sync`).
    """
    from cosim import mavlink as ml

    d = ml.dialect
    v = scenario.vehicle
    return {
        d.MAVLINK_MSG_ID_LOCAL_POSITION_NED: v.setpoint_period_s,
        d.MAVLINK_MSG_ID_ATTITUDE: v.decision_period_s,
        d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: v.decision_period_s,
        d.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: v.decision_period_s,
        d.MAVLINK_MSG_ID_SYS_STATUS: None,
        d.MAVLINK_MSG_ID_BATTERY_STATUS: None,
        d.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: None,
        d.MAVLINK_MSG_ID_HOME_POSITION: None,
    }


@contextlib.contextmanager
def open_link(
    scenario: Scenario, start: tuple[float, float, float], tlog: Path, in_process: bool
) -> Iterator[Any]:
    """A connected, signed link to a lockstep vehicle (another process unless ``in_process``)."""
    from cosim.link import Link
    from cosim.signing import load_key_file, new_key
    from cosim.vehicle import Vehicle, spawn_vehicle

    config = vehicle_config(scenario, start)
    options = {**link_options(scenario), "tlog": str(tlog)}
    key_file = scenario.link.key_file
    key = load_key_file(key_file) if key_file else new_key()  # a fresh key lives in memory only
    process = link = None
    try:
        if in_process or scenario.link.vehicle == "in_process":
            link = Link.in_process(Vehicle(config, key), key, **options)
        else:
            address = f"udpin:{scenario.link.address}:0"
            process = spawn_vehicle(
                config, key_file or None, key=None if key_file else key, listen=address
            )
            link = Link.udp(process.address, key, **options)
        link.connect()
        for message_id, interval_s in telemetry_intervals(scenario).items():
            link.set_message_interval(message_id, interval_s)
        yield link
    except RuntimeError as exc:
        if process is not None and process.process.poll() is not None:
            raise RuntimeError(f"{exc}; {process.exit_report()}") from exc
        raise
    finally:
        if link is not None:
            link.close()
        if process is not None:
            process.close()


def calibration_observations(
    scenario: Scenario, reward: str, network: Any, n: int, epsilon: float = 0.2
) -> np.ndarray:
    """``n`` observations of the states the policy meets, to calibrate the ADC ranges.

    An ε-greedy rollout (ε = ``epsilon``) of the policy's float network in a separate
    environment, seeded from (scenario seed, 1) so that it neither shares nor moves the run's
    own random streams; episodes restart until ``n`` observations are collected.
    """
    import torch

    seed = int(np.random.SeedSequence([scenario.seed, 1]).generate_state(1)[0])
    rng = np.random.default_rng(seed)
    env = make_env(scenario, reward)
    obs, _ = env.reset(seed=seed)
    rows: list[np.ndarray] = []
    while len(rows) < n:
        rows.append(np.asarray(obs, dtype=float))
        if rng.random() < epsilon:
            action = int(rng.integers(env.action_space.n))
        else:
            with torch.no_grad():
                q = network(torch.as_tensor(obs, dtype=torch.float32)[None])[0]
            action = int(torch.argmax(q))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return np.stack(rows)


def program_engine(scenario: Scenario, agent: Any, reward: str) -> QEngine:
    """The scenario's chip for its seed, programmed: the :class:`cosim.inference.QEngine` of
    the policy ``agent`` (its online network) on the scenario's accelerator.

    One flow for every action that uses the chip (``cosim.run`` flies it, the sweep's
    ``evaluate`` action runs it in the environment alone): programming with the
    accelerator's faults, spares and permutation (seeded by ``scenario.seed``: one seed is
    one chip instance), then, with ``accelerator.repair``, the on-chip repair on
    ``repair_observations`` observations of a seeded rollout, then the ADC (or an int8
    platform's activation) ranges calibrated on ``adc_calibration_steps`` observations
    (:func:`calibration_observations`; ``reward`` is the policy's reward design, which the
    rollout's environment scores with).
    """
    accelerator = scenario.accelerator
    # Representative observations set the ADC ranges of a memristive chip, or the
    # activation ranges of an int8 digital deployment.
    calibrated = (
        accelerator.adc_range == "percentile"
        if accelerator.mode == "memristive"
        else get_platform(accelerator.digital_platform).precision == "int8"
    )
    calibration = (
        calibration_observations(scenario, reward, agent.online, accelerator.adc_calibration_steps)
        if calibrated
        else None
    )
    repairs = accelerator.mode == "memristive" and accelerator.repair != "none"
    observations = (
        calibration_observations(scenario, reward, agent.online, accelerator.repair_observations)
        if repairs
        else None
    )
    return QEngine(agent.online, accelerator, scenario.seed, calibration, observations)


@dataclass(frozen=True)
class _Decision:
    """One step's decision: what was commanded, and when its setpoint takes effect."""

    step: int
    action: int
    target: tuple[float, float, float]
    """NED setpoint [m] of the commanded voxel."""
    inference: StepInference
    latency_s: float
    """Modelled decision latency [s] (sensing + fusion + inference + link)."""
    delay_ticks: int
    """Stream ticks after the step's start before the setpoint is streamed."""


def _streamed_at(
    tick: int,
    n_ticks: int,
    pending: list[_Decision],
    streamed: tuple[float, float, float],
    streamed_step: int,
) -> tuple[tuple[float, float, float], int]:
    """The setpoint streamed at stream tick ``tick`` and the decision it came from: the
    newest of those due by then (decision k at tick k·N + its delay, N = ``n_ticks``), else
    ``streamed`` (from ``streamed_step``) still; the due decisions leave ``pending`` (an older
    one than streamed is dropped)."""
    for due in [p for p in pending if p.step * n_ticks + p.delay_ticks <= tick]:
        pending.remove(due)
        if due.step > streamed_step:
            streamed, streamed_step = due.target, due.step
    return streamed, streamed_step


@dataclass
class RunResult:
    """What a run produced (the rows the writers turn into files)."""

    steps: list[dict[str, Any]]
    episodes: list[dict[str, Any]]
    ledger: Any
    digital: Any
    link_stats: dict[str, int]
    host_time_s: float
    policy: str
    reward: str = ""
    """The reward design the steps are scored with (the policy's own, from its sidecar)."""
    policy_sensor_preset: str = "table1"
    """The sensor preset the policy was trained with (the flight's is the scenario's)."""
    policy_gnss: str | None = None
    """The GNSS receiver the policy was trained with (None: trained on ``table1``)."""
    interrupted: bool = False
    error: str | None = None
    """Why the run stopped early (a runtime failure after the finished episodes), or None."""
    host_inference_s: list[float] = field(default_factory=list)
    """Measured host wall time of every inference [s] (the simulator's cost)."""
    movers: list[dict[str, int]] = field(default_factory=list)
    """The moving obstacles' cells per world step (:data:`MOVER_COLUMNS`)."""
    repair: dict[str, Any] | None = None
    """What the on-chip repair did (:class:`accel.repair.RepairResult` as a dict), or None."""


class CoSimulation:
    """A scenario's episodes, stepped in lockstep.

    Parameters
    ----------
    scenario : Scenario
        What to fly (see :mod:`cosim.scenario`).
    tlog : Path
        Where the link writes its MAVLink telemetry log.
    in_process : bool
        Run the vehicle in this process (no sockets) instead of its own process.
    on_step : callable, optional
        Called after each step (progress bars).
    on_episode : callable, optional
        Called with the :class:`RunResult` so far after each episode (incremental writes).
    """

    def __init__(
        self,
        scenario: Scenario,
        tlog: Path,
        *,
        in_process: bool = False,
        on_step: Callable[[], object] | None = None,
        on_episode: Callable[[RunResult], object] | None = None,
    ) -> None:
        self.scenario = scenario
        self.tlog = tlog
        self.in_process = in_process
        self.on_step = on_step or (lambda: None)
        self.on_episode = on_episode or (lambda result: None)
        self.agent = load_policy(scenario)
        self.reward = reward = policy_reward(scenario)
        self.env = make_env(scenario, reward)
        self.engine = program_engine(scenario, self.agent, reward)
        self.sensing_w = SensorPower().power_w(scenario.world.sensing)
        self.cell_m = scenario.vehicle.cell_size_m
        self.period_s = scenario.vehicle.decision_period_s
        self.stream_s = scenario.vehicle.setpoint_period_s
        self.ticks_per_step = round(self.period_s / self.stream_s)
        self.fixed_latency_s = sensing_latency_s(scenario) + scenario.link.setpoint_latency_s
        #: Whether every decision's latency (this fixed part + an inference latency >= 0)
        #: puts its setpoint after its step's first stream tick: then that tick streams an
        #: earlier decision's setpoint, and is sent before the decision is made.
        self.first_tick_early = math.ceil(round(self.fixed_latency_s / self.stream_s, 9)) >= 1

    def run(self) -> RunResult:
        """Fly every episode; a Ctrl-C ends the run after the episodes already finished."""
        world = self.env.world
        start = setpoint_ned(world.start, self.cell_m)
        result = RunResult(
            [],
            [],
            self.engine.ledger,
            self.engine.digital,
            {},
            0.0,
            policy_name(self.scenario) or self.scenario.policy.checkpoint,
            reward=self.reward,
            policy_sensor_preset=policy_sensor_preset(self.scenario),
            policy_gnss=policy_gnss(self.scenario),
            repair=(
                dataclasses.asdict(self.engine.repair_result)
                if self.engine.repair_result is not None
                else None
            ),
        )
        self.result = result  # what is finished stays reachable if the run fails
        began = time.perf_counter()
        with open_link(self.scenario, start, self.tlog, self.in_process) as link:
            try:
                for episode in range(self.scenario.episodes):
                    steps, summary = self._episode(link, episode, start, result.host_inference_s)
                    result.steps.extend(steps)
                    result.movers.extend(mover_rows(self.env.world, episode, len(steps)))
                    result.episodes.append(summary)
                    result.link_stats = link.stats.as_dict()
                    result.host_time_s = time.perf_counter() - began
                    self.on_episode(result)
            except KeyboardInterrupt:
                result.interrupted = True
        result.host_time_s = time.perf_counter() - began
        return result

    def _episode(
        self,
        link: Any,
        episode: int,
        start: tuple[float, float, float],
        host_inference_s: list[float],
    ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
        env = self.env
        world = env.world
        seed = self.scenario.seed if episode == 0 else None
        obs, info = env.reset(seed=seed)
        stats_before = link.stats.as_dict()
        telemetry = link.reset((*start, 0.0))
        link.arm()
        link.set_guided()
        rows: list[dict[str, Any]] = []
        host_inference = 0.0
        n_ticks = self.ticks_per_step
        streamed = start  # the setpoint the companion streams
        streamed_step = -1  # the decision it came from (-1: the start pose)
        pending: list[_Decision] = []  # decided, not yet streamed

        step_began = time.perf_counter()
        for step in range(self.scenario.max_steps):
            energy_before = telemetry.energy_j
            first_tick = step * n_ticks
            if self.first_tick_early:  # the vehicle flies it while the accelerator runs
                streamed, streamed_step = _streamed_at(
                    first_tick, n_ticks, pending, streamed, streamed_step
                )
                link.begin_step(*streamed)
            t0 = time.perf_counter()
            inference = self.engine.infer(obs)
            host_inference_s.append(time.perf_counter() - t0)
            host_inference += host_inference_s[-1]
            action = int(np.argmax(inference.q))
            cell = env.state.pos  # the flown voxel at the step's start
            target_cell = tuple(p + d for p, d in zip(cell, ACTION_DELTAS[action], strict=True))
            if not world.in_bounds(target_cell):
                target_cell = cell  # the companion never commands out of the airspace
            latency = self.fixed_latency_s + inference.latency_s
            delay = math.ceil(round(latency / self.stream_s, 9))
            if self.first_tick_early and delay < 1:
                raise RuntimeError(f"a decision latency of {latency} s is not > 0")
            decision = _Decision(
                step, action, setpoint_ned(target_cell, self.cell_m), inference, latency, delay
            )
            pending.append(decision)
            crashed = False
            for tick in range(first_tick, first_tick + n_ticks):
                if tick != first_tick or not self.first_tick_early:
                    streamed, streamed_step = _streamed_at(
                        tick, n_ticks, pending, streamed, streamed_step
                    )
                    link.begin_step(*streamed)
                telemetry = link.end_step()
                flown_cell = voxel_of(telemetry.position, self.cell_m)
                if world.in_bounds(flown_cell) and world.occupancy[flown_cell]:
                    crashed = True  # inside a static obstacle: the flight ends here
                    break
            if not telemetry.complete:  # ended between decision-rate reports: ask for them
                telemetry = link.sync()
            obs, reward, terminated, truncated, info = env.step_flown(
                action, world_position(telemetry.position)
            )
            rows.append(self._row(episode, decision, telemetry, energy_before, reward, info))
            self.on_step()
            if terminated or truncated or crashed:
                break
        host_step = (time.perf_counter() - step_began) / max(len(rows), 1)
        # a simulator-only reset: the episode ends in the air and the next one resets the
        # simulation, so the force code (which on a real vehicle stops the motors) is safe here
        link.disarm(force=True)
        return rows, self._summarise(
            episode, rows, link, stats_before, host_step, host_inference / max(len(rows), 1)
        )

    def _row(
        self,
        episode: int,
        decision: _Decision,
        telemetry: Any,
        energy_before_j: float,
        reward: float,
        info: dict[str, Any],
    ) -> dict[str, Any]:
        """The ``steps.csv`` row of a decision and the flight that followed it."""
        target = decision.target
        flown = telemetry.position
        error = [f - t for f, t in zip(flown, target, strict=True)]
        events = info["events"]
        inference = decision.inference
        cell = info["pose"]  # the flown voxel at the step's end
        return {
            "episode": episode, "step": decision.step, "t_s": telemetry.time_boot_ms / 1000,
            "action": decision.action, "x": cell[0], "y": cell[1], "z": cell[2],
            "setpoint_n_m": target[0], "setpoint_e_m": target[1], "setpoint_d_m": target[2],
            "flown_n_m": flown[0], "flown_e_m": flown[1], "flown_d_m": flown[2],
            "tracking_error_m": float(np.linalg.norm(error)),
            "tracking_violation": max(abs(e) for e in error) > 0.5 * self.cell_m,
            "flown_collision": bool(events["collision"]),
            "reward": float(reward), "collision": bool(events["collision"]),
            "boundary": bool(events["boundary"]), "goal": bool(events["goal"]),
            "q_max": float(np.max(inference.q)),
            "decision_latency_s": decision.latency_s,
            "setpoint_delay_s": decision.delay_ticks * self.stream_s,
            "deadline_miss": decision.latency_s > self.period_s,
            "power_w": telemetry.power_w,
            "motion_energy_j": telemetry.energy_j - energy_before_j,
            "sensing_energy_j": self.sensing_w * self.period_s,
            "inference_energy_j": inference.energy_j,
            "inference_latency_s": inference.latency_s,
            "digital_inference_energy_j": inference.digital_energy_j,
            "digital_inference_latency_s": inference.digital_latency_s,
        }  # fmt: skip

    def _summarise(
        self,
        episode: int,
        rows: list[dict[str, Any]],
        link: Any,
        stats_before: dict[str, int],
        host_step_s: float,
        host_inference_s: float,
    ) -> dict[str, Any]:
        cells = [(r["x"], r["y"], r["z"]) for r in rows]
        start = self.env.world.start
        moves = sum(a != b for a, b in zip([start, *cells], cells, strict=False))
        flown = np.array([[r["flown_n_m"], r["flown_e_m"], r["flown_d_m"]] for r in rows])
        start_ned = np.array(setpoint_ned(start, self.cell_m))
        path_m = float(
            np.sum(np.linalg.norm(np.diff(np.vstack([start_ned, flown]), axis=0), axis=1))
        )
        stats = link.stats.as_dict()
        tracking = int(sum(r["tracking_violation"] for r in rows))
        flown_hits = int(sum(r["flown_collision"] for r in rows))
        boundary = int(sum(r["boundary"] for r in rows))
        energy = {
            key: float(sum(r[key] for r in rows))
            for key in (
                "motion_energy_j",
                "sensing_energy_j",
                "inference_energy_j",
                "digital_inference_energy_j",
            )
        }
        latencies = [r["inference_latency_s"] for r in rows]
        return {
            "episode": episode,
            "success": bool(rows and rows[-1]["goal"]),
            "steps": len(rows),
            "path_cells": moves,
            "path_m": path_m,
            "collisions": int(sum(r["collision"] for r in rows)),
            "boundary_violations": boundary,
            "tracking_violations": tracking,
            "flown_collisions": flown_hits,
            "constraint_violations": boundary + tracking + flown_hits,
            "deadline_misses": int(sum(r["deadline_miss"] for r in rows)),
            "mean_decision_latency_s": float(np.mean([r["decision_latency_s"] for r in rows]))
            if rows
            else math.nan,
            **energy,
            "total_energy_j": energy["motion_energy_j"]
            + energy["sensing_energy_j"]
            + energy["inference_energy_j"],
            "mean_inference_latency_s": float(np.mean(latencies)) if rows else math.nan,
            "host_step_time_s": host_step_s,
            "host_inference_time_s": host_inference_s,
            "link_sent": stats["sent"] - stats_before["sent"],
            "link_resent": stats["resent"] - stats_before["resent"],
            "link_lost": stats["lost"] - stats_before["lost"],
            "link_rejected": stats["rejected"] - stats_before["rejected"],
        }
