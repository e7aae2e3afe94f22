"""Immutable values: the sentinels of the engine and the freezer every flowing value passes.

Values are only born and collected, never modified (the seed's epochal model of state). The
engine enforces that at the door: numpy arrays are made read-only, tuples and frozen dataclasses
are frozen field by field, and mutable containers are refused with a message naming the fix.
"""

from __future__ import annotations

import dataclasses
import enum
import operator
import types
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Final, TypeAlias, TypeVar

import numpy as np

from .errors import MutableValueError

T = TypeVar("T")


class Sentinel(enum.Enum):
    """Markers that are not values: an enum so that identity checks are cheap and typed."""

    NO_VALUE = "no value"
    """A flow that has not produced anything yet holds this."""
    NOTHING = "nothing"
    """Returned by a flow function: keep the previous value and do not notify dependents."""

    def __repr__(self) -> str:
        return self.name


NO_VALUE: Final = Sentinel.NO_VALUE
NOTHING: Final = Sentinel.NOTHING

ATOMS: Final[frozenset[type]] = frozenset(
    {int, float, complex, bool, str, bytes, type(None), frozenset, range, Sentinel}
)
"""Types whose instances cannot change: checked by exact type first, the hot path."""
_MUTABLE_HINTS: Final[Mapping[type, str]] = types.MappingProxyType(
    {
        list: "use a tuple",
        dict: "use a frozen dataclass or types.MappingProxyType",
        set: "use a frozenset",
        bytearray: "use bytes",
    }
)


_Fields: TypeAlias = tuple[tuple[str, ...], Callable[[Any], tuple[Any, ...]]]


def fields_getter(names: Sequence[str]) -> Callable[[Any], tuple[Any, ...]]:
    """A getter of the attributes ``names`` of a value as one tuple, whatever their number
    (``attrgetter`` of one name returns the bare value, of none it cannot be built)."""
    if len(names) > 1:
        return operator.attrgetter(*names)
    fixed = tuple(names)
    return lambda value: tuple(getattr(value, name) for name in fixed)


def _is_immutably_backed(array: np.ndarray[Any, Any]) -> bool:
    """True when no writeable ndarray anywhere under ``array`` could change its data."""
    node: object = array
    while isinstance(node, np.ndarray):
        if node.flags.writeable:
            return False
        node = node.base
    # A non-ndarray base (bytes, mmap opened read-only) is trusted as the array's owner.
    return True


def freeze_array(array: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    """Return ``array`` read-only, without copying when it owns its data.

    An array that owns its buffer is frozen in place with ``setflags(write=False)``: a producer
    that later tries to reuse the buffer gets a ``ValueError`` instead of silently changing a
    value others hold. A view of writeable memory is copied first, because freezing the view
    alone would not stop writes through its base.
    """
    if not array.flags.writeable and _is_immutably_backed(array):
        return array
    if array.base is not None:
        array = array.copy()
    array.setflags(write=False)
    return array


class Freezer:
    """Freezes values on their way into the graph; caches dataclass field names per type."""

    __slots__ = ("_fields",)

    def __init__(self) -> None:
        # Per frozen dataclass type: its field names and one getter reading them all at once.
        self._fields: dict[type, _Fields] = {}

    def __call__(self, value: T) -> T:
        """Return ``value`` made immutable, or raise ``MutableValueError`` if it cannot be."""
        kind = type(value)
        if kind in ATOMS:
            return value
        known = self._fields.get(kind)
        if known is not None:
            # A frozen dataclass type seen before: the hot path of every telemetry value
            # (``_freeze_fields`` returns at once when its fields are all numbers).
            frozen: T = self._freeze_fields(value, known)
            return frozen
        frozen = self._freeze(value, kind)
        return frozen

    def _freeze(self, value: Any, kind: type) -> Any:
        if isinstance(value, np.ndarray):
            return freeze_array(value)
        if isinstance(value, np.generic | types.MappingProxyType):
            return value
        if isinstance(value, tuple):
            atoms = ATOMS
            if all(type(item) in atoms for item in value):
                return value
            frozen = tuple(self(item) for item in value)
            # Keep the caller's tuple when nothing changed: values may share structure.
            if all(a is b for a, b in zip(frozen, value, strict=True)):
                return value
            return frozen if kind is tuple else kind(*frozen)  # a namedtuple keeps its type
        hint = _MUTABLE_HINTS.get(kind)
        if hint is not None:
            raise MutableValueError(f"a flowing value cannot be a {kind.__name__}: {hint}")
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return self._freeze_dataclass(value, kind)
        # Anything else (an opaque library object) is trusted; we cannot look inside.
        return value

    def _freeze_dataclass(self, value: Any, kind: type) -> Any:
        known = self._fields.get(kind)
        if known is None:
            params = getattr(kind, "__dataclass_params__", None)
            if params is None or not params.frozen:
                raise MutableValueError(
                    f"a flowing value cannot be a mutable {kind.__name__}: "
                    "declare it @dataclass(frozen=True)"
                )
            names = tuple(f.name for f in dataclasses.fields(value))
            known = self._fields[kind] = (names, fields_getter(names))
        return self._freeze_fields(value, known)

    def _freeze_fields(self, value: Any, known: _Fields) -> Any:
        names, getter = known
        atoms = ATOMS
        held = getter(value)
        # Fields of numbers only (an estimate, power terms): one C-level pass, no loop.
        if atoms.issuperset(map(type, held)):
            return value
        for name, old in zip(names, held, strict=True):
            if type(old) in atoms:
                continue  # most fields are numbers: no call, no rebinding
            new = self(old)
            if new is not old:
                # The instance is fresh from a flow function and frozen from here on; this is
                # its last moment of construction, so the frozen-dataclass escape hatch is fine.
                object.__setattr__(value, name, new)
        return value


def freeze(value: T) -> T:
    """Return ``value`` made immutable (read-only arrays, frozen containers) or raise."""
    return Freezer()(value)
