"""What the 3D twin shows, computed from the Knee and Hip boards' telemetry only.

The boards measure, per HypoSEA, the link angle (``twin_pos``), the rotor angle and its
target, and the spring deflection. From those and the shared robot model (pinocchio):

- measured pose: hip and knee link angles;
- commanded pose: where each link goes when its rotor reaches ``target_pos`` at the present
  spring deflection, q_l + (target_pos - position) / N;
- body pose: the boards cannot see it. On the stand it is the clamp (known from the setup);
  on the boom and free it is what motion capture measured (console/twin_body.py) when the
  console has it, else the hip is placed above the foot so that the foot rests on the floor,
  upright (pitch 0: a guess);
- ground reaction force: the spring torques through the foot Jacobian at rest
  (``backend.robot.foot_force``);
- centre of mass and foot position: forward kinematics of the above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from backend.hyposea import HypoSeaParams, spring_torque
from backend.robot import JimiDynamics, Mount, Scenario, jimi_description
from backend.robot.dynamics import frozen
from backend.robot.foot_force import static_foot_force
from console.errors import ConsoleError
from drivers.client import TelemetryFrame
from drivers.messages import COUNTS_PER_RAD

FloatArray = npt.NDArray[np.float64]
#: Board names of the robot's actuators (sim/jimi_sea_plant.py, and the lab's boards).
KNEE_BOARD = "Knee"
HIP_BOARD = "Hip"


@dataclass(frozen=True, slots=True)
class LegAngles:
    """Hip and knee link angles (backend/robot/description.py conventions)."""

    hip_rad: float
    knee_rad: float


@dataclass(frozen=True, slots=True)
class BodyPose:
    """The hip axis in the world x-z plane and the body's pitch about +y."""

    x_m: float
    z_m: float
    pitch_rad: float


@dataclass(frozen=True, slots=True)
class TwinState:
    """One snapshot of the twin, from one Knee frame and one Hip frame."""

    board_time_us: int
    """The newer of the two frames' board timestamps."""
    host_time_us: int
    """Host arrival time of that newer frame."""
    measured: LegAngles
    """Link angles the encoders read."""
    commanded: LegAngles
    """Link angles the rotor targets lead to (the ghost)."""
    body: BodyPose
    """Where the body is drawn (see the module docstring)."""
    commanded_body: BodyPose
    """Where the ghost's body is drawn (the same rule on the commanded angles)."""
    world_p_foot: FloatArray
    """Foot centre, world (x, y, z) [m]."""
    world_p_com: FloatArray
    """Whole robot's centre of mass, world [m]."""
    world_f_grf: FloatArray
    """Estimated force of the ground on the foot, world [N]."""
    body_source: str
    """Where ``body`` comes from: ``clamp`` (the stand), ``mocap`` or ``guess``."""


def about_y_wxyz(angle_rad: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``angle_rad`` about +y (every hinge's axis)."""
    half = 0.5 * angle_rad
    return (math.cos(half), 0.0, math.sin(half), 0.0)


class TwinModel:
    """Turns board frames into ``TwinState``s; one per twin (it owns pinocchio scratch data)."""

    def __init__(self, mount: Mount, sea: HypoSeaParams | None = None) -> None:
        self.mount = mount
        self.sea = sea or HypoSeaParams()
        """The console's belief of the actuators (spring and gear) used for torques."""
        self.description = jimi_description(sea=self.sea, reflect_rotor=False)
        # A free base always: the body pose is then an input, whatever the mount.
        self.dynamics = JimiDynamics(self.description, Scenario(Mount.FREE))
        self._data = self.dynamics.create_data()
        self._clamp_z_m = (
            Scenario(Mount.STAND).clamp_height_m(self.description) if mount is Mount.STAND else None
        )

    def q(self, body: BodyPose, legs: LegAngles) -> FloatArray:
        """Generalized coordinates (x, z, pitch, hip, knee) of the free model."""
        return frozen((body.x_m, body.z_m, body.pitch_rad, legs.hip_rad, legs.knee_rad))

    def body_pose(self, legs: LegAngles) -> BodyPose:
        """The body pose drawn for ``legs`` (clamped on the stand, else foot on the floor)."""
        if self._clamp_z_m is not None:
            return BodyPose(0.0, self._clamp_z_m, 0.0)
        foot = self.dynamics.world_p_foot(self._data, self.q(BodyPose(0.0, 0.0, 0.0), legs))
        return BodyPose(0.0, self.description.foot_radius_m - float(foot[2]), 0.0)

    def state(
        self, knee: TelemetryFrame, hip: TelemetryFrame, body: BodyPose | None = None
    ) -> TwinState:
        """The twin for the latest Knee and Hip frames; ``body``: the body pose motion
        capture measured (None: guessed; on the stand the clamp holds it either way)."""
        if knee.board != KNEE_BOARD or hip.board != HIP_BOARD:
            raise ConsoleError(
                "BAD_TWIN_INPUT",
                f"the twin takes the {KNEE_BOARD} and {HIP_BOARD} frames, "
                f"got {knee.board!r} and {hip.board!r}",
            )
        tk, th = knee.telemetry, hip.telemetry
        n = self.sea.gear_ratio
        measured = LegAngles(th.q_l_rad, tk.q_l_rad)
        commanded = LegAngles(
            th.q_l_rad + (th.target_pos - th.position) / (n * COUNTS_PER_RAD),
            tk.q_l_rad + (tk.target_pos - tk.position) / (n * COUNTS_PER_RAD),
        )
        source = "clamp" if self._clamp_z_m is not None else "guess"
        if body is not None and self._clamp_z_m is None:
            source = "mocap"
        else:
            body = self.body_pose(measured)
        q = self.q(body, measured)
        data = self._data
        dyn = self.dynamics
        s = self.sea
        tau = (
            spring_torque(th.q_e_rad, s.spring_k_n_per_m, s.spring_r_m, s.pretension_m),
            spring_torque(tk.q_e_rad, s.spring_k_n_per_m, s.spring_r_m, s.pretension_m),
        )
        newer = knee if knee.board_time_us >= hip.board_time_us else hip
        return TwinState(
            board_time_us=newer.board_time_us,
            host_time_us=newer.host_time_us,
            measured=measured,
            commanded=commanded,
            body=body,
            # A measured body carries the ghost's legs too: the commands move only the legs.
            commanded_body=body if source == "mocap" else self.body_pose(commanded),
            world_p_foot=dyn.world_p_foot(data, q),
            world_p_com=dyn.world_p_com(data, q),
            world_f_grf=static_foot_force(dyn, data, q, tau),
            body_source=source,
        )

    def link_placements(self, body: BodyPose, legs: LegAngles) -> dict[str, FloatArray]:
        """World 4x4 placement of each link frame (``body``, ``thigh``, ``shank``) by pinocchio."""
        return {
            name: frozen(m)
            for name, m in _placements(self.dynamics.model, self._data, self.q(body, legs)).items()
        }


def _placements(model: Any, data: Any, q: FloatArray) -> dict[str, FloatArray]:
    import pinocchio as pin

    pin.framesForwardKinematics(model, data, q)
    out: dict[str, FloatArray] = {}
    for name in ("body", "thigh", "shank"):
        out[name] = np.array(data.oMf[model.getFrameId(name)].homogeneous)
    return out
