"""A board's flash: one crash-safe config file per board, ``<flash_dir>/<board name>.flash``.

Layout (little-endian)::

    magic "JMFL" | format version u16 | payload length u16 | CONFIG struct | CRC-32 u32

The payload is ``drivers.protocol.CONFIG``, the same struct the wire carries, and the CRC
covers everything before it. A save never leaves a half-written file behind: it goes through
``backend.safe_file.replace_file`` (temporary file, fsync, ``os.replace``, fsync of the
directory), which first keeps the previous file, if it was valid, as ``.flash.bak`` and
removes temporary files that a killed save left behind.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import astuple
from pathlib import Path
from typing import Final

from backend.safe_file import clean_stale_temps, replace_file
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
        for path in (self.path, self.backup_path):
            clean_stale_temps(path)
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
            # A corrupt file must not replace a good backup: the check skips the rotation.
            replace_file(self.path, image, backup=self.backup_path, check=_valid_flash)
        except OSError as err:
            raise FlashError(f"cannot write {self.path.name}: {err}") from err


def _valid_flash(data: bytes) -> bool:
    try:
        decode_flash(data)
    except FlashError:
        return False
    return True
