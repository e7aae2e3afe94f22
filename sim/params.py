"""The emulator's true parameters: HypoSEA-v2 physics and the test bench, with TOML overrides.

These are the plant's "truth", which the observers do not know (that is what identification
is for). The HypoSEA part is ``backend.hyposea.HypoSeaParams``; this module adds the bench
pendulum and reads both from one TOML file::

    [hyposea]           # keys: HypoSeaParams field names
    r_ohm = 1.3

    [bench]             # keys: BenchParams field names
    tip_mass_kg = 1.5
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from backend.hyposea import HypoSeaParams, ModelError
from sim.errors import ParamsError


@dataclass(frozen=True, slots=True)
class BenchParams:
    """The energy-recovery pendulum the bench HypoSEA drives (seed 000, "attach a 2 kg mass")."""

    rod_length_m: float = 0.3
    """From the hinge to the centre of the tip mass."""
    rod_mass_kg: float = 0.2
    """Mass of the rod, spread uniformly along it."""
    tip_mass_kg: float = 2.0
    """The point-like mass at the end of the rod."""
    link_damping_nms: float = 0.01
    """Viscous friction of the link bearing (the panel's b_l)."""
    hard_stop_rad: float = 2.6
    """The link's mechanical stops sit at +-hard_stop_rad from hanging straight down."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParamsError(f"bench {f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ParamsError(f"bench {f.name} must be finite, got {value!r}")
        for name in ("rod_length_m", "rod_mass_kg", "tip_mass_kg"):
            if getattr(self, name) <= 0:
                raise ParamsError(f"bench {name} must be > 0, got {getattr(self, name)!r}")
        if self.link_damping_nms < 0:
            raise ParamsError(f"bench link_damping_nms must be >= 0, got {self.link_damping_nms!r}")
        if not 0 < self.hard_stop_rad < math.pi:
            raise ParamsError(
                f"bench hard_stop_rad must lie in (0, pi), got {self.hard_stop_rad!r}"
            )

    def with_overrides(self, overrides: dict[str, Any]) -> BenchParams:
        """Return a copy with the named fields replaced; unknown names are refused."""
        allowed = sorted(f.name for f in fields(self))
        unknown = sorted(set(overrides) - set(allowed))
        if unknown:
            raise ParamsError(f"unknown [bench] key(s) {unknown}; allowed: {allowed}")
        return replace(self, **overrides)


@dataclass(frozen=True, slots=True)
class TrueParams:
    """Everything the emulated plant is made of."""

    hyposea: HypoSeaParams = field(default_factory=HypoSeaParams)
    bench: BenchParams = field(default_factory=BenchParams)


_SECTIONS = ("bench", "hyposea")


def parse_params(text: str, *, source: str = "<string>") -> TrueParams:
    """Build the true parameters from TOML text: defaults, then the file's overrides."""
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ParamsError(f"{source} is not valid TOML: {err}") from err
    unknown = sorted(set(document) - set(_SECTIONS))
    if unknown:
        raise ParamsError(f"{source}: unknown section(s) {unknown}; allowed: {list(_SECTIONS)}")
    sections: dict[str, dict[str, Any]] = {}
    for name in _SECTIONS:
        section = document.get(name, {})
        if not isinstance(section, dict):
            raise ParamsError(f"{source}: [{name}] must be a table of key = number")
        for key, value in section.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParamsError(f"{source}: [{name}] {key} must be a number, got {value!r}")
        sections[name] = section
    try:
        hyposea = HypoSeaParams().with_overrides(sections["hyposea"])
    except ModelError as err:
        allowed = sorted(f.name for f in fields(HypoSeaParams))
        raise ParamsError(f"{source}: [hyposea] {err}; allowed keys: {allowed}") from err
    bench = BenchParams().with_overrides({k: float(v) for k, v in sections["bench"].items()})
    return TrueParams(hyposea=hyposea, bench=bench)


def load_params(path: Path | None) -> TrueParams:
    """Read the true parameters from a TOML file; ``None`` gives the documented defaults."""
    if path is None:
        return TrueParams()
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ParamsError(f"cannot read parameter file {path}: {err}") from err
    return parse_params(text, source=str(path))
