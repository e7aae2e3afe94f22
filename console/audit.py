"""The append-only audit log: every request that acts on a board, who sent it, and what came of it.

One JSON object per line, written and flushed as each request finishes (accepted or refused,
with the reason), so the log is complete up to the last finished request even if the
console is killed. Reads (ping, config and parameter requests) are not logged.

A jog renews its lease about 50 times a second, so accepted ``Jog`` messages are not logged
one by one: the jog driver writes one ``JogStart`` entry when a lease starts (who, boards,
limits) and one ``JogEnd`` when it ends (why, how far each board moved, how many renewals).
A refused ``Jog`` is still logged like any other refusal.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import IO, Any

from console.errors import ConsoleError

#: Requests that only read: no need to account for them.
_READS = frozenset({"Ping", "RequestConfig", "ObserverParamsRequest"})
#: Accepted requests that a coalesced entry accounts for instead (see ``event``).
_COALESCED = frozenset({"Jog"})


class AuditLog:
    """Appends one line per acting request to a file (or keeps nothing when ``path`` is None)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._file: IO[str] | None = None
        self.entries = 0
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                self._file = open(path, "a", encoding="utf-8")  # noqa: SIM115 (kept open)
            except OSError as err:
                raise ConsoleError("AUDIT", f"cannot open the audit log {path}: {err}") from err

    def record(
        self,
        session: str,
        client: str,
        request: Any,
        outcome: str,
        error: ConsoleError | None = None,
    ) -> None:
        """Log one finished request (``outcome``: accepted or refused)."""
        kind = type(request).__name__
        if kind in _READS or (kind in _COALESCED and outcome == "accepted"):
            return
        self.event(session, client, kind, _arguments(request), outcome, error)

    def event(
        self,
        session: str,
        client: str,
        kind: str,
        args: Mapping[str, Any],
        outcome: str = "accepted",
        error: ConsoleError | None = None,
    ) -> None:
        """Log one entry of ``kind`` with ``args`` (e.g. the start or end of a jog lease)."""
        if self._file is None:
            return
        now_ns = time.time_ns()
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(now_ns // 10**9))
        entry = {
            "t": f"{stamp}.{now_ns % 10**9 // 10**6:03d}Z",
            "session": session,
            "client": client,
            "request": kind,
            "args": dict(args),
            "outcome": outcome,
        }
        if error is not None:
            entry["code"] = error.code
            entry["reason"] = str(error)
        self._file.write(json.dumps(entry, default=str) + "\n")
        self._file.flush()
        self.entries += 1

    def close(self) -> None:
        """Flush to disk and close."""
        if self._file is not None:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._file = None


def _arguments(request: Any) -> dict[str, Any]:
    """A request's fields but its id; mappings as plain dicts (``asdict`` cannot copy a
    read-only ``MappingProxyType``, such as a jog's axes)."""
    if not is_dataclass(request):
        return {}
    out: dict[str, Any] = {}
    for f in fields(request):
        value = getattr(request, f.name)
        out[f.name] = dict(value) if isinstance(value, Mapping) else value
    out.pop("id", None)
    return out
