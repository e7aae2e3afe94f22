"""What each websocket request does, and who may do it.

Viewers may read (configs) and STOP; everything that moves a board or changes its config
needs control. Each handler returns the reply's ``result`` or raises ``ConsoleError``.
"""

from __future__ import annotations

import asyncio
from typing import Any

from console.config_json import config_to_json
from console.errors import ConsoleError
from console.hop_panel import end_hop, hop_panel, refuse_while_hopping
from console.jog_actions import end_jog, jog_driver
from console.messages import (
    ClearFaults,
    ClientMessage,
    HopStart,
    HopStop,
    Jog,
    LoadFlash,
    Move,
    ObserverMode,
    ObserverParamsRequest,
    Ping,
    ReleaseControl,
    RequestConfig,
    SaveFlash,
    SendCommand,
    Stop,
    TakeControl,
    UseEmulatorTruth,
    WriteConfig,
    WriteObserverParams,
)
from console.observer_actions import (
    observer_mode,
    observer_params_result,
    use_truth,
    write_params,
)
from console.runtime import ConsoleRuntime, Session
from drivers.messages import BoardConfig, InputMode


async def handle(runtime: ConsoleRuntime, session: Session, msg: ClientMessage) -> dict[str, Any]:
    """Carry out one parsed request for ``session``."""
    hub, control, sid = runtime.hub, runtime.control, session.id
    match msg:
        case Ping():
            return {}
        case TakeControl(force=force):
            control.take(sid, force=force)
            return {"operator": control.operator}
        case ReleaseControl():
            control.release(sid)
            return {"operator": control.operator}
        case Stop(board=None):
            _end_servos(runtime, hub.names, "STOP")
            return {"stopped": await _stop_all(runtime)}
        case Stop(board=str(board)):
            _end_servos(runtime, [board], "STOP")
            await hub.stop(board)
            return {"stopped": [board]}
        case RequestConfig(board=board):
            return _config_result(runtime, board, await hub.request_config(board))
        case ObserverParamsRequest(board=board):
            hub.client(board)
            return observer_params_result(runtime, board, broadcast=False)
        case Jog():
            if msg.deadman:
                refuse_while_hopping(runtime, msg.axes, "Jog")
            return jog_driver(runtime).request(session, msg)  # operator only, checked there
        case HopStart():
            return await hop_panel(runtime).start(session, msg)  # operator only, checked there
        case HopStop():
            return await hop_panel(runtime).stop(session)  # operator only, checked there
    # Everything below changes a board: the operator only.
    hub.client(getattr(msg, "board", None))  # an unknown board is reported as such first
    match msg:
        case WriteConfig(board=board, config=config):
            control.require(sid, "Send Config")
            refuse_while_hopping(runtime, [board], "Send Config")
            return _config_result(runtime, board, await hub.write_config(board, config))
        case Move(board=board):
            control.require(sid, "MOVE")
            refuse_while_hopping(runtime, [board], "MOVE")
            _end_servos(runtime, [board], "MOVE")  # a new MOVE never resumes an old torque Mode
            await hub.move(board)
            if not control.is_operator(sid):
                # Control changed while MOVE was in flight: do not hold for a gone operator.
                hub.client(board).release()
                raise ConsoleError("NOT_OPERATOR", "control changed during MOVE; board released")
            return {}
        case ClearFaults(board=board):
            control.require(sid, "Clear faults")
            await hub.clear_faults(board)
            return {}
        case SaveFlash(board=board):
            control.require(sid, "Save to flash")
            await hub.save_flash(board)
            return {}
        case LoadFlash(board=board):
            control.require(sid, "Load from flash")
            refuse_while_hopping(runtime, [board], "Load from flash")
            return _config_result(runtime, board, await hub.load_flash(board))
        case SendCommand(board=board, mode=mode, position=pos, torque_nm=tau, pwm_offset=pwm):
            control.require(sid, "Command")
            refuse_while_hopping(runtime, [board], "Command")
            _end_servos(runtime, [board], "a setpoint command")
            return {"seq": hub.command(board, InputMode[mode], pos, tau, pwm)}
        case WriteObserverParams(board=board, params=params):
            control.require(sid, "Apply observer parameters")
            result = write_params(runtime, board, params)
            await runtime.save_beliefs()  # a new belief survives a restart
            return result
        case UseEmulatorTruth(board=board):
            control.require(sid, "Use emulator truth")
            result = use_truth(runtime, board)
            await runtime.save_beliefs()
            return result
        case ObserverMode(board=board, mode=mode, q_e=q_e, torque_nm=tau):
            control.require(sid, "Observer mode")
            refuse_while_hopping(runtime, [board], "Observer mode")
            end_jog(runtime, [board], "the observer Mode took over")
            return observer_mode(runtime, board, mode, q_e=q_e, torque_nm=tau)
    raise ConsoleError("UNKNOWN_TYPE", f"no handler for {type(msg).__name__}")


def _config_result(runtime: ConsoleRuntime, board: str, config: BoardConfig) -> dict[str, Any]:
    """The config as a reply result, also broadcast so every viewer sees what the board holds."""
    as_json = config_to_json(config)
    runtime.broadcast({"type": "config", "board": board, "config": as_json})
    return {"board": board, "config": as_json}


def _end_servos(runtime: ConsoleRuntime, boards: list[str], why: str) -> None:
    """End the torque Mode, the jog and the hop run on ``boards`` (``why`` takes over)."""
    if runtime.flows is not None:
        for board in boards:
            runtime.flows.set_goal(board, None)
    end_jog(runtime, boards, f"{why} ended the jog")
    end_hop(runtime, boards, f"{why} ended the hop run")


async def _stop_all(runtime: ConsoleRuntime) -> list[str]:
    """STOP every board at once; a board that fails does not delay the others."""
    names = runtime.hub.names
    results = await asyncio.gather(*(runtime.hub.stop(n) for n in names), return_exceptions=True)
    failed = [(n, r) for n, r in zip(names, results, strict=True) if isinstance(r, BaseException)]
    if failed:
        detail = "; ".join(f"{n}: {r}" for n, r in failed)
        raise ConsoleError("STOP_FAILED", f"STOP not acknowledged by every board: {detail}")
    return names
