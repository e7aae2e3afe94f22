"""An event loop that never sleeps: its sockets are polled without blocking, turn after turn.

When a loop has nothing to do it blocks in its selector until a datagram or its next timer
is due, and the OS idles the core. Measured on a 2-core virtual machine, a loop woken from
such an idle wait came back 3-4 ms late now and then: the idle core halts, and it is the
hypervisor that must run it again. ``BusyPoll`` makes every poll of the loop's selector a
non-blocking one, so the loop's thread never gives up its core and nothing has to wake it;
the price is the whole core, busy all the time. A robot's host with a core to spare for its
receiving loop (one kept for it, e.g. with ``isolcpus``) can pay that; a shared machine
cannot, and the spinning thread takes its share from everything else on that core.
"""

from __future__ import annotations

import asyncio
import selectors
from typing import Any


class _NonBlockingSelector:
    """A selector whose every poll returns at once (everything else passes through)."""

    def __init__(self, inner: selectors.BaseSelector) -> None:
        self._inner = inner

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        """Poll the inner selector without waiting, whatever ``timeout`` the loop asked for."""
        return self._inner.select(0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class BusyPoll:
    """Between ``start`` and ``stop``, ``loop`` polls its selector without ever blocking.

    On a loop without a selector of its own (e.g. a proactor) ``available`` is False and
    nothing changes. Start it before a ``bench.loop_watch.LoopWatch`` is made for the same
    loop and stop it after the watch stops: each wraps the selector it finds.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._inner: selectors.BaseSelector | None = getattr(loop, "_selector", None)
        self.available = isinstance(self._inner, selectors.BaseSelector)
        """True when the loop's polls can be made non-blocking."""

    def start(self) -> None:
        """From the next poll on, never block."""
        if self.available and self._inner is not None:
            # The event loop's own selector attribute: the only seam between its polls.
            self._loop._selector = _NonBlockingSelector(self._inner)  # type: ignore[attr-defined]

    def stop(self) -> None:
        """Block in polls again, as the loop's own selector does."""
        if self.available and self._inner is not None:
            self._loop._selector = self._inner  # type: ignore[attr-defined]

    def __enter__(self) -> BusyPoll:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
