"""The lossy link in a process of its own: ``LinkProcess`` starts it, asks it for its trace
and counters and switches its blackout; ``python -m sim.link_process`` is the child.

Beside a busy emulator loop (or any Python work) in one interpreter, the link's thread
waits for the interpreter lock and forwards datagrams late: a soak measured feeds up to
269 ms late, which the board saw as host lateness. In its own process the link keeps its
own time, as a network does.

The child prints one ready line, ``{"endpoints": [[host, port], ...]}``, once its front
sockets are bound, then answers one JSON request per stdin line with one JSON reply line
carrying the request's ``id``:

- ``{"op": "blackout", "on": true}``: force a blackout on (or off); ``{"ok": true}``;
- ``{"op": "trace", "since_ns": N}``: the traced host-to-board datagrams read at or after
  ``N`` (monotonic, the same clock in every process) and the one read last before it, as
  ``Carried`` fields in order;
- ``{"op": "counters"}``: ``{"to_board": {...}, "to_host": {...}}`` (``LinkCounters``).

A malformed request gets ``{"ok": false, "error": ...}`` and changes nothing. The child ends
when its stdin closes (the parent is gone) or on SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, fields
from types import TracebackType
from typing import Any, Final

from backend.child_process import ChildProcess, ChildProcessStartError, json_record
from sim.errors import SimError
from sim.link import Address, Carried, LinkSpec, LossyLink

#: How long the child may take to bind its sockets and say so [s].
START_TIMEOUT_S: Final = 20.0
#: How long a request may wait for its reply [s].
REPLY_TIMEOUT_S: Final = 5.0
_SPEC_FIELDS: Final = frozenset(f.name for f in fields(LinkSpec))


def _ready(line: str) -> list[Address] | None:
    record = json_record(line, "endpoints")
    if record is None:
        return None
    return [(str(host), int(port)) for host, port in record["endpoints"]]


class LinkProcess:
    """A context manager: a ``LossyLink`` in front of ``boards``, run by a child process."""

    def __init__(
        self, spec: LinkSpec, boards: list[Address], host: str = "127.0.0.1", trace: int = 0
    ) -> None:
        self.spec = spec
        self._cmd = [
            sys.executable, "-m", "sim.link_process", "--spec", json.dumps(asdict(spec)),
            "--host", host, "--trace", str(trace),
            *(arg for h, p in boards for arg in ("--board", f"{h}:{p}")),
        ]  # fmt: skip
        self._child: ChildProcess | None = None
        self._lock = threading.Lock()
        self._id = 0
        self.endpoints: list[Address] = []
        """Front addresses hosts should talk to, one per board, once started."""

    def start(self) -> None:
        """Start the child and wait for its ready line (``SimError`` with its stderr)."""
        child = ChildProcess(self._cmd, name="the link process", stdin=True)
        try:
            self.endpoints = child.ready(_ready, START_TIMEOUT_S)
        except ChildProcessStartError as err:
            raise SimError(str(err)) from err
        self._child = child

    def close(self) -> None:
        """End the child: terminate, then kill (idempotent)."""
        if self._child is not None:
            self._child.end()
            self._child = None

    def __enter__(self) -> LinkProcess:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def request(self, op: str, **args: Any) -> dict[str, Any]:
        """Send one request and return its reply (``SimError`` if refused or unanswered)."""
        with self._lock:
            child = self._child
            if child is None:
                raise SimError(f"the link process is not running (asked for {op!r})")
            self._id += 1
            try:
                child.send(json.dumps({"op": op, "id": self._id, **args}))
            except ChildProcessStartError as err:
                raise SimError(str(err)) from err
            deadline = time.monotonic() + REPLY_TIMEOUT_S
            reply: dict[str, Any] = {}
            # A reply to an earlier request that timed out comes first: skip it.
            while reply.get("id") != self._id:
                line = child.line(deadline - time.monotonic())
                if line is None and child.at_end:
                    self._child = None
                    child.end()  # its stderr is complete once it has exited
                    raise SimError(child.failure(f"ended before it answered {op!r}"))
                if line is None:
                    raise SimError(
                        f"the link process did not answer {op!r} within {REPLY_TIMEOUT_S} s"
                    )
                reply = _reply_of(op, line)
        if not reply.get("ok"):
            raise SimError(f"the link process refused {op!r}: {reply.get('error')}")
        return reply

    def blackout(self, on: bool) -> None:
        """Force a blackout on or off; in force when this returns."""
        self.request("blackout", on=on)

    def trace(self, since_ns: int = 0) -> tuple[Carried, ...]:
        """The traced host-to-board datagrams read at or after ``since_ns``, oldest first."""
        entries = self.request("trace", since_ns=since_ns)["trace"]
        return tuple(
            Carried(kind, seq, host_us, bool(hold), read, due, sent)
            for kind, seq, host_us, hold, read, due, sent in entries
        )

    def counters(self) -> dict[str, dict[str, int]]:
        """What the link did so far, per direction (``to_board``, ``to_host``)."""
        reply = self.request("counters")
        return {"to_board": reply["to_board"], "to_host": reply["to_host"]}


def _reply_of(op: str, line: str) -> dict[str, Any]:
    """The reply a line carries (``SimError`` if it is not a JSON object)."""
    try:
        reply = json.loads(line)
    except ValueError:
        reply = None
    if not isinstance(reply, dict):
        raise SimError(f"the link process answered {op!r} with {line[:80]!r}, not a JSON object")
    return reply


# ----------------------------------------------------------------------------- the child
def _answer(link: LossyLink, line: str) -> dict[str, Any]:
    """The reply to one request line, with the request's ``id`` (an error reply for anything
    malformed)."""
    try:
        request = json.loads(line)
    except ValueError:
        return {"ok": False, "error": f"not JSON: {line[:80]!r}"}
    if not isinstance(request, dict):
        return {"ok": False, "error": f"not a JSON object: {line[:80]!r}"}
    return {"id": request.get("id"), **_reply(link, request, line)}


def _reply(link: LossyLink, request: dict[str, Any], line: str) -> dict[str, Any]:
    op = request.get("op")
    if op == "blackout" and isinstance(request.get("on"), bool):
        link.blackout(request["on"])
        return {"ok": True}
    if op == "trace" and type(request.get("since_ns", 0)) is int:
        trace = link.trace(request.get("since_ns", 0))
        rows = [[c.kind, c.seq, c.host_us, c.hold, c.read_ns, c.due_ns, c.sent_ns] for c in trace]
        return {"ok": True, "trace": rows}
    if op == "counters":
        return {"ok": True, "to_board": vars(link.to_board), "to_host": vars(link.to_host)}
    return {
        "ok": False,
        "error": f"unknown request {line[:80]!r}; allowed: blackout (on: true/false), "
        "trace (since_ns: an integer), counters",
    }


def _board(text: str) -> Address:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the link until stdin closes, answering requests (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m sim.link_process")
    parser.add_argument("--spec", required=True, help="the LinkSpec's fields as JSON")
    parser.add_argument(
        "--board", type=_board, action="append", required=True, help="HOST:PORT, one per board"
    )
    parser.add_argument("--host", default="127.0.0.1", help="where the fronts listen")
    parser.add_argument("--trace", type=int, default=0, help="host datagrams kept in the trace")
    args = parser.parse_args(argv)
    values = json.loads(args.spec)
    if not isinstance(values, dict) or not set(values) <= _SPEC_FIELDS:
        parser.error(f"--spec: expected a JSON object of {sorted(_SPEC_FIELDS)}")
    with LossyLink(LinkSpec(**values), args.board, host=args.host, trace=args.trace) as link:
        print(json.dumps({"endpoints": link.endpoints}), flush=True)
        for line in sys.stdin:
            print(json.dumps(_answer(link, line.strip())), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
