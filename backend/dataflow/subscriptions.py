"""Sinks of the graph: callbacks and bounded async iterators of a flow's new values."""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable
from types import TracebackType
from typing import TYPE_CHECKING, Generic, TypeVar

from .errors import DataflowError
from .stats import FlowFault

if TYPE_CHECKING:
    from .flow import Flow

T = TypeVar("T")

_log = logging.getLogger(__name__)


class Subscription(Generic[T]):
    """A callback called with each new value of a flow, right after the flow produced it.

    Callbacks run synchronously in the propagating task, so they should be quick (hand work
    to a queue or task). An exception in a callback is counted and kept in ``last_error``;
    the graph carries on.
    """

    __slots__ = ("_callback", "closed", "errors", "flow", "last_error")

    def __init__(self, flow: Flow[T], callback: Callable[[T], object]) -> None:
        self.flow = flow
        self._callback = callback
        self.closed = False
        self.errors = 0
        self.last_error: FlowFault | None = None

    def deliver(self, value: T) -> None:
        """Hand ``value`` to the callback (the flow catches what it raises)."""
        self._callback(value)

    def failed(self, exc: Exception, now: float) -> None:
        """Record an exception raised by the callback."""
        if self.errors == 0:
            _log.warning("subscriber of flow %r raised", self.flow.name, exc_info=exc)
        self.errors += 1
        self.last_error = FlowFault.from_exception(exc, now, self.last_error)

    def close(self) -> None:
        """Stop receiving values; idempotent."""
        if not self.closed:
            self.closed = True
            self.flow.detach(self)

    def end(self) -> None:
        """Called by the graph when the flow is removed."""
        self.closed = True


class Updates(Subscription[T]):
    """``async for value in flow.updates()``: new values through a bounded latest-wins queue."""

    __slots__ = ("_queue", "_waiter", "drops")

    def __init__(self, flow: Flow[T], maxsize: int = 1) -> None:
        if maxsize < 1:
            raise DataflowError(f"updates() needs maxsize >= 1, got {maxsize}")
        super().__init__(flow, self._put)
        self._queue: deque[T] = deque(maxlen=maxsize)
        self._waiter: asyncio.Future[None] | None = None
        self.drops = 0
        """Values dropped because the consumer fell behind."""

    def _put(self, value: T) -> None:
        queue = self._queue
        if len(queue) == queue.maxlen:
            self.drops += 1
            self.flow.stats.drops += 1
        queue.append(value)
        self._wake()

    def _wake(self) -> None:
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def end(self) -> None:
        """The flow is gone: let a waiting consumer finish."""
        super().end()
        self._wake()

    def close(self) -> None:
        """Detach; values already queued are still yielded, then iteration stops."""
        super().close()
        self._wake()

    def __aiter__(self) -> Updates[T]:
        return self

    async def __anext__(self) -> T:
        while not self._queue:
            if self.closed:
                raise StopAsyncIteration
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        return self._queue.popleft()

    async def __aenter__(self) -> Updates[T]:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def queued(self) -> int:
        """Values waiting to be consumed."""
        return len(self._queue)
