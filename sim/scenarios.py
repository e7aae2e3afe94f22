"""The scenario registry: which plant to build and what its boards are called.

A scenario turns (true parameters, board count, physics rate) into a ``sim.actuator.Plant``
with one actuator per board. ``bench`` is the HypoSEA test bench; further scenarios (the
JIMI leg, the test stand) are added as entries of ``SCENARIOS``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from sim.actuator import Plant
from sim.bench import BenchPlant
from sim.errors import ScenarioError
from sim.params import TrueParams


@dataclass(frozen=True, slots=True)
class Scenario:
    """How to build one kind of emulated setup."""

    name: str
    description: str
    build: Callable[[TrueParams, int, float], Plant]
    """(params, count, physics_hz) -> the plant."""
    board_names: Callable[[int], tuple[str, ...]]
    """count -> one name per actuator, in the plant's actuator order."""


def _bench_names(count: int) -> tuple[str, ...]:
    if count < 1:
        raise ScenarioError(f"bench count must be at least 1, got {count}")
    if count == 1:
        return ("Bench",)
    return tuple(f"Bench{k}" for k in range(1, count + 1))


def _build_bench(params: TrueParams, count: int, physics_hz: float) -> Plant:
    return BenchPlant(params, count=count, physics_hz=physics_hz)


SCENARIOS: Mapping[str, Scenario] = MappingProxyType(
    {
        "bench": Scenario(
            name="bench",
            description="HypoSEA-v2 test bench: a 0.3 m pendulum with a 2 kg mass, per board",
            build=_build_bench,
            board_names=_bench_names,
        ),
    }
)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; ScenarioError lists the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}; known: {sorted(SCENARIOS)}") from None
