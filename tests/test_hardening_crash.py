"""Kill -9 at 200 random points during saves: every file we write is afterwards the old or
the new version, never partial; a hand-corrupted file is refused with a clear message.

What we write ourselves: board flash files (``sim/flash.py``, with their ``.bak``), observer
parameter files (``ObserverParams.save``) and the console's state file (``StateStore``: the
observer beliefs kept between starts, with a checksum and a backup). Recordings are streamed
by the rerun library, not saved by us, and configs are saved by the browser as downloads, so
neither is here. The writer is a forked child that saves in a loop, telling the parent on
a pipe which save it starts; the parent SIGKILLs it after a random delay.
"""

from __future__ import annotations

import json
import os
import random
import signal
import time
from dataclasses import replace
from pathlib import Path

import pytest

from backend.observer import ObserverParams
from backend.observer.errors import ObserverError
from console.state_store import StateStore, decode_state
from drivers.messages import BoardConfig, ErrorCode, Fault, MsgType, Packet, Request
from drivers.protocol import decode, encode
from sim.emulator import Emulator
from sim.errors import FlashError
from sim.flash import FlashStore, decode_flash

KILLS = 200


def _config(version: int) -> BoardConfig:
    """Version ``version`` of the saved config (its P gain carries the number)."""
    return replace(BoardConfig(), pos_p_gain=1_000 + version)


def _params(version: int) -> ObserverParams:
    return ObserverParams().with_changes(k_t=0.3 + version * 1e-6)


def _version_of_params(params: ObserverParams) -> int:
    return round((params.k_t - 0.3) / 1e-6)


KINDS = ("flash", "params", "state")


def _writer(directory: Path, start: int, pipe: int) -> None:
    """The child: save every kind of file, versions start + 1, start + 2, ... until killed,
    writing ``3 version + kind`` (0 flash, 1 params, 2 state) on the pipe before each save."""
    store = FlashStore(directory, "Bench")
    params_path = directory / "observer.toml"
    state = StateStore(directory)
    version = start
    while True:
        version += 1
        os.write(pipe, (3 * version).to_bytes(4, "little"))
        store.save(_config(version))
        os.write(pipe, (3 * version + 1).to_bytes(4, "little"))
        _params(version).save(params_path)
        os.write(pipe, (3 * version + 2).to_bytes(4, "little"))
        state.save({"Bench": _params(version)})


def _last_started(pipe: int) -> int:
    data = b""
    while chunk := os.read(pipe, 65536):
        data += chunk
    return int.from_bytes(data[-4:], "little") if len(data) >= 4 else -1


def _temps(directory: Path) -> list[str]:
    """Temporary files of our writers in ``directory`` (``.NAME.PID.RANDOM.tmp``)."""
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def _on_disk(directory: Path) -> dict[str, int]:
    """The version each file holds now, read as its loader reads it (raises if partial).

    The state file itself must be readable, never only its backup: its save must have no
    instant without the file in place."""
    flash = FlashStore(directory, "Bench").load()
    assert flash is not None
    state = StateStore(directory).load()
    assert state.source == StateStore(directory).path and not state.problems, state
    return {
        "flash": flash.pos_p_gain - 1_000,
        "params": _version_of_params(ObserverParams.load(directory / "observer.toml")),
        "state": _version_of_params(state.beliefs["Bench"]),
    }


def test_kill_9_during_saves_leaves_old_or_new_never_partial(tmp_path: Path) -> None:
    rng = random.Random(9)
    store = FlashStore(tmp_path, "Bench")
    store.save(_config(0))
    store.save(_config(0))  # a backup from the start
    _params(0).save(tmp_path / "observer.toml")
    StateStore(tmp_path).save({"Bench": _params(0)})
    version = 0
    before = _on_disk(tmp_path)
    kills_in: dict[str, set[bool]] = {kind: set() for kind in KINDS}
    left_behind = 0
    for _ in range(KILLS):
        read_end, write_end = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child never returns into pytest
            try:
                os.close(read_end)
                _writer(tmp_path, version, write_end)
            finally:
                os._exit(1)
        os.close(write_end)
        # A flash save takes ~15 ms here, the others ~5 ms each.
        time.sleep(rng.uniform(0.0, 0.06))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        marker = _last_started(read_end)
        os.close(read_end)
        if marker < 0:
            continue  # killed before its first save began: nothing to check
        started, kind = divmod(marker, 3)
        left_behind += bool(_temps(tmp_path))
        now = _on_disk(tmp_path)
        # The loads removed what the killed saves left behind (the writer is gone).
        assert _temps(tmp_path) == [], _temps(tmp_path)
        # "Old" is what this child saved last, or what was on disk before its first save.
        old = before if started == version + 1 else dict.fromkeys(KINDS, started - 1)
        for k, name in enumerate(KINDS):
            if k < kind:  # saved completely before the kill
                assert now[name] == started, (name, now, started)
            elif k == kind:  # under way: old or new, never partial
                assert now[name] in (started, old[name]), (name, now, started, old)
                kills_in[name].add(now[name] == started)
            else:  # not begun
                assert now[name] == old[name], (name, now, old)
        backup = decode_flash(store.backup_path.read_bytes()).pos_p_gain - 1_000
        assert backup <= now["flash"]
        before = now
        # The next child goes on from the last version every kind of save began.
        version = started if kind == len(KINDS) - 1 else started - 1
    # Kills landed in every kind of save, and in flash saves both before and after the
    # rename (the others are over the moment their rename is: "new" there is rare).
    assert kills_in["flash"] == {True, False}
    assert kills_in["params"] and kills_in["state"]
    # Kills did leave temporary files behind (what the cleaning is for).
    assert left_behind > 0


def test_stale_temporary_files_go_only_if_ours_and_their_writer_is_gone(tmp_path: Path) -> None:
    path = tmp_path / "observer.toml"
    _params(1).save(path)
    child = os.fork()
    if child == 0:
        os._exit(0)
    os.waitpid(child, 0)  # a pid that is surely gone now
    dead = tmp_path / f".observer.toml.{child}.0a1b.tmp"
    live = tmp_path / f".observer.toml.{os.getppid()}.0a1b.tmp"
    other = tmp_path / ".other.toml.1.0a1b.tmp"
    for stale in (dead, live, other):
        stale.write_text("version = 0 # half written")
    assert _version_of_params(ObserverParams.load(path)) == 1
    assert not dead.exists() and live.exists() and other.exists()


def test_hand_corrupted_flash_is_refused_and_the_board_will_not_arm(tmp_path: Path) -> None:
    store = FlashStore(tmp_path, "Bench")
    store.save(_config(1))
    store.save(_config(2))  # version 1 is now the backup
    image = bytearray(store.path.read_bytes())
    image[12] ^= 0x40  # one bit inside the config block
    store.path.write_bytes(bytes(image))
    with pytest.raises(FlashError, match=r"Bench\.flash: flash CRC-32 does not match"):
        store.load()

    emulator = Emulator("bench", flash_dir=tmp_path)
    fw = emulator.firmware("Bench")
    assert fw.faults & Fault.FLASH_CORRUPT
    assert "CRC-32" in fw.flash_error
    assert fw.config == BoardConfig()  # defaults, not the corrupt bytes
    packet = Packet(0, 1, 0, Request(MsgType.MOVE, 1))
    emulator.receive(0, encode(packet), ("127.0.0.1", 40_000))
    (reply, _), *_ = emulator.outbox("Bench")
    assert decode(reply, from_board=True).message.status == ErrorCode.FAULT_LATCHED  # type: ignore[union-attr]
    assert not fw.armed
    # The corrupt file and the last good backup are both still there for a person to look at.
    assert bytes(image) == store.path.read_bytes()
    assert decode_flash(store.backup_path.read_bytes()) == _config(1)


def test_hand_corrupted_observer_params_are_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "observer.toml"
    _params(1).save(path)
    text = path.read_text()
    path.write_text(text.replace("k_t = ", "k_t = 'x' # "))
    with pytest.raises(ObserverError, match="k_t"):
        ObserverParams.load(path)
    path.write_text(text[: text.index("k_t = ") + 7])  # cut inside a number: k_t = 0
    with pytest.raises(ObserverError, match="k_t must be > 0"):
        ObserverParams.load(path)


def test_observer_params_cut_at_a_line_boundary_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "observer.toml"
    _params(1).save(path)
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: len(lines) // 2]))
    with pytest.raises(
        ObserverError, match=r"parameters \['\w+', .*\] are missing: the file is cut short"
    ):
        ObserverParams.load(path)


@pytest.mark.parametrize("fmt", ["toml", "json"])
def test_observer_params_carry_a_version_and_a_checksum(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / f"observer.{fmt}"
    _params(1).save(path)
    _params(2).save(path)  # version 1 is now the backup
    backup = tmp_path / f"observer.{fmt}.bak"
    assert _version_of_params(ObserverParams.load(backup)) == 1
    text = path.read_text()
    assert "jimi-observer-params" in text and "sha256" in text
    if fmt == "json":  # the console page's layout, which its Load Cfg reads
        assert json.loads(text)["params"] == _params(2).as_dict()
    # A value edited by hand (still valid, still complete): only the checksum tells.
    edited = text.replace("r_m = 2.64", "r_m = 2.65").replace('"r_m": 2.64', '"r_m": 2.65')
    assert edited != text
    path.write_text(edited)
    with pytest.raises(ObserverError, match=r"checksum mismatch.*previous good file is .*\.bak"):
        ObserverParams.load(path)
    path.write_text(
        text.replace("version = 1", "version = 7").replace('"version": 1', '"version": 7')
    )
    with pytest.raises(ObserverError, match="version 7 is not supported"):
        ObserverParams.load(path)
    # The next save keeps the refused file aside, not as the backup: that stays version 1.
    path.write_text(edited)
    _params(3).save(path)
    assert _version_of_params(ObserverParams.load(path)) == 3
    assert _version_of_params(ObserverParams.load(backup)) == 1
    assert (tmp_path / f"observer.{fmt}.corrupt").read_text() == edited
    # A hand-written file without the header still reads (missing names keep defaults).
    path.write_text("r_m = 1.5\n" if fmt == "toml" else '{"r_m": 1.5}')
    assert ObserverParams.load(path) == ObserverParams().with_changes(r_m=1.5)


def test_every_save_keeps_the_file_in_place_at_each_rename(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The instants a kill is least likely to hit, checked at each one: before and after every
    rename of a save, the file is there and holds the old or the new version."""
    store, state = FlashStore(tmp_path, "Bench"), StateStore(tmp_path)
    params_path = tmp_path / "observer.toml"
    readers = {
        "flash": lambda: store.load().pos_p_gain - 1_000,  # type: ignore[union-attr]
        "params": lambda: _version_of_params(ObserverParams.load(params_path)),
        # The state file itself, not the backup its loader would fall back to.
        "state": lambda: _version_of_params(
            decode_state(state.path, state.path.read_bytes())["Bench"]
        ),
    }
    saves = {
        "flash": lambda v: store.save(_config(v)),
        "params": lambda v: _params(v).save(params_path),
        "state": lambda v: state.save({"Bench": _params(v)}),
    }
    for save in saves.values():
        save(1)
    seen: list[tuple[str, int]] = []
    real_replace = os.replace
    current = ""

    def replace(src: object, dst: object) -> None:
        seen.append((current, readers[current]()))
        real_replace(src, dst)  # type: ignore[arg-type]
        seen.append((current, readers[current]()))

    monkeypatch.setattr(os, "replace", replace)
    for kind, save in saves.items():
        current = kind
        save(2)
    monkeypatch.undo()
    assert {kind for kind, _ in seen} == set(KINDS)
    # The state file was never only in its backup: its loader read it from the file itself.
    assert all(version in (1, 2) for _, version in seen), seen
    assert state.load().source == state.path
