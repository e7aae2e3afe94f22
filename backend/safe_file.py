"""The one crash-safe file writer of the project: board flash files (``sim.flash``), observer
parameter files (``backend.observer.params``) and the console's state file
(``console.state_store``) all save through ``replace_file``.

A save never leaves the file missing or partial, whenever the process dies:

1. temporary files of earlier writers that died (killed mid-save) are removed: only ours,
   by name (``.NAME.PID.RANDOM.tmp`` beside the file) and only when that PID is gone;
2. the new bytes go to a fresh temporary file in the same folder, which is fsynced;
3. the previous file, if its check passes, is copied to the backup (temporary file, fsync,
   rename: the backup is old-or-new too); a previous file that fails its check never pushes
   out a good backup: it is copied aside as ``refused`` (when given) for a person to look at;
4. the temporary file is renamed over the file (``os.replace``, atomic on POSIX: the file
   is the old or the new version at every instant, never absent), and the folder is fsynced
   so that the renames survive a power cut.

Errors are ``OSError``; each caller turns them into its room's error.
"""

from __future__ import annotations

import os
import re
import secrets
from collections.abc import Callable
from pathlib import Path

#: Checks a previous file's bytes: True when it is a good version worth keeping as backup.
Check = Callable[[bytes], bool]


def _temp_pattern(path: Path) -> re.Pattern[str]:
    return re.compile(rf"^\.{re.escape(path.name)}\.([0-9]+)\.[0-9a-f]+\.tmp$")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True  # another save of this process may be under way in another thread
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def clean_stale_temps(path: Path) -> list[Path]:
    """Remove the temporary files of ``path`` that writers which died left behind (named
    ``.NAME.PID.RANDOM.tmp``, PID no longer running); the ones removed. Never raises."""
    pattern = _temp_pattern(path)
    removed: list[Path] = []
    try:
        names = os.listdir(path.parent)
    except OSError:
        return removed
    for name in names:
        match = pattern.match(name)
        if match and not _alive(int(match[1])):
            stale = path.parent / name
            try:
                stale.unlink()
            except OSError:
                continue  # gone already, or not ours to remove: leave it
            removed.append(stale)
    return removed


def _write_new(path: Path, data: bytes) -> None:
    """``data`` into ``path`` through a fresh temporary file: fsync, rename, fsync folder."""
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def replace_file(
    path: Path,
    data: bytes,
    *,
    backup: Path | None = None,
    check: Check | None = None,
    refused: Path | None = None,
) -> None:
    """Replace ``path`` by ``data`` crash-safely (see the module docstring).

    With ``backup``, the previous file is kept there first if ``check`` (default: any
    non-empty file) accepts it; one that it refuses is copied to ``refused`` if given, and
    the backup is left as it was. Raises OSError (the file is then unchanged).
    """
    clean_stale_temps(path)
    if backup is not None:
        clean_stale_temps(backup)
        try:
            previous = path.read_bytes()
        except FileNotFoundError:
            previous = b""
        if previous:
            if check is None or check(previous):
                _write_new(backup, previous)
            elif refused is not None:
                clean_stale_temps(refused)
                _write_new(refused, previous)
    _write_new(path, data)


def _fsync_dir(directory: Path) -> None:
    """Make the renames in ``directory`` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
