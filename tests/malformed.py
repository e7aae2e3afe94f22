"""Generators of malformed datagrams, by category, each checked to really be malformed."""

from __future__ import annotations

import random
import struct
import zlib
from collections.abc import Callable, Sequence

from drivers import protocol
from drivers.errors import ProtocolError

Mutation = Callable[[random.Random, bytes], bytes]


def reseal(body: bytes) -> bytes:
    """Append a correct CRC so the datagram reaches the checks behind the checksum."""
    return body + struct.pack("<I", zlib.crc32(body))


def truncated(rng: random.Random, data: bytes) -> bytes:
    """Cut short anywhere."""
    return data[: rng.randrange(len(data))]


def flipped_bits(rng: random.Random, data: bytes) -> bytes:
    """Flip one to three bits (the CRC catches every one of them)."""
    out = bytearray(data)
    for _ in range(rng.randrange(1, 4)):
        bit = rng.randrange(len(out) * 8)
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def wrong_version(rng: random.Random, data: bytes) -> bytes:
    """Another protocol version, with a valid CRC."""
    out = bytearray(data[:-4])
    out[2] = rng.choice([0, 2, 3, 0x7F, 0xFF])
    return reseal(bytes(out))


def wrong_length(rng: random.Random, data: bytes) -> bytes:
    """Payload grown or shrunk, header length kept consistent, CRC valid."""
    body = bytearray(data[:-4])
    if rng.random() < 0.5 and len(body) > protocol.HEADER.size:
        del body[-rng.randrange(1, len(body) - protocol.HEADER.size + 1) :]
    else:
        body += rng.randbytes(rng.randrange(1, 16))
    struct.pack_into("<H", body, 6, len(body) - protocol.HEADER.size)
    return reseal(bytes(body))


def lying_length(rng: random.Random, data: bytes) -> bytes:
    """Header length that disagrees with the bytes present."""
    body = bytearray(data[:-4])
    (length,) = struct.unpack_from("<H", body, 6)
    struct.pack_into("<H", body, 6, (length + rng.randrange(1, 300)) & 0xFFFF)
    return reseal(bytes(body))


def wrong_checksum(rng: random.Random, data: bytes) -> bytes:
    """Contents intact, CRC wrong."""
    (crc,) = struct.unpack_from("<I", data, len(data) - 4)
    return data[:-4] + struct.pack("<I", crc ^ rng.randrange(1, 2**32))


def wrong_magic_or_type(rng: random.Random, data: bytes) -> bytes:
    """Magic, type or flags bytes broken, CRC valid."""
    body = bytearray(data[:-4])
    which = rng.randrange(3)
    if which == 0:
        body[rng.randrange(2)] ^= rng.randrange(1, 256)
    elif which == 1:
        body[3] = rng.choice([0, 0x0F, 0x10, 0x7F, 0xFF])
    else:
        body[5] = rng.randrange(1, 256)
    return reseal(bytes(body))


def non_finite(rng: random.Random, data: bytes) -> bytes:
    """A NaN or infinity in the message's float field (COMMAND torque, telemetry temp)."""
    body = bytearray(data[:-4])
    kind = body[3]
    offset = {0x06: 8, 0x01: 24}.get(kind)
    if offset is None:
        return garbage(rng, data)
    value = rng.choice([float("nan"), float("inf"), float("-inf")])
    struct.pack_into("<f", body, protocol.HEADER.size + offset, value)
    return reseal(bytes(body))


def garbage(rng: random.Random, data: bytes) -> bytes:
    """Random bytes of random length."""
    return rng.randbytes(rng.randrange(0, 120))


MUTATIONS: tuple[Mutation, ...] = (
    truncated,
    flipped_bits,
    wrong_version,
    wrong_length,
    lying_length,
    wrong_checksum,
    wrong_magic_or_type,
    non_finite,
    garbage,
)


def malformed(rng: random.Random, seeds: Sequence[bytes]) -> bytes:
    """One datagram that ``protocol.decode`` refuses, mutated from a valid seed."""
    while True:
        data = rng.choice(MUTATIONS)(rng, rng.choice(seeds))
        try:
            protocol.decode(data)
        except ProtocolError:
            return data
