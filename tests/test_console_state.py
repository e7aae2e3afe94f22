"""The observer's beliefs kept between console starts: the crash-safe state file on its own,
and two consoles started one after the other on the same state directory."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from backend.observer import ObserverParams
from console.state_store import FILE_NAME, StateFileError, StateStore, checksum, decode_state
from tests.console_harness import WsClient, running_console

BELIEF = ObserverParams().with_changes(r_m=1.5, k_e=12_000.0)


def test_save_and_load_round_trip_with_a_backup(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "state")
    assert store.load().beliefs == {} and store.load().problems == ()
    store.save({"Bench": ObserverParams()})
    store.save({"Bench": BELIEF, "Hip": ObserverParams()})
    loaded = store.load()
    assert loaded.beliefs == {"Bench": BELIEF, "Hip": ObserverParams()}
    assert loaded.source == store.path and not loaded.problems
    # The previous good file is the backup; no temporary file is left behind.
    assert decode_state(store.backup, store.backup.read_bytes()) == {"Bench": ObserverParams()}
    assert sorted(p.name for p in store.directory.iterdir()) == [FILE_NAME, f"{FILE_NAME}.bak"]


@pytest.mark.parametrize(
    ("damage", "why"),
    [
        (lambda doc: doc | {"sha256": "0" * 64}, "checksum mismatch"),
        (lambda doc: doc | {"version": 2}, "version 2 is not supported"),
        (lambda doc: doc | {"format": "other"}, "not a console state file"),
        (lambda doc: {**doc, "observer_params": {"Bench": {"spring": 1}}}, "checksum"),
    ],
)
def test_a_damaged_file_is_refused_and_the_backup_used(
    tmp_path: Path, damage: object, why: str
) -> None:
    store = StateStore(tmp_path)
    store.save({"Bench": ObserverParams()})
    store.save({"Bench": BELIEF})
    doc = json.loads(store.path.read_text())
    store.path.write_text(json.dumps(damage(doc)))  # type: ignore[operator]
    loaded = store.load()
    assert loaded.source == store.backup and loaded.beliefs == {"Bench": ObserverParams()}
    assert len(loaded.problems) == 1 and why in loaded.problems[0]
    assert str(store.path) in loaded.problems[0]
    # The next save keeps the last good backup and puts the refused file aside.
    store.save({"Bench": BELIEF})
    assert store.load().beliefs == {"Bench": BELIEF}
    assert decode_state(store.backup, store.backup.read_bytes()) == {"Bench": ObserverParams()}
    assert store.refused.exists()


def test_torn_file_and_bad_values_are_refused(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    store.save({"Bench": BELIEF})
    text = store.path.read_text()
    store.path.write_text(text[: len(text) // 2])  # a crash mid-write, without the rename
    with pytest.raises(StateFileError, match="not JSON"):
        decode_state(store.path, store.path.read_bytes())
    assert store.load().beliefs == {} and "not JSON" in store.load().problems[0]
    # A valid checksum over a value the observer refuses: refused, naming board and field.
    bad = {"Bench": {**BELIEF.as_dict(), "k_e": -5.0}}
    doc = json.loads(text)
    store.path.write_text(json.dumps(doc | {"observer_params": bad, "sha256": checksum(bad)}))
    with pytest.raises(StateFileError, match=r"board 'Bench'.*k_e"):
        decode_state(store.path, store.path.read_bytes())


def test_parameters_applied_in_a_console_survive_its_restart(tmp_path: Path) -> None:
    state = tmp_path / "state"
    with running_console(tmp_path / "flash", state_dir=state) as (server, _emu):
        op = WsClient(server)
        assert op.request("take_control")["ok"]
        reply = op.request("write_observer_params", board="Bench", params={"r_m": 1.5})
        assert reply["ok"] and reply["result"]["params"]["r_m"] == 1.5
        op.close()
    with running_console(tmp_path / "flash", state_dir=state) as (server, _emu):
        viewer = WsClient(server)
        assert viewer.request("observer_params", board="Bench")["result"]["params"]["r_m"] == 1.5
        viewer.close()
    # A corrupt file: the page is told why, and the last good state (the backup) is used.
    StateStore(state).save({"Bench": BELIEF})
    (state / FILE_NAME).write_bytes(b'{"format": "jimi-console-state", "ver')
    with running_console(tmp_path / "flash", state_dir=state) as (server, _emu):
        viewer = WsClient(server)
        notice = viewer.wait(lambda m: m["type"] == "notice")
        assert "refused" in notice["message"] and "not JSON" in notice["message"]
        assert "using observer-params.json.bak" in notice["message"]
        assert viewer.request("observer_params", board="Bench")["result"]["params"]["r_m"] == 1.5
        viewer.close()
