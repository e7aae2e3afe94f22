"""``jimi control``: one controller on one task of the stand, against the emulator.

Over UDP (the default) the emulator, in a process of its own, serves the Knee and Hip
boards on loopback and the controller talks to them through ``drivers.client.BoardClient``,
as the console does: every Knee frame (1 kHz) the latest frame of each board goes through
``backend.control.stand``, whose torque loop sends each board a rotor position setpoint.
``--headless`` runs the same loop on the in-process emulator, every datagram encoded and
decoded, on simulated time. The runs themselves are in ``console.stand_run``; this module
is what every ``jimi`` start loads (names and checks only, no MuJoCo or pinocchio).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from typing import Any, Final

from backend.control.names import CONTROLLER_INFO, TASK_INFO, TaskName, controller_tasks
from console.errors import ConsoleError

#: The scenarios the controllers run on.
SCENARIOS: Final = ("stand",)
#: The laws whose prescribed stiffness the ``push`` task measures.
STIFFNESS_LAWS: Final = ("stiffness", "impedance")


class ControlRunError(ConsoleError):
    """A control run was asked for something it cannot do, or the stand faulted."""

    def __init__(self, message: str) -> None:
        super().__init__("CONTROL_RUN", message)


def check_request(scenario: str, controller: str, task: str) -> None:
    """Refuse an unknown scenario, controller or task, or a pair that does not go together."""
    if scenario not in SCENARIOS:
        raise ControlRunError(f"--scenario {scenario!r}: the controllers run on {SCENARIOS}")
    if controller not in CONTROLLER_INFO:
        raise ControlRunError(
            f"unknown controller {controller!r}; known: {sorted(CONTROLLER_INFO)}"
        )
    if task not in {t.value for t in TaskName}:
        raise ControlRunError(f"unknown task {task!r}; known: {[t.value for t in TaskName]}")
    allowed = controller_tasks(controller)
    if TaskName(task) not in allowed:
        raise ControlRunError(
            f"controller {controller!r} does not run task {task!r}; its tasks: "
            f"{sorted(t.value for t in allowed)}"
        )


def _controllers_help() -> str:
    lines = []
    for name, (what, tasks) in CONTROLLER_INFO.items():
        listed = ", ".join(sorted(t.value for t in tasks))
        lines.append(f"  {name:22} {what} [tasks: {listed}]")
    return "\n".join(lines)


def _tasks_help() -> str:
    return "\n".join(f"  {t.value:8} {TASK_INFO[t]}" for t in TaskName)


def cmd_control(args: argparse.Namespace) -> int:
    """Run one controller on one task and print its errors."""
    from backend.control.controllers import ControllerOptions
    from backend.control.errors import ControlError
    from console.stand_run import run_headless, run_udp

    check_request(args.scenario, args.controller, args.task)
    try:
        options = ControllerOptions(model_error=args.model_error, integral_gain=args.integral_gain)
        if args.stiffness is not None:
            options = replace(options, stiffness_n_per_m=args.stiffness)
    except ControlError as err:
        raise ControlRunError(str(err)) from None
    runner = run_headless if args.headless else run_udp
    result = runner(args.controller, args.task, options, scenario=args.scenario)
    # A run a board ended (a fault or its watchdog disarmed it) still reports, but fails.
    code = 0 if result.get("completed", True) and not any(result["faults"].values()) else 1
    if args.json:
        print(json.dumps(result, indent=2))
        return code
    print(
        f"{result['controller']} on {result['task']} ({result['transport']}), "
        f"{result['ticks']} ticks"
    )
    for key, value in result.items():
        if key.endswith(("_mm", "_rad", "_n", "_ratio", "_n_per_m")):
            print(f"  {key:30} {value}")
    if code:
        print(
            f"  the run did not end cleanly: completed {result.get('completed', True)}, "
            f"faults {result['faults']}"
        )
    return code


def register(subparsers: Any) -> None:
    """Add ``jimi control`` to the CLI."""
    parser = subparsers.add_parser(
        "control",
        help="run a controller on a stand task against the emulator (over UDP)",
        description=__doc__,
        epilog=f"controllers:\n{_controllers_help()}\n\ntasks:\n{_tasks_help()}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--scenario", default="stand", help="emulator scenario (stand)")
    parser.add_argument("--controller", required=True, metavar="NAME", help="see below")
    parser.add_argument("--task", required=True, metavar="TASK", help="see below")
    parser.add_argument(
        "--model-error",
        type=float,
        default=1.0,
        help="model-based laws believe masses are this factor of the truth",
    )
    parser.add_argument(
        "--integral-gain",
        type=float,
        default=0.0,
        help="computed_torque: Ki of the joint error integral [1/s^3]",
    )
    parser.add_argument(
        "--stiffness",
        type=float,
        default=None,
        help="stiffness/impedance: prescribed foot stiffness [N/m] (default 300)",
    )
    parser.add_argument(
        "--headless",
        action="store_true",
        help="in-process emulator on simulated time instead of UDP",
    )
    parser.add_argument("--json", action="store_true")
    parser.set_defaults(run=cmd_control)
