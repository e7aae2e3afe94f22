"""Board configs as JSON: the objects of the websocket API and the files of Load/Save Config.

One strict parser for both: every ``BoardConfig`` field present, nothing else, integers only
(a float or a boolean is refused rather than rounded), then the firmware's own ranges and
consistency rules (``BoardConfig.validate``). A refusal names the field and what is allowed.
"""

from __future__ import annotations

import json
from dataclasses import asdict, fields
from typing import Any, Final

from console.errors import ConfigFileError
from console.fields import CONFIG_FILE_FORMAT, CONFIG_FILE_VERSION
from drivers.messages import BoardConfig, ErrorCode

_NAMES: Final = tuple(f.name for f in fields(BoardConfig))
#: Config files are a few hundred bytes; anything far larger is not one.
MAX_FILE_BYTES: Final = 64 * 1024


def config_to_json(config: BoardConfig) -> dict[str, int]:
    """The config as a plain JSON object, in wire order."""
    return {k: int(v) for k, v in asdict(config).items()}


def config_from_json(obj: object) -> BoardConfig:
    """A validated ``BoardConfig`` from a JSON object; ``ConfigFileError`` names the problem."""
    if not isinstance(obj, dict):
        raise ConfigFileError("BAD_CONFIG", f"a config must be a JSON object, got {_kind(obj)}")
    unknown = sorted(set(obj) - set(_NAMES))
    if unknown:
        raise ConfigFileError(
            "BAD_CONFIG",
            f"unknown config field(s): {', '.join(map(str, unknown))}; "
            f"allowed: {', '.join(_NAMES)}",
            field=str(unknown[0]),
        )  # fmt: skip
    missing = [name for name in _NAMES if name not in obj]
    if missing:
        raise ConfigFileError(
            "BAD_CONFIG", f"missing config field(s): {', '.join(missing)}", field=missing[0]
        )
    for name in _NAMES:
        value = obj[name]
        # bool is an int subclass in Python; true/false in a config is a mistake, not 1/0.
        if type(value) is not int:
            raise ConfigFileError(
                "BAD_CONFIG", f"{name} must be an integer, got {_kind(value)}", field=name
            )
    config = BoardConfig(**obj)
    code, field, detail = config.validate()
    if code != ErrorCode.OK:
        raise ConfigFileError(ErrorCode(code).name, detail, field=field)
    return config


def config_file_json(board: str, config: BoardConfig) -> dict[str, Any]:
    """The content of a saved config file."""
    return {
        "format": CONFIG_FILE_FORMAT,
        "version": CONFIG_FILE_VERSION,
        "board": board,
        "config": config_to_json(config),
    }


def parse_config_file(data: bytes) -> BoardConfig:
    """Read a config file written by Save Config (or a bare config object)."""
    if len(data) > MAX_FILE_BYTES:
        raise ConfigFileError(
            "BAD_FILE", f"file is {len(data)} bytes; a config file is at most {MAX_FILE_BYTES}"
        )
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigFileError("BAD_FILE", f"not a JSON file: {err}") from None
    if isinstance(obj, dict) and "format" in obj:
        if obj.get("format") != CONFIG_FILE_FORMAT:
            raise ConfigFileError(
                "BAD_FILE", f"format is {obj.get('format')!r}, expected {CONFIG_FILE_FORMAT!r}"
            )
        if obj.get("version") != CONFIG_FILE_VERSION:
            raise ConfigFileError(
                "BAD_FILE",
                f"version {obj.get('version')!r} is not supported (expected {CONFIG_FILE_VERSION})",
            )
        obj = obj.get("config")
    return config_from_json(obj)


def _kind(value: object) -> str:
    """JSON's name for a value's type, for error messages."""
    return {
        bool: "a boolean", int: "an integer", float: "a number", str: "a string",
        list: "an array", dict: "an object", type(None): "null",
    }.get(type(value), type(value).__name__)  # fmt: skip
