"""A board's flash: one crash-safe config file per board, ``<flash_dir>/<board name>.flash``.

Layout (little-endian)::

    magic "JMFL" | format version u16 | payload length u16 | CONFIG struct | CRC-32 u32

The payload is ``drivers.protocol.CONFIG``, the same struct the wire carries, and the CRC
covers everything before it. A save never leaves a half-written file behind: the bytes go
to a temporary file in the same directory, which is fsynced, renamed over the old file with
``os.replace`` (atomic on POSIX), and the directory is fsynced so the rename itself survives
a power cut. Before that, the previous file, if it was valid, is kept as ``.flash.bak``.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import astuple
from pathlib import Path
from typing import Final

from drivers.messages import BoardConfig, ErrorCode
from drivers.protocol import CONFIG
from sim.errors import FlashError

FLASH_MAGIC: Final = b"JMFL"
FLASH_VERSION: Final = 1
_HEAD: Final = struct.Struct("<4sHH")
_CRC: Final = struct.Struct("<I")
FLASH_SIZE: Final = _HEAD.size + CONFIG.size + _CRC.size


def encode_flash(config: BoardConfig) -> bytes:
    """The flash image of a config (the config must be valid)."""
    body = _HEAD.pack(FLASH_MAGIC, FLASH_VERSION, CONFIG.size) + CONFIG.pack(*astuple(config))
    return body + _CRC.pack(zlib.crc32(body))


def decode_flash(data: bytes) -> BoardConfig:
    """Parse and check a flash image; FlashError says which check failed."""
    if len(data) != FLASH_SIZE:
        raise FlashError(f"flash image is {len(data)} bytes, a version-1 image is {FLASH_SIZE}")
    magic, version, length = _HEAD.unpack_from(data)
    if magic != FLASH_MAGIC:
        raise FlashError(f"flash magic {magic!r} is not {FLASH_MAGIC!r}")
    if version != FLASH_VERSION:
        raise FlashError(f"flash format version {version} is not supported (only {FLASH_VERSION})")
    if length != CONFIG.size:
        raise FlashError(f"flash payload length {length} is not {CONFIG.size}")
    (crc,) = _CRC.unpack_from(data, FLASH_SIZE - _CRC.size)
    if crc != zlib.crc32(data[: FLASH_SIZE - _CRC.size]):
        raise FlashError("flash CRC-32 does not match its contents")
    config = BoardConfig(*CONFIG.unpack_from(data, _HEAD.size))
    code, name, detail = config.validate()
    if code != ErrorCode.OK:
        raise FlashError(f"flash config is invalid: {detail} (field {name})")
    return config


class FlashStore:
    """The flash file of one board; every method raises only FlashError."""

    def __init__(self, directory: Path, board_name: str) -> None:
        if not board_name or any(c in board_name for c in "/\\\0") or board_name in (".", ".."):
            raise FlashError(f"board name {board_name!r} cannot name a flash file")
        self.directory = directory
        self.path = directory / f"{board_name}.flash"
        """The live config file."""
        self.backup_path = directory / f"{board_name}.flash.bak"
        """The previous good config, kept by every save."""

    def load(self) -> BoardConfig | None:
        """The saved config, or None when nothing was ever saved; FlashError when corrupt."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as err:
            raise FlashError(f"cannot read {self.path.name}: {err}") from err
        try:
            return decode_flash(data)
        except FlashError as err:
            raise FlashError(f"{self.path.name}: {err}") from err

    def save(self, config: BoardConfig) -> None:
        """Write the config crash-safely, keeping the previous valid file as ``.bak``."""
        image = encode_flash(config)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            try:
                previous = self.path.read_bytes()
            except FileNotFoundError:
                previous = b""
            if previous:
                try:
                    decode_flash(previous)
                except FlashError:
                    # A corrupt file must not replace a good backup: skip the rotation.
                    previous = b""
            if previous:
                self._write_atomic(self.backup_path, previous)
            self._write_atomic(self.path, image)
        except OSError as err:
            raise FlashError(f"cannot write {self.path.name}: {err}") from err

    def _write_atomic(self, path: Path, data: bytes) -> None:
        tmp = path.with_name(f".{path.name}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        # fsync the directory so that the rename is durable too.
        dir_fd = os.open(self.directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
