"""Fuzz target: ``console.messages.parse_client_message``, the websocket's only way in.

Run as ``python -m tests.fuzz.fuzz_messages [libFuzzer options] CORPUS_DIR...``. Any text
either parses into a message or is refused with a ``ConsoleError`` (``MessageError``, or a
config's own ``ConfigFileError``: the connection loop answers both as a refusal); anything
else is a crash. A parsed config must also be within the board's limits.
"""

from __future__ import annotations

import sys

import atheris

with atheris.instrument_imports(include=["console.messages", "console.config_json"]):
    from console.errors import ConsoleError
    from console.messages import WriteConfig, parse_client_message


def test_one_input(data: bytes) -> None:
    """One fuzz input, as text (undecodable bytes replaced) and as a binary frame."""
    text = data.decode("utf-8", errors="replace")
    for frame in (text, data):
        try:
            message = parse_client_message(frame)
        except ConsoleError:
            continue
        if isinstance(message, WriteConfig) and message.config.validate()[0] != 0:
            raise AssertionError(f"an out-of-limits config was accepted: {message.config}")


def main() -> None:
    """libFuzzer's command line (time box, corpus directories)."""
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
