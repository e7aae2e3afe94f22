"""The console's pure parts: websocket schema, config JSON and the operator seat."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from console.config_json import config_from_json, config_to_json, parse_config_file
from console.control import ControlChange, OperatorControl
from console.errors import ConfigFileError, ControlError, MessageError
from console.messages import (
    CLIENT_TYPES,
    Move,
    SendCommand,
    Stop,
    TakeControl,
    WriteConfig,
    parse_client_message,
    request_id_of,
)
from drivers.messages import BoardConfig


def test_every_message_type_parses() -> None:
    config = config_to_json(BoardConfig())
    samples = {
        "ping": {},
        "take_control": {"force": True},
        "release_control": {},
        "request_config": {"board": "Hip"},
        "write_config": {"board": "Hip", "config": config},
        "move": {"board": "Hip"},
        "stop": {"board": None},
        "clear_faults": {"board": "Hip"},
        "save_flash": {"board": "Hip"},
        "load_flash": {"board": "Hip"},
        "command": {"board": "Hip", "mode": "TORQUE", "torque_nm": 2},
        "observer_params": {"board": "Hip"},
        "write_observer_params": {"board": "Hip", "params": {"r_m": 1.2}},
        "use_emulator_truth": {"board": "Hip"},
        "observer_mode": {"board": "Hip", "mode": "torque", "torque_nm": 1},
        "jog": {"lease": 1, "deadman": True, "axes": {"Hip": 0.5}},
        "hop_start": {"speed_mps": 0.5, "seconds": 20},
        "hop_stop": {},
    }
    assert set(samples) == set(CLIENT_TYPES)
    for kind, fields in samples.items():
        msg = parse_client_message(json.dumps({"type": kind, "id": "a1", **fields}))
        assert isinstance(msg, CLIENT_TYPES[kind]) and msg.id == "a1"
    write = parse_client_message(
        json.dumps({"type": "write_config", "board": "Hip", "config": config})
    )
    assert isinstance(write, WriteConfig) and write.config == BoardConfig()
    cmd = parse_client_message(json.dumps({"type": "command", "board": "Hip", "mode": "PWM"}))
    assert cmd == SendCommand(board="Hip", mode="PWM")
    assert parse_client_message('{"type": "stop"}') == Stop()
    assert parse_client_message('{"type": "take_control"}') == TakeControl()


@pytest.mark.parametrize(
    "text",
    [
        "",
        "null",
        '"move"',
        '{"type": 5}',
        '{"type": "move", "board": "Hip", "id": 1.5}',
        '{"type": "move", "board": "Hip", "id": true}',
        '{"type": "move", "board": null}',
        '{"type": "command", "board": "Hip", "mode": "PWM", "torque_nm": NaN}',
        '{"type": "command", "board": "Hip", "mode": "PWM", "pwm_offset": true}',
        '{"type": "take_control", "force": 1}',
        '{"type": "write_observer_params", "board": "Hip", "params": [1]}',
        '{"type": "observer_mode", "board": "Hip", "mode": "POSITION"}',
        '{"type": "observer_mode", "board": "Hip", "mode": "torque", "q_e": "x"}',
    ],
)
def test_malformed_messages_raise_message_error(text: str) -> None:
    with pytest.raises(MessageError):
        parse_client_message(text)


def test_a_bad_config_in_a_message_is_a_message_error_naming_the_allowed_keys() -> None:
    config = {**config_to_json(BoardConfig()), "spare": 1}
    with pytest.raises(MessageError) as refused:
        parse_client_message(json.dumps({"type": "write_config", "board": "Hip", "config": config}))
    err = refused.value
    assert (err.code, err.field) == ("BAD_CONFIG", "spare")
    assert "unknown config field(s): spare" in str(err)
    assert "allowed: " + ", ".join(config_to_json(BoardConfig())) in str(err)
    with pytest.raises(MessageError, match=r"unexpected key\(s\) extra; allowed: type, board, id"):
        parse_client_message('{"type": "move", "board": "Hip", "extra": 1}')


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ('{"type": "command", "board": "Hip", "mode": "PWM", "torque_nm": NaN}',
         "'torque_nm' is nan, not a finite number; allowed: a number in [-65, 65] Nm"),
        ('{"type": "observer_mode", "board": "Hip", "mode": "torque", "q_e": -Infinity}',
         "'q_e' is -inf, not a finite number; allowed: any finite number"),
    ],
)  # fmt: skip
def test_a_value_that_is_not_finite_is_named_so(text: str, says: str) -> None:
    with pytest.raises(MessageError) as refused:
        parse_client_message(text)
    assert says in str(refused.value)
    assert "must be float, got float" not in str(refused.value)


def test_request_id_is_recovered_from_a_refused_message() -> None:
    assert request_id_of('{"type": "nope", "id": 7}') == 7
    assert request_id_of('{"type": "nope", "id": {"x": 1}}') is None
    assert request_id_of("garbage") is None
    assert parse_client_message('{"type": "move", "board": "Hip", "id": 7}') == Move("Hip", 7)


def test_config_json_is_strict() -> None:
    good = config_to_json(BoardConfig())
    assert config_from_json(good) == BoardConfig()
    for bad, field in [
        ({**good, "pos_p_gain": -1}, "pos_p_gain"),
        ({**good, "watchdog_ms": "100"}, "watchdog_ms"),
        ({k: v for k, v in good.items() if k != "stall_ms"}, "stall_ms"),
        ({**good, "desired_position": 4_000_000}, "desired_position"),
    ]:
        with pytest.raises(ConfigFileError) as refused:
            config_from_json(bad)
        assert refused.value.field == field
    with pytest.raises(ConfigFileError, match="at most"):
        parse_config_file(b" " * 70_000)
    with pytest.raises(ConfigFileError, match="version"):
        parse_config_file(json.dumps({"format": "jimi-board-config", "version": 9}).encode())


def test_operator_seat() -> None:
    changes: list[ControlChange] = []
    seat = OperatorControl(changes.append)
    with pytest.raises(ControlError, match="nobody has control"):
        seat.require("a", "MOVE")
    assert seat.take("a") is not None and seat.operator == "a"
    assert seat.take("a") is None  # taking what you hold changes nothing
    with pytest.raises(ControlError) as held:
        seat.take("b")
    assert held.value.code == "CONTROL_HELD" and seat.operator == "a"
    assert seat.release("b") is None and seat.operator == "a"
    change = seat.take("b", force=True)
    assert change == ControlChange("a", "b", "taken over by b")
    seat.require("b", "MOVE")
    assert seat.release("b") == ControlChange("b", None, "b released control")
    assert [c.current for c in changes] == ["a", "b", None]


def test_the_api_document_lists_every_websocket_message() -> None:
    root = Path(__file__).resolve().parent.parent
    doc = (root / "docs" / "console-api.md").read_text()
    # A type is listed as `name` in a table, or as {"type": "name", ...} in the scope's text.
    documented = set(re.findall(r"`([a-z_]+)`", doc) + re.findall(r'"type": "([a-z_]+)"', doc))
    # What the server sends: every {"type": "..."} literal in the console's code.
    source = "".join(p.read_text() for p in (root / "console").glob("*.py"))
    sent = set(re.findall(r'"type": "([a-z_]+)"', source))
    assert {"welcome", "telemetry", "reply", "hello"} <= sent
    missing = (set(CLIENT_TYPES) | sent) - documented
    assert not missing, f"docs/console-api.md does not list {sorted(missing)}"


def test_jimi_console_defaults_to_the_robot_scenario() -> None:
    from console.cli import build_parser

    args = build_parser().parse_args(["console"])
    assert (args.scenario, args.boards, args.host, args.port) == ("jimi", None, "127.0.0.1", 8000)
    assert args.state_dir == ".jimi"
    assert build_parser().parse_args(["console", "--scenario", "bench"]).scenario == "bench"
