"""The console's state between starts: the observer's belief per board, stored crash-safe.

One JSON file, ``observer-params.json`` in the state directory (``.jimi/`` by default)::

    {"format": "jimi-console-state", "version": 1, "sha256": "...",
     "observer_params": {"Bench": {"r_m": 1.2, ...}, ...}}

``sha256`` is taken over the canonical JSON of ``observer_params`` (sorted keys, no spaces),
so a torn or edited file is told from a good one. A save goes through the project's one
crash-safe writer, ``backend.safe_file.replace_file``: the previous good file is copied to
``observer-params.json.bak``, then a fsynced temporary file is renamed over the state file,
so at every instant the state file is the old or the new version, never absent or partial,
and temporary files of a killed save are removed by the next save or load. A file that
fails any check is refused with the reason; loading then falls back to the backup, and the
next save copies the refused file to ``.corrupt`` without touching the backup.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

from backend.observer import ObserverParams
from backend.safe_file import clean_stale_temps, replace_file
from console.errors import ConsoleError
from console.observer import params_from_json

FORMAT: Final = "jimi-console-state"
VERSION: Final = 1
FILE_NAME: Final = "observer-params.json"


class StateFileError(ConsoleError):
    """A state file that cannot be used (unreadable, wrong format or version, bad checksum,
    or a parameter out of its range)."""

    def __init__(self, path: Path, why: str) -> None:
        super().__init__("BAD_STATE_FILE", f"{path}: {why}")


@dataclass(frozen=True, slots=True)
class LoadedState:
    """What ``StateStore.load`` found."""

    beliefs: Mapping[str, ObserverParams] = field(default_factory=dict)
    """The saved belief per board name (empty when nothing usable was found)."""
    source: Path | None = None
    """The file they came from: the state file, its backup, or None."""
    problems: tuple[str, ...] = ()
    """Why each refused file was refused (for the log and the page)."""


def checksum(body: Mapping[str, Mapping[str, float]]) -> str:
    """The ``sha256`` of ``observer_params``: over its canonical JSON (ValueError on NaN)."""
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()


def encode_state(beliefs: Mapping[str, ObserverParams]) -> str:
    """The file's text for ``beliefs``."""
    body = {name: params.as_dict() for name, params in beliefs.items()}
    doc = {"format": FORMAT, "version": VERSION, "sha256": checksum(body), "observer_params": body}
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def decode_state(path: Path, data: bytes) -> dict[str, ObserverParams]:
    """The beliefs in a state file's bytes, or ``StateFileError`` saying what is wrong."""
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise StateFileError(path, f"not JSON ({err})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise StateFileError(path, f"not a console state file (format must be {FORMAT!r})")
    if doc.get("version") != VERSION:
        raise StateFileError(
            path, f"version {doc.get('version')!r} is not supported (this console reads {VERSION})"
        )
    body = doc.get("observer_params")
    if not isinstance(body, dict) or not all(isinstance(v, dict) for v in body.values()):
        raise StateFileError(path, "observer_params must be an object of board: parameters")
    try:
        digest = checksum(body)
    except ValueError as err:  # NaN or infinity
        raise StateFileError(path, f"observer_params: {err}") from None
    if doc.get("sha256") != digest:
        raise StateFileError(path, "checksum mismatch: the file is torn or was edited")
    beliefs = {}
    for board, params in body.items():
        try:
            beliefs[board] = params_from_json(params, ObserverParams())
        except ConsoleError as err:
            raise StateFileError(path, f"board {board!r}: {err}") from None
    return beliefs


class StateStore:
    """The state file of one state directory."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.path = directory / FILE_NAME
        self.backup = directory / f"{FILE_NAME}.bak"
        self.refused = directory / f"{FILE_NAME}.corrupt"

    def load(self) -> LoadedState:
        """The saved beliefs: from the state file, else from its backup, else none."""
        problems = []
        for path in (self.path, self.backup, self.refused):
            clean_stale_temps(path)
        for path in (self.path, self.backup):
            try:
                data = path.read_bytes()
            except FileNotFoundError:
                continue
            except OSError as err:
                problems.append(f"{path}: cannot read ({err})")
                continue
            try:
                return LoadedState(decode_state(path, data), path, tuple(problems))
            except StateFileError as err:
                problems.append(str(err))
        return LoadedState(problems=tuple(problems))

    def save(self, beliefs: Mapping[str, ObserverParams]) -> None:
        """Replace the state file by ``beliefs`` (crash-safe; raises OSError on failure)."""
        text = encode_state(beliefs)
        self.directory.mkdir(parents=True, exist_ok=True)
        # Only a good file becomes the backup: a refused one must not push out the last good
        # state; it is kept aside for a person to look at.
        replace_file(
            self.path,
            text.encode("utf-8"),
            backup=self.backup,
            check=lambda data: self._good(self.path, data),
            refused=self.refused,
        )

    @staticmethod
    def _good(path: Path, data: bytes) -> bool:
        try:
            decode_state(path, data)
        except StateFileError:
            return False
        return True
