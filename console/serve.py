"""Serving the app with uvicorn, in the foreground (``jimi console``) or in a thread (tests).

The listening socket is bound before uvicorn starts, so port 0 works and the URL (with the
token) is known, and printable, before the first request.
"""

from __future__ import annotations

import socket
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import uvicorn

from backend.child_process import ChildProcess
from console.app import create_app
from console.errors import ConsoleError
from console.runtime import ConsoleSettings


def announced_url(line: str) -> str | None:
    """The page's URL if ``line`` is what ``jimi console`` prints once it listens (the
    ``url`` below), else None: what a process that started the console waits for."""
    line = line.strip()
    return line if line.startswith("http://") and "/?token=" in line else None


def start_console_process(
    boards: Sequence[tuple[str, int]],
    audit_log: Path,
    timeout_s: float,
    extra: Sequence[str] = (),
) -> tuple[ChildProcess, str]:
    """``jimi console`` on ``boards`` (host, port; none: on its own emulator) on an ephemeral
    port, in its own process, with ``extra`` arguments; the process and its page's URL once
    it listens (``ChildProcessStartError`` with its stderr if it fails or stays silent for
    ``timeout_s``)."""
    cmd = [
        sys.executable, "-m", "console.cli", "console", "--port", "0",
        "--audit-log", str(audit_log), *extra,
    ]  # fmt: skip
    if boards:
        cmd += ["--boards", *(f"{h}:{p}" for h, p in boards)]
    child = ChildProcess(cmd, name="the console")
    return child, child.ready(announced_url, timeout_s)


class ConsoleServer:
    """The console on host:port; ``url`` carries the access token."""

    def __init__(self, settings: ConsoleSettings, host: str = "127.0.0.1", port: int = 8000):
        self.settings = settings
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, port))
        except OSError as err:
            self._sock.close()
            raise ConsoleError("BIND_FAILED", f"cannot listen on {host}:{port}: {err}") from err
        self.host, self.port = self._sock.getsockname()[:2]
        config = uvicorn.Config(
            create_app(settings),
            log_level="warning",
            ws="websockets-sansio",
            # Larger frames close the socket (1009); console/messages.py refuses > 16 kB.
            ws_max_size=256 * 1024,
            lifespan="on",
        )
        self._server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None

    @property
    def base_url(self) -> str:
        """``http://host:port`` without the token."""
        return f"http://{self.host}:{self.port}"

    @property
    def url(self) -> str:
        """The page's URL with the access token: what an operator opens."""
        return f"{self.base_url}/?token={self.settings.token}"

    def run(self) -> bool:
        """Serve in this thread until interrupted (Ctrl-C stops uvicorn cleanly).

        Returns False when the app failed to start (uvicorn has logged why).
        """
        self._server.run(sockets=[self._sock])
        return bool(self._server.started)

    def start(self, timeout_s: float = 10.0) -> None:
        """Serve in a background thread; return once the app has started."""
        self._thread = threading.Thread(
            target=self._server.run,
            kwargs={"sockets": [self._sock]},
            name="jimi-console",
            daemon=True,
        )
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise ConsoleError("START_FAILED", "the console server did not start")
            time.sleep(0.02)

    def stop(self) -> None:
        """Stop serving and wait for the app's shutdown (boards released)."""
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self._sock.close()

    def __enter__(self) -> ConsoleServer:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
