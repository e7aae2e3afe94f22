"""``jimi soak``: the console against the emulator under a lossy link, with a scripted operator.

The emulated bench runs in this process, the lossy link in its own (``sim.link_process``: the
load of this process cannot delay what it forwards, as none delays a network), the console in
its own (``jimi console --boards``, as in the lab), and two scripted operators talk to it over
its websocket as browsers do: take control, MOVE, position setpoints at 50 Hz, config writes,
STOP, a link blackout and takeovers by the other operator. A monitor samples the board's
firmware every 2 ms, so every figure is the board's own:

- ``trips_while_held``: watchdog trips while an operator held the board and fed it, each
  explained in ``trip_log`` (``console.soak_trips``: the heartbeat gaps the host sent, the
  link planned and the board saw, and the emulator's stalls) and counted by cause:
  ``false_trips`` are those the link's loss and delay caused (the protocol's own false
  trips), ``host_late_trips`` those where the console sent no feed for a timeout, and
  ``starved_trips`` those where the link process or this process's emulator loop handled
  a feed late; ``trips_with_emulator_overrun`` counts the held trips an emulator overrun overlapped;
  ``link_trip_bound`` is the expected number of link-caused trips the arithmetic allows;
- ``missed_trips``: a blackout or a takeover (the board released) that did not disarm the
  board (still armed three bounds after the last packet that fed it), or disarmed it later
  than its timeout + one heartbeat period of that packet while the emulator loop kept time
  (``late_trips`` counts every late one, ``late_trips_in_emulator_stall`` those the loop
  detected late because it was starved);
- ``stale_commands_applied``: times the applied command's seq went backwards (the firmware
  drops stale ones; ``firmware.rx_stale`` counts those drops);
- ``refused``: the script's requests the console or the board refused, or that got no reply
  on the websocket (none should); ``unanswered``: those the console answered with
  ``BOARD_TIMEOUT``, no try answered by the board (the link lost each, or a stall of the
  console made them late), beside ``unanswered_expected``, about the number the link's loss
  and delay alone make (a little above: duplicates and the driver's backlog wait, which
  help, are left out, and so are blackouts), and the console's own ``board_requests``
  counters (requests, re-sent tries, timeouts). A STOP none of whose copies was answered is
  ``STOP_FAILED``, in ``refused`` (about 1e-5 of them at 5 % loss);
- memory (RSS) and file descriptors of the console process, and latencies (websocket reply,
  STOP sent to board disarmed).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import threading
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

from backend.child_process import ChildProcess, ChildProcessStartError
from console.errors import ConsoleError
from console.page_client import PageClient, ws_url
from console.serve import start_console_process
from console.soak_trips import (
    TripForensics,
    classify_trip,
    link_trip_bound,
    overlapping,
    unanswered_expected,
)
from drivers.client import ClientOptions
from drivers.messages import Fault
from drivers.protocol import seq_newer
from sim.firmware import Firmware
from sim.link import LinkSpec
from sim.link_process import LinkProcess
from sim.server import EmulatorServer

#: The console's board clients (it runs with the driver's defaults).
_CLIENT = ClientOptions()
#: The console's holding heartbeat, as a fraction of the board's watchdog timeout.
HEARTBEAT_FRACTION = _CLIENT.hold_heartbeat_fraction
_WATCHDOG = int(Fault.WATCHDOG)
#: Host-to-board datagrams the link keeps for explaining trips (minutes of the soak's traffic).
_TRACE = 50_000
#: Trip records kept in the report.
_TRIP_LOG = 50
#: The longest wait for an expected trip (feeds that keep coming make it a missed one).
_SETTLE_S = 3.0
#: Waited beyond the link's longest delay after a STOP, for its last copy to arrive [s].
_LATE_COPY_MARGIN_S = 0.05
#: How long the console may take to print its URL [s].
_START_TIMEOUT_S = 30.0


class SoakError(ConsoleError):
    """The soak could not run (bad arguments, the console did not start)."""

    def __init__(self, message: str) -> None:
        super().__init__("SOAK", message)


def _percentiles(samples: list[float]) -> dict[str, float]:
    ordered = sorted(samples)
    if not ordered:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    n = len(ordered)
    return {"p50": ordered[n // 2], "p99": ordered[min(n - 1, n * 99 // 100)], "max": ordered[-1]}


@dataclass
class Monitor:
    """Samples one board's firmware every 2 ms (a thread) and keeps what it saw: the trip
    times are the firmware's own, only noticed at that rate."""

    fw: Firmware
    trips: list[tuple[int, int]] = field(default_factory=list)
    """(board time of the trip, board time of the last feed before it) [ns]."""
    stale_applied: int = 0
    feed_gaps_ms: list[float] = field(default_factory=list)
    """Gaps between successive watchdog feeds within one armed stretch, over 50 ms."""
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> None:
        """Start sampling."""
        self._thread = threading.Thread(target=self._run, name="soak-monitor", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop sampling."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def _run(self) -> None:
        fw = self.fw
        seen_trip = fw.watchdog_trip_ns
        last_seq = fw.last_cmd_seq
        last_feed = fw.last_feed_ns
        was_armed = fw.armed
        while not self._stop.wait(0.002):
            feed = fw.last_feed_ns
            armed = fw.armed
            if feed != last_feed:
                gap_ms = (feed - last_feed) / 1e6
                # Only within one armed stretch: a MOVE after a disarm is not a feed gap.
                if armed and was_armed and gap_ms > 50.0:
                    self.feed_gaps_ms.append(gap_ms)
                last_feed = feed
            was_armed = armed
            trip = fw.watchdog_trip_ns
            if trip != seen_trip:
                seen_trip = trip
                self.trips.append((trip, fw.last_feed_ns))
            seq = fw.last_cmd_seq
            # MOVE resets it to 0; any other step must go forward (serial arithmetic).
            if seq != last_seq and seq != 0 and last_seq != 0 and not seq_newer(seq, last_seq):
                self.stale_applied += 1
            last_seq = seq


class Operator(PageClient):
    """A browser stand-in on the console's websocket (requests only), keeping what was
    refused and how long each reply took."""

    def __init__(self, url: str) -> None:
        # The console prints its URL before it listens: a refused connection is retried.
        super().__init__(url, retry_refused_s=20.0)
        self.reply_ms: list[float] = []
        self.refused: list[str] = []
        self.unanswered: list[str] = []
        """Requests the console's tries to the board all went unanswered (``BOARD_TIMEOUT``):
        the link lost or delayed every try or its answer (5 % loss does now and then), or a
        stall of the console's host kept it from reading them in time."""
        self._failed: list[str] = self.refused

    def request(self, kind: str, timeout: float = 5.0, **fields: Any) -> dict[str, Any]:
        """Send a request and return its reply (``{"ok": False}`` when none came); a refusal
        is kept in ``refused``, a board that never answered in ``unanswered``."""
        sent = time.perf_counter()
        try:
            msg = super().request(kind, timeout, **fields)
        except ConsoleError:
            self._failed = self.refused
            self.refused.append(f"{kind}: no reply within {timeout:g} s")
            return {"ok": False}
        self.reply_ms.append((time.perf_counter() - sent) * 1e3)
        if not msg["ok"]:
            error = msg["error"]
            unanswered = error.get("code") == "BOARD_TIMEOUT"
            self._failed = self.unanswered if unanswered else self.refused
            self._failed.append(f"{kind}: {error['message']}")
        return msg

    def annotate(self, text: str) -> None:
        """Add ``text`` to the newest failure kept (what the board said, for the report)."""
        if self._failed:
            self._failed[-1] += text


def _wait_for(predicate: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


def _rss_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def _fds(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return -1


def _start_console(port: int, audit: Path) -> tuple[ChildProcess, str]:
    """The console's process and the URL of its page (with the token)."""
    try:
        return start_console_process([("127.0.0.1", port)], audit, _START_TIMEOUT_S)
    except ChildProcessStartError as err:
        raise SoakError(str(err)) from err


def board_counters(page: str, board: str) -> dict[str, int]:
    """The console's request counters of ``board`` (``/api/boards``): requests, the re-sends
    among their tries, and those no try of which was answered."""
    url = ws_url(page)  # checks the page's form
    base, _, token = page.partition("/?token=")
    # No proxy: the console is on loopback, whatever the environment says.
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    try:
        with opener.open(f"{base}/api/boards?token={token}", timeout=10) as reply:
            boards = json.load(reply)["boards"]
    except (OSError, ValueError, KeyError) as err:
        raise SoakError(f"the console's /api/boards ({url}) did not answer: {err}") from err
    for entry in boards:
        if entry.get("name") == board:
            counters = entry["counters"]
            return {key: int(counters[key]) for key in ("requests", "retries", "timeouts")}
    names = ", ".join(str(b.get("name")) for b in boards)
    raise SoakError(f"the console has no board {board!r} (it has {names})")


class Soak:
    """One soak run (see the module docstring); ``run`` returns the report."""

    def __init__(self, seconds: float, spec: LinkSpec, flash_dir: Path) -> None:
        self.seconds = seconds
        self.spec = spec
        self.flash_dir = flash_dir
        self.expected_trips = 0
        self.missed_trips = 0
        self.missed: list[str] = []
        self.late_trips_ms: list[float] = []
        self.late_trips = 0
        self.late_in_stall = 0
        self._late: list[tuple[str, int, int]] = []
        """Late trips not yet judged: (cause, trip, last feed) [ns]."""
        self.stop_ms: list[float] = []
        self.held_trips: list[TripForensics] = []
        self._explained = 0
        """Trips of the monitor already looked at."""
        self.cycles = 0
        self._held: list[tuple[int, int]] = []
        """Board-clock windows [start, end) in which an operator held and fed the board."""

    def run(self) -> dict[str, Any]:
        """Run for ``seconds`` and report."""
        with EmulatorServer("bench", port=0, physics_hz=1000, flash_dir=self.flash_dir) as server:
            name, host, port = server.endpoints[0]
            fw = server.firmware(name)
            with LinkProcess(self.spec, [(host, port)], trace=_TRACE) as link:
                proc, page = _start_console(link.endpoints[0][1], self.flash_dir / "audit.log")
                monitor = Monitor(fw)
                monitor.start()
                try:
                    return self._run(server, fw, link, proc, page, monitor)
                finally:
                    monitor.close()
                    proc.end(grace_s=10.0)

    def _run(
        self,
        server: EmulatorServer,
        fw: Firmware,
        link: LinkProcess,
        proc: ChildProcess,
        page: str,
        monitor: Monitor,
    ) -> dict[str, Any]:
        url = ws_url(page, telemetry=False)  # replies only, no binary telemetry
        first, second = Operator(url), Operator(url)
        try:
            time.sleep(1.0)  # the console's start-up, before the first figures
            rss = [_rss_mb(proc.pid)]
            fds = [_fds(proc.pid)]
            start = time.monotonic()
            next_sample = start + 10.0
            board = fw.name
            operators = (first, second)
            while time.monotonic() - start < self.seconds:
                active = operators[self.cycles % 2]
                self._cycle(active, operators[(self.cycles + 1) % 2], fw, link, board)
                self.cycles += 1
                self._explain(fw, link, server, monitor)
                if time.monotonic() >= next_sample:
                    rss.append(_rss_mb(proc.pid))
                    fds.append(_fds(proc.pid))
                    next_sample += 10.0
            rss.append(_rss_mb(proc.pid))
            fds.append(_fds(proc.pid))
            elapsed = time.monotonic() - start
        finally:
            first.close()
            second.close()
        time.sleep(0.3)  # the last trips' datagrams are in the link's trace by now
        self._explain(fw, link, server, monitor)
        causes = [t.cause for t in self.held_trips]
        counters = fw.counters()
        asked = board_counters(page, fw.name)
        unanswered = first.unanswered + second.unanswered
        stalls = server.stalls()
        timeout_ms = fw.config.watchdog_ms
        return {
            "minutes": elapsed / 60.0,
            "link": self.spec_text(),
            "cycles": self.cycles,
            "watchdog_ms": timeout_ms,
            "heartbeat_period_ms": timeout_ms * HEARTBEAT_FRACTION,
            "false_trips": causes.count("link"),
            "host_late_trips": causes.count("host"),
            "starved_trips": causes.count("starved"),
            "trips_while_held": len(causes),
            "trips_with_emulator_overrun": sum(t.emulator_overrun for t in self.held_trips),
            "link_trip_bound": link_trip_bound(
                self.spec, timeout_ms * HEARTBEAT_FRACTION / 1e3, timeout_ms / 1e3, elapsed
            ),
            "trip_log": [t.as_json() for t in self.held_trips[:_TRIP_LOG]],
            "missed_trips": self.missed_trips,
            "expected_trips": self.expected_trips,
            "late_trips": self.late_trips,
            "late_trips_in_emulator_stall": self.late_in_stall,
            "missed": self.missed[:20],
            "stale_commands_applied": monitor.stale_applied,
            "watchdog_trips": len(monitor.trips),
            "trip_after_timeout_ms": _percentiles(self.late_trips_ms),
            "feed_gaps_over_50ms": len(monitor.feed_gaps_ms),
            "feed_gap_max_ms": max(monitor.feed_gaps_ms, default=0.0),
            "rss_mb": {
                "start": rss[0],
                "end": rss[-1],
                "max": max(rss),
                "growth": rss[-1] - rss[0],
            },
            "fds": {"start": fds[0], "end": fds[-1], "max": max(fds), "growth": fds[-1] - fds[0]},
            "latency_ms": {
                "ws_reply": _percentiles(first.reply_ms + second.reply_ms),
                "stop_to_disarmed": _percentiles(self.stop_ms),
            },
            "refused": (first.refused + second.refused)[:20],
            "refused_count": len(first.refused) + len(second.refused),
            "unanswered": unanswered[:20],
            "unanswered_count": len(unanswered),
            "unanswered_expected": unanswered_expected(
                self.spec, _CLIENT.retries + 1, _CLIENT.request_timeout_s, asked["requests"]
            ),
            "board_requests": asked,
            "firmware": {
                "commands_applied": counters.commands_applied,
                "rx_stale": counters.rx_stale,
                "rx_malformed": counters.rx_malformed,
                "rx_ignored": counters.rx_ignored,
            },
            "link_counters": link.counters(),
            "emulator_overruns": server.stats().overruns,
            "emulator_stalls": len(stalls),
            "emulator_stall_max_ms": max((st.late_ns for st in stalls), default=0) / 1e6,
        }

    def _explain(
        self, fw: Firmware, link: LinkProcess, server: EmulatorServer, monitor: Monitor
    ) -> None:
        """Find the cause of every new trip that happened while the board was held, and of
        every late trip."""
        timeout_ns = fw.config.watchdog_ms * 1_000_000
        stalls = server.stalls()
        period_ns = round(timeout_ns * HEARTBEAT_FRACTION)
        for why, trip_ns, feed_ns in self._late:
            # The loop checks the watchdog at every step: a step that ran late (the loop was
            # starved) noticed the timeout late, which is not the protocol's doing, if the
            # loop was still behind within a heartbeat period of the trip.
            near = overlapping(stalls, feed_ns + timeout_ns, trip_ns)
            if any(stall.end_ns >= trip_ns - period_ns for stall in near):
                self.late_in_stall += 1
            else:
                self.missed_trips += 1
                self.missed.append(
                    f"{why}: tripped {(trip_ns - feed_ns) / 1e6:.1f} ms after the last feed"
                )
        self._late.clear()
        trips = monitor.trips[self._explained :]
        if not trips:
            return
        self._explained += len(trips)
        # The datagrams that can explain these trips: from a feed before the earliest one's
        # window (a timeout and the link's delay before it) on, with a second to spare; the
        # trace adds the one datagram read before that, so the last feed is there however old.
        window_ns = timeout_ns + round((self.spec.delay_s + self.spec.jitter_s) * 1e9)
        trace = link.trace(since_ns=min(t for t, _ in trips) - window_ns - 1_000_000_000)
        for trip, last_feed in trips:
            if any(a <= trip < b for a, b in self._held):
                self.held_trips.append(
                    classify_trip(trip, last_feed, timeout_ns, self.spec, trace, stalls)
                )

    def spec_text(self) -> str:
        """The link as its fields (for the report)."""
        s = self.spec
        return (
            f"loss={s.loss:.1%},delay={s.delay_s * 1e3:g}ms±{s.jitter_s * 1e3:g}ms,"
            f"dup={s.dup:.1%},reorder={s.reorder:.1%},corrupt={s.corrupt:.1%},seed={s.seed}"
        )

    # -------------------------------------------------------------------- the script
    def _arm(self, op: Operator, fw: Firmware, board: str) -> int | None:
        """Take control, clear, MOVE: the board time the hold starts (None if refused)."""
        op.request("take_control", force=True)
        op.request("clear_faults", board=board)
        if not op.request("move", board=board).get("ok"):
            # Which fault, for the report.
            op.annotate(f" (board faults 0x{fw.faults:02x})")
            return None
        if not _wait_for(lambda: fw.armed, 1.0):
            return None
        return time.monotonic_ns()

    def _commands(self, op: Operator, fw: Firmware, board: str, seconds: float) -> None:
        base = fw.loop.position
        t0 = time.monotonic()
        while (t := time.monotonic() - t0) < seconds:
            position = base + round(20_000 * math.sin(2 * math.pi * t))
            op.request("command", board=board, mode="POSITION", position=position)
            time.sleep(0.02)

    def _expect_trip(self, fw: Firmware, since_trip_ns: int, why: str, armed: bool) -> None:
        """A cause of a trip was set (the board ``armed`` then): it must disarm itself in time."""
        if not armed:
            return  # it had tripped already, while held: counted as a false trip
        self.expected_trips += 1
        timeout_ms = fw.config.watchdog_ms
        bound_ms = timeout_ms * (1 + HEARTBEAT_FRACTION)
        quiet_ns = round(3 * bound_ms * 1e6)

        def settled() -> bool:
            # Tripped, or quiet for long after the last feed: a feed that came late (a delayed
            # datagram) restarts the wait, as the bound counts from the last packet that fed.
            tripped = fw.watchdog_trip_ns != since_trip_ns
            return tripped or time.monotonic_ns() - fw.last_feed_ns > quiet_ns

        _wait_for(settled, _SETTLE_S)
        if fw.watchdog_trip_ns == since_trip_ns:
            self.missed_trips += 1
            fed_ms = (time.monotonic_ns() - fw.last_feed_ns) / 1e6
            self.missed.append(
                f"{why}: no trip {3 * bound_ms:g} ms after the last feed (armed {fw.armed}, "
                f"last fed {fed_ms:.0f} ms ago, faults 0x{fw.faults:02x})"
            )
            return
        trip_ns, feed_ns = fw.watchdog_trip_ns, fw.last_feed_ns
        after_ms = (trip_ns - feed_ns) / 1e6
        self.late_trips_ms.append(after_ms - timeout_ms)
        if after_ms > bound_ms:
            self.late_trips += 1
            # Judged with the cycle's other trips (``_explain``), once the loop has recorded
            # the stall that may have made it late.
            self._late.append((why, trip_ns, feed_ns))

    def _cycle(
        self,
        op: Operator,
        other: Operator,
        fw: Firmware,
        link: LinkProcess,
        board: str,
    ) -> None:
        # 1. Arm, command, write a config, STOP.
        held = self._arm(op, fw, board)
        if held is None:
            return
        self._commands(op, fw, board, 1.5)
        reply = op.request("request_config", board=board)
        if reply.get("ok"):
            config = dict(reply["result"]["config"])
            config["pos_p_gain"] = config["pos_p_gain"] + (1 if self.cycles % 2 else -1)
            op.request("write_config", board=board, config=config)
        self._commands(op, fw, board, 0.5)
        self._held.append((held, time.monotonic_ns()))
        sent = time.perf_counter()
        op.request("stop")
        if _wait_for(lambda: not fw.armed, 2.0):
            self.stop_ms.append((time.perf_counter() - sent) * 1e3)
        # Copies of that STOP (duplicates, the console's tries) may still be on the delaying
        # link: one arriving after the next clear latches Emergency Stop again, as it must (a
        # STOP is never stale), and the MOVE is refused. Let the link's longest delay pass.
        time.sleep(self.spec.delay_s + self.spec.jitter_s + _LATE_COPY_MARGIN_S)
        # 2. Arm again, then the link goes dark: the board must trip by itself.
        held = self._arm(op, fw, board)
        if held is None:
            return
        self._commands(op, fw, board, 0.5)
        trip, armed = fw.watchdog_trip_ns, fw.armed
        self._held.append((held, time.monotonic_ns()))
        link.blackout(True)
        self._expect_trip(fw, trip, "blackout", armed)
        time.sleep(0.1)
        link.blackout(False)
        # 3. Arm again, then the other operator takes over: released, the board must trip.
        held = self._arm(op, fw, board)
        if held is None:
            return
        self._commands(op, fw, board, 0.5)
        trip, armed = fw.watchdog_trip_ns, fw.armed
        self._held.append((held, time.monotonic_ns()))
        other.request("take_control", force=True)
        self._expect_trip(fw, trip, "takeover", armed)


def run_soak(seconds: float, spec: LinkSpec) -> dict[str, Any]:
    """Soak for ``seconds`` under ``spec``; the report (see the module docstring)."""
    if not 5.0 <= seconds <= 24 * 3600:
        raise SoakError(f"the soak must last 5 s to 24 h, got {seconds:g} s")
    with TemporaryDirectory(prefix="jimi-soak-") as tmp:
        return Soak(seconds, spec, Path(tmp)).run()


def cmd_soak(args: argparse.Namespace) -> int:
    """Run the soak and print its report."""
    spec = LinkSpec.parse(args.link)
    report = run_soak(args.minutes * 60.0, spec)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for key, value in report.items():
            print(f"{key:24} {value}")
    healthy = not (
        report["false_trips"] or report["missed_trips"] or report["stale_commands_applied"]
    )
    return 0 if healthy else 1


def register(subparsers: Any) -> None:
    """Add ``jimi soak`` to the command line."""
    soak = subparsers.add_parser(
        "soak", help="the console and emulator under a lossy link with a scripted operator"
    )
    soak.add_argument("--minutes", type=float, default=10.0, help="how long (default 10)")
    soak.add_argument(
        "--link",
        default="loss=5%,delay=20ms±10ms,dup=1%,reorder=1%",
        help="link impairments, as for jimi emulate --link",
    )
    soak.add_argument("--json", action="store_true", help="print the report as JSON")
    soak.set_defaults(run=cmd_soak)
