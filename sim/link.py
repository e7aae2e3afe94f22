"""A lossy-link UDP proxy between hosts and boards: loss, delay and jitter, duplication,
reordering, corruption and blackouts, each seeded and reproducible.

Placed in front of the emulator (``jimi emulate --link SPEC``) or of real boards, it shows
what the console does on a bad network. Each host gets its own upstream socket, so a board
still tells its hosts apart (the holder stays the holder).
"""

from __future__ import annotations

import bisect
import heapq
import random
import re
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from drivers.messages import MsgType
from drivers.protocol import HEADER
from sim.errors import SimError

Address = tuple[str, int]

_SPEC_ITEM = re.compile(r"^\s*([a-z]+)\s*=\s*(.+?)\s*$")
_PERCENT = re.compile(r"^([0-9.]+)\s*%$")
_DURATION = re.compile(r"^([0-9.]+)\s*(us|ms|s)$")
_UNITS = {"us": 1e-6, "ms": 1e-3, "s": 1.0}


class LinkSpecError(SimError):
    """A link specification is malformed (says which item and what is allowed)."""


def _percent(name: str, text: str) -> float:
    match = _PERCENT.match(text)
    if not match or not 0.0 <= float(match[1]) <= 100.0:
        raise LinkSpecError(f"{name}={text!r}: expected a percentage 0%..100%, e.g. {name}=5%")
    return float(match[1]) / 100.0


def _duration(name: str, text: str) -> float:
    match = _DURATION.match(text)
    if not match:
        raise LinkSpecError(f"{name}: {text!r} is not a duration like 20ms, 500us or 2s")
    value = float(match[1]) * _UNITS[match[2]]
    if value > 60.0:
        raise LinkSpecError(f"{name}: {text!r} exceeds 60 s")
    return value


@dataclass(frozen=True, slots=True)
class LinkSpec:
    """What the link does to every datagram, in each direction independently."""

    loss: float = 0.0
    """Probability a datagram is dropped."""
    delay_s: float = 0.0
    """Mean one-way delay."""
    jitter_s: float = 0.0
    """Delay spread: uniform in delay +- jitter (never below zero)."""
    dup: float = 0.0
    """Probability a datagram is delivered twice."""
    reorder: float = 0.0
    """Probability a datagram is held back behind the next ones (by delay + 2 jitter + 1 ms)."""
    corrupt: float = 0.0
    """Probability one random bit of a datagram is flipped."""
    blackout_at_s: float | None = None
    """Start of a full blackout, seconds after the link starts (None: none)."""
    blackout_s: float = 0.0
    """Length of the blackout."""
    seed: int = 0
    """Seed of the link's random choices: the same spec and traffic give the same faults."""

    @staticmethod
    def parse(text: str) -> LinkSpec:
        """Parse e.g. ``loss=5%,delay=20ms±10ms,dup=1%,reorder=1%,corrupt=0.1%,
        blackout=5s+2s,seed=7`` (``+-`` may stand for ``±``)."""
        values: dict[str, object] = {}
        for item in filter(None, (part.strip() for part in text.split(","))):
            match = _SPEC_ITEM.match(item)
            if not match:
                raise LinkSpecError(f"link item {item!r} is not NAME=VALUE")
            name, value = match[1], match[2]
            if name in values or (name == "delay" and "delay_s" in values):
                raise LinkSpecError(f"link item {name!r} given twice")
            if name in ("loss", "dup", "reorder", "corrupt"):
                values[name] = _percent(name, value)
            elif name == "delay":
                mean, _, spread = value.replace("+-", "±").partition("±")
                values["delay_s"] = _duration("delay", mean.strip())
                values["jitter_s"] = _duration("jitter", spread.strip()) if spread else 0.0
            elif name == "blackout":
                start, sep, length = value.partition("+")
                if not sep:
                    raise LinkSpecError(f"blackout={value!r}: expected START+LENGTH, e.g. 5s+2s")
                values["blackout_at_s"] = _duration("blackout start", start.strip())
                values["blackout_s"] = _duration("blackout length", length.strip())
            elif name == "seed":
                if not value.isdigit():
                    raise LinkSpecError(f"seed={value!r}: expected a whole number")
                values["seed"] = int(value)
            else:
                raise LinkSpecError(
                    f"unknown link item {name!r}; allowed: loss, delay, dup, reorder, "
                    "corrupt, blackout, seed"
                )
        return LinkSpec(**values)  # type: ignore[arg-type]


@dataclass
class LinkCounters:
    """What the link did so far (one direction)."""

    received: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    blacked_out: int = 0


@dataclass(frozen=True, slots=True)
class Carried:
    """One host-to-board datagram as the link handled it (kept with ``LossyLink(trace=N)``)."""

    kind: int
    """The header's message type byte (-1: too short to have a header)."""
    seq: int
    """The header's sequence number."""
    host_us: int
    """The header's timestamp: the sender's monotonic clock when it sent the datagram [us]."""
    hold: bool
    """A HEARTBEAT's hold flag (False for other kinds)."""
    read_ns: int
    """When the link read it from its front socket (monotonic) [ns]."""
    due_ns: int | None
    """When the link meant to forward its first copy (None: dropped or blacked out)."""
    sent_ns: int
    """When the link actually forwarded it (0: not yet, or never)."""


@dataclass(order=True)
class _Pending:
    due: float
    order: int
    data: bytes = field(compare=False)
    sock: socket.socket = field(compare=False)
    to: Address = field(compare=False)
    note: list[int] | None = field(default=None, compare=False)
    """The trace entry to stamp with the forwarding time (first copy only)."""


_NS = 1_000_000_000
_HEARTBEAT = int(MsgType.HEARTBEAT)
# Trace entry slots: kind, seq, host_us, hold, read_ns, due_ns (-1: none), sent_ns.
_READ, _DUE, _SENT = 4, 5, 6


class LossyLink:
    """The proxy: front sockets where hosts send, one upstream socket per (host, board).

    ``trace`` > 0 keeps the fate of the last ``trace`` host-to-board datagrams (``trace()``):
    what a soak needs to tell a trip caused by the link from one caused by a late sender.
    """

    def __init__(
        self,
        spec: LinkSpec,
        boards: list[Address],
        host: str = "127.0.0.1",
        port: int = 0,
        trace: int = 0,
    ) -> None:
        if not 0 <= trace <= 1_000_000:
            raise SimError(f"trace keeps 0..1000000 datagrams, got {trace}")
        self.spec = spec
        self._trace: deque[list[int]] | None = deque(maxlen=trace) if trace else None
        self._rng = random.Random(spec.seed)
        self._boards = boards
        self._fronts: list[socket.socket] = []
        # (front index, host address) -> upstream socket, and back.
        self._up: dict[tuple[int, Address], socket.socket] = {}
        self._down: dict[socket.socket, tuple[int, Address]] = {}
        self._queue: list[_Pending] = []
        self._order = 0
        self.to_board = LinkCounters()
        self.to_host = LinkCounters()
        self._forced_blackout = False
        self._stopping = False
        self._started = 0.0
        self._thread: threading.Thread | None = None
        try:
            for k in range(len(boards)):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._fronts.append(sock)
                sock.bind((host, port + k if port else 0))
                sock.setblocking(False)
        except OSError as err:
            self.close()
            raise SimError(f"cannot bind the link's front port on {host}: {err}") from err

    @property
    def endpoints(self) -> list[Address]:
        """Front addresses hosts should talk to, one per board, in the boards' order."""
        return [sock.getsockname()[:2] for sock in self._fronts]

    def trace(self, since_ns: int = 0) -> tuple[Carried, ...]:
        """The traced host-to-board datagrams the link read at or after ``since_ns``
        (monotonic), and the one read last before it, oldest first (empty without ``trace``).

        The one before is what a reader of a window needs to know what came last before it
        (a trip's cause is read from the last feed before its window)."""
        if self._trace is None:
            return ()
        # list() of a deque runs under the GIL in one C call: a consistent snapshot.
        snapshot = list(self._trace)
        # Entries are appended as they are read: their read times ascend.
        first = max(0, bisect.bisect_left(snapshot, since_ns, key=lambda e: e[_READ]) - 1)
        entries = [tuple(e) for e in snapshot[first:]]
        return tuple(
            Carried(k, seq, host, bool(hold), read, None if due < 0 else due, sent)
            for k, seq, host, hold, read, due, sent in entries
        )

    def blackout(self, on: bool) -> None:
        """Force a blackout on or off now (both directions drop everything)."""
        self._forced_blackout = on

    def start(self) -> None:
        """Run the proxy thread."""
        self._started = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="jimi-link", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the thread and close every socket (idempotent)."""
        self._stopping = True
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        for sock in [*self._fronts, *self._up.values()]:
            sock.close()
        self._fronts.clear()
        self._up.clear()
        self._down.clear()

    def __enter__(self) -> LossyLink:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _blacked_out(self, now: float) -> bool:
        spec = self.spec
        if self._forced_blackout:
            return True
        if spec.blackout_at_s is None:
            return False
        since = now - self._started
        return spec.blackout_at_s <= since < spec.blackout_at_s + spec.blackout_s

    def _upstream(self, front: int, host: Address) -> socket.socket:
        key = (front, host)
        sock = self._up.get(key)
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((self._fronts[front].getsockname()[0], 0))
            sock.setblocking(False)
            self._up[key] = sock
            self._down[sock] = key
        return sock

    def _note(self, data: bytes, now: float) -> list[int] | None:
        """A trace entry for a host-to-board datagram (None when not tracing)."""
        if self._trace is None:
            return None
        kind = seq = host_us = hold = -1
        if len(data) >= HEADER.size:
            _, _, kind, _, _, _, seq, host_us = HEADER.unpack_from(data)
            if kind == _HEARTBEAT and len(data) > HEADER.size:
                hold = data[HEADER.size]
        entry = [kind, seq, host_us, hold == 1, int(now * _NS), -1, 0]
        self._trace.append(entry)
        return entry

    def _impair(
        self,
        data: bytes,
        sock: socket.socket,
        to: Address,
        c: LinkCounters,
        note: list[int] | None = None,
    ) -> None:
        spec, rng, now = self.spec, self._rng, time.monotonic()
        if self._blacked_out(now):
            c.blacked_out += 1
            return
        if rng.random() < spec.loss:
            c.dropped += 1
            return
        copies = 2 if rng.random() < spec.dup else 1
        c.duplicated += copies - 1
        for _ in range(copies):
            payload = data
            if payload and rng.random() < spec.corrupt:
                bit = rng.randrange(len(payload) * 8)
                flipped = bytearray(payload)
                flipped[bit // 8] ^= 1 << (bit % 8)
                payload = bytes(flipped)
                c.corrupted += 1
            delay = max(0.0, spec.delay_s + rng.uniform(-spec.jitter_s, spec.jitter_s))
            if rng.random() < spec.reorder:
                delay += spec.delay_s + 2 * spec.jitter_s + 1e-3
                c.reordered += 1
            self._order += 1
            first = note if note is not None and note[_DUE] < 0 else None
            if first is not None:
                first[_DUE] = int((now + delay) * _NS)
            heapq.heappush(
                self._queue, _Pending(now + delay, self._order, payload, sock, to, first)
            )

    def _flush(self, now: float) -> None:
        queue = self._queue
        while queue and queue[0].due <= now:
            item = heapq.heappop(queue)
            if item.note is not None:
                item.note[_SENT] = time.monotonic_ns()
            try:
                item.sock.sendto(item.data, item.to)
            except OSError:
                continue  # the far end went away: UDP loses it, as the network would

    def _run(self) -> None:
        while not self._stopping:
            now = time.monotonic()
            self._flush(now)
            timeout = 0.05
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0].due - now))
            socks = [*self._fronts, *self._down]
            try:
                readable, _, _ = select.select(socks, [], [], timeout)
            except (OSError, ValueError):
                return
            for sock in readable:
                self._read(sock)

    def _read(self, sock: socket.socket) -> None:
        for _ in range(256):
            try:
                data, addr = sock.recvfrom(4096)
            except BlockingIOError:
                return
            except OSError:
                return
            source = (str(addr[0]), int(addr[1]))
            if sock in self._down:
                front, host = self._down[sock]
                self.to_host.received += 1
                self._impair(data, self._fronts[front], host, self.to_host)
            else:
                front = self._fronts.index(sock)
                self.to_board.received += 1
                note = self._note(data, time.monotonic())
                self._impair(
                    data, self._upstream(front, source), self._boards[front], self.to_board, note
                )
