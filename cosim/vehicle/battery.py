"""The propulsion battery behind the vehicle's SYS_STATUS and BATTERY_STATUS."""

from __future__ import annotations

import math
from dataclasses import dataclass

from memcosim.checks import POSITIVE, check


@dataclass(frozen=True)
class Battery:
    """The propulsion battery behind SYS_STATUS and BATTERY_STATUS (all SI units).

    Defaults: a 4S 5000 mAh LiPo, the battery Holybro specifies for its X500 V2 frame (the
    PX4 reference quadrotor); ``v_cell_charged`` / ``v_cell_empty`` are PX4's BAT1_V_CHARGED
    and BAT1_V_EMPTY defaults, ``v_cell_nominal`` the LiPo nominal cell voltage, which only
    sizes the capacity. The FMU's power P [W] is the rotors' aerodynamic (shaft) power
    (Zeng, Xu & Zhang 2019, docs/fmu.md); ``drive_efficiency`` η turns it into the power
    drawn from the battery, P / η. Its default, 1, is an ideal motor and ESC (no loss), not a
    measured figure: the battery figures are then lower bounds. Only propulsion is drawn
    (avionics and sensors are not). With E the FMU's propulsion energy [J]:

        E_bat = cells · v_cell_nominal · capacity_ah · 3600    usable energy [J]
        E_d = E / η                                             energy drawn [J]
        soc = max(0, 1 - E_d / E_bat)                           state of charge [-]
        V = cells · (v_cell_empty + soc · (v_cell_charged - v_cell_empty))   [V]
        I = (P / η) / V                                         current [A]

    (PX4's own voltage-based estimate read backwards: a linear cell curve, no sag). The
    charge drawn is Q = ∫ I dt = ∫ dE_d / V(E_d), which depends on E_d alone because V does;
    with V_full = cells · v_cell_charged and ΔV = cells · (v_cell_charged - v_cell_empty),
    V = V_full - ΔV · E_d / E_bat while soc > 0, so

        Q = (E_bat / ΔV) · ln(V_full / V)                       for E_d ≤ E_bat   [C]
        Q = (E_bat / ΔV) · ln(V_full / V_empty) + (E_d - E_bat) / V_empty   beyond.
    """

    cells: int = 4
    capacity_ah: float = 5.0
    v_cell_nominal: float = 3.7
    v_cell_charged: float = 4.05
    v_cell_empty: float = 3.6
    drive_efficiency: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.cells, int) or self.cells < 1:
            raise ValueError(f"cells must be an integer >= 1, got {self.cells!r}")
        for name in ("capacity_ah", "v_cell_nominal", "v_cell_charged", "v_cell_empty"):
            check(name, getattr(self, name), POSITIVE)
        if not self.v_cell_empty < self.v_cell_charged:
            raise ValueError("v_cell_empty must be below v_cell_charged")
        eta = check("drive_efficiency", self.drive_efficiency, POSITIVE)
        if eta > 1.0:
            raise ValueError(f"drive_efficiency must be in (0, 1], got {eta}")

    @property
    def energy_j(self) -> float:
        """E_bat, the usable energy [J]."""
        return self.cells * self.v_cell_nominal * self.capacity_ah * 3600.0

    def state(self, energy_j: float, power_w: float) -> tuple[float, float, float, float]:
        """(soc [-], voltage [V], current [A], charge drawn [C]) after the propulsion energy
        ``energy_j`` [J], drawing the propulsion power ``power_w`` [W] now."""
        drawn = energy_j / self.drive_efficiency
        e_bat = self.energy_j
        soc = max(0.0, 1.0 - drawn / e_bat)
        v_full = self.cells * self.v_cell_charged
        v_empty = self.cells * self.v_cell_empty
        volts = v_empty + soc * (v_full - v_empty)
        scale = e_bat / (v_full - v_empty)  # [C]: E_bat / ΔV
        coulombs = scale * math.log(v_full / volts) + max(0.0, drawn - e_bat) / v_empty
        return soc, volts, power_w / self.drive_efficiency / volts, coulombs
