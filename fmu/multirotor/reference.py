"""An independent pure-Python implementation of the multirotor FMU's equations (readme.md).

It shares no code with the C model: it is written from the readme's equations and evaluates
them in the same order, so the FMU and this reference agree to rounding. ``reference.csv``
beside this file is its output for the reference manoeuvre (:data:`REFERENCE_CASE`);
regenerate it with ``python -m fmu.multirotor.reference`` after changing the model (and the
readme) on purpose; ``reference_disturbed.csv`` is the same manoeuvre under
:data:`DISTURBED_PARAMS` (steady wind, a repeated 1-cosine gust and a thrust loss).
``tests/fmu`` compares the FMU to the CSVs and the CSVs to this module.
"""

from __future__ import annotations

import csv
import math
import os
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

G0 = 9.80665

#: Parameter defaults, equal to the start values in modelDescription.xml.
DEFAULTS: dict[str, float] = {
    "x0": 0.0,
    "y0": 0.0,
    "z0": -10.0,
    "yaw0": 0.0,
    "v_max_xy": 2.0,
    "v_max_z": 1.0,
    "a_max_xy": 2.0,
    "a_max_z": 2.0,
    "yaw_rate_max": math.pi / 2.0,
    "k_pos": 1.0,
    "k_vel": 4.0,
    "k_yaw": 2.0,
    "h_internal": 0.001,
    "mass": 20.0 / G0,
    "air_density": 1.225,
    "rotor_radius": 0.4,
    "rotor_solidity": 0.05,
    "rotor_speed": 300.0,
    "profile_drag_coeff": 0.012,
    "induced_power_factor": 0.1,
    "fuselage_drag_ratio": 0.6,
    "wind_n": 0.0,
    "wind_e": 0.0,
    "wind_d": 0.0,
    "gust_n": 0.0,
    "gust_e": 0.0,
    "gust_d": 0.0,
    "gust_start": 0.0,
    "gust_length": 1.0,
    "gust_repeat": 0.0,
    "drag_coeff": 0.4,
    "thrust_loss": 0.0,
    "thrust_loss_start": 0.0,
    "drag_coeff_z": 0.1,
}

#: Disturbances of the second reference run (``reference_disturbed.csv``): every term on.
DISTURBED_PARAMS: dict[str, float] = {
    "wind_n": -3.0,
    "wind_e": 2.0,
    "wind_d": 0.2,
    "gust_n": 2.0,
    "gust_e": -4.0,
    "gust_d": 0.5,
    "gust_start": 2.05,
    "gust_length": 1.5,
    "gust_repeat": 5.0,
    "thrust_loss": 0.1,
    "thrust_loss_start": 7.0,
}

#: The reference manoeuvre: from (0, 0, -10) m, yaw 0, to this setpoint, sampled every 0.1 s.
REFERENCE_CASE: dict[str, float] = {
    "x_sp": 10.0,
    "y_sp": 5.0,
    "z_sp": -12.0,
    "yaw_sp": math.pi / 2.0,
    "stop_time": 15.0,
    "output_interval": 0.1,
}

COLUMNS = (
    "time", "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az",
    "roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate",
    "power", "energy", "thrust_ratio", "w_n", "w_e", "w_d",
)  # fmt: skip

CSV_PATH = Path(__file__).with_name("reference.csv")
DISTURBED_CSV_PATH = Path(__file__).with_name("reference_disturbed.csv")


def wrap_pi(angle: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a < 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def _limit_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.sqrt(x * x + y * y)
    if n > limit:
        s = limit / n
        return x * s, y * s
    return x, y


def _clamp(v: float, limit: float) -> float:
    return max(-limit, min(limit, v))


def one_minus_cosine(tau: float, length: float) -> float:
    """Shape of the discrete gust, in [0, 1]: ``(1 - cos(pi tau / L)) / 2`` for
    ``0 <= tau <= 2 L``, else 0 (readme.md, "Disturbances")."""
    if tau < 0.0 or tau > 2.0 * length:
        return 0.0
    return 0.5 * (1.0 - math.cos(math.pi * tau / length))


class ReferenceMultirotor:
    """The readme's equations, step by step (slow, clear; for checking the FMU)."""

    def __init__(self, params: Mapping[str, float] | None = None) -> None:
        p = dict(DEFAULTS)
        if params:
            unknown = set(params) - set(p)
            if unknown:
                raise ValueError(f"unknown parameters: {sorted(unknown)}")
            p.update(params)
        self.p = p
        area = math.pi * p["rotor_radius"] ** 2
        rho = p["air_density"]
        tip = p["rotor_speed"] * p["rotor_radius"]
        self.weight = p["mass"] * G0
        self.tip_speed = tip
        self.p0 = p["profile_drag_coeff"] / 8.0 * rho * p["rotor_solidity"] * area * tip * tip * tip
        self.pi = (
            (1.0 + p["induced_power_factor"])
            * self.weight
            * math.sqrt(self.weight)
            / math.sqrt(2.0 * rho * area)
        )
        self.v0 = math.sqrt(self.weight / (2.0 * rho * area))
        self.flat_plate_area = p["fuselage_drag_ratio"] * p["rotor_solidity"] * area
        self.hover_power = self.p0 + self.pi
        self.s = {
            "x": p["x0"], "y": p["y0"], "z": p["z0"], "vx": 0.0, "vy": 0.0, "vz": 0.0,
            "ax": 0.0, "ay": 0.0, "az": 0.0, "roll": 0.0, "pitch": 0.0, "yaw": wrap_pi(p["yaw0"]),
            "roll_rate": 0.0, "pitch_rate": 0.0, "yaw_rate": 0.0,
            "power": self.power(0.0, 0.0, 1.0), "energy": 0.0, "thrust_ratio": 1.0,
        }  # fmt: skip
        self.s.update(zip(("w_n", "w_e", "w_d"), self.air(0.0), strict=True))
        self.command = (0.0, 0.0, 0.0)
        self.n = 0

    def air(self, t: float) -> tuple[float, float, float]:
        """Air velocity (NED) [m/s] at time ``t`` [s]: steady wind plus the gust."""
        p = self.p
        tau = t - p["gust_start"]
        if p["gust_repeat"] > 0.0 and tau > 0.0:
            tau = math.fmod(tau, p["gust_repeat"])
        shape = one_minus_cosine(tau, p["gust_length"])
        return tuple(p[f"wind_{a}"] + shape * p[f"gust_{a}"] for a in "ned")  # type: ignore[return-value]

    def power(self, vh: float, vz: float, kappa: float) -> float:
        """Propulsion power [W] at horizontal airspeed ``vh`` [m/s], vertical air-relative
        velocity ``vz`` (NED) [m/s] and thrust ratio ``kappa`` [-]."""
        v2 = vh * vh
        x = v2 / (2.0 * self.v0 * self.v0 * kappa)
        profile = self.p0 * (1.0 + 3.0 * v2 / (self.tip_speed * self.tip_speed))
        induced = self.pi * kappa * math.sqrt(kappa) / math.sqrt(math.sqrt(1.0 + x * x) + x)
        parasite = 0.5 * self.flat_plate_area * self.p["air_density"] * v2 * vh
        climb = -self.weight * vz if vz < 0.0 else 0.0
        return profile + induced + parasite + climb

    def step(self, setpoint: tuple[float, float, float, float], dt: float) -> dict[str, float]:
        """Advance by ``dt`` (a whole number of internal sub-steps) towards ``setpoint``."""
        p, s = self.p, self.s
        h = p["h_internal"]
        n = round(dt / h)
        if n < 1 or abs(n - dt / h) > 1e-6:
            raise ValueError("dt must be a whole multiple of h_internal")
        x_sp, y_sp, z_sp, yaw_sp = setpoint
        roll0, pitch0, dyaw = s["roll"], s["pitch"], 0.0
        kp, kv = p["k_pos"], p["k_vel"]
        drag = (p["drag_coeff"], p["drag_coeff"], p["drag_coeff_z"])
        for i in range(n):
            t = (self.n + i) * h
            loss = p["thrust_loss"] if t >= p["thrust_loss_start"] else 0.0
            v = (s["vx"], s["vy"], s["vz"])
            vcx, vcy = _limit_norm(kp * (x_sp - s["x"]), kp * (y_sp - s["y"]), p["v_max_xy"])
            vcz = _clamp(kp * (z_sp - s["z"]), p["v_max_z"])
            # velocity error plus the feed-forward of the still-air drag of v, then the limits
            acx, acy = _limit_norm(
                kv * (vcx - v[0]) + drag[0] * v[0],
                kv * (vcy - v[1]) + drag[1] * v[1],
                p["a_max_xy"],
            )
            acz = _clamp(kv * (vcz - v[2]) + drag[2] * v[2], p["a_max_z"])
            wind = self.air(t)
            # a = (1 - f)(a_c - g) + g - D (v - w): the thrust's delivered fraction, rotor drag
            thrust = ((1.0 - loss) * acx, (1.0 - loss) * acy, (1.0 - loss) * (acz - G0))
            ax, ay, az = (
                thrust[j] + (G0 if j == 2 else 0.0) - drag[j] * (v[j] - wind[j]) for j in range(3)
            )
            wn, we, wd = wind
            s["vx"] += ax * h
            s["vy"] += ay * h
            s["vz"] += az * h
            s["x"] += s["vx"] * h
            s["y"] += s["vy"] * h
            s["z"] += s["vz"] * h
            s["ax"], s["ay"], s["az"] = ax, ay, az
            s["w_n"], s["w_e"], s["w_d"] = wn, we, wd
            rate = _clamp(p["k_yaw"] * wrap_pi(yaw_sp - s["yaw"]), p["yaw_rate_max"])
            s["yaw"] = wrap_pi(s["yaw"] + rate * h)
            dyaw += rate * h
            fz = acz - G0
            kappa = (1.0 - loss) * math.sqrt(acx * acx + acy * acy + fz * fz) / G0
            s["thrust_ratio"] = kappa
            vax, vay = s["vx"] - wn, s["vy"] - we  # airspeed
            vh = math.sqrt(vax * vax + vay * vay)
            s["power"] = self.power(vh, s["vz"] - wd, kappa)
            s["energy"] += s["power"] * h
            self.command = (acx, acy, acz)
        self.n += n
        # attitude: the thrust's direction, that of the commanded acceleration
        acx, acy, acz = self.command
        c, sn = math.cos(s["yaw"]), math.sin(s["yaw"])
        a_forward = c * acx + sn * acy
        a_right = -sn * acx + c * acy
        lift = G0 - acz
        s["pitch"] = math.atan2(-a_forward, lift)
        s["roll"] = math.atan2(a_right, math.sqrt(a_forward * a_forward + lift * lift))
        s["roll_rate"] = (s["roll"] - roll0) / dt
        s["pitch_rate"] = (s["pitch"] - pitch0) / dt
        s["yaw_rate"] = dyaw / dt
        return dict(s)


def reference_rows(
    case: Mapping[str, float] = REFERENCE_CASE, params: Mapping[str, float] | None = None
) -> Iterator[dict[str, float]]:
    """The rows of the reference manoeuvre, one per output interval, starting at t = 0."""
    model = ReferenceMultirotor(params)
    dt = case["output_interval"]
    steps = round(case["stop_time"] / dt)
    setpoint = (case["x_sp"], case["y_sp"], case["z_sp"], case["yaw_sp"])
    yield {"time": 0.0, **model.s}
    for k in range(1, steps + 1):
        state = model.step(setpoint, dt)
        yield {"time": k * dt, **state}


def write_csv(
    path: str | os.PathLike[str] = CSV_PATH, params: Mapping[str, float] | None = None
) -> Path:
    """Write the reference manoeuvre (under ``params``) to ``path`` (``%.17g``, so it
    round-trips exactly)."""
    path = Path(path)
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(COLUMNS)
        for row in reference_rows(params=params):
            writer.writerow([f"{row[c]:.17g}" for c in COLUMNS])
    return path


def read_csv(path: str | os.PathLike[str] = CSV_PATH) -> dict[str, list[float]]:
    """The columns of a reference CSV as lists of floats."""
    with Path(path).open(newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    return {c: [float(r[c]) for r in rows] for c in COLUMNS}


if __name__ == "__main__":
    if len(sys.argv) > 1:
        print(write_csv(sys.argv[1]))
    else:
        print(write_csv(CSV_PATH))
        print(write_csv(DISTURBED_CSV_PATH, DISTURBED_PARAMS))
