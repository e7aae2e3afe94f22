"""drivers.frozen: the quick constructors build values that cannot be told from the real ones."""

from __future__ import annotations

import dataclasses
import math
import pickle
from dataclasses import astuple, fields
from typing import Any

import pytest

from backend.observer import HypoSeaObserver, ObserverParams, PowerTerms, kalman, power, power_terms
from backend.observer.kalman import Estimate
from drivers import protocol
from drivers.client import TelemetryFrame
from drivers.errors import DriverError
from drivers.frozen import quick_constructor
from drivers.messages import Packet, Telemetry
from drivers.protocol import decode, encode


def telemetry(k: int) -> Telemetry:
    values: dict[str, Any] = {f.name: k + i for i, f in enumerate(fields(Telemetry))}
    values.update(temp_c=31.5, faults=0, motor_state=1)
    return Telemetry(**values)


@pytest.mark.parametrize("cls", [Telemetry, Packet, TelemetryFrame, Estimate, PowerTerms])
def test_a_quick_value_is_the_frozen_class_itself(cls: type[Any]) -> None:
    args = {
        Telemetry: astuple(telemetry(3)),
        Packet: (1, 2, 3, telemetry(1)),
        TelemetryFrame: ("hip", 5, 10, 20, telemetry(2)),
    }.get(cls, tuple(float(i) + 0.25 for i in range(len(fields(cls)))))
    quick, real = quick_constructor(cls)(*args), cls(*args)
    assert type(quick) is cls
    assert quick == real and hash(quick) == hash(real) and repr(quick) == repr(real)
    assert pickle.loads(pickle.dumps(quick)) == real
    first = fields(cls)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(quick, first, 0)
    assert getattr(dataclasses.replace(quick, **{first: args[0]}), first) == args[0]


def test_a_wrong_call_names_the_class_and_the_missing_fields() -> None:
    with pytest.raises(TypeError, match=r"Telemetry.__init__\(\) missing .*'velocity'"):
        quick_constructor(Telemetry)(1)


def test_classes_it_cannot_build_faithfully_are_refused() -> None:
    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        x: int

    @dataclasses.dataclass(slots=True)
    class Mutable:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        x: int

        def __post_init__(self) -> None:
            if self.x < 0:
                raise ValueError("x < 0")

    @dataclasses.dataclass(frozen=True, slots=True)
    class Factory:
        x: tuple[int, ...] = dataclasses.field(default_factory=tuple)

    for cls, said in (
        (NoSlots, "frozen=True, slots=True"),
        (Mutable, "frozen=True, slots=True"),
        (Checked, "__post_init__"),
        (Factory, "default factory"),
        (int, "frozen=True, slots=True"),
    ):
        with pytest.raises(DriverError, match=said):
            quick_constructor(cls)


def test_defaults_are_kept() -> None:
    @dataclasses.dataclass(frozen=True, slots=True)
    class Point:
        x: float
        y: float = 2.0

    assert quick_constructor(Point)(1.0) == Point(1.0, 2.0)


def _hot_path_run() -> list[tuple[Packet, Estimate, PowerTerms]]:
    """Decode, estimate and power terms for 50 frames, through whatever constructors are set."""
    obs = HypoSeaObserver(ObserverParams())
    out = []
    for k in range(50):
        sent = Telemetry(
            **{**dataclasses.asdict(telemetry(k)), "position": round(1e4 * math.sin(k))}
        )
        packet = decode(encode(Packet(1, k + 1, 500 * k, sent)), from_board=True)
        est = obs.update(packet.message, 5e-4)
        out.append((packet, est, power_terms(est, obs.params)))
    return out


def test_the_hot_paths_give_what_the_plain_constructors_give(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The same frames through a second observer whose modules build with the classes' own
    # constructors: every decoded packet, estimate and power term must come out equal.
    quick = _hot_path_run()
    monkeypatch.setattr(protocol, "_new_packet", Packet)
    monkeypatch.setattr(protocol, "_new_telemetry", Telemetry)
    monkeypatch.setattr(kalman, "_new_estimate", Estimate)
    monkeypatch.setattr(power, "_new_power_terms", PowerTerms)
    plain = _hot_path_run()
    for (packet, est, terms), (packet0, est0, terms0) in zip(quick, plain, strict=True):
        assert type(packet) is Packet and type(packet.message) is Telemetry
        assert type(est) is Estimate and type(terms) is PowerTerms
        assert packet == packet0 and est == est0 and terms == terms0
    assert quick[-1][0] == Packet(1, 50, 500 * 49, quick[-1][0].message)


def test_bases_hand_written_inits_and_keyword_only_fields_are_refused_at_build() -> None:
    @dataclasses.dataclass(frozen=True, slots=True)
    class Base:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Derived(Base):
        y: int

    @dataclasses.dataclass(frozen=True, slots=True, init=False)
    class NoInit:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class Validated:
        x: int

        def __init__(self, x: int) -> None:
            if x < 0:
                raise ValueError("x < 0")
            object.__setattr__(self, "x", x)

    @dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
    class KeywordOnly:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class OneKeywordOnly:
        x: int
        y: int = dataclasses.field(default=0, kw_only=True)

    for cls, said in (
        (Derived, "derive from object alone"),
        (NoInit, "keep the __init__"),
        (Validated, "keep the __init__"),
        (KeywordOnly, "keyword-only"),
        (OneKeywordOnly, "OneKeywordOnly.y: .*keyword-only"),
    ):
        with pytest.raises(DriverError, match=said):
            quick_constructor(cls)
    # The plain class beside them is still accepted and builds genuine values.
    assert quick_constructor(Base)(3) == Base(3)


def test_a_layout_unlike_the_twins_fails_at_build() -> None:
    @dataclasses.dataclass(frozen=True, slots=True, weakref_slot=True)
    class Weak:
        x: int

    with pytest.raises(DriverError, match="slots differ"):
        quick_constructor(Weak)
