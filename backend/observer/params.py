"""The observer's belief about one HypoSEA and its link: the panel's "HypoSEA Observer" block.

Names and defaults are the panel's (seed 000, bench setup). The belief may differ from the
emulator's truth (``sim.params``); ``ObserverParams.from_true`` copies the truth for
"observer = truth" runs, and ``emulator_overrides`` writes a belief back as the emulator's
``--params`` tables. Conventions are those of ``backend.hyposea``:

- ``q_r`` rotor (motor shaft) angle, ``q_l`` link angle, ``q_l = 0`` hanging straight down on
  the bench, positive about the same axis as the rotor;
- deflection ``q_e = q_r / g1_reduction + g2_reduction * q_l``; with the panel's
  ``g2_reduction = -1`` this is exactly ``backend.hyposea.deflection``: ``q_r / N - q_l``;
- the spring torque ``t_e = backend.hyposea.spring_torque(q_e, k_e, r, p)`` acts on the rotor
  as ``-t_e / g1_reduction`` and on the link as ``-g2_reduction * t_e`` (``+t_e`` on the bench).

Files are TOML (``.toml``) or JSON (``.json``) with one ``name = number`` per parameter.
A saved file starts with ``format = "jimi-observer-params"``, ``version = 1`` and
``sha256``, the SHA-256 of the parameters' canonical JSON (sorted names, no spaces): on
load it must name every parameter and match its checksum, so a cut or edited file is
refused with what is wrong. Saved JSON nests the values under ``"params"`` (the console
page's Load/Save Cfg layout, which may also name a ``"board"``). A hand-written file
without the header is a flat table read as before: missing names keep their defaults,
unknown names are refused. Saving keeps the previous good file as ``NAME.bak`` (a refused
one as ``NAME.corrupt``) through ``backend.safe_file``, and removes temporary files that a
killed save left behind.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Final, Protocol

from backend.hyposea import HypoSeaParams
from backend.observer.errors import ObserverError
from backend.safe_file import clean_stale_temps, replace_file

#: The header of a saved parameter file: its format name and version, and its checksum.
FILE_FORMAT: Final = "jimi-observer-params"
FILE_VERSION: Final = 1
_HEADER: Final = ("format", "version", "sha256")

#: Standard gravity used for the link's gravity torque [m/s^2] (MuJoCo's bench uses 9.81).
GRAVITY_M_S2 = 9.81


class BenchLike(Protocol):
    """What ``from_true`` reads of the emulator's bench (``sim.params.BenchParams``)."""

    @property
    def rod_length_m(self) -> float: ...
    @property
    def rod_mass_kg(self) -> float: ...
    @property
    def tip_mass_kg(self) -> float: ...
    @property
    def link_damping_nms(self) -> float: ...
    @property
    def hard_stop_rad(self) -> float: ...


class TruthLike(Protocol):
    """What ``from_true`` reads of the emulator's truth (``sim.params.TrueParams``)."""

    @property
    def hyposea(self) -> HypoSeaParams: ...
    @property
    def bench(self) -> BenchLike: ...


@dataclass(frozen=True, slots=True)
class ObserverParams:
    """The observer's parameters, with the panel's names and defaults (SI units but counts)."""

    deflection_offset: int = -23
    """What the deflection field reads at zero deflection [counts, 1e-5 rad]; the observer uses
    ``q_e = (deflection - deflection_offset) * 1e-5``. The emulator's sensor is calibrated
    (``sim.control.FirmwareConstants.deflection_offset`` = 0), so its truth is 0."""
    position_offset: int = 0
    """What the rotor encoder (telemetry ``position``) reads with the link hanging straight
    down at zero deflection [counts]; ``q_r = (position - position_offset) * 1e-5``. The link
    follows, ``q_l = (q_e - q_r / g1) / g2`` (the panel: q_l = q_r / 17 when q_e = 0), so
    the gravity torque depends on it. The emulator starts at zero: its truth is 0."""
    g1_reduction: float = 17.0
    """Rotor-to-spring reduction N (``HypoSeaParams.gear_ratio``, 17 on the HypoSEA-v2)."""
    g2_reduction: float = -1.0
    """Coefficient of the link angle in the deflection, ``q_e = q_r / g1 + g2 * q_l``: minus
    the joint-elasticity ratio (1 on the HypoSEA-v2), so -1 is our convention."""
    k_t: float = 0.3
    """Motor torque constant = back-EMF constant [Nm/A = V s/rad] (``k_t_nm_per_a``)."""
    l_m: float = 0.003
    """Winding inductance [H] (``l_h``; the bench truth is 1.4 mH)."""
    r_m: float = 2.64
    """Winding resistance [ohm] (``r_ohm``; the bench truth is 1.2 ohm)."""
    j_r: float = 0.0
    """Rotor inertia at the motor shaft [kg m^2] (``j_rotor_kgm2``; 0 neglects it)."""
    j_l: float = 0.001
    """Link inertia about its hinge [kg m^2] (the bench: rod and 2 kg tip, about 0.186)."""
    b_r: float = 0.01
    """Viscous friction at the motor shaft [Nm s/rad] (``b_rotor_nms``; truth 2e-4)."""
    b_l: float = 0.01
    """Viscous friction of the link bearing [Nm s/rad] (bench ``link_damping_nms``)."""
    l_l: float = 0.012
    """Distance from the hinge to the link's centre of mass [m] (the bench: about 0.286)."""
    m_l: float = 5.3
    """Link mass [kg] (the bench: 0.2 kg rod + 2 kg tip); gravity torque m_l g l_l sin q_l."""
    k_e: float = 10_000.0
    """Linear spring constant [N/m] (``spring_k_n_per_m``; the bench truth is 30820)."""
    r: float = 0.025
    """Hypocycloid gear radius [m] (``spring_r_m``; the bench truth is 0.024)."""
    p: float = 0.01
    """Spring pretension [m] (``pretension_m``, 0 to 0.02)."""
    k_stp: float = 0.5
    """Stiffness of the link's end stops beyond [q_lmin, q_lmax] [Nm/rad]: the stop torque
    ``-k_stp * overshoot`` is reported inside ``t_ext`` (it is external to the actuator)."""
    q_lmax: float = 0.1
    """Upper link limit [rad] (bench: +hard_stop_rad)."""
    q_lmin: float = -1.8
    """Lower link limit [rad] (bench: -hard_stop_rad)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ObserverError(f"observer parameter {f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ObserverError(f"observer parameter {f.name} must be finite, got {value!r}")
        for name in ("deflection_offset", "position_offset"):
            value = getattr(self, name)
            if value != int(value) or abs(value) > 2**31 - 1:
                raise ObserverError(f"{name} must be a whole number of counts, got {value!r}")
            object.__setattr__(self, name, int(value))
        for f in fields(self):
            if f.name not in ("deflection_offset", "position_offset"):
                # numpy scalars and ints become plain floats: estimates stay Python floats.
                object.__setattr__(self, f.name, float(getattr(self, f.name)))
        for name in ("g1_reduction", "g2_reduction"):
            if getattr(self, name) == 0:
                raise ObserverError(f"{name} must be non-zero, got 0")
        for name in ("k_t", "l_m", "r_m", "k_e", "r"):
            if getattr(self, name) <= 0:
                raise ObserverError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("j_r", "j_l", "b_r", "b_l", "l_l", "m_l", "p", "k_stp"):
            if getattr(self, name) < 0:
                raise ObserverError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.q_lmin < self.q_lmax:
            raise ObserverError(
                f"q_lmin {self.q_lmin!r} must be below q_lmax {self.q_lmax!r} [rad]"
            )

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mapping(cls, values: dict[str, Any], *, source: str = "<mapping>") -> ObserverParams:
        """Defaults overridden by ``values``; unknown names are refused with the known ones."""
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ObserverError(
                f"{source}: unknown observer parameter(s) {unknown}; known: {known}"
            )
        return replace(cls(), **values)

    @classmethod
    def from_true(
        cls,
        truth: TruthLike,
        *,
        deflection_offset: int = 0,
        link_inertia_kgm2: float | None = None,
    ) -> ObserverParams:
        """The belief equal to the emulator's truth (``sim.params.TrueParams``).

        ``deflection_offset`` is the firmware's (``FirmwareConstants.deflection_offset``).
        The link inertia defaults to a thin rod plus a point tip mass; pass the plant's exact
        value (e.g. from the MuJoCo model, where the 4 cm tip sphere adds 0.7 %) when it
        matters.
        """
        hs = truth.hyposea
        b = truth.bench
        m_l = b.rod_mass_kg + b.tip_mass_kg
        l_l = (b.rod_mass_kg * b.rod_length_m / 2 + b.tip_mass_kg * b.rod_length_m) / m_l
        if link_inertia_kgm2 is None:
            link_inertia_kgm2 = (b.rod_mass_kg / 3 + b.tip_mass_kg) * b.rod_length_m**2
        return cls(
            deflection_offset=deflection_offset,
            position_offset=0,
            g1_reduction=hs.gear_ratio,
            g2_reduction=-1.0,
            k_t=hs.k_t_nm_per_a,
            l_m=hs.l_h,
            r_m=hs.r_ohm,
            j_r=hs.j_rotor_kgm2,
            j_l=link_inertia_kgm2,
            b_r=hs.b_rotor_nms,
            b_l=b.link_damping_nms,
            l_l=l_l,
            m_l=m_l,
            k_e=hs.spring_k_n_per_m,
            r=hs.spring_r_m,
            p=hs.pretension_m,
            q_lmax=b.hard_stop_rad,
            q_lmin=-b.hard_stop_rad,
        )

    def with_changes(self, **changes: float) -> ObserverParams:
        """A copy with the named parameters replaced (validated like a new one)."""
        return self.from_mapping({**self.as_dict(), **changes})

    def as_dict(self) -> dict[str, float]:
        """Name -> value, in panel order."""
        return asdict(self)

    # ------------------------------------------------------------------------ files
    @classmethod
    def load(cls, path: Path) -> ObserverParams:
        """Read a ``.toml`` or ``.json`` file of ``name = number`` (a saved one is checked
        against its version and checksum)."""
        fmt = _format_of(path)
        for kept in (path, _backup_of(path)):
            clean_stale_temps(kept)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise ObserverError(f"cannot read observer parameters {path}: {err}") from err
        try:
            return cls.parse(text, fmt=fmt, source=str(path))
        except ObserverError as err:
            backup = _backup_of(path)
            if backup.exists():
                raise ObserverError(f"{err} (the previous good file is {backup})") from None
            raise

    @classmethod
    def parse(cls, text: str, *, fmt: str = "toml", source: str = "<string>") -> ObserverParams:
        """Parse TOML or JSON text (``fmt`` "toml" or "json")."""
        try:
            document: Any = tomllib.loads(text) if fmt == "toml" else json.loads(text)
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
            raise ObserverError(f"{source} is not valid {fmt.upper()}: {err}") from err
        if not isinstance(document, dict):
            raise ObserverError(f"{source}: expected a table of name = number")
        header = {key: document.pop(key) for key in _HEADER if key in document}
        if fmt == "json" and header:
            # Our JSON is the console page's file: the values nest under "params".
            document.pop("board", None)
            nested = document.pop("params", None)
            if document:
                raise ObserverError(f"{source}: unexpected keys {sorted(document)} beside params")
            if not isinstance(nested, dict):
                raise ObserverError(f"{source}: params must be an object of name: number")
            document = nested
        # Values first, so that a bad one is refused by its name.
        params = cls.from_mapping(document, source=source)
        if header:
            _check_header(header, document, source)
        return params

    def dumps(self, fmt: str = "toml") -> str:
        """The parameters as TOML or JSON text: the header, then every name in panel order."""
        values = self.as_dict()
        header = {"format": FILE_FORMAT, "version": FILE_VERSION, "sha256": _checksum(values)}
        if fmt == "json":
            return json.dumps({**header, "params": values}, indent=2) + "\n"
        lines = [
            "# HypoSEA observer parameters (see backend/observer/params.py for units);",
            "# sha256 covers the values: to edit them by hand, delete format, version and sha256.",
            f'format = "{FILE_FORMAT}"',
            f"version = {FILE_VERSION}",
            f'sha256 = "{header["sha256"]}"',
        ]
        lines += [f"{name} = {value!r}" for name, value in values.items()]
        return "\n".join(lines) + "\n"

    def save(self, path: Path) -> None:
        """Write crash-safely (``backend.safe_file``), keeping the previous good file as
        ``NAME.bak``."""
        fmt = _format_of(path)
        data = self.dumps(fmt).encode("utf-8")

        def good(previous: bytes) -> bool:
            try:
                type(self).parse(previous.decode("utf-8"), fmt=fmt)
            except (ObserverError, UnicodeDecodeError):
                return False
            return True

        try:
            replace_file(
                path,
                data,
                backup=_backup_of(path),
                check=good,
                refused=path.with_name(f"{path.name}.corrupt"),
            )
        except OSError as err:
            raise ObserverError(f"cannot write observer parameters {path}: {err}") from err

    # -------------------------------------------------------------- emulator mapping
    def emulator_overrides(self) -> dict[str, dict[str, float]]:
        """This belief as the emulator's ``--params`` tables ``{"hyposea": ..., "bench": ...}``.

        One-to-one names are listed in ``EMULATOR_NAMES``. The bench has no m_l or l_l: they
        become the tip mass and rod length at the bench's rod mass (0.2 kg); j_l then follows
        from the geometry and is not written. Offsets, g2_reduction, k_stp and the
        limits have no emulator counterpart (the bench's stops are symmetric hard stops).
        """
        values = self.as_dict()
        out: dict[str, dict[str, float]] = {"hyposea": {}, "bench": {}}
        for name, (section, key) in EMULATOR_NAMES.items():
            out[section][key] = float(values[name])
        rod_mass = _BENCH_ROD_MASS_KG
        tip = self.m_l - rod_mass
        if tip <= 0:
            raise ObserverError(f"m_l {self.m_l!r} must exceed the bench's rod mass {rod_mass}")
        out["bench"]["tip_mass_kg"] = tip
        out["bench"]["rod_length_m"] = self.l_l * self.m_l / (rod_mass / 2 + tip)
        return out


#: Observer name -> (emulator ``--params`` section, key) where the meaning is the same.
EMULATOR_NAMES: dict[str, tuple[str, str]] = {
    "g1_reduction": ("hyposea", "gear_ratio"),
    "k_t": ("hyposea", "k_t_nm_per_a"),
    "l_m": ("hyposea", "l_h"),
    "r_m": ("hyposea", "r_ohm"),
    "j_r": ("hyposea", "j_rotor_kgm2"),
    "b_r": ("hyposea", "b_rotor_nms"),
    "k_e": ("hyposea", "spring_k_n_per_m"),
    "r": ("hyposea", "spring_r_m"),
    "p": ("hyposea", "pretension_m"),
    "b_l": ("bench", "link_damping_nms"),
}
_BENCH_ROD_MASS_KG = 0.2


def _checksum(values: dict[str, Any]) -> str:
    """SHA-256 of the parameters' canonical JSON (ValueError on NaN or infinity)."""
    canonical = json.dumps(values, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()


def _check_header(header: dict[str, Any], values: dict[str, Any], source: str) -> None:
    """A saved file's header: the format, a version this code reads, every parameter named,
    and the checksum of the values as written."""
    missing_keys = [key for key in _HEADER if key not in header]
    if missing_keys:
        raise ObserverError(
            f"{source}: a saved observer parameter file needs {list(_HEADER)}; "
            f"{missing_keys} missing (drop all three for a hand-written file)"
        )
    if header["format"] != FILE_FORMAT:
        raise ObserverError(f"{source}: format {header['format']!r} is not {FILE_FORMAT!r}")
    if header["version"] != FILE_VERSION or isinstance(header["version"], bool):
        raise ObserverError(
            f"{source}: version {header['version']!r} is not supported (this reads {FILE_VERSION})"
        )
    missing = [f.name for f in fields(ObserverParams) if f.name not in values]
    if missing:
        raise ObserverError(f"{source}: parameters {missing} are missing: the file is cut short")
    try:
        digest = _checksum(values)
    except ValueError as err:
        raise ObserverError(f"{source}: {err}") from None
    if header["sha256"] != digest:
        raise ObserverError(f"{source}: checksum mismatch: the file is torn or was edited")


def _backup_of(path: Path) -> Path:
    return path.with_name(f"{path.name}.bak")


def _format_of(path: Path) -> str:
    # A backup or refused copy (NAME.toml.bak) is read as the file it copies.
    kept = path.with_suffix("") if path.suffix in (".bak", ".corrupt") else path
    suffix = kept.suffix.lower()
    if suffix == ".toml":
        return "toml"
    if suffix == ".json":
        return "json"
    raise ObserverError(f"observer parameter file {path} must end in .toml or .json")
