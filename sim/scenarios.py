"""The scenario registry: which plant to build and what its boards are called.

A scenario turns (true parameters, board count, physics rate) into a ``sim.actuator.Plant``
with one actuator per board. ``bench`` is the HypoSEA test bench; ``jimi`` (free in the
plane, on the floor), ``boom`` (pitch locked) and ``stand`` (body clamped, foot on a force plate)
are the robot with its two HypoSEAs (``sim.jimi_sea_plant``), boards ``Knee`` and ``Hip``.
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


def _robot_names(count: int) -> tuple[str, ...]:
    # Imported here: the robot pulls in pinocchio (about a second), which the bench never needs.
    from sim.jimi_sea_plant import BOARD_NAMES

    # ``count`` counts robots here: one robot, two boards.
    if count != 1:
        raise ScenarioError(f"the JIMI scenarios emulate one robot (Knee, Hip), got count={count}")
    return BOARD_NAMES


def _robot_builder(mount: str) -> Callable[[TrueParams, int, float], Plant]:
    """``mount``: a ``backend.robot.scenario.Mount`` value (by name, imported lazily too)."""

    def build(params: TrueParams, count: int, physics_hz: float) -> Plant:
        from backend.robot.scenario import Mount
        from sim.jimi_sea_plant import JimiSeaPlant

        _robot_names(count)
        return JimiSeaPlant(params, Mount(mount), physics_hz)

    return build


SCENARIOS: Mapping[str, Scenario] = MappingProxyType(
    {
        "bench": Scenario(
            name="bench",
            description="HypoSEA-v2 test bench: a 0.3 m pendulum with a 2 kg mass, per board",
            build=_build_bench,
            board_names=_bench_names,
        ),
        "jimi": Scenario(
            name="jimi",
            description="JIMI free in the sagittal plane on the floor, standing at home",
            build=_robot_builder("free"),
            board_names=_robot_names,
        ),
        "boom": Scenario(
            name="boom",
            description="JIMI on a pitch-locking boom, standing at home",
            build=_robot_builder("boom"),
            board_names=_robot_names,
        ),
        "stand": Scenario(
            name="stand",
            description="JIMI clamped on the test stand, the foot on a force plate",
            build=_robot_builder("stand"),
            board_names=_robot_names,
        ),
    }
)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; ScenarioError lists the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}; known: {sorted(SCENARIOS)}") from None
