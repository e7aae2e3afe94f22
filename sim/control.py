"""What a HypoSEA board does every control tick: sample its sensors, watch for faults, and turn
the input mode's setpoint into a motor voltage.

Pure arithmetic on floats, no sockets, no MuJoCo. The firmware's beliefs about the motor
(``FirmwareConstants``) are its own: they need not equal the plant's truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Final

import numpy as np

from backend.hyposea import deflection
from drivers.messages import (
    COUNTS_PER_RAD,
    DEFAULT_MOTOR_RATING_MA,
    PWM_FULL_SCALE,
    BoardConfig,
    Fault,
    InputMode,
)
from sim.actuator import ActuatorState
from sim.errors import SimError

_OVERCURRENT: Final = int(Fault.OVERCURRENT)
_OVERTEMP: Final = int(Fault.OVERTEMP)
_OVERVOLTAGE: Final = int(Fault.OVERVOLTAGE)
_STALL: Final = int(Fault.MOTOR_STALL)
_POSITION: Final = int(InputMode.POSITION)
_SINE: Final = int(InputMode.SINE_BOUNCE)
_TORQUE: Final = int(InputMode.TORQUE)
_PWM: Final = int(InputMode.PWM)
_TWO_PI: Final = 2.0 * math.pi
_NOISE_SAMPLES: Final = 65536
_NOISE_MASK: Final = _NOISE_SAMPLES - 1


@dataclass(frozen=True, slots=True)
class FirmwareConstants:
    """The board's compiled-in beliefs and tunings (see docs/emulator.md for the why)."""

    k_t_nm_per_a: float = 0.3
    """Torque and back-EMF constant the firmware assumes (the panel's K_T)."""
    r_ohm: float = 1.2
    """Winding resistance the current limiter assumes (the motor's datasheet value)."""
    gear_ratio: float = 17.0
    """Rotor-joint ratio N: joint torque = K_T * N * current."""
    current_kp_v_per_a: float = 1.4
    """TORQUE mode current loop P gain: L * 1000 rad/s for a ~160 Hz loop."""
    current_ki_v_per_as: float = 1200.0
    """TORQUE mode current loop I gain: R * 1000 rad/s (the zero cancels the L/R pole)."""
    current_limit_max_ma: int = DEFAULT_MOTOR_RATING_MA
    """Highest Current Limit this build accepts [mA]: its motor's rating (the wire allows
    more, for boards built for a lower-K_T motor; see ``sim.motors``)."""
    velocity_filter_hz: float = 100.0
    """Cut-off of the first-order filter from quick_speed to velocity."""
    current_filter_hz: float = 300.0
    """Cut-off of the first-order filter from real_current to current."""
    current_noise_a: float = 0.01
    """Standard deviation of the current sensor's noise (seeded)."""
    stall_travel_rad: float = 0.5
    """Motor Stall: the rotor moved less than this (0.03 rad at the link) during stall_ms.

    Net travel rather than speed, because a rotor held by the spring at the current limit
    is a current source with almost no damping: it rings at a few rad/s for a long time."""
    stall_current_fraction: float = 0.9
    """Fraction of the current limit that counts as pushing hard for Motor Stall."""
    overcurrent_factor: float = 1.25
    """Overcurrent trips above this multiple of the current limit ..."""
    overcurrent_trip_s: float = 0.002
    """... held for this long."""
    overtemp_clear_margin_c: float = 5.0
    """Overtemp clears only this far below overtemp_c."""
    overvoltage_clear_margin_mv: int = 500
    """Overvoltage clears only this far below overvoltage_mv."""
    deflection_offset: int = 0
    """Added to the measured deflection [counts] (zero: the emulated sensor is calibrated)."""
    firmware_version: int = 1
    """Reported by BOARD_INFO."""
    subscription_s: float = 2.0
    """A sender gets telemetry this long after its last valid datagram."""
    max_subscribers: int = 8
    """At most this many telemetry subscribers; the one heard from longest ago is evicted."""
    command_queue: int = 64
    """COMMANDs waiting for the next control tick; older ones are dropped beyond it."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise SimError(
                    f"firmware constant {f.name} must be a finite number >= 0, got {value!r}"
                )
        for name in (
            "k_t_nm_per_a",
            "r_ohm",
            "gear_ratio",
            "velocity_filter_hz",
            "current_filter_hz",
        ):
            if getattr(self, name) <= 0:
                raise SimError(f"firmware constant {name} must be > 0, got {getattr(self, name)!r}")
        if self.max_subscribers < 1 or self.command_queue < 1:
            raise SimError("max_subscribers and command_queue must be at least 1")


class _ConfigTerms:
    """Numbers a tick derives from the board config, worked out once per config value.

    Each is the exact expression the tick would evaluate (same operands, same order), so a
    cached term is bit for bit what recomputing it would give.
    """

    __slots__ = ("config", "i_lim_a", "oc_a", "span_v", "stall_a")

    def __init__(self, constants: FirmwareConstants, config: BoardConfig) -> None:
        self.config = config
        self.i_lim_a = config.current_limit_ma * 1e-3
        self.oc_a = constants.overcurrent_factor * self.i_lim_a
        self.stall_a = constants.stall_current_fraction * self.i_lim_a
        self.span_v = constants.r_ohm * config.current_limit_ma * 1e-3


class ControlLoop:
    """The per-tick part of the firmware: sensors, fault detectors, controllers, limiter.

    Attributes are the latest samples and outputs, read by the firmware for telemetry.
    """

    def __init__(self, constants: FirmwareConstants, dt_s: float, seed: int = 0) -> None:
        if not dt_s > 0:
            raise SimError(f"control period must be > 0 s, got {dt_s}")
        c = constants
        self._c = c
        self._dt = dt_s
        # A seeded table of sensor noise, cycled: drawing a gaussian per tick costs more than
        # the rest of the sampling. 65536 samples are 33 s at 2 kHz, longer than a 20 s
        # identification recording: a table that repeated within the run (4096 samples
        # repeated every 2 s) made its 0.5 s blocks' noise correlated, which the intervals'
        # error estimate takes to be independent.
        # Drawn by numpy (a list of Python floats is what the tick indexes fastest).
        rng = np.random.default_rng(seed)
        self._noise = rng.normal(0.0, c.current_noise_a, _NOISE_SAMPLES).tolist()
        self._noise_at = 0
        self._a_vel = 1.0 - math.exp(-_TWO_PI * c.velocity_filter_hz * dt_s)
        self._a_cur = 1.0 - math.exp(-_TWO_PI * c.current_filter_hz * dt_s)
        self._oc_trip_ticks = max(1, math.ceil(c.overcurrent_trip_s / dt_s - 1e-9))
        self._stall_travel_counts = c.stall_travel_rad * COUNTS_PER_RAD
        self._stall_from = 0
        self._sampled = False
        self.position = 0
        """Rotor encoder [counts]."""
        self.twin_pos = 0
        """Link encoder [counts]."""
        self.quick_speed = 0.0
        """Rotor speed from the last two encoder samples [counts/s]."""
        self.velocity = 0.0
        """Filtered rotor speed [counts/s]."""
        self.current_raw_a = 0.0
        """Sampled phase current, noise included [A]."""
        self.current_a = 0.0
        """Filtered current [A]."""
        self.temp_c = 25.0
        """Winding temperature [deg C]."""
        self.v_bus_v = 0.0
        """Bus voltage [V]."""
        self.pid_output = 0
        self.pid_error = 0
        self.target_pos = 0
        self.temp_targ_pos = 0
        self.pwm = 0
        """Applied duty [1e-4]."""
        self.bridge_on = False
        self.limited = False
        """The current limiter clamped the voltage this tick."""
        self._pos_integral = 0.0
        self._cur_integral = 0.0
        self._oc_ticks = 0
        self._stall_ticks = 0
        self._terms = _ConfigTerms(c, BoardConfig())

    def _terms_for(self, config: BoardConfig) -> _ConfigTerms:
        # Callers test ``self._terms.config is config`` inline first (the common case).
        self._terms = terms = _ConfigTerms(self._c, config)
        return terms

    def measure(self, state: ActuatorState) -> None:
        """Sample encoders, current, temperature and bus from the plant's state."""
        q_r, _w_r, q_l, _w_l, current, temp, v_bus = state
        position = round(q_r * COUNTS_PER_RAD)
        if self._sampled:
            quick = (position - self.position) / self._dt
        else:
            quick = 0.0
            self._sampled = True
        self.position = position
        self.twin_pos = round(q_l * COUNTS_PER_RAD)
        self.quick_speed = quick
        self.velocity += self._a_vel * (quick - self.velocity)
        self._noise_at = at = (self._noise_at + 1) & _NOISE_MASK
        raw = current + self._noise[at]
        self.current_raw_a = raw
        self.current_a += self._a_cur * (raw - self.current_a)
        self.temp_c = temp
        self.v_bus_v = v_bus

    def deflection_counts(self) -> int:
        """Spring deflection from the two encoders, plus the firmware's offset [counts]."""
        q_e = deflection(
            self.position / COUNTS_PER_RAD, self.twin_pos / COUNTS_PER_RAD, self._c.gear_ratio
        )
        return round(q_e * COUNTS_PER_RAD) + self._c.deflection_offset

    def detect_faults(self, config: BoardConfig) -> int:
        """Fault bits whose trip condition holds this tick."""
        terms = self._terms
        if terms.config is not config:
            terms = self._terms_for(config)
        found = 0
        if abs(self.current_raw_a) > terms.oc_a:
            self._oc_ticks += 1
            if self._oc_ticks >= self._oc_trip_ticks:
                found |= _OVERCURRENT
        else:
            self._oc_ticks = 0
        if self.temp_c >= config.overtemp_c:
            found |= _OVERTEMP
        if self.v_bus_v * 1000.0 >= config.overvoltage_mv:
            found |= _OVERVOLTAGE
        if self.bridge_on and abs(self.current_a) >= terms.stall_a:
            if (
                self._stall_ticks == 0
                or abs(self.position - self._stall_from) > self._stall_travel_counts
            ):
                # Pushing hard but still getting somewhere: the window starts again here.
                self._stall_from = self.position
                self._stall_ticks = 0
            self._stall_ticks += 1
            if self._stall_ticks * self._dt * 1000.0 >= config.stall_ms:
                found |= _STALL
        else:
            self._stall_ticks = 0
        return found

    def persisting_faults(self, config: BoardConfig) -> int:
        """Fault bits whose cause is still present (CLEAR_FAULTS keeps them)."""
        c = self._c
        found = 0
        if self.temp_c >= config.overtemp_c - c.overtemp_clear_margin_c:
            found |= _OVERTEMP
        if self.v_bus_v * 1000.0 >= config.overvoltage_mv - c.overvoltage_clear_margin_mv:
            found |= _OVERVOLTAGE
        # Latching opened the bridge, so no current can flow: only a driven motor persists
        # (the last sample may still show the current that tripped).
        if self.bridge_on and abs(self.current_raw_a) > config.current_limit_ma * 1e-3:
            found |= _OVERCURRENT
        return found

    def reset(self) -> None:
        """Forget integrators and trip timers (on MOVE and on every mode change)."""
        self._pos_integral = 0.0
        self._cur_integral = 0.0
        self._oc_ticks = 0
        self._stall_ticks = 0

    def off(self) -> None:
        """Bridge off: no output this tick."""
        self.bridge_on = False
        self.limited = False
        self.pwm = 0
        self.pid_output = 0
        self.pid_error = 0
        self.target_pos = self.position
        self.temp_targ_pos = self.position

    def run(
        self,
        mode: int,
        config: BoardConfig,
        req_target: int,
        torque_nm: float,
        pwm_offset: int,
        mode_time_s: float,
    ) -> float | None:
        """The motor voltage for this tick in ``mode`` (None: bridge off).

        ``mode_time_s`` is the time since the mode was entered (the sine's phase).
        """
        c = self._c
        terms = self._terms
        if terms.config is not config:
            terms = self._terms_for(config)
        bus = self.v_bus_v if self.v_bus_v > 1.0 else 1.0
        position = self.position
        # Back-EMF from the latest encoder difference: the filtered speed lags too much.
        emf = c.k_t_nm_per_a * self.quick_speed / COUNTS_PER_RAD
        span = terms.span_v
        if mode in (_POSITION, _SINE):
            if mode == _SINE:
                phase = _TWO_PI * mode_time_s / (config.sine_period_ms * 1e-3)
                temp_targ = round(req_target + config.sine_amplitude * math.sin(phase))
            else:
                temp_targ = req_target
            low = config.min_position
            high = config.max_position
            target = temp_targ if low <= temp_targ <= high else (low if temp_targ < low else high)
            err = target - position
            integral = self._pos_integral + err * self._dt
            out = (
                config.pos_p_gain * err
                + config.pos_i_gain * integral
                # Derivative on the measured (filtered) speed: no kick when the target steps.
                - config.pos_d_gain * self.velocity
            ) * 1e-6 + pwm_offset
            saturated = not -PWM_FULL_SCALE <= out <= PWM_FULL_SCALE
            if saturated:
                out = math.copysign(PWM_FULL_SCALE, out)
            v = out / PWM_FULL_SCALE * bus
            limited = not emf - span <= v <= emf + span
            if limited:
                v = emf + span if v > emf else emf - span
            if not (saturated or limited):
                self._pos_integral = integral
            self.pid_output = round(out)
            self.pid_error = err
            self.target_pos = target
            self.temp_targ_pos = temp_targ
        elif mode == _TORQUE:
            i_lim = terms.i_lim_a
            i_ref = torque_nm / (c.k_t_nm_per_a * c.gear_ratio)
            clipped = not -i_lim <= i_ref <= i_lim
            if clipped:
                i_ref = math.copysign(i_lim, i_ref)
            e = i_ref - self.current_raw_a
            integral = self._cur_integral + e * self._dt
            # Feedforward R i + K_T w, then PI on the current error.
            v = c.r_ohm * i_ref + emf + c.current_kp_v_per_a * e + c.current_ki_v_per_as * integral
            self.pid_output = round(min(max(v / bus, -1.0), 1.0) * PWM_FULL_SCALE)
            limited = not emf - span <= v <= emf + span
            if limited:
                v = emf + span if v > emf else emf - span
            saturated = not -bus <= v <= bus
            if not (saturated or limited):
                self._cur_integral = integral
            limited = limited or clipped
            self.pid_error = 0
            self.target_pos = position
            self.temp_targ_pos = position
        elif mode == _PWM:
            # Open loop: no limiter (Overcurrent still watches the current).
            v = pwm_offset / PWM_FULL_SCALE * bus
            limited = False
            self.pid_output = pwm_offset
            self.pid_error = 0
            self.target_pos = position
            self.temp_targ_pos = position
        else:
            self.off()
            return None
        if v > bus:
            v = bus
        elif v < -bus:
            v = -bus
        self.bridge_on = True
        self.limited = limited
        self.pwm = round(v / bus * PWM_FULL_SCALE)
        return v
