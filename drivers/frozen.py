"""A fast constructor for the frozen, slotted dataclasses made once per telemetry frame.

A frozen dataclass's ``__init__`` cannot assign its fields (its ``__setattr__`` refuses), so it
sets each one through ``object.__setattr__``: about 0.2 us a field, 5 us for a 24-field
``Telemetry``. At 2 kHz per board, the frame, its estimate and its power terms spent a
quarter of the receive path there. ``quick_constructor`` builds the same instance as an
unfrozen twin with the very same slots, whose ``__init__`` stores plainly, then turns it into
an instance of the frozen class (both layouts are equal, so Python allows the switch). The
result cannot be told apart: its type, fields, equality, hash, pickling and refused
assignment are the frozen class's own.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

from drivers.errors import DriverError

T = TypeVar("T")


def quick_constructor(cls: type[T]) -> Callable[..., T]:
    """A constructor of ``cls`` (a frozen, slotted dataclass) several times faster than it.

    Takes the same arguments as ``cls`` and returns a genuine ``cls``; the arguments are not
    type-checked by mypy, so use it only on the hot paths. Refused (``DriverError``) for a
    class it cannot build faithfully: not a frozen dataclass with slots, or one with a
    ``__post_init__``, a base other than ``object``, ``init=False`` or a hand-written
    ``__init__``, a field left out of ``__init__``, keyword-only or with a default factory.
    """
    name = getattr(cls, "__qualname__", repr(cls))
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in vars(cls):
        raise DriverError(f"{name} must be a dataclass(frozen=True, slots=True)")
    if hasattr(cls, "__post_init__"):
        raise DriverError(f"{name} has a __post_init__, which a quick constructor would skip")
    if cls.__bases__ != (object,):
        # A base's slots or fields would be laid out apart from the twin's.
        raise DriverError(f"{name} must derive from object alone, not {cls.__bases__}")
    init = vars(cls).get("__init__")
    code = getattr(init, "__code__", None)
    if not params.init or code is None or code.co_filename != "<string>":
        # init=False or a hand-written __init__ (the generated one is compiled from a
        # string, a written one from its module's file): its checks would be skipped.
        raise DriverError(f"{name} must keep the __init__ the dataclass generates")
    spec: list[tuple[str, Any, Any]] = []
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not field.init or field.default_factory is not dataclasses.MISSING or field.kw_only:
            raise DriverError(
                f"{name}.{field.name}: only plain fields"
                " (in __init__, no default factory, not keyword-only)"
            )
        spec.append((field.name, field.type, dataclasses.field(default=field.default)))
    # Same name, so a wrong call reads "Telemetry.__init__() missing ..."; no eq, repr or
    # match_args: the instance has the frozen class's own once built.
    twin = dataclasses.make_dataclass(
        cls.__name__, spec, slots=True, eq=False, repr=False, match_args=False
    )
    if vars(twin)["__slots__"] != vars(cls)["__slots__"]:
        raise DriverError(f"{name}: its slots differ from its fields")
    # Probe the switch once now, so a layout Python refuses fails at import, never per frame.
    try:
        probe: Any = object.__new__(twin)
        probe.__class__ = cls
    except TypeError as err:
        raise DriverError(
            f"{name}: its layout cannot be built by a quick constructor: {err}"
        ) from err

    def construct(*args: Any, **kwargs: Any) -> T:
        value = twin(*args, **kwargs)
        value.__class__ = cls  # equal layouts: only the type (and so its frozenness) changes
        return value  # type: ignore[no-any-return]

    construct.__doc__ = f"Build a {name} (as {name}(...) does, several times faster)."
    return construct
