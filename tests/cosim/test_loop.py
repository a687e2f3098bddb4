"""The closed loop: the world follows the flown vehicle, decisions take modelled time.

Untrained checkpoint (as in test_run): the flight's quality is irrelevant, its coupling is not.
"""

import json
import math

import pandas as pd
import pytest

from cosim.master import sensing_latency_s, setpoint_ned, voxel_of
from cosim.mavlink import dialect, read_tlog
from cosim.run import main
from cosim.scenario import parse


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from nav.agents import DQNAgent
    from nav.env import UAVGridEnv

    path = tmp_path_factory.mktemp("policy") / "untrained"
    DQNAgent.for_env(UAVGridEnv(), seed=0).save(path)
    return path.with_suffix(".pt")


def scenario_text(checkpoint, **tables):
    lines = [
        'name = "loop"', "episodes = 1", "max_steps = 10", "seed = 5",
        "[world]", 'dynamic = "table7"', "[policy]", f'checkpoint = "{checkpoint}"',
        "[link]", 'vehicle = "in_process"',
    ]  # fmt: skip
    for table, body in tables.items():
        if table == "link":
            lines.append(body)
        else:
            lines += [f"[{table}]", body]
    return "\n".join(lines) + "\n"


def fly(tmp_path, checkpoint, name="out", **tables):
    path = tmp_path / f"{name}.toml"
    path.write_text(scenario_text(checkpoint, **tables))
    out = tmp_path / name
    assert main([str(path), "--out", str(out), "--quiet"]) == 0
    return out, pd.read_csv(out / "steps.csv"), json.loads((out / "summary.json").read_text())


@pytest.mark.needs_gcc
def test_the_world_follows_the_flown_voxel_not_the_command(tmp_path, checkpoint):
    # a sluggish position loop: the vehicle cannot reach the commanded cell in one period
    _out, steps, _ = fly(tmp_path, checkpoint, vehicle="k_pos = 0.3")
    flown = [voxel_of((r.flown_n_m, r.flown_e_m, r.flown_d_m), 1.0) for r in steps.itertuples()]
    commanded = [
        voxel_of((r.setpoint_n_m, r.setpoint_e_m, r.setpoint_d_m), 1.0) for r in steps.itertuples()
    ]
    assert [(r.x, r.y, r.z) for r in steps.itertuples()] == flown
    assert any(f != c for f, c in zip(flown, commanded, strict=True))
    # each command is one cell from the flown voxel the step started in
    start = (0, 31, 2)
    begins = [start, *flown[:-1]]
    for begin, target in zip(begins, commanded, strict=True):
        assert sum(abs(a - b) for a, b in zip(begin, target, strict=True)) <= 1


def test_gps_and_imu_sample_the_flown_state():
    from nav.env import UAVGridEnv

    env = UAVGridEnv(max_episode_steps=None)
    seen = {}
    imu, gps = env.suite.imu.measure, env.suite.gps.measure
    env.suite.imu.measure = lambda delta, *a: (seen.__setitem__("imu", delta), imu(delta, *a))[1]
    env.suite.gps.measure = lambda pos, *a: (seen.__setitem__("gps", pos), gps(pos, *a))[1]
    env.reset(seed=0)
    # commanded: right (+x) one cell; flown: 0.3 m east and 0.2 m up of the start centre
    _, _, _, _, info = env.step_flown(3, (0.8, 31.5, 2.7))
    assert info["pose"] == (0, 31, 2)  # the flown voxel, not the commanded (1, 31, 2)
    assert list(seen["gps"]) == pytest.approx([0.8, 31.5, 2.7])
    assert list(seen["imu"]) == pytest.approx([0.3, 0.0, 0.2])
    _, _, _, _, info = env.step_flown(3, (1.6, 31.4, 2.6))
    assert info["pose"] == (1, 31, 2)
    assert list(seen["imu"]) == pytest.approx([0.8, -0.1, -0.1])


def test_a_flown_position_inside_an_obstacle_is_a_collision(checkpoint):
    from nav.env import UAVGridEnv

    env = UAVGridEnv(dynamic=True, max_episode_steps=None)
    env.reset(seed=0)
    world = env.world
    x, y, z = next(
        (x, y, world.flight_level)
        for x in range(world.shape[0])
        for y in range(world.shape[1])
        if world.occupancy[x, y, world.flight_level]
    )
    _, _, terminated, _, info = env.step_flown(0, (x + 0.5, y + 0.5, z + 0.5))
    assert terminated and info["events"]["collision_static"] and info["pose"] == (x, y, z)
    env.reset(seed=0)
    mover = tuple(int(v) for v in world.dynamic_positions(1)[0])
    _, _, terminated, _, info = env.step_flown(0, (mover[0] + 0.5, mover[1] + 0.5, 2.5))
    assert terminated and info["events"]["collision_dynamic"]


def test_standalone_step_is_unchanged_by_the_flown_api():
    from nav.env import UAVGridEnv

    a, b = UAVGridEnv(dynamic=True), UAVGridEnv(dynamic=True)
    a.reset(seed=1)
    b.reset(seed=1)
    for action in (3, 3, 1, 4, 3):
        oa, ra, *_ = a.step(action)
        pos = [(v + 0.5) for v in b.state.pos]
        delta = ((0, 1, 0), (0, -1, 0), (-1, 0, 0), (1, 0, 0), (0, 0, 1), (0, 0, -1))[action]
        ob, rb, *_ = b.step_flown(action, [p + d for p, d in zip(pos, delta, strict=True)])
        assert (oa == ob).all() and ra == rb  # flying exactly to the centre is the grid step


def _setpoints_by_tick(out):
    """The NED target streamed at each tick of the run, in order: the setpoints sent after
    the switch to OFFBOARD (the one the link streams before it, as PX4 requires, is not a
    tick)."""
    ticks, offboard = [], False
    for m in read_tlog(out / "flight.tlog"):
        if m.get_type() == "COMMAND_LONG" and m.command == dialect.MAV_CMD_DO_SET_MODE:
            offboard = True
        elif m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and offboard:
            ticks.append((m.x, m.y, m.z))
    return ticks


@pytest.mark.needs_gcc
def test_decision_latency_delays_the_setpoint_by_whole_stream_ticks(tmp_path, checkpoint):
    out, steps, summary = fly(tmp_path, checkpoint)
    scenario = parse(scenario_text(checkpoint))
    latency = sensing_latency_s(scenario) + scenario.link.setpoint_latency_s
    assert steps.decision_latency_s.to_numpy() == pytest.approx(
        latency + steps.inference_latency_s.to_numpy(), rel=1e-12
    )
    delay = math.ceil(latency / 0.25)  # 0.1 s LiDAR + fusion + link: the second tick
    assert delay == 1 and (steps.setpoint_delay_s == 0.25).all()
    assert summary["deadline_misses"] == 0 and not steps.deadline_miss.any()
    streamed = _setpoints_by_tick(out)
    start = setpoint_ned((0, 31, 2), 1.0)
    previous = [
        start,
        *[(r.setpoint_n_m, r.setpoint_e_m, r.setpoint_d_m) for r in steps.itertuples()],
    ]
    for k, row in enumerate(steps.itertuples()):
        ticks = streamed[4 * k : 4 * k + 4]
        # the first tick still streams the previous decision's setpoint, then the new one
        assert ticks[0] == pytest.approx(previous[k], abs=1e-5)
        target = (row.setpoint_n_m, row.setpoint_e_m, row.setpoint_d_m)
        assert all(t == pytest.approx(target, abs=1e-5) for t in ticks[1 : len(ticks)])


@pytest.mark.needs_gcc
def test_a_platform_slower_than_the_decision_period_misses_deadlines(
    tmp_path, checkpoint, monkeypatch
):
    from cosim.inference import QEngine

    infer = QEngine.infer

    def slow(self, obs):  # a platform whose modelled inference takes 1.2 s
        import dataclasses

        return dataclasses.replace(infer(self, obs), latency_s=1.2)

    monkeypatch.setattr(QEngine, "infer", slow)
    out, steps, summary = fly(tmp_path, checkpoint, name="slow")
    assert steps.deadline_miss.all() and summary["deadline_misses"] == len(steps)
    assert (steps.setpoint_delay_s == 1.5).all()  # 1.2 + 0.1 + ...: the 7th tick, next period
    streamed = _setpoints_by_tick(out)
    start = setpoint_ned((0, 31, 2), 1.0)
    # the whole first period streams the start pose: decision 0 lands in the second period
    assert all(t == pytest.approx(start, abs=1e-5) for t in streamed[:6])
    first = steps.iloc[0]
    assert streamed[6] == pytest.approx(
        (first.setpoint_n_m, first.setpoint_e_m, first.setpoint_d_m), abs=1e-5
    )


@pytest.mark.needs_gcc
def test_period_and_stream_fields_set_the_lockstep(tmp_path, checkpoint):
    vehicle = (
        "decision_period_s = 0.5\nsetpoint_period_s = 0.1\nv_max_xy_mps = 4.0\nv_max_z_mps = 2.0"
    )
    out, steps, _ = fly(tmp_path, checkpoint, name="fast", vehicle=vehicle)
    through = ~steps.flown_collision
    assert (steps.t_s[through] == (steps.step[through] + 1) * 0.5).all()
    ticks = round(steps.t_s.max() / 0.1)
    assert len(_setpoints_by_tick(out)) == ticks
    assert list(steps.setpoint_delay_s) == pytest.approx([0.2] * len(steps))  # tick 2


@pytest.mark.needs_gcc
def test_under_wind_the_flown_voxel_leaves_the_commanded_one_and_the_world_follows(
    tmp_path, checkpoint
):
    """A 6 m/s southward air flow (wind_north = -6) holds the vehicle c w / (k_pos k_vel) =
    0.4 × 6 / (1 × 4) = 0.6 m south of a setpoint once settled: in the cell south of it (the
    drag, 2.4 m/s², is within the 3 m/s² the controller may command)."""
    runs = {}
    for name, wind in (("calm", 0.0), ("windy", -6.0)):
        vehicle = f"k_pos = 1.0\nwind_north_mps = {wind}"
        _out, steps, _ = fly(tmp_path, checkpoint, name=name, vehicle=vehicle)
        flown = [voxel_of((r.flown_n_m, r.flown_e_m, r.flown_d_m), 1.0) for r in steps.itertuples()]
        commanded = [
            voxel_of((r.setpoint_n_m, r.setpoint_e_m, r.setpoint_d_m), 1.0)
            for r in steps.itertuples()
        ]
        assert [(r.x, r.y, r.z) for r in steps.itertuples()] == flown  # the world follows
        south = [f[1] < c[1] for f, c in zip(flown, commanded, strict=True)]
        runs[name] = (sum(south), (steps.flown_n_m - steps.setpoint_n_m).mean())
    (calm_south, calm_offset), (windy_south, windy_offset) = runs["calm"], runs["windy"]
    assert windy_south > calm_south
    assert windy_offset < calm_offset - 0.3


def _fly_bundled(tmp_path, name, **vehicle):
    import dataclasses

    from cosim.master import CoSimulation
    from cosim.scenario import load_scenario

    scenario = load_scenario(name)
    scenario = dataclasses.replace(
        scenario,
        episodes=1,
        max_steps=8,
        link=dataclasses.replace(scenario.link, vehicle="in_process"),
        vehicle=dataclasses.replace(scenario.vehicle, **vehicle),
    )
    sim = CoSimulation(scenario, tmp_path / f"{name}-{len(vehicle)}.tlog", in_process=True)
    result = sim.run()
    assert result.error is None and len(result.steps) >= 1
    return sim, pd.DataFrame(result.steps)


@pytest.mark.needs_gcc
def test_the_bundled_crossing_scenario_flies_its_movers(tmp_path):
    """The co-simulated world has the scenario's movers, and they cross the static optimum:
    each is in one of its cells at the step a drone flying it is there (phase 0), so flying
    it collides."""
    from nav.planners import astar
    from nav.world import static_optimum_meets

    sim, _ = _fly_bundled(tmp_path, "crossing")
    world = sim.env.world
    assert [o.name for o in world.dynamic_obstacles] == ["c1", "c2", "c3"]
    path = astar(world.occupancy, world.start, world.goal)
    for i in range(3):
        assert any(
            tuple(world.dynamic_positions(k)[i]) == path[k][:2] for k in range(1, len(path))
        ), f"mover {i} never meets the static optimum"
    assert static_optimum_meets(world)[1] is not None


@pytest.mark.needs_gcc
def test_the_bundled_gusty_scenario_flies_in_its_breeze(tmp_path):
    """Its 4 m/s air towards the east holds the vehicle c w / (k_pos k_vel) = 0.4 × 4 / 8 =
    0.2 m east of its setpoints once settled; in calm air it lags them (moving east)."""
    _, windy = _fly_bundled(tmp_path, "gusty")
    _, calm = _fly_bundled(tmp_path, "gusty", wind_east_mps=0.0, gust_east_mps=0.0)
    offset = {k: (s.flown_e_m - s.setpoint_e_m).mean() for k, s in (("w", windy), ("c", calm))}
    assert offset["w"] > offset["c"] + 0.1


@pytest.mark.needs_gcc
def test_a_flight_on_the_realistic_sensors_follows_the_flown_state_and_says_so(
    tmp_path, checkpoint
):
    """The realistic preset in the closed loop: the world follows the flown voxel, and
    summary.json records the flown preset, receiver and degradations beside the untrained
    policy's preset and receiver (table1, which has no receiver)."""
    degraded = 'preset = "realistic"\n[[sensors.degradation]]\nkind = "gps_drift"\n'
    degraded += "start_step = 1\nend_step = 2\nmagnitude = 0.5"
    _out, steps, summary = fly(tmp_path, checkpoint, sensors=degraded)
    flown = [voxel_of((r.flown_n_m, r.flown_e_m, r.flown_d_m), 1.0) for r in steps.itertuples()]
    assert [(r.x, r.y, r.z) for r in steps.itertuples()] == flown
    assert (summary["sensor_preset"], summary["policy_sensor_preset"]) == ("realistic", "table1")
    assert (summary["gnss"], summary["policy_gnss"]) == ("consumer", None)  # table1: no receiver
    assert summary["degradations"] == "gps_drift 1-2 (0.5)"


@pytest.mark.needs_gcc
def test_a_crash_between_decision_rate_reports_reads_that_tick_in_full(
    tmp_path, checkpoint, monkeypatch
):
    """The master streams power and energy once a decision (``telemetry_intervals``); a step
    cut short by a crash at a stream tick asks for the whole bundle there, so its row is the
    one the vehicle streaming every part every tick gives."""
    import cosim.master as master
    from cosim.master import CoSimulation

    decision_rate = master.telemetry_intervals
    every_tick = {mid: 0.0 for mid in decision_rate(parse(scenario_text(checkpoint)))}
    rows = {}
    for name, intervals in (("decision", decision_rate), ("every", lambda s: every_tick)):
        monkeypatch.setattr(master, "telemetry_intervals", intervals)
        sim = CoSimulation(parse(scenario_text(checkpoint)), tmp_path / f"{name}.tlog")
        world = sim.env.world
        x, y, z = world.start
        walls = world.occupancy.copy()  # every neighbour of the start is an obstacle
        for dx, dy, dz in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            if world.in_bounds((x + dx, y + dy, z + dz)):
                walls[x + dx, y + dy, z + dz] = True
        world.occupancy = walls
        result = sim.run()
        rows[name] = result.steps
        requests = [
            m
            for m in read_tlog(tmp_path / f"{name}.tlog")
            if m.get_type() == "COMMAND_LONG" and m.command == dialect.MAV_CMD_REQUEST_MESSAGE
        ]
        rows[name + " requests"] = len(requests)
    crash = rows["decision"][-1]
    assert crash["collision"] and crash["t_s"] % 1.0 != 0  # inside a step, at a stream tick
    assert rows["decision"] == rows["every"]
    assert rows["decision requests"] == rows["every requests"] + 1  # the crash tick's bundle


@pytest.mark.needs_gcc
@pytest.mark.parametrize("lidar_latency_s", [0.1, 1.3])  # setpoint at tick 1; a deadline miss
def test_the_first_tick_sent_before_the_decision_changes_nothing(
    tmp_path, checkpoint, lidar_latency_s
):
    """With a fixed latency > 0 the master sends each step's first stream tick before it
    decides (the vehicle flies it while the accelerator runs); the rows and the setpoints
    streamed are those of deciding first."""
    from cosim.master import CoSimulation

    text = scenario_text(checkpoint, sensors=f"lidar_latency_s = {lidar_latency_s}")
    flown = {}
    for early in (True, False):
        sim = CoSimulation(parse(text), tmp_path / f"{early}.tlog")
        assert sim.first_tick_early
        sim.first_tick_early = early
        result = sim.run()
        setpoints = [
            (m.time_boot_ms, m.x, m.y, m.z)
            for m in read_tlog(tmp_path / f"{early}.tlog")
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        ]
        flown[early] = (result.steps, setpoints)
    assert flown[True] == flown[False]
    assert len({s[1:] for s in flown[True][1]}) > 2  # the stream changed course
    assert any(r["deadline_miss"] for r in flown[True][0]) == (lidar_latency_s > 1.0)
