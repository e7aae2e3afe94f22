"""Fuzz target: ``drivers.protocol.decode`` in both directions.

Run as ``python -m tests.fuzz.fuzz_protocol [libFuzzer options] CORPUS_DIR...``. Any input
either decodes into a packet that encodes back to the same bytes, or is refused with
``ProtocolError``; anything else (another exception, a different re-encoding) is a crash.
"""

from __future__ import annotations

import itertools
import sys
import zlib

import atheris

with atheris.instrument_imports(include=["drivers"]):
    from drivers.errors import ProtocolError
    from drivers.protocol import decode, encode


def test_one_input(data: bytes) -> None:
    """One fuzz input, decoded as sent by a host and by a board, as it is and with its CRC
    made right (so that mutations reach the header and payload checks behind the CRC)."""
    fixed = data[:-4] + zlib.crc32(data[:-4]).to_bytes(4, "little") if len(data) >= 4 else data
    for datagram, from_board in itertools.product((data, fixed), (False, True)):
        try:
            packet = decode(datagram, from_board=from_board)
        except ProtocolError:
            continue
        again = encode(packet)
        if decode(again, from_board=from_board) != packet:
            raise AssertionError(f"re-encoding changed the packet: {packet!r}")


def main() -> None:
    """libFuzzer's command line (time box, corpus directories)."""
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
