"""The ``jimi`` command line: one sub-command per task, each printing JSON where asked."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib
import json
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers.client import BoardClient, connect
from drivers.errors import DriverError, JimiError

if TYPE_CHECKING:
    from backend.observer import ObserverParams
    from console.boards import BoardEndpoint
    from sim.server import EmulatorServer


class UsageError(JimiError):
    """A command-line argument is malformed."""


def parse_endpoint(text: str) -> tuple[str, int]:
    """Parse HOST:PORT (the port in 1..65535)."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise UsageError(f"expected HOST:PORT, got {text!r}")
    try:
        port = int(port_text)
    except ValueError:
        raise UsageError(f"port of {text!r} is not a number") from None
    if not 0 < port < 65536:
        raise UsageError(f"port of {text!r} must be in 1..65535")
    return host, port


def parse_board(text: str) -> BoardEndpoint:
    """Parse a board of ``--boards``: HOST:PORT, or HOST:PORT/STOPPORT with the board's
    STOP-only port (STOP goes there first, never queued behind the main port's traffic)."""
    from console.boards import BoardEndpoint

    main, sep, stop_text = text.partition("/")
    if not sep:
        return BoardEndpoint(*parse_endpoint(text))
    try:
        host, port = parse_endpoint(main)
    except UsageError as err:
        raise UsageError(f"{text!r}: {err} (expected HOST:PORT/STOPPORT)") from None
    try:
        stop_port = int(stop_text)
    except ValueError:
        raise UsageError(
            f"STOP port of {text!r} is not a number (expected HOST:PORT/STOPPORT)"
        ) from None
    if not 0 < stop_port < 65536 or stop_port == port:
        raise UsageError(f"STOP port of {text!r} must be in 1..65535 and differ from {port}")
    return BoardEndpoint(host, port, stop_port)


def default_flash_dir() -> Path:
    """Where emulated boards keep their flash when no --flash-dir is given."""
    return Path(".jimi") / "flash"


# -- jimi emulate ---------------------------------------------------------------------------


def emulator_server(args: argparse.Namespace) -> EmulatorServer:
    """The (not yet started) emulator server that ``jimi emulate`` serves."""
    from sim.params import load_params
    from sim.server import EmulatorServer

    params = load_params(Path(args.params)) if args.params else None
    return EmulatorServer(
        scenario=args.scenario,
        host=args.host,
        # Behind a link the boards sit on ephemeral ports and the link takes the given ones.
        port=0 if args.link else args.port,
        count=args.count,
        params=params,
        flash_dir=Path(args.flash_dir) if args.flash_dir else default_flash_dir(),
        physics_hz=args.physics_hz,
        stand_height_m=args.stand_height,
        noise_seed=args.noise_seed,
    )


def cmd_emulate(args: argparse.Namespace) -> int:
    """Serve emulated boards until interrupted; one JSON line per board at start."""
    from sim.link import LinkSpec, LossyLink

    link_spec = LinkSpec.parse(args.link) if args.link else None
    server = emulator_server(args)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    with contextlib.ExitStack() as stack:
        stack.enter_context(server)
        boards = server.endpoints
        fronts = [(host, port) for _, host, port in boards]
        if link_spec is not None:
            link = LossyLink(link_spec, fronts, host=args.host, port=args.port)
            stack.enter_context(link)
            fronts = link.endpoints
        stops = server.stop_endpoints
        for (name, _, board_port), (host, port), stop in zip(boards, fronts, stops, strict=True):
            record: dict[str, Any] = {"board": name, "host": host, "port": port}
            record["stop_port"] = stop[2]
            if link_spec is not None:
                record["link"] = args.link
                record["board_port"] = board_port
            print(json.dumps(record), flush=True)
        while not done.wait(0.5):
            if not server.running:
                print("emulator loop stopped unexpectedly", file=sys.stderr)
                return 1
    return 0


# -- jimi probe -----------------------------------------------------------------------------


def _jsonable(value: Any) -> Any:
    if hasattr(value, "__dataclass_fields__"):
        return {k: _jsonable(v) for k, v in asdict(value).items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


async def probe(host: str, port: int, seconds: float) -> dict[str, Any]:
    """Ask a board for its identity and config, listen, and report what was seen."""
    async with connect(host, port) as client:
        info = await client.request_info()
        config = await client.request_config()
        start_frames = client.counters().frames
        await asyncio.sleep(seconds)
        counters = client.counters()
        return {
            "board": info.name,
            "firmware_version": info.firmware_version,
            "config": _jsonable(config),
            "telemetry_hz": (counters.frames - start_frames) / seconds,
            "counters": _jsonable(counters),
            "last_frame": _frame_json(client),
        }


def _frame_json(client: BoardClient) -> dict[str, Any] | None:
    frame = client.latest
    if frame is None:
        return None
    telemetry = _jsonable(frame.telemetry)
    telemetry["fault_names"] = [f.name for f in frame.telemetry.fault_set if f.name]
    telemetry["mode_name"] = frame.telemetry.mode.name
    return {
        "seq": frame.seq,
        "board_time_us": frame.board_time_us,
        "host_time_us": frame.host_time_us,
        "telemetry": telemetry,
    }


def cmd_probe(args: argparse.Namespace) -> int:
    """Print a board's config, telemetry rate, counters and last frame."""
    host, port = parse_endpoint(args.endpoint)
    if not args.seconds > 0:
        raise UsageError(f"--seconds must be > 0, got {args.seconds}")
    report = asyncio.run(probe(host, port, args.seconds))
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"board {report['board']} (firmware {report['firmware_version']}) at {host}:{port}")
    print(f"telemetry: {report['telemetry_hz']:.1f} Hz")
    print("config:")
    for key, value in report["config"].items():
        print(f"  {key:18} {value}")
    print("counters:")
    for key, value in report["counters"].items():
        print(f"  {key:22} {value}")
    last = report["last_frame"]
    if last:
        print("last frame:")
        for key, value in last["telemetry"].items():
            print(f"  {key:18} {value}")
    return 0


# -- jimi record / identify / view ----------------------------------------------------------


def cmd_record(args: argparse.Namespace) -> int:
    """Record boards to an .rrd file."""
    from console.recording import record

    endpoints = [parse_endpoint(text) for text in args.endpoints]
    summary = asyncio.run(
        record(endpoints, args.seconds, args.excite, Path(args.output), bcast_per=args.bcast_per)
    )
    print(json.dumps(summary, indent=2))
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    """Identify observer parameters from a recording."""
    from backend.observer import ObserverParams
    from console.recording import identify_recording

    belief = ObserverParams.load(Path(args.params)) if args.params else None
    result = identify_recording(Path(args.recording), board=args.board, params=belief)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"board {result['board']}: {result['samples']} samples, dt {result['dt_s'] * 1e3:.2f} ms")
    for name, item in result["parameters"].items():
        low, high = item["ci95"]
        print(f"  {name:10} {item['value']:12.6g}   95 % [{low:.6g}, {high:.6g}]")
    before, after = result["residual_before_w"], result["residual_after_w"]
    print(f"mean |Total error|: {before:.4g} W before, {after:.4g} W after")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    """Serve rerun's web viewer (shipped in its wheel, works offline) on a recording."""
    import rerun as rr

    path = Path(args.recording)
    if not path.is_file():
        raise UsageError(f"no recording at {path}")
    stream = rr.RecordingStream("jimi-view")
    uri = rr.serve_grpc(grpc_port=args.grpc_port, recording=stream)
    stream.log_file_from_path(path)
    rr.serve_web_viewer(web_port=args.port, open_browser=not args.no_browser, connect_to=uri)
    print(f"http://127.0.0.1:{args.port}/?url={uri}", flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    return 0


def cmd_power(args: argparse.Namespace) -> int:
    """Report how well the power balance closes on an emulator run."""
    from console.power_run import power_closure

    overrides = {}
    for item in args.observer or []:
        name, sep, value = item.partition("=")
        try:
            overrides[name] = float(value)
        except ValueError:
            raise UsageError(f"--observer {item!r}: expected NAME=NUMBER") from None
        if not sep:
            raise UsageError(f"--observer {item!r}: expected NAME=NUMBER")
    result = power_closure(
        args.scenario,
        args.input,
        args.seconds,
        Path(args.params) if args.params else None,
        overrides,
    )
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        f"{args.scenario}, {args.input}, {args.seconds} s: mean |P_s| {result['mean_p_s_w']:.3f} W"
    )
    print(f"  Total error      {_percent(result['total_error_ratio'])} of P_s")
    for group, ratio in result["group_error_ratio"].items():
        print(f"  {group:16} {_percent(ratio)}")
    return 0


def _percent(ratio: float | None) -> str:
    """A closure ratio as a percentage, or n/a where no power went through the group."""
    return f"{'n/a':>9}" if ratio is None else f"{100 * ratio:7.3f} %"


# -- jimi bench -----------------------------------------------------------------------------


def cmd_sim(args: argparse.Namespace) -> int:
    """A headless run of a robot scenario, as fast as the CPU allows."""
    from sim.headless import run_sim

    if not 0 < args.seconds <= 600:
        raise UsageError(f"--seconds must be in (0, 600], got {args.seconds}")
    result = run_sim(
        args.scenario, args.seconds, args.mode, args.physics_hz, stand_height_m=args.stand_height
    )
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        f"{result['scenario']} ({result['mode']}), {result['seconds']} s at "
        f"{result['physics_hz']:.0f} Hz: {result['realtime_factor']:.1f}x real time"
    )
    print(f"  blew up: {result['blew_up']}, MuJoCo warnings: {result['warnings']}")
    grf = result["grf"]
    print(f"  vertical GRF: peak {grf['peak_n']:.1f} N, mean {grf['mean_n']:.1f} N")
    print(f"  passive energy drift: {result['energy_drift']}")
    return 0


def _bench_sim(args: argparse.Namespace) -> dict[str, Any]:
    from sim.headless import bench_sim

    return bench_sim(seconds=args.seconds)


def _bench_wire(args: argparse.Namespace) -> dict[str, Any]:
    from bench.wire import run_wire_bench

    return run_wire_bench(
        boards=args.boards, rate_hz=args.rate, seconds=args.seconds, host=args.host
    )


def _bench_flow(args: argparse.Namespace) -> dict[str, Any]:
    from bench.flow import run_flow_bench

    return run_flow_bench(
        boards=args.boards,
        seconds=args.seconds,
        record=not args.no_record,
        host=args.host,
        affinity=not args.no_affinity,
    )


def _bench_console(args: argparse.Namespace) -> dict[str, Any]:
    from bench.console import run_console_bench

    return run_console_bench(seconds=args.seconds, host=args.host)


def _bench_control(args: argparse.Namespace) -> dict[str, Any]:
    from bench.control import run_control_bench

    return run_control_bench(seconds=args.seconds)


def _bench_ws(args: argparse.Namespace) -> dict[str, Any]:
    from bench.ws_frames import run_ws_bench

    return run_ws_bench(seconds=args.seconds)


def _bench_stop(args: argparse.Namespace) -> dict[str, Any]:
    from bench.stop import run_stop_bench

    return run_stop_bench(boards=args.boards, trials=args.trials, rate_hz=args.rate, host=args.host)


def _bench_embedded(args: argparse.Namespace) -> dict[str, Any]:
    from bench.embedded import run_embedded_bench

    return run_embedded_bench(seconds=args.seconds, scenario=args.scenario)


def _bench_hop_panel(args: argparse.Namespace) -> dict[str, Any]:
    from bench.hop_panel import run_hop_panel_bench

    return run_hop_panel_bench(seconds=args.seconds, scenario=args.scenario, runs=args.runs)


def _bench_identify(args: argparse.Namespace) -> dict[str, Any]:
    from bench.identify_draws import run_identify_bench

    return run_identify_bench(draws=args.trials)


# Each benchmark: name -> runner of the parsed arguments, returning the JSON report.
BENCHES: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "wire": _bench_wire,
    "flow": _bench_flow,
    "sim": _bench_sim,
    "console": _bench_console,
    "control": _bench_control,
    "stop": _bench_stop,
    "ws": _bench_ws,
    "identify": _bench_identify,
    "embedded": _bench_embedded,
    "hop-panel": _bench_hop_panel,
}


def cmd_bench(args: argparse.Namespace) -> int:
    """Run a benchmark and print its JSON."""
    result = BENCHES[args.what](args)
    print(json.dumps(result, indent=2))
    return 0


# -- jimi console ---------------------------------------------------------------------------


def cmd_console(args: argparse.Namespace) -> int:
    """Serve the web console; without --boards, on an emulator of a scenario in a child process."""
    from console.emulator_process import EmulatorProcess

    mocap = parse_endpoint(args.mocap) if args.mocap else None
    twin_mocap = parse_endpoint(args.twin_mocap) if args.twin_mocap else None
    if mocap is not None and mocap == twin_mocap:
        raise UsageError(
            "--mocap and --twin-mocap must be different HOST:PORTs: each binds its own port"
        )
    if args.boards and args.stand_height is not None:
        raise UsageError("--stand-height sets up the emulator; real boards have no use for it")
    if not args.boards and (mocap is not None or twin_mocap is not None):
        raise UsageError(
            "--mocap and --twin-mocap name real motion capture; the emulator brings its own"
        )
    with contextlib.ExitStack() as stack:
        emulator: EmulatorProcess | None = None
        if not args.boards:
            # In a process of its own: sharing this one's interpreter lock, its physics fell
            # behind and the boards' telemetry arrived at 64-99 % of its rate. Started first,
            # it builds its plant while this process imports the console.
            emulator = stack.enter_context(
                contextlib.closing(
                    EmulatorProcess(
                        args.scenario,
                        flash_dir=Path(args.flash_dir) if args.flash_dir else default_flash_dir(),
                        stand_height_m=args.stand_height,
                    )
                )
            )
            emulator.start()
        from console.auth import new_token
        from console.boards import BoardEndpoint
        from console.runtime import ConsoleSettings
        from console.serve import ConsoleServer

        truth: tuple[ObserverParams, ...] = ()
        if emulator is None:
            endpoints = tuple(parse_board(text) for text in args.boards)
            description = "boards: " + ", ".join(args.boards)
        else:
            ready = emulator.wait_ready()
            mocap, twin_mocap = ready.mocap, ready.twin_mocap
            endpoints = tuple(
                BoardEndpoint(host, port, stop[2])
                for (_, host, port), stop in zip(ready.endpoints, ready.stop_endpoints, strict=True)
            )
            description = f"emulator: {args.scenario}"
            truth = ready.truth
        settings = ConsoleSettings(
            endpoints,
            new_token(),
            description=description,
            observer_truth=truth,
            audit_path=Path(args.audit_log),
            state_dir=Path(args.state_dir),
            twin_mount={"boom": "boom", "stand": "stand"}.get(args.scenario, "free"),
            mocap=mocap,
            twin_mocap=twin_mocap,
        )
        server = ConsoleServer(settings, host=args.host, port=args.port)
        print(f"JIMI console ({description}); open:", flush=True)
        print(server.url, flush=True)
        if not server.run():
            print("jimi console: the console failed to start", file=sys.stderr)
            return 1
    return 0


# -- parser ---------------------------------------------------------------------------------

# Sub-commands kept in modules of their own; each module has ``register(subparsers)``.
COMMAND_MODULES: tuple[str, ...] = (
    "console.hop_run",
    "console.control_run",
    "console.compare_pd",
    "console.soak",
)


_STAND_HEIGHT_HELP = "--scenario stand: hip height of the clamp [m] (default: knee at 1.4 rad)"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    parser = argparse.ArgumentParser(prog="jimi", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    emulate = sub.add_parser("emulate", help="serve emulated HypoSEA boards over UDP")
    emulate.add_argument("--scenario", default="bench", help="plant scenario (default bench)")
    emulate.add_argument("--host", default="127.0.0.1")
    emulate.add_argument("--port", type=int, default=17000, help="board i listens on port + i")
    emulate.add_argument("--count", type=int, default=1, help="number of benches (bench only)")
    emulate.add_argument("--params", help="TOML file overriding the plant's true parameters")
    emulate.add_argument("--flash-dir", help="where boards keep their flash (default .jimi/flash)")
    emulate.add_argument("--physics-hz", type=int, default=2000)
    emulate.add_argument(
        "--noise-seed",
        type=int,
        metavar="N",
        help="draw the current sensors' noise from seed N >= 0 (default: the same every run)",
    )
    emulate.add_argument("--stand-height", type=float, metavar="M", help=_STAND_HEIGHT_HELP)
    emulate.add_argument(
        "--link",
        metavar="SPEC",
        help='put a lossy link in front, e.g. "loss=5%%,delay=20ms±10ms,dup=1%%,reorder=1%%"',
    )
    emulate.set_defaults(run=cmd_emulate)

    probe_p = sub.add_parser("probe", help="request a board's config and listen to it")
    probe_p.add_argument("endpoint", metavar="HOST:PORT")
    probe_p.add_argument("--seconds", type=float, default=1.0)
    probe_p.add_argument("--json", action="store_true")
    probe_p.set_defaults(run=cmd_probe)

    rec = sub.add_parser("record", help="record boards' telemetry to an .rrd file")
    rec.add_argument("endpoints", nargs="+", metavar="HOST:PORT")
    rec.add_argument("--seconds", type=float, default=10.0)
    rec.add_argument("--excite", choices=["none", "sine", "chirp"], default="none")
    rec.add_argument("-o", "--output", required=True, metavar="FILE.rrd")
    rec.add_argument(
        "--bcast-per",
        type=int,
        metavar="N",
        help="set the boards' BCast Per [half-ms] first (sine and chirp set 1; identify needs 1)",
    )
    rec.set_defaults(run=cmd_record)

    ident = sub.add_parser("identify", help="identify observer parameters from a recording")
    ident.add_argument("recording", metavar="FILE.rrd")
    ident.add_argument("--board", help="which board, when the recording holds several")
    ident.add_argument("--params", metavar="FILE", help="starting belief (.toml or .json)")
    ident.add_argument("--json", action="store_true")
    ident.set_defaults(run=cmd_identify)

    view = sub.add_parser("view", help="open a recording in rerun's web viewer")
    view.add_argument("recording", metavar="FILE.rrd")
    view.add_argument("--port", type=int, default=9090, help="web viewer port")
    view.add_argument("--grpc-port", type=int, default=9876)
    view.add_argument("--no-browser", action="store_true")
    view.set_defaults(run=cmd_view)

    sim_p = sub.add_parser("sim", help="headless run of a robot scenario")
    sim_p.add_argument("--scenario", choices=["jimi", "boom", "stand"], default="stand")
    sim_p.add_argument("--seconds", type=float, default=3.0)
    sim_p.add_argument("--mode", choices=["hold", "sine"], default="hold")
    sim_p.add_argument("--physics-hz", type=float, default=2000.0)
    sim_p.add_argument("--stand-height", type=float, metavar="M", help=_STAND_HEIGHT_HELP)
    sim_p.add_argument("--json", action="store_true")
    sim_p.set_defaults(run=cmd_sim)

    power = sub.add_parser("power", help="power-balance closure on an emulator run")
    power.add_argument("--scenario", default="bench")
    power.add_argument("--input", choices=["sine", "hold"], default="sine")
    power.add_argument("--seconds", type=float, default=5.0)
    power.add_argument("--params", help="TOML file of the plant's true parameters")
    power.add_argument(
        "--observer", action="append", metavar="NAME=VALUE", help="belief away from the truth"
    )
    power.add_argument("--json", action="store_true")
    power.set_defaults(run=cmd_power)

    bench = sub.add_parser("bench", help="measure speed; prints JSON")
    bench.add_argument("what", choices=sorted(BENCHES))
    bench.add_argument("--boards", type=int, default=2)
    bench.add_argument("--rate", type=float, default=2000.0, help="telemetry rate per board [Hz]")
    bench.add_argument("--seconds", type=float, default=5.0)
    bench.add_argument("--host", default="127.0.0.1", help="loopback address to use")
    bench.add_argument(
        "--scenario",
        default="jimi",
        help="embedded, hop-panel: the scenario of the console's emulator",
    )
    bench.add_argument("--runs", type=int, default=3, help="hop-panel: hop runs, one after another")
    bench.add_argument("--no-record", action="store_true", help="flow: without the recorder")
    bench.add_argument(
        "--trials", type=int, default=100, help="stop: trials to time; identify: truths to draw"
    )
    bench.add_argument(
        "--no-affinity", action="store_true", help="flow: no core kept for the host's loop"
    )
    bench.set_defaults(run=cmd_bench)

    console = sub.add_parser("console", help="serve the web console (default: on the emulator)")
    console.add_argument(
        "--boards",
        nargs="+",
        metavar="HOST:PORT[/STOPPORT]",
        help="real boards instead of the emulator (/STOPPORT: the board's STOP-only port)",
    )
    console.add_argument(
        "--scenario", default="jimi", help="emulator scenario (default jimi: Knee and Hip)"
    )
    console.add_argument("--stand-height", type=float, metavar="M", help=_STAND_HEIGHT_HELP)
    console.add_argument("--host", default="127.0.0.1", help="HTTP address (default 127.0.0.1)")
    console.add_argument("--port", type=int, default=8000, help="HTTP port (default 8000)")
    console.add_argument("--flash-dir", help="emulated boards' flash (default .jimi/flash)")
    console.add_argument(
        "--audit-log",
        default=str(Path(".jimi") / "audit.log"),
        help="append-only log of every command (default .jimi/audit.log)",
    )
    console.add_argument(
        "--state-dir", default=".jimi", help="kept between starts, e.g. observer parameters"
    )
    console.add_argument(
        "--mocap", metavar="HOST:PORT", help="with --boards: where motion capture arrives (hop)"
    )
    console.add_argument(
        "--twin-mocap", metavar="HOST:PORT", help="with --boards: motion capture for the 3D twin"
    )
    console.set_defaults(run=cmd_console)

    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``jimi`` console script."""
    args = build_parser().parse_args(argv)
    try:
        code: int = args.run(args)
    except (JimiError, OSError) as err:
        label = "driver error" if isinstance(err, DriverError) else "error"
        print(f"jimi {args.command}: {label}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
