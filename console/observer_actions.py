"""What the observer panel's requests do: read and replace the belief, and the panel's Mode.

The Mode ``joystick`` drives the board's output desired position (the POSITION setpoint in
counts) with the page's jog stick, keys or gamepad: only through ``jog`` messages, so the
deadman lease and the server's rate and range limits of console/jog.py apply unchanged.

Permissions are checked by ``console.handlers``; these functions assume the caller may act.
A new belief is broadcast as ``observer_params`` so that every page shows what the observer
now uses.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from backend.observer import ObserverParams
from console.errors import ConsoleError
from console.flows import ConsoleFlows
from console.jog_actions import jog_driver, limits_json
from console.observer import params_from_json, rotor_target, torque_goal
from console.runtime import ConsoleRuntime
from drivers.messages import InputMode


def observer_params_result(
    runtime: ConsoleRuntime, board: str, *, broadcast: bool = True
) -> dict[str, Any]:
    """The belief of ``board`` as a reply result (and, with ``broadcast``, to every page)."""
    flows = _flows(runtime)
    result = {
        "board": board,
        "params": flows.params(board).as_dict(),
        "defaults": ObserverParams().as_dict(),
        "truth": runtime.truth[board].as_dict() if board in runtime.truth else None,
    }
    if broadcast:
        runtime.broadcast({"type": "observer_params", **result})
    return result


def write_params(runtime: ConsoleRuntime, board: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """Validate ``params`` over the present belief and swap it in as one new value."""
    flows = _flows(runtime)
    new = params_from_json(dict(params), flows.params(board))
    flows.set_params(board, new)
    return observer_params_result(runtime, board)


def use_truth(runtime: ConsoleRuntime, board: str) -> dict[str, Any]:
    """Make the belief of ``board`` the embedded emulator's truth."""
    truth = runtime.truth.get(board)
    if truth is None:
        raise ConsoleError(
            "NO_TRUTH", f"{board} is not an embedded bench emulator: its truth is unknown"
        )
    _flows(runtime).set_params(board, truth)
    return observer_params_result(runtime, board)


def observer_mode(
    runtime: ConsoleRuntime,
    board: str,
    mode: str,
    *,
    q_e: float | None,
    torque_nm: float | None,
) -> dict[str, Any]:
    """Send the setpoint of the panel's Mode; the result says what was sent."""
    hub, flows = runtime.hub, _flows(runtime)
    latest = hub.client(board).latest
    if latest is None:
        raise ConsoleError("NO_TELEMETRY", f"{board} has sent no telemetry yet")
    here = latest.telemetry.position
    if mode == "joystick":
        return _joystick(runtime, board, here)
    if mode == "hold":
        flows.set_goal(board, None)
        return {
            "mode": "POSITION",
            "position": here,
            "seq": _send(runtime, board, "POSITION", here),
        }
    if mode == "sine_bounce":
        flows.set_goal(board, None)
        seq = _send(runtime, board, "SINE_BOUNCE", here)
        return {"mode": "SINE_BOUNCE", "position": here, "seq": seq}
    tau, q_des = torque_goal(flows.params(board), torque_nm=torque_nm, q_e=q_e)
    estimate = flows.estimates[board]
    if not estimate.has_value or estimate.faulted:
        raise ConsoleError("NO_ESTIMATE", f"the observer of {board} has no estimate yet")
    # The first setpoint now (a refusal, e.g. NOT_ARMED, is the reply); then the servo
    # follows the link at 100 Hz.
    target = rotor_target(flows.params(board), q_des, estimate.value.q_l)
    seq = _send(runtime, board, "POSITION", target)
    flows.set_goal(board, q_des)
    return {"mode": "POSITION", "torque_nm": tau, "q_e": q_des, "position": target, "seq": seq}


def _joystick(runtime: ConsoleRuntime, board: str, here: int) -> dict[str, Any]:
    """Joystick: the page's jog stick moves this board's output desired position.

    Nothing is sent here: the setpoints come only from ``jog`` messages, through the jog
    lease and limiter (deadman, rate and range on the server). This checks that the board
    may be jogged now, ends the torque Mode, and tells the page the range and rate.
    """
    if not runtime.hub.client(board).holding:
        raise ConsoleError("NOT_ARMED", f"{board} is not held by this console: press MOVE first")
    limits = jog_driver(runtime).limits(board)  # NO_CONFIG, NO_JOG_RANGE refuse here
    _flows(runtime).set_goal(board, None)
    return {"mode": "JOYSTICK", "position": here, "limits": limits_json(limits)}


def _send(runtime: ConsoleRuntime, board: str, mode: str, position: int) -> int:
    return runtime.hub.command(board, InputMode[mode], position, 0.0, 0)


def _flows(runtime: ConsoleRuntime) -> ConsoleFlows:
    if runtime.flows is None:
        raise ConsoleError("NOT_STARTED", "the console is still starting")
    return runtime.flows
