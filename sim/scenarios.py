"""The scenario registry: which plant to build and what its boards are called.

A scenario turns (true parameters, board count, physics rate, options) into a
``sim.actuator.Plant`` with one actuator per board; ``ScenarioOptions`` holds the settings
beyond the name, and each scenario names the options it takes (others are refused).
``bench`` is the HypoSEA test bench; ``jimi`` (free in the plane, on the floor), ``boom``
(pitch locked) and ``stand`` (body clamped at an adjustable height, foot on a force plate)
are the robot with its two HypoSEAs (``sim.jimi_sea_plant``), boards ``Knee`` and ``Hip``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType

from sim.actuator import Plant
from sim.bench import BenchPlant
from sim.errors import ScenarioError
from sim.params import TrueParams


@dataclass(frozen=True, slots=True)
class ScenarioOptions:
    """Settings of a scenario beyond its name; None leaves the scenario's default."""

    stand_height_m: float | None = None
    """``stand`` only: height of the hip axis above the floor, where the body is clamped [m].
    The knee bends so that the foot stands on the force plate; heights the leg cannot reach
    from there are refused. None: the home posture's height (knee 1.4 rad)."""

    def given(self) -> tuple[str, ...]:
        """Names of the options that are set."""
        return tuple(f.name for f in fields(self) if getattr(self, f.name) is not None)


#: What a scenario's plant is built from: (params, count, physics_hz, options) -> the plant.
Builder = Callable[[TrueParams, int, float, ScenarioOptions], Plant]


@dataclass(frozen=True, slots=True)
class Scenario:
    """How to build one kind of emulated setup."""

    name: str
    description: str
    build: Builder
    """(params, count, physics_hz, options) -> the plant; call ``plant`` to have the options
    checked first."""
    board_names: Callable[[int], tuple[str, ...]]
    """count -> one name per actuator, in the plant's actuator order."""
    options: frozenset[str] = frozenset()
    """The ``ScenarioOptions`` fields this scenario takes."""

    def check(self, options: ScenarioOptions) -> None:
        """ScenarioError if ``options`` sets anything this scenario does not take."""
        foreign = [name for name in options.given() if name not in self.options]
        if foreign:
            takers = sorted(s.name for s in SCENARIOS.values() if set(foreign) <= s.options)
            raise ScenarioError(
                f"scenario {self.name!r} takes no {', '.join(foreign)} option "
                f"(only {', '.join(map(repr, takers)) or 'no scenario'} does)"
            )

    def plant(
        self,
        params: TrueParams,
        count: int,
        physics_hz: float,
        options: ScenarioOptions | None = None,
    ) -> Plant:
        """Check ``options`` against this scenario, then build its plant."""
        options = options or ScenarioOptions()
        self.check(options)
        return self.build(params, count, physics_hz, options)


def _bench_names(count: int) -> tuple[str, ...]:
    if count < 1:
        raise ScenarioError(f"bench count must be at least 1, got {count}")
    if count == 1:
        return ("Bench",)
    return tuple(f"Bench{k}" for k in range(1, count + 1))


def _build_bench(
    params: TrueParams, count: int, physics_hz: float, _options: ScenarioOptions
) -> Plant:
    return BenchPlant(params, count=count, physics_hz=physics_hz)


def _robot_names(count: int) -> tuple[str, ...]:
    # Imported here: the robot pulls in pinocchio (about a second), which the bench never needs.
    from sim.jimi_sea_plant import BOARD_NAMES

    # ``count`` counts robots here: one robot, two boards.
    if count != 1:
        raise ScenarioError(f"the JIMI scenarios emulate one robot (Knee, Hip), got count={count}")
    return BOARD_NAMES


def _robot_builder(mount: str) -> Builder:
    """``mount``: a ``backend.robot.scenario.Mount`` value (by name, imported lazily too)."""

    def build(params: TrueParams, count: int, physics_hz: float, options: ScenarioOptions) -> Plant:
        from backend.robot.scenario import Mount
        from sim.jimi_sea_plant import JimiSeaPlant

        _robot_names(count)
        return JimiSeaPlant(
            params, Mount(mount), physics_hz, stand_hip_height_m=options.stand_height_m
        )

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
            description="JIMI clamped on the test stand (adjustable height), the foot on a "
            "force plate",
            build=_robot_builder("stand"),
            board_names=_robot_names,
            options=frozenset({"stand_height_m"}),
        ),
    }
)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; ScenarioError lists the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown scenario {name!r}; known: {sorted(SCENARIOS)}") from None
