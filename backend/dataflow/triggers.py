"""Recompute triggers: *when* a flow recomputes, kept apart from *what* it reads.

A flow's inputs say which values its function receives; its trigger says which events make
it run. ``graph.flow(fn, inputs=[a, b], trigger=on(a))`` reads ``b`` but only runs when ``a``
changes. Triggers combine with ``|`` (either fires) and ``&`` (both fire in the same wave).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

from .errors import TriggerError

if TYPE_CHECKING:
    from .flow import Flow

Changed = Callable[["Flow[Any]"], bool]
"""Tells whether an input flow changed in the wave being propagated."""


class Trigger(ABC):
    """Decides whether a flow recomputes; immutable, shareable between flows."""

    __slots__ = ()

    def __or__(self, other: Trigger) -> Trigger:
        return AnyOf(_flatten(AnyOf, (self, other)))

    def __and__(self, other: Trigger) -> Trigger:
        return AllOf(_flatten(AllOf, (self, other)))

    @abstractmethod
    def watched(self, inputs: Sequence[Flow[Any]]) -> tuple[Flow[Any], ...]:
        """Inputs whose change can fire this trigger (a superset is fine, never a subset)."""

    @abstractmethod
    def fires(self, inputs: Sequence[Flow[Any]], changed: Changed, args: Sequence[Any]) -> bool:
        """True if the flow should recompute now, given what changed and the input values."""

    @property
    def period_s(self) -> float | None:
        """The period of a scheduled recompute, or None when the trigger is event-driven."""
        return None

    @property
    def simple(self) -> bool:
        """True when ``fires`` is exactly "some watched input changed" (the fast path)."""
        return False

    def validate(self, inputs: Sequence[Flow[Any]]) -> None:
        """Raise ``TriggerError`` if the trigger cannot work with these inputs."""
        return None  # most triggers work with any inputs

    @abstractmethod
    def describe(self) -> str:
        """A short text for graph drawings and the console, e.g. ``on(a) | every(0.01)``."""

    def __str__(self) -> str:
        return self.describe()


def _flatten(kind: type[AnyOf] | type[AllOf], parts: tuple[Trigger, ...]) -> tuple[Trigger, ...]:
    """Merge nested unions (or intersections) so ``a | b | c`` is one flat node."""
    flat: list[Trigger] = []
    for part in parts:
        flat.extend(part.parts if isinstance(part, kind) else (part,))
    return tuple(flat)


@dataclass(frozen=True, slots=True)
class OnAny(Trigger):
    """Recompute whenever any input changes (the default)."""

    def watched(self, inputs: Sequence[Flow[Any]]) -> tuple[Flow[Any], ...]:
        """All inputs."""
        return tuple(inputs)

    def fires(self, inputs: Sequence[Flow[Any]], changed: Changed, args: Sequence[Any]) -> bool:
        """True if any input changed."""
        return any(changed(flow) for flow in inputs)

    @property
    def simple(self) -> bool:
        """Always the fast path."""
        return True

    def describe(self) -> str:
        """``on_any``."""
        return "on_any"


@dataclass(frozen=True, slots=True)
class On(Trigger):
    """Recompute when one of the named inputs changes; the other inputs are only read."""

    flows: tuple[Flow[Any], ...]
    """The inputs that fire the trigger; each must be among the flow's inputs."""

    def watched(self, inputs: Sequence[Flow[Any]]) -> tuple[Flow[Any], ...]:
        """The named flows."""
        return self.flows

    def fires(self, inputs: Sequence[Flow[Any]], changed: Changed, args: Sequence[Any]) -> bool:
        """True if a named flow changed."""
        return any(changed(flow) for flow in self.flows)

    @property
    def simple(self) -> bool:
        """Always the fast path."""
        return True

    def validate(self, inputs: Sequence[Flow[Any]]) -> None:
        """Every named flow must be an input: a trigger cannot watch what the flow never reads."""
        for flow in self.flows:
            if not any(flow is inp for inp in inputs):
                names = ", ".join(repr(i.name) for i in inputs) or "none"
                raise TriggerError(
                    f"on({flow.name!r}) names a flow that is not an input (inputs: {names}); "
                    "add it to inputs"
                )

    def describe(self) -> str:
        """``on(a, b)``."""
        return f"on({', '.join(flow.name for flow in self.flows)})"


@dataclass(frozen=True, slots=True)
class Every(Trigger):
    """Recompute on a fixed period from the graph's scheduler (drift-compensated)."""

    period: float
    """Seconds between recomputes."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period) and self.period > 0.0):
            raise TriggerError(f"every() needs a finite period > 0 s, got {self.period!r}")

    def watched(self, inputs: Sequence[Flow[Any]]) -> tuple[Flow[Any], ...]:
        """No input: only the clock fires it."""
        return ()

    def fires(self, inputs: Sequence[Flow[Any]], changed: Changed, args: Sequence[Any]) -> bool:
        """Never on a change; the scheduler runs the flow directly."""
        return False

    @property
    def period_s(self) -> float | None:
        """The period."""
        return self.period

    @property
    def simple(self) -> bool:
        """Nothing to evaluate on a change."""
        return True

    def describe(self) -> str:
        """``every(0.01)``."""
        return f"every({self.period:g})"


@dataclass(frozen=True, slots=True)
class Predicate(Trigger):
    """Recompute when an input changes and ``test(*input_values)`` is true."""

    test: Callable[..., bool]
    """Called with the input values, in input order; an exception faults the flow."""

    def watched(self, inputs: Sequence[Flow[Any]]) -> tuple[Flow[Any], ...]:
        """All inputs."""
        return tuple(inputs)

    def fires(self, inputs: Sequence[Flow[Any]], changed: Changed, args: Sequence[Any]) -> bool:
        """True if an input changed and the test passes on the current values."""
        return any(changed(flow) for flow in inputs) and bool(self.test(*args))

    def describe(self) -> str:
        """``predicate(name)``."""
        return f"predicate({getattr(self.test, '__name__', 'fn')})"


@dataclass(frozen=True, slots=True)
class AnyOf(Trigger):
    """Fires when any part fires; built by ``|``."""

    parts: tuple[Trigger, ...]
    """The alternatives."""

    def watched(self, inputs: Sequence[Flow[Any]]) -> tuple[Flow[Any], ...]:
        """The union of the parts' watched inputs, in first-seen order."""
        return _union(part.watched(inputs) for part in self.parts)

    def fires(self, inputs: Sequence[Flow[Any]], changed: Changed, args: Sequence[Any]) -> bool:
        """True if a part fires."""
        return any(part.fires(inputs, changed, args) for part in self.parts)

    @property
    def period_s(self) -> float | None:
        """The shortest period among the parts."""
        periods = [p.period_s for p in self.parts if p.period_s is not None]
        return min(periods) if periods else None

    @property
    def simple(self) -> bool:
        """Simple when every part is."""
        return all(part.simple for part in self.parts)

    def validate(self, inputs: Sequence[Flow[Any]]) -> None:
        """Validate every part."""
        for part in self.parts:
            part.validate(inputs)

    def describe(self) -> str:
        """``a | b``."""
        return " | ".join(_paren(part) for part in self.parts)


@dataclass(frozen=True, slots=True)
class AllOf(Trigger):
    """Fires when every part fires in the same wave; built by ``&``."""

    parts: tuple[Trigger, ...]
    """The conditions."""

    def __post_init__(self) -> None:
        if any(part.period_s is not None for part in self.parts):
            raise TriggerError(
                "every() cannot be combined with &: a clock tick is not a change; "
                "use | to add a period, or predicate() to filter changes"
            )

    def watched(self, inputs: Sequence[Flow[Any]]) -> tuple[Flow[Any], ...]:
        """The union of the parts' watched inputs (a superset of what can fire it)."""
        return _union(part.watched(inputs) for part in self.parts)

    def fires(self, inputs: Sequence[Flow[Any]], changed: Changed, args: Sequence[Any]) -> bool:
        """True if all parts fire."""
        return all(part.fires(inputs, changed, args) for part in self.parts)

    def validate(self, inputs: Sequence[Flow[Any]]) -> None:
        """Validate every part."""
        for part in self.parts:
            part.validate(inputs)

    def describe(self) -> str:
        """``a & b``."""
        return " & ".join(_paren(part) for part in self.parts)


def _union(groups: Any) -> tuple[Flow[Any], ...]:
    seen: list[Flow[Any]] = []
    for group in groups:
        for flow in group:
            if not any(flow is s for s in seen):
                seen.append(flow)
    return tuple(seen)


def _paren(trigger: Trigger) -> str:
    text = trigger.describe()
    return f"({text})" if isinstance(trigger, AnyOf | AllOf) else text


on_any: Final[Trigger] = OnAny()
"""Recompute whenever any input changes."""


def on(*flows: Flow[Any]) -> Trigger:
    """Recompute when one of ``flows`` (each an input of the flow) changes."""
    if not flows:
        raise TriggerError("on() needs at least one flow; use on_any to fire on every input")
    return On(tuple(flows))


def every(period: float) -> Trigger:
    """Recompute every ``period`` seconds, on the latest inputs."""
    return Every(float(period))


def predicate(test: Callable[..., bool]) -> Trigger:
    """Recompute when an input changes and ``test(*input_values)`` is true."""
    return Predicate(test)
