"""The 3D twin of JIMI: a viser server drawing the robot from the boards' latest telemetry.

``Twin`` runs viser on 127.0.0.1 (its own thread and port) and one update thread that, about
60 times a second while a browser shows the twin (twice a second while none does), reads the
newest Knee and Hip frames (and the newest motion-capture body pose, console/twin_body.py,
when it has one), computes a ``TwinState`` (console/twin_pose.py) and moves the scene: the
measured robot, the commanded pose as a translucent ghost, the ground reaction force as an
arrow at the foot, the centre of mass as a ball and the foot's trail over the last seconds.
A reader of the scene (``snapshot``) brings it up to the newest frames first, so what it
reads is current whatever the rate. Every solid is a part of the shared robot
description (backend/robot/description.py), in its link's frame, so the drawing cannot drift
from the models. The browser reaches viser through the console (console/twin_bridge.py).

Scene tree (viser names): ``/jimi/body`` (world placement of the body frame),
``/jimi/body/thigh`` (hip hinge), ``/jimi/body/thigh/shank`` (knee hinge), the same under
``/ghost``, and ``/grf``, ``/com``, ``/trail``, ``/ground``.
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import viser

from backend.robot import Mount
from backend.robot.description import JimiDescription, Link
from backend.robot.solids import Axis, Shape
from console.errors import ConsoleError
from console.twin_body import MeasuredBody
from console.twin_pose import BodyPose, LegAngles, TwinModel, TwinState, about_y_wxyz
from drivers.client import TelemetryFrame

_log = logging.getLogger(__name__)

#: Newest (Knee, Hip) frames, or None where a board has sent nothing yet.
FrameSource = Callable[[], tuple[TelemetryFrame | None, TelemetryFrame | None]]
#: Newest measured body pose (console/twin_body.py), or None while there is none.
BodySource = Callable[[], MeasuredBody | None]
#: Length of the GRF arrow per newton (body weight, 81 N, draws 16 cm).
ARROW_M_PER_N: Final = 0.002
GHOST_RGB: Final = (90, 160, 255)
GHOST_OPACITY: Final = 0.3
GRF_RGB: Final = (230, 60, 40)
COM_RGB: Final = (250, 200, 0)
TRAIL_RGB: Final = (40, 170, 90)
#: Quaternions turning viser's cylinder (axis +z) onto a link axis.
_CYLINDER_WXYZ: Final = {
    Axis.Z: (1.0, 0.0, 0.0, 0.0),
    Axis.Y: (np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0),
    Axis.X: (np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0),
}


@dataclass(frozen=True, slots=True)
class TwinOptions:
    """How the twin draws."""

    mount: Mount = Mount.FREE
    """How the robot is mounted (decides where the body is drawn)."""
    rate_hz: float = 60.0
    """Scene updates per second while a browser shows the twin (viser applies the newest per
    browser frame)."""
    idle_rate_hz: float = 2.0
    """Scene updates per second while no browser shows it (at most ``rate_hz``): moving
    viser's scene costs about 0.5 ms, a quarter of a headless console's CPU at 60 Hz."""
    trail_s: float = 3.0
    """Length of the foot's trail."""

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate_hz <= 240.0:
            raise ConsoleError(
                "BAD_SETTING", f"twin rate_hz must be in [1, 240], got {self.rate_hz}"
            )
        if not 0.1 <= self.idle_rate_hz <= 240.0:
            raise ConsoleError(
                "BAD_SETTING", f"twin idle_rate_hz must be in [0.1, 240], got {self.idle_rate_hz}"
            )
        if not 0.1 <= self.trail_s <= 60.0:
            raise ConsoleError(
                "BAD_SETTING", f"twin trail_s must be in [0.1, 60], got {self.trail_s}"
            )


@dataclass(frozen=True, slots=True)
class _Robot:
    """The three link frames of one drawn robot."""

    body: Any
    thigh: Any
    shank: Any


class Twin:
    """The viser server and its update thread (``start`` / ``stop``, or a context manager)."""

    def __init__(
        self,
        source: FrameSource,
        options: TwinOptions | None = None,
        body: BodySource | None = None,
    ) -> None:
        self.options = options or TwinOptions()
        self.model = TwinModel(self.options.mount)
        self._source = source
        self._body = body
        self._server: viser.ViserServer | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # Held while the scene moves, so a reader sees handles and ``latest`` of one update.
        self._lock = threading.Lock()
        # Held from reading the frames to the scene moved: the thread and a reader both update.
        self._update_lock = threading.Lock()
        self._shown: tuple[int, int, int] | None = None
        """Sequence numbers (and capture time) of the frames the scene shows."""
        # Foot positions with their time: a trail drawn at one rate and read at another
        # still spans ``trail_s`` (the bound only caps a reader asking very often).
        self._trail: deque[tuple[float, float, float, float]] = deque(
            maxlen=max(2, round(self.options.trail_s * 240.0))
        )
        self.latest: TwinState | None = None
        """The state the scene shows now (None before both boards have sent a frame)."""
        self.updates = 0
        """Scene updates made."""
        self.errors = 0
        """Updates that failed (logged; the thread goes on)."""
        self.robot: _Robot | None = None
        self.ghost: _Robot | None = None
        self._grf: Any = None
        self._com: Any = None
        self._trail_lines: Any = None

    # -- lifetime ----------------------------------------------------------------------------

    @property
    def port(self) -> int:
        """viser's port on 127.0.0.1."""
        server = self._server  # once: ``stop`` may clear it meanwhile
        if server is None:
            raise ConsoleError("TWIN_STOPPED", "the twin is not running")
        return server.get_port()

    @property
    def server(self) -> viser.ViserServer:
        """The viser server (its scene holds what browsers draw)."""
        if self._server is None:
            raise ConsoleError("TWIN_STOPPED", "the twin is not running")
        return self._server

    def start(self) -> None:
        """Start viser on an ephemeral loopback port, build the scene, start updating."""
        # viser prints a banner with its address; the console prints its own URL instead.
        with contextlib.redirect_stdout(io.StringIO()):
            self._server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        server = self._server
        server.scene.set_up_direction("+z")
        # Plain lights without an environment map or shadows: a software-rendered browser
        # (no GPU) draws it at once, and the colours are the description's.
        server.scene.configure_environment_map(hdri=None)
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        server.initial_camera.position = (1.2, -1.8, 0.9)
        server.initial_camera.look_at = (0.0, 0.0, 0.45)
        self._build(server, self.model.description)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="jimi-twin", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop updating and stop viser."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        # Taken from a reader that may be moving the scene (``refresh``) only between moves.
        with self._update_lock:
            server, self._server = self._server, None
        if server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                server.stop()

    def __enter__(self) -> Twin:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- scene -------------------------------------------------------------------------------

    def _build(self, server: viser.ViserServer, desc: JimiDescription) -> None:
        scene = server.scene
        scene.add_grid("/ground", width=3.0, height=3.0, plane="xy", cell_size=0.1)
        self.robot = _add_robot(scene, "/jimi", desc, None)
        self.ghost = _add_robot(scene, "/ghost", desc, GHOST_RGB)
        self._grf = scene.add_arrows(
            "/grf",
            points=np.zeros((1, 2, 3)),
            colors=GRF_RGB,
            shaft_radius=0.008,
            head_radius=0.02,
            head_length=0.04,
        )
        self._com = scene.add_icosphere("/com", radius=0.025, color=COM_RGB)
        self._trail_lines = scene.add_line_segments(
            "/trail", points=np.zeros((1, 2, 3)), colors=TRAIL_RGB, thickness=0.006
        )

    @property
    def viewers(self) -> int:
        """Browsers showing the twin now (viser counts one once its client has sent its
        camera)."""
        server = self._server  # once: ``stop`` may clear it meanwhile
        return 0 if server is None else len(server.get_clients())

    def _run(self) -> None:
        rate, idle = self.options.rate_hz, self.options.idle_rate_hz
        period, idle_period = 1.0 / rate, 1.0 / min(idle, rate)
        next_at = last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self.viewers or now - last >= idle_period:
                last = now
                self.refresh()
            next_at = max(next_at + period, time.monotonic())
            self._stop.wait(next_at - time.monotonic())

    def refresh(self) -> bool:
        """Move the scene to the newest frames unless it shows them already (True if it
        moved). A bad frame is counted in ``errors`` and logged, never raised."""
        with self._update_lock:
            if self._server is None:
                return False  # stopped (a reader racing ``stop``)
            knee, hip = self._source()
            body = self._body() if self._body is not None else None
            at = body.capture_time_us if body is not None else -1
            if knee is None or hip is None or (knee.seq, hip.seq, at) == self._shown:
                return False
            self._shown = (knee.seq, hip.seq, at)
            try:
                self.show(self.model.state(knee, hip, body.pose if body else None))
            except Exception:  # one bad frame must not end the twin
                self.errors += 1
                _log.exception("twin update failed")
                return False
            return True

    def show(self, state: TwinState) -> None:
        """Move the scene to ``state`` (in one atomic viser update)."""
        server = self.server
        assert self.robot is not None and self.ghost is not None
        foot = state.world_p_foot
        now = time.monotonic()
        self._trail.append((now, float(foot[0]), float(foot[1]), float(foot[2])))
        while now - self._trail[0][0] > self.options.trail_s:
            self._trail.popleft()
        trail = np.asarray(self._trail)[:, 1:]
        contact = foot - np.array([0.0, 0.0, self.model.description.foot_radius_m])
        with self._lock, server.atomic():
            _pose(self.robot, state.body, state.measured)
            _pose(self.ghost, state.commanded_body, state.commanded)
            self._grf.points = np.stack([contact, contact + ARROW_M_PER_N * state.world_f_grf])[
                None
            ]
            self._com.position = state.world_p_com
            if len(trail) >= 2:
                self._trail_lines.points = np.stack([trail[:-1], trail[1:]], axis=1)
            self.latest = state
            self.updates += 1

    def snapshot(self) -> tuple[TwinState | None, dict[str, dict[str, list[float]]]]:
        """The shown state, brought up to the newest frames first, and, read back from
        viser's scene handles, each link frame's ``position`` and ``wxyz`` relative to its
        parent (``jimi/thigh``, ``ghost/body``, ...)."""
        if self._server is not None:
            self.refresh()
        links: dict[str, dict[str, list[float]]] = {}
        with self._lock:
            for prefix, robot in (("jimi", self.robot), ("ghost", self.ghost)):
                if robot is None:
                    continue
                for name in ("body", "thigh", "shank"):
                    handle = getattr(robot, name)
                    links[f"{prefix}/{name}"] = {
                        "position": [float(v) for v in handle.position],
                        "wxyz": [float(v) for v in handle.wxyz],
                    }
            return self.latest, links


def _pose(robot: _Robot, body: BodyPose, legs: LegAngles) -> None:
    robot.body.position = (body.x_m, 0.0, body.z_m)
    robot.body.wxyz = about_y_wxyz(body.pitch_rad)
    robot.thigh.wxyz = about_y_wxyz(legs.hip_rad)
    robot.shank.wxyz = about_y_wxyz(legs.knee_rad)


def _add_robot(
    scene: Any, root: str, desc: JimiDescription, tint: tuple[int, int, int] | None
) -> _Robot:
    """The link frames and every part's solid; ``tint`` draws a translucent one-colour ghost."""
    body = scene.add_frame(f"{root}/body", show_axes=False)
    thigh = scene.add_frame(f"{root}/body/thigh", show_axes=False, position=desc.hip.origin_m)
    shank = scene.add_frame(
        f"{root}/body/thigh/shank", show_axes=False, position=desc.knee.origin_m
    )
    for path, link in (
        (f"{root}/body", desc.body),
        (f"{root}/body/thigh", desc.thigh),
        (f"{root}/body/thigh/shank", desc.shank),
    ):
        _add_parts(scene, path, link, tint)
    color = tint or (40, 40, 45)
    scene.add_icosphere(
        f"{root}/body/thigh/shank/foot",
        radius=desc.foot_radius_m,
        color=color,
        position=desc.foot_center_m,
        opacity=GHOST_OPACITY if tint else None,
    )
    return _Robot(body, thigh, shank)


def _add_parts(scene: Any, path: str, link: Link, tint: tuple[int, int, int] | None) -> None:
    opacity = GHOST_OPACITY if tint else None
    for part in link.parts:
        color = tint or tuple(round(255 * c) for c in part.rgba[:3])
        name = f"{path}/{part.name}"
        if part.shape is Shape.BOX:
            scene.add_box(
                name, color=color, dimensions=part.dims_m, position=part.center_m, opacity=opacity
            )
        else:
            radius, length = part.dims_m
            scene.add_cylinder(
                name,
                radius=radius,
                height=length,
                color=color,
                position=part.center_m,
                wxyz=_CYLINDER_WXYZ[part.axis],
                opacity=opacity,
            )
