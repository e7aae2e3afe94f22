"""The dataflow engine's exception family, part of the backend room's ``BackendError`` family."""

from __future__ import annotations

from backend.errors import BackendError


class DataflowError(BackendError):
    """Something was asked of the dataflow graph that it cannot do."""


class CycleError(DataflowError):
    """Wiring would make a flow depend on itself; ``cycle`` names the loop, first to last."""

    def __init__(self, cycle: tuple[str, ...]) -> None:
        loop = " -> ".join(cycle)
        super().__init__(
            f"wiring refused: it would create the cycle {loop}; "
            "a flow may only read flows that do not depend on it"
        )
        self.cycle = cycle


class FlowRemovedError(DataflowError):
    """The flow was removed from its graph; its handle is dead."""


class FlowNotFoundError(DataflowError, KeyError):
    """No flow of that name exists in the graph."""

    def __str__(self) -> str:
        # KeyError quotes its argument; a message reads better unquoted.
        return str(self.args[0]) if self.args else ""


class DuplicateNameError(DataflowError):
    """A flow of that name already exists in the graph."""


class HasDependentsError(DataflowError):
    """Removal refused: other flows read this one (pass ``cascade=True`` to remove them too)."""

    def __init__(self, name: str, dependents: tuple[str, ...]) -> None:
        super().__init__(
            f"cannot remove flow {name!r}: flows {', '.join(map(repr, dependents))} read it; "
            "remove them first or call remove(..., cascade=True)"
        )
        self.dependents = dependents


class NoValueError(DataflowError):
    """The flow has not produced a value yet."""


class MutableValueError(DataflowError, TypeError):
    """A value that should flow is mutable (a list, dict, set or non-frozen dataclass)."""


class WrongThreadError(DataflowError):
    """A loop-thread-only method was called from another thread."""


class TriggerError(DataflowError, ValueError):
    """A trigger is malformed or names flows the flow does not read."""
