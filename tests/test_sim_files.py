"""The emulator's files: true-parameter TOML and the boards' crash-safe flash."""

from __future__ import annotations

import struct
import zlib
from dataclasses import astuple, replace
from pathlib import Path

import pytest

from backend.hyposea import HypoSeaParams
from drivers.messages import BoardConfig
from drivers.protocol import CONFIG
from sim.errors import FlashError, ParamsError
from sim.flash import FLASH_SIZE, FlashStore, decode_flash, encode_flash
from sim.params import BenchParams, TrueParams, load_params, parse_params

# ------------------------------------------------------------------------------ params


def test_defaults_and_overrides() -> None:
    assert load_params(None) == TrueParams()
    params = parse_params("[hyposea]\nr_ohm = 1.3\n[bench]\ntip_mass_kg = 1\n")
    assert params.hyposea == replace(HypoSeaParams(), r_ohm=1.3)
    assert params.bench == replace(BenchParams(), tip_mass_kg=1.0)


def test_a_params_file_is_read(tmp_path: Path) -> None:
    path = tmp_path / "truth.toml"
    path.write_text("[hyposea]\nsupply_v = 24.0\n", encoding="utf-8")
    assert load_params(path).hyposea.supply_v == 24.0
    with pytest.raises(ParamsError, match="cannot read"):
        load_params(tmp_path / "missing.toml")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[hyposea]\nresistance = 2\n", "allowed keys: .*r_ohm"),
        ("[bench]\nmass = 2\n", r"allowed: \[.*tip_mass_kg"),
        ("[motor]\nr_ohm = 2\n", "unknown section"),
        ("[hyposea]\nr_ohm = 'low'\n", "must be a number"),
        ("[hyposea]\nr_ohm = -1.0\n", "r_ohm must be > 0"),
        ("[bench]\nhard_stop_rad = 4.0\n", r"hard_stop_rad must lie in \(0, pi\)"),
        ("hyposea = 3\n", "must be a table"),
        ("[hyposea\n", "not valid TOML"),
    ],
)
def test_bad_params_are_refused_with_what_is_allowed(text: str, match: str) -> None:
    with pytest.raises(ParamsError, match=match):
        parse_params(text)


# ------------------------------------------------------------------------------- flash


def test_flash_image_round_trip() -> None:
    config = replace(BoardConfig(), pos_p_gain=5, desired_position=-7)
    image = encode_flash(config)
    assert len(image) == FLASH_SIZE and image[:4] == b"JMFL"
    assert decode_flash(image) == config


def _resealed(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda img: img[:-1], "bytes"),
        (lambda img: _resealed(b"XXXX" + img[4:-4]), "magic"),
        (lambda img: _resealed(img[:4] + b"\x02\x00" + img[6:-4]), "version"),
        (lambda img: img[:-4] + bytes(4), "CRC"),
        (
            lambda img: _resealed(
                img[:8] + CONFIG.pack(*astuple(replace(BoardConfig(), bcast_period=0))) + b""
            ),
            "bcast_period",
        ),
    ],
)
def test_corrupt_flash_images_are_refused(mutate, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(FlashError, match=match):
        decode_flash(mutate(encode_flash(BoardConfig())))


def test_save_keeps_the_previous_good_file_and_no_temporaries(tmp_path: Path) -> None:
    store = FlashStore(tmp_path / "flash", "Hip")
    assert store.load() is None
    first = replace(BoardConfig(), pos_p_gain=1)
    second = replace(BoardConfig(), pos_p_gain=2)
    store.save(first)
    assert not store.backup_path.exists()
    store.save(second)
    assert store.load() == second
    assert decode_flash(store.backup_path.read_bytes()) == first
    assert sorted(p.name for p in store.directory.iterdir()) == ["Hip.flash", "Hip.flash.bak"]


def test_a_corrupt_file_never_replaces_a_good_backup(tmp_path: Path) -> None:
    store = FlashStore(tmp_path, "Knee")
    good = replace(BoardConfig(), pos_i_gain=3)
    store.save(good)
    store.save(good)
    store.path.write_bytes(b"rubbish")
    with pytest.raises(FlashError, match=r"Knee\.flash"):
        store.load()
    store.save(BoardConfig())
    assert decode_flash(store.backup_path.read_bytes()) == good
    assert store.load() == BoardConfig()


def test_an_unwritable_flash_raises_flash_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(FlashError, match="cannot write"):
        FlashStore(blocker, "Hip").save(BoardConfig())


@pytest.mark.parametrize("name", ["", "../x", "a/b", "."])
def test_board_names_that_cannot_name_a_file(name: str, tmp_path: Path) -> None:
    with pytest.raises(FlashError):
        FlashStore(tmp_path, name)
