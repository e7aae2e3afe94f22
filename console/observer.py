"""The HypoSEA observer in the console: its flows per board, its JSON, and its setpoints.

Per board the graph holds ``<board>.observer_params`` (a source: the belief, swapped as a
whole when the operator applies new parameters), ``<board>.observer`` (``Estimate`` of every
telemetry frame, inline) and ``<board>.power`` (``PowerTerms`` of every estimate, inline).
The filter keeps state between frames, so the observer flow's function is a small object
(``ObserverStage``) that starts a fresh ``HypoSeaObserver`` whenever the belief changes.
The panel's torque Mode is ``<board>.deflection_servo`` (``DeflectionServo``, 100 Hz) on the
goal deflection ``<board>.deflection_goal`` (a source, None when off).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any, Final

from backend.hyposea import (
    ModelError,
    spring_deflection,
    spring_peak_deflection,
    spring_torque,
)
from backend.observer import (
    Estimate,
    HypoSeaObserver,
    ObserverError,
    ObserverParams,
    ObserverTuning,
    PowerTerms,
)
from console.errors import ConsoleError
from drivers.client import TelemetryFrame
from drivers.messages import COUNTS_PER_RAD

#: A gap longer than this restarts the filter (Enable Bcast was off, the link dropped out).
_MAX_GAP_S: Final = 0.5
_MAX_GAP_FRAMES: Final = 1000
#: Frames over which the board's broadcast period is measured (2 s at 2 kHz).
_PERIOD_WINDOW: Final = 4096
#: Frames a fresh measurement needs before it replaces the period in use.
_PERIOD_MIN_FRAMES: Final = 1024
#: One clock advance longer than this many periods (plus the slack below) is a jump of the
#: board's clock, not a late frame: the emulator resyncing after 50 ms behind, a stall.
_JUMP_PERIODS: Final = 10
_JUMP_SLACK_US: Final = 40_000
#: Measured over configured period within which the configured one is used.
_AGREE: Final = (0.6, 1.8)


@dataclass(frozen=True, slots=True)
class Label:
    """How the panel names one value."""

    key: str
    label: str
    unit: str


#: The panel's observer parameters, in the seed's order (names of ``ObserverParams``).
PARAM_LABELS: Final = (
    Label("deflection_offset", "Deflection Offset", "counts"),
    Label("position_offset", "Position Offset", "counts"),
    Label("g1_reduction", "G1 Reduction", ""),
    Label("g2_reduction", "G2 Reduction", ""),
    Label("k_t", "K_T Torque", "Nm/A"),
    Label("l_m", "L_m Inductance", "H"),
    Label("r_m", "R_m Resistance", "Ω"),
    Label("j_r", "J_r Inertia", "kg m²"),
    Label("j_l", "J_l Inertia", "kg m²"),
    Label("b_r", "b_r Visc. Fric.", "Nm s/rad"),
    Label("b_l", "b_l Visc. Fric.", "Nm s/rad"),
    Label("l_l", "l_l CoM Length", "m"),
    Label("m_l", "m_l Mass", "kg"),
    Label("k_e", "K_e Spring", "N/m"),
    Label("r", "r Radius", "m"),
    Label("p", "p Pretension", "m"),
    Label("k_stp", "K_stp Coeff.", "Nm/rad"),
    Label("q_lmax", "q_lmax Limit", "rad"),
    Label("q_lmin", "q_lmin Limit", "rad"),
)

#: The ESTIMATED VALUES (fields of ``Estimate``).
ESTIMATE_LABELS: Final = (
    Label("q_r", "q_r", "rad"),
    Label("dq_r", "dq_r", "rad/s"),
    Label("ddq_r", "ddq_r", "rad/s²"),
    Label("q_l", "q_l", "rad"),
    Label("dq_l", "dq_l", "rad/s"),
    Label("ddq_l", "ddq_l", "rad/s²"),
    Label("q_e", "q_e", "rad"),
    Label("dq_e", "dq_e", "rad/s"),
    Label("t_e", "t_e", "Nm"),
    Label("t_g", "t_g", "Nm"),
    Label("t_ext", "t_ext", "Nm"),
    Label("v_s", "v_s", "V"),
    Label("v_a", "v_a", "V"),
    Label("i_m", "i_m", "A"),
    Label("di_m", "di_m", "A/s"),
)

#: Power terms by group, as the seed groups them (fields of ``PowerTerms``, all in W).
POWER_GROUPS: Final = (
    ("Electrical", (("p_s", "P_s Supply Work"), ("p_r_res", "P_R Resistance"),
                    ("p_l_ind", "P_L Inductance"), ("p_m", "P_m EMF Work"))),
    ("Rotor", (("p_r", "P_r Rotor Inertia"), ("p_fr", "P_fr Rotor Fric."),
               ("p_er", "P_er Rotor Elast."))),
    ("Spring", (("p_el", "P_el Link Elast."), ("p_e", "P_e Elastic"))),
    ("Link", (("p_fl", "P_fl Link Fric."), ("p_g", "P_g Gravity"),
              ("p_l", "P_l Link Inertia"), ("p_ext", "P_ext External"))),
)  # fmt: skip
#: The balances: group errors and their sum.
ERROR_LABELS: Final = (
    ("total", "Total Error"),
    ("electrical", "Electrical"),
    ("rotor", "Rotor"),
    ("spring", "Spring"),
    ("link", "Link"),
)

#: Panel modes. "joystick" sends nothing itself: the jog lease moves the output position.
MODES: Final = ("joystick", "sine_bounce", "torque", "hold")


class ObserverStage:
    """The observer flow's function for one board: telemetry frame + belief -> Estimate.

    The filter's dt is the number of broadcast periods since the previous frame (from the
    sequence numbers, so a lost frame counts) times the board's period: the one its config
    sets (``configured_period_s``) while the board's clock agrees with it, else
    ``BoardPeriod`` (the board's clock advance over the last ``_PERIOD_WINDOW`` frames).
    Never arrival time, never one frame's advance: a jittered dt shows as power that is not
    there.
    """

    def __init__(
        self,
        tuning: ObserverTuning | None = None,
        configured_period_s: Callable[[], float | None] | None = None,
    ) -> None:
        self._tuning = tuning or ObserverTuning()
        self._observer: HypoSeaObserver | None = None
        self._last_seq: int | None = None
        self._period = BoardPeriod()
        self._configured = configured_period_s
        """The period the board's config sets (``BCast Per``), None while not known."""

    def _period_s(self, measured_s: float) -> float:
        """The configured period, unless the board's clock says otherwise by a factor (a
        board that cannot broadcast that fast): then the measured one.

        The configured period is the board's own schedule (a crystal: within 1e-4). The
        measured one is only as good as the stamps, and the emulator stamps with the host's
        clock when it sends: on a loaded host it runs behind in bursts and resyncs, losing
        physics time the stamps keep, so its period read from them wanders by 10-50 %.
        """
        configured = self._configured() if self._configured is not None else None
        if configured is None or not _AGREE[0] <= measured_s / configured <= _AGREE[1]:
            return measured_s
        return configured

    def __call__(self, frame: TelemetryFrame, params: ObserverParams) -> Estimate:
        observer = self._observer
        if observer is None or observer.params is not params:
            # A new belief starts the filter afresh (its offsets change the measured angles).
            observer = self._observer = HypoSeaObserver(params, self._tuning)
            self._last_seq = None
        last = self._last_seq
        steps = 0 if last is None else frame.seq - last
        if observer.estimate is not None and steps <= 0:
            return observer.estimate  # duplicate or reordered frame: nothing new
        period_s = self._period_s(self._period.update(frame.seq, frame.board_time_us))
        if last is not None and (steps > _MAX_GAP_FRAMES or steps * period_s > _MAX_GAP_S):
            observer.reset()
            steps = 0
        self._last_seq = frame.seq
        return observer.update(frame.telemetry, steps * period_s)


class BoardPeriod:
    """The board's broadcast period [s]: its clock's advance across the last
    ``_PERIOD_WINDOW`` frames divided by their sequence numbers.

    A long baseline, not a median of frame-to-frame advances: the emulator stamps frames
    with the host's clock when it sends them, so on a loaded host most frames come in
    catch-up bursts a few microseconds apart after a stall; a median of those read a 0.5 ms
    period as 0.02 ms (power spikes of hundreds of watts), while the advance over half a
    second is off by the host's lateness over half a second only. A jump of the board's
    clock (``_JUMP_PERIODS``) starts the measurement afresh, the period in use kept until the
    new one spans ``_PERIOD_MIN_FRAMES`` frames.
    """

    def __init__(self) -> None:
        self._marks: deque[tuple[int, int]] = deque(maxlen=_PERIOD_WINDOW)
        self._period_s: float | None = None
        self._full = False

    @property
    def period_s(self) -> float:
        """The period in use (1 ms until two frames are known)."""
        return 1e-3 if self._period_s is None else self._period_s

    def update(self, seq: int, board_time_us: int) -> float:
        """Take one frame's sequence number and board time; the period now [s]."""
        marks = self._marks
        if marks:
            last_seq, last_us = marks[-1]
            steps, advance_us = seq - last_seq, board_time_us - last_us
            jump_us = steps * _JUMP_PERIODS * self.period_s * 1e6 + _JUMP_SLACK_US
            if not 0 < steps <= _MAX_GAP_FRAMES or not 0 <= advance_us <= jump_us:
                # A reboot, a wrap or a jump: the clock starts over, so does what was
                # measured of it.
                marks.clear()
        marks.append((seq, board_time_us))
        first_seq, first_us = marks[0]
        span = seq - first_seq
        # Until a first full measurement the baseline grows from the first frame; after a
        # jump the period in use stays until the fresh baseline is as long.
        enough = not self._full or span >= _PERIOD_MIN_FRAMES
        if enough and span > 0 and board_time_us > first_us:
            self._period_s = (board_time_us - first_us) / span * 1e-6
            self._full = self._full or span >= _PERIOD_MIN_FRAMES
        return self.period_s


def estimate_json(est: Estimate | None) -> dict[str, Any] | None:
    """The 15 estimated values (and ``settled``, ``time_s``) for the page."""
    if est is None:
        return None
    out: dict[str, Any] = {e.key: _num(getattr(est, e.key)) for e in ESTIMATE_LABELS}
    out["time_s"] = round(est.time_s, 4)
    out["settled"] = est.settled
    return out


def power_json(terms: PowerTerms | None) -> dict[str, float | None] | None:
    """The 13 power terms, the four group errors and the Total [W] for the page."""
    if terms is None:
        return None
    return {f.name: _num(getattr(terms, f.name)) for f in fields(terms)}


def observer_schema() -> dict[str, Any]:
    """Labels and units of the observer panel, and its defaults."""
    defaults = ObserverParams().as_dict()
    return {
        "params": [
            {"key": p.key, "label": p.label, "unit": p.unit, "default": defaults[p.key]}
            for p in PARAM_LABELS
        ],
        "estimates": [{"key": e.key, "label": e.label, "unit": e.unit} for e in ESTIMATE_LABELS],
        "power_groups": [
            {"name": name, "terms": [{"key": k, "label": label} for k, label in terms]}
            for name, terms in POWER_GROUPS
        ],
        "errors": [{"key": k, "label": label} for k, label in ERROR_LABELS],
        "modes": list(MODES),
    }  # fmt: skip


def params_from_json(value: object, current: ObserverParams) -> ObserverParams:
    """``current`` with the names in ``value`` replaced, or ``ConsoleError`` naming the field."""
    if not isinstance(value, dict):
        raise ConsoleError("BAD_PARAMS", "params must be an object of name: number")
    known = [f.name for f in fields(ObserverParams)]
    for name in value:
        if name not in known:
            raise ConsoleError(
                "UNKNOWN_PARAM",
                f"unknown observer parameter {name!r}; known: {', '.join(known)}",
                field=str(name),
            )
    try:
        return replace(current, **value)
    except ObserverError as err:
        raise ConsoleError("BAD_PARAM", str(err), field=_culprit(value, current, err)) from None


def _culprit(value: dict[str, Any], current: ObserverParams, err: ObserverError) -> str | None:
    """The parameter that makes ``value`` invalid: the first refused on its own, else named."""
    for name, one in value.items():
        try:
            replace(current, **{name: one})
        except ObserverError:
            return str(name)
    text = str(err)
    return next((name for name in value if name in text), None)


class DeflectionServo:
    """The torque Mode's loop for one board: keeps the spring at a deflection as the link moves.

    Periodic: each run sends POSITION at the rotor angle that gives the goal deflection at the
    link's estimated angle, ``q_r = g1 (q_e - g2 q_l)``; the board's position loop does the
    rest. Idle (None) while there is no goal or the console does not hold the board.
    """

    def __init__(self, send: Callable[[int], object], holding: Callable[[], bool]) -> None:
        self._send = send
        self._holding = holding

    def __call__(self, est: Estimate, params: ObserverParams, goal: float | None) -> int | None:
        if goal is None or not self._holding():
            return None
        target = rotor_target(params, goal, est.q_l)
        self._send(target)
        return target


def rotor_target(params: ObserverParams, q_e: float, q_l: float) -> int:
    """Rotor position [counts] giving deflection ``q_e`` at link angle ``q_l`` [rad]."""
    q_r = params.g1_reduction * (q_e - params.g2_reduction * q_l)
    return round(q_r * COUNTS_PER_RAD) + params.position_offset


def torque_goal(
    params: ObserverParams, *, torque_nm: float | None, q_e: float | None
) -> tuple[float, float]:
    """(desired spring torque [Nm], desired deflection [rad]) from either of them.

    The torque goes to a deflection through the inverse of the hypocycloid curve (only
    below its peak); a deflection goes to a torque through the curve itself.
    """
    if torque_nm is not None:
        try:
            return torque_nm, spring_deflection(torque_nm, params.k_e, params.r, params.p)
        except ModelError as err:
            raise ConsoleError("OUT_OF_RANGE", str(err), field="torque_nm") from None
    if q_e is None:
        raise ConsoleError("BAD_MESSAGE", "torque mode needs torque_nm or q_e", field="q_e")
    peak = spring_peak_deflection(params.r, params.p)
    if abs(q_e) >= peak:
        raise ConsoleError(
            "OUT_OF_RANGE", f"q_e {q_e!r} rad is beyond the spring's peak at {peak:.3f} rad",
            field="q_e",
        )  # fmt: skip
    return spring_torque(q_e, params.k_e, params.r, params.p), q_e


def _num(value: float) -> float | None:
    return round(value, 6) if math.isfinite(value) else None


def emulator_truth(emulator: Any) -> tuple[ObserverParams, ...]:
    """The belief equal to the truth of each board of a bench emulator (``sim.server``).

    Only the bench has a single link per board that ``ObserverParams.from_true`` describes;
    for other scenarios the result is empty (no "use emulator truth" then).
    """
    inner = emulator.emulator
    if inner.scenario != "bench":
        return ()
    # The link inertia as MuJoCo has it (the tip is a sphere, not a point): the formula's
    # 0.7 % error in J_l alone takes `jimi power`'s Total from 0.7 % of P_s to 2.2 %.
    return tuple(
        ObserverParams.from_true(
            inner.params,
            deflection_offset=inner.firmware(name).constants.deflection_offset,
            link_inertia_kgm2=inner.plant.link_inertia_kgm2(index),
        )
        for index, name in enumerate(inner.names)
    )
