"""One hop run of the console's hop panel: the balance controller on two ``BoardClient``s.

``PanelHop`` is the small adapter between the clients of the Knee and Hip boards and
``HopController``: it subscribes to both boards' frames and ticks the controller in the
receive path once both boards have spoken (as ``jimi hop`` over UDP does), reads the motion
capture from a socket in the same event loop, and keeps what the page plots and what the
report needs. It only ever sees the boards' telemetry, the motion capture and the
controller's estimate: with real boards there is no plant to read, so the report is
measured on the estimate (see docs/console.md).

It runs in the hop controller's own process, on that process's clients and loop
(console/hop_panel_process.py). Everything here is synchronous; ``end`` detaches at once (no
command after it) and the caller does the asynchronous part (STOP, the report).
"""

from __future__ import annotations

import asyncio
import socket
from dataclasses import dataclass
from typing import Any, Final

from backend.balance.controller import ControlOutput, HopController
from backend.balance.errors import BalanceError
from backend.balance.gait import HopCommand
from backend.balance.metrics import HopRecorder
from backend.balance.state import Phase
from backend.hyposea import HypoSeaParams, spring_energy, spring_torque
from backend.robot.scenario import Mount
from console.fields import electrical_power_w, fault_names
from console.hop_tick import HopTick
from drivers.client import BoardClient, TelemetryFrame
from drivers.messages import COUNTS_PER_RAD

#: The controller ticks on every pair of fresh frames (1 kHz, as ``jimi hop``); on a loaded
#: machine the event loop falls behind and stale frames are skipped (``stale_frames_skipped``).
CONTROL_EVERY: Final = 1
#: Plot samples 10 ms apart (100 Hz, whatever rate the ticks keep).
PLOT_PERIOD_S: Final = 0.010
#: Report samples 4 ms apart at most (250 Hz: 600 s stay a few tens of MB).
_RECORD_PERIOD_S: Final = 0.004
#: The plot columns sent to the page (docs/console-api.md, ``hop``).
PLOT_COLUMNS: Final = ("t", "grf_x", "grf_z", "grf_z_des", "com_x", "com_z", "com_vx")
#: The per-hop energy columns.
ENERGY_COLUMNS: Final = ("hop", "t", "rotor_j", "spring_j", "electrical_j")


#: Named columns of samples (a plot's or the per-hop energies).
Columns = dict[str, list[float]]


def empty_columns() -> tuple[Columns, Columns]:
    """No plot samples and no per-hop energies yet: every column, empty."""
    return {c: [] for c in PLOT_COLUMNS}, {c: [] for c in ENERGY_COLUMNS}


@dataclass(frozen=True, slots=True)
class HopSpec:
    """What the operator started."""

    scenario: str
    """``boom`` or ``jimi`` (the free robot)."""
    seconds: float
    """How long to hop before the run ends by itself."""
    command: HopCommand
    """Speed and hop height."""


class _HopEnergy:
    """Energy per hop from touchdown to touchdown: positive rotor work, electrical energy,
    and the peak energy stored in both springs during the stance."""

    def __init__(self) -> None:
        self.rotor_j = 0.0
        self.electrical_j = 0.0
        self.spring_peak_j = 0.0
        self.started: float | None = None

    def add(self, dt: float, p_rotor: float, p_elec: float, e_spring: float, stance: bool) -> None:
        self.rotor_j += max(p_rotor, 0.0) * dt
        self.electrical_j += p_elec * dt
        if stance:
            self.spring_peak_j = max(self.spring_peak_j, e_spring)

    def close(self, t: float) -> tuple[float, float, float] | None:
        """A touchdown at ``t``: the hop since the previous touchdown (None for the first)."""
        done = (
            None if self.started is None else (self.rotor_j, self.spring_peak_j, self.electrical_j)
        )
        self.started = t
        self.rotor_j = self.electrical_j = self.spring_peak_j = 0.0
        return done


class PanelHop:
    """The controller on the console's clients (Knee, Hip) and a motion-capture socket."""

    def __init__(
        self,
        spec: HopSpec,
        ctrl: HopController,
        knee: BoardClient,
        hip: BoardClient,
        sea: HypoSeaParams,
        mocap: socket.socket | None,
    ) -> None:
        self.spec = spec
        self.ctrl = ctrl
        self._clients = (knee, hip)
        self._sea = sea
        self._mocap = mocap
        self._tick = HopTick(ctrl, knee, hip, CONTROL_EVERY)
        self._unsubscribe: list[Any] = []
        self._t0: float | None = None
        self._t_last: float | None = None
        self._t_plot = -1.0
        self._t_record = -1.0
        self._phase = Phase.STAND
        self._energy = _HopEnergy()
        self.ended: str | None = None
        """Why the run ended (None while it runs)."""
        self.fell = False
        self.plot, self.energy = empty_columns()
        """Plot samples and per-hop energies not yet sent to the page."""
        self.hops = 0
        self.recorder = HopRecorder(rate_hz=250.0, mass_kg=ctrl.dyn.total_mass_kg)
        self._free = ctrl.dyn.scenario.mount is Mount.FREE

    # -- lifetime ------------------------------------------------------------------------------

    def start(self) -> None:
        """Listen to both boards and to the motion capture (in the running event loop)."""
        if self._mocap is not None:
            asyncio.get_running_loop().add_reader(self._mocap.fileno(), self._on_mocap)
        self._unsubscribe = [c.subscribe(self._on_frame) for c in self._clients]

    def end(self, reason: str) -> bool:
        """Stop ticking at once: no command leaves after this returns. False if already ended."""
        if self.ended is not None:
            return False
        self.ended = reason  # from here on ``_on_frame`` returns at once
        loop = asyncio.get_running_loop()
        for unsubscribe in self._unsubscribe:
            # Later: ``end`` may run inside the client's loop over its callbacks, and removing
            # one there would make the next subscriber miss this frame.
            loop.call_soon(unsubscribe)
        self._unsubscribe = []
        if self._mocap is not None:
            asyncio.get_running_loop().remove_reader(self._mocap.fileno())
            self._mocap.close()
            self._mocap = None
        return True

    @property
    def elapsed_s(self) -> float:
        """Board time since the first controller tick."""
        if self._t0 is None or self._t_last is None:
            return 0.0
        return self._t_last - self._t0

    # -- the receive path ----------------------------------------------------------------------

    @property
    def ticks(self) -> int:
        """Controller ticks so far."""
        return self._tick.ticks

    @property
    def commands(self) -> int:
        """POSITION commands sent (two per tick)."""
        return 2 * self._tick.ticks

    @property
    def stale(self) -> int:
        """Frames skipped because they were already stale when read."""
        return self._tick.stale

    @property
    def mocap_frames(self) -> int:
        """Motion-capture frames received."""
        return self._tick.mocap_frames

    @property
    def malformed_mocap(self) -> int:
        """Motion-capture datagrams that failed to decode."""
        return self._tick.malformed_mocap

    def _on_frame(self, frame: TelemetryFrame) -> None:
        if self.ended is not None:
            return
        if frame.telemetry.faults:
            self.fell = True
            self.end(f"{frame.board} faulted: {', '.join(fault_names(frame.telemetry.faults))}")
            return
        if not self._tick.offer(frame):
            return
        try:
            out, knee, hip = self._tick.tick()
            self._observe(out, knee, hip)
        except Exception as err:
            # Raised on every frame it would leave the boards held on their last setpoint.
            self.end(f"the controller failed: {type(err).__name__}: {err}")
            return
        if out.phase is Phase.FALLEN:
            self.fell = True
            self.end("the controller gave up (fallen)")
        elif self.elapsed_s >= self.spec.seconds:
            self.end(f"{self.spec.seconds:g} s done")

    def _on_mocap(self) -> None:
        if self._mocap is not None:
            self._tick.read_mocap(self._mocap)

    def _observe(self, out: ControlOutput, knee: TelemetryFrame, hip: TelemetryFrame) -> None:
        """Plot samples, per-hop energies and report columns from what the controller saw."""
        est = out.state
        if est is None:
            return  # no body pose yet
        t = est.t_s
        if self._t0 is None:
            self._t0 = t
            self._t_plot = self._t_record = t - 1.0  # the first tick is sampled
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        stance = out.phase is Phase.STANCE
        sea = self._sea
        k, r, p = sea.spring_k_n_per_m, sea.spring_r_m, sea.pretension_m
        q_e = (
            hip.telemetry.deflection / COUNTS_PER_RAD,
            knee.telemetry.deflection / COUNTS_PER_RAD,
        )
        e_spring = spring_energy(q_e[0], k, r, p) + spring_energy(q_e[1], k, r, p)
        p_rotor = sea.k_t_nm_per_a * sum(
            f.telemetry.current_a * f.telemetry.velocity / COUNTS_PER_RAD for f in (knee, hip)
        )
        p_elec = electrical_power_w(knee) + electrical_power_w(hip)
        if stance and self._phase is Phase.FLIGHT:  # a touchdown closes the previous hop
            done = self._energy.close(t)
            if done is not None:
                self.hops += 1
                for key, value in zip(
                    ENERGY_COLUMNS, (self.hops, t - self._t0, *done), strict=True
                ):
                    self.energy[key].append(round(value, 4))
        self._phase = out.phase
        if self._energy.started is not None:
            self._energy.add(dt, p_rotor, p_elec, e_spring, stance)
        # The report's contact is the controller's: its stance, with the force it measured.
        grf_x, grf_z = out.foot_force_n
        grf_z_report = grf_z if stance else 0.0
        if t - self._t_plot >= PLOT_PERIOD_S:
            self._t_plot = t
            row = (t - self._t0, grf_x, grf_z, out.grf_desired_n[1], *est.com_xz, est.com_v_xz[0])
            for key, value in zip(PLOT_COLUMNS, row, strict=True):
                self.plot[key].append(round(float(value), 4))
        if t - self._t_record >= _RECORD_PERIOD_S:
            self._t_record = t
            self.recorder.add(
                t=t,
                grf_z=grf_z_report,
                body_x=est.com_xz[0],
                com_z=est.com_xz[1],
                tau_hip=spring_torque(q_e[0], k, r, p),
                tau_knee=spring_torque(q_e[1], k, r, p),
                w_hip=float(est.v[-2]),
                w_knee=float(est.v[-1]),
                q_e_hip=q_e[0],
                q_e_knee=q_e[1],
                p_elec=p_elec,
                p_rotor=p_rotor,
                e_spring=e_spring,
                com_x=est.com_xz[0],
                foot_x=est.foot_xz[0],
                pitch=float(est.q[2]) if self._free else 0.0,
            )

    # -- for the page --------------------------------------------------------------------------

    def counters_json(self) -> dict[str, Any]:
        """How the run goes: ticks, commands, skipped frames, motion capture, why it ended."""
        return {
            "elapsed_s": round(self.elapsed_s, 3),
            "ticks": self.ticks,
            "commands": self.commands,
            "stale_frames_skipped": self.stale,
            "frames_offered": self._tick.offered,
            "mocap_frames": self.mocap_frames,
            "mocap_malformed": self.malformed_mocap,
            "hops": self.hops,
            "phase": self._phase.value,
            "ended": self.ended,
        }

    def take_plot(self) -> tuple[Columns, Columns]:
        """The plot samples and per-hop energies gathered since the last call."""
        plot, energy = self.plot, self.energy
        self.plot, self.energy = empty_columns()
        return plot, energy

    def report(self) -> dict[str, Any]:
        """The ``jimi hop`` report's keys, measured on the controller's estimate and the
        boards' telemetry; ``{"error": ...}`` when the run was too short for one."""
        recorder = self.recorder
        t = recorder.array("t")
        if len(t) >= 2 and t[-1] > t[0]:
            # The ticks follow the telemetry as it arrives: use the rate actually recorded.
            recorder.rate_hz = (len(t) - 1) / float(t[-1] - t[0])
        try:
            if recorder.rate_hz <= 100.0:
                raise BalanceError(f"recorded at {recorder.rate_hz:.0f} Hz, too slow for a report")
            report = recorder.summary(fell=self.fell, spring_r_m=self._sea.spring_r_m)
        except BalanceError as err:
            report = {"fell": self.fell, "error": f"no report: {err}"}
        est = self.ctrl.estimator.counters()
        report.update(
            {
                "scenario": self.spec.scenario,
                "transport": "console",
                "seconds": self.elapsed_s,
                "command": {
                    "speed_mps": self.spec.command.speed_mps,
                    "hop_height_m": self.spec.command.hop_height_m,
                },
                "ended": self.ended,
                "ticks": self.ticks,
                "stale_frames_skipped": self.stale,
                "frames_offered": self._tick.offered,
                "measured_on": "estimate",
                "mocap": {
                    "received": self.mocap_frames,
                    "fused": est.fused,
                    "dropped_old": est.too_old,
                    "dropped_future": est.from_future,
                    "malformed": self.malformed_mocap,
                },
            }
        )
        return report
