"""One exception family per room: every exception class defined in backend/ is a
BackendError (so a caller can catch the room's refusals in one clause), and a JimiError."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import backend
from backend.errors import BackendError
from drivers.errors import JimiError


def _backend_exceptions() -> list[type[BaseException]]:
    found: list[type[BaseException]] = []
    for info in pkgutil.walk_packages(backend.__path__, "backend."):
        module = importlib.import_module(info.name)
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if issubclass(obj, BaseException) and obj.__module__ == info.name:
                found.append(obj)
    return found


def test_every_backend_exception_is_of_the_backend_family() -> None:
    classes = _backend_exceptions()
    assert len(classes) >= 15, [c.__name__ for c in classes]  # the walk found the room
    strays = [f"{c.__module__}.{c.__name__}" for c in classes if not issubclass(c, BackendError)]
    assert not strays, strays
    assert all(issubclass(c, JimiError) for c in classes)
