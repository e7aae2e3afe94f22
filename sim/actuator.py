"""The seam between emulated boards and any plant, and the HypoSEA physics every plant shares.

A plant (the bench, later the JIMI leg or the test stand) is a MuJoCo model with one rotor
and one link joint per actuator. It exposes the measured state of each actuator and takes
each board's motor voltage (or "bridge off") before one step of dt. ``HypoSeaDrive`` holds
the electrical side of one actuator (current, winding temperature, supply bus) and the
spring torque, so that a new plant only has to map joints, not re-derive physics.
"""

from __future__ import annotations

import math
from typing import Final, NamedTuple, Protocol

from backend.hyposea import (
    HypoSeaParams,
    deflection,
    motor_current_step,
    spring_torque,
    winding_temp_step,
)

#: Stiffness of the spring mechanism's end stop beyond +-max_deflection_rad [Nm/rad].
#: Stiff next to the ~70 Nm/rad of the spring at its stroke end, yet stable at 2 kHz: on the
#: rotor it is 2000 / 17^2 = 6.9 Nm/rad against 2.5e-5 kg m^2, omega * dt = 0.26.
DEFLECTION_STOP_NM_PER_RAD: Final = 2000.0
#: Damping of the end stop while it is engaged [Nm s/rad], so the rotor does not bounce.
DEFLECTION_STOP_NMS_PER_RAD: Final = 2.0


class ActuatorState(NamedTuple):
    """What the sensors of one actuator see at the start of a step (SI units).

    A tuple rather than a dataclass: every board builds one per physics step.
    """

    q_r_rad: float
    """Rotor (motor shaft) angle."""
    w_r_rad_s: float
    """Rotor speed (truth, for tests; the firmware differentiates its encoder)."""
    q_l_rad: float
    """Link angle."""
    w_l_rad_s: float
    """Link speed (truth, for tests)."""
    current_a: float
    """Motor current."""
    temp_c: float
    """Winding temperature."""
    v_bus_v: float
    """Supply bus voltage at the board."""


class Plant(Protocol):
    """What the emulator needs from a plant: sense, drive, step."""

    @property
    def dt(self) -> float:
        """The physics step [s]."""
        ...

    @property
    def time_s(self) -> float:
        """Simulated time since the plant was built [s]."""
        ...

    @property
    def actuator_count(self) -> int:
        """Number of HypoSEA actuators, one board each."""
        ...

    def sense(self, index: int) -> ActuatorState:
        """The state of actuator ``index`` now."""
        ...

    def drive(self, index: int, voltage_v: float | None) -> None:
        """Set the motor voltage of actuator ``index`` for the next step; None = bridge off."""
        ...

    def step(self) -> None:
        """Advance every actuator and the mechanics by dt."""
        ...


class HypoSeaDrive:
    """Electrics, temperature and spring of one HypoSEA; the mechanics live in the plant.

    Bridge off means open circuit: no current flows whatever the back-EMF (the emulator
    ignores the body diodes that a real bridge conducts through above the bus voltage).
    """

    __slots__ = (
        "_duty",
        "_k",
        "_max",
        "_n",
        "_p",
        "_pre",
        "_r",
        "_supply_r",
        "_supply_v",
        "current_a",
        "temp_c",
        "v_bus_v",
        "voltage_v",
    )

    def __init__(self, params: HypoSeaParams) -> None:
        self._p = params
        # The spring's constants, read every step (the parameters are frozen).
        self._n = params.gear_ratio
        self._k = params.spring_k_n_per_m
        self._r = params.spring_r_m
        self._pre = params.pretension_m
        self._max = params.max_deflection_rad
        self._supply_v = params.supply_v
        self._supply_r = params.supply_r_ohm
        self.current_a = 0.0
        """Motor current [A]."""
        self.temp_c = params.ambient_c
        """Winding temperature [deg C]."""
        self.v_bus_v = params.supply_v
        """Bus voltage at the board [V]."""
        self.voltage_v: float | None = None
        """Applied motor voltage [V], None with the bridge off."""
        self._duty = 0.0

    @property
    def params(self) -> HypoSeaParams:
        """The true parameters of this actuator."""
        return self._p

    @property
    def duty(self) -> float:
        """The duty the bridge applies, voltage over the bus it was set against [-1, 1]
        (0 with the bridge off)."""
        return self._duty

    def set_voltage(self, voltage_v: float | None) -> None:
        """Apply a motor voltage (limited to the bus) or open the bridge (None)."""
        if voltage_v is None or not math.isfinite(voltage_v):
            # An open circuit carries no current from the instant it opens: no motor torque
            # over the step either (the plant applies the current it finds at the step start).
            self.voltage_v = None
            self._duty = 0.0
            self.current_a = 0.0
            return
        bus = self.v_bus_v
        v = voltage_v if -bus <= voltage_v <= bus else (bus if voltage_v > bus else -bus)
        self.voltage_v = v
        self._duty = v / bus

    def spring_torque_nm(self, q_r: float, q_l: float, w_r: float, w_l: float) -> float:
        """Torque of the spring on the link (and, divided by N, against the rotor) [Nm]."""
        n = self._n
        q_e = deflection(q_r, q_l, n)
        tau = spring_torque(q_e, self._k, self._r, self._pre)
        over = abs(q_e) - self._max
        if over > 0.0:
            # The mechanism's end stop: a stiff, damped wall beyond the 48 mm stroke.
            # Damping acts on the speed into the wall; a wall pushes, it never pulls.
            into = math.copysign(w_r / n - w_l, q_e)
            wall = DEFLECTION_STOP_NM_PER_RAD * over + DEFLECTION_STOP_NMS_PER_RAD * into
            if wall > 0.0:
                tau += math.copysign(wall, q_e)
        return tau

    def advance(self, w_r: float, dt: float) -> float:
        """Advance current, temperature and bus by dt at rotor speed w_r; return the current.

        ``w_r`` is the rotor's speed over the step just taken (the plant calls this after
        its mechanical step, whose motor torque was the current before it): current and
        angles of one sample then belong to one instant (``SeaPlant.step``).
        """
        p = self._p
        if self.voltage_v is None:
            i = 0.0
        else:
            i = motor_current_step(self.current_a, self.voltage_v, w_r, dt, p)
        self.current_a = i
        self.temp_c = winding_temp_step(self.temp_c, i, dt, p)
        # Supply current is duty * motor current; a negative one (regeneration) raises the bus.
        self.v_bus_v = self._supply_v - self._supply_r * self._duty * i
        return i
